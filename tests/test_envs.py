"""The Gymnasium tasks: lab/Shoot-v0, lab/ShootPixels-v0, lab/Reach-v0 and lab/Soccer-v0's default."""

from __future__ import annotations

import math

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import lab  # noqa: F401  (registers the ids)
from lab.config import load_scenario
from lab.sense.features import ch3_vector
from lab.sim import Simulation
from lab.world.physics import Pose

IDS = ("lab/Shoot-v0", "lab/ShootPixels-v0", "lab/Reach-v0", "lab/Soccer-v0")


@pytest.mark.parametrize("env_id", IDS)
def test_each_task_passes_the_gymnasium_checker_and_has_an_end(env_id):
    env = gym.make(env_id, render_mode="rgb_array")
    assert env.spec.max_episode_steps is not None
    check_env(env.unwrapped, skip_render_check=False)
    obs, _ = env.reset(seed=0)
    assert env.observation_space.contains(obs)
    frame = env.render()
    assert frame.dtype == np.uint8 and frame.ndim == 3
    doc = type(env.unwrapped).__doc__
    for section in ("## Action Space", "## Observation Space", "## Rewards", "## Starting State", "## Episode End"):
        assert section in doc, f"{env_id}: docstring lacks {section}"
    env.close()


def test_episode_lengths_are_those_of_the_chapters():
    sc = load_scenario("ch3-shoot")
    shoot_steps = math.ceil(sc.task.time_limit / sc.physics.control_period - 1e-9)
    assert shoot_steps == 400
    for env_id in ("lab/Shoot-v0", "lab/ShootPixels-v0", "lab/Soccer-v0"):
        assert gym.spec(env_id).max_episode_steps == shoot_steps
    assert gym.spec("lab/Reach-v0").max_episode_steps == load_scenario("ch4-navigate").reach.max_steps


@pytest.mark.parametrize("env_id", IDS)
def test_async_vector_env_steps_and_seeds_like_single_envs(env_id):
    envs = gym.make_vec(env_id, num_envs=2, vectorization_mode="async")
    try:
        obs, _ = envs.reset(seed=5)
        actions = np.array([1, 2])
        for _ in range(5):
            obs, reward, terminated, truncated, _ = envs.step(actions)
        assert obs.shape == (2,) + envs.single_observation_space.shape
        assert reward.shape == (2,) and not terminated.any()
    finally:
        envs.close()
    # the vector env's sub-envs got seeds 5 and 6: the same as single envs given those seeds
    for k, seed in enumerate((5, 6)):
        env = gym.make(env_id)
        o, _ = env.reset(seed=seed)
        for _ in range(5):
            o, *_ = env.step(int(actions[k]))
        np.testing.assert_array_equal(o, obs[k])
        env.close()


@pytest.mark.parametrize("env_id", IDS)
def test_reset_with_a_seed_then_the_same_actions_give_the_same_observations(env_id):
    rng = np.random.default_rng(3)
    env_a, env_b = gym.make(env_id), gym.make(env_id)
    actions = rng.integers(0, env_a.action_space.n, 60).tolist()

    def rollout(env, seed):
        out = [env.reset(seed=seed)[0]]
        for i, a in enumerate(actions):
            o, r, term, trunc, _ = env.step(a)
            out.append(o)
            if i == 29:  # a second trial without a seed continues the seeded sequence of placements
                out.append(env.reset()[0])
        return np.array(out)

    a, b = rollout(env_a, 11), rollout(env_b, 11)
    np.testing.assert_array_equal(a, b)
    assert not np.array_equal(a[0], rollout(env_b, 12)[0])


def test_shoot_starts_where_ch3_shoot_starts_for_the_same_seed():
    env = gym.make("lab/Shoot-v0")
    sim = Simulation(load_scenario("ch3-shoot"), seed=4)
    for k in range(3):
        env.reset(seed=4) if k == 0 else env.reset()
        snap = sim.reset().snapshot
        mine = env.unwrapped.sim.snapshot
        assert (mine.robot, mine.ball) == (snap.robot, snap.ball)


def test_shoot_observation_is_the_ch3_feature_vector():
    env = gym.make("lab/Shoot-v0")
    env.reset(seed=0)
    u = env.unwrapped
    seen = {"ball": set(), "goal": set()}
    for i in range(300):
        obs, *_ = env.step(1 if i < 100 else 3)  # forward, then circle backwards (ball and goal leave the view)
        p = u.sim.percept
        expect = np.clip(ch3_vector(p, u._pca), -10, 10).astype(np.float32)
        np.testing.assert_allclose(obs, expect, rtol=1e-6, atol=1e-6)
        for k in seen:
            seen[k].add(p.views["perspective"].blobs[k].seen)
    assert seen == {"ball": {True, False}, "goal": {True, False}}  # both the seen and the lost branches ran


