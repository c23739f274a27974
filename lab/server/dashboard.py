"""The dashboard: viser GUI panels and the 3D field over one :class:`~lab.runtime.Runtime`.

The GUI is shared (``server.gui``, ``server.scene``), so every browser sees the same lab. Callbacks only build
command objects and :meth:`Runtime.submit` them; a refused command comes back as a notification to the page
that sent it and as the status line's notice for all pages, and the field shows the value in force again.
Values from a page are checked before viser stores them (:mod:`lab.server.guard`).

Threads: viser 1.1.1 wakes its asyncio event loop from whatever thread queues a message, calling
``asyncio.Event.set()`` off the loop thread (``AsyncMessageBuffer.push``); racing the loop, that raised
``deque mutated during iteration``. The only thread on which touching viser's handles is safe is viser's
event loop thread itself (where its ``async def`` callbacks run), so every GUI and scene change here runs
there: the callbacks are ``async`` and results of the simulation loop come back through :meth:`_post`.

A push (issue 23): the dashboard's own thread reads the runtime's latest frame at ``rate_hz``, draws and
encodes what changed into an :class:`~lab.server.outbox.Outbox` (unchanged values and pictures are dropped
there, a picture shown twice is encoded once), and hands the outbox to viser's thread, which only stores
the values and queues the messages (:meth:`_apply`). When no page has taken the previous push yet, the
frame is dropped instead of queued (:meth:`_pages_behind`), and when the pushes would take more than
``BUDGET`` of a core the dashboard lowers its own rate and says so on the status line (:meth:`_adapt`).
The simulation loop never waits for the dashboard.
"""

from __future__ import annotations

import asyncio
import fcntl
import struct
import termios
import threading
import time
import traceback
from collections.abc import Callable, Mapping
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
from lab.paths import free_name, inside, plain_name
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
from lab.server.field3d import JPEG_QUALITY, FieldScene
from lab.server.guard import SEED_MAX, GuiChecks, check_integer
from lab.server.learners import LearnerFilesPanel
from lab.server.outbox import Outbox, ViewContext, ViewGui
from lab.server.views import view_for
from lab.world import commands as wc

BUDGET = 0.10  # at most this share of one core for the dashboard's pushes (composing and applying them; viser's
# sending them comes on top): the loop keeps >= 85 % of its core (issue 23)
MIN_RATE_HZ = 2.0  # the lowest rate the dashboard lowers itself to
PAGE_BACKLOG = 128 * 1024  # bytes waiting for a page beyond which it counts as behind (a ch. 4 push: ~50 kB)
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


def default_recording_name() -> str:
    return f"session-{time.strftime('%Y%m%d-%H%M%S')}.rrd"


def _unsent(connection: Any) -> int:
    """Bytes written to a page's websocket that it has not taken yet: asyncio's buffer and the socket's send
    queue (``TIOCOUTQ``)."""
    try:
        transport = connection.transport
        n = transport.get_write_buffer_size()
        sock = transport.get_extra_info("socket")
        if sock is not None:
            n += struct.unpack("i", fcntl.ioctl(sock.fileno(), termios.TIOCOUTQ, b"\0\0\0\0"))[0]
        return n
    except (AttributeError, OSError, ValueError):  # closing, or not a socket this knows
        return 0


def _on_loop(fn: Callable[[Any], Any]) -> Callable[[Any], Any]:
    """A viser callback that runs on viser's event loop thread (viser runs ``async def`` callbacks there)."""

    async def callback(event: Any) -> None:
        fn(event)

    return callback


