"""The 3D field in viser's scene: floor with lines, walls, goal, ball, robot (body, heading, wheels), both
camera frusta, a fading trail, the target, camera billboards, and the gizmos and clicks that move things.

Everything here only reads frames and turns user input into commands for the loop (`submit`).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np
import viser
import viser.transforms as vtf

from lab.config import Scenario
from lab.runtime import Frame
from lab.sense.camera import GOAL_COLORS, PerspectiveCamera
from lab.world import commands as wc
from lab.world.field import build_field

FLOOR = (46, 125, 50)
WALL = (225, 225, 225)
BALL = (255, 120, 0)
BODY = (55, 55, 60)
TRAIL = np.array([255, 235, 60], float)
BILLBOARD_W = 1.6  # m, width of a camera billboard in the scene
MATERIAL = "toon3"  # cheaper than "standard" in software WebGL
JPEG_QUALITY = 80  # camera images in the GUI and on the boards: the same quality, so one encoding serves both
HANDLE_SCALE = {"ball": 0.45, "robot": 0.6}  # m, the drag handles' size
TRAIL_SEGMENTS = 100  # at most this many trail segments are sent (the recent path, subsampled)

# One mesh per colour rather than one node per wall or line: a browser without a GPU (software WebGL) pays
# per draw call and per line pass (world-unit lines are drawn twice, core and antialiased fringe).
_BOX_CORNERS = np.array([[x, y, z] for x in (-0.5, 0.5) for y in (-0.5, 0.5) for z in (-0.5, 0.5)])
_BOX_FACES = np.array([[0, 1, 3], [0, 3, 2], [4, 6, 7], [4, 7, 5], [0, 4, 5], [0, 5, 1],
                       [2, 3, 7], [2, 7, 6], [0, 2, 6], [0, 6, 4], [1, 5, 7], [1, 7, 3]])


def segments_mesh(segments: np.ndarray, width: float, z: float) -> tuple[np.ndarray, np.ndarray]:
    """Flat quads (vertices (4n, 3), faces (2n, 3)) of the given width along segments (n, 2, 2+) at height z."""
    a, b = segments[:, 0, :2], segments[:, 1, :2]
    d = b - a
    ext = d / np.maximum(np.hypot(d[:, 0], d[:, 1]), 1e-9)[:, None] * (width / 2)  # along; square caps
    h = np.stack([-ext[:, 1], ext[:, 0]], axis=1)  # across
    quad = np.stack([a - ext - h, a - ext + h, b + ext + h, b + ext - h], axis=1)  # (n, 4, 2)
    v = np.concatenate([quad.reshape(-1, 2), np.full((4 * len(a), 1), z)], axis=1)
    k = 4 * np.arange(len(a))[:, None]
    f = np.concatenate([k + [0, 2, 1], k + [0, 3, 2]], axis=0)
    return v.astype(np.float32), f.astype(np.uint32)


def boxes_mesh(quads: list[np.ndarray], thickness: float) -> tuple[np.ndarray, np.ndarray]:
    """Thin boxes, one along each vertical rectangle (4, 3) of the field geometry, as one mesh."""
    verts, faces = [], []
    for i, q in enumerate(quads):
        a, b = q[0], q[1]
        d = b[:2] - a[:2]
        length = max(float(np.hypot(*d)), 1e-3)
        height = float(q[2, 2] - q[0, 2])
        centre = (q[0] + q[2]) / 2
        c, s = d / length
        local = _BOX_CORNERS * [length, thickness, height]
        world = local @ np.array([[c, s, 0.0], [-s, c, 0.0], [0.0, 0.0, 1.0]]) + centre
        verts.append(world)
        faces.append(_BOX_FACES + 8 * i)
    return np.concatenate(verts).astype(np.float32), np.concatenate(faces).astype(np.uint32)


def yaw_quat(theta: float) -> np.ndarray:
    """wxyz of a rotation by theta about +z."""
    return np.array([math.cos(theta / 2), 0.0, 0.0, math.sin(theta / 2)])


def quat_yaw(wxyz: np.ndarray) -> float:
    """Heading (rotation about +z) of a quaternion."""
    w, x, y, z = (float(v) for v in wxyz)
    return math.atan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))


def floor_hit(origin: np.ndarray, direction: np.ndarray, z: float = 0.0) -> np.ndarray | None:
    """Where a ray meets the horizontal plane at height z (None if it points away)."""
    o, d = np.asarray(origin, float), np.asarray(direction, float)
    if abs(d[2]) < 1e-9:
        return None
    t = (z - o[2]) / d[2]
    return None if t <= 0 else o + t * d


def ray_sphere(origin: np.ndarray, direction: np.ndarray, centre: np.ndarray, radius: float) -> float | None:
    """The ray distance to the nearest point where a ray meets a sphere (None if it misses)."""
    o, d = np.asarray(origin, float), np.asarray(direction, float)
    d = d / max(float(np.linalg.norm(d)), 1e-12)
    oc = o - np.asarray(centre, float)
    b = float(oc @ d)
    disc = b * b - (float(oc @ oc) - radius * radius)
    if disc < 0.0:
        return None
    t = -b - math.sqrt(disc)
    return t if t > 0.0 else None


def ray_robot(origin: np.ndarray, direction: np.ndarray, x: float, y: float, heading: float,
              length: float, width: float, height: float = 0.2) -> float | None:
    """The ray distance to the robot's body (a box from the floor to ``height``, seen from above: its top or
    the floor point under the ray at half height), None if it misses. A box in the robot's frame."""
    for z in (height, height / 2):
        p = floor_hit(origin, direction, z)
        if p is None:
            continue
        c, s = math.cos(heading), math.sin(heading)
        dx, dy = p[0] - x, p[1] - y
        if abs(dx * c + dy * s) <= length / 2 and abs(-dx * s + dy * c) <= width / 2:
            return float(np.linalg.norm(p - np.asarray(origin, float)))
    return None


