"""`lab serve`: the runtime loop, the viser server and the dashboard, started and stopped together."""

from __future__ import annotations

import signal
import sys
import threading
import time
from dataclasses import dataclass
from pathlib import Path

import viser

from lab.runtime import AgentFactory, LoadLearner, Runtime, StartRecording, default_agent
from lab.server.dashboard import Dashboard

DEFAULT_SCENARIO = "random-walk"
LOCAL_HOSTS = ("127.0.0.1", "localhost", "::1")


@dataclass
class LabServer:
    """A running lab: the loop, the web server and the dashboard."""

    runtime: Runtime
    server: viser.ViserServer
    dashboard: Dashboard
    host: str
    port: int

    @property
    def url(self) -> str:
        host = f"[{self.host}]" if ":" in self.host else self.host
        return f"http://{host}:{self.port}"

    def stop(self) -> None:
        """Stop the dashboard, then the loop (closing a recording), then the web server."""
        self.dashboard.stop()
        self.runtime.stop()
        self.server.stop()


def start(scenario: str | None = None, host: str = "127.0.0.1", port: int = 8080, record: Path | None = None,
          seed: int | None = None, *, make_agent: AgentFactory = default_agent, mode: str = "realtime",
          rate_hz: float = 15.0, record_dir: Path | None = None, load: Path | None = None) -> LabServer:
    """Build the runtime (validating the scenario first), start viser, the dashboard and the loop."""
    # The loop thread is pure Python and CPU-bound; with the default 5 ms GIL switch interval every GIL
    # hand-back of the dashboard and viser threads (each numpy / OpenCV call) waits up to 5 ms behind it.
    sys.setswitchinterval(0.001)
    runtime = Runtime(scenario or DEFAULT_SCENARIO, seed, make_agent=make_agent, mode=mode)
    if load is not None:  # a saved learner: its scenario and state (a bad file stops here, one line)
        runtime.apply(LoadLearner(str(load)))
    if record is not None:
        runtime.apply(StartRecording(str(record)))  # before the loop starts: same thread, no race
    server = viser.ViserServer(host=host, port=port, label="lab", verbose=False)
    dashboard = Dashboard(server, runtime, rate_hz=rate_hz, record_dir=record_dir)
    runtime.start()
    dashboard.start()
    return LabServer(runtime, server, dashboard, host, server.get_port())


def serve(scenario: str | None = None, host: str = "127.0.0.1", port: int = 8080, record: Path | None = None,
          seed: int | None = None, load: Path | None = None) -> int:
    """Serve the dashboard until Ctrl-C (or SIGTERM); the recording is flushed and closed on the way out."""
    if host not in LOCAL_HOSTS:
        sys.stderr.write(f"lab: warning: listening on {host}: anyone who can reach this address can control "
                         f"the lab\n")
    Path("runs").mkdir(exist_ok=True)
    lab = start(scenario, host, port, record, seed, load=load)
    if lab.port != port:
        sys.stderr.write(f"lab: port {port} is busy; using {lab.port}\n")
    print(f"lab: serving {lab.runtime.frame.scenario.name} at {lab.url}  (Ctrl-C stops)", flush=True)
    done = threading.Event()

    def _term(signum, frame):  # SIGTERM ends like Ctrl-C
        raise KeyboardInterrupt

    if threading.current_thread() is threading.main_thread():
        signal.signal(signal.SIGTERM, _term)
        # a process started in the background by a shell inherits SIGINT ignored: stop on it all the same
        signal.signal(signal.SIGINT, signal.default_int_handler)
    try:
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
