"""A recording survives SIGKILL (issue 14): flushed every second, a killed session's file reads back with
rerun's reader up to at most 2 s before the kill."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time

import pytest
from conftest import ROOT
from rerun.chunk import RrdReader

SESSION = """
import sys, time
from lab.runtime import Runtime, StartRecording
rt = Runtime("random-walk", 0, mode="realtime")
rt.apply(StartRecording(sys.argv[1]))
rt.start()
while True:
    print(rt.frame.step, time.monotonic(), flush=True)
    time.sleep(0.05)
"""


def steps_in(path) -> list[int]:
    out: list[int] = []
    for chunk in RrdReader(str(path)).stream():
        if "step" in chunk.timeline_names:
            out.extend(chunk.to_record_batch().column("step").to_pylist())
    return out


@pytest.mark.filterwarnings("ignore:RRD file has no footer")
def test_a_session_killed_with_sigkill_leaves_a_file_readable_to_two_seconds_before(tmp_path):
    path = tmp_path / "killed.rrd"
    # rerun's own batcher would flush every 200 ms; hold it back so the test measures the recorder's timer
    env = {**os.environ, "RERUN_FLUSH_TICK_SECS": "100000", "RERUN_FLUSH_NUM_BYTES": str(2**40),
           "RERUN_FLUSH_NUM_ROWS": str(2**40)}
    proc = subprocess.Popen([sys.executable, "-c", SESSION, str(path)], cwd=ROOT, stdout=subprocess.PIPE, text=True,
                            env=env)
    try:
        lines = []
        t0 = time.monotonic()
        while time.monotonic() - t0 < 60:
            line = proc.stdout.readline()
            lines.append(line)
            if int(line.split()[0]) > 150:  # about 5 s of real time
                break
        proc.send_signal(signal.SIGKILL)
        proc.wait(10)
    finally:
        if proc.poll() is None:
            proc.kill()
    step_at_kill = int(lines[-1].split()[0])
    rate = (step_at_kill - int(lines[0].split()[0])) / max(float(lines[-1].split()[1]) - float(lines[0].split()[1]),
                                                           1e-9)
    steps = steps_in(path)  # .store() would fail: a killed file has no footer; .stream() reads its chunks
    assert steps, "nothing readable after the kill"
    assert max(steps) >= step_at_kill - 2.0 * rate, (max(steps), step_at_kill, rate)
