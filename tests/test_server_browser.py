"""The dashboard in a real browser (Debian's chromium via playwright): it loads, shows live images, obeys
Pause / Play, moves the ball on a floor click, drives a target through the chapter-4 learner, serves two
pages at once and refuses a bad value. Tests wait for states; they never assert frame rates."""

from __future__ import annotations

import os
import re
import time

import numpy as np
import pytest

from lab.server.browser import canvas_point, chromium_path, open_dashboard

if chromium_path() is None:  # CI installs it (.ci/run); there the tests must run
    if os.environ.get("CI"):
        raise RuntimeError("chromium is required for the browser tests in CI")
    pytest.skip("chromium is not installed", allow_module_level=True)

playwright_api = pytest.importorskip("playwright.sync_api")
STEP = re.compile(r"step (\d+) · trial (\d+)")


@pytest.fixture(scope="module")
def lab(tmp_path_factory):
    from lab.server.app import start

    server = start("random-walk", port=0, seed=0, rate_hz=5.0, record_dir=tmp_path_factory.mktemp("recordings"))
    yield server
    server.stop()


@pytest.fixture(scope="module")
def browser():
    from lab.server.browser import launch

    with playwright_api.sync_playwright() as p:
        b = launch(p)
        yield b
        b.close()


def open_page(browser, url: str):
    page = open_dashboard(browser, url)
    page.get_by_text(STEP).first.wait_for(timeout=30000)
    return page


@pytest.fixture(scope="module")
def page(lab, browser):
    p = open_page(browser, lab.url)
    yield p
    p.close()


def shown_step(page) -> int:
    return int(STEP.search(page.get_by_text(STEP).first.inner_text()).group(1))


def wait_until(cond, timeout: float = 20.0, what: str = "condition"):
    t0 = time.monotonic()
    while time.monotonic() - t0 < timeout:
        v = cond()
        if v:
            return v
        time.sleep(0.05)
    raise AssertionError(f"timed out waiting for {what}")


def test_the_page_has_the_3d_canvas_and_the_controls(page):
    assert page.locator("canvas").first.is_visible()
    for name in ("Play", "Pause", "Step", "Reset"):
        assert page.get_by_role("button", name=name).is_visible()
    for tab in ("Run", "Cameras", "Learning", "Learner", "World", "Record"):
        assert page.get_by_role("tab", name=tab).is_visible()
    assert page.get_by_label("Scenario").is_visible() and page.get_by_label("Seed").is_visible()


def test_a_camera_image_changes_over_time(page):
    page.get_by_role("tab", name="Cameras").click()
    img = page.locator("img[src^='blob:']").first
    img.wait_for(timeout=10000)
    first = img.get_attribute("src")
    wait_until(lambda: img.get_attribute("src") != first, what="a new camera image")


def test_pause_stops_the_step_counter_and_play_restarts_it(page, lab):
    page.get_by_role("button", name="Pause").click()
    page.get_by_text("paused").first.wait_for(timeout=10000)
    n = shown_step(page)
    time.sleep(1.0)
    assert shown_step(page) == n == lab.runtime.frame.step
    page.get_by_role("button", name="Step").click()
    wait_until(lambda: shown_step(page) == n + 1, what="one step")
    page.get_by_role("button", name="Play").click()
    wait_until(lambda: shown_step(page) > n + 3, what="the counter to run again")


def test_clicking_the_floor_and_dragging_the_gizmo_move_the_worlds_ball(page, lab):
    page.get_by_role("tab", name="World").click()
    client = wait_until(lambda: next(iter(lab.server.get_clients().values()), None), what="a client")
    target = np.array([-1.6, -1.0, 0.0])
    xy = wait_until(lambda: canvas_point(page, client.camera, target), what="the camera pose")
    page.mouse.click(*xy)
    f = lab.runtime.wait_for(lambda f: np.hypot(f.last.snapshot.ball[0] - target[0],
                                                f.last.snapshot.ball[1] - target[1]) < 0.15, timeout=15)
    # drag the ball's gizmo by its x arrow, 0.6 m toward the goal (the robot and its gizmo out of the way)
    from lab.world.commands import MoveBall, MoveRobot

    lab.runtime.call(MoveRobot(1.7, 1.2, 0.0))
    lab.runtime.call(MoveBall(-1.3, -0.8))
    f = lab.runtime.wait_for(lambda f: np.hypot(f.last.snapshot.ball[0] + 1.3, f.last.snapshot.ball[1] + 0.8) < 0.05)
    time.sleep(0.6)  # the page draws the ball where it now is
    ball = np.array(f.last.snapshot.ball + (f.last.snapshot.ball_diameter / 2,))
    assert lab.dashboard.field.handles is None  # no drag handle until the ball is clicked
    page.mouse.click(*canvas_point(page, client.camera, ball))
    wait_until(lambda: lab.dashboard.field.handles == "ball", what="the ball's drag handle")
    time.sleep(0.6)  # the handle shown on the page
    grab = canvas_point(page, client.camera, ball + [0.3, 0.0, 0.0])
    dest = canvas_point(page, client.camera, ball + [0.9, 0.0, 0.0])
    page.mouse.move(*grab)
    page.mouse.down()
    for k in range(1, 11):
        page.mouse.move(grab[0] + (dest[0] - grab[0]) * k / 10, grab[1] + (dest[1] - grab[1]) * k / 10)
        time.sleep(0.03)
    page.mouse.up()
    lab.runtime.wait_for(lambda f: abs(f.last.snapshot.ball[0] - (ball[0] + 0.6)) < 0.15
                         and abs(f.last.snapshot.ball[1] - ball[1]) < 0.15, timeout=15)


