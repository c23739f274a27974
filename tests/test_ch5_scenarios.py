"""Chapter 5's scenarios end to end with small budgets: the summary keys of the issue, metrics, figures, the
hierarchy's following rate rising; a bad graph on the command line."""

from __future__ import annotations

import csv
import json

import numpy as np


def _rows(path):
    with open(path, newline="") as f:
        return list(csv.DictReader(f))


def test_ch5_navigate_end_to_end_the_hierarchy_takes_over(lab_cmd, tmp_path):
    proc = lab_cmd("run", "ch5-navigate", "--steps", "3000", "--out", str(tmp_path), "--no-progress")
    assert proc.returncode == 0, proc.stderr
    s = json.loads((tmp_path / "summary.json").read_text())
    assert set(s["learners"]) == {"hierarchy", "monolithic"} and s["wall_s"] > 0
    for v in s["learners"].values():
        assert {"steps_to_follow_90", "following_last", "round_trips_per_1000"} <= set(v)
    assert [x["states"] for x in s["layers"]] == [83, 83, s["layers"][0]["modules"] * s["layers"][1]["modules"]]
    rows = _rows(tmp_path / "metrics.csv")
    assert len(rows) == 30 and int(rows[-1]["step"]) == 3000
    h = [float(r["hierarchy_following"]) for r in rows]
    assert h[0] == 0.0 and max(h[10:]) >= 0.5  # it starts on the initial controller, then its policy takes over
    assert s["learners"]["hierarchy"]["targets_reached"] >= 10  # and the round trips go on
    for name in ("fig5_9_ball_layer.png", "fig5_10_goal_layer.png", "fig5_11_higher_layer.png",
                 "fig5_12_following.png"):
        assert (tmp_path / name).stat().st_size > 1000, name


def test_ch5_shoot_end_to_end(lab_cmd, tmp_path):
    proc = lab_cmd("run", "ch5-shoot", "--trials", "12", "--set", "experience.steps=1500", "--out", str(tmp_path),
                   "--no-progress")
    assert proc.returncode == 0, proc.stderr
    s = json.loads((tmp_path / "summary.json").read_text())
    assert set(s["learners"]) == {"with_experience", "from_scratch", "monolithic"}
    for v in s["learners"].values():
        assert {"steps_to_follow_90", "following_last", "success_rate_last100"} <= set(v) and v["trials"] == 12
    assert "no saved learner" in s["experience"]["source"] and s["experience"]["steps"] == 1500
    ref = s["initial_controller"]  # the reference: the controller alone on the same trials
    assert ref["learned_steps"] == 0 and 0.0 <= ref["success_rate_last100"] <= 1.0
    rows = _rows(tmp_path / "metrics.csv")
    assert len(rows) == 12
    assert float(ref["success_rate_last100"]) == np.mean([int(r["initial_controller_goal"]) for r in rows])
    e = [float(r["with_experience_following"]) for r in rows]
    assert max(e) > 0.0  # the lower layers learned in the navigation take part in the shots
    for name in ("fig5_13_ball_layer.png", "fig5_14_goal_layer.png", "fig5_15_following.png", "success_rate.png"):
        assert (tmp_path / name).stat().st_size > 1000, name


def test_a_bad_graph_on_the_command_line_is_one_line_and_exit_code_2(lab_cmd):
    proc = lab_cmd("run", "ch5-navigate", "--set", 'graph.layers=["a = perspective/ball", "b = multiplicative(a, c)"]',
                   "--set", "graph.max_modules=[10, 2]", "--steps", "10")
    assert proc.returncode == 2
    err = proc.stderr.strip()
    assert "\n" not in err and "layer 'b': unknown input 'c'; allowed: a, b" in err


def test_ch5_shoot_reuses_the_learner_file_of_a_navigation_run(lab_cmd, tmp_path):
    nav = tmp_path / "nav"
    proc = lab_cmd("run", "ch5-navigate", "--steps", "300", "--out", str(nav), "--no-progress")
    assert proc.returncode == 0, proc.stderr
    assert (nav / "learner.npz").stat().st_size > 1000
    out = tmp_path / "shoot"
    proc = lab_cmd("run", "ch5-shoot", "--trials", "2", "--set", f'experience.learner="{nav}"', "--out", str(out),
                   "--no-progress")
    assert proc.returncode == 0, proc.stderr
    s = json.loads((out / "summary.json").read_text())
    assert s["experience"]["source"].startswith(f"loaded from {nav / 'learner.npz'}")
    assert s["experience"]["steps"] == 300
    proc = lab_cmd("run", "ch5-shoot", "--trials", "2", "--set", f'experience.learner="{tmp_path / "nothing"}"',
                   "--out", str(tmp_path / "bad"), "--no-progress")
    assert proc.returncode == 2 and "nothing" in proc.stderr and "\n" not in proc.stderr.strip()


def test_the_shooting_reference_is_the_initial_controller_alone_even_where_a_learner_could_act(tmp_path):
    """With handle_threshold 0 the monolithic learner can handle every situation, so it drives at once; the
    reference run on the same trials must still be the initial controller's alone."""
    from lab.config import load_scenario
    from lab.experiments import ch5, ch5_shoot
    from lab.experiments.base import RunContext

    sc = load_scenario("ch5-shoot", ["run.trials=2", "learner.handle_threshold=0.0", "task.time_limit=3.0"])
    ctx = RunContext(out=tmp_path, progress=False)
    tasks = ch5.tasks_of(sc)
    driven = ch5_shoot.shoot_run(sc, "monolithic", "monolithic", 2, ctx, tasks)
    assert driven["learned"].sum() > 0  # the learner does act here
    ref = ch5_shoot.shoot_run(sc, "initial controller", "monolithic", 2, ctx, tasks, initial_only=True)
    assert ref["learned"].sum() == 0 and ref["agent"].by_initial  # its last step too was the controller's
