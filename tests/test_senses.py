"""Lost-object memory, seeded noise and determinism of world + senses."""

from __future__ import annotations

import math

import numpy as np
from helpers import snapshot

from lab.config import load_scenario
from lab.experiments.random_walk import RandomWalk
from lab.sense.config import NoiseConfig, OmniConfig, PerspectiveConfig, VisionConfig
from lab.sense.senses import Senses, SetCameraNoise
from lab.sim import Simulation, seeded
from lab.world.config import FieldConfig
from lab.world.field import build_field


def _senses(**noise) -> Senses:
    return Senses(build_field(FieldConfig()), PerspectiveConfig(hfov_deg=65, vfov_deg=0, tilt_deg=10),
                  OmniConfig(enabled=False), VisionConfig(), NoiseConfig(**noise), np.random.default_rng(0))


def test_lost_into_left_and_right_is_remembered():
    s = _senses()
    seen = s.observe(snapshot(0.0, 0.0, 0.0, ball=(1.0, 0.3)))  # ball ahead, left of centre
    assert seen.blob("perspective", "ball").seen and seen.blob("perspective", "ball").cx < 79.5
    gone = s.observe(snapshot(0.0, 0.0, -math.pi / 2, ball=(1.0, 0.3)))  # turned right: it left to the left
    b = gone.blob("perspective", "ball")
    assert not b.seen and b.lost == -1
    s.observe(snapshot(0.0, 0.0, 0.0, ball=(1.0, -0.3)))  # seen right of centre
    b = s.observe(snapshot(0.0, 0.0, math.pi / 2, ball=(1.0, -0.3))).blob("perspective", "ball")
    assert not b.seen and b.lost == 1
    s.reset_memory()
    assert s.observe(snapshot(0.0, 0.0, math.pi, ball=(1.0, -0.3))).blob("perspective", "ball").lost == 0


def test_missed_detections_happen_at_the_set_rate():
    s = _senses(miss_prob=0.3)
    snap = snapshot(0.0, 0.0, 0.0, ball=(1.0, 0.0))
    misses = sum(not s.observe(snap).blob("perspective", "ball").seen for _ in range(400))
    assert 80 < misses < 160


def test_pixel_noise_changes_pixels_but_not_the_detection():
    s = _senses()
    snap = snapshot(0.0, 0.0, 0.0, ball=(1.0, 0.0))
    clean = s.observe(snap)
    s.set_noise(SetCameraNoise(pixel_sigma=6.0, miss_prob=0.0))
    noisy = s.observe(snap)
    diff = np.abs(clean.views["perspective"].image.astype(int) - noisy.views["perspective"].image.astype(int))
    assert diff.mean() > 2
    a, b = clean.blob("perspective", "ball"), noisy.blob("perspective", "ball")
    assert b.seen and abs(a.cx - b.cx) < 1.0 and abs(a.area - b.area) / a.area < 0.1


def _trajectory(seed: int, steps: int = 150):
    sc = load_scenario("random-walk", ["noise.pixel_sigma=3", "noise.motor_sigma=0.1", "noise.miss_prob=0.05"])
    sim = Simulation(sc, seed=seed)
    walk = RandomWalk(sc.walk, seeded(seed + 1, 1)[0])
    sim.reset()
    out = []
    for _ in range(steps):
        st = sim.step(walk.act())
        s = st.snapshot
        feats = [(b.seen, b.area, b.cx, b.cy) for v in st.percept.views.values() for b in v.blobs.values()]
        out.append((s.robot, s.ball, s.torques, tuple(feats)))
    return out


def test_same_seed_same_trajectory_and_features():
    a, b = _trajectory(7), _trajectory(7)
    assert a == b
    assert a != _trajectory(8)
