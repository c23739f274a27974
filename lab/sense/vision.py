"""Colour-blob vision (3.14): HSV thresholds, the largest connected blob above a minimum area, its moments.

For a blob S the features are its area, its centroid (x, y) and the central second moments
mu20 = sum (x - xbar)^2, mu02 = sum (y - ybar)^2 and the covariance moment mu11 = sum (x - xbar)(y - ybar),
in pixels (x to the right, y down, pixel centres at integers).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import cv2
import numpy as np

from lab.sense.config import VisionConfig


@dataclass(frozen=True)
class Blob:
    """One object's detection in one camera image."""

    seen: bool
    area: float = 0.0
    cx: float = float("nan")
    cy: float = float("nan")
    mu20: float = 0.0
    mu02: float = 0.0
    mu11: float = 0.0
    lost: int = 0  # when not seen: -1 lost into the left, +1 into the right, 0 not known
    contour: np.ndarray | None = field(default=None, compare=False, repr=False)  # (n, 2) outline, px

    @property
    def moments(self) -> np.ndarray:
        """The six goal-region features of 3.14: area, x, y, mu20, mu02, mu11."""
        return np.array([self.area, self.cx, self.cy, self.mu20, self.mu02, self.mu11])


NOT_SEEN = Blob(seen=False)
LOST_BLOBS = {-1: Blob(False, lost=-1), 0: NOT_SEEN, 1: Blob(False, lost=1)}


class ColorDetector:
    """Finds the largest blob of each named colour in an RGB image, or in an index image of a palette given at
    construction; buffers are reused across frames."""

    def __init__(self, cfg: VisionConfig, colors: dict[str, tuple[tuple[int, ...], tuple[int, ...]]],
                 shape: tuple[int, int], palette: np.ndarray | None = None):
        self.cfg = cfg
        self.ranges = {k: (np.array(lo, np.uint8), np.array(hi, np.uint8)) for k, (lo, hi) in colors.items()}
        self.hsv = np.empty(shape + (3,), np.uint8)
        self.mask = np.empty(shape, np.uint8)
        # per object, the mask value of each palette colour: the same conversion and thresholds as detect's
        self.luts: dict[str, np.ndarray] = {}
        if palette is not None:
            hsv = cv2.cvtColor(np.asarray(palette, np.uint8).reshape(1, -1, 3), cv2.COLOR_RGB2HSV)
            for k, (lo, hi) in self.ranges.items():
                lut = np.zeros(256, np.uint8)
                lut[:len(palette)] = cv2.inRange(hsv, lo, hi).ravel()
                self.luts[k] = lut

    def detect(self, rgb: np.ndarray) -> dict[str, Blob]:
        cv2.cvtColor(rgb, cv2.COLOR_RGB2HSV, dst=self.hsv)
        return {name: self._largest(cv2.inRange(self.hsv, lo, hi, dst=self.mask))
                for name, (lo, hi) in self.ranges.items()}

    def detect_index(self, index: np.ndarray) -> dict[str, Blob]:
        """detect of the RGB image of an index image (palette given at construction), without making it: each
        pixel's mask value is its palette colour's (exact for a noise-free frame)."""
        if not self.luts:
            raise ValueError("ColorDetector.detect_index needs the palette of the index images at construction")
        return {name: self._largest(cv2.LUT(index, lut, dst=self.mask)) for name, lut in self.luts.items()}

    def _largest(self, mask: np.ndarray) -> Blob:
        if cv2.countNonZero(mask) < self.cfg.min_area:  # no blob can be large enough (a cheap test)
            return NOT_SEEN
        contours, _ = cv2.findContours(mask, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_SIMPLE)
        if not contours:
            return NOT_SEEN
        if len(contours) == 1:
            c = contours[0]
            x, y, w, h = cv2.boundingRect(c)
            roi = mask[y:y + h, x:x + w]
        else:  # keep only the largest outline's pixels (holes stay holes)
            c = max(contours, key=cv2.contourArea)
            x, y, w, h = cv2.boundingRect(c)
            own = np.zeros((h, w), np.uint8)
            cv2.drawContours(own, [c], 0, 255, -1, offset=(-x, -y))
            roi = cv2.bitwise_and(mask[y:y + h, x:x + w], own)
        m = cv2.moments(roi, True)
        area = m["m00"]
        if area < self.cfg.min_area:
            return NOT_SEEN
        return Blob(True, area, x + m["m10"] / area, y + m["m01"] / area, m["mu20"], m["mu02"], m["mu11"],
                    0, c.reshape(-1, 2))


def color_ranges(cfg: VisionConfig, goal_color: str, with_ball: bool) -> dict[str, tuple]:
    """The HSV ranges of the objects a scenario looks for."""
    goal = (cfg.blue_hsv_lo, cfg.blue_hsv_hi) if goal_color == "blue" else (cfg.yellow_hsv_lo, cfg.yellow_hsv_hi)
    out = {"goal": goal}
    if with_ball:
        out["ball"] = (cfg.ball_hsv_lo, cfg.ball_hsv_hi)
    return out
