"""A new user's first minute: `lab serve` with no arguments shows a learner learning in a real browser.

The default is ch3-shoot at x4 real time: the page says what is happening and what to try, and the Learner
tab's state count grows (the learner splits its sensor space) within 60 s of opening the page."""

from __future__ import annotations

import os
import re
import time

import pytest

from lab.server.browser import chromium_path

if chromium_path() is None:  # CI installs it (.ci/run); there the tests must run
    if os.environ.get("CI"):
        raise RuntimeError("chromium is required for the browser tests in CI")
    pytest.skip("chromium is not installed", allow_module_level=True)

playwright_api = pytest.importorskip("playwright.sync_api")
STATES = re.compile(r"states\s+(\d+)\s+segments")


def test_default_lab_serve_shows_the_state_space_grow_within_a_minute(tmp_path):
    from lab.server.app import start
    from lab.server.browser import launch

    lab = start(port=0, record_dir=tmp_path / "recordings")  # what `lab serve` starts, defaults and all
    try:
        assert lab.runtime.frame.scenario.name == "ch3-shoot" and lab.runtime.mode == "realtime"
        assert lab.runtime.speed == 4.0  # the scenario's live_speed: fast enough to see it learn
        with playwright_api.sync_playwright() as p:
            browser = launch(p)
            page = browser.new_page(viewport={"width": 1280, "height": 800})
            t0 = time.monotonic()
            page.goto(lab.url)
            page.locator("canvas:visible").first.wait_for(timeout=30000)
            page.get_by_text("The robot learns to shoot").first.wait_for(timeout=30000)  # what to watch and try
            page.get_by_role("tab", name="Learner").click()
            summary = page.get_by_text(STATES).first
            summary.wait_for(timeout=30000)
            first = int(STATES.search(summary.inner_text()).group(1))
            grown = first
            split_shown = False  # the split list is its own element, updated apart from the count: read once
            # at the moment the count changed it raced (failed in 1 CI run of 2); both are polled in the minute
            while time.monotonic() - t0 < 60 and (grown <= first or not split_shown):
                time.sleep(0.5)
                grown = int(STATES.search(summary.inner_text()).group(1))
                split_shown = page.get_by_text("split by").count() > 0
            waited = time.monotonic() - t0
            browser.close()
        assert grown > first, f"the Learner tab still showed {first} state(s) after {waited:.0f} s"
        assert split_shown  # the split that made the new state is listed
    finally:
        lab.stop()
