"""A simulation of one scenario: world physics, the robot's senses and the task, stepped in a fixed order.

physics.step(torques) -> world snapshot -> camera images -> features (Percept) -> task outcome.
Learners never hold a Simulation: the run loop steps it and hands them percepts.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from lab.config import Scenario
from lab.sense.senses import Percept, Senses, SetCameraNoise
from lab.world import commands as wc
from lab.world.physics import Pose, World, WorldSnapshot
from lab.world.state import WorldTracker
from lab.world.tasks import Outcome, make_task


@dataclass(frozen=True)
class Step:
    """What one control step produced."""

    snapshot: WorldSnapshot
    percept: Percept | None
    outcome: Outcome


def seeded(seed: int, n: int) -> list[np.random.Generator]:
    """n independent generators from one seed (world, senses, learner, ...)."""
    return [np.random.default_rng(s) for s in np.random.SeedSequence(seed).spawn(n)]


class Simulation:
    """World + senses + task for a scenario."""

    def __init__(self, scenario: Scenario, seed: int | None = None, *, sense: bool = True):
        self.scenario = scenario
        seed = scenario.run.seed if seed is None else seed
        self.seed = seed
        world_rng, sense_rng = seeded(seed, 2)
        s = scenario
        self.world = World(s.field, s.robot, s.ball, s.physics, s.placement, world_rng, s.noise.motor_sigma)
        self.senses = Senses(self.world.geometry, s.perspective, s.omni, s.vision, s.noise, sense_rng,
                             goal_color=s.field.goal_color, with_ball=s.ball.enabled) if sense else None
        self.task = make_task(s.task, s.field)
        self.percept: Percept | None = None
        # for reach tasks: decides from a percept whether the target situation is reached (set by the agent)
        self.is_reached: Callable[[Percept], bool] | None = None
        self.tracker = WorldTracker(self.world)  # keyframe + inputs: what a saved learner file needs
        self.last: Step | None = None  # the last Step returned (its percept is what the agent acts on next)

    @property
    def snapshot(self) -> WorldSnapshot:
        return self.world.snapshot

    def reset(self, robot: Pose | None = None, ball: tuple[float, float] | None = None) -> Step:
        """Start a trial: new placement, the task's clock and the lost-object memory reset."""
        snap = self.world.reset(robot, ball)
        self.task.reset(snap)
        if self.senses is not None:
            self.senses.reset_memory()
            self.percept = self.senses.observe(snap)
        self.tracker.reset()
        self.last = Step(snap, self.percept, Outcome(0.0, False))
        return self.last

    def step(self, torques: np.ndarray | tuple[float, float]) -> Step:
        """One control period: physics, then the cameras and features, then the task's verdict."""
        snap = self.world.step(torques)
        self.tracker.step(torques)
        if self.senses is not None:
            self.percept = self.senses.observe(snap)
        reached = self.is_reached is not None and self.percept is not None and self.is_reached(self.percept)
        self.last = Step(snap, self.percept, self.task.evaluate(snap, reached))
        return self.last

    def request(self, command: object) -> None:
        """Queue a change of the world or the senses (checked now; UserError if invalid)."""
        if isinstance(command, SetCameraNoise):
            if self.senses is not None:
                self.senses.set_noise(command)
        elif isinstance(command, wc.WorldCommand):
            self.world.request(command)
            self.tracker.request(command)
        else:
            raise TypeError(f"unknown command {command!r}")
