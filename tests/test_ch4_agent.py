"""The chapter-4 agent: commands, snapshot, save/restore, determinism, and a short end-to-end run."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from lab.agent import Agent, ClearTarget, SetExploration, SetTarget
from lab.config import load_scenario
from lab.errors import UserError
from lab.experiments import ch4
from lab.learn.snapshots import HierarchySnapshot
from lab.sense.features import Centroid

FAST = ["learner.layer_every=500", "learner.replay=500", "learner.replay_sweeps=20", "learner.min_visits=5",
        "learner.min_visits_higher=2"]


class ToyWorld:
    """The goal's bearing and distance as the robot turns and drives, seen as image centroids."""

    def __init__(self, seed: int):
        rng = np.random.default_rng(seed)
        self.bearing, self.dist = float(rng.uniform(-3, 3)), float(rng.uniform(1, 3))

    def obs(self) -> dict[str, Centroid]:
        b, d = self.bearing, self.dist
        r = 0.2 + 0.25 * min(d / 4, 1)
        omni = Centroid(True, 0.5 - r * math.sin(b), 0.5 - r * math.cos(b), 0)
        if abs(b) < 0.3 and d < 2:
            persp = Centroid(True, 0.5 - b / 0.6, 1 - d / 2, 0)
        else:
            persp = Centroid(False, math.nan, math.nan, 1 if b < 0 else -1)
        return {"perspective/goal": persp, "omni/goal": omni}

    def step(self, torques: np.ndarray) -> None:
        left, right = float(torques[0]), float(torques[1])
        self.bearing = (self.bearing + 0.1 * (left - right) + math.pi) % (2 * math.pi) - math.pi
        self.dist = float(np.clip(self.dist - 0.02 * (left + right) / 2 * math.cos(self.bearing), 0.3, 4.0))


def make(seed: int = 0, overrides=()):
    sc = load_scenario("ch4-navigate", [*FAST, *overrides])
    return ch4.make_agent(sc, np.random.default_rng(seed))


def drive(agent, world: ToyWorld, n: int) -> list[np.ndarray]:
    out = []
    for _ in range(n):
        t = agent.act_on(world.obs())
        world.step(t)
        out.append(t.copy())
    return out


def test_the_agent_follows_the_protocol_and_learns_modules():
    agent = make()
    assert isinstance(agent, Agent)
    drive(agent, ToyWorld(0), 3000)
    mods = agent.modules_per_layer()
    assert mods[0] >= 2 and len(mods) >= 2
    snap = agent.snapshot()
    assert isinstance(snap, HierarchySnapshot)
    assert [layer.index for layer in snap.layers] == list(range(len(mods)))
    bottom = snap.layers[0]
    assert bottom.n_states == 162 and bottom.n_actions == 9 and len(bottom.module_ids) == mods[0]
    assert len(bottom.goal_activation) == mods[0] and bottom.goal_activation.max() <= 1.0
    assert sum(len(sp.module_ids) for sp in snap.spaces) == mods[0]
    assert {sp.camera for sp in snap.spaces} == {"perspective", "omni"}
    assert snap.q_table_sizes[0] == mods[0] * 162 * 9
    assert any("added" in e for e in snap.events) and snap.target is None and snap.strategy == ()


def test_same_seed_same_run_and_save_restore_continues_identically():
    a, b = make(3), make(3)
    wa, wb = ToyWorld(1), ToyWorld(1)
    assert np.array_equal(drive(a, wa, 1500), drive(b, wb, 1500))
    assert a.modules_per_layer() == b.modules_per_layer()
    state = a.save()
    bearing, dist = wa.bearing, wa.dist
    first = drive(a, wa, 800)
    after = (a.modules_per_layer(), [layer.Q.copy() for layer in a.h.layers])
    a.restore(state)
    wa.bearing, wa.dist = bearing, dist
    again = drive(a, wa, 800)
    assert np.array_equal(first, again)
    assert a.modules_per_layer() == after[0]
    for q, layer in zip(after[1], a.h.layers, strict=True):
        np.testing.assert_array_equal(q, layer.Q)


