"""Static geometry of the field, shared by the physics (2D segments) and the cameras (3D quads, lines).

World frame: x toward the goal, y left, z up (m). The goal line is x = length/2; the goal box lies behind it.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from lab.world.config import FieldConfig


@dataclass(frozen=True)
class FieldGeometry:
    """Everything drawn or collided with, as arrays (computed once per field)."""

    wall_segments: np.ndarray  # (n, 2, 2): 2D wall segments for the physics, incl. the goal box
    wall_quads: np.ndarray  # (n, 4, 3): white wall faces seen from inside the field
    goal_quads: np.ndarray  # (n, 4, 3): coloured goal faces: back, sides, posts, crossbar
    line_segments: np.ndarray  # (n, 2, 3): white floor lines
    goal_mouth: tuple[float, float, float]  # (x of the goal line, y_min, y_max)


def _vquad(p0: tuple[float, float], p1: tuple[float, float], z0: float, z1: float) -> np.ndarray:
    """A vertical rectangle over the floor segment p0-p1 from height z0 to z1."""
    return np.array([[p0[0], p0[1], z0], [p1[0], p1[1], z0], [p1[0], p1[1], z1], [p0[0], p0[1], z1]])


def _circle(cx: float, cy: float, r: float, n: int) -> list[tuple[tuple[float, float], tuple[float, float]]]:
    a = np.linspace(0.0, 2 * np.pi, n + 1)
    pts = np.stack([cx + r * np.cos(a), cy + r * np.sin(a)], axis=1)
    return [(tuple(pts[i]), tuple(pts[i + 1])) for i in range(n)]


def build_field(cfg: FieldConfig) -> FieldGeometry:
    """Walls with a gap at the goal mouth, a coloured goal box, and the field lines."""
    hx, hy = cfg.length / 2, cfg.width / 2
    gw, gd, pw = cfg.goal_width / 2, cfg.goal_depth, cfg.post_width
    outer = gw + pw  # the walls meet the posts' outer edges
    h, gh = cfg.wall_height, cfg.goal_height
    # 2D walls, counter-clockwise from the goal line's right part
    segs = [
        ((hx, -hy), (hx, -outer)),
        ((hx, outer), (hx, hy)),
        ((hx, hy), (-hx, hy)),
        ((-hx, hy), (-hx, -hy)),
        ((-hx, -hy), (hx, -hy)),
        # goal box: sides and back
        ((hx, -outer), (hx + gd, -outer)),
        ((hx, outer), (hx + gd, outer)),
        ((hx + gd, -outer), (hx + gd, outer)),
    ]
    walls = [_vquad(a, b, 0.0, h) for a, b in segs[:5]]
    goal = [
        _vquad((hx + gd, -gw), (hx + gd, gw), 0.0, gh),  # back panel
        _vquad((hx, gw), (hx + gd, gw), 0.0, gh),  # left side panel
        _vquad((hx, -gw), (hx + gd, -gw), 0.0, gh),  # right side panel
        _vquad((hx, -outer), (hx, -gw), 0.0, gh),  # right post
        _vquad((hx, gw), (hx, outer), 0.0, gh),  # left post
        _vquad((hx, -outer), (hx, outer), gh - pw, gh),  # crossbar
    ]
    lines: list[tuple[tuple[float, float], tuple[float, float]]] = []
    if cfg.lines:
        m = 0.1  # lines are drawn 0.1 m inside the walls
        corners = [(hx - m, -hy + m), (hx - m, hy - m), (-hx + m, hy - m), (-hx + m, -hy + m)]
        lines += [(corners[i], corners[(i + 1) % 4]) for i in range(4)]
        lines.append(((0.0, -hy + m), (0.0, hy - m)))
        lines += _circle(0.0, 0.0, min(0.5, hy / 3), 24)
        ax, ay = hx - m - 0.5, gw + 0.3  # goal area box in front of the goal
        lines += [((hx - m, -ay), (ax, -ay)), ((ax, -ay), (ax, ay)), ((ax, ay), (hx - m, ay))]
    line_arr = np.array([[[a[0], a[1], 0.0], [b[0], b[1], 0.0]] for a, b in lines]).reshape(-1, 2, 3)
    return FieldGeometry(
        wall_segments=np.array(segs, dtype=float),
        wall_quads=np.array(walls, dtype=float),
        goal_quads=np.array(goal, dtype=float),
        line_segments=line_arr.astype(float),
        goal_mouth=(hx, -gw, gw),
    )
