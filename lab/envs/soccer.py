"""The simulated soccer field as a Gymnasium environment for any scenario, registered as ``lab/Soccer-v0``.

The tasks have their own ids and files (``lab/Shoot-v0``, ``lab/ShootPixels-v0``, ``lab/Reach-v0``); this one
takes any scenario, observation and action set by keyword, for experiments beyond them.
"""

from __future__ import annotations

import math
from typing import Any

import gymnasium as gym
import numpy as np

from lab.config import Scenario, load_scenario
from lab.sense.features import LOST, GoalPCA, centroid
from lab.sense.goal_pca import goal_pca
from lab.sense.senses import Percept
from lab.sim import Simulation
from lab.world.actions import primitives

OBSERVATIONS = {"ch3": 5, "ch4": 4, "ch5": 8, "pixels": 0}
CH3_BOUND = 10.0  # |ch. 3 features| are clipped here (visible ones lie in [-1, 1] or near, lost ones at +-3)


class Ch3Observation:
    """The ch. 3 feature vector of :func:`lab.sense.features.ch3_vector`, clipped to the observation space and
    as float32, computed with the PCA folded into one matrix (the env's step stays within 10 % of the bare
    loop's cost; the values agree with ch3_vector's to float32 precision, tests)."""

    def __init__(self, pca: GoalPCA, bound: float = CH3_BOUND, camera: str = "perspective"):
        comps = pca.components[:3]
        self.weights = (comps / pca.scale).T.copy()  # (6, 3): ((g - mean) / scale) @ comps.T = g @ W - b
        self.offset = (pca.mean / pca.scale) @ comps.T
        self.lost = {side: pca.lost_vector(side).tolist() for side in (-1, 0, 1)}
        self.bound, self.camera = bound, camera

    def __call__(self, percept: Percept) -> np.ndarray:
        view = percept.views[self.camera]
        w = view.pixels.shape[1]
        ball, goal = view.blobs["ball"], view.blobs["goal"]
        if ball.seen:
            v = [2.0 * math.sqrt(ball.area / math.pi) / w, (ball.cx - (w - 1) / 2) / (w / 2)]
        else:
            v = [0.0, LOST * (ball.lost if ball.lost else 1)]
        if goal.seen:
            g = (goal.area, goal.cx, goal.cy, goal.mu20, goal.mu02, goal.mu11)
            v += (np.array(g) @ self.weights - self.offset).tolist()
        else:
            v += self.lost[goal.lost]
        b = self.bound
        return np.array([min(max(x, -b), b) for x in v], np.float32)