def test_recording_starts_and_stops_from_the_page(page, lab):
    from rerun.chunk import RrdReader

    page.get_by_role("tab", name="Record").click()
    path = lab.dashboard.record_dir / "page.rrd"  # the page gives a name; the file goes into --record-dir
    row = page.locator("label:text-is('Recording name')").locator("xpath=../../..")
    row.locator("input, textarea").first.fill("page.rrd")
    page.get_by_role("button", name="Start").click()
    page.get_by_text("recording", exact=True).first.wait_for(timeout=10000)
    n = lab.runtime.frame.step
    lab.runtime.wait_for(lambda f: f.step > n + 10)
    page.get_by_role("button", name="Stop").click()
    page.get_by_text(re.compile(r"closed: .*page\.rrd · \d+\.\d\d MB")).first.wait_for(timeout=10000)
    assert "/world/robot" in {c.entity_path for c in RrdReader(str(path)).store().stream()}


def test_a_bad_value_is_refused_with_a_message(page, lab):
    page.get_by_role("tab", name="World").click()
    d0 = lab.runtime.frame.last.snapshot.ball_diameter
    box = page.get_by_label("Ball diameter (m)")
    box.fill("5")
    box.press("Enter")
    page.get_by_text("ball diameter = 5.0: must be a number in [0.05, 1] (m)").first.wait_for(timeout=10000)
    assert page.get_by_text("Refused").first.is_visible()
    time.sleep(0.3)
    assert lab.runtime.frame.last.snapshot.ball_diameter == d0
    box.fill(str(d0))
    box.press("Enter")


def test_two_pages_see_the_same_lab_and_leaving_does_not_disturb_it(page, lab, browser):
    second = open_page(browser, lab.url)
    try:
        a, b = shown_step(page), shown_step(second)
        wait_until(lambda: shown_step(second) > b + 3 and shown_step(page) > a + 3, what="both pages to advance")
        assert abs(shown_step(page) - shown_step(second)) < 200
    finally:
        second.close()
    n = lab.runtime.frame.step
    lab.runtime.wait_for(lambda f: f.step > n + 5, timeout=10)


def test_setting_a_target_makes_the_strategy_activate_a_module(page, lab):
    """The real chapter-4 learner: after a short exploration, "Use current view" sets the target situation and
    the strategy of 4.2.6 activates a module, shown in the Learner tab and the log."""
    from lab.runtime import LoadScenario, StepOnce

    lab.runtime.call(LoadScenario("ch4-navigate", 0))
    try:
        page.get_by_text("agent ch4").first.wait_for(timeout=20000)
        start = lab.runtime.frame.step
        lab.runtime.call(StepOnce(3000))  # explore long enough for the first bottom modules
        lab.runtime.wait_for(lambda f: f.step >= start + 3000, timeout=120)
        assert len(lab.runtime.frame.learner.layers[0].module_ids) >= 1
        page.get_by_role("tab", name="Cameras").click()
        page.get_by_role("button", name="Use current view").click()
        # the click reaches the loop as a queued command: step only once the target is set
        lab.runtime.wait_for(lambda f: f.learner.target is not None, timeout=20)
        lab.runtime.call(StepOnce(2))
        f = lab.runtime.wait_for(lambda f: f.learner.target is not None and
                                 any(layer.active is not None for layer in f.learner.layers), timeout=20)
        assert any(e.activated for e in f.learner.strategy)
        page.get_by_role("tab", name="Learner").click()
        page.get_by_text("activated", exact=True).first.wait_for(timeout=10000)
        page.get_by_role("tab", name="Run").click()
        page.get_by_text(re.compile(r"escalation: layer \d+ module \d+")).first.wait_for(timeout=10000)
    finally:
        lab.runtime.call(LoadScenario("random-walk", 0))
