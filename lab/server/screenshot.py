"""A screenshot of the live dashboard taken by the real browser (for the README):
``python -m lab.server.screenshot static/dashboard.png [--scenario NAME] [--tab Cameras] [--seconds 8]``."""

from __future__ import annotations

import argparse
import time
from pathlib import Path


def screenshot(path: Path, scenario: str = "random-walk", tab: str = "Cameras", seconds: float = 8.0,
               size: tuple[int, int] = (1400, 860), seed: int = 0) -> Path:
    from playwright.sync_api import sync_playwright

    from lab.server.app import start
    from lab.server.browser import launch, open_dashboard

    lab = start(scenario, port=0, seed=seed, rate_hz=10.0)
    try:
        with sync_playwright() as p:
            browser = launch(p)
            page = open_dashboard(browser, lab.url, *size, timeout_ms=60000)
            page.get_by_role("tab", name=tab).click(timeout=60000)
            close = page.locator(".mantine-Notification-closeButton, button.mantine-CloseButton-root")
            for i in range(close.count()):  # the "software WebGL" notice
                close.nth(i).click()
            time.sleep(seconds)
            path.parent.mkdir(parents=True, exist_ok=True)
            page.screenshot(path=str(path))
            browser.close()
    finally:
        lab.stop()
    return path


def main() -> None:
    a = argparse.ArgumentParser(description=__doc__)
    a.add_argument("path", type=Path)
    a.add_argument("--scenario", default="random-walk")
    a.add_argument("--tab", default="Cameras")
    a.add_argument("--seconds", type=float, default=8.0)
    args = a.parse_args()
    print(screenshot(args.path, args.scenario, args.tab, args.seconds))


if __name__ == "__main__":
    main()
