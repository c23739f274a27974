"""``lab/Shoot-v0``: the shooting task of 3.12.2 as the chapter-3 learner faces it (scenario ``ch3-shoot``)."""

from __future__ import annotations

from lab.envs.soccer import SoccerEnv


class ShootEnv(SoccerEnv):
    """Shoot the ball into the goal, seeing ball and goal through one 65 deg perspective camera (3.12).

    ## Description
    The world, camera (80 x 60 pixels), starting placements, reward and trial length of the ``ch3-shoot``
    scenario, with the observation and actions the chapter-3 learner has: the five features of 3.12.1 and
    the seven action primitives of Fig. 3.5(a). One step is one control period of 30 ms. ``overrides``
    (``section.key=value`` strings, as ``lab run --set``) change the scenario, e.g. ``("noise.pixel_sigma=4",)``.

    ## Action Space
    ``Discrete(7)``: the action primitives as wheel torques held for one step -- 0 left-forward,
    1 forward, 2 right-forward, 3 left-backward, 4 backward, 5 right-backward, 6 stop.

    ## Observation Space
    ``Box(-10, 10, (5,), float32)``: ball size (apparent diameter / image width), ball x (-1 left edge ...
    1 right edge), and the goal region's first three principal components (3.14: PC1 ~ size, PC2 and PC3 ~
    horizontal position and inclination). A ball not seen has size 0 and x = -3 or +3 by the side it left
    the view to (+3 when not known); a goal not seen gets the PCs of a goal far out to that side.

    ## Rewards
    1 when the ball enters the goal, -0.1 for every other step (3.12.2).

    ## Starting State
    The ball 0.3-0.7 m before the goal line, the robot 0.3-1.3 m behind it and heading within +-45 deg of
    the goal's direction (``[placement]`` of ``ch3-shoot``): ball and goal are often out of view at the start.
    ``reset(seed=s)`` starts the seeded sequence of placements of ``lab run ch3-shoot --seed s``.

    ## Episode End
    Terminated when the ball enters the goal, or when it stays 1 s against a wall outside the goal mouth
    (out of play). Truncated after 12 s (400 steps, ``max_episode_steps``).
    """

    def __init__(self, render_mode: str | None = None, overrides: tuple[str, ...] = ()):
        super().__init__("ch3-shoot", observation="ch3", actions="primitives", render_mode=render_mode,
                         overrides=overrides)
