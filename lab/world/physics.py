"""The simulated field in pymunk: walls, a goal with a goal-mouth sensor, a rolling ball and a PWS robot.

The robot is a box driven by two wheels at +-track/2 from its centre (Power Wheeled Steering). A torque
command u in [-1, 1] per wheel becomes a wheel force of a DC motor, F = k (u v_max - v_wheel), applied at
the wheel's offset; lateral grip removes the sideways velocity so the robot does not slide. The ball rolls
with Coulomb rolling friction (a pivot joint to the floor with a force limit, computed inside pymunk).

Time is fixed: one :meth:`World.step` is one control period (30 ms by default) made of fixed substeps.
Changes requested while running (:mod:`lab.world.commands`) are applied at the next step boundary.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, replace

import numpy as np
import pymunk

from lab.errors import UserError
from lab.world import commands as cmd
from lab.world.config import BallConfig, FieldConfig, PhysicsConfig, PlacementConfig, RobotConfig
from lab.world.field import FieldGeometry, build_field

ROBOT, BALL, WALL, GOAL_SENSOR = 1, 2, 3, 4
G = 9.81


@dataclass(frozen=True)
class Pose:
    """A planar pose: position (m) and heading (rad, counter-clockwise from +x)."""

    x: float
    y: float
    heading: float


@dataclass(frozen=True)
class WorldSnapshot:
    """A frozen picture of the world after a step, for everything that only reads (cameras, dashboard)."""

    step: int
    time: float
    robot: Pose
    robot_velocity: tuple[float, float, float]  # vx, vy (m/s, world), omega (rad/s)
    ball: tuple[float, float] | None  # ball centre (m) or None when the scenario has no ball
    ball_velocity: tuple[float, float]
    ball_diameter: float
    rolling_friction: float
    torques: tuple[float, float]  # the command executed during the last step (after motor noise)
    events: tuple[str, ...]  # what happened during the last step: goal, touch, moved-ball, ...


COLLISION_SLOP = 0.002  # m: the overlap of two shapes the solver leaves uncorrected


class World:
    """The physics of one field. Owned by one loop; others read :attr:`snapshot`."""

    def __init__(self, field: FieldConfig, robot: RobotConfig, ball: BallConfig, physics: PhysicsConfig,
                 placement: PlacementConfig, rng: np.random.Generator, motor_sigma: float = 0.0):
        self.field_cfg, self.robot_cfg, self.ball_cfg = field, robot, ball
        self.physics_cfg, self.placement = physics, placement
        self.geometry: FieldGeometry = build_field(field)
        self.rng = rng
        self.motor_sigma = motor_sigma
        self.dt = physics.control_period / physics.substeps
        self._pending: list[cmd.WorldCommand] = []
        self._events: list[str] = []
        self._build_space()
        self.step_count = 0
        self.time = 0.0
        self._torques = (0.0, 0.0)
        self.snapshot = self._snapshot()

    # -- construction ---------------------------------------------------------------------------------
    def _build_space(self) -> None:
        s = pymunk.Space()
        s.gravity = (0.0, 0.0)
        s.iterations = 10
        # pymunk's default slop (0.1) is scaled for pixels; in metres it let the robot sink 10 cm into a wall
        # uncorrected, and a robot that had sunk past a goal post's corner stayed wedged there for good
        s.collision_slop = COLLISION_SLOP
        self.space = s
        for a, b in self.geometry.wall_segments:
            seg = pymunk.Segment(s.static_body, tuple(a), tuple(b), 0.01)
            seg.elasticity, seg.friction, seg.collision_type = 0.5, 0.5, WALL
            s.add(seg)
        rc = self.robot_cfg
        self.robot_body = pymunk.Body(rc.mass, pymunk.moment_for_box(rc.mass, (rc.length, rc.width)))
        self.robot_shape = pymunk.Poly.create_box(self.robot_body, (rc.length, rc.width), radius=0.005)
        self.robot_shape.friction, self.robot_shape.elasticity = rc.friction, 0.2
        self.robot_shape.collision_type = ROBOT
        s.add(self.robot_body, self.robot_shape)
        self.ball_body = None
        self.ball_shape = None
        self.sensor = None
        self.diameter = self.ball_cfg.diameter
        self.rolling_friction = self.ball_cfg.rolling_friction
        if self.ball_cfg.enabled:
            self._add_ball(self.diameter)
        s.on_collision(BALL, GOAL_SENSOR, begin=self._on_goal)
        s.on_collision(ROBOT, BALL, begin=self._on_touch)

    def _add_ball(self, diameter: float, pos: tuple[float, float] = (0.0, 0.0),
                  vel: tuple[float, float] = (0.0, 0.0)) -> None:
        bc, s = self.ball_cfg, self.space
        r = diameter / 2
        body = pymunk.Body(bc.mass, pymunk.moment_for_circle(bc.mass, 0, r))
        body.position, body.velocity = pos, vel
        shape = pymunk.Circle(body, r)
        shape.elasticity, shape.friction, shape.collision_type = bc.elasticity, 0.3, BALL
        # rolling friction: a pivot to the floor whose force is limited to mu m g (top-down friction)
        pivot = pymunk.PivotJoint(s.static_body, body, (0, 0), (0, 0))
        pivot.max_bias, pivot.max_force = 0.0, self.rolling_friction * bc.mass * G
        gear = pymunk.GearJoint(s.static_body, body, 0.0, 1.0)
        gear.max_bias, gear.max_force = 0.0, 0.5 * bc.mass * G * r
        # the goal-mouth sensor fires when the whole ball is over the goal line
        hx, y0, y1 = self.geometry.goal_mouth
        x0, x1 = hx + diameter, hx + self.field_cfg.goal_depth
        sensor = pymunk.Poly(s.static_body, [(x0, y0), (x1, y0), (x1, y1), (x0, y1)])
        sensor.sensor, sensor.collision_type = True, GOAL_SENSOR
        for old in (self.ball_body, self.ball_shape, *getattr(self, "_ball_joints", ()), self.sensor):
            if old is not None:
                s.remove(old)
        s.add(body, shape, pivot, gear, sensor)
        self.ball_body, self.ball_shape, self._ball_joints, self.sensor = body, shape, (pivot, gear), sensor
        self.diameter = diameter

    def _on_goal(self, arbiter: pymunk.Arbiter, space: pymunk.Space, data: object) -> None:
        self._events.append("goal")

    def _on_touch(self, arbiter: pymunk.Arbiter, space: pymunk.Space, data: object) -> None:
        self._events.append("touch")

    # -- placement and requests -------------------------------------------------------------------------
    def sample_placement(self) -> tuple[Pose, tuple[float, float] | None]:
        """Draw a starting robot pose and ball position from the scenario's ranges (seeded)."""
        p = self.placement
        for _ in range(1000):
            robot = Pose(float(self.rng.uniform(*p.robot_x)), float(self.rng.uniform(*p.robot_y)),
                         math.radians(float(self.rng.uniform(*p.robot_heading_deg))))
            if not self.ball_cfg.enabled:
                return robot, None
            ball = (float(self.rng.uniform(*p.ball_x)), float(self.rng.uniform(*p.ball_y)))
            if math.hypot(ball[0] - robot.x, ball[1] - robot.y) >= p.min_separation:
                return robot, ball
        raise UserError("[placement]: no robot/ball placement satisfies min_separation; widen the ranges")

    def reset(self, robot: Pose | None = None, ball: tuple[float, float] | None = None) -> WorldSnapshot:
        """Start a trial: place robot and ball (drawn from [placement] where not given), zero velocities. A move
        of either requested before the reset and not yet applied is void (the reset places both)."""
        self._pending = [c for c in self._pending if not isinstance(c, (cmd.MoveBall, cmd.MoveRobot))]
        if robot is None or (ball is None and self.ball_cfg.enabled):
            r, b = self.sample_placement()
            robot = robot or r
            ball = ball if ball is not None else b
        self._place_robot(robot)
        if self.ball_body is not None and ball is not None:
            self._place_ball(ball)
        self._torques = (0.0, 0.0)
        self._events = ["reset"]
        self.snapshot = self._snapshot()
        self._events = []
        return self.snapshot

    def request(self, command: cmd.WorldCommand) -> None:
        """Queue a change; it is checked now (UserError if invalid) and applied at the next step boundary."""
        self.validate(command)
        self._pending.append(command)

    def validate(self, c: cmd.WorldCommand) -> None:
        hx, hy = self.field_cfg.length / 2, self.field_cfg.width / 2
        if isinstance(c, (cmd.MoveBall, cmd.MoveRobot)):
            if not (-hx <= c.x <= hx and -hy <= c.y <= hy):
                what = "ball" if isinstance(c, cmd.MoveBall) else "robot"
                raise UserError(f"move {what}: position ({c.x:.2f}, {c.y:.2f}) is outside the field "
                                f"x in [{-hx:g}, {hx:g}], y in [{-hy:g}, {hy:g}]")
            if isinstance(c, cmd.MoveBall) and self.ball_body is None:
                raise UserError("move ball: this scenario has no ball ([ball] enabled = false)")
        elif isinstance(c, cmd.SetBallDiameter):
            if not 0.05 <= c.diameter <= 1.0:
                raise UserError(f"ball diameter = {c.diameter}: must be a number in [0.05, 1] (m)")
            if self.ball_body is None:
                raise UserError("ball diameter: this scenario has no ball ([ball] enabled = false)")
        elif isinstance(c, cmd.SetFriction):
            if not 0.0 <= c.rolling_friction <= 2.0:
                raise UserError(f"rolling friction = {c.rolling_friction}: must be a number in [0, 2]")
        elif isinstance(c, cmd.SetMotorNoise):
            if not 0.0 <= c.motor_sigma <= 2.0:
                raise UserError(f"motor noise = {c.motor_sigma}: must be a number in [0, 2]")
        else:
            raise TypeError(f"not a world command: {c!r}")

    def _apply(self, c: cmd.WorldCommand) -> None:
        if isinstance(c, cmd.MoveBall):
            self._place_ball((c.x, c.y))
            self._events.append("moved-ball")
        elif isinstance(c, cmd.MoveRobot):
            self._place_robot(Pose(c.x, c.y, c.heading))
            self._events.append("moved-robot")
        elif isinstance(c, cmd.SetBallDiameter):
            b = self.ball_body
            self._add_ball(c.diameter, tuple(b.position), tuple(b.velocity))
            self._place_ball(tuple(self.ball_body.position), keep_velocity=True)
            self._events.append("ball-diameter")
        elif isinstance(c, cmd.SetFriction):
            self.rolling_friction = c.rolling_friction
            if self.ball_body is not None:
                self._ball_joints[0].max_force = c.rolling_friction * self.ball_cfg.mass * G
            self._events.append("friction")
        elif isinstance(c, cmd.SetMotorNoise):
            self.motor_sigma = c.motor_sigma
            self._events.append("motor-noise")

    def _clamp_inside(self, x: float, y: float, r: float) -> tuple[float, float]:
        hx, hy = self.field_cfg.length / 2 - r, self.field_cfg.width / 2 - r
        return min(max(x, -hx), hx), min(max(y, -hy), hy)

    def _place_robot(self, pose: Pose) -> None:
        rc = self.robot_cfg
        half_diag = 0.5 * math.hypot(rc.length, rc.width)
        x, y = self._clamp_inside(pose.x, pose.y, half_diag)
        b = self.robot_body
        b.position, b.angle = (x, y), pose.heading
        b.velocity, b.angular_velocity = (0.0, 0.0), 0.0
        self.space.reindex_shapes_for_body(b)
        if self.ball_body is not None:  # keep the ball out of the robot
            self._place_ball(tuple(self.ball_body.position), keep_velocity=True)

    def _place_ball(self, pos: tuple[float, float], keep_velocity: bool = False) -> None:
        r = self.diameter / 2
        x, y = self._clamp_inside(pos[0], pos[1], r)
        b = self.ball_body
        # if the ball would overlap the robot, push it out along the line from the robot's centre
        rb = self.robot_body
        local = rb.world_to_local((x, y))
        hl, hw = self.robot_cfg.length / 2 + r + 0.01, self.robot_cfg.width / 2 + r + 0.01
        if abs(local.x) < hl and abs(local.y) < hw:
            sx, sy = (hl - abs(local.x)) / hl, (hw - abs(local.y)) / hw
            if sx < sy:
                local = pymunk.Vec2d(math.copysign(hl, local.x or 1.0), local.y)
            else:
                local = pymunk.Vec2d(local.x, math.copysign(hw, local.y or 1.0))
            x, y = self._clamp_inside(*rb.local_to_world(local), r)
        b.position = (x, y)
        if not keep_velocity:
            b.velocity, b.angular_velocity = (0.0, 0.0), 0.0
        self.space.reindex_shapes_for_body(b)

    # -- stepping ---------------------------------------------------------------------------------------
    def step(self, torques: Sequence[float] | np.ndarray) -> WorldSnapshot:
        """One control period with the wheel torques (left, right), each clipped to [-1, 1]."""
        self._events = []
        for c in self._pending:
            self._apply(c)
        self._pending.clear()
        ul = min(max(float(torques[0]), -1.0), 1.0)
        ur = min(max(float(torques[1]), -1.0), 1.0)
        if self.motor_sigma > 0.0:
            n = self.rng.normal(0.0, self.motor_sigma, 2)
            ul, ur = ul * (1.0 + n[0]), ur * (1.0 + n[1])
        self._torques = (ul, ur)
        rc = self.robot_cfg
        b = self.robot_body
        k, vmax, half, grip, dt = rc.motor_gain, rc.max_speed, rc.track / 2, rc.grip, self.dt
        target_l, target_r = ul * vmax, ur * vmax
        stall = 1.5 * k * vmax
        apply, space_step = b.apply_force_at_local_point, self.space.step
        for _ in range(self.physics_cfg.substeps):
            a = b.angle
            c, s = math.cos(a), math.sin(a)
            vx, vy = b.velocity
            w = b.angular_velocity
            v_fwd = vx * c + vy * s
            v_lat = -vx * s + vy * c
            if grip > 0.0:  # tyres remove the sideways velocity at the axle (non-holonomic constraint)
                v_lat_new = v_lat * (1.0 - grip)
                b.velocity = (v_fwd * c - v_lat_new * s, v_fwd * s + v_lat_new * c)
            fl = min(max(k * (target_l - (v_fwd - w * half)), -stall), stall)
            fr = min(max(k * (target_r - (v_fwd + w * half)), -stall), stall)
            apply((fl, 0.0), (0.0, half))
            apply((fr, 0.0), (0.0, -half))
            space_step(dt)
        self.step_count += 1
        self.time = self.step_count * self.physics_cfg.control_period
        self.snapshot = self._snapshot()
        return self.snapshot

    def _snapshot(self) -> WorldSnapshot:
        b = self.robot_body
        vx, vy = b.velocity
        events = tuple(dict.fromkeys(self._events))  # unique, in order
        if self.ball_body is not None:
            bp, bv = self.ball_body.position, self.ball_body.velocity
            ball, ball_v = (float(bp.x), float(bp.y)), (float(bv.x), float(bv.y))
        else:
            ball, ball_v = None, (0.0, 0.0)
        a, (x, y) = b.angle, b.position
        heading = math.atan2(math.sin(a), math.cos(a))
        return WorldSnapshot(
            step=self.step_count, time=self.time,
            robot=Pose(float(x), float(y), heading),
            robot_velocity=(float(vx), float(vy), float(b.angular_velocity)),
            ball=ball, ball_velocity=ball_v, ball_diameter=self.diameter,
            rolling_friction=self.rolling_friction, torques=self._torques, events=events)

    def with_snapshot(self, **changes: object) -> WorldSnapshot:
        """A copy of the current snapshot with some fields changed (for cameras posed by hand in tests)."""
        return replace(self.snapshot, **changes)
