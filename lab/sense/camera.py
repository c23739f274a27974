"""The robot's cameras, rendered with OpenCV into reused RGB buffers.

Both cameras draw with a painter's order that is exact for this field (the viewer is always inside the
walled field): floor and lines, the goal's coloured faces, the white walls (always in front of the goal box
when both are on a ray), then the ball. The static scene is built once; a frame transforms its vertices in
one matrix product, clips them at the near plane (perspective) and fills the walls (which never overlap in
the image) in one call; the goal's faces overlap, so each is filled on its own (cv2.fillPoly with several
polygons fills by the even-odd rule).

* :class:`PerspectiveCamera` -- a pinhole camera at the robot's front, tilted down (4.3.1: 35 x 30 deg,
  23.5 deg; 3.12.1: 65 deg horizontal). The camera has no roll, so the horizon is a fixed row of the image.
* :class:`OmniCamera` -- a 360 deg view of a downward mirror above the robot, modelled as an equidistant
  fisheye looking straight down, the robot's heading up and its left on the image's left.
"""

from __future__ import annotations

import math

import cv2
import numpy as np

from lab.sense.config import OmniConfig, PerspectiveConfig
from lab.world.field import FieldGeometry
from lab.world.physics import WorldSnapshot

FLOOR = (34, 139, 34)
LINE = (240, 240, 240)
WALL = (222, 222, 222)
SKY = (88, 88, 100)
BALL = (255, 110, 0)
BODY = (40, 40, 40)
GOAL_COLORS = {"blue": (20, 60, 230), "yellow": (235, 205, 20)}
SHIFT = 4  # sub-pixel bits of the drawing coordinates
ONE = 1 << SHIFT
_LIMIT = 1e5  # drawing coordinates are clamped to +-this many pixels


_NEXT = np.array([1, 2, 3, 0])
_UNIT_CIRCLE = np.stack([np.cos(np.linspace(0, 2 * np.pi, 48, endpoint=False)),
                         np.sin(np.linspace(0, 2 * np.pi, 48, endpoint=False))], axis=1)


def _to_draw(uv: np.ndarray) -> np.ndarray:
    return np.rint(np.clip(uv, -_LIMIT, _LIMIT) * ONE).astype(np.int32)


def _subdivide(segments: np.ndarray, max_len: float) -> np.ndarray:
    """Cut segments (n, 2, 3) into pieces no longer than max_len, shape (m, 2, 3)."""
    out = []
    for a, b in segments:
        k = max(1, math.ceil(np.linalg.norm(b - a) / max_len))
        t = np.linspace(0.0, 1.0, k + 1)[:, None]
        pts = a + t * (b - a)
        out.append(np.stack([pts[:-1], pts[1:]], axis=1))
    return np.concatenate(out) if out else np.zeros((0, 2, 3))


def _rot_z(theta: float) -> np.ndarray:
    c, s = math.cos(theta), math.sin(theta)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


