"""`lab serve`: the runtime loop, the viser server and the dashboard, started and stopped together."""

from __future__ import annotations

import signal
import sys
import threading
import time
from dataclasses import dataclass
from pathlib import Path

import viser

from lab.errors import UserError
from lab.heap import trim_heap, tune_heap
from lab.paths import recording_target
from lab.runtime import AgentFactory, LoadLearner, Runtime, StartRecording, default_agent
from lab.server.dashboard import Dashboard
from lab.server.guard import Access, GuiChecks, MessageGuard, guarded_viser, origins, probe_port

TRIM_S = 30.0  # how often freed heap goes back to the OS


class _Housekeeping(threading.Thread):
    def __init__(self, period: float = TRIM_S):
        super().__init__(name="lab-housekeeping", daemon=True)
        self.period = period
        self.done = threading.Event()

    def run(self) -> None:
        while not self.done.wait(self.period):
            if not trim_heap():
                return

DEFAULT_SCENARIO = "ch3-shoot"  # a learner that visibly learns in the first minute (issue 21)
LOCAL_HOSTS = ("127.0.0.1", "localhost", "::1")


@dataclass
class LabServer:
    """A running lab: the loop, the web server and the dashboard."""

    runtime: Runtime
    server: viser.ViserServer
    dashboard: Dashboard
    host: str
    port: int
    access: Access
    guard: MessageGuard
    housekeeping: _Housekeeping | None = None

    @property
    def base_url(self) -> str:
        host = "127.0.0.1" if self.host in ("0.0.0.0", "") else "::1" if self.host == "::" else self.host
        host = f"[{host}]" if ":" in host else host
        return f"http://{host}:{self.port}"

    @property
    def url(self) -> str:
        """The page's URL with the session's token (Jupyter's style): the link to open."""
        token = self.access.token
        return f"{self.base_url}/?token={token}" if token else f"{self.base_url}/"

    def stop(self) -> None:
        """Stop the dashboard, then the loop (closing a recording), then the web server."""
        if self.housekeeping is not None:
            self.housekeeping.done.set()
        self.dashboard.stop()
        self.runtime.stop()
        self.server.stop()


def start(scenario: str | None = None, host: str = "127.0.0.1", port: int = 8080, record: Path | None = None,
          seed: int | None = None, *, make_agent: AgentFactory = default_agent, mode: str = "realtime",
          rate_hz: float = 15.0, record_dir: Path | None = None, token: bool | str = True,
          load: Path | None = None, runs_dir: Path | None = None, allow_origins: tuple[str, ...] = (),
          log=None) -> LabServer:
    """Build the runtime (validating the scenario first), start viser (behind the access checks and the
    message guard of :mod:`lab.server.guard`), the dashboard and the loop. ``token``: True for a fresh
    random token, a string for that one, False for none (``--no-token``)."""
    # The loop thread is pure Python and CPU-bound; with the default 5 ms GIL switch interval every GIL
    # hand-back of the dashboard and viser threads (each numpy / OpenCV call) waits up to 5 ms behind it.
    sys.setswitchinterval(0.001)
    tune_heap()  # a long-running process: large freed blocks go back to the OS (lab.heap)
    if record is not None:
        record = recording_target(Path(record))
    port = probe_port(host, port)
    runtime = Runtime(scenario or DEFAULT_SCENARIO, seed, make_agent=make_agent, mode=mode)
    if load is not None:  # a saved learner: its scenario and state (a bad file stops here, one line)
        runtime.apply(LoadLearner(str(load)))
    if record is not None:
        runtime.apply(StartRecording(str(record)))  # before the loop starts: same thread, no race
    access = Access(host, port, allow_origins=origins(allow_origins), log=log)
    if token is False:
        access.token = None
    elif isinstance(token, str):
        access.token = token
    checks = GuiChecks()
    guard = MessageGuard(checks)
    server = guarded_viser(access, guard, label="lab", verbose=False)
    # the dashboard's handles are built on viser's event loop thread, like everything it does later
    dashboard = Dashboard.on_viser_thread(server, runtime, rate_hz=rate_hz, record_dir=record_dir,
                                          runs_dir=runs_dir, checks=checks)
    runtime.start()
    dashboard.start()
    housekeeping = _Housekeeping()
    housekeeping.start()
    return LabServer(runtime, server, dashboard, host, server.get_port(), access, guard, housekeeping)


def serve(scenario: str | None = None, host: str = "127.0.0.1", port: int = 8080, record: Path | None = None,
          seed: int | None = None, *, record_dir: Path | None = None, token: bool = True,
          allow_origins: tuple[str, ...] = (), load: Path | None = None) -> int:
    """Serve the dashboard until Ctrl-C (or SIGTERM); the recording is flushed and closed on the way out."""
    if record_dir is not None and (record_dir.exists() and not record_dir.is_dir()):
        raise UserError(f"--record-dir {record_dir}: is a file, not a folder")
    Path("runs").mkdir(exist_ok=True)

    def log(line: str) -> None:
        sys.stderr.write(line + "\n")

    lab = start(scenario, host, port, record, seed, record_dir=record_dir, token=token,
                allow_origins=allow_origins, log=log, load=load)
    if host not in LOCAL_HOSTS:
        sys.stderr.write(f"lab: warning: listening on {host}: anyone who can reach this address and has the "
                         f"token can control the lab{'' if token else ' (--no-token: anyone at all)'}\n")
    if lab.port != port and port != 0:
        sys.stderr.write(f"lab: port {port} is busy; using {lab.port}\n")
    done = threading.Event()

    def _term(signum, frame):  # SIGTERM ends like Ctrl-C
        raise KeyboardInterrupt

    if threading.current_thread() is threading.main_thread():
        signal.signal(signal.SIGTERM, _term)
        signal.signal(signal.SIGHUP, _term)  # the terminal closed: close the recording like Ctrl-C
        # a process started in the background by a shell inherits SIGINT ignored: stop on it all the same
        signal.signal(signal.SIGINT, signal.default_int_handler)
    try:
        # announced only now: a Ctrl-C (or SIGINT) sent as soon as the line is read stops the lab
        print(f"lab: serving {lab.runtime.frame.scenario.name} at {lab.url}  (Ctrl-C stops)", flush=True)
        while not done.wait(0.5):
            pass
    except KeyboardInterrupt:
        pass
    finally:
        rec = lab.runtime.recorder
        path = rec.path if rec is not None else None
        lab.stop()
        if path is not None:
            print(f"lab: recording closed: {path} ({Path(path).stat().st_size} bytes)", flush=True)
        print(f"lab: stopped after {lab.runtime.frame.step} steps", flush=True)
    time.sleep(0)
    return 0
