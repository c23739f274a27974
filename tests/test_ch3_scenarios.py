"""Chapter 3 scenarios end to end with small budgets: outputs, seeds, variants, the ball change, learning."""

from __future__ import annotations

import csv
import json

import pytest

from lab.config import load_scenario
from lab.errors import UserError

KEYS = ("trials", "success_rate_last20", "success_rate_last100", "n_states", "n_data", "trials_to_50", "baseline",
        "wall_s", "steps")


def test_the_ch3_scenarios_load_with_their_settings():
    shoot = load_scenario("ch3-shoot")
    assert shoot.scenario.kind == "ch3" and shoot.perspective.hfov_deg == 65.0 and not shoot.omni.enabled
    assert shoot.task.kind == "shoot" and shoot.learner.optimal_rate == 0.9 and shoot.run.trials >= 1500
    assert load_scenario("ch3-ball-change").ch3.change_trial == 500
    assert load_scenario("ch3-exploration").ch3.values == (0.9, 0.7, 0.5)
    th = load_scenario("ch3-threshold").ch3
    assert th.vary == "fit_threshold" and len(th.values) == 2


def test_bad_learner_values_are_one_line_errors():
    with pytest.raises(UserError, match=r"\[learner\] optimal_rate = 1.5: must be a number in \[0, 1\]"):
        load_scenario("ch3-shoot", ["learner.optimal_rate=1.5"])
    with pytest.raises(UserError, match="vary"):
        load_scenario("ch3-shoot", ["ch3.vary='optimal_rate'"])
    with pytest.raises(UserError, match="unknown key 'epsilon'"):
        load_scenario("ch3-shoot", ["learner.epsilon=0.1"])
    # the thesis's rules beside ours (3.6 step 3, 3.7)
    with pytest.raises(UserError, match=r"\[learner\] split = 'kmeans': must be one of 'cluster', 'residual'$"):
        load_scenario("ch3-shoot", ["learner.split='kmeans'"])
    with pytest.raises(UserError, match=r"\[learner\] composite = 'direct': must be one of 'occupied', 'product'$"):
        load_scenario("ch3-shoot", ["learner.composite='direct'"])
    with pytest.raises(UserError, match=r"composite = 'product' with max_segments = 6: .* 6\^7 states; "
                                        r"max_segments must be <= 5 with it$"):
        load_scenario("ch3-exploration", ["learner.composite='product'"])  # its max_segments is 6
    ok = load_scenario("ch3-shoot", ["learner.split='cluster'", "learner.composite='product'"]).learner
    assert (ok.split, ok.composite) == ("cluster", "product")


def test_ch3_shoot_writes_the_summary_metrics_and_figures(lab_cmd, tmp_path):
    proc = lab_cmd("run", "ch3-shoot", "--trials", "4", "--set", "task.time_limit=2.0", "--out", str(tmp_path),
                   "--no-progress")
    assert proc.returncode == 0, proc.stderr
    s = json.loads((tmp_path / "summary.json").read_text())
    assert all(k in s for k in KEYS) and s["trials"] == 4
    assert set(s["n_data"]) == {"left-forward", "forward", "right-forward", "left-backward", "backward",
                                "right-backward", "stop"}
    assert all(k in s["baseline"] for k in ("trials", "success_rate_last20", "n_states", "trials_to_50"))
    rows = list(csv.DictReader(open(tmp_path / "metrics.csv")))
    assert len(rows) == 4 and {"goal", "sr20", "n_states", "baseline_goal"} <= set(rows[0])
    for fig in ("fig3_6_success_states", "fig3_7_state_space", "fig3_8_trajectories", "fig3_14_state_space_sequence"):
        assert (tmp_path / f"{fig}.png").stat().st_size > 1000


