"""baselines-shoot: without the optional extra it says how to install it; with it, a tiny run writes every output."""

from __future__ import annotations

import importlib.util
import json
import subprocess
import sys

import gymnasium as gym
import pytest

import lab  # noqa: F401
from lab.experiments.baselines import TrialLog, _summary

HAVE_SB3 = importlib.util.find_spec("stable_baselines3") is not None and importlib.util.find_spec("torch") is not None
needs_sb3 = pytest.mark.skipif(not HAVE_SB3, reason="the [baselines] extra (stable-baselines3, torch) is not "
                               "installed: pip install -e '.[baselines]'")


def test_without_the_extra_the_scenario_says_how_to_install_it(tmp_path):
    # hide stable_baselines3 whether or not it is installed: the import then fails as on a plain install
    code = ("import sys; sys.modules['stable_baselines3'] = None; from lab.cli import main; "
            f"sys.exit(main(['run', 'baselines-shoot', '--trials', '1', '--no-progress', '--out', {str(tmp_path)!r}]))")
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert proc.returncode == 2
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and "pip install -e '.[baselines]'" in lines[0]
    assert not (tmp_path / "summary.json").exists()


def test_trial_log_records_each_trial_and_the_steps_used():
    env = TrialLog(gym.make("lab/Shoot-v0"))
    env.reset(seed=0)
    for _ in range(410):  # one trial stopped for the full 12 s, then 10 steps of the next
        _, _, terminated, truncated, _ = env.step(6)
        if terminated or truncated:
            env.reset()
    assert env.total == 410
    assert env.rows == [{"trial": 0, "result": "timeout", "goal": 0, "steps": 400, "cum_steps": 400}]


def test_summary_counts_trials_to_fifty_percent_on_a_hand_made_record():
    # 100 failures then successes: the last-100 rate first reaches 0.5 at trial 150
    rows = [{"goal": 0, "steps": 10}] * 100 + [{"goal": 1, "steps": 5}] * 60
    s = _summary(rows)
    assert s["trials"] == 160 and s["trials_to_50"] == 150 and s["steps"] == 1300
    assert s["success_rate_last100"] == pytest.approx(0.6) and s["success_rate_all"] == pytest.approx(60 / 160)


@needs_sb3
def test_a_tiny_run_writes_every_learner_and_the_figure(lab_cmd, tmp_path):
    out = tmp_path / "run"
    proc = lab_cmd("run", "baselines-shoot", "--trials", "2", "--set", "baselines.steps=500",
                   "--set", "baselines.pixel_steps=150", "--out", str(out), "--no-progress")
    assert proc.returncode == 0, proc.stderr
    s = json.loads((out / "summary.json").read_text())
    learners = s["learners"]
    assert set(learners) == {"ch3", "grid", "dqn", "ppo", "dqn-pixels"}
    for k in ("trials", "trials_to_50", "success_rate_last100", "steps"):
        assert all(k in v for v in learners.values())
    assert learners["ch3"]["trials"] == 2 and learners["dqn"]["budget_steps"] == 500
    assert learners["dqn-pixels"]["budget_steps"] == 150
    assert learners["dqn-pixels"]["changed_from_defaults"] == {"buffer_size": 100000}
    assert learners["dqn"]["changed_from_defaults"] == {} and learners["ppo"]["hyperparameters"]["n_steps"] == 2048
    assert (out / "ch3" / "summary.json").is_file() and (out / "success_steps.png").stat().st_size > 1000
    rows = (out / "metrics.csv").read_text().splitlines()
    assert rows[0].startswith("learner,trial,result,goal,steps,cum_steps")
    # a second run reads everything from this one and trains nothing
    again = tmp_path / "again"
    proc = lab_cmd("run", "baselines-shoot", "--set", f"baselines.earlier={out}", "--set", "baselines.learners=[]",
                   "--out", str(again), "--no-progress")
    assert proc.returncode == 0, proc.stderr
    s2 = json.loads((again / "summary.json").read_text())
    assert set(s2["learners"]) == set(learners) and s2["budget_steps"] == learners["ch3"]["steps"]
    assert s2["learners"]["dqn"]["source"] == f"read from {out}"
    assert (again / "metrics.csv").read_text() == (out / "metrics.csv").read_text()
    proc = lab_cmd("run", "baselines-shoot", "--seed", "1", "--set", f"baselines.earlier={out}", "--out",
                   str(tmp_path / "bad"), "--no-progress")
    assert proc.returncode == 2 and "that run has seed 0, this run seed 1" in proc.stderr


@needs_sb3
def test_sb3_training_is_seeded(tmp_path):
    from lab.experiments.base import RunContext
    from lab.experiments.baselines import BaselinesConfig, train

    ctx = RunContext(tmp_path, progress=False)
    a, b, c = (train("dqn", 300, seed, BaselinesConfig(), ctx) for seed in (0, 0, 1))
    assert a["steps"] == 300 and a["policy_checksum"] == b["policy_checksum"] != c["policy_checksum"]


def test_an_earlier_run_is_read_without_the_learner_it_stopped_in(tmp_path):
    from lab.errors import UserError
    from lab.experiments.baselines import _read_earlier, _save

    trials = {"ch3": [{"trial": 0, "result": "goal", "goal": 1, "steps": 50, "cum_steps": 50}],
              "grid": [{"trial": 0, "result": "timeout", "goal": 0, "steps": 400, "cum_steps": 400}],
              "dqn": [{"trial": 0, "result": "stuck", "goal": 0, "steps": 90, "cum_steps": 90}]}
    learners = {k: {**_summary(v), "source": "run in this scenario: ch3/"} for k, v in trials.items() if k != "dqn"}
    _save(tmp_path, {"seed": 2, "learners": learners, "complete": False,
                     "in_progress": {"learner": "dqn", "steps": 10000}}, trials)
    got, rows = _read_earlier(tmp_path, 2)
    assert set(got) == set(rows) == {"ch3", "grid"} and rows["ch3"] == trials["ch3"]
    assert got["ch3"]["source"] == f"read from {tmp_path}" and got["grid"]["steps"] == 400
    with pytest.raises(UserError, match="that run has seed 2, this run seed 3"):
        _read_earlier(tmp_path, 3)
    with pytest.raises(UserError, match="needs the summary.json"):
        _read_earlier(tmp_path / "nothing", 2)
