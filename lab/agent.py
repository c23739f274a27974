"""The interface between the run loop and whatever controls the robot (a learner or a script).

Learners never hold the environment (dopamine / acme style): the loop owns the :class:`~lab.sim.Simulation`
and calls, for each trial::

    step = sim.reset();            agent.begin_trial(step)
    while not step.outcome.done:   step = sim.step(agent.act(step))
    agent.end_trial(step)

``act`` receives the result of the previous command (snapshot, percept, reward) -- the place to learn --
and returns the next wheel torques. The same agent runs headless (``lab run``) and live (``lab serve``).
Each experiment module provides ``make_agent(scenario, rng) -> Agent``.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from typing import Any, Protocol, runtime_checkable

import numpy as np

from lab.errors import UserError
from lab.sim import Simulation, Step


@dataclass(frozen=True)
class SetExploration:
    """Agent command: probability of a random action instead of the greedy one (1 - the "rate of optimal
    action" of 3.12.2)."""

    epsilon: float

    def checked(self) -> float:
        """The rate as a float in [0, 1], or a UserError naming the value (one check for the runtime and agents)."""
        e = self.epsilon
        if isinstance(e, bool) or not isinstance(e, (int, float)) or not 0.0 <= e <= 1.0:
            raise UserError(f"exploration rate = {e!r}: must be a number in [0, 1] "
                            "(epsilon: 1 - the rate of optimal action)")
        return float(e)


@dataclass(frozen=True)
class SetTarget:
    """Agent command: a target situation in the bottom layer's space (4.2.6, 5.4).

    ``centroids`` maps "camera/obj" (e.g. "perspective/goal") to a normalised image centroid (x, y) in
    [0, 1]^2; with ``from_current`` the agent reads the target from the current percept instead.
    """

    centroids: Mapping[str, tuple[float, float]] = field(default_factory=dict)
    from_current: bool = False


def target_centroid(key: str, xy: object) -> tuple[float, float]:
    """One centroid of a :class:`SetTarget` as (x, y) in [0, 1]^2; UserError naming the key and the value."""
    try:
        x, y = (float(v) for v in xy)  # type: ignore[union-attr]
    except (TypeError, ValueError):
        raise UserError(f"target {key} = {xy!r}: must be a pair of numbers x, y in [0, 1]") from None
    if not (0.0 <= x <= 1.0 and 0.0 <= y <= 1.0):
        raise UserError(f"target {key} = ({x:g}, {y:g}): x and y must be in [0, 1]")
    return x, y


@dataclass(frozen=True)
class ClearTarget:
    """Agent command: drop the target situation (back to exploring)."""


@runtime_checkable
class Agent(Protocol):
    """What the loop needs from a controller."""

    name: str

    def begin_trial(self, step: Step) -> None: ...

    def act(self, step: Step) -> np.ndarray: ...

    def end_trial(self, step: Step) -> None: ...

    def snapshot(self) -> Any:
        """A frozen, read-only picture of the agent's state for the dashboard and the recorder."""
        ...

    def handle(self, command: object) -> bool:
        """Apply an agent-level command (exploration rate, target situation...); False if not understood.
        Raise lab.errors.UserError for a bad value; nothing learned may be lost."""
        ...

    def save(self) -> dict[str, Any]: ...

    def restore(self, state: dict[str, Any]) -> None: ...


def run_trial(sim: Simulation, agent: Agent, trial: int = 0, max_steps: int | None = None,
              on_step: Callable[[Step, int], None] | None = None) -> tuple[Step, int]:
    """One trial from a fresh placement to the task's end (or max_steps); returns the last step and length."""
    step = sim.reset()
    agent.begin_trial(step)
    n = 0
    while not step.outcome.done and (max_steps is None or n < max_steps):
        step = sim.step(agent.act(step))
        n += 1
        if on_step is not None:
            on_step(step, trial)
    agent.end_trial(step)
    return step, n
