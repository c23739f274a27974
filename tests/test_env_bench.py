"""The Gymnasium environment and the benchmark's output."""

from __future__ import annotations

import json

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import lab  # noqa: F401  (registers the lab/ ids)


@pytest.mark.parametrize("observation, actions", [("ch4", "torques"), ("ch5", "primitives")])
def test_env_passes_the_gymnasium_checker(observation, actions):
    env = gym.make("lab/Soccer-v0", scenario="random-walk", observation=observation, actions=actions,
                   render_mode="rgb_array")
    check_env(env.unwrapped, skip_render_check=False)
    obs, _ = env.reset(seed=1)
    assert env.observation_space.contains(obs)
    frame = env.render()
    assert frame.ndim == 3 and frame.shape[2] == 3 and frame.dtype == np.uint8


def test_ch3_observation_and_shooting_reward():
    env = gym.make("lab/Soccer-v0", scenario="pca-goal", observation="ch3", actions="primitives",
                   overrides=("ball.enabled=true", "task.kind=shoot", "pca.samples=200"))
    obs, _ = env.reset(seed=0)
    assert obs.shape == (5,)
    _, r, *_ = env.step(1)
    assert r == pytest.approx(-0.1)


def test_bench_json_has_every_key(lab_cmd):
    proc = lab_cmd("bench", "--json", "--repeats", "20")
    assert proc.returncode == 0, proc.stderr
    out = json.loads(proc.stdout)
    for key in ("physics_step_us", "perspective_render_us", "omni_render_us", "perspective_features_us",
                "omni_features_us", "full_loop_us", "steps_per_s_full", "steps_per_s_ch3",
                "component_bound_steps_per_s", "shoot_loop_us", "shoot_env_step_us", "steps_per_s_shoot_loop",
                "steps_per_s_shoot_env", "shoot_env_over_loop"):
        assert key in out and out[key] > 0
    assert out["shoot_env_over_loop"] == pytest.approx(out["shoot_loop_us"] / out["shoot_env_step_us"], abs=2e-3)


def test_bench_runs_report_medians_and_every_run(lab_cmd):
    proc = lab_cmd("bench", "--json", "--repeats", "20", "--runs", "3")
    assert proc.returncode == 0, proc.stderr
    out = json.loads(proc.stdout)  # stdout holds the JSON only
    runs = out["runs"]["steps_per_s_full"]
    assert len(runs) == 3 and out["steps_per_s_full"] == sorted(runs)[1]


def test_median_of_runs():
    from lab.bench import median_of_runs

    one = {"a": 1.0, "s": "x"}
    assert median_of_runs([one]) is one
    out = median_of_runs([{"a": 3.0, "n": 1, "s": "x"}, {"a": 1.0, "n": 5, "s": "y"}, {"a": 2.0, "n": 2, "s": "z"}])
    assert out["a"] == 2.0 and out["n"] == 2.0 and out["s"] == "x"
    assert out["runs"] == {"a": [3.0, 1.0, 2.0], "n": [1, 5, 2]}
