"""`lab serve` as a process: prints its URL, warns off localhost, stops on Ctrl-C with a readable recording."""

from __future__ import annotations

import re
import signal
import socket
import subprocess
import sys
import time

from conftest import ROOT
from rerun.chunk import RrdReader


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_serve_prints_the_url_and_ctrl_c_flushes_the_recording(tmp_path):
    rrd = tmp_path / "session.rrd"
    port = _free_port()
    proc = subprocess.Popen([sys.executable, "-m", "lab", "serve", "--port", str(port), "--host", "0.0.0.0",
                             "--record", str(rrd), "--seed", "2"], cwd=tmp_path, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, env={"PYTHONPATH": str(ROOT), **_env()})
    try:
        line = ""
        t0 = time.monotonic()
        while "serving" not in line and time.monotonic() - t0 < 60:
            line = proc.stdout.readline()
        assert re.search(rf"lab: serving ch3-shoot at http://127\.0\.0\.1:{port}/\?token=[\w-]{{20,}} ", line), line
        time.sleep(1.5)
        proc.send_signal(signal.SIGINT)
        out, err = proc.communicate(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 0, err
    assert "anyone who can reach this address and has the token can control the lab" in err
    assert "recording closed" in out
    paths = {c.entity_path for c in RrdReader(str(rrd)).store().stream()}
    assert {"/world/robot", "/camera/perspective/image", "/events"} <= paths


def test_serve_refuses_an_unknown_scenario(lab_cmd):
    proc = lab_cmd("serve", "--scenario", "nope", "--port", str(_free_port()))
    assert proc.returncode == 2
    assert proc.stderr.strip().splitlines()[-1].startswith("lab: error: unknown scenario 'nope'; available:")


def _env() -> dict:
    import os

    return {k: v for k, v in os.environ.items() if k != "PYTHONPATH"}
