"""Each bad command line of issue 14 ends in one line on stderr and exit code 2 -- no traceback, no hang."""

from __future__ import annotations

import os
import re
import signal
import socket
import subprocess
import sys
import time

import pytest
from conftest import ROOT


def one_line_error(proc: subprocess.CompletedProcess, *words: str) -> str:
    lines = proc.stderr.strip().splitlines()
    assert proc.returncode == 2, proc.stderr
    assert len(lines) == 1 and "Traceback" not in proc.stderr, proc.stderr
    for w in words:
        assert w in lines[0], lines[0]
    return lines[0]


def test_a_scenario_file_that_is_not_utf8(lab_cmd, tmp_path):
    bad = tmp_path / "latin1.toml"
    bad.write_bytes("[scenario]\nkind = \"random-walk\"\ndescription = \"caf\xe9\"\n".encode("latin-1"))
    one_line_error(lab_cmd("run", str(bad), "--no-progress"), "not UTF-8", "latin1.toml")


@pytest.mark.parametrize("case", ["missing folder", "a folder", "x.txt", "existing file"])
def test_run_record_paths(lab_cmd, tmp_path, case):
    (tmp_path / "folder.rrd").mkdir()
    (tmp_path / "old.rrd").write_bytes(b"an earlier recording")
    path, words = {"missing folder": (tmp_path / "nope" / "x.rrd", ("does not exist",)),
                   "a folder": (tmp_path / "folder.rrd", ("is a folder",)),
                   "x.txt": (tmp_path / "x.txt", ("must end in .rrd",)),
                   "existing file": (tmp_path / "old.rrd", ("never overwritten",))}[case]
    one_line_error(lab_cmd("run", "random-walk", "--steps", "5", "--no-progress", "--record", str(path),
                           "--out", str(tmp_path / "out")), "--record", *words)
    assert (tmp_path / "old.rrd").read_bytes() == b"an earlier recording"


def test_run_out_on_an_existing_file(lab_cmd, tmp_path):
    (tmp_path / "f").write_text("x")
    one_line_error(lab_cmd("run", "random-walk", "--steps", "5", "--no-progress", "--out", str(tmp_path / "f")),
                   "--out", "is a file, not a folder")


@pytest.mark.parametrize("args,words", [(("--port", "70000"), ("--port", "[0, 65535]")),
                                        (("--host", "999.1.1.1"), ("--host 999.1.1.1", "not a valid address")),
                                        (("--host", "192.0.2.7"), ("not an address of this machine",)),
                                        (("--record-dir", "README.md"), ("--record-dir", "is a file")),
                                        (("--allow-origin", "evil"), ("--allow-origin",))])
def test_serve_refuses_bad_flags_at_once(lab_cmd, args, words):
    one_line_error(lab_cmd("serve", *args, timeout=300), *words)  # they used to hang (a timeout fails the test)


def test_serve_on_a_busy_port_says_which_port_it_uses(tmp_path):
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        s.listen()
        busy = s.getsockname()[1]
        proc = subprocess.Popen([sys.executable, "-m", "lab", "serve", "--port", str(busy)], cwd=tmp_path,
                                stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                                env={"PYTHONPATH": str(ROOT), **{k: v for k, v in os.environ.items()
                                                                 if k != "PYTHONPATH"}})
        try:
            line = ""
            t0 = time.monotonic()
            while "serving" not in line and time.monotonic() - t0 < 60:
                line = proc.stdout.readline()
            proc.send_signal(signal.SIGINT)
            out, err = proc.communicate(timeout=30)
        finally:
            if proc.poll() is None:
                proc.kill()
    used = int(re.search(r"http://127\.0\.0\.1:(\d+)/\?token=", line).group(1))
    assert used != busy and f"lab: port {busy} is busy; using {used}" in err
