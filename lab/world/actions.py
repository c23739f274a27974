"""Motor commands: the action primitives of ch. 3 and the N x N torque grids of ch. 4/5.

A motor command is a pair of wheel torques (left, right), each in [-1, 1]; any continuous pair is accepted.
"""

from __future__ import annotations

import numpy as np

from lab.world.config import ActionsConfig

PRIMITIVE_NAMES = ("left-forward", "forward", "right-forward", "left-backward", "backward", "right-backward",
                   "stop")
PRIMITIVE_SHORT = ("LF", "F", "RF", "LB", "B", "RB", "S")


def primitives(cfg: ActionsConfig | None = None) -> np.ndarray:
    """The seven action primitives of Fig. 3.5(a) as torque pairs, shape (7, 2), in PRIMITIVE_NAMES order."""
    cfg = cfg or ActionsConfig()
    k, b = cfg.turn_inner, cfg.backward
    return np.array([
        [k, 1.0],  # left-forward: the left (inner) wheel slower
        [1.0, 1.0],
        [1.0, k],
        [-k * b, -b],  # left-backward: the rear swings to the left
        [-b, -b],
        [-b, -k * b],
        [0.0, 0.0],
    ])


def torque_grid(n: int) -> np.ndarray:
    """N x N representative torque pairs on [-1, 1]^2 (3 x 3 for ch. 4, 5 x 5 for ch. 5), shape (n*n, 2).

    Row-major over (left, right): index = i_left * n + i_right.
    """
    if n < 2:
        raise ValueError(f"torque grid size must be >= 2, got {n}")
    v = np.linspace(-1.0, 1.0, n)
    left, right = np.meshgrid(v, v, indexing="ij")
    return np.stack([left.ravel(), right.ravel()], axis=1)


def clip_torques(torques: np.ndarray | tuple[float, float]) -> tuple[float, float]:
    """Any pair of numbers as a valid motor command."""
    t = np.clip(np.asarray(torques, dtype=float).reshape(2), -1.0, 1.0)
    return float(t[0]), float(t[1])