class Dashboard:
    """All panels of the page; :meth:`refresh` pushes one frame to them."""

    def __init__(self, server: viser.ViserServer, runtime: Runtime, rate_hz: float = 15.0,
                 record_dir: Path | None = None, checks: GuiChecks | None = None, runs_dir: Path | None = None):
        self.server, self.runtime = server, runtime
        self.loop: asyncio.AbstractEventLoop = server._event_loop
        self.checks = checks or GuiChecks()
        self.period = 1.0 / rate_hz
        self.max_rate_hz = self.rate_hz = float(rate_hz)
        self._out = Outbox()
        self._push_lock = threading.Lock()
        self._wake = threading.Event()
        self._force = True  # the first push sends everything
        self._last_msg = -1  # the broadcast buffer's id of the last message of the last push
        self._cost_avg: float | None = None  # seconds of CPU per push (moving average), for the rate
        self.dropped = 0  # frames not pushed because no page had taken the previous one (for benchmarks, tests)
        self.compose_s = 0.0  # CPU of the pushes on the dashboard thread (drawing, comparing, encoding)
        self.encode_s = 0.0  # of it, in the image encoders (OpenCV, out of the interpreter lock)
        self.apply_s = 0.0  # CPU of the pushes on viser's thread (storing values, queueing messages)
        self.record_dir = Path(record_dir) if record_dir is not None else Path("runs") / "recordings"
        self._in_force: dict[str, Any] = {}  # input uuid -> the value the loop accepted (shown after a refusal)
        self._loading: str | None = None  # "loading scenario ..." while a LoadScenario is on its way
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
        self.refresh_s = 0.0  # wall time spent pushing them
        gui = server.gui
        gui.configure_theme(show_share_button=False, control_width="large", titlebar_content=None)
        f = runtime.frame
        self.status = gui.add_markdown("")
        self.notice = gui.add_markdown("")
        self.hint = gui.add_markdown("")  # the scenario's own "what is happening, what to try" ([scenario] hint)
        self.run_buttons = gui.add_button_group("Run", ("Play", "Pause", "Step", "Reset"),
                                                hint="Play / Pause the loop, one control Step, Reset = new trial")
        self.run_buttons.on_click(_on_loop(self._on_run_button))
        tabs = gui.add_tab_group()
        with tabs.add_tab("Run", viser.Icon.PLAYER_PLAY):
            names = [p.stem for p in scenario_files()]
            if f.scenario.name not in names:
                names.append(f.scenario.name)
            self.scenario_names = tuple(names)
            self.scenario = gui.add_dropdown("Scenario", tuple(names), initial_value=f.scenario.name,
                                             hint="Rebuilds the world and the agent (what was learned is "
                                                  "discarded)")
            self.scenario.on_update(_on_loop(self._on_scenario))
            self.seed = gui.add_number("Seed", f.seed, step=1, min=0, max=SEED_MAX,
                                       hint="Seed of the world and the agent; changing it restarts the scenario "
                                            "(what was learned is discarded)")
            self.checks.expect(self.seed, lambda v: check_integer(v, "Seed", 0, SEED_MAX))
            self.seed.on_update(_on_loop(self._on_seed))
            self.speed = gui.add_dropdown("Speed", tuple(SPEEDS), initial_value=self._speed_name(f))
            self.speed.on_update(_on_loop(lambda e: self._send(SetSpeed(SPEEDS[self.speed.value]), e,
                                                               (self.speed,))))
            self.exploration = gui.add_number("Exploration rate", 0.1, step=0.05, min=0.0, max=1.0,
                                              hint="Probability of a random action (learners only), in [0, 1]")
            self.exploration.on_update(_on_loop(lambda e: self._send(
                ac.SetExploration(float(self.exploration.value)), e, (self.exploration,))))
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
            self.target_buttons.on_click(_on_loop(self._on_target_button))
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
                # the run folders of `lab run` and runs/learners (recordings have their own folder)
                self.learner_files = LearnerFilesPanel(gui, runtime, self._send, Path(runs_dir or "runs"),
                                                       post=self._post)
        with tabs.add_tab("World", viser.Icon.WORLD):
            sc = f.scenario
            self.floor_click = gui.add_dropdown("Floor click", ("place ball", "place robot", "nothing"),
                                                initial_value="place ball")
            self.floor_click.on_update(_on_loop(lambda _: setattr(self.field, "floor_click",
                                                                  self.floor_click.value)))
            self.diameter = gui.add_number("Ball diameter (m)", float(sc.ball.diameter), step=0.01)
            self.diameter.on_update(_on_loop(lambda e: self._send(wc.SetBallDiameter(float(self.diameter.value)),
                                                                  e, (self.diameter,))))
            self.friction = gui.add_number("Rolling friction", float(sc.ball.rolling_friction), step=0.01)
            self.friction.on_update(_on_loop(lambda e: self._send(wc.SetFriction(float(self.friction.value)), e,
                                                                  (self.friction,))))
            self.pixel_noise = gui.add_number("Camera noise (grey levels)", float(sc.noise.pixel_sigma), step=1.0)
            self.miss = gui.add_number("Missed detections (probability)", float(sc.noise.miss_prob), step=0.05)
            for h in (self.pixel_noise, self.miss):
                h.on_update(_on_loop(lambda e: self._send(SetCameraNoise(float(self.pixel_noise.value),
                                                                         float(self.miss.value)), e,
                                                          (self.pixel_noise, self.miss))))
            self.motor_noise = gui.add_number("Motor noise (relative)", float(sc.noise.motor_sigma), step=0.05)
            self.motor_noise.on_update(_on_loop(lambda e: self._send(
                wc.SetMotorNoise(float(self.motor_noise.value)), e, (self.motor_noise,))))
            gui.add_markdown("Click the ball or the robot in the 3D view to show its handle, then drag the "
                             "handle (the robot's ring turns it); or click the floor. Changes apply at the next "
                             "control step.")
        with tabs.add_tab("Record", viser.Icon.DEVICE_FLOPPY):
            self.record_path = gui.add_text("Recording name", default_recording_name(),
                                            hint=f"a file name ending in .rrd (no folders), saved in "
                                                 f"{self.record_dir}/; an existing file is never overwritten")
            self.record_buttons = gui.add_button_group("Recording", ("Start", "Stop"))
            self.record_buttons.on_click(_on_loop(self._on_record_button))
            self.record_info = gui.add_markdown("not recording")
        server.on_client_connect(lambda _: self.push_soon())
        self.field = FieldScene(server, self.runtime.submit, lambda cam, xy: self._post(self._on_board_click, cam,
                                                                                       xy))
        for h in (self.scenario, self.seed, self.speed, self.exploration, self.diameter, self.friction,
                  self.pixel_noise, self.miss, self.motor_noise):
            self._in_force[h._impl.uuid] = h.value

    @classmethod
    def on_viser_thread(cls, server: viser.ViserServer, runtime: Runtime, **kwargs: Any) -> Dashboard:
        """Build the dashboard on viser's event loop thread (a page may connect while the handles are made)."""

        async def build() -> Dashboard:
            return cls(server, runtime, **kwargs)

        return asyncio.run_coroutine_threadsafe(build(), server._event_loop).result(timeout=120.0)

    # -- viser's event loop thread ----------------------------------------------------------------------------
    def _post(self, fn: Callable[..., Any], *args: Any) -> None:
        """Run ``fn(*args)`` on viser's event loop thread (at once if already there)."""
        if self._on_viser_thread():
            fn(*args)
            return
        try:
            self.loop.call_soon_threadsafe(self._guarded, fn, *args)
        except RuntimeError:  # the loop is closed: the server stopped
            pass

    def _on_viser_thread(self) -> bool:
        try:
            return asyncio.get_running_loop() is self.loop
        except RuntimeError:
            return False

    @staticmethod
    def _guarded(fn: Callable[..., Any], *args: Any) -> None:
        try:
            fn(*args)
        except Exception:  # a page that left, a removed handle: the dashboard goes on
            traceback.print_exc()

    def _call(self, fn: Callable[[], Any]) -> Future:
        """``fn()`` on viser's event loop thread; a future of its result (for the refresh thread)."""

        async def run() -> Any:
            return fn()

        return asyncio.run_coroutine_threadsafe(run(), self.loop)

    # -- thread ---------------------------------------------------------------------------------------------
    def start(self) -> Dashboard:
        self._thread = threading.Thread(target=self._run, name="lab-dashboard", daemon=True)
        self._thread.start()
        return self

    def stop(self) -> None:
        self._wake.set()
        self._stop.set()
        if self._thread is not None:
            self._thread.join(2.0)

    def _run(self) -> None:
        while not self._stop.is_set():
            t0 = time.perf_counter()
            try:
                self.refresh()
            except RuntimeError:  # the event loop is closed: the server stopped
                if self.loop.is_closed():
                    return
                traceback.print_exc()
            except Exception:  # the page must keep going whatever one frame did
                if not self._stop.is_set():
                    traceback.print_exc()
            self._wake.wait(max(0.0, 1.0 / self.rate_hz - (time.perf_counter() - t0)))
            self._wake.clear()

    def _on_loop(self, fn: Callable[[], Any], timeout: float = 30.0) -> Any:
        """``fn()`` on viser's event loop thread, waited for (at once if already there)."""
        if self._on_viser_thread():
            return fn()
        fut: Future = Future()

        def run() -> None:
            if fut.set_running_or_notify_cancel():
                try:
                    fut.set_result(fn())
                except BaseException as e:  # the waiting thread raises it
                    fut.set_exception(e)

        self.loop.call_soon_threadsafe(run)
        return fut.result(timeout=timeout)

    # -- input ----------------------------------------------------------------------------------------------
    def _send(self, command: object, event: Any = None, inputs: tuple = (),
              then: Callable[[BaseException | None], None] | None = None) -> Future | None:
        """Submit a command; when the loop has answered: a refusal goes to the page that sent it, and
        ``inputs`` show the value in force again (or keep the new one as in force); ``then(error)`` runs on
        viser's thread."""
        client = getattr(event, "client", None)
        if event is not None and client is None:  # a value the dashboard itself set (viser calls back)
            return None
        values = {h._impl.uuid: h.value for h in inputs}
        fut = self.runtime.submit(command)

        def answered(e: BaseException | None) -> None:
            if e is None:
                self._in_force.update(values)
            else:
                for h in inputs:
                    if h._impl.uuid in self._in_force and h.value != self._in_force[h._impl.uuid]:
                        h.value = self._in_force[h._impl.uuid]
                if client is not None:
                    self._tell(client, "Refused" if isinstance(e, UserError) else "Error", str(e))
            if then is not None:
                then(e)

        fut.add_done_callback(lambda f: self._post(answered, f.exception()))
        return fut

    def _tell(self, client: Any, title: str, text: str, color: str = "red") -> None:
        if client.client_id not in self.server.get_clients():  # the page has gone
            return
        try:
            client.add_notification(title, text, color=color, auto_close_seconds=8.0)
        except Exception:  # the page may have gone
            pass

    def _on_run_button(self, event: Any) -> None:
        v = self.run_buttons.value
        cmd = {"Play": Play(), "Pause": Pause(), "Step": StepOnce(1), "Reset": NewTrial()}.get(v)
        if cmd is not None:
            self._send(cmd, event)

    def _on_scenario(self, event: Any) -> None:
        name = self.scenario.value
        if name not in self.scenario_names:  # the guard lets only the picker's names through; twice is safer
            return
        if name != self.runtime.frame.scenario.name:
            self._load(name, self._seed_value(), event, (self.scenario,))

    def _seed_value(self) -> int:
        return int(self.seed.value)  # checked by the guard: an integer in [0, 2^32 - 1]

    def _on_seed(self, event: Any) -> None:
        v = self._seed_value()
        if v != self.runtime.frame.seed:
            self._load(self.runtime.frame.scenario.name, v, event, (self.seed,))

    def _load(self, name: str, seed: int, event: Any, inputs: tuple) -> None:
        """Say at once, to every page, that the scenario is loading and that what was learned is discarded."""
        if self._loading is not None:  # one load at a time: a second waits for the first
            for h in inputs:
                h.value = self._in_force.get(h._impl.uuid, h.value)
            self._notify(event, UserError(f"{self._loading.lstrip('⏳ ').split('...')[0]}: wait until it is loaded"))
            return
        f = self.runtime.frame
        lost = f"{f.trial} trials of learning" if f.trial else "what was learned"
        text = f"loading scenario {name} (seed {seed})... {lost} of {f.scenario.name} is discarded"
        self._loading = f"⏳ {text}"
        self._md(self.notice, self._loading)
        client = getattr(event, "client", None)
        note = None
        if client is not None and client.client_id in self.server.get_clients():
            try:
                note = client.add_notification("Loading", text, loading=True, with_close_button=False)
            except Exception:
                note = None

        def done(e: BaseException | None) -> None:
            self._loading = None
            self._texts.pop(id(self.notice), None)  # the next refresh shows the loop's notice again
            if note is not None and client.client_id in self.server.get_clients():
                try:
                    note.remove()
                except Exception:
                    pass
            if e is None and client is not None:
                n = self.runtime.frame.notice
                self._tell(client, "Loaded", n.text if n else f"{name} (seed {seed}): the learner starts anew",
                           "blue")
            self.refresh(force=True)

        self._send(LoadScenario(name, seed), event, inputs, then=done)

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
            self._tell(client, "Refused", str(e))

    def _on_board_click(self, camera: str, xy: tuple[float, float]) -> None:
        f = self.runtime.frame
        current = dict(f.learner.target or {}) if isinstance(f.learner, HierarchySnapshot) else {}
        current[f"{camera}/{self.target_object.value}"] = (round(xy[0], 3), round(xy[1], 3))
        self.target_text.value = format_target(current)
        self._send(ac.SetTarget(centroids=current))

    def _on_record_button(self, event: Any) -> None:
        if self.record_buttons.value == "Start":
            try:
                name = plain_name(self.record_path.value, ".rrd", "recording name")
                path = inside(self.record_dir, name)
                if path.exists() or path.is_symlink():
                    raise UserError(f"{name}: a file of that name already exists in {self.record_dir}; it is "
                                    f"never overwritten: pick another name (e.g. {free_name(self.record_dir, name)})")
            except UserError as e:
                self._notify(event, e)
                return
            self._send(StartRecording(str(path)), event)
        else:
            def next_name(e: BaseException | None) -> None:
                if e is None:
                    self.record_path.value = free_name(self.record_dir, default_recording_name())

            self._send(StopRecording(), event, then=next_name)

    # -- output ---------------------------------------------------------------------------------------------
    def _md(self, handle: viser.GuiMarkdownHandle, text: str) -> None:
        if self._texts.get(id(handle)) != text:
            self._texts[id(handle)] = text
            if self._on_viser_thread():  # a callback (the loader's notice): at once
                handle.content = text
            else:
                self._out.set(handle, "content", text)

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
        """Push the runtime's latest frame to every panel (only what changed). From viser's thread (a callback)
        it asks the dashboard's thread to push at once instead."""
        if self._on_viser_thread():
            if force:
                self.push_soon()
            else:
                self._wake.set()
            return
        with self._push_lock:
            self._push(force)

    def push_soon(self) -> None:
        """Ask the dashboard's thread for a full push now (from any thread)."""
        self._force = True
        self._wake.set()

    def _push(self, force: bool) -> None:
        force = force or self._force
        f = self.runtime.frame
        if f.serial == self._serial and not force:
            return
        if not force and not self.server.get_clients():  # nobody looks: a page that connects gets a push
            return
        if not force and self._pages_behind():
            self.dropped += 1
            self._adapt(None)
            return
        self._force = False
        t0, c0, e0 = time.perf_counter(), time.thread_time(), self._out.encode_s
        self._serial = f.serial
        new_session = f.session != self._session
        if new_session:
            self._on_loop(lambda: self._new_session(f))
        self._status(f)
        images = self._cameras(f, new_session)
        self.field.update(f, images, self._target_label(f), self._out, self._on_loop)
        self._learning(f)
        self._learner(f)
        compose = time.thread_time() - c0
        apply = self._on_loop(self._apply)
        self.compose_s += compose
        self.encode_s += self._out.encode_s - e0
        self.apply_s += apply
        self.refreshes += 1
        self.refresh_s += time.perf_counter() - t0
        self._adapt(compose + apply)

    def _apply(self) -> float:
        """Viser's thread: the outbox's values into the handles, their messages queued as one batch."""
        c0 = time.thread_time()
        with self.server.atomic():
            self._out.apply()
        self._last_msg = self._buffer().message_counter - 1
        return time.thread_time() - c0

    def _buffer(self) -> Any:
        return self.server._websock_server._broadcast_buffer  # viser 1.1.1: the messages every page gets

    def _pages_behind(self) -> bool:
        """True when pages are connected and every one is behind: it has not yet taken the last message of
        the previous push from viser's buffer, or more than ``PAGE_BACKLOG`` bytes wait in its socket (the
        page, or the network, is slower than the pushes). A new push would only queue: drop it."""
        ws = self.server._websock_server
        cursors = dict(self._buffer().generator_cursors)
        conns = dict(ws._live_connections)
        if not cursors and not conns:
            return False
        return all(cursors.get(cid, -1) < self._last_msg or _unsent(conn) > PAGE_BACKLOG
                   for cid, conn in (conns or dict.fromkeys(cursors)).items())

    def _adapt(self, cost: float | None) -> None:
        """Lower the rate when the pushes (CPU seconds each, moving average) would take more than ``BUDGET``
        of a core or a page cannot keep up (``cost`` None: a dropped frame); raise it back when they cost
        less again."""
        if cost is not None:
            self._cost_avg = cost if self._cost_avg is None else 0.8 * self._cost_avg + 0.2 * cost
        if self._cost_avg is None:
            return
        rate = min(self.max_rate_hz, BUDGET / max(self._cost_avg, 1e-6))
        if cost is None:  # a page is behind: a little slower than now
            rate = min(rate, 0.9 * self.rate_hz)
        elif rate > self.rate_hz:  # back up slowly
            rate = min(rate, self.rate_hz * 1.1 + 0.1)
        self.rate_hz = max(MIN_RATE_HZ, min(self.max_rate_hz, rate))

    def cost(self) -> dict[str, float]:
        """The pushes' cost so far, per push (for ``lab bench --serve``)."""
        n = max(self.refreshes, 1)
        return {"dashboard_push_cpu_ms": round((self.compose_s + self.apply_s) / n * 1e3, 3),
                "dashboard_push_compose_cpu_ms": round(self.compose_s / n * 1e3, 3),
                "dashboard_push_encode_ms": round(self.encode_s / n * 1e3, 3),
                "dashboard_push_interpreter_ms": round((self.compose_s + self.apply_s - self.encode_s) / n * 1e3, 3),
                "dashboard_push_apply_cpu_ms": round(self.apply_s / n * 1e3, 3),
                "dashboard_frames_dropped": self.dropped, "dashboard_rate_hz_now": round(self.rate_hz, 1),
                "dashboard_values_sent": self._out.sets, "dashboard_values_unchanged": self._out.unchanged,
                "dashboard_images_encoded": self._out.encoded, "dashboard_images_shared": self._out.shared}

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
                                                              format="jpeg", jpeg_quality=JPEG_QUALITY),
                                    self.server.gui.add_image(np.zeros((8, 8, 3), np.uint8),
                                                              label=f"{cam} detections", format="jpeg",
                                                              jpeg_quality=JPEG_QUALITY))
        sc = f.scenario
        self._md(self.hint, f"💡 {sc.scenario.hint}" if sc.scenario.hint else "")
        for handle, value in ((self.diameter, sc.ball.diameter), (self.friction, sc.ball.rolling_friction),
                              (self.pixel_noise, sc.noise.pixel_sigma), (self.miss, sc.noise.miss_prob),
                              (self.motor_noise, sc.noise.motor_sigma)):
            handle.value = float(value)
        for h in (self.scenario, self.seed, self.diameter, self.friction, self.pixel_noise, self.miss,
                  self.motor_noise):
            self._in_force[h._impl.uuid] = h.value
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
                              f"agent {f.agent_name}{self._rate_note()}")
        n = f.notice
        icon = {"info": "ℹ️", "warning": "⚠️", "error": "⛔"}
        self._md(self.notice, self._loading or (f"{icon.get(n.level, '')} {n.text}" if n else ""))
        lines = [f"- {e.step} · trial {e.trial}: {e.text}" for e in reversed(f.log[-10:])]
        self._md(self.events, "**Events** (newest first)  \n" + "\n".join(lines))
        r = f.recording
        if r is None:
            self._md(self.record_info, "not recording")
        else:
            self._md(self.record_info, f"{'**recording**' if r.active else 'closed'}: `{r.path}` · "
                                       f"{r.size_bytes / 1e6:.2f} MB")

    def _rate_note(self) -> str:
        """What the status line says when the dashboard has lowered its own rate (see :meth:`_adapt`)."""
        if self.rate_hz >= self.max_rate_hz - 0.5:
            return ""
        return (f"  \n⏬ page updates at {self.rate_hz:.0f} Hz, lowered from {self.max_rate_hz:.0f} Hz so the loop "
                f"keeps its speed ({self.dropped} frames dropped for a slow page)")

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
                self._out.set(raw, "image", view.image)
                self._out.set(det, "image", ann)  # the camera's board shows it too: encoded once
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
                self._out.set(self.plot_success, "data", (x, h.success_rate))
                if np.isfinite(h.n_states).any():  # agents without states (scripted ones) leave it empty
                    self._out.set(self.plot_states, "data", (x, np.nan_to_num(h.n_states, nan=0.0)))
            else:
                self._out.set(self.plot_success, "data", (np.zeros(1), np.zeros(1)))
                self._out.set(self.plot_states, "data", (np.zeros(1), np.zeros(1)))
        if len(f.rewards):
            n = len(f.rewards)
            self._out.set(self.plot_reward, "data", (np.arange(f.step - n + 1, f.step + 1, dtype=float), f.rewards))

    def _learner(self, f: Frame) -> None:
        cls = view_for(f.learner)
        if cls is not self._view_type:
            if self.view is not None:
                self.view.remove()
            # the view runs here, on the dashboard's thread: its additions go to viser's thread, its
            # assignments to the push's outbox (lab.server.outbox.ViewGui)
            self.view = cls(ViewGui(self.server.gui, ViewContext(self._on_loop, self._out, self.learner_box)))
            self._view_type = cls
        self.view.update(f.learner)
        eps = getattr(f.learner, "epsilon", None)
        if isinstance(eps, float) and eps != self._in_force.get(self.exploration._impl.uuid):
            self._out.set(self.exploration, "value", eps)
            self._in_force[self.exploration._impl.uuid] = eps
