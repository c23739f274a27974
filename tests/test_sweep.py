"""`lab sweep`: grid expansion and the refusal of bad keys, resuming a killed sweep, the aggregate on hand-made
summaries, and the Ray backend against the local one (tiny budgets of the `approach` scenario)."""

from __future__ import annotations

import csv
import json
import math
import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from conftest import ROOT

from lab.errors import UserError
from lab.sweep.grid import is_finished, make_plan, split_values
from lab.sweep.report import report, scalars, stats

# -- the grid ---------------------------------------------------------------------------------------------------


def test_grid_expands_every_combination_times_every_seed():
    plan = make_plan("random-walk", [3, 4], ["noise.pixel_sigma=0,2", "walk.hold_max=20,40,60"], steps=30)
    assert [tuple(c.values.values()) for c in plan.cells] == [(0.0, 20), (0.0, 40), (0.0, 60),
                                                              (2.0, 20), (2.0, 40), (2.0, 60)]
    assert len(plan.runs) == 12 and len({r.folder for r in plan.runs}) == 12
    for r in plan.runs:  # each run's resolved configuration has its cell's values, its seed and the budget
        assert r.config["noise"]["pixel_sigma"] == r.cell.values["noise.pixel_sigma"]
        assert r.config["walk"]["hold_max"] == r.cell.values["walk.hold_max"]
        assert r.config["run"]["seed"] == r.seed and r.config["run"]["steps"] == 30
        assert r.folder == f"{r.cell.folder}/seed-{r.seed}"
    assert plan.runs[0].folder == "noise.pixel_sigma=0.0__walk.hold_max=20/seed-3"
    assert [r.seed for r in plan.runs[:2]] == [3, 4]
    # a value with commas inside brackets or quotes is one value
    assert split_values('[0.0, 1.0],[-1.0, 0.5], "a,b" ,x') == ["[0.0, 1.0]", "[-1.0, 0.5]", '"a,b"', "x"]
    plan = make_plan("random-walk", [0], ["placement.robot_x=[-1.0, 0.0],[0.0, 1.0]"])
    assert [c.values["placement.robot_x"] for c in plan.cells] == [[-1.0, 0.0], [0.0, 1.0]]
    assert make_plan("random-walk", [0, 1, 2]).cells[0].folder == "default"  # no grid: one setting


def _one_line_error(proc: subprocess.CompletedProcess) -> str:
    assert proc.returncode == 2, (proc.returncode, proc.stdout, proc.stderr)
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1, proc.stderr
    return lines[0]


@pytest.mark.parametrize("grid, set_value", [
    ("noise.pixel_sigma=0,abc", "noise.pixel_sigma=abc"),
    ("noise.pixel_sigma=1,-2", "noise.pixel_sigma=-2"),
    ("noise.nokey=1,2", "noise.nokey=1"),
])
def test_bad_grid_values_get_the_set_error_naming_grid_and_nothing_runs(lab_cmd, tmp_path, grid, set_value):
    out = tmp_path / "sweep"
    line = _one_line_error(lab_cmd("sweep", "random-walk", "--seeds", "0-1", "--grid", grid, "--out", str(out)))
    set_line = _one_line_error(lab_cmd("run", "random-walk", "--set", set_value))
    assert line == set_line.replace("--set", "--grid")
    assert not out.exists()


def test_unknown_section_and_other_refusals_name_the_flag(lab_cmd, tmp_path):
    line = _one_line_error(lab_cmd("sweep", "random-walk", "--seeds", "0", "--grid", "nosection.key=1,2"))
    assert "--grid 'nosection.key=1,2': unknown section 'nosection'; allowed:" in line and "walk" in line
    cases = [
        (["justtext"], {}, "must look like section.key=v1,v2"),
        (["run.seed=1,2"], {}, "--seeds"),
        (["noise.pixel_sigma=1,2", "noise.pixel_sigma=3"], {}, "given twice"),
        (["noise.pixel_sigma=1,1.0"], {}, "the value 1.0 is given twice"),
        (["noise.pixel_sigma=1,2"], {"overrides": ["noise.pixel_sigma=3"]}, "also given by --set"),
        (["run.steps=10,20"], {"steps": 5}, "also given by --steps"),
        (["walk.hold_min=30", "walk.hold_max=10,40"], {},  # a cell whose keys do not fit together
         "--grid cell walk.hold_min=30, walk.hold_max=10: "),
        (["walk.hold_min=5,50"], {}, "hold_min must not exceed hold_max (the value 50)"),
    ]
    for grid, kw, words in cases:
        with pytest.raises(UserError) as e:
            make_plan("random-walk", [0], grid, **kw)
        assert words in str(e.value), (grid, str(e.value))
    with pytest.raises(UserError, match="--trials does not apply"):
        make_plan("random-walk", [0], trials=3)
    line = _one_line_error(lab_cmd("sweep", "random-walk", "--grid", "noise.pixel_sigma=1,2"))
    assert "--seeds A-B is required" in line


