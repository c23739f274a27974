"""rerun recordings: `lab run --record` read back with rerun's own reader, and learner snapshots logged."""

from __future__ import annotations

from fake_learners import ch3_snapshot, hierarchy_snapshot
from rerun.chunk import RrdReader

from lab.config import load_scenario
from lab.record import FileRecorder, learner_values


def _read(path):
    chunks = list(RrdReader(str(path)).store().stream())
    return {c.entity_path for c in chunks}, set().union(*(set(c.timeline_names) for c in chunks))


def test_lab_run_records_world_cameras_features_and_timelines(lab_cmd, tmp_path):
    rrd = tmp_path / "x.rrd"
    proc = lab_cmd("run", "random-walk", "--steps", "200", "--record", str(rrd), "--out", str(tmp_path / "out"),
                   "--no-progress")
    assert proc.returncode == 0, proc.stderr
    paths, timelines = _read(rrd)
    assert {"/world/robot", "/world/ball", "/world/field/walls", "/world/field/goal", "/camera/perspective/image",
            "/camera/omni/image", "/camera/perspective/image/detections", "/features/perspective/goal/seen",
            "/features/omni/ball/seen", "/learner/reward", "/events"} <= paths
    assert {"step", "trial", "sim_time"} <= timelines


def test_learner_snapshots_become_learner_entities_and_events(tmp_path):
    rrd = tmp_path / "l.rrd"
    rec = FileRecorder(rrd, load_scenario("random-walk"))
    rec.learner(ch3_snapshot(), step=3, trial=0)
    rec.learner(hierarchy_snapshot(active=1), step=4, trial=0)
    rec.event("module 3 added")
    rec.close()
    paths, _ = _read(rrd)
    assert {"/learner/n_states", "/learner/epsilon", "/learner/layer0/goal_activation",
            "/learner/layer1/behavior_activation", "/learner/layer0/q_table_size", "/events"} <= paths


def test_learner_values_flatten_the_snapshot_contract():
    v = learner_values(ch3_snapshot())
    assert v["n_states"] == 3 and v["current_state"] == 1 and v["data/F"] == 120
    h = learner_values(hierarchy_snapshot(active=2))
    assert h["layer0/active"] == 2 and h["layer0/n_modules"] == 4 and h["layer1/q_table_size"] == 32
    d = learner_values({"torques": (0.5, -0.5), "hold_left": 3, "name": "x"})
    assert set(d) == {"torques", "hold_left"} and d["hold_left"] == 3.0 and d["torques"].tolist() == [0.5, -0.5]


def test_the_readme_reads_a_recording_back(lab_cmd, tmp_path):
    """The README's Python block that reads a recording runs as written on a real recording."""
    import re
    import subprocess
    import sys
    from pathlib import Path

    readme = (Path(__file__).resolve().parent.parent / "README.md").read_text()
    block = re.search(r"```python\n(from rerun.chunk import RrdReader.*?)```", readme, re.S).group(1)
    rrd = tmp_path / "session.rrd"
    proc = lab_cmd("run", "random-walk", "--steps", "120", "--record", str(rrd), "--out", str(tmp_path / "o"),
                   "--no-progress")
    assert proc.returncode == 0, proc.stderr
    out = subprocess.run([sys.executable, "-c", block.replace("runs/session.rrd", str(rrd))], capture_output=True,
                         text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    n_seen = int(out.stdout.split()[0])
    assert 0 < n_seen <= 120 and "events, the first: 'scenario random-walk" in out.stdout
