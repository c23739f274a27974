"""The robot's senses: the enabled cameras, their seeded noise, colour vision and the lost-object memory.

One call of :meth:`Senses.observe` renders each camera the scenario uses from a world snapshot, adds pixel
noise, detects the ball and the goal, and remembers to which side each object left each view, so that an
object not seen is reported as lost into the left or the right (3.12.1, 5.5.1).
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from functools import cached_property

import cv2
import numpy as np

from lab.errors import UserError
from lab.sense.camera import PALETTE, OmniCamera, PerspectiveCamera
from lab.sense.config import NoiseConfig, OmniConfig, PerspectiveConfig, VisionConfig
from lab.sense.vision import LOST_BLOBS, NOT_SEEN, Blob, ColorDetector, color_ranges
from lab.world.field import FieldGeometry
from lab.world.physics import WorldSnapshot

CAMERAS = ("perspective", "omni")


@dataclass(frozen=True)
class SetCameraNoise:
    """Change the sensor noise: pixel noise (grey levels) and the probability of a missed detection."""

    pixel_sigma: float
    miss_prob: float


@dataclass(frozen=True)
class CameraView:
    """One camera's image and its detections by object name ('ball', 'goal'). The pixels are RGB, or palette
    indices when a palette is given (a noise-free frame: its RGB image is made only when asked for). Each view
    has arrays of its own, never drawn into again."""

    name: str
    pixels: np.ndarray
    blobs: Mapping[str, Blob]
    palette: np.ndarray | None = None

    @cached_property
    def image(self) -> np.ndarray:
        """RGB, uint8 (H, W, 3)."""
        return self.pixels if self.palette is None else np.take(self.palette, self.pixels, axis=0)

    @property
    def size(self) -> tuple[int, int]:
        return self.pixels.shape[1], self.pixels.shape[0]


@dataclass(frozen=True)
class Percept:
    """What the robot perceived after one step."""

    step: int
    views: Mapping[str, CameraView]

    def blob(self, camera: str, obj: str) -> Blob:
        return self.views[camera].blobs[obj]


class _NoiseBank:
    """Seeded additive pixel noise drawn from a bank of precomputed frames (cheap per frame)."""

    def __init__(self, shape: tuple[int, ...], sigma: float, rng: np.random.Generator, frames: int = 8):
        n = rng.normal(0.0, sigma, (frames,) + shape)
        self.pos = np.clip(n, 0, 255).astype(np.uint8)
        self.neg = np.clip(-n, 0, 255).astype(np.uint8)

    def apply(self, img: np.ndarray, k: int) -> None:
        cv2.add(img, self.pos[k], dst=img)
        cv2.subtract(img, self.neg[k], dst=img)


class Senses:
    """Cameras + vision + noise + lost memory for one robot."""

    def __init__(self, geometry: FieldGeometry, perspective: PerspectiveConfig, omni: OmniConfig,
                 vision: VisionConfig, noise: NoiseConfig, rng: np.random.Generator, *, goal_color: str = "blue",
                 with_ball: bool = True):
        self.cameras: dict[str, PerspectiveCamera | OmniCamera] = {}
        if perspective.enabled:
            self.cameras["perspective"] = PerspectiveCamera(perspective, geometry, goal_color)
        if omni.enabled:
            self.cameras["omni"] = OmniCamera(omni, geometry, goal_color)
        ranges = color_ranges(vision, goal_color, with_ball)
        self.objects = tuple(ranges)
        self.detectors = {n: ColorDetector(vision, ranges, (c.height, c.width), PALETTE)
                          for n, c in self.cameras.items()}
        self.rng = rng
        self.pixel_sigma, self.miss_prob = noise.pixel_sigma, noise.miss_prob
        self._banks: dict[str, _NoiseBank] = {}
        self._last_side: dict[tuple[str, str], int] = {}

    def reset_memory(self) -> None:
        """Forget where objects were last seen (a new trial)."""
        self._last_side.clear()

    def set_noise(self, c: SetCameraNoise) -> None:
        if not 0.0 <= c.pixel_sigma <= 100.0:
            raise UserError(f"pixel noise = {c.pixel_sigma}: must be a number in [0, 100] (grey levels)")
        if not 0.0 <= c.miss_prob <= 1.0:
            raise UserError(f"missed-detection probability = {c.miss_prob}: must be a number in [0, 1]")
        if c.pixel_sigma != self.pixel_sigma:
            self._banks.clear()
        self.pixel_sigma, self.miss_prob = c.pixel_sigma, c.miss_prob

    def render(self, snapshot: WorldSnapshot, camera: str, new: bool = False) -> np.ndarray:
        """The noisy image of one camera (the camera's own buffer, valid until its next render; or, if new, an
        array of its own)."""
        cam = self.cameras[camera]
        img = cam.render(snapshot, new)
        if self.pixel_sigma > 0.0:
            bank = self._banks.get(camera)
            if bank is None:
                bank = self._banks[camera] = _NoiseBank(img.shape, self.pixel_sigma, self.rng)
            bank.apply(img, int(self.rng.integers(len(bank.pos))))
        return img

    def observe(self, snapshot: WorldSnapshot, cameras: Iterable[str] | None = None) -> Percept:
        """Render the cameras (all enabled ones by default), detect the objects, update the lost memory."""
        views = {}
        for name in (self.cameras if cameras is None else cameras):
            if self.pixel_sigma > 0.0:
                img, palette = self.render(snapshot, name, new=True), None
                blobs = self.detectors[name].detect(img)
            else:  # noise-free: vision reads the palette indices, the RGB image is made if someone looks
                img, palette = self.cameras[name].render_index(snapshot, new=True), PALETTE
                blobs = self.detectors[name].detect_index(img)
            width = self.cameras[name].width
            for obj, b in blobs.items():
                if b.seen and self.miss_prob > 0.0 and self.rng.random() < self.miss_prob:
                    b = NOT_SEEN
                key = (name, obj)
                if b.seen:
                    self._last_side[key] = -1 if b.cx < (width - 1) / 2 else 1
                else:
                    b = LOST_BLOBS[self._last_side.get(key, 0)]
                blobs[obj] = b
            views[name] = CameraView(name, img, blobs, palette)
        return Percept(snapshot.step, views)