def test_several_seeds_give_means_and_each_summary(lab_cmd, tmp_path):
    proc = lab_cmd("run", "ch3-shoot", "--seeds", "0-1", "--jobs", "2", "--trials", "2", "--set",
                   "task.time_limit=1.5", "--out", str(tmp_path), "--no-progress")
    assert proc.returncode == 0, proc.stderr
    s = json.loads((tmp_path / "summary.json").read_text())
    assert [x["seed"] for x in s["seeds"]] == [0, 1] and all(k in s for k in KEYS)
    assert s["steps"] == pytest.approx(sum(x["steps"] for x in s["seeds"]) / 2)
    rates = [x["success_rate_last100"] for x in s["seeds"]]
    assert s["spread"]["success_rate_last100"]["sd"] == pytest.approx(abs(rates[0] - rates[1]) / 2 ** 0.5)
    assert (tmp_path / "fig3_6_success_states.png").exists() and (tmp_path / "seed-1" / "metrics.csv").exists()


def test_spread_over_seeds_is_the_sample_sd_and_its_standard_error():
    from lab.experiments.ch3 import _spread

    seeds = [{"success_rate_last100": r, "n_states": n, "success_rate_all": 0.5, "success_rate_last20": None}
             for r, n in ((0.6, 40), (0.8, 50), (0.7, 60))]
    out = _spread(seeds)
    assert out["success_rate_last100"]["sd"] == pytest.approx(0.1)  # sqrt(((-0.1)^2 + 0.1^2 + 0) / 2)
    assert out["success_rate_last100"]["sem"] == pytest.approx(0.1 / 3 ** 0.5)
    assert out["n_states"]["sd"] == pytest.approx(10.0) and out["success_rate_all"]["sd"] == 0.0
    assert out["success_rate_last20"] == {"sd": None, "sem": None}  # no seed has a number


def test_variants_and_ball_change_run(lab_cmd, tmp_path):
    out = tmp_path / "exp"
    proc = lab_cmd("run", "ch3-exploration", "--trials", "2", "--set", "task.time_limit=1.5", "--out", str(out),
                   "--no-progress")
    assert proc.returncode == 0, proc.stderr
    s = json.loads((out / "summary.json").read_text())
    assert list(s["variants"]) == ["optimal_rate=0.9", "optimal_rate=0.7", "optimal_rate=0.5"]
    assert all("baseline" in v for v in s["variants"].values()) and "ordering" in s
    assert (out / "fig3_10_success_by_optimal_rate.png").exists()
    assert (out / "fig3_11_states_by_optimal_rate.png").exists()
    out = tmp_path / "change"
    proc = lab_cmd("run", "ch3-ball-change", "--trials", "3", "--set", "ch3.change_trial=1", "--set",
                   "task.time_limit=1.5", "--set", "baseline.enabled=false", "--out", str(out), "--no-progress")
    assert proc.returncode == 0, proc.stderr
    s = json.loads((out / "summary.json").read_text())
    assert s["change"]["trial"] == 1 and (out / "fig3_9_ball_change.png").exists()


def test_a_short_seeded_run_learns_to_shoot(lab_cmd, tmp_path):
    # 150 trials of the learner alone (about 15 s on an idle core): the success rate of the last 20 trials at
    # least 0.4 above that of the first 20 (seed 4 scores 0 of the first 20 and 19 of the last 20)
    proc = lab_cmd("run", "ch3-shoot", "--seed", "4", "--trials", "150", "--set", "baseline.enabled=false",
                   "--set", "ch3.snapshots=0", "--set", "ch3.trajectories=0", "--out", str(tmp_path), "--no-progress")
    assert proc.returncode == 0, proc.stderr
    goals = [int(r["goal"]) for r in csv.DictReader(open(tmp_path / "metrics.csv"))]
    first, last = sum(goals[:20]) / 20, sum(goals[-20:]) / 20
    assert len(goals) == 150 and last >= first + 0.4, (first, last)
    s = json.loads((tmp_path / "summary.json").read_text())
    assert s["n_goal_data"] > 0 and s["n_states"] > 1 and "baseline" not in s
