"""`lab run --checkpoint-every / --resume` and `lab serve --load` as a user runs them (issue 15)."""

from __future__ import annotations

import json
import re
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest
from conftest import ROOT
from test_learnerfile import bad_files, rewrite_manifest

from lab.learnerfile import read_manifest

CH4 = ["--set", "reach.starts=2", "--set", "reach.max_steps=150", "--no-progress"]
CH3 = ["--set", "task.time_limit=4.0", "--set", "ch3.snapshots=3", "--no-progress"]
VARY = ("wall_s", "explore_wall_s", "reach_wall_s", "learner_file", "resumed_from", "provenance")  # not results


def lab(*args: str, cwd: Path, timeout: float = 600) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "lab", *args], capture_output=True, text=True, cwd=cwd,
                          timeout=timeout, env=_env())


def _env() -> dict:
    import os

    return {**{k: v for k, v in os.environ.items() if k != "PYTHONPATH"}, "PYTHONPATH": str(ROOT)}


def same_outputs(a: Path, b: Path, files: tuple[str, ...]) -> None:
    sa, sb = json.loads((a / "summary.json").read_text()), json.loads((b / "summary.json").read_text())
    assert {k: v for k, v in sa.items() if k not in VARY} == {k: v for k, v in sb.items() if k not in VARY}
    for name in files:
        assert (a / name).read_text() == (b / name).read_text(), name


def test_ch4_a_killed_run_resumes_to_the_numbers_of_an_uninterrupted_one(tmp_path):
    whole = lab("run", "ch4-navigate", "--steps", "2400", "--out", "whole", *CH4, cwd=tmp_path)
    assert whole.returncode == 0, whole.stderr
    proc = subprocess.Popen([sys.executable, "-m", "lab", "run", "ch4-navigate", "--steps", "2400", "--out", "cut",
                             "--checkpoint-every", "300", *CH4], cwd=tmp_path, env=_env(),
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    learner = tmp_path / "cut" / "learner.npz"
    try:
        t0 = time.monotonic()
        while time.monotonic() - t0 < 300:
            if learner.exists() and read_manifest(learner)["steps"] >= 300:
                break
            time.sleep(0.02)
    finally:
        proc.kill()
        proc.wait()
    cut_at = read_manifest(learner)["steps"]
    assert 300 <= cut_at < 2400 and cut_at % 300 == 0  # the last checkpoint of a killed run
    resumed = lab("run", "ch4-navigate", "--resume", "cut", "--no-progress", cwd=tmp_path)
    assert resumed.returncode == 0, resumed.stderr
    summary = json.loads((tmp_path / "cut" / "summary.json").read_text())
    assert summary["resumed_from"]["steps"] == cut_at and summary["steps"] == 2400
    same_outputs(tmp_path / "whole", tmp_path / "cut", ("metrics.csv", "reach.csv", "goal_states.json"))
    m = read_manifest(tmp_path / "whole")
    assert (m["steps"], m["agent"]["kind"], m["seed"], m["phase"]) == (2400, "ch4", 0, "explore")


def test_ch3_resume_to_a_larger_budget_gives_the_numbers_of_the_whole_run(tmp_path):
    whole = lab("run", "ch3-shoot", "--trials", "6", "--out", "whole", *CH3, cwd=tmp_path)
    assert whole.returncode == 0, whole.stderr
    part = lab("run", "ch3-shoot", "--trials", "3", "--out", "part", *CH3, cwd=tmp_path)
    assert part.returncode == 0, part.stderr
    resumed = lab("run", "ch3-shoot", "--trials", "6", "--resume", "part", "--no-progress", cwd=tmp_path)
    assert resumed.returncode == 0, resumed.stderr
    # the learner and its uniform-grid baseline (each with its own world) continue; every trial's row is the same
    same_outputs(tmp_path / "whole", tmp_path / "part", ("metrics.csv",))
    assert read_manifest(tmp_path / "part")["trials"] == 6
    # a budget below what the file has done is refused
    back = lab("run", "ch3-shoot", "--trials", "2", "--resume", "part", cwd=tmp_path)
    assert back.returncode == 2 and "--trials 2: the run in the file is already at 6 trials" in back.stderr


@pytest.fixture(scope="module")
def ch4_run(tmp_path_factory):
    folder = tmp_path_factory.mktemp("ch4run")
    proc = lab("run", "ch4-navigate", "--steps", "300", "--out", "r", *CH4, cwd=folder)
    assert proc.returncode == 0, proc.stderr
    return folder / "r"


def _one_line_error(proc: subprocess.CompletedProcess, *parts: str) -> None:
    assert proc.returncode == 2, proc.stderr
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("lab: error: "), proc.stderr
    for p in parts:
        assert p in lines[0], (p, lines[0])


def test_bad_files_are_refused_by_resume_and_by_serve_load(ch4_run, tmp_path):
    cases = bad_files(ch4_run / "learner.npz", tmp_path)
    cases.append(("another agent kind", rewrite_manifest(ch4_run / "learner.npz", tmp_path / "kind.npz",
                                                         **{"agent.kind": "ch3"}), "holds a 'ch3' agent"))
    procs = []
    for name, path, what in cases:
        for cmd in (["run", "ch4-navigate", "--resume", str(path)],
                    ["serve", "--load", str(path), "--port", str(_free_port())]):
            procs.append((name, what, path, subprocess.Popen(
                [sys.executable, "-m", "lab", *cmd], cwd=tmp_path, env=_env(), stdout=subprocess.PIPE,
                stderr=subprocess.PIPE, text=True)))
    for name, what, path, p in procs:
        out, err = p.communicate(timeout=300)
        proc = subprocess.CompletedProcess(p.args, p.returncode, out, err)
        first = what.split(".*")[0].split("\\")[0]
        _one_line_error(proc, f"learner file {path}", first)
        assert "serving" not in out, name  # nothing started
    other = lab("run", "ch3-shoot", "--resume", str(ch4_run), cwd=tmp_path)
    _one_line_error(other, "a learner of scenario 'ch4-navigate', not 'ch3-shoot'")


def test_serve_load_opens_the_file_scenario(ch4_run, tmp_path):
    proc = subprocess.Popen([sys.executable, "-m", "lab", "serve", "--load", str(ch4_run), "--port",
                             str(_free_port())], cwd=tmp_path, env=_env(), stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)
    try:
        line, t0 = "", time.monotonic()
        while "serving" not in line and time.monotonic() - t0 < 120:
            line = proc.stdout.readline()
        assert "lab: serving ch4-navigate at http://127.0.0.1:" in line
        proc.send_signal(signal.SIGINT)
        out, err = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 0, err
    steps = int(re.search(r"stopped after (\d+) steps", out).group(1))
    assert steps >= 300  # the step count continues from the file's


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]
