"""``lab/ShootPixels-v0``: the shooting task of 3.12.2 observed as the camera image, for convolutional agents."""

from __future__ import annotations

from lab.envs.soccer import SoccerEnv


class ShootPixelsEnv(SoccerEnv):
    """Shoot the ball into the goal, observing the perspective camera's image itself (3.12).

    ## Description
    ``lab/Shoot-v0`` with the colour image in place of the chapter-3 features: the agent has to find the
    ball and the goal in the pixels itself. ``overrides`` change the scenario (``ch3-shoot``), e.g.
    ``("perspective.width_px=160", "perspective.height_px=120")``.

    ## Action Space
    ``Discrete(7)``: the action primitives of ch. 3 held for one 30 ms step (0 left-forward, 1 forward,
    2 right-forward, 3 left-backward, 4 backward, 5 right-backward, 6 stop).

    ## Observation Space
    ``Box(0, 255, (60, 80, 3), uint8)``: the RGB image of the 65 deg perspective camera (height, width,
    channel; ``[perspective] height_px x width_px``), the image the chapter-3 features are computed from.

    ## Rewards
    1 when the ball enters the goal, -0.1 for every other step (3.12.2).

    ## Starting State
    The placements of ``ch3-shoot`` (see ``lab/Shoot-v0``), seeded by ``reset(seed=s)``.

    ## Episode End
    Terminated on a goal or when the ball stays 1 s against a wall outside the goal mouth; truncated after
    12 s (400 steps, ``max_episode_steps``).
    """

    def __init__(self, render_mode: str | None = None, overrides: tuple[str, ...] = ()):
        super().__init__("ch3-shoot", observation="pixels", actions="primitives", render_mode=render_mode,
                         overrides=overrides)
