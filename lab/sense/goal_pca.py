"""Goal PCA (3.14): sample random robot poses with the goal at least partly in view, fit the components.

The thesis put the robot at 4,350 random places on the field where the camera captured any part of the
goal, computed six features of the goal region (area, centroid x, y, second moments, covariance moment)
and found that PC1 ~ size, PC2 and PC3 ~ horizontal position and inclination (Table 3.1).
"""

from __future__ import annotations

import math
from functools import lru_cache

import numpy as np

from lab.sense.camera import PerspectiveCamera
from lab.sense.config import PerspectiveConfig, VisionConfig
from lab.sense.features import GoalPCA, fit_goal_pca
from lab.sense.vision import ColorDetector, color_ranges
from lab.world.config import FieldConfig, RobotConfig
from lab.world.field import build_field
from lab.world.physics import Pose, WorldSnapshot

THESIS_RATIOS = (52.0, 20.0, 14.0, 10.0, 2.9, 0.9)  # Table 3.1, %
THESIS_WEIGHTS = np.array([  # Table 3.1: rows = variables (area, x, y, mu20, mu02, mu11), columns = PC1..6
    [0.540749, 0.116863, 0.024735, -0.227210, -0.218212, 0.770766],
    [0.088836, -0.617226, -0.770923, -0.128451, -0.001237, 0.017783],
    [0.390129, -0.275403, 0.126652, 0.826337, -0.262000, -0.066596],
    [0.517237, 0.151763, -0.012555, -0.377643, -0.429306, -0.618351],
    [0.528275, 0.078885, -0.012108, 0.032007, 0.833562, -0.136771],
    [0.029817, -0.707300, 0.623474, -0.324660, 0.067894, -0.010170],
])


def sample_goal_moments(field: FieldConfig, robot: RobotConfig, camera: PerspectiveConfig, vision: VisionConfig,
                        n: int, rng: np.random.Generator, max_tries: int = 200) -> tuple[np.ndarray, np.ndarray]:
    """(n, 6) goal features from random poses where the goal is seen, and the (n, 3) poses (x, y, heading)."""
    geometry = build_field(field)
    cam = PerspectiveCamera(camera, geometry, field.goal_color)
    det = ColorDetector(vision, color_ranges(vision, field.goal_color, with_ball=False), (cam.height, cam.width))
    margin = 0.5 * math.hypot(robot.length, robot.width)
    hx, hy = field.length / 2 - margin, field.width / 2 - margin
    feats, poses = [], []
    for _ in range(max_tries):
        m = 4 * (n - len(feats)) + 16
        xs, ys = rng.uniform(-hx, hx, m), rng.uniform(-hy, hy, m)
        hs = rng.uniform(-math.pi, math.pi, m)
        for x, y, h in zip(xs.tolist(), ys.tolist(), hs.tolist(), strict=True):
            snap = WorldSnapshot(0, 0.0, Pose(x, y, h), (0.0, 0.0, 0.0), None, (0.0, 0.0), 0.2, 0.0, (0.0, 0.0), ())
            goal = det.detect(cam.render(snap))["goal"]
            if goal.seen:
                feats.append(goal.moments)
                poses.append((x, y, h))
                if len(feats) == n:
                    return np.array(feats), np.array(poses)
    raise RuntimeError(f"only {len(feats)} of {n} random poses saw the goal")


@lru_cache(maxsize=8)
def goal_pca(field: FieldConfig, robot: RobotConfig, camera: PerspectiveConfig, vision: VisionConfig,
             n: int = 4350, seed: int = 0) -> GoalPCA:
    """The goal PCA for a field and camera (cached per configuration; deterministic for a seed)."""
    feats, _ = sample_goal_moments(field, robot, camera, vision, n, np.random.default_rng(seed))
    return fit_goal_pca(feats)
