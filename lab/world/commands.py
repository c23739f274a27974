"""Changes to the world requested while it runs; :meth:`lab.world.physics.World.request` queues them and
the next step applies them at its boundary, so the physics is never changed mid-step."""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class MoveBall:
    """Put the ball at (x, y) (m), at rest."""

    x: float
    y: float


@dataclass(frozen=True)
class MoveRobot:
    """Put the robot at (x, y) (m) with a heading (rad), at rest."""

    x: float
    y: float
    heading: float


@dataclass(frozen=True)
class SetBallDiameter:
    """Change the ball's diameter (m), as Fig. 3.9 doubles it during a run."""

    diameter: float


@dataclass(frozen=True)
class SetFriction:
    """Change the ball's rolling friction coefficient."""

    rolling_friction: float


@dataclass(frozen=True)
class SetMotorNoise:
    """Change the relative noise of the wheel torques."""

    motor_sigma: float


WorldCommand = MoveBall | MoveRobot | SetBallDiameter | SetFriction | SetMotorNoise
