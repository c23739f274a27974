"""Driving the dashboard with a real browser (Debian's chromium through playwright): tests, the benchmark
and the README's screenshot. playwright comes with the test extra; it is imported only here."""

from __future__ import annotations

import math
import shutil
from pathlib import Path

import numpy as np

CHROMIUM = "/usr/bin/chromium"
ARGS = ("--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run", "--disable-background-networking",
        "--disable-component-update", "--disable-sync", "--use-angle=swiftshader", "--enable-unsafe-swiftshader")


def chromium_path() -> str | None:
    """The system chromium, if installed."""
    if Path(CHROMIUM).exists():
        return CHROMIUM
    return shutil.which("chromium")


def launch(playwright, headless: bool = True):
    """A chromium browser (software WebGL) for the dashboard."""
    path = chromium_path()
    if path is None:
        raise RuntimeError("chromium is not installed (apt-get install -y chromium)")
    return playwright.chromium.launch(executable_path=path, headless=headless, args=list(ARGS))


def open_dashboard(browser, url: str, width: int = 1280, height: int = 800, timeout_ms: int = 30000):
    """A new page on the dashboard, returned once its 3D view is there: the first *visible* canvas (the page's
    first canvas is an overlay of viser's, 0 x 0 in its attributes, not always laid out yet)."""
    page = browser.new_page(viewport={"width": width, "height": height})
    page.goto(url)
    page.locator("canvas:visible").first.wait_for(timeout=timeout_ms)
    return page


def project(camera, point: np.ndarray) -> tuple[float, float] | None:
    """Where a world point appears on a client's canvas, as fractions (0..1) of its width and height.

    viser cameras follow OpenCV (+z forward, +x right, +y down); fov is vertical; aspect = width / height.
    """
    from viser.transforms import SO3

    R = SO3(np.asarray(camera.wxyz)).as_matrix()
    p = R.T @ (np.asarray(point, float) - np.asarray(camera.position))
    if p[2] <= 0:
        return None
    t = math.tan(camera.fov / 2)
    return 0.5 + p[0] / (p[2] * 2 * t * camera.aspect), 0.5 + p[1] / (p[2] * 2 * t)


def canvas_point(page, camera, point: np.ndarray) -> tuple[float, float] | None:
    """Page pixel coordinates of a world point on the 3D canvas."""
    uv = project(camera, point)
    box = page.locator("canvas").first.bounding_box()
    if uv is None or box is None:
        return None
    return box["x"] + uv[0] * box["width"], box["y"] + uv[1] * box["height"]
