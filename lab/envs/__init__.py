"""Gymnasium environments, one per file, registered by id when :mod:`lab` is imported.

| id | file | task |
| --- | --- | --- |
| ``lab/Shoot-v0`` | shoot.py | the shooting task of 3.12.2 on the ch. 3 feature vector (``ch3-shoot``) |
| ``lab/ShootPixels-v0`` | shoot_pixels.py | the same task observed as the camera image (uint8) |
| ``lab/Reach-v0`` | reach.py | the reaching task of 4.3.2: a target situation in the goal's image spaces |
| ``lab/Soccer-v0`` | soccer.py | any scenario, observation and action set by keyword; by default ``lab/Shoot-v0`` |

Every id has ``max_episode_steps``: the shooting tasks 400 control steps (the 12 s trial of ``ch3-shoot`` at
30 ms), the reaching task 600 (``[reach] max_steps`` of ``ch4-navigate``).
"""

from __future__ import annotations

SHOOT_STEPS = 400  # ch3-shoot: [task] time_limit 12 s / [physics] control_period 0.03 s (a test checks it)
REACH_STEPS = 600  # ch4-navigate: [reach] max_steps (a test checks it)

ENVS: dict[str, tuple[str, int]] = {
    "lab/Soccer-v0": ("lab.envs.soccer:SoccerEnv", SHOOT_STEPS),
    "lab/Shoot-v0": ("lab.envs.shoot:ShootEnv", SHOOT_STEPS),
    "lab/ShootPixels-v0": ("lab.envs.shoot_pixels:ShootPixelsEnv", SHOOT_STEPS),
    "lab/Reach-v0": ("lab.envs.reach:ReachEnv", REACH_STEPS),
}


def register_all() -> None:
    """Register every id once (importing lab twice, or in a vector env's worker, is harmless)."""
    from gymnasium.envs.registration import register, registry

    for env_id, (entry, steps) in ENVS.items():
        if env_id not in registry:
            register(id=env_id, entry_point=entry, max_episode_steps=steps)
