"""Configuration of the robot's cameras, the colour vision and the noise of sensors and motors."""

from __future__ import annotations

from dataclasses import dataclass

from lab.config import param


@dataclass(frozen=True)
class PerspectiveConfig:
    """[perspective]: the pinhole camera at the robot's front (4.3.1: 35 x 30 deg, tilted down 23.5 deg)."""

    enabled: bool = param(True, "Render this camera and extract its features.")
    hfov_deg: float = param(35.0, "Horizontal field of view (deg); ch. 3 uses 65.", lo=5.0, hi=150.0)
    vfov_deg: float = param(30.0, "Vertical field of view (deg); 0 means square pixels.", lo=0.0, hi=150.0)
    tilt_deg: float = param(23.5, "Downward tilt of the optical axis (deg).", lo=-45.0, hi=89.0)
    height: float = param(0.35, "Height of the optical centre above the floor (m).", lo=0.02, hi=2.0)
    forward: float = param(0.18, "Offset of the optical centre ahead of the robot's centre (m).",
                           lo=-1.0, hi=1.0)
    width_px: int = param(160, "Image width (pixels).", lo=16, hi=1280)
    height_px: int = param(120, "Image height (pixels).", lo=12, hi=960)
    near: float = param(0.02, "Near clipping plane (m).", lo=0.001, hi=1.0)


@dataclass(frozen=True)
class OmniConfig:
    """[omni]: a camera looking at a downward mirror above the robot: a 360 deg view (4.3.1, 5.6.1).

    Modelled as an equidistant fisheye looking straight down: a ray at angle phi from the downward
    vertical lands at radius phi / max_angle * size/2 from the image centre; the robot's heading is up.
    """

    enabled: bool = param(True, "Render this camera and extract its features.")
    size_px: int = param(160, "Image width and height (pixels).", lo=16, hi=1280)
    height: float = param(0.45, "Height of the mirror's viewpoint above the floor (m).", lo=0.05, hi=3.0)
    max_angle_deg: float = param(100.0, "Angle from the downward vertical at the image's rim (deg); "
                                 "above 90 the mirror sees over the horizon.", lo=30.0, hi=150.0)
    body_radius: float = param(0.22, "Radius of the robot's own body hiding the image centre (m).",
                               lo=0.0, hi=2.0)


@dataclass(frozen=True)
class VisionConfig:
    """[vision]: HSV colour thresholds (OpenCV scale: H 0-179, S and V 0-255) and blob selection (3.14)."""

    ball_hsv_lo: tuple[int, int, int] = param((5, 120, 100), "Lower HSV bound of the ball colour.",
                                              lo=0, hi=255)
    ball_hsv_hi: tuple[int, int, int] = param((22, 255, 255), "Upper HSV bound of the ball colour.",
                                              lo=0, hi=255)
    blue_hsv_lo: tuple[int, int, int] = param((100, 120, 60), "Lower HSV bound of a blue goal.", lo=0, hi=255)
    blue_hsv_hi: tuple[int, int, int] = param((130, 255, 255), "Upper HSV bound of a blue goal.",
                                              lo=0, hi=255)
    yellow_hsv_lo: tuple[int, int, int] = param((24, 120, 100), "Lower HSV bound of a yellow goal.",
                                                lo=0, hi=255)
    yellow_hsv_hi: tuple[int, int, int] = param((36, 255, 255), "Upper HSV bound of a yellow goal.",
                                                lo=0, hi=255)
    min_area: int = param(6, "Smallest blob (pixels) that counts as a detection.", lo=1, hi=100000)


@dataclass(frozen=True)
class NoiseConfig:
    """[noise]: seeded sensor and motor noise, as the real robot suffered (3.12.3). Off by default."""

    pixel_sigma: float = param(0.0, "Standard deviation of additive pixel noise (grey levels).",
                               lo=0.0, hi=100.0)
    miss_prob: float = param(0.0, "Probability that a visible object is not detected in a frame.",
                             lo=0.0, hi=1.0)
    motor_sigma: float = param(0.0, "Relative standard deviation of each wheel torque per step.",
                               lo=0.0, hi=2.0)