def test_commands_and_bad_values():
    agent = make()
    world = ToyWorld(2)
    drive(agent, world, 2000)
    q_before = [layer.Q.copy() for layer in agent.h.layers]
    with pytest.raises(UserError, match=r"exploration rate = 1\.5: must be a number in \[0, 1\]"):
        agent.handle(SetExploration(1.5))
    with pytest.raises(UserError, match="unknown image space 'ball/goal'; allowed: perspective/goal, omni/goal"):
        agent.handle(SetTarget(centroids={"ball/goal": (0.5, 0.5)}))
    with pytest.raises(UserError, match=r"target omni/goal = \(0\.5, 1\.2\): x and y must be in \[0, 1\]"):
        agent.handle(SetTarget(centroids={"omni/goal": (0.5, 1.2)}))
    with pytest.raises(UserError, match="pair"):
        agent.handle(SetTarget(centroids={"omni/goal": "left"}))
    for q, layer in zip(q_before, agent.h.layers, strict=True):  # nothing learned is lost
        np.testing.assert_array_equal(q, layer.Q)
    assert agent.handle(SetExploration(0.1)) and agent.epsilon == 0.1
    assert agent.handle(SetTarget(centroids={"omni/goal": (0.5, 0.1)}))
    drive(agent, world, 5)
    snap = agent.snapshot()
    assert snap.target == {"omni/goal": (0.5, 0.1)}
    assert len(snap.strategy) >= 1 and snap.strategy[0].layer == 0
    assert sum(layer.active is not None for layer in snap.layers) >= 1
    assert any("strategy:" in e and "activated" in e for e in snap.events)  # the escalation chain is logged
    assert agent.handle(SetTarget(from_current=True)) and set(agent.snapshot().target) >= {"omni/goal"}
    assert agent.handle(ClearTarget()) and agent.snapshot().target is None
    assert agent.handle(object()) is False
    agent.obs = {"omni/goal": Centroid(False, math.nan, math.nan, 0)}
    with pytest.raises(UserError, match="does not see the goal"):
        agent.handle(SetTarget(from_current=True))


def test_reached_when_the_nearest_representative_state_is_the_targets():
    agent = make()
    agent.handle(SetTarget(centroids={"omni/goal": (0.5, 0.1)}))
    assert agent.nearest_state({"omni/goal": Centroid(True, 0.52, 0.12, 0)}) == agent.nearest_state(
        agent.target_obs)
    assert agent.nearest_state({"omni/goal": Centroid(True, 0.7, 0.1, 0)}) != agent.nearest_state(
        agent.target_obs)


def test_short_seeded_run_builds_at_least_two_layers(lab_cmd, tmp_path):
    args = ["run", "ch4-navigate", "--steps", "4000", "--no-progress", "--out", str(tmp_path),
            "--set", "reach.starts=2", "--set", "reach.max_steps=60"]
    for o in FAST:
        args += ["--set", o]
    proc = lab_cmd(*args)
    assert proc.returncode == 0, proc.stderr
    s = json.loads((tmp_path / "summary.json").read_text())
    assert len(s["modules_per_layer"]) >= 2 and s["modules_per_layer"][0] >= 2
    assert s["steps"] == 4000 and s["reach"]["starts"] == 2 and 0.0 <= s["reach"]["success_rate"] <= 1.0
    assert s["wall_s"] > 0
    for name in ("modules_per_layer.png", "goal_states.png", "goal_states_steps.png", "reach_activations.json",
                 "reach_sequence.json", "reach_trajectories.png", "metrics.csv", "goal_states.json"):
        assert (tmp_path / name).exists(), name
    seq = json.loads((tmp_path / "reach_sequence.json").read_text())
    assert len(seq["layers"]) == len(s["modules_per_layer"])
    again = tmp_path / "again"
    proc = lab_cmd(*[a if a != str(tmp_path) else str(again) for a in args])
    assert proc.returncode == 0, proc.stderr
    s2 = json.loads((again / "summary.json").read_text())
    assert s2["modules_per_layer"] == s["modules_per_layer"] and s2["reach"] == s["reach"]


def test_bad_scenario_values_are_one_line_errors(lab_cmd):
    proc = lab_cmd("run", "ch4-navigate", "--steps", "10", "--set", "learner.gamma=1.5")
    assert proc.returncode == 2 and "learner.gamma" in proc.stderr and "[0, 1]" in proc.stderr
    proc = lab_cmd("run", "ch4-navigate", "--steps", "10", "--set", "learner.cameras=['ir']")
    assert proc.returncode == 2 and "cameras" in proc.stderr