class PerspectiveCamera:
    """Pinhole camera fixed to the robot; pixel (u, v) with u to the right, v down, centres at integers."""

    name = "perspective"

    def __init__(self, cfg: PerspectiveConfig, geometry: FieldGeometry, goal_color: str = "blue"):
        self.cfg = cfg
        self.width, self.height = cfg.width_px, cfg.height_px
        self.fx = (self.width / 2) / math.tan(math.radians(cfg.hfov_deg) / 2)
        self.fy = (self.height / 2) / math.tan(math.radians(cfg.vfov_deg) / 2) if cfg.vfov_deg > 0 else self.fx
        self.cx, self.cy = self.width / 2 - 0.5, self.height / 2 - 0.5
        tau = math.radians(cfg.tilt_deg)
        # rows: camera x (right), y (down), z (optical axis), expressed in the robot frame (x fwd, y left, z up)
        self.R_cam = np.array([[0.0, -1.0, 0.0],
                               [-math.sin(tau), 0.0, -math.cos(tau)],
                               [math.cos(tau), 0.0, -math.sin(tau)]])
        self.t_cam = np.array([cfg.forward, 0.0, cfg.height])
        self.goal_color = GOAL_COLORS[goal_color]
        self.n_goal = len(geometry.goal_quads)
        quads = np.concatenate([geometry.goal_quads, geometry.wall_quads])
        self.n_quads = len(quads)
        # Floor lines are cut into pieces shorter than the nearest visible floor depth minus the near plane:
        # a piece reaching behind the near plane then lies wholly below the image and is dropped unclipped.
        pieces = _subdivide(geometry.line_segments, max(0.05, self.min_floor_depth(tau) - cfg.near - 0.01))
        self.n_lines = len(pieces)
        self.static = np.concatenate([quads.reshape(-1, 3), pieces.reshape(-1, 3)])  # transformed per frame
        self.f = np.array([self.fx, self.fy])
        self.c = np.array([self.cx, self.cy])
        # polygons reaching beyond the guard band are cut to it before filling (see _guard_clip)
        self._guard_radius = 1.5 * max(self.width, self.height)
        g = self._guard_radius
        self._guard = np.array([[self.cx - g, self.cy - g], [self.cx + g, self.cy - g],
                                [self.cx + g, self.cy + g], [self.cx - g, self.cy + g]], np.float32)
        self.goal_line_x = geometry.goal_mouth[0]
        self.base = np.empty((self.height, self.width, 3), np.uint8)
        self.base[:] = FLOOR
        v_h = self.cy - self.fy * math.tan(tau)  # the horizon's row
        n_sky = int(min(max(math.floor(v_h) + 1, 0), self.height))
        self.base[:n_sky] = SKY
        self.horizon_row = v_h
        self.image = self.base.copy()

    # -- geometry ----------------------------------------------------------------------------------------
    def min_floor_depth(self, tau: float) -> float:
        """Depth of the nearest floor point the image shows (its bottom edge); inf if it shows no floor."""
        yb = (self.height / 2) / self.fy
        down = math.cos(tau) * yb + math.sin(tau)
        return self.cfg.height / down if down > 0 else 1e3

    def world_to_camera(self, robot_x: float, robot_y: float, heading: float) -> tuple[np.ndarray, np.ndarray]:
        """(M, m0) with p_cam = M p_world + m0 for a robot pose."""
        c, s = math.cos(heading), math.sin(heading)
        # world -> robot: p_r = Rz(-heading) (p - robot); robot -> camera: p_c = R_cam (p_r - t_cam)
        rz = np.array([[c, s, 0.0], [-s, c, 0.0], [0.0, 0.0, 1.0]])
        M = self.R_cam @ rz
        m0 = -(M @ np.array([robot_x, robot_y, 0.0]) + self.R_cam @ self.t_cam)
        return M, m0

    def project(self, points: np.ndarray, snapshot: WorldSnapshot) -> tuple[np.ndarray, np.ndarray]:
        """World points (n, 3) -> pixel coordinates (n, 2) and depth z (n,) along the optical axis."""
        p = snapshot.robot
        M, m0 = self.world_to_camera(p.x, p.y, p.heading)
        c = np.asarray(points, float).reshape(-1, 3) @ M.T + m0
        z = c[:, 2]
        with np.errstate(divide="ignore", invalid="ignore"):
            uv = np.stack([self.cx + self.fx * c[:, 0] / z, self.cy + self.fy * c[:, 1] / z], axis=1)
        return uv, z

    def _polygons(self, qa: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Clip quads (q, 4, 3) in camera coordinates at z = near (Sutherland-Hodgman, one plane, vectorised).

        Edge i (a -> b) yields two slots: a if a is in front, and the crossing point if the edge crosses the
        plane. A convex quad's dropped slots all lie between its exit and entry crossings, so each is filled
        with the entry point E: every polygon keeps 8 vertices (some repeated) and all polygons of a colour
        can be drawn in one call. Returns pixel coordinates (q, 8, 2), which slots are genuine vertices
        (q, 8), and which quads have any part in front of the near plane (q,).
        """
        near = self.cfg.near
        qb = qa[:, _NEXT]
        za, zb = qa[..., 2], qb[..., 2]
        ina, inb = za >= near, zb >= near
        cross = ina != inb
        t = np.divide(near - za, zb - za, out=np.zeros_like(za), where=cross)
        inter = qa + t[..., None] * (qb - qa)
        entry = (inter * (inb & ~ina)[..., None]).sum(axis=1)  # (q, 3): the out -> in crossing
        pts = np.empty((qa.shape[0], 4, 2, 3))
        pts[:, :, 0] = np.where(ina[..., None], qa, entry[:, None])
        pts[:, :, 1] = np.where(cross[..., None], inter, pts[:, :, 0])
        pts = pts.reshape(-1, 8, 3)
        uv = pts[..., :2] / np.maximum(pts[..., 2:3], near) * self.f + self.c
        keep = np.stack([ina, cross], axis=2).reshape(-1, 8)
        return uv, keep, ina.any(axis=1)

    def _guard_clip(self, uv: np.ndarray) -> np.ndarray | None:
        """A convex polygon reaching far outside the image, cut to a guard band around it (filling cost
        grows with a polygon's extent); None if it misses the band."""
        area, inter = cv2.intersectConvexConvex(uv.astype(np.float32), self._guard)
        if inter is None:  # no overlap, or a degenerate polygon (repeated vertex): fill it as it is
            return None if area == 0 else _to_draw(uv)
        return _to_draw(inter.reshape(-1, 2))

    # -- rendering -------------------------------------------------------------------------------------
    def render(self, snapshot: WorldSnapshot) -> np.ndarray:
        """Draw the view from the robot's pose into the camera's buffer and return it (RGB, uint8)."""
        img = self.image
        np.copyto(img, self.base)
        p = snapshot.robot
        M, m0 = self.world_to_camera(p.x, p.y, p.heading)
        cam = self.static @ M.T + m0
        ng, nq = self.n_goal, self.n_quads
        if self.n_lines:
            seg = cam[4 * nq:].reshape(-1, 2, 3)
            seg = seg[(seg[:, :, 2] >= self.cfg.near).all(axis=1)]
            cv2.polylines(img, _to_draw(seg[..., :2] / seg[..., 2:3] * self.f + self.c), False, LINE, 1,
                          cv2.LINE_8, SHIFT)
        uv, keep, vis = self._polygons(cam[: 4 * nq].reshape(-1, 4, 3))
        d = uv - self.c
        g = self._guard_radius
        vis &= ~((d[..., 0] < -g).all(1) | (d[..., 0] > g).all(1) | (d[..., 1] < -g).all(1) | (d[..., 1] > g).all(1))
        polys: list[np.ndarray | None] = list(_to_draw(uv))
        for i in np.flatnonzero(vis & (np.abs(d) > g).any(axis=(1, 2))):
            polys[i] = self._guard_clip(uv[i][keep[i]])
        for i in np.flatnonzero(vis[:ng]):  # goal faces overlap in the image: one convex fill each
            if polys[i] is not None:
                cv2.fillConvexPoly(img, polys[i], self.goal_color, cv2.LINE_8, SHIFT)
        ball_in_goal = snapshot.ball is not None and snapshot.ball[0] > self.goal_line_x
        if ball_in_goal:
            self._draw_ball(img, snapshot, M, m0)
        walls = [polys[i] for i in np.flatnonzero(vis[ng:]) + ng if polys[i] is not None]
        if walls:  # walls never overlap in the image: one even-odd fill for all
            cv2.fillPoly(img, walls, WALL, cv2.LINE_8, SHIFT)
        if snapshot.ball is not None and not ball_in_goal:
            self._draw_ball(img, snapshot, M, m0)
        return img

    def _draw_ball(self, img: np.ndarray, snapshot: WorldSnapshot, M: np.ndarray, m0: np.ndarray) -> None:
        """The ball as a disc of radius f r / z at its centre's projection (image diameter = f D / Z)."""
        r = snapshot.ball_diameter / 2
        bx, by = snapshot.ball
        X, Y, Z = (M[:, 0] * bx + M[:, 1] * by + M[:, 2] * r + m0).tolist()
        if Z <= max(self.cfg.near, r):
            return
        u, v = self.cx + self.fx * X / Z, self.cy + self.fy * Y / Z
        if not (-_LIMIT < u < _LIMIT and -_LIMIT < v < _LIMIT):
            return
        ax, ay = self.fx * r / Z, self.fy * r / Z
        if abs(ax - ay) < 1e-6:
            cv2.circle(img, (round(u * ONE), round(v * ONE)), round(ax * ONE), BALL, -1, cv2.LINE_8, SHIFT)
        else:  # non-square pixels: an ellipse, as a convex polygon (cv2.ellipse misdraws when clipped)
            cv2.fillConvexPoly(img, _to_draw(_UNIT_CIRCLE * (ax, ay) + (u, v)), BALL, cv2.LINE_8, SHIFT)

    def frustum(self) -> tuple[float, float]:
        """(vertical fov, aspect) for drawing the frustum in 3D."""
        return 2 * math.atan((self.height / 2) / self.fy), self.width / self.height


class OmniCamera:
    """Equidistant fisheye looking down from above the robot: angle phi from the vertical -> radius."""

    name = "omni"

    def __init__(self, cfg: OmniConfig, geometry: FieldGeometry, goal_color: str = "blue",
                 piece: float = 0.25):
        self.cfg = cfg
        self.width = self.height = cfg.size_px
        self.c = cfg.size_px / 2 - 0.5
        self.R = cfg.size_px / 2
        self.phi_max = math.radians(cfg.max_angle_deg)
        self.k = self.R / self.phi_max  # pixels per radian
        self.goal_color = GOAL_COLORS[goal_color]
        self.n_goal = len(geometry.goal_quads)
        # Straight edges curve in the mirror: each quad's outline has its horizontal edges cut into pieces of
        # at most `piece` metres (vertical edges map to radial lines and need no cuts); lines likewise.
        parts = []
        for q in np.concatenate([geometry.goal_quads, geometry.wall_quads]):
            n = max(2, math.ceil(np.linalg.norm(q[1] - q[0]) / piece) + 1)
            s_ = np.linspace(0.0, 1.0, n)[:, None]
            parts.append(np.concatenate([q[0] + s_ * (q[1] - q[0]), q[2] + s_ * (q[3] - q[2])]))
        for a, b in geometry.line_segments:
            n = max(2, math.ceil(np.linalg.norm(b - a) / piece) + 1)
            parts.append(a + np.linspace(0.0, 1.0, n)[:, None] * (b - a))
        bounds = np.cumsum([0] + [len(p) for p in parts])
        self._slices = [slice(int(a), int(b)) for a, b in zip(bounds[:-1], bounds[1:], strict=True)]
        self.n_quads = self.n_goal + len(geometry.wall_quads)
        self.n_lines = len(geometry.line_segments)
        self.static = np.concatenate(parts) if parts else np.zeros((0, 3))
        self.goal_line_x = geometry.goal_mouth[0]
        yy, xx = np.mgrid[0:self.height, 0:self.width]
        rr = np.hypot(xx - self.c, yy - self.c)
        self.base = np.empty((self.height, self.width, 3), np.uint8)
        self.base[:] = SKY
        self.base[rr <= self.k * math.pi / 2] = FLOOR  # rays below the horizon see the floor
        self.body_px = self.k * math.atan2(cfg.body_radius, cfg.height)
        self._centre = (round(self.c * ONE), round(self.c * ONE))
        self._body = round(self.body_px * ONE)
        self.image = self.base.copy()

    def pixel(self, p_robot: np.ndarray) -> np.ndarray:
        """Robot-frame points (..., 3) -> pixel coordinates (..., 2): radius k * phi, bearing from up."""
        x, y, z = p_robot[..., 0], p_robot[..., 1], p_robot[..., 2]
        d = np.hypot(x, y) + 1e-12
        r = self.k * np.arctan2(d, self.cfg.height - z) / d
        out = np.empty(p_robot.shape[:-1] + (2,))
        out[..., 0] = self.c - r * y
        out[..., 1] = self.c - r * x
        return out

    def _to_robot(self, snapshot: WorldSnapshot) -> tuple[np.ndarray, np.ndarray]:
        p = snapshot.robot
        rz = _rot_z(-p.heading)
        return rz, -(rz @ np.array([p.x, p.y, 0.0]))

    def project(self, points: np.ndarray, snapshot: WorldSnapshot) -> np.ndarray:
        """World points (n, 3) -> pixel coordinates (n, 2)."""
        rz, t = self._to_robot(snapshot)
        return self.pixel(np.asarray(points, float).reshape(-1, 3) @ rz.T + t)

    def render(self, snapshot: WorldSnapshot) -> np.ndarray:
        """Draw the mirror view around the robot into the camera's buffer and return it (RGB, uint8)."""
        img = self.image
        np.copyto(img, self.base)
        rz, t = self._to_robot(snapshot)
        uv = (self.pixel(self.static @ rz.T + t) * ONE + 0.5).astype(np.int32)  # bounded: no clipping needed
        polys = [uv[sl] for sl in self._slices]
        ng, nq = self.n_goal, self.n_quads
        if self.n_lines:
            cv2.polylines(img, polys[nq:], False, LINE, 1, cv2.LINE_8, SHIFT)
        for poly in polys[:ng]:  # goal faces overlap in the image: fill each on its own
            cv2.fillPoly(img, [poly], self.goal_color, cv2.LINE_8, SHIFT)
        ball_in_goal = snapshot.ball is not None and snapshot.ball[0] > self.goal_line_x
        if ball_in_goal:
            self._draw_ball(img, snapshot, rz, t)
        cv2.fillPoly(img, polys[ng:nq], WALL, cv2.LINE_8, SHIFT)
        if snapshot.ball is not None and not ball_in_goal:
            self._draw_ball(img, snapshot, rz, t)
        cv2.circle(img, self._centre, self._body, BODY, -1, cv2.LINE_8, SHIFT)
        return img

    def _draw_ball(self, img: np.ndarray, snapshot: WorldSnapshot, rz: np.ndarray, t: np.ndarray) -> None:
        """The ball as a disc of its angular radius asin(r / distance) at its centre's image."""
        r = snapshot.ball_diameter / 2
        bx, by = snapshot.ball
        x, y = (rz[0, 0] * bx + rz[0, 1] * by + t[0]), (rz[1, 0] * bx + rz[1, 1] * by + t[1])
        d = math.hypot(x, y) + 1e-12
        dz = self.cfg.height - r
        alpha = math.asin(min(1.0, r / math.sqrt(d * d + dz * dz)))
        k = self.k * math.atan2(d, dz) / d
        u, v = self.c - k * y, self.c - k * x
        cv2.circle(img, (round(u * ONE), round(v * ONE)), round(self.k * alpha * ONE), BALL, -1, cv2.LINE_8,
                   SHIFT)