@dataclass(frozen=True)
class Billboard:
    """A camera image standing in the scene: a vertical plane facing -y, centred at `centre`."""

    camera: str
    centre: np.ndarray  # (3,)
    width: float
    height: float

    def hit(self, origin: np.ndarray, direction: np.ndarray) -> tuple[float, tuple[float, float]] | None:
        """(ray distance, normalised image point (x right, y down)) where a ray meets the board."""
        o, d = np.asarray(origin, float), np.asarray(direction, float)
        if abs(d[1]) < 1e-9:
            return None
        t = (self.centre[1] - o[1]) / d[1]
        if t <= 0:
            return None
        p = o + t * d
        u = (p[0] - (self.centre[0] - self.width / 2)) / self.width
        v = ((self.centre[2] + self.height / 2) - p[2]) / self.height
        if 0.0 <= u <= 1.0 and 0.0 <= v <= 1.0:
            return float(t), (float(u), float(v))
        return None


# board orientation: image x -> world +x, image y (down) -> world -z, normal -> +y
_BOARD_WXYZ = vtf.SO3.from_matrix(np.array([[1.0, 0, 0], [0, 0, 1.0], [0, -1.0, 0]])).wxyz


class FieldScene:
    """Builds and updates the 3D field; reports floor clicks, drags and billboard clicks as commands."""

    def __init__(self, server: viser.ViserServer, submit: Callable[[object], object],
                 on_target_click: Callable[[str, tuple[float, float]], None]):
        self.server = server
        self.submit = submit
        self.on_target_click = on_target_click
        self.floor_click = "place ball"  # or "place robot", "nothing"
        self.session = -1
        self.dragging: set[str] = set()
        self.billboards: dict[str, Billboard] = {}
        self._nodes: list = []
        self._last_step = -1
        self._diameter = None
        self._target_text = None
        self._heading = 0.0
        self._pose: tuple[float, float, float] | None = None  # the robot and the ball as last drawn
        self._ball: tuple[float, float, float] | None = None
        self.handles: str | None = None
        self.ball_gizmo = self.robot_gizmo = None
        self.ball = None
        self._robot_dims: tuple[float, float] | None = None  # (length, width), set with the robot by build
        # no shadows and no environment map: software WebGL (headless chromium) draws about 4x faster
        server.scene.configure_default_lights(cast_shadow=False)
        server.scene.configure_environment_map(None)
        server.scene.add_light_ambient("/light/ambient", intensity=1.6)
        server.scene.set_up_direction("+z")
        server.initial_camera.position = (-0.4, -4.9, 4.1)
        server.initial_camera.look_at = (0.8, 0.45, 0.0)

        @server.scene.on_click()
        def _(event: viser.SceneClickEvent) -> None:
            self._click(np.array(event.ray_origin), np.array(event.ray_direction))

    # -- construction (per scenario) ----------------------------------------------------------------------
    def build(self, scenario: Scenario) -> None:
        """(Re)build the static field, the robot and the ball for a scenario."""
        for n in self._nodes:
            n.remove()
        self._nodes = []
        self._pose = self._ball = None
        sc = self.server.scene
        fc, rc = scenario.field, scenario.robot
        g = build_field(fc)
        add = self._nodes.append
        add(sc.add_box("/field/floor", dimensions=(fc.length + 0.1, fc.width + 0.1, 0.02), color=FLOOR,
                       position=(0.0, 0.0, -0.011), receive_shadow=False, cast_shadow=False, material=MATERIAL))
        # goal floor
        add(sc.add_box("/field/goal_floor", dimensions=(fc.goal_depth, fc.goal_width + 2 * fc.post_width, 0.02),
                       color=FLOOR, position=(fc.length / 2 + fc.goal_depth / 2, 0.0, -0.011), material=MATERIAL))
        if len(g.line_segments):
            v, fa = segments_mesh(g.line_segments, 0.03, 0.003)
            add(sc.add_mesh_simple("/field/lines", v, fa, color=(245, 245, 245), material=MATERIAL,
                                   side="double", cast_shadow=False, receive_shadow=False))
        if len(g.wall_quads):
            v, fa = boxes_mesh(list(g.wall_quads), 0.04)
            add(sc.add_mesh_simple("/field/walls", v, fa, color=WALL, material=MATERIAL, flat_shading=True,
                                   cast_shadow=False, receive_shadow=False))
        if len(g.goal_quads):
            v, fa = boxes_mesh(list(g.goal_quads), 0.03)
            add(sc.add_mesh_simple("/field/goal", v, fa, color=GOAL_COLORS[fc.goal_color], material=MATERIAL,
                                   flat_shading=True, cast_shadow=False, receive_shadow=False))
        # the robot: a frame at its pose, body, heading marker, wheels and the two camera frusta
        self.robot = sc.add_frame("/robot", show_axes=False)
        add(self.robot)
        # children of /robot go with it when it is removed
        sc.add_box("/robot/body", dimensions=(rc.length, rc.width, 0.18), color=BODY, position=(0, 0, 0.11),
                   material=MATERIAL)
        sc.add_box("/robot/heading", dimensions=(0.12, 0.05, 0.02), color=(230, 40, 40),
                   position=(rc.length / 2 - 0.07, 0, 0.21), material=MATERIAL)
        for side in (1, -1):
            sc.add_box(f"/robot/wheel{'L' if side > 0 else 'R'}", dimensions=(0.14, 0.04, 0.14),
                       color=(20, 20, 20), position=(0, side * (rc.width / 2 + 0.025), 0.07), material=MATERIAL)
        self.frusta: dict[str, viser.CameraFrustumHandle] = {}
        pc = scenario.perspective
        if pc.enabled:
            cam = PerspectiveCamera(pc, g, fc.goal_color)
            fov, aspect = cam.frustum()
            self.frusta["perspective"] = sc.add_camera_frustum(
                "/robot/perspective", fov=fov, aspect=aspect, scale=0.2, color=(255, 200, 0),
                wxyz=vtf.SO3.from_matrix(cam.R_cam.T).wxyz, position=(pc.forward, 0.0, pc.height),
                thickness=1.5, thickness_units="screen")
        oc = scenario.omni
        if oc.enabled:
            down = np.array([[0.0, -1.0, 0.0], [-1.0, 0.0, 0.0], [0.0, 0.0, -1.0]])  # columns: cam x, y, z
            self.frusta["omni"] = sc.add_camera_frustum(
                "/robot/omni", fov=math.radians(min(2 * oc.max_angle_deg, 150.0)), aspect=1.0, scale=0.15,
                color=(0, 200, 255), wxyz=vtf.SO3.from_matrix(down).wxyz, position=(0.0, 0.0, oc.height),
                thickness=1.5, thickness_units="screen")
        self.trail = sc.add_line_segments("/field/trail", np.zeros((1, 2, 3), np.float32), colors=FLOOR,
                                          thickness=3.0, thickness_units="screen")
        add(self.trail)
        self.ball = None
        self.ball_gizmo = None
        if scenario.ball.enabled:
            r = scenario.ball.diameter / 2
            self.ball = sc.add_icosphere("/ball", radius=r, color=BALL, subdivisions=2, position=(0, 0, r),
                                          material=MATERIAL)
            add(self.ball)
            self.ball_gizmo = sc.add_transform_controls("/gizmo/ball", scale=HANDLE_SCALE["ball"],
                                                        disable_rotations=True, active_axes=(True, True, False),
                                                        depth_test=False, line_width=3.0)
            self.ball_gizmo.visible = False
            add(self.ball_gizmo)
            self._drag(self.ball_gizmo, "ball")
        self.robot_gizmo = sc.add_transform_controls("/gizmo/robot", scale=HANDLE_SCALE["robot"],
                                                     active_axes=(True, True, False), disable_sliders=True,
                                                     depth_test=False, line_width=3.0)
        self.robot_gizmo.visible = False
        add(self.robot_gizmo)
        self._drag(self.robot_gizmo, "robot")
        self.handles = None  # the drag handle shown: "ball", "robot" or None (see _click)
        self._robot_dims = (rc.length, rc.width)
        self.target_label = sc.add_label("/field/target", "", position=(fc.length / 2, 0.0, 1.1), visible=False)
        add(self.target_label)
        # the camera images on boards behind the far side wall (click one to set a target centroid there)
        self.boards: dict[str, viser.ImageHandle] = {}
        self.billboards = {}
        cams = [c for c, on in (("perspective", pc.enabled), ("omni", oc.enabled)) if on]
        for k, camname in enumerate(cams):
            h_px, w_px = (pc.height_px, pc.width_px) if camname == "perspective" else (oc.size_px, oc.size_px)
            w = BILLBOARD_W
            h = w * h_px / w_px
            x = (k - (len(cams) - 1) / 2) * (w + 0.3)
            centre = np.array([x, fc.width / 2 + 0.5, 0.35 + h / 2])
            self.billboards[camname] = Billboard(camname, centre, w, h)
            self.boards[camname] = sc.add_image(f"/boards/{camname}", np.zeros((h_px, w_px, 3), np.uint8),
                                                render_width=w, render_height=h, format="jpeg",
                                                jpeg_quality=JPEG_QUALITY,
                                                wxyz=_BOARD_WXYZ, position=centre, cast_shadow=False,
                                                receive_shadow=False)
            add(self.boards[camname])
            add(sc.add_label(f"/boards/{camname}_label", f"{camname} camera (click: target)",
                             position=centre + np.array([0.0, 0.0, h / 2 + 0.12])))
        self._last_step = -1
        self._diameter = scenario.ball.diameter

    def _drag(self, gizmo: viser.TransformControlsHandle, what: str) -> None:
        @gizmo.on_update
        def _(event: viser.TransformControlsEvent) -> None:
            phase = getattr(event, "phase", "update")
            if phase == "start":
                self.dragging.add(what)
            x, y = float(gizmo.position[0]), float(gizmo.position[1])
            if what == "ball":
                self.submit(wc.MoveBall(x, y))
            else:
                self.submit(wc.MoveRobot(x, y, quat_yaw(gizmo.wxyz)))
            if phase == "end":
                self.dragging.discard(what)

    def show_handle(self, what: str | None) -> None:
        """Show the drag handle (gizmo) of "ball" or "robot" where that object is, or none. Drawn only on
        demand (issue 23): two transform gizmos cost a software-WebGL page about a fifth of its frame rate."""
        self.handles = what
        pose, ball = self._pose, self._ball
        if self.robot_gizmo is not None:
            if what == "robot" and pose is not None:
                self.robot_gizmo.position = (pose[0], pose[1], 0.3)
                self.robot_gizmo.wxyz = yaw_quat(pose[2])
            self.robot_gizmo.visible = what == "robot"
        if self.ball_gizmo is not None:
            if what == "ball" and ball is not None:
                self.ball_gizmo.position = ball
            self.ball_gizmo.visible = what == "ball"

    def _click(self, origin: np.ndarray, direction: np.ndarray) -> None:
        """A click on the ball or the robot shows its drag handle; on a camera board it sets a target; on
        the floor it hides the handles and does what ``floor_click`` says."""
        near = []
        if self.ball is not None and self._ball is not None:
            t = ray_sphere(origin, direction, np.array(self._ball), 1.3 * self._ball[2])
            near += [(t, "ball")] if t is not None else []
        if self._pose is not None and self._robot_dims is not None:
            t = ray_robot(origin, direction, *self._pose, *self._robot_dims)
            near += [(t, "robot")] if t is not None else []
        if near:
            self.show_handle(min(near)[1])
            return
        if self.handles is not None:  # a click on the shown handle's arrows or ring keeps it, any other hides it
            where = self._ball if self.handles == "ball" else self._pose
            p = floor_hit(origin, direction, 0.1)
            reach = HANDLE_SCALE[self.handles] * 1.1
            if where is not None and p is not None and math.hypot(p[0] - where[0], p[1] - where[1]) < reach:
                return
            self.show_handle(None)
        hits = [(b.hit(origin, direction), name) for name, b in self.billboards.items()]
        hits = [(h, n) for h, n in hits if h is not None]
        p = floor_hit(origin, direction)
        board = min(hits, key=lambda hn: hn[0][0]) if hits else None
        if board is not None and (p is None or board[0][0] < float(np.linalg.norm(p - origin))):
            self.on_target_click(board[1], board[0][1])
            return
        if p is None or self.floor_click == "nothing":
            return
        if self.floor_click == "place robot":
            self.submit(wc.MoveRobot(float(p[0]), float(p[1]), float(self._heading)))
        else:
            self.submit(wc.MoveBall(float(p[0]), float(p[1])))

    # -- per frame ------------------------------------------------------------------------------------------
    def update(self, f: Frame, images: dict[str, np.ndarray] | None, target_text: str | None,
               out: Any = None, run_on_loop: Callable[[Callable[[], Any]], Any] | None = None) -> None:
        """One frame into the scene: values go to ``out`` (an :class:`~lab.server.outbox.Outbox`, applied
        on viser's thread; default: assigned at once), a rebuild runs through ``run_on_loop``."""
        out = out or _Direct
        if f.session != self.session:
            self.session = f.session
            (run_on_loop or _now)(lambda: self.build(f.scenario))
        s = f.last.snapshot
        r = s.robot
        self._heading = r.heading
        q = yaw_quat(r.heading)
        out.set(self.robot, "position", (r.x, r.y, 0.0))
        out.set(self.robot, "wxyz", q)
        self._pose = (r.x, r.y, r.heading)
        if "robot" not in self.dragging and self.handles == "robot":
            out.set(self.robot_gizmo, "position", (r.x, r.y, 0.3))
            out.set(self.robot_gizmo, "wxyz", q)
        if self.ball is not None and s.ball is not None:
            rad = s.ball_diameter / 2
            if s.ball_diameter != self._diameter:
                self._diameter = s.ball_diameter
                out.set(self.ball, "radius", rad)
            out.set(self.ball, "position", (s.ball[0], s.ball[1], rad))
            self._ball = (s.ball[0], s.ball[1], rad)
            if "ball" not in self.dragging and self.handles == "ball":
                out.set(self.ball_gizmo, "position", (s.ball[0], s.ball[1], rad))
        if len(f.trail) >= 2:
            step = math.ceil((len(f.trail) - 1) / TRAIL_SEGMENTS)
            trail = f.trail[::-1][::step][::-1]  # subsampled, keeping the newest point
            pts = np.zeros((len(trail) - 1, 2, 3), np.float32)
            pts[:, 0, :2], pts[:, 1, :2] = trail[:-1], trail[1:]
            pts[..., 2] = 0.006
            a = np.linspace(0.0, 1.0, len(trail))  # fade from floor colour (old) to bright (new)
            col = (np.array(FLOOR, float)[None] * (1 - a[:, None]) + TRAIL[None] * a[:, None]).astype(np.uint8)
            colors = np.stack([col[:-1], col[1:]], axis=1)
            out.set(self.trail, "points", pts)
            out.set(self.trail, "colors", colors)
        if images:
            for cam, img in images.items():
                if cam in self.boards:
                    out.set(self.boards[cam], "image", img)
        if target_text != self._target_text:
            self._target_text = target_text
            out.set(self.target_label, "text", target_text or "")
            out.set(self.target_label, "visible", bool(target_text))


def _now(fn: Callable[[], Any]) -> Any:
    return fn()


class _Direct:
    """Values assigned at once (a scene updated on viser's thread without an outbox)."""

    @staticmethod
    def set(handle: Any, name: str, value: Any) -> None:
        setattr(handle, name, value)
