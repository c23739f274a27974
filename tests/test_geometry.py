"""Camera geometry against hand computation."""

from __future__ import annotations

import math

import numpy as np
import pytest
from helpers import omni, perspective, snapshot


def test_pinhole_projects_points_as_computed_by_hand():
    # 90 deg horizontal fov at 160 px: f = 80 px; no tilt; optical centre 0.3 m above the robot's centre
    cam = perspective(hfov_deg=90.0, vfov_deg=0.0, tilt_deg=0.0, height=0.3, forward=0.0)
    assert cam.fx == pytest.approx(80.0) and cam.fy == pytest.approx(80.0)
    pts = np.array([[2.0, 0.0, 0.3], [2.0, -1.0, 0.3], [2.0, 0.0, 0.1], [4.0, 1.0, 0.5]])
    uv, z = cam.project(pts, snapshot())
    np.testing.assert_allclose(z, [2.0, 2.0, 2.0, 4.0])
    np.testing.assert_allclose(uv, [[79.5, 59.5],  # straight ahead: the image centre
                                    [119.5, 59.5],  # 1 m right at 2 m: +f/2
                                    [79.5, 67.5],  # 0.2 m below at 2 m: +f*0.1
                                    [59.5, 55.5]])  # 1 m left, 0.2 m up at 4 m


def test_pinhole_follows_the_robot_pose_and_tilt():
    cam = perspective(hfov_deg=90.0, vfov_deg=0.0, tilt_deg=30.0, height=0.3, forward=0.1)
    # robot at (1, 2) facing +y; the optical axis points 30 deg down from the camera at (1, 2.1, 0.3)
    s = snapshot(1.0, 2.0, math.pi / 2)
    d = 0.6  # along the axis: down by 0.3 at 0.5196 ahead
    on_axis = np.array([[1.0, 2.1 + d * math.cos(math.radians(30)), 0.3 - d * math.sin(math.radians(30))]])
    uv, z = cam.project(on_axis, s)
    np.testing.assert_allclose(uv, [[79.5, 59.5]], atol=1e-9)
    assert z[0] == pytest.approx(d)
    # the horizon row: cy - f tan(tilt)
    assert cam.horizon_row == pytest.approx(59.5 - 80 * math.tan(math.radians(30)))


def test_non_square_pixels_from_the_two_fields_of_view():
    cam = perspective(hfov_deg=35.0, vfov_deg=30.0)
    assert cam.fx == pytest.approx(80 / math.tan(math.radians(17.5)))
    assert cam.fy == pytest.approx(60 / math.tan(math.radians(15.0)))


def test_omni_is_equidistant_with_heading_up():
    cam = omni(size_px=160, height=0.5, max_angle_deg=100.0)
    k = 80 / math.radians(100)  # pixels per radian
    s = snapshot(0.0, 0.0, 0.0)
    # a floor point 0.5 m ahead: 45 deg from the vertical, straight up in the image
    uv = cam.project(np.array([[0.5, 0.0, 0.0], [0.0, 0.5, 0.0], [-1.0, 0.0, 0.5]]), s)
    c = 79.5
    np.testing.assert_allclose(uv[0], [c, c - k * math.pi / 4])
    np.testing.assert_allclose(uv[1], [c - k * math.pi / 4, c])  # to the left: image left
    np.testing.assert_allclose(uv[2], [c, c + k * math.pi / 2])  # behind, at mirror height: the horizon ring
