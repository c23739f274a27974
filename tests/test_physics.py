"""The PWS robot, the ball and the goal sensor in pymunk; changes applied at step boundaries."""

from __future__ import annotations

import math

import numpy as np
import pytest
from helpers import world

from lab.errors import UserError
from lab.world import commands as cmd
from lab.world.actions import PRIMITIVE_NAMES, primitives, torque_grid
from lab.world.physics import Pose


def test_forward_drives_forward():
    w = world()
    w.reset(Pose(-1.0, 0.0, 0.0), (-1.0, 1.5))
    for _ in range(50):
        s = w.step((1.0, 1.0))
    assert s.robot.x > -1.0 + 0.6  # 1.5 s at up to 0.6 m/s
    assert abs(s.robot.y) < 1e-3 and abs(s.robot.heading) < 1e-3
    assert s.robot_velocity[0] == pytest.approx(0.6, abs=0.02)


def test_backward_drives_backward_and_stop_stops():
    w = world()
    w.reset(Pose(0.0, 0.0, 0.0), (-2.0, 1.5))
    for _ in range(30):
        s = w.step((-1.0, -1.0))
    assert s.robot.x < -0.3
    for _ in range(30):
        s = w.step((0.0, 0.0))
    assert math.hypot(*s.robot_velocity[:2]) < 1e-3


@pytest.mark.parametrize("name, turn", [("left-forward", 1), ("right-forward", -1)])
def test_arcs_turn_the_right_way(name, turn):
    w = world()
    w.reset(Pose(-1.0, 0.0, 0.0), (-2.0, 1.5))
    prim = primitives()[PRIMITIVE_NAMES.index(name)]
    for _ in range(20):
        s = w.step(prim)
    assert turn * s.robot.heading > 0.3  # left = counter-clockwise
    assert turn * s.robot.y > 0.02 and s.robot.x > -1.0


def test_no_sideways_sliding_the_arc_has_the_kinematic_radius():
    # PWS kinematics: wheel speeds 0.3 v and v give radius (track / 2) (1 + 0.3) / (1 - 0.3) and omega
    w = world()
    w.reset(Pose(-1.0, 0.0, 0.0), (-2.2, 1.5))
    for _ in range(20):  # reach the steady arc
        w.step((0.3, 1.0))
    omega = 0.7 * 0.6 / 0.30
    n = round(2 * math.pi / omega / 0.03)  # one full circle
    pts = []
    for _ in range(n):
        s = w.step((0.3, 1.0))
        pts.append((s.robot.x, s.robot.y))
        vx, vy, om = s.robot_velocity
        lateral = -vx * math.sin(s.robot.heading) + vy * math.cos(s.robot.heading)
        assert abs(lateral) <= math.hypot(vx, vy) * abs(om) * 0.01 * 1.05  # at most one substep's turn
    pts = np.array(pts)
    radius = np.linalg.norm(pts - pts.mean(axis=0), axis=1)
    assert radius.mean() == pytest.approx(0.15 * 1.3 / 0.7, rel=0.02)
    assert radius.std() < 0.005
    assert s.robot_velocity[2] == pytest.approx(omega, rel=0.02)


def test_ball_pushed_into_the_goal_fires_the_goal_event():
    w = world()
    w.reset(Pose(1.6, 0.0, 0.0), (2.0, 0.0))
    events = []
    for _ in range(150):
        s = w.step((1.0, 1.0))
        events += s.events
        if "goal" in s.events:
            break
    assert "touch" in events and "goal" in events
    assert s.ball[0] > 2.5 + 0.1  # the whole ball is over the goal line


def test_ball_rolls_and_stops_by_friction():
    w = world()
    w.reset(Pose(-2.0, 0.0, 0.0), (0.0, 0.0))
    w.ball_body.velocity = (1.0, 0.0)
    for _ in range(200):
        s = w.step((0.0, 0.0))
    # v^2 / (2 mu g) = 1 / (2 * 0.06 * 9.81) = 0.85 m
    assert s.ball[0] == pytest.approx(0.85, abs=0.1)
    assert abs(s.ball_velocity[0]) < 1e-3


def test_requests_apply_at_the_next_step_boundary():
    w = world()
    w.reset(Pose(0.0, 0.0, 0.0), (1.0, 1.0))
    w.request(cmd.MoveBall(-1.0, -1.0))
    w.request(cmd.MoveRobot(1.0, 0.5, math.pi))
    assert w.snapshot.ball == pytest.approx((1.0, 1.0))  # not yet
    s = w.step((0.0, 0.0))
    assert s.ball == pytest.approx((-1.0, -1.0), abs=1e-6)
    assert (s.robot.x, s.robot.y) == pytest.approx((1.0, 0.5), abs=1e-6)
    assert {"moved-ball", "moved-robot"} <= set(s.events)