# -- resume -----------------------------------------------------------------------------------------------------


def test_a_run_is_finished_only_with_a_summary_of_its_configuration_and_seed(tmp_path):
    plan = make_plan("approach", [0], ["approach.forward=0.6,0.8"], trials=1)
    run = plan.runs[0]
    folder = tmp_path / run.folder
    folder.mkdir(parents=True)
    assert not is_finished(tmp_path, run)
    summary = {"seed": 0, "success_rate": 1.0, "provenance": {"scenario": {"config": run.config}}}
    (folder / "summary.json").write_text(json.dumps(summary))
    assert is_finished(tmp_path, run) and not is_finished(tmp_path, plan.runs[1])
    for changed in ({"seed": 1}, {"provenance": {"scenario": {"config": plan.runs[1].config}}}, {"provenance": {}}):
        (folder / "summary.json").write_text(json.dumps({**summary, **changed}))
        assert not is_finished(tmp_path, run), changed
    (folder / "summary.json").write_text(json.dumps(summary)[:40])  # cut off by a kill while writing
    assert not is_finished(tmp_path, run)


def _sweep(*extra: str, out: Path, progress: bool = False) -> subprocess.CompletedProcess:
    args = [sys.executable, "-m", "lab", "sweep", "approach", "--seeds", "0-1", "--grid", "approach.forward=0.6,0.8",
            "--trials", "1", "--jobs", "1", "--out", str(out), *extra]
    return subprocess.run(args + ([] if progress else ["--no-progress"]), capture_output=True, text=True,
                          timeout=600, cwd=ROOT)


def _finished(out: Path) -> dict[str, int]:
    return {str(p.parent.relative_to(out)): p.stat().st_mtime_ns for p in out.glob("*/seed-*/summary.json")}


def test_a_killed_sweep_restarted_runs_only_the_missing_runs(tmp_path):
    out = tmp_path / "sweep"
    plan = make_plan("approach", [0, 1], ["approach.forward=0.6,0.8"], trials=1)
    args = [sys.executable, "-m", "lab", "sweep", "approach", "--seeds", "0-1", "--grid", "approach.forward=0.6,0.8",
            "--trials", "1", "--jobs", "1", "--out", str(out), "--no-progress"]
    proc = subprocess.Popen(args, cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                            start_new_session=True)
    deadline = time.monotonic() + 300
    while not _finished(out) and time.monotonic() < deadline and proc.poll() is None:
        time.sleep(0.02)
    os.killpg(proc.pid, signal.SIGKILL)  # the driver and its worker, mid-sweep
    proc.wait()
    done = _finished(out)
    assert 0 < len(done) < len(plan.runs), f"not killed halfway: {len(done)} of {len(plan.runs)} runs finished"
    assert sum(is_finished(out, r) for r in plan.runs) == len(done)
    again = _sweep(out=out)
    assert again.returncode == 0, again.stderr
    assert f"{len(done)} already done, {len(plan.runs) - len(done)} to run" in again.stderr
    s = json.loads((out / "sweep.json").read_text())["sweep"]
    assert (s["ran"], s["skipped"], s["failed"]) == (len(plan.runs) - len(done), len(done), 0)
    after = _finished(out)
    assert set(after) == {r.folder for r in plan.runs}
    assert all(after[f] == t for f, t in done.items())  # the finished runs were not run again
    # complete: nothing runs; --force reruns all (with a progress bar over runs and the time left)
    third = _sweep(out=out)
    assert "4 already done, 0 to run" in third.stderr and _finished(out) == after
    forced = _sweep("--force", out=out, progress=True)
    assert forced.returncode == 0 and "4/4" in forced.stderr
    assert re.search(r"<\d\d:\d\d,\s+[\d.]+(s/run|run/s)", forced.stderr), forced.stderr  # elapsed<left, rate
    assert all(_finished(out)[f] != t for f, t in after.items())
    # another resolved configuration (a --set) is another run: all run again
    changed = _sweep("--set", "approach.turn=0.4", out=out)
    assert "0 already done, 4 to run" in changed.stderr


