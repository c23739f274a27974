"""The dashboard: viser GUI panels and the 3D field over one :class:`~lab.runtime.Runtime`.

The GUI is shared (``server.gui``, ``server.scene``), so every browser sees the same lab. Callbacks, which
viser runs on a thread pool, only build command objects and :meth:`Runtime.submit` them; a refused command
comes back as a notification to the page that sent it and as the status line's notice for all pages. One
refresh thread reads the runtime's latest frame at ``rate_hz`` and updates the handles inside
``server.atomic()``: the loop never waits for the dashboard.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Mapping
from concurrent.futures import Future
from pathlib import Path
from typing import Any

import numpy as np
import viser
import viser.uplot as vu

from lab import agent as ac
from lab.config import scenario_files
from lab.errors import UserError
from lab.learn.snapshots import HierarchySnapshot
from lab.runtime import (
    Frame,
    LoadScenario,
    NewTrial,
    Notify,
    Pause,
    Play,
    Runtime,
    SetSpeed,
    StartRecording,
    StepOnce,
    StopRecording,
)
from lab.sense.senses import SetCameraNoise
from lab.server.draw import annotate
from lab.server.field3d import FieldScene
from lab.server.learners import LearnerFilesPanel
from lab.server.views import view_for
from lab.world import commands as wc

SPEEDS = {"x0.25": 0.25, "x0.5": 0.5, "real time (30 ms/step)": 1.0, "x2": 2.0, "x4": 4.0, "x10": 10.0,
          "fast": None}


def parse_target(text: str) -> dict[str, tuple[float, float]]:
    """'perspective/goal: 0.5, 0.4; omni/goal: 0.5 0.2' -> {'perspective/goal': (0.5, 0.4), ...}."""
    out: dict[str, tuple[float, float]] = {}
    for part in text.replace("\n", ";").split(";"):
        part = part.strip()
        if not part:
            continue
        key, sep, rest = part.partition(":")
        nums = rest.replace(",", " ").split()
        try:
            if not sep or len(nums) != 2:
                raise ValueError
            out[key.strip()] = (float(nums[0]), float(nums[1]))
        except ValueError:
            raise UserError(f"target {part!r}: must look like camera/object: x, y (e.g. perspective/goal: "
                            f"0.5, 0.4), x and y in [0, 1]") from None
    if not out:
        raise UserError("target: empty; type e.g. perspective/goal: 0.5, 0.4")
    return out


def format_target(target: Mapping[str, tuple[float, float]] | None) -> str:
    return "; ".join(f"{k}: {x:.2f}, {y:.2f}" for k, (x, y) in (target or {}).items())


class Dashboard:
    """All panels of the page; :meth:`refresh` pushes one frame to them."""

    def __init__(self, server: viser.ViserServer, runtime: Runtime, rate_hz: float = 15.0,
                 record_dir: Path | None = None):
        self.server, self.runtime = server, runtime
        self.period = 1.0 / rate_hz
        self.record_dir = record_dir or Path("runs")
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._serial = -1
        self._session = -1
        self._img_step = (-1, -1)
        self._hist_len = -1
        self._texts: dict[int, str] = {}
        self.view: Any = None
        self._view_type: type | None = None
        self.refreshes = 0  # frames pushed (for benchmarks)
        self.refresh_s = 0.0  # time spent pushing them
        gui = server.gui
        gui.configure_theme(show_share_button=False, control_width="large", titlebar_content=None)
        f = runtime.frame
        self.status = gui.add_markdown("")
        self.notice = gui.add_markdown("")
        self.run_buttons = gui.add_button_group("Run", ("Play", "Pause", "Step", "Reset"),
                                                hint="Play / Pause the loop, one control Step, Reset = new trial")
        self.run_buttons.on_click(self._on_run_button)
        tabs = gui.add_tab_group()
        with tabs.add_tab("Run", viser.Icon.PLAYER_PLAY):
            names = [p.stem for p in scenario_files()]
            if f.scenario.name not in names:
                names.append(f.scenario.name)
            self.scenario = gui.add_dropdown("Scenario", tuple(names), initial_value=f.scenario.name,
                                             hint="Rebuilds the world and the agent")
            self.scenario.on_update(self._on_scenario)
            self.seed = gui.add_number("Seed", f.seed, step=1, hint="Seed of the world and the agent; "
                                       "changing it restarts the scenario")
            self.seed.on_update(self._on_seed)
            self.speed = gui.add_dropdown("Speed", tuple(SPEEDS), initial_value=self._speed_name(f))
            self.speed.on_update(lambda e: self._send(SetSpeed(SPEEDS[self.speed.value]), e))
            self.exploration = gui.add_number("Exploration rate", 0.1, step=0.05,
                                              hint="Probability of a random action (learners only), in [0, 1]")
            self.exploration.on_update(lambda e: self._send(ac.SetExploration(float(self.exploration.value)), e))
            self.events = gui.add_markdown("")
        with tabs.add_tab("Cameras", viser.Icon.CAMERA):
            self.images: dict[str, tuple[viser.GuiImageHandle, viser.GuiImageHandle]] = {}
            self.camera_folder = gui.add_folder("Images: raw, then with detections")
            gui.add_markdown("**Target situation** (ch. 4 strategy): click a camera board in the 3D view, "
                             "or type centroids and press *Set target*.")
            self.target_object = gui.add_dropdown("Board click sets", ("goal", "ball"), initial_value="goal")
            self.target_text = gui.add_text("Target centroids", "perspective/goal: 0.50, 0.40",
                                            hint="camera/object: x, y; ... with x, y in [0, 1] (x right, y down)")
            self.target_buttons = gui.add_button_group("Target actions", ("Set target", "Use current view", "Clear"))
            self.target_buttons.on_click(self._on_target_button)
        with tabs.add_tab("Learning", viser.Icon.CHART_LINE):
            self.counters = gui.add_markdown("")
            self.plot_success = gui.add_uplot(
                (np.zeros(1), np.zeros(1)), (vu.Series(label="trial"), vu.Series(label="success rate",
                                                                                 stroke="#2a9d8f", width=2)),
                title="success rate (moving average)", scales={"x": vu.Scale(time=False),
                                                               "y": vu.Scale(range=(0.0, 1.0))}, aspect=2.0)
            self.plot_states = gui.add_uplot(
                (np.zeros(1), np.zeros(1)), (vu.Series(label="trial"), vu.Series(label="states", stroke="#e76f51",
                                                                                 width=2)),
                title="number of states per trial", scales={"x": vu.Scale(time=False)}, aspect=2.0)
            self.plot_reward = gui.add_uplot(
                (np.zeros(1), np.zeros(1)), (vu.Series(label="step"), vu.Series(label="reward", stroke="#264653",
                                                                                width=1.5)),
                title="reward per step (recent)", scales=self._reward_scales(f), aspect=2.5)
        with tabs.add_tab("Learner", viser.Icon.BRAIN):
            self.learner_box = gui.add_folder("Learner", expand_by_default=True)
            with gui.add_folder("Save / Load", expand_by_default=True):
                self.learner_files = LearnerFilesPanel(gui, runtime, self._send, self.record_dir)
        with tabs.add_tab("World", viser.Icon.WORLD):
            sc = f.scenario
            self.floor_click = gui.add_dropdown("Floor click", ("place ball", "place robot", "nothing"),
                                                initial_value="place ball")
            self.floor_click.on_update(lambda _: setattr(self.field, "floor_click", self.floor_click.value))
            self.diameter = gui.add_number("Ball diameter (m)", sc.ball.diameter, step=0.01)
            self.diameter.on_update(lambda e: self._send(wc.SetBallDiameter(float(self.diameter.value)), e))
            self.friction = gui.add_number("Rolling friction", sc.ball.rolling_friction, step=0.01)
            self.friction.on_update(lambda e: self._send(wc.SetFriction(float(self.friction.value)), e))
            self.pixel_noise = gui.add_number("Camera noise (grey levels)", sc.noise.pixel_sigma, step=1.0)
            self.miss = gui.add_number("Missed detections (probability)", sc.noise.miss_prob, step=0.05)
            for h in (self.pixel_noise, self.miss):
                h.on_update(lambda e: self._send(SetCameraNoise(float(self.pixel_noise.value),
                                                                float(self.miss.value)), e))
            self.motor_noise = gui.add_number("Motor noise (relative)", sc.noise.motor_sigma, step=0.05)
            self.motor_noise.on_update(lambda e: self._send(wc.SetMotorNoise(float(self.motor_noise.value)), e))
            gui.add_markdown("Drag the ball's or the robot's gizmo in the 3D view (the robot's ring turns it), "
                             "or click the floor. Changes apply at the next control step.")
        with tabs.add_tab("Record", viser.Icon.DEVICE_FLOPPY):
            default = self.record_dir / f"session-{time.strftime('%Y%m%d-%H%M%S')}.rrd"
            self.record_path = gui.add_text("Recording file", str(default),
                                            hint="a path ending in .rrd, in an existing folder")
            self.record_buttons = gui.add_button_group("Recording", ("Start", "Stop"))
            self.record_buttons.on_click(self._on_record_button)
            self.record_info = gui.add_markdown("not recording")
        self.field = FieldScene(server, self.runtime.submit, self._on_board_click)
        self.refresh(force=True)

    # -- thread ---------------------------------------------------------------------------------------------
    def start(self) -> Dashboard:
        self._thread = threading.Thread(target=self._run, name="lab-dashboard", daemon=True)
        self._thread.start()
        return self

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(2.0)

    def _run(self) -> None:
        while not self._stop.is_set():
            t0 = time.perf_counter()
            try:
                self.refresh()
            except Exception:  # the page must keep going whatever one frame did
                import traceback

                traceback.print_exc()
            self._stop.wait(max(0.0, self.period - (time.perf_counter() - t0)))

    # -- input ----------------------------------------------------------------------------------------------
    def _send(self, command: object, event: Any = None) -> Future | None:
        client = getattr(event, "client", None)
        if event is not None and client is None:  # a value the dashboard itself set (viser calls back)
            return None
        fut = self.runtime.submit(command)
        if client is not None:
            def done(f: Future) -> None:
                e = f.exception()
                if e is not None:
                    try:
                        client.add_notification("Refused" if isinstance(e, UserError) else "Error", str(e),
                                                color="red", auto_close_seconds=8.0)
                    except Exception:  # the page may have gone
                        pass

            fut.add_done_callback(done)
        return fut

    def _on_run_button(self, event: Any) -> None:
        v = self.run_buttons.value
        cmd = {"Play": Play(), "Pause": Pause(), "Step": StepOnce(1), "Reset": NewTrial()}.get(v)
        if cmd is not None:
            self._send(cmd, event)

    def _on_scenario(self, event: Any) -> None:
        if self.scenario.value != self.runtime.frame.scenario.name:
            self._send(LoadScenario(self.scenario.value, self._seed_value()), event)

    def _seed_value(self) -> int | None:
        v = self.seed.value
        return int(v) if float(v).is_integer() else v  # a non-integer is refused by the loop

    def _on_seed(self, event: Any) -> None:
        v = self._seed_value()
        if v != self.runtime.frame.seed:
            self._send(LoadScenario(self.runtime.frame.scenario.name, v), event)

    def _on_target_button(self, event: Any) -> None:
        v = self.target_buttons.value
        if v == "Set target":
            try:
                cmd: object = ac.SetTarget(centroids=parse_target(self.target_text.value))
            except UserError as e:
                self._send(Notify(str(e)), event)
                self._notify(event, e)
                return
        elif v == "Use current view":
            cmd = ac.SetTarget(from_current=True)
        else:
            cmd = ac.ClearTarget()
        self._send(cmd, event)

    def _notify(self, event: Any, e: Exception) -> None:
        client = getattr(event, "client", None)
        if client is not None:
            client.add_notification("Refused", str(e), color="red", auto_close_seconds=8.0)

    def _on_board_click(self, camera: str, xy: tuple[float, float]) -> None:
        f = self.runtime.frame
        current = dict(f.learner.target or {}) if isinstance(f.learner, HierarchySnapshot) else {}
        current[f"{camera}/{self.target_object.value}"] = (round(xy[0], 3), round(xy[1], 3))
        self.target_text.value = format_target(current)
        self._send(ac.SetTarget(centroids=current))

    def _on_record_button(self, event: Any) -> None:
        if self.record_buttons.value == "Start":
            self._send(StartRecording(self.record_path.value), event)
        else:
            self._send(StopRecording(), event)

    # -- output ---------------------------------------------------------------------------------------------
    def _md(self, handle: viser.GuiMarkdownHandle, text: str) -> None:
        if self._texts.get(id(handle)) != text:
            self._texts[id(handle)] = text
            handle.content = text

    @staticmethod
    def _reward_scales(f: Frame) -> dict:
        """A fixed y range from the task's rewards (uPlot stops scrolling x when a series is constant)."""
        t = f.scenario.task
        lo, hi = min(t.step_reward, t.goal_reward, 0.0), max(t.step_reward, t.goal_reward, 1.0)
        pad = 0.1 * (hi - lo)
        return {"x": vu.Scale(time=False), "y": vu.Scale(range=(lo - pad, hi + pad))}

    @staticmethod
    def _speed_name(f: Frame) -> str:
        if f.mode == "fast":
            return "fast"
        return next((k for k, v in SPEEDS.items() if v == f.speed), "real time (30 ms/step)")

    def refresh(self, force: bool = False) -> None:
        """Push the runtime's latest frame to every panel (only what changed)."""
        f = self.runtime.frame
        if f.serial == self._serial and not force:
            return
        t0 = time.perf_counter()
        self._serial = f.serial
        with self.server.atomic():
            new_session = f.session != self._session
            if new_session:
                self._new_session(f)
            self._status(f)
            images = self._cameras(f, new_session)
            self.field.update(f, images, self._target_label(f))
            self._learning(f)
            self._learner(f)
        self.refreshes += 1
        self.refresh_s += time.perf_counter() - t0

    def _new_session(self, f: Frame) -> None:
        self._session = f.session
        if self.scenario.value != f.scenario.name:
            self.scenario.value = f.scenario.name
        if self.seed.value != f.seed:
            self.seed.value = f.seed
        for handles in self.images.values():
            for h in handles:
                h.remove()
        self.images = {}
        with self.camera_folder:
            for cam in (f.last.percept.views if f.last.percept else {}):
                self.images[cam] = (self.server.gui.add_image(np.zeros((8, 8, 3), np.uint8), label=f"{cam}",
                                                              format="jpeg", jpeg_quality=80),
                                    self.server.gui.add_image(np.zeros((8, 8, 3), np.uint8),
                                                              label=f"{cam} detections", format="jpeg",
                                                              jpeg_quality=80))
        sc = f.scenario
        for handle, value in ((self.diameter, sc.ball.diameter), (self.friction, sc.ball.rolling_friction),
                              (self.pixel_noise, sc.noise.pixel_sigma), (self.miss, sc.noise.miss_prob),
                              (self.motor_noise, sc.noise.motor_sigma)):
            handle.value = value
        self.plot_reward.scales = self._reward_scales(f)
        self._img_step = (-1, -1)
        self._hist_len = -1
        if self.view is not None:
            self.view.remove()
            self.view, self._view_type = None, None

    def _status(self, f: Frame) -> None:
        mode = {"paused": "paused", "fast": "running (fast)", "realtime": f"running (x{f.speed:g} real time)"}[
            f.mode]
        self._md(self.status, f"**step {f.step}** · **trial {f.trial}** · {mode} · "
                              f"{f.steps_per_s:.0f} steps/s  \n{f.scenario.name} · seed {f.seed} · "
                              f"agent {f.agent_name}")
        n = f.notice
        icon = {"info": "ℹ️", "warning": "⚠️", "error": "⛔"}
        self._md(self.notice, f"{icon.get(n.level, '')} {n.text}" if n else "")
        lines = [f"- {e.step} · trial {e.trial}: {e.text}" for e in reversed(f.log[-10:])]
        self._md(self.events, "**Events** (newest first)  \n" + "\n".join(lines))
        r = f.recording
        if r is None:
            self._md(self.record_info, "not recording")
        else:
            self._md(self.record_info, f"{'**recording**' if r.active else 'closed'}: `{r.path}` · "
                                       f"{r.size_bytes / 1e6:.2f} MB")

    def _targets(self, f: Frame) -> dict[str, dict[str, tuple[float, float]]]:
        out: dict[str, dict[str, tuple[float, float]]] = {}
        if isinstance(f.learner, HierarchySnapshot) and f.learner.target:
            for key, xy in f.learner.target.items():
                cam, _, obj = key.partition("/")
                out.setdefault(cam, {})[obj] = xy
        return out

    def _target_label(self, f: Frame) -> str | None:
        if isinstance(f.learner, HierarchySnapshot) and f.learner.target:
            return "target: " + format_target(f.learner.target)
        return None

    def _cameras(self, f: Frame, force: bool) -> dict[str, np.ndarray] | None:
        p = f.last.percept
        key = (f.session, f.last.snapshot.step)
        if p is None or (key == self._img_step and not force):
            return None
        self._img_step = key
        targets = self._targets(f)
        boards = {}
        for cam, view in p.views.items():
            ann = annotate(view.image, view.blobs, targets.get(cam))
            if cam in self.images:
                raw, det = self.images[cam]
                raw.image = view.image
                det.image = ann
            boards[cam] = ann
        return boards

    def _learning(self, f: Frame) -> None:
        h = f.history
        last = (f"last trial: reward {h.reward[-1]:.2f}, {int(h.steps[-1])} steps, "
                f"{'success' if h.success[-1] else 'no success'}") if len(h.trial) else "no trial finished yet"
        self._md(self.counters, f"**trial** {f.trial} · **step** {f.step} (in trial {f.trial_step}) · "
                                f"**reward** {f.reward_sum:.2f} · **{f.steps_per_s:.0f} steps/s**  \n{last}")
        if len(h.trial) != self._hist_len:
            self._hist_len = len(h.trial)
            if len(h.trial):
                x = h.trial.astype(float)
                self.plot_success.data = (x, h.success_rate)
                if np.isfinite(h.n_states).any():  # agents without states (scripted ones) leave it empty
                    self.plot_states.data = (x, np.nan_to_num(h.n_states, nan=0.0))
            else:
                self.plot_success.data = (np.zeros(1), np.zeros(1))
                self.plot_states.data = (np.zeros(1), np.zeros(1))
        if len(f.rewards):
            n = len(f.rewards)
            self.plot_reward.data = (np.arange(f.step - n + 1, f.step + 1, dtype=float), f.rewards)

    def _learner(self, f: Frame) -> None:
        cls = view_for(f.learner)
        if cls is not self._view_type:
            if self.view is not None:
                self.view.remove()
            with self.learner_box:
                self.view = cls(self.server.gui)
            self._view_type = cls
        self.view.update(f.learner)
        eps = getattr(f.learner, "epsilon", None)
        if isinstance(eps, float) and eps != self.exploration.value:
            self.exploration.value = eps
