"""Rendered images seen by the colour vision match the projected truth (3.14 features)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from helpers import omni, perspective, snapshot

from lab.sense.config import VisionConfig
from lab.sense.vision import ColorDetector, color_ranges


def _detect(cam, s, ball=True):
    det = ColorDetector(VisionConfig(), color_ranges(VisionConfig(), "blue", ball), (cam.height, cam.width))
    return det.detect(cam.render(s))


def test_ball_image_diameter_is_f_D_over_Z_at_the_projected_centre():
    cam = perspective(hfov_deg=65.0, vfov_deg=0.0, tilt_deg=0.0, height=0.1, forward=0.0)
    for dist in (1.0, 1.5, 2.0):
        s = snapshot(-2.0, 0.3, 0.0, ball=(-2.0 + dist, 0.3 + 0.2 * dist))
        uv, z = cam.project(np.array([[s.ball[0], s.ball[1], 0.1]]), s)
        b = _detect(cam, s)["ball"]
        assert b.seen
        assert b.cx == pytest.approx(uv[0, 0], abs=0.3) and b.cy == pytest.approx(uv[0, 1], abs=0.3)
        diameter = 2 * math.sqrt(b.area / math.pi)
        assert diameter == pytest.approx(cam.fx * 0.2 / z[0], abs=1.0)


def test_goal_centroid_and_area_match_the_projected_goal_face():
    # head on, level camera: the goal region is the frame (posts + crossbar) minus the goal's floor patch
    cam = perspective(hfov_deg=65.0, vfov_deg=0.0, tilt_deg=0.0, height=0.3, forward=0.0)
    s = snapshot(-0.5, 0.0, 0.0)
    hx, gw, pw, gh, gd = 2.5, 0.75, 0.06, 0.6, 0.4
    frame = np.array([[hx, gw + pw, 0], [hx, -gw - pw, 0], [hx, -gw - pw, gh], [hx, gw + pw, gh]])
    floor = np.array([[hx, gw, 0], [hx, -gw, 0], [hx + gd, -gw, 0], [hx + gd, gw, 0]])

    def area_centroid(poly):
        x, y = poly[:, 0], poly[:, 1]
        x1, y1 = np.roll(x, -1), np.roll(y, -1)
        cross = x * y1 - x1 * y
        a = cross.sum() / 2
        return a, np.array([((x + x1) * cross).sum(), ((y + y1) * cross).sum()]) / (6 * a)

    af, cf = area_centroid(cam.project(frame, s)[0])
    ap, cp = area_centroid(cam.project(floor, s)[0])
    af, ap = abs(af), abs(ap)
    area = af - ap
    centre = (af * cf - ap * cp) / area
    g = _detect(cam, s, ball=False)["goal"]
    assert g.seen
    assert g.area == pytest.approx(area, rel=0.04)
    assert g.cx == pytest.approx(centre[0], abs=0.5) and g.cy == pytest.approx(centre[1], abs=0.5)
    assert g.mu11 == pytest.approx(0.0, abs=0.02 * math.sqrt(g.mu20 * g.mu02))  # frontal: no inclination


def test_omni_sees_the_goal_ahead_and_the_ball_to_the_left():
    cam = omni()
    s = snapshot(0.0, 0.0, 0.0, ball=(0.0, 1.0))
    blobs = _detect(cam, s)
    c = (cam.width - 1) / 2
    assert blobs["goal"].seen and blobs["ball"].seen
    assert abs(blobs["goal"].cx - c) < 1.0 and blobs["goal"].cy < c - 40  # ahead = up, far = near the rim
    uv = cam.project(np.array([[0.0, 1.0, 0.1]]), s)[0]
    assert blobs["ball"].cx == pytest.approx(uv[0], abs=0.5) and blobs["ball"].cy == pytest.approx(uv[1], abs=0.5)
    assert blobs["ball"].cx < c - 20


def test_goal_hidden_behind_the_camera_is_not_seen():
    cam = perspective()
    assert not _detect(cam, snapshot(0.0, 0.0, math.pi), ball=False)["goal"].seen


def test_near_plane_clipping_keeps_a_wall_in_front_of_the_robot():
    cam = perspective(hfov_deg=65.0, vfov_deg=0.0, tilt_deg=10.0)
    # robot's front 3 cm from the side wall, facing it: the wall fills the top of the view, no sky below it
    img = cam.render(snapshot(0.0, 1.75 - 0.23, math.pi / 2))
    assert (img[: cam.height // 3] == (222, 222, 222)).all(axis=-1).mean() > 0.9


def test_ball_at_the_robots_front_drops_out_of_the_bottom_of_the_image():
    cam = perspective()  # 35 x 30 deg, tilted down 23.5 deg (4.3.1)
    front = 0.2 + 0.1  # ball touching the robot's front face
    ys = [_detect(cam, snapshot(0.0, 0.0, 0.0, ball=(x, 0.0)))["ball"].cy for x in (1.0, 0.7, 0.5)]
    assert ys == sorted(ys) and ys[-1] > 80  # coming closer, the ball moves down the image
    touching = _detect(cam, snapshot(0.0, 0.0, 0.0, ball=(front, 0.0)))["ball"]
    assert not touching.seen  # below the field of view, as on the real robot (Fig. 3.19 (2))


def test_vision_on_palette_indices_equals_vision_on_the_rgb_image():
    """A noise-free frame is read from its palette indices (ColorDetector.detect_index): the same blobs as
    converting its RGB image to HSV and thresholding it, for both cameras and both goal colours."""
    from helpers import FieldConfig, build_field

    from lab.sense.camera import PALETTE, OmniCamera, PerspectiveCamera
    from lab.sense.config import OmniConfig, PerspectiveConfig

    rng = np.random.default_rng(4)
    for color in ("blue", "yellow"):
        geometry = build_field(FieldConfig(goal_color=color))
        for cam in (PerspectiveCamera(PerspectiveConfig(), geometry, color), OmniCamera(OmniConfig(), geometry, color)):
            det = ColorDetector(VisionConfig(), color_ranges(VisionConfig(), color, True), (cam.height, cam.width),
                                PALETTE)
            seen = 0
            for _ in range(100):
                s = snapshot(rng.uniform(-2.2, 2.2), rng.uniform(-1.4, 1.4), rng.uniform(-math.pi, math.pi),
                             ball=(rng.uniform(-2.3, 2.3), rng.uniform(-1.5, 1.5)))
                index = cam.render_index(s, new=True)
                rgb = cam.render(s, new=True)
                assert np.array_equal(PALETTE[index], rgb)
                a, b = det.detect_index(index), det.detect(rgb)
                assert a == b
                seen += a["goal"].seen + a["ball"].seen
            assert seen >= 10  # the poses do show the objects (the narrow perspective view least often)
