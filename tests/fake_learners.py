"""Hand-made learner snapshots and a stand-in layered agent, to test the server against the snapshot contract
(lab/learn/snapshots.py) without the cost of the real learners (tests with the real ch. 3 and ch. 4 learners:
test_runtime.py, test_server_browser.py).

FakeHierarchyAgent is a test double of the dashboard's wiring, not a learner: it drives a random walk and,
when given a target, "activates" the bottom module whose goal state is nearest to it (4.2.6's first step).
"""

from __future__ import annotations

import numpy as np

from lab.agent import ClearTarget, SetExploration, SetTarget
from lab.experiments.random_walk import RandomWalk, WalkConfig
from lab.learn.snapshots import (
    Ch3Snapshot,
    Escalation,
    HierarchySnapshot,
    ImageSpace,
    LayerSnapshot,
    Projection,
    Segment,
    SplitEvent,
)
from lab.sense.features import centroid


def ch3_snapshot(step: int = 10, n_split: int = 1, current_state: int = 1) -> Ch3Snapshot:
    nf = 5
    segs = tuple(Segment(p, i, np.zeros((3, nf)), np.eye(nf), np.zeros(nf), 0.1, False)
                 for p in range(7) for i in range(2 if p == 1 else 1))
    states = np.zeros((3, 7), int)
    states[1, 1] = 1
    states[2, 0] = 1  # three composite states
    state = np.zeros((10, 12), int)
    state[:, 6:] = 1
    state[7:, :3] = 2
    action = np.where(state == 1, 1, 0)
    proj = Projection("ball x", "ball size", np.linspace(-1, 1, 12), np.linspace(0, 1, 10), state, action,
                      {"goal PC1": 0.0})
    splits = tuple(SplitEvent(step - 5 + k, 0, 1, 0, "model", 0.2, 2 + k, 3 + k) for k in range(n_split))
    return Ch3Snapshot(step, 0, ("ball size", "ball x", "goal PC1", "goal PC2", "goal PC3"),
                       ("LF", "F", "RF", "LB", "B", "RB", "S", "G"), segs, (40, 120, 30, 5, 5, 5, 2), states,
                       np.zeros((3, 8)), current_state, 1, 0.1, splits, proj)


def hierarchy_snapshot(step: int = 0, active: int | None = None, target=None, n_bottom: int = 4,
                       events: tuple[str, ...] = ()) -> HierarchySnapshot:
    ids = np.arange(n_bottom)
    goals = np.array([[0.2, 0.3], [0.7, 0.3], [0.3, 0.8], [0.8, 0.7], [0.5, 0.5], [0.1, 0.9]])[:n_bottom]
    act = np.where(ids == active, 1.0, 0.0) if active is not None else np.zeros(n_bottom)
    bottom = LayerSnapshot(0, "bottom", 64, 9, ids, np.arange(n_bottom) * 7, np.linspace(0.2, 0.9, n_bottom), act,
                           active)
    top = LayerSnapshot(1, "layer 1", n_bottom, n_bottom, np.array([100, 101]), np.array([0, 2]),
                        np.array([0.4, 0.1]), np.zeros(2), None, (0,))
    half = n_bottom // 2 or 1
    spaces = (ImageSpace("perspective", "goal", (8, 8), ids[:half], goals[:half], (0.5, 0.5)),
              ImageSpace("omni", "goal", (8, 8), ids[half:], goals[half:], None))
    strategy = (Escalation(0, int(active), 0.8, 0.5, True),) if active is not None else ()
    return HierarchySnapshot(step, (bottom, top), spaces, (n_bottom * 64 * 9, 2 * n_bottom * n_bottom), target,
                             strategy, events)


class FakeHierarchyAgent:
    """A random walk that reports a HierarchySnapshot and answers SetTarget by activating the nearest module."""

    name = "fake-hierarchy"

    def __init__(self, rng: np.random.Generator):
        self.walk = RandomWalk(WalkConfig(), rng)
        self.target: dict[str, tuple[float, float]] | None = None
        self.active: int | None = None
        self.events: list[str] = ["module 0 added", "module 1 added"]
        self.step = 0
        self.last = None
        self.epsilon = 0.1

    def begin_trial(self, step) -> None:
        self.walk.begin_trial(step)
        self.last = step

    def act(self, step) -> np.ndarray:
        self.step += 1
        self.last = step
        return self.walk.act(step)

    def end_trial(self, step) -> None:
        pass

    def snapshot(self) -> HierarchySnapshot:
        return hierarchy_snapshot(self.step, self.active, dict(self.target) if self.target else None,
                                  events=tuple(self.events[-8:]))

    def handle(self, command: object) -> bool:
        if isinstance(command, SetTarget):
            target = dict(command.centroids)
            if command.from_current:
                c = centroid(self.last.percept, "perspective", "goal")
                target = {"perspective/goal": (c.x, c.y) if c.seen else (0.5, 0.5)}
            self.target = target
            xy = np.array(next(iter(target.values())))
            goals = hierarchy_snapshot().spaces[0].goal_xy
            self.active = int(np.argmin(np.linalg.norm(goals - xy, axis=1)))
            self.events.append(f"target set: module {self.active} activated")
            return True
        if isinstance(command, ClearTarget):
            self.target, self.active = None, None
            return True
        if isinstance(command, SetExploration):
            self.epsilon = command.epsilon
            return True
        return False

    def save(self) -> dict:
        return {}

    def restore(self, state: dict) -> None:
        pass


def fake_hierarchy_factory(scenario, sim, rng):
    return FakeHierarchyAgent(rng), ""