# -- the aggregate ----------------------------------------------------------------------------------------------


def _hand_made(out: Path) -> None:
    """Two settings of approach.forward, 3 and 2 seeds, with summaries written by hand."""
    plan = make_plan("approach", [0, 1, 2], ["approach.forward=0.6,0.8"], trials=5)
    values = {  # (success_rate, median_steps, reach.ok) per run, in plan order
        0: (0.5, 100.0, True), 1: (0.7, None, False), 2: (0.9, 140.0, True),
        3: (1.0, 50.0, True), 4: (0.0, 70.0, True),
    }
    for i, (rate, steps, ok) in values.items():
        r = plan.runs[i]
        (out / r.folder).mkdir(parents=True)
        summary = {"scenario": "approach", "seed": r.seed, "trials": 5, "success_rate": rate, "median_steps": steps,
                   "reach": {"ok": ok, "layers": [3, 1]}, "paths": [[0, 1], [2, 3]], "wall_s": 1.0 + i,
                   "provenance": {"scenario": {"name": "approach", "config": r.config}}}
        (out / r.folder / "summary.json").write_text(json.dumps(summary))


def test_the_aggregate_per_setting_is_mean_sd_and_standard_error_by_hand(tmp_path):
    _hand_made(tmp_path)
    result = report(tmp_path)
    assert result["grid_keys"] == ["approach.forward"] and result["n_runs"] == 5
    a, b = result["cells"]
    assert a["cell"] == "approach.forward=0.6" and a["seeds"] == [0, 1, 2] and b["seeds"] == [0, 1]
    # 0.5, 0.7, 0.9: mean 0.7, s.d. sqrt(((-.2)^2 + 0 + .2^2) / 2) = 0.2, s.e. 0.2 / sqrt(3)
    assert a["metrics"]["success_rate"] == pytest.approx({"mean": 0.7, "sd": 0.2, "sem": 0.2 / math.sqrt(3), "n": 3})
    # 1.0, 0.0: mean 0.5, s.d. sqrt(0.5), s.e. sqrt(0.5) / sqrt(2) = 0.5
    assert b["metrics"]["success_rate"] == pytest.approx({"mean": 0.5, "sd": math.sqrt(0.5), "sem": 0.5, "n": 2})
    # a null is not a number: 100, 140 -> n 2, s.d. sqrt(800) = 28.28
    assert a["metrics"]["median_steps"] == pytest.approx({"mean": 120.0, "sd": math.sqrt(800), "sem": 20.0, "n": 2})
    assert a["metrics"]["reach.ok"]["mean"] == pytest.approx(2 / 3)  # booleans: the fraction true
    assert a["metrics"]["reach.layers.0"] == {"mean": 3.0, "sd": 0.0, "sem": 0.0, "n": 3}
    assert "paths.0" not in a["metrics"]  # a list of lists is not a scalar
    with open(tmp_path / "sweep.csv", newline="") as f:
        rows = list(csv.DictReader(f))
    assert [(r["approach.forward"], r["seed"], r["success_rate"]) for r in rows] == [
        ("0.6", "0", "0.5"), ("0.6", "1", "0.7"), ("0.6", "2", "0.9"), ("0.8", "0", "1.0"), ("0.8", "1", "0.0")]
    assert rows[1]["median_steps"] == "" and rows[0]["reach.layers.1"] == "1" and "provenance" not in rows[0]
    assert result["figures"] == ["sweep_success_rate.png", "sweep_median_steps.png"]
    assert all((tmp_path / f).stat().st_size > 5000 for f in result["figures"])


