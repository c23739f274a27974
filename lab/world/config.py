"""Configuration of the simulated field, robot, ball, physics, starting placements and task.

World frame: x toward the goal (the goal line is at x = +length/2), y to the left, z up, metres, radians.
"""

from __future__ import annotations

from dataclasses import dataclass

from lab.config import param


@dataclass(frozen=True)
class FieldConfig:
    """[field]: a walled RoboCup-style field with one goal at +x (sizes in metres)."""

    length: float = param(5.0, "Field length along x between the end walls (m).", lo=2.0, hi=20.0)
    width: float = param(3.5, "Field width along y between the side walls (m).", lo=1.5, hi=20.0)
    wall_height: float = param(0.5, "Height of the white walls (m).", lo=0.1, hi=2.0)
    goal_width: float = param(1.5, "Inner width of the goal mouth between the posts (m).", lo=0.3, hi=5.0)
    goal_height: float = param(0.6, "Height of the crossbar's top edge (m).", lo=0.1, hi=2.0)
    goal_depth: float = param(0.4, "Depth of the goal box behind the goal line (m).", lo=0.1, hi=2.0)
    post_width: float = param(0.06, "Width of the coloured posts and crossbar (m).", lo=0.01, hi=0.3)
    goal_color: str = param("blue", "Colour of the goal (posts, crossbar, inner panels).",
                            choices=("blue", "yellow"))
    lines: bool = param(True, "Draw the white field lines (boundary, centre line and circle, goal area).")

    def check(self) -> str:
        if self.goal_width + 2 * self.post_width >= self.width:
            return f"goal_width = {self.goal_width}: the goal must be narrower than the field width"
        return ""


@dataclass(frozen=True)
class RobotConfig:
    """[robot]: a Power Wheeled Steering (differential drive) robot, a box pushing the ball with its front."""

    length: float = param(0.40, "Body length along its heading (m).", lo=0.1, hi=1.0)
    width: float = param(0.36, "Body width (m).", lo=0.1, hi=1.0)
    mass: float = param(5.0, "Mass (kg).", lo=0.5, hi=100.0)
    track: float = param(0.30, "Distance between the two wheels (m).", lo=0.05, hi=1.0)
    max_speed: float = param(0.6, "Wheel ground speed at torque 1 with no load (m/s).", lo=0.05, hi=5.0)
    motor_gain: float = param(60.0, "Wheel force per unit of speed error, F = k (u v_max - v) (N s/m).",
                              lo=1.0, hi=1000.0)
    grip: float = param(1.0, "Fraction of the sideways velocity the tyres remove each physics step.",
                        lo=0.0, hi=1.0)
    friction: float = param(0.5, "Coulomb friction of the body against the ball and walls.", lo=0.0, hi=2.0)


@dataclass(frozen=True)
class BallConfig:
    """[ball]: an orange ball rolling with friction."""

    enabled: bool = param(True, "Put a ball on the field (chapter 4 sees only the goal).")
    diameter: float = param(0.20, "Diameter (m); Fig. 3.9 doubles it during a run.", lo=0.05, hi=1.0)
    mass: float = param(0.45, "Mass (kg).", lo=0.01, hi=10.0)
    rolling_friction: float = param(0.06, "Rolling friction coefficient: deceleration = mu g.",
                                    lo=0.0, hi=2.0)
    elasticity: float = param(0.5, "Restitution in collisions with walls and robot.", lo=0.0, hi=1.0)


@dataclass(frozen=True)
class PhysicsConfig:
    """[physics]: fixed time steps; wall-clock time never changes the physics."""

    control_period: float = param(0.030, "Control period of one step (s); the thesis samples at 30 ms.",
                                  lo=0.005, hi=0.5)
    substeps: int = param(3, "Physics substeps per control period.", lo=1, hi=50)


@dataclass(frozen=True)
class PlacementConfig:
    """[placement]: ranges the starting poses are drawn from, uniformly and seeded."""

    robot_x: tuple[float, float] = param((-2.0, 1.5), "Range of the robot's starting x (m).")
    robot_y: tuple[float, float] = param((-1.4, 1.4), "Range of the robot's starting y (m).")
    robot_heading_deg: tuple[float, float] = param((-180.0, 180.0), "Range of the starting heading (deg).")
    ball_x: tuple[float, float] = param((-1.5, 1.8), "Range of the ball's starting x (m).")
    ball_y: tuple[float, float] = param((-1.3, 1.3), "Range of the ball's starting y (m).")
    min_separation: float = param(0.5, "Minimum distance between robot and ball centres at start (m).",
                                  lo=0.0, hi=5.0)

    def check(self) -> str:
        for name in ("robot_x", "robot_y", "robot_heading_deg", "ball_x", "ball_y"):
            lo, hi = getattr(self, name)
            if lo > hi:
                return f"{name} = [{lo}, {hi}]: the lower bound must not exceed the upper bound"
        return ""


@dataclass(frozen=True)
class TaskConfig:
    """[task]: what ends a trial and what is rewarded."""

    kind: str = param("explore", "shoot (3.12.2), reach (a target situation, ch. 4/5) or explore (no end).",
                      choices=("shoot", "reach", "explore"))
    goal_reward: float = param(1.0, "Reward when the ball enters the goal (3.12.2).", lo=-100, hi=100)
    step_reward: float = param(-0.1, "Reward otherwise (3.12.2).", lo=-100, hi=100)
    time_limit: float = param(30.0, "Trial time limit (s of simulated time).", lo=0.1, hi=1e6)
    stuck_time: float = param(3.0, "The ball is out of play when it stays this long against a wall (s).",
                              lo=0.1, hi=1e6)
    stuck_margin: float = param(0.05, "Distance from a wall that counts as against it (m).", lo=0.0, hi=1.0)


@dataclass(frozen=True)
class ActionsConfig:
    """[actions]: the action primitives of ch. 3 as torque pairs (left wheel, right wheel)."""

    turn_inner: float = param(0.25, "Torque of the inner wheel on the left/right arcs (outer wheel: 1).",
                              lo=-1.0, hi=1.0)
    backward: float = param(0.7, "Torque magnitude of the backward primitives.", lo=0.0, hi=1.0)
