"""The robot's cameras, rendered with OpenCV into reused RGB buffers.

Both cameras draw with a painter's order that is exact for this field (the viewer is always inside the
walled field): floor and lines, the goal's coloured faces, the white walls (always in front of the goal box
when both are on a ray), then the ball. The static scene is built once; a frame transforms its vertices in
one matrix product, clips them at the near plane (perspective) and fills the walls (which never overlap in
the image) in one call; the goal's faces overlap, so each is filled on its own (cv2.fillPoly with several
polygons fills by the even-odd rule). A camera draws palette indices (one byte per pixel, :data:`PALETTE`);
``render`` gives the RGB image, ``render_index`` the index image (vision reads a noise-free frame from it
without converting colours, see :meth:`lab.sense.vision.ColorDetector.detect_index`).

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

COLORS = {"floor": (34, 139, 34), "line": (240, 240, 240), "wall": (222, 222, 222), "sky": (88, 88, 100),
          "ball": (255, 110, 0), "body": (40, 40, 40), "blue": (20, 60, 230), "yellow": (235, 205, 20)}
GOAL_COLORS = {k: COLORS[k] for k in ("blue", "yellow")}
PALETTE = np.array(list(COLORS.values()), np.uint8)  # (colours, 3): a palette index's RGB
_INDEX = {name: i for i, name in enumerate(COLORS)}
FLOOR, LINE, WALL, SKY, BALL, BODY = (_INDEX[k] for k in ("floor", "line", "wall", "sky", "ball", "body"))
SHIFT = 4  # sub-pixel bits of the drawing coordinates
ONE = 1 << SHIFT
_LIMIT = 1e5  # drawing coordinates are clamped to +-this many pixels


_NEXT = np.array([1, 2, 3, 0])
_UNIT_CIRCLE = np.stack([np.cos(np.linspace(0, 2 * np.pi, 48, endpoint=False)),
                         np.sin(np.linspace(0, 2 * np.pi, 48, endpoint=False))], axis=1)


def _draw16(uv16: np.ndarray) -> np.ndarray:
    """Drawing coordinates (int32, 1/ONE pixels) of points given in 1/ONE pixels, clamped to +-_LIMIT pixels."""
    uv16 = np.minimum(uv16, _LIMIT * ONE)
    np.maximum(uv16, -_LIMIT * ONE, out=uv16)
    return np.rint(uv16, out=uv16).astype(np.int32)


def _near_clip_table() -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """For each pattern of a quad's vertices in front of the near plane (bit i: vertex i), where each of the
    8 slots of its clipped polygon comes from (i: vertex i, 4 + i: the crossing on edge i -> i + 1), which
    slots are genuine vertices, and which edges cross the plane (see PerspectiveCamera._polygons). A plane
    cuts a planar convex quad's outline at most twice, so each pattern has at most one entry edge."""
    src, keep, cross = np.zeros((16, 8), np.intp), np.zeros((16, 8), bool), np.zeros((16, 4), bool)
    for code in range(16):
        ina = [bool(code >> i & 1) for i in range(4)]
        entry = next((4 + i for i in range(4) if not ina[i] and ina[(i + 1) % 4]), 0)
        for i in range(4):
            cross[code, i] = ina[i] != ina[(i + 1) % 4]
            src[code, 2 * i] = i if ina[i] else entry
            src[code, 2 * i + 1] = 4 + i if cross[code, i] else src[code, 2 * i]
            keep[code, 2 * i], keep[code, 2 * i + 1] = ina[i], cross[code, i]
    return src, keep, cross


_CLIP_SRC, _CLIP_KEEP, _CLIP_CROSS = _near_clip_table()
_BITS = np.array([1, 2, 4, 8])


def _subdivide(segments: np.ndarray, max_len: float) -> np.ndarray:
    """Cut segments (n, 2, 3) into pieces no longer than max_len, shape (m, 2, 3)."""
    out = []
    for a, b in segments:
        k = max(1, math.ceil(np.linalg.norm(b - a) / max_len))
        t = np.linspace(0.0, 1.0, k + 1)[:, None]
        pts = a + t * (b - a)
        out.append(np.stack([pts[:-1], pts[1:]], axis=1))
    return np.concatenate(out) if out else np.zeros((0, 2, 3))