def test_report_rewrites_the_results_from_the_folders(lab_cmd, tmp_path):
    _hand_made(tmp_path)
    proc = lab_cmd("sweep", "--report", str(tmp_path))
    assert proc.returncode == 0, proc.stderr
    assert "approach.forward=0.6  (n=3)  success_rate 0.7 ± 0.2" in proc.stdout
    first = json.loads((tmp_path / "sweep.json").read_text())
    (tmp_path / "sweep.csv").unlink()
    (tmp_path / "sweep_success_rate.png").unlink()
    (tmp_path / "approach.forward=0.8" / "seed-1" / "summary.json").unlink()  # a run removed
    assert lab_cmd("sweep", "--report", str(tmp_path)).returncode == 0
    second = json.loads((tmp_path / "sweep.json").read_text())
    assert second["cells"][0] == first["cells"][0] and second["cells"][1]["metrics"]["success_rate"]["n"] == 1
    assert (tmp_path / "sweep.csv").is_file() and (tmp_path / "sweep_success_rate.png").is_file()
    assert "no finished runs" in _one_line_error(lab_cmd("sweep", "--report", str(tmp_path / "approach.forward=0.6")))


def test_scalars_and_stats():
    assert scalars({"a": 1, "b": {"c": None, "d": "x"}, "e": [1.5, 2], "provenance": {"x": 1}}) == {
        "a": 1, "b.c": None, "b.d": "x", "e.0": 1.5, "e.1": 2}
    assert stats([2.0]) == {"mean": 2.0, "sd": None, "sem": None, "n": 1}
    assert stats([None, "x"]) == {"mean": None, "sd": None, "sem": None, "n": 0}


# -- Ray --------------------------------------------------------------------------------------------------------


def test_ray_missing_is_one_line_how_to_install(tmp_path):
    code = ("import sys; sys.modules['ray'] = None; from lab.cli import main; "
            f"sys.exit(main(['sweep', 'approach', '--seeds', '0-1', '--trials', '1', '--out', {str(tmp_path)!r}, "
            "'--ray']))")
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120, cwd=ROOT)
    line = _one_line_error(proc)
    assert "--ray needs Ray" in line and "pip install -e '.[ray]'" in line
    assert not any(tmp_path.iterdir())


def _without_time(summary: dict) -> dict:
    return {k: v for k, v in summary.items() if k not in ("wall_s", "provenance")}


def test_ray_backend_gives_the_local_backends_results(tmp_path):
    try:
        import ray
    except ImportError:
        if os.environ.get("CI"):
            raise RuntimeError("Ray is required in CI (pip install -e '.[test,ray]')") from None
        pytest.skip("Ray is not installed (the optional extra: pip install -e '.[ray]')")
    from lab.sweep.command import run_plan

    plan = make_plan("approach", [0, 1], ["approach.forward=0.6,0.8"], trials=2)
    assert run_plan(plan, tmp_path / "local", jobs=2, progress=False) == 0
    ray.init(num_cpus=2, include_dashboard=False, logging_level="WARNING")
    try:
        assert ray.cluster_resources()["CPU"] == 2
        assert run_plan(plan, tmp_path / "ray", ray=True, progress=False) == 0
        local, remote = tmp_path / "local", tmp_path / "ray"
        for r in plan.runs:
            files = sorted(p.name for p in (local / r.folder).iterdir())
            assert files == sorted(p.name for p in (remote / r.folder).iterdir())
            assert "summary.json" in files and "metrics.csv" in files
            a, b = (json.loads((d / r.folder / "summary.json").read_text()) for d in (local, remote))
            assert _without_time(a) == _without_time(b) and a["seed"] == r.seed
            assert a["provenance"]["scenario"]["config"] == b["provenance"]["scenario"]["config"]
            assert (local / r.folder / "metrics.csv").read_bytes() == (remote / r.folder / "metrics.csv").read_bytes()
        sl, sr = (json.loads((d / "sweep.json").read_text()) for d in (local, remote))
        assert sr["sweep"]["backend"] == "ray" and sr["sweep"]["ran"] == 4
        strip = [{k: v for k, v in c["metrics"].items() if k != "wall_s"} for c in sl["cells"]]
        assert strip == [{k: v for k, v in c["metrics"].items() if k != "wall_s"} for c in sr["cells"]]
        # resumable the same way: nothing left to run
        assert run_plan(plan, remote, ray=True, progress=False) == 0
        assert json.loads((remote / "sweep.json").read_text())["sweep"]["skipped"] == 4
    finally:
        ray.shutdown()


def test_help_lists_sweep_and_its_flags(lab_cmd):
    assert "sweep" in lab_cmd("--help").stdout
    out = lab_cmd("sweep", "--help").stdout
    for flag in ("--seeds", "--grid", "--set", "--jobs", "--out", "--steps", "--trials", "--force", "--report",
                 "--ray"):
        assert flag in out
