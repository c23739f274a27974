"""``lab/Reach-v0``: the reaching task of 4.3.2 -- bring the goal's image to a target situation (``ch4-navigate``)."""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any

import gymnasium as gym
import numpy as np

from lab.agent import target_centroid
from lab.config import Scenario, load_scenario
from lab.envs.soccer import camera_frame
from lab.errors import UserError
from lab.learn.ch4 import bottom_space
from lab.sense.features import Centroid, centroid
from lab.sense.senses import Percept
from lab.sim import Simulation
from lab.world.actions import torque_grid
from lab.world.physics import Pose

LOST_X = {-1: -0.5, 0: 1.5, 1: 1.5}  # a lost centroid's x by the side it left the view to (ch. 4 encoding)


class ReachEnv(gym.Env):
    """Drive until the goal looks as it does from a target situation, in both cameras (4.2.6, 4.3).

    ## Description
    The world of ``ch4-navigate``: no ball, one goal seen by a perspective camera (35 x 30 deg) and an
    omnidirectional camera. The target situation is given in the goal's image spaces -- where the goal's
    centroid is in each image -- and by default read from the sensors with the robot at ``[reach]``
    ``target_x, target_y, target_heading_deg`` (1.5 m in front of the goal, looking at it), as in 4.3.2.
    ``reset(options={"target": {"perspective/goal": (x, y), "omni/goal": (x, y)}})`` sets another target
    (centroids in [0, 1]^2; a camera left out does not see the goal there); ``options={"target_pose":
    (x, y, heading_deg)}`` reads it from the sensors at that pose. A target lasts until another is set.

    ## Action Space
    ``Discrete(9)``: the representative actions of 4.3.1, the wheel torques (left, right) on a 3 x 3 grid over
    [-1, 1]^2 (``[learner] torque_grid``), index = 3 * i_left + i_right, held for one 30 ms step.

    ## Observation Space
    ``Box(-0.5, 1.5, (8,), float32)``: the goal's normalised image centroid (x right, y down, in [0, 1]) in
    the perspective and in the omni camera now, then the same four numbers of the target situation. A goal
    not seen in a camera is reported at x = -0.5 (lost into the left) or 1.5 (right, or not known), y = 1.5.

    ## Rewards
    1 on the step that reaches the target situation, 0 otherwise. Reached means the chapter-4 reading
    (``[learner] reached = "state"``): the situation's nearest representative state -- of the perspective
    image's 9 x 9 grid while the goal is in that view, else of the omni image's -- is the target's own.

    ## Starting State
    Far from the goal and facing away from it, uniformly in ``[reach]`` start_x [-2.2, -1.0] m, start_y
    [-1.2, 1.2] m, start_heading_deg [135, 225] (180 faces away), drawn from the env's ``np_random``.

    ## Episode End
    Terminated when the target situation is reached; truncated after 600 steps (18 s, ``[reach] max_steps``
    of ``ch4-navigate``, ``max_episode_steps``).
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": 33}

    def __init__(self, scenario: str | Scenario = "ch4-navigate", render_mode: str | None = None,
                 overrides: tuple[str, ...] = ()):
        if render_mode not in (None, "rgb_array"):
            raise ValueError(f"render_mode = {render_mode!r}: must be None or 'rgb_array'")
        self.scenario = scenario if isinstance(scenario, Scenario) else load_scenario(scenario, tuple(overrides))
        s = self.scenario
        if "reach" not in s.sections or "learner" not in s.sections or s.scenario.kind != "ch4":
            raise ValueError(f"scenario {s.name!r}: lab/Reach-v0 needs a ch4 scenario (its [learner] image "
                             "spaces and [reach] starts)")
        if not (s.perspective.enabled and s.omni.enabled):
            raise ValueError("lab/Reach-v0 needs both the perspective and the omni camera")
        self.render_mode = render_mode
        self.space = bottom_space(s.learner)
        self.keys = tuple(f"{cam}/{s.learner.obj}" for cam in ("perspective", "omni"))
        self._torques = [tuple(t) for t in torque_grid(s.learner.torque_grid).tolist()]
        self.action_space = gym.spaces.Discrete(len(self._torques))
        self.observation_space = gym.spaces.Box(-0.5, 1.5, (8,), dtype=np.float32)
        self.max_steps = s.reach.max_steps
        self.sim: Simulation | None = None
        self.target: dict[str, Centroid] | None = None
        self._target_state: int | None = None
        self._target_vec = np.zeros(4)
        self._steps = 0

    # -- the task -------------------------------------------------------------------------------------------
    def _centroids(self, percept: Percept) -> dict[str, Centroid]:
        obj = self.scenario.learner.obj
        return {key: centroid(percept, key.split("/")[0], obj) for key in self.keys}

    def _state(self, obs: Mapping[str, Centroid]) -> int | None:
        """The nearest representative state of a situation (None when no camera sees the goal)."""
        c = self.space.contribution(obs)
        return None if c is None else int(c.idx[np.argmax(c.w)])

    @staticmethod
    def _vector(obs: Mapping[str, Centroid]) -> list[float]:
        out: list[float] = []
        for c in obs.values():
            out += [c.x, c.y] if c.seen else [LOST_X[c.lost], 1.5]
        return out

    def _is_reached(self, percept: Percept) -> bool:
        return self._target_state is not None and self._state(self._centroids(percept)) == self._target_state

    def _set_target(self, target: Mapping[str, Centroid]) -> None:
        state = self._state(target)
        if state is None:
            raise ValueError("target: the goal is seen in no camera there; give at least one centroid")
        self.target, self._target_state = dict(target), state
        self._target_vec = np.array(self._vector(self.target))

    def _target_from_pose(self, x: float, y: float, heading_deg: float) -> dict[str, Centroid]:
        step = self.sim.reset(robot=Pose(float(x), float(y), math.radians(float(heading_deg))))
        return self._centroids(step.percept)

    def _target_from_options(self, options: Mapping[str, Any]) -> None:
        if "target" in options:
            given = options["target"]
            if not isinstance(given, Mapping) or not given:
                raise ValueError(f"options['target'] = {given!r}: must map {' and/or '.join(self.keys)} to (x, y)")
            obs = {}
            for key in self.keys:
                if key in given:
                    try:
                        x, y = target_centroid(key, given[key])
                    except UserError as e:
                        raise ValueError(str(e)) from None
                    obs[key] = Centroid(True, x, y, 0)
                else:
                    obs[key] = Centroid(False, math.nan, math.nan, 0)
            unknown = set(given) - set(self.keys)
            if unknown:
                raise ValueError(f"options['target']: unknown image space {sorted(unknown)[0]!r}; allowed: "
                                 + ", ".join(self.keys))
            self._set_target(obs)
        elif "target_pose" in options:
            pose = options["target_pose"]
            try:
                x, y, h = (float(v) for v in pose)
            except (TypeError, ValueError):
                raise ValueError(f"options['target_pose'] = {pose!r}: must be (x, y, heading_deg)") from None
            self._set_target(self._target_from_pose(x, y, h))

    # -- Gymnasium ------------------------------------------------------------------------------------------
    def _obs(self) -> np.ndarray:
        v = np.concatenate([self._vector(self._centroids(self.sim.percept)), self._target_vec])
        return np.clip(v, -0.5, 1.5).astype(np.float32)

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        super().reset(seed=seed)
        if self.sim is None or seed is not None:
            s = int(self.np_random.integers(2**31)) if seed is None else int(seed)
            self.sim = Simulation(self.scenario, seed=s)
            self.sim.is_reached = self._is_reached
        unknown = set(options or {}) - {"target", "target_pose"}
        if unknown:
            raise ValueError(f"reset options: unknown key {sorted(unknown)[0]!r}; allowed: 'target', "
                             "'target_pose'")
        if options:
            self._target_from_options(options)
        if self.target is None:
            r = self.scenario.reach
            self._set_target(self._target_from_pose(r.target_x, r.target_y, r.target_heading_deg))
        r, rng = self.scenario.reach, self.np_random
        start = Pose(float(rng.uniform(*r.start_x)), float(rng.uniform(*r.start_y)),
                     math.radians(float(rng.uniform(*r.start_heading_deg))))
        self.sim.reset(robot=start)
        self._steps = 0
        return self._obs(), {"step": 0, "target_state": self._target_state}

    def step(self, action):
        st = self.sim.step(self._torques[int(action)])
        self._steps += 1
        o = st.outcome
        terminated = o.done and o.result == "reached"
        truncated = not terminated and (self._steps >= self.max_steps or o.done)
        return self._obs(), float(o.reward), terminated, truncated, {"result": o.result, "step": self._steps}

    def render(self):
        if self.render_mode != "rgb_array" or self.sim is None or self.sim.percept is None:
            return None
        return camera_frame(self.sim.percept)