def test_a_reset_voids_the_moves_requested_before_it_but_not_other_changes():
    """A trial's placement is the reset's: a ball move queued at the last step of the learning stage must not
    teleport the ball at the first step of the next start (it did, in ch5-robot's task stage)."""
    w = world()
    w.reset(Pose(0.0, 0.0, 0.0), (1.0, 1.0))
    w.request(cmd.MoveBall(-1.0, -1.0))
    w.request(cmd.MoveRobot(1.0, 0.5, math.pi))
    w.request(cmd.SetFriction(0.5))
    w.reset(Pose(-1.0, 0.0, 0.0), (0.5, 0.0))
    s = w.step((0.0, 0.0))
    assert s.ball == pytest.approx((0.5, 0.0), abs=1e-3)
    assert (s.robot.x, s.robot.y) == pytest.approx((-1.0, 0.0), abs=1e-3)
    assert "moved-ball" not in s.events and "moved-robot" not in s.events
    assert "friction" in " ".join(s.events)


def test_ball_diameter_and_friction_change_while_running():
    w = world()
    w.reset(Pose(-1.0, 0.0, 0.0), (0.0, 0.0))
    w.step((1.0, 1.0))
    w.request(cmd.SetBallDiameter(0.4))
    w.request(cmd.SetFriction(0.5))
    s = w.step((1.0, 1.0))
    assert s.ball_diameter == 0.4 and w.ball_shape.radius == pytest.approx(0.2)
    assert s.rolling_friction == 0.5
    for _ in range(100):
        s = w.step((1.0, 1.0))
    assert s.ball[0] > 0.0  # still physical: the robot pushed the bigger ball


def test_a_ball_moved_onto_the_robot_is_pushed_out():
    w = world()
    w.reset(Pose(0.0, 0.0, 0.0), (1.0, 1.0))
    w.request(cmd.MoveBall(0.05, 0.0))
    s = w.step((0.0, 0.0))
    assert s.ball[0] >= 0.2 + 0.1  # in front of the robot's front face


@pytest.mark.parametrize("command", [cmd.MoveBall(9.0, 0.0), cmd.MoveRobot(0.0, -5.0, 0.0),
                                     cmd.SetBallDiameter(3.0), cmd.SetFriction(-1.0)])
def test_invalid_requests_are_refused_and_nothing_changes(command):
    w = world()
    before = w.reset(Pose(0.0, 0.0, 0.0), (1.0, 1.0))
    with pytest.raises(UserError):
        w.request(command)
    s = w.step((0.0, 0.0))
    assert s.ball == before.ball and s.ball_diameter == before.ball_diameter
    assert s.robot == before.robot and s.rolling_friction == before.rolling_friction


def test_torque_grid_and_primitives():
    g = torque_grid(3)
    assert g.shape == (9, 2) and g[0].tolist() == [-1, -1] and g[4].tolist() == [0, 0] and g[8].tolist() == [1, 1]
    assert torque_grid(5).shape == (25, 2)
    p = primitives()
    assert p.shape == (7, 2) and p[PRIMITIVE_NAMES.index("stop")].tolist() == [0, 0]


def test_control_period_is_fixed():
    w = world()
    w.reset()
    for _ in range(10):
        s = w.step((0.5, 0.5))
    assert s.step == 10 and s.time == pytest.approx(0.3)


def _corners(w) -> np.ndarray:
    """The robot body's four corners in the world frame."""
    b, rc = w.robot_body, w.robot_cfg
    local = np.array([[1, 1], [1, -1], [-1, -1], [-1, 1]]) * (rc.length / 2, rc.width / 2)
    c, s = math.cos(b.angle), math.sin(b.angle)
    return np.asarray(b.position) + local @ np.array([[c, s], [-s, c]])


@pytest.mark.parametrize("heading_deg", [0.0, 30.0, 60.0])
def test_a_robot_driven_into_a_wall_does_not_sink_into_it(heading_deg):
    """Contacts are solved to millimetres: a robot pushing a wall at full torque sinks into it by less than 2 cm
    at the impact and rests less than 5 mm deep (pymunk's default slop let it rest 10 cm deep at 60 deg)."""
    w = world()
    wall = w.field_cfg.width / 2 - 0.01 - 0.005  # the side wall's surface less the robot's rounded edge
    w.reset(Pose(-1.0, wall - 0.3, math.radians(90.0 - heading_deg)), (-2.0, -1.0))
    depth = []
    for _ in range(150):
        w.step((1.0, 1.0))
        depth.append(float(_corners(w)[:, 1].max()) - wall)
    assert max(depth) < 0.02 and depth[-1] < 0.005


def test_a_robot_wedged_past_a_goal_post_backs_out():
    """The pose a random walk once jammed in for good (seed 0, step ~92,000): inside the goal box against its
    back, the rear corner sunk 3.5 cm past the right post's corner. Reversing must free it."""
    w = world()
    b = w.robot_body
    b.position, b.angle = (2.685, -0.6506), 0.0222
    w.space.reindex_shapes_for_body(b)
    for _ in range(50):
        s = w.step((-1.0, -1.0))
    assert s.robot.x < 2.685 - 0.5