def _rgb(index: np.ndarray, out: np.ndarray | None = None) -> np.ndarray:
    """The RGB image (H, W, 3) of an index image (H, W), into out if given."""
    return np.take(PALETTE, index, axis=0, out=out)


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
        self.goal_color = _INDEX[goal_color]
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
        # drawing coordinates in 1/ONE pixels: scaling by a power of two commutes with rounding, so
        # x / z * (ONE f) + ONE c equals ONE (x / z * f + c) exactly
        self.f16, self.c16 = self.f * ONE, self.c * ONE
        self._Rt = self.R_cam @ self.t_cam
        self._sin_cos_tilt = (math.sin(tau), math.cos(tau))
        self._cand = np.empty((self.n_quads, 8, 3))  # buffers of _polygons, reused per frame
        self._ext = np.empty((self.n_quads, 2, 8, 2))
        self._slot0 = 8 * np.arange(self.n_quads)[:, None]
        # a polygon wholly more than 2 pixels beyond a side of the image colours no pixel: the least reach
        # (right, down, left, up of the centre, 1/ONE pixels) of a polygon that may show
        self._show_l = (ONE * np.array([-2.0 - self.cx, -2.0 - self.cy, self.cx - (self.width + 1.0),
                                        self.cy - (self.height + 1.0)])).tolist()
        # polygons reaching beyond the guard band are cut to it before filling (see _guard_clip)
        self._guard_radius = 1.5 * max(self.width, self.height)
        g = self._guard_radius
        self._guard = np.array([[self.cx - g, self.cy - g], [self.cx + g, self.cy - g],
                                [self.cx + g, self.cy + g], [self.cx - g, self.cy + g]], np.float32)
        self._g16 = g * ONE
        self.goal_line_x = geometry.goal_mouth[0]
        self.base = np.full((self.height, self.width), FLOOR, np.uint8)  # palette indices
        v_h = self.cy - self.fy * math.tan(tau)  # the horizon's row
        n_sky = int(min(max(math.floor(v_h) + 1, 0), self.height))
        self.base[:n_sky] = SKY
        self.horizon_row = v_h
        self.index = self.base.copy()
        self.image = PALETTE[self.base]

    # -- geometry ----------------------------------------------------------------------------------------
    def min_floor_depth(self, tau: float) -> float:
        """Depth of the nearest floor point the image shows (its bottom edge); inf if it shows no floor."""
        yb = (self.height / 2) / self.fy
        down = math.cos(tau) * yb + math.sin(tau)
        return self.cfg.height / down if down > 0 else 1e3

    def world_to_camera(self, robot_x: float, robot_y: float, heading: float) -> tuple[np.ndarray, np.ndarray]:
        """(M, m0) with p_cam = M p_world + m0 for a robot pose."""
        c, s = math.cos(heading), math.sin(heading)
        # world -> robot: p_r = Rz(-heading) (p - robot); robot -> camera: p_c = R_cam (p_r - t_cam). With
        # R_cam's zeros and unit entries, each entry of M = R_cam Rz(-heading) is one product (as the matrix
        # product computes it, bit for bit).
        st, ct = self._sin_cos_tilt
        M = np.array([[s, -c, 0.0], [-st * c, -st * s, -ct], [ct * c, ct * s, -st]])
        m0 = -(M @ np.array([robot_x, robot_y, 0.0]) + self._Rt)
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
        can be drawn in one call. Which vertex or crossing goes to which slot depends only on which vertices
        are in front (a 4-bit pattern, looked up in a table). Returns the pixel coordinates in 1/ONE pixels
        (q, 8, 2), the patterns (q,) (0: wholly behind the plane) and, per quad, how far its polygon reaches
        right, down, left and up of the image centre (q, 4), in 1/ONE pixels.
        """
        near = self.cfg.near
        za = qa[..., 2]
        code = (za >= near) @ _BITS
        dq = qa.take(_NEXT, axis=1)
        dq -= qa
        t = near - za  # where no edge crosses, t is not used
        np.divide(t, dq[..., 2], out=t, where=_CLIP_CROSS[code])
        cand = self._cand  # per quad: its 4 vertices, then the crossing on each edge
        cand[:, :4] = qa
        np.multiply(t[..., None], dq, out=cand[:, 4:])
        cand[:, 4:] += qa
        pts = cand.reshape(-1, 3).take(_CLIP_SRC[code] + self._slot0, axis=0)
        uv = pts[..., :2] / np.maximum(pts[..., 2:3], near)
        uv *= self.f16
        uv += self.c16
        ext = self._ext  # (q, 2, 8, 2): uv - c, then c - uv; the most of each over the 8 slots
        np.subtract(uv, self.c16, out=ext[:, 0])
        np.subtract(self.c16, uv, out=ext[:, 1])
        return uv, code, ext.max(axis=2).reshape(-1, 4)

    def _guard_clip(self, uv16: np.ndarray) -> np.ndarray | None:
        """A convex polygon (in 1/ONE pixels) reaching far outside the image, cut to a guard band around it
        (filling cost grows with a polygon's extent); None if it misses the band."""
        area, inter = cv2.intersectConvexConvex((uv16 / ONE).astype(np.float32), self._guard)
        if inter is None:  # no overlap, or a degenerate polygon (repeated vertex): fill it as it is
            return None if area == 0 else _draw16(uv16)
        inter = inter.reshape(-1, 2) * ONE  # within the guard band: no clamping needed
        return np.rint(inter, out=inter).astype(np.int32)

    # -- rendering -------------------------------------------------------------------------------------
    def render(self, snapshot: WorldSnapshot, new: bool = False) -> np.ndarray:
        """The view from the robot's pose in the camera's RGB buffer (or a new array), uint8."""
        return _rgb(self.render_index(snapshot), None if new else self.image)

    def render_index(self, snapshot: WorldSnapshot, new: bool = False) -> np.ndarray:
        """Draw the view from the robot's pose into the camera's index buffer (or a new array) and return it
        (palette indices, uint8).

        Only what may show is drawn: line pieces in front of the near plane, and quads in front of it that
        do not lie wholly beyond one side of the image (these would colour no pixel)."""
        img = self.base.copy() if new else self.index
        if not new:
            np.copyto(img, self.base)
        p = snapshot.robot
        M, m0 = self.world_to_camera(p.x, p.y, p.heading)
        cam = self.static @ M.T + m0
        ng, nq4 = self.n_goal, 4 * self.n_quads
        if self.n_lines:
            seg = cam[nq4:].reshape(-1, 2, 3)
            seg = seg[np.minimum(seg[:, 0, 2], seg[:, 1, 2]) >= self.cfg.near]
            uv = seg[..., :2] / seg[..., 2:3]
            uv *= self.f16
            uv += self.c16
            cv2.polylines(img, _draw16(uv), False, LINE, 1, cv2.LINE_8, SHIFT)
        uv, code, reach = self._polygons(cam[:nq4].reshape(-1, 4, 3))
        # quads in front of the near plane and not wholly beyond one side of the image, in index order
        s0, s1, s2, s3 = self._show_l
        g16 = self._g16
        polys = None
        goal, walls = [], []
        for i, (c, r) in enumerate(zip(code.tolist(), reach.tolist(), strict=True)):
            if not c or r[0] < s0 or r[1] < s1 or r[2] < s2 or r[3] < s3:
                continue
            if max(r) > g16:
                poly = self._guard_clip(uv[i][_CLIP_KEEP[c]])
                if poly is None:
                    continue
            else:
                if polys is None:
                    polys = _draw16(uv)
                poly = polys[i]
            (goal if i < ng else walls).append(poly)
        for poly in goal:  # goal faces overlap in the image: one convex fill each
            cv2.fillConvexPoly(img, poly, self.goal_color, cv2.LINE_8, SHIFT)
        ball_in_goal = snapshot.ball is not None and snapshot.ball[0] > self.goal_line_x
        if ball_in_goal:
            self._draw_ball(img, snapshot, M, m0)
        if walls:  # walls never overlap in the image: one even-odd fill for all
            cv2.fillPoly(img, walls, WALL, cv2.LINE_8, SHIFT)
        if snapshot.ball is not None and not ball_in_goal:
            self._draw_ball(img, snapshot, M, m0)
        return img

    def _draw_ball(self, img: np.ndarray, snapshot: WorldSnapshot, M: np.ndarray, m0: np.ndarray) -> None:
        """The ball as a disc of radius f r / z at its centre's projection (image diameter = f D / Z)."""
        r = snapshot.ball_diameter / 2
        bx, by = snapshot.ball
        (m00, m01, m02), (m10, m11, m12), (m20, m21, m22) = M.tolist()
        t0, t1, t2 = m0.tolist()
        X, Y, Z = m00 * bx + m01 * by + m02 * r + t0, m10 * bx + m11 * by + m12 * r + t1, \
            m20 * bx + m21 * by + m22 * r + t2
        if Z <= max(self.cfg.near, r):
            return
        u, v = self.cx + self.fx * X / Z, self.cy + self.fy * Y / Z
        if not (-_LIMIT < u < _LIMIT and -_LIMIT < v < _LIMIT):
            return
        ax, ay = self.fx * r / Z, self.fy * r / Z
        if abs(ax - ay) < 1e-6:
            cv2.circle(img, (round(u * ONE), round(v * ONE)), round(ax * ONE), BALL, -1, cv2.LINE_8, SHIFT)
        else:  # non-square pixels: an ellipse, as a convex polygon (cv2.ellipse misdraws when clipped)
            e = _UNIT_CIRCLE * (ax * ONE, ay * ONE)
            e += (u * ONE, v * ONE)
            cv2.fillConvexPoly(img, _draw16(e), BALL, cv2.LINE_8, SHIFT)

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
        self.goal_color = _INDEX[goal_color]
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
        self.base = np.full((self.height, self.width), SKY, np.uint8)  # palette indices
        self.base[rr <= self.k * math.pi / 2] = FLOOR  # rays below the horizon see the floor
        self.body_px = self.k * math.atan2(cfg.body_radius, cfg.height)
        self._centre = (round(self.c * ONE), round(self.c * ONE))
        self._body = round(self.body_px * ONE)
        self.index = self.base.copy()
        self.image = PALETTE[self.base]
        # drawing coordinates, rewritten per frame; the outlines are fixed views into them
        self._uv = np.empty((len(self.static), 2), np.int32)
        polys = [self._uv[sl] for sl in self._slices]
        self._goal_polys = [[p] for p in polys[:self.n_goal]]
        self._wall_polys, self._line_polys = polys[self.n_goal:self.n_quads], polys[self.n_quads:]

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

    def render(self, snapshot: WorldSnapshot, new: bool = False) -> np.ndarray:
        """The mirror view around the robot in the camera's RGB buffer (or a new array), uint8."""
        return _rgb(self.render_index(snapshot), None if new else self.image)

    def render_index(self, snapshot: WorldSnapshot, new: bool = False) -> np.ndarray:
        """Draw the mirror view around the robot into the camera's index buffer (or a new array) and return
        it (palette indices, uint8)."""
        img = self.base.copy() if new else self.index
        if not new:
            np.copyto(img, self.base)
        rz, t = self._to_robot(snapshot)
        uv = self.pixel(self.static @ rz.T + t)
        uv *= ONE
        uv += 0.5
        np.copyto(self._uv, uv, casting="unsafe")  # truncated like astype; bounded: no clipping needed
        if self.n_lines:
            cv2.polylines(img, self._line_polys, False, LINE, 1, cv2.LINE_8, SHIFT)
        for poly in self._goal_polys:  # goal faces overlap in the image: fill each on its own
            cv2.fillPoly(img, poly, self.goal_color, cv2.LINE_8, SHIFT)
        ball_in_goal = snapshot.ball is not None and snapshot.ball[0] > self.goal_line_x
        if ball_in_goal:
            self._draw_ball(img, snapshot, rz, t)
        cv2.fillPoly(img, self._wall_polys, WALL, cv2.LINE_8, SHIFT)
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
