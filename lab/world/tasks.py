"""Tasks: what a trial rewards and when it ends (reset, reward, termination), read from world snapshots.

* shoot (3.12.2): reward 1 when the ball enters the goal, -0.1 otherwise; the trial ends on a goal, on the
  time limit, or when the ball is stuck out of play (against a wall, outside the goal mouth, for a while).
* reach (4.3, 5.5): reach a target situation given in feature space; success is decided by the caller
  (the learner's state space defines "at the target"), the task only keeps time.
* explore: free random exploration, never ends.
"""

from __future__ import annotations

from dataclasses import dataclass

from lab.world.config import FieldConfig, TaskConfig
from lab.world.physics import WorldSnapshot


@dataclass(frozen=True)
class Outcome:
    """The task's verdict on one step."""

    reward: float
    done: bool
    result: str = ""  # "goal", "timeout", "stuck", "reached" or "" while running


class Task:
    """Base task: keeps the trial's start time; subclasses decide reward and end."""

    def __init__(self, cfg: TaskConfig, field: FieldConfig):
        self.cfg, self.field = cfg, field
        self.start_time = 0.0

    def reset(self, snapshot: WorldSnapshot) -> None:
        self.start_time = snapshot.time

    def elapsed(self, snapshot: WorldSnapshot) -> float:
        return snapshot.time - self.start_time

    def evaluate(self, snapshot: WorldSnapshot, reached: bool = False) -> Outcome:
        raise NotImplementedError


class ShootTask(Task):
    """Shoot the ball into the goal (3.12.2)."""

    def reset(self, snapshot: WorldSnapshot) -> None:
        super().reset(snapshot)
        self.stuck_since: float | None = None

    def ball_against_wall(self, snapshot: WorldSnapshot) -> bool:
        if snapshot.ball is None:
            return False
        x, y = snapshot.ball
        r = snapshot.ball_diameter / 2
        hx, hy, m = self.field.length / 2, self.field.width / 2, self.cfg.stuck_margin
        in_mouth = abs(y) < self.field.goal_width / 2
        return (abs(y) > hy - r - m) or (x < -hx + r + m) or (x > hx - r - m and not in_mouth)

    def evaluate(self, snapshot: WorldSnapshot, reached: bool = False) -> Outcome:
        c = self.cfg
        if "goal" in snapshot.events:
            return Outcome(c.goal_reward, True, "goal")
        if self.ball_against_wall(snapshot):
            if self.stuck_since is None:
                self.stuck_since = snapshot.time
            elif snapshot.time - self.stuck_since >= c.stuck_time:
                return Outcome(c.step_reward, True, "stuck")
        else:
            self.stuck_since = None
        if self.elapsed(snapshot) >= c.time_limit:
            return Outcome(c.step_reward, True, "timeout")
        return Outcome(c.step_reward, False)


class ReachTask(Task):
    """Reach a target situation within the time limit; `reached` comes from the learner's state space."""

    def evaluate(self, snapshot: WorldSnapshot, reached: bool = False) -> Outcome:
        if reached:
            return Outcome(1.0, True, "reached")
        if self.elapsed(snapshot) >= self.cfg.time_limit:
            return Outcome(0.0, True, "timeout")
        return Outcome(0.0, False)


class ExploreTask(Task):
    """Free random exploration: no reward, no end."""

    def evaluate(self, snapshot: WorldSnapshot, reached: bool = False) -> Outcome:
        return Outcome(0.0, False)


def make_task(cfg: TaskConfig, field: FieldConfig) -> Task:
    return {"shoot": ShootTask, "reach": ReachTask, "explore": ExploreTask}[cfg.kind](cfg, field)
