"""The simulated soccer field as a Gymnasium environment, registered as ``lab/Soccer-v0``.

## Description
A two-wheeled (Power Wheeled Steering) robot on a walled field with a ball and one goal, seeing through a
perspective and an omnidirectional camera (Takahashi 2002, 3.12, 4.3, 5.5). Any Gymnasium agent can run
on it as a baseline for the thesis's learners.

## Action Space
``actions="primitives"``: ``Discrete(7)``, the action primitives of ch. 3 (left-forward, forward,
right-forward, left-backward, backward, right-backward, stop). ``actions="torques"``: ``Box(-1, 1, (2,))``,
the left and right wheel torques.

## Observation Space
``observation="ch3"``: ``Box(5)`` -- ball size, ball x, and the first three goal principal components
(lost objects at +-3). ``observation="ch4"``: ``Box(4)`` -- the goal's normalised centroid (x, y) in the
perspective and the omni camera. ``observation="ch5"``: ``Box(8)`` -- the ball's and the goal's centroids
in both cameras. A lost object's centroid is reported at x = -0.5 (lost into the left) or 1.5 (right),
y = 1.5.

## Rewards
Those of the scenario's task: shooting gives 1 for a goal and -0.1 otherwise (3.12.2); exploring gives 0.

## Starting State
Robot and ball are placed uniformly at random in the scenario's [placement] ranges, seeded by ``reset``.

## Episode End
Terminated on a goal or when the ball is stuck out of play (shooting); truncated at the task's time limit.
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np

from lab.config import Scenario, load_scenario
from lab.sense.features import centroid, ch3_vector
from lab.sense.goal_pca import goal_pca
from lab.sim import Simulation
from lab.world.actions import primitives

OBSERVATIONS = {"ch3": 5, "ch4": 4, "ch5": 8}


class SoccerEnv(gym.Env):
    metadata = {"render_modes": ["rgb_array"], "render_fps": 33}

    def __init__(self, scenario: str | Scenario = "random-walk", observation: str = "ch4",
                 actions: str = "torques", render_mode: str | None = None, overrides: tuple[str, ...] = ()):
        if observation not in OBSERVATIONS:
            raise ValueError(f"observation = {observation!r}: must be one of {', '.join(OBSERVATIONS)}")
        if actions not in ("primitives", "torques"):
            raise ValueError(f"actions = {actions!r}: must be 'primitives' or 'torques'")
        if render_mode not in (None, "rgb_array"):
            raise ValueError(f"render_mode = {render_mode!r}: must be None or 'rgb_array'")
        self.scenario = scenario if isinstance(scenario, Scenario) else load_scenario(scenario, overrides)
        if observation in ("ch3", "ch5") and not self.scenario.ball.enabled:
            raise ValueError(f"observation = {observation!r} needs a ball; the scenario has none")
        if observation in ("ch4", "ch5") and not self.scenario.omni.enabled:
            raise ValueError(f"observation = {observation!r} needs the omni camera; the scenario disables it")
        self.observation, self.actions, self.render_mode = observation, actions, render_mode
        n = OBSERVATIONS[observation]
        bound = 10.0 if observation == "ch3" else 1.5
        low = np.full(n, -bound, np.float32)
        if observation != "ch3":
            low[:] = -0.5
        self.observation_space = gym.spaces.Box(low, np.full(n, bound, np.float32), dtype=np.float32)
        if actions == "primitives":
            self.action_space = gym.spaces.Discrete(7)
            self._primitives = primitives(self.scenario.actions)
        else:
            self.action_space = gym.spaces.Box(-1.0, 1.0, (2,), dtype=np.float32)
        self._pca = None
        if observation == "ch3":
            s = self.scenario
            self._pca = goal_pca(s.field, s.robot, s.perspective, s.vision)
        self.sim: Simulation | None = None
        self._last = None

    def _obs(self) -> np.ndarray:
        p = self.sim.percept
        if self.observation == "ch3":
            v = ch3_vector(p, self._pca)
        else:
            objs = ("goal",) if self.observation == "ch4" else ("ball", "goal")
            v = []
            for obj in objs:
                for cam in ("perspective", "omni"):
                    c = centroid(p, cam, obj)
                    v += [c.x, c.y] if c.seen else [(-0.5 if c.lost < 0 else 1.5), 1.5]
            v = np.array(v)
        return np.clip(v, self.observation_space.low, self.observation_space.high).astype(np.float32)

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        super().reset(seed=seed)
        if self.sim is None or seed is not None:
            s = int(self.np_random.integers(2**31)) if seed is None else seed
            self.sim = Simulation(self.scenario, seed=s)
        self._last = self.sim.reset()
        return self._obs(), {"step": 0}

    def step(self, action):
        if self.actions == "primitives":
            torques = self._primitives[int(action)]
        else:
            torques = np.clip(np.asarray(action, float).reshape(2), -1.0, 1.0)
        st = self.sim.step(torques)
        self._last = st
        o = st.outcome
        truncated = o.done and o.result == "timeout"
        terminated = o.done and not truncated
        return self._obs(), float(o.reward), terminated, truncated, {"result": o.result, "step": st.snapshot.step}

    def render(self):
        if self.render_mode != "rgb_array" or self.sim is None or self.sim.percept is None:
            return None
        views = self.sim.percept.views
        imgs = [views[k].image for k in ("perspective", "omni") if k in views]
        h = max(i.shape[0] for i in imgs)
        padded = [np.pad(i, ((0, h - i.shape[0]), (0, 0), (0, 0))) for i in imgs]
        return np.concatenate(padded, axis=1)