class SoccerEnv(gym.Env):
    """A two-wheeled robot, a ball and a goal, seen through the robot's cameras (Takahashi 2002, 3.12, 4.3, 5.5).

    ## Description
    A two-wheeled (Power Wheeled Steering) robot on a walled field with a ball and one goal, seeing through a
    perspective and an omnidirectional camera. ``scenario`` is a scenario name or file (``lab scenarios``)
    and decides the world, the cameras, the starting placements and the task; ``overrides`` are
    ``section.key=value`` strings as for ``lab run --set``. The default is the shooting task of
    ``ch3-shoot`` with the ch. 3 features and primitives, i.e. ``lab/Shoot-v0``.

    ## Action Space
    ``actions="primitives"`` (default): ``Discrete(7)``, the action primitives of ch. 3 (0 left-forward,
    1 forward, 2 right-forward, 3 left-backward, 4 backward, 5 right-backward, 6 stop).
    ``actions="torques"``: ``Box(-1, 1, (2,))``, the left and right wheel torques.

    ## Observation Space
    ``observation="ch3"`` (default): ``Box(-10, 10, (5,))`` -- ball size, ball x, and the first three goal
    principal components of 3.14 (a lost object at +-3 by the side it was lost to).
    ``observation="ch4"``: ``Box(-0.5, 1.5, (4,))`` -- the goal's normalised centroid (x, y) in the
    perspective and the omni camera. ``observation="ch5"``: ``Box(-0.5, 1.5, (8,))`` -- the ball's and the
    goal's centroids in both cameras. A lost object's centroid is reported at x = -0.5 (lost into the left)
    or 1.5 (right or not known), y = 1.5. ``observation="pixels"``: the perspective camera's RGB image,
    ``Box(0, 255, (H, W, 3), uint8)``.

    ## Rewards
    Those of the scenario's task: shooting gives 1 for a goal and -0.1 for every other step (3.12.2);
    reaching gives 1 when the target is reached (decided by ``sim.is_reached``); exploring gives 0.

    ## Starting State
    Robot and ball are placed uniformly at random in the scenario's ``[placement]`` ranges. ``reset(seed=s)``
    starts a new simulation seeded with s: the same seed and the same actions give the same observations;
    ``reset()`` without a seed continues the placements of the last seed.

    ## Episode End
    Terminated on a goal or when the ball is stuck against a wall out of play (shooting). Truncated at the
    task's ``time_limit`` and at ``max_episode_steps`` (400 control steps, the 12 s of ``ch3-shoot``; an
    exploring scenario has no end of its own).
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": 33}

    def __init__(self, scenario: str | Scenario = "ch3-shoot", observation: str = "ch3",
                 actions: str = "primitives", render_mode: str | None = None, overrides: tuple[str, ...] = ()):
        if observation not in OBSERVATIONS:
            raise ValueError(f"observation = {observation!r}: must be one of {', '.join(OBSERVATIONS)}")
        if actions not in ("primitives", "torques"):
            raise ValueError(f"actions = {actions!r}: must be 'primitives' or 'torques'")
        if render_mode not in (None, "rgb_array"):
            raise ValueError(f"render_mode = {render_mode!r}: must be None or 'rgb_array'")
        self.scenario = scenario if isinstance(scenario, Scenario) else load_scenario(scenario, tuple(overrides))
        s = self.scenario
        if observation in ("ch3", "ch5") and not s.ball.enabled:
            raise ValueError(f"observation = {observation!r} needs a ball; the scenario has none")
        if observation in ("ch4", "ch5") and not s.omni.enabled:
            raise ValueError(f"observation = {observation!r} needs the omni camera; the scenario disables it")
        if observation in ("ch3", "pixels") and not s.perspective.enabled:
            raise ValueError(f"observation = {observation!r} needs the perspective camera; the scenario "
                             "disables it")
        self.observation, self.actions, self.render_mode = observation, actions, render_mode
        if observation == "pixels":
            shape = (s.perspective.height_px, s.perspective.width_px, 3)
            self.observation_space = gym.spaces.Box(0, 255, shape, dtype=np.uint8)
        else:
            n = OBSERVATIONS[observation]
            lo, hi = (-CH3_BOUND, CH3_BOUND) if observation == "ch3" else (-0.5, 1.5)
            self.observation_space = gym.spaces.Box(lo, hi, (n,), dtype=np.float32)
            self._lo, self._hi = float(lo), float(hi)
        if actions == "primitives":
            self.action_space = gym.spaces.Discrete(7)
            self._primitives = [tuple(p) for p in primitives(s.actions).tolist()]
        else:
            self.action_space = gym.spaces.Box(-1.0, 1.0, (2,), dtype=np.float32)
        self._pca = goal_pca(s.field, s.robot, s.perspective, s.vision) if observation == "ch3" else None
        self._ch3 = Ch3Observation(self._pca) if self._pca is not None else None
        self.sim: Simulation | None = None

    def _obs(self) -> np.ndarray:
        p = self.sim.percept
        if self.observation == "pixels":
            return p.views["perspective"].image
        if self.observation == "ch3":
            return self._ch3(p)
        objs = ("goal",) if self.observation == "ch4" else ("ball", "goal")
        v = []
        for obj in objs:
            for cam in ("perspective", "omni"):
                c = centroid(p, cam, obj)
                v += [c.x, c.y] if c.seen else [(-0.5 if c.lost < 0 else 1.5), 1.5]
        return np.clip(np.array(v), self._lo, self._hi).astype(np.float32)

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        super().reset(seed=seed)
        if self.sim is None or seed is not None:
            s = int(self.np_random.integers(2**31)) if seed is None else int(seed)
            self.sim = Simulation(self.scenario, seed=s)
        self.sim.reset()
        return self._obs(), {"step": 0}

    def step(self, action):
        if self.actions == "primitives":
            torques = self._primitives[int(action)]
        else:
            torques = np.clip(np.asarray(action, float).reshape(2), -1.0, 1.0)
        st = self.sim.step(torques)
        o = st.outcome
        truncated = o.done and o.result == "timeout"
        terminated = o.done and not truncated
        return self._obs(), float(o.reward), terminated, truncated, {"result": o.result, "step": st.snapshot.step}

    def render(self):
        if self.render_mode != "rgb_array" or self.sim is None or self.sim.percept is None:
            return None
        return camera_frame(self.sim.percept)


def camera_frame(percept: Percept) -> np.ndarray:
    """The cameras' RGB images side by side (perspective, then omni), for ``render()``."""
    imgs = [percept.views[k].image for k in ("perspective", "omni") if k in percept.views]
    h = max(i.shape[0] for i in imgs)
    padded = [np.pad(i, ((0, h - i.shape[0]), (0, 0), (0, 0))) for i in imgs]
    return np.concatenate(padded, axis=1)