def test_shoot_rewards_a_goal_with_one_and_other_steps_with_minus_a_tenth():
    env = gym.make("lab/Shoot-v0")
    env.reset(seed=0)
    sim = env.unwrapped.sim
    sim.reset(robot=Pose(1.2, 0.0, 0.0), ball=(1.7, 0.0))  # the ball between the robot and the goal mouth
    rewards = []
    for _ in range(200):
        _, r, terminated, truncated, info = env.step(1)  # forward
        rewards.append(r)
        if terminated or truncated:
            break
    assert terminated and not truncated and info["result"] == "goal"
    assert rewards[-1] == 1.0 and set(rewards[:-1]) == {-0.1}


def test_shoot_truncates_after_twelve_seconds():
    env = gym.make("lab/Shoot-v0")
    env.reset(seed=0)
    sim = env.unwrapped.sim
    sim.reset(robot=Pose(-1.5, 0.0, math.pi), ball=(0.0, 0.0))  # the ball free in mid-field, the robot still
    n, terminated, truncated = 0, False, False
    while not (terminated or truncated):
        _, r, terminated, truncated, info = env.step(6)  # stop
        n += 1
    assert n == 400 and truncated and not terminated and info["result"] == "timeout"


def test_shoot_pixels_observes_the_perspective_image():
    env = gym.make("lab/ShootPixels-v0")
    obs, _ = env.reset(seed=1)
    obs, *_ = env.step(1)
    assert obs.dtype == np.uint8 and obs.shape == (60, 80, 3)
    np.testing.assert_array_equal(obs, env.unwrapped.sim.percept.views["perspective"].image)


def test_reach_rewards_the_target_situation_and_reports_the_target():
    env = gym.make("lab/Reach-v0")
    obs, info = env.reset(seed=0)
    u = env.unwrapped
    r = u.scenario.reach
    assert r.start_x[0] <= u.sim.snapshot.robot.x <= r.start_x[1]
    target = obs[4:].copy()
    assert np.all((target >= 0) & (target <= 1))  # the goal is seen in both cameras from the target pose
    # at the target pose the next step (stopped) reaches it
    u.sim.reset(robot=Pose(r.target_x, r.target_y, math.radians(r.target_heading_deg)))
    obs, reward, terminated, truncated, info = env.step(4)  # torques (0, 0)
    assert (reward, terminated, truncated, info["result"]) == (1.0, True, False, "reached")
    np.testing.assert_allclose(obs[:4], target, atol=1e-6)
    # from a far start with the robot stopped nothing is reached and the reward is 0 until the time limit
    env.reset(seed=0)
    n, terminated, truncated = 0, False, False
    while not (terminated or truncated):
        _, reward, terminated, truncated, _ = env.step(4)
        assert reward == 0.0
        n += 1
    assert n == 600 and truncated and not terminated


def test_reach_target_options_are_checked():
    env = gym.make("lab/Reach-v0")
    obs, _ = env.reset(seed=0, options={"target": {"perspective/goal": (0.5, 0.6)}})
    np.testing.assert_allclose(obs[4:], [0.5, 0.6, 1.5, 1.5], atol=1e-6)  # omni: not seen there
    obs, _ = env.reset()
    np.testing.assert_allclose(obs[4:], [0.5, 0.6, 1.5, 1.5], atol=1e-6)  # a target lasts until another is set
    obs, _ = env.reset(options={"target_pose": (1.5, 0.0, 0.0)})
    assert np.all(obs[4:] <= 1.0)
    for bad, match in (({"target": {"perspective/ball": (0.5, 0.5)}}, "unknown image space"),
                       ({"target": {"omni/goal": (2.0, 0.5)}}, r"\[0, 1\]"),
                       ({"target_pose": "front"}, "heading_deg"),
                       ({"robot": (0, 0, 0)}, "unknown key 'robot'")):
        with pytest.raises(ValueError, match=match):
            env.reset(options=bad)


def test_soccer_default_is_the_shooting_task_and_keeps_its_keywords():
    env = gym.make("lab/Soccer-v0")
    assert env.spec.max_episode_steps == 400
    obs, _ = env.reset(seed=0)
    assert obs.shape == (5,)
    _, r, *_ = env.step(1)
    assert r == pytest.approx(-0.1)
    env = gym.make("lab/Soccer-v0", scenario="random-walk", observation="ch4", actions="torques")
    env.reset(seed=0)
    for _ in range(3):
        obs, r, *_ = env.step(np.array([0.5, 0.5], np.float32))
    assert obs.shape == (4,) and r == 0.0
    env = gym.make("lab/Soccer-v0", observation="pixels")
    assert env.reset(seed=0)[0].shape == (60, 80, 3)
    from lab.env import SoccerEnv  # the old module path still works

    assert SoccerEnv is type(env.unwrapped)
    with pytest.raises(ValueError, match="observation = 'ch9'"):
        gym.make("lab/Soccer-v0", observation="ch9")
