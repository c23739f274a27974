"""Small builders for tests: worlds, cameras and snapshots posed by hand."""

from __future__ import annotations

import numpy as np

from lab.sense.camera import OmniCamera, PerspectiveCamera
from lab.sense.config import OmniConfig, PerspectiveConfig
from lab.world.config import BallConfig, FieldConfig, PhysicsConfig, PlacementConfig, RobotConfig
from lab.world.field import build_field
from lab.world.physics import Pose, World, WorldSnapshot


def world(seed: int = 0, **ball) -> World:
    return World(FieldConfig(), RobotConfig(), BallConfig(**ball), PhysicsConfig(), PlacementConfig(),
                 np.random.default_rng(seed))


def snapshot(x: float = 0.0, y: float = 0.0, heading: float = 0.0, ball: tuple[float, float] | None = None,
             diameter: float = 0.2) -> WorldSnapshot:
    return WorldSnapshot(0, 0.0, Pose(x, y, heading), (0.0, 0.0, 0.0), ball, (0.0, 0.0), diameter, 0.06,
                         (0.0, 0.0), ())


def perspective(**kw) -> PerspectiveCamera:
    return PerspectiveCamera(PerspectiveConfig(**kw), build_field(FieldConfig()))


def omni(**kw) -> OmniCamera:
    return OmniCamera(OmniConfig(**kw), build_field(FieldConfig()))
