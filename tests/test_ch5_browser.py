"""The chapter-5 Learner tab in a real browser (Debian's chromium via playwright): the layer graph, the chain
of command and the following rates show; a target typed in two spaces at once reaches the learner."""

from __future__ import annotations

import os

import pytest

from lab.server.browser import chromium_path

if chromium_path() is None:
    if os.environ.get("CI"):
        raise RuntimeError("chromium is required for the browser tests in CI")
    pytest.skip("chromium is not installed", allow_module_level=True)

playwright_api = pytest.importorskip("playwright.sync_api")


@pytest.fixture(scope="module")
def lab():
    from lab.server.app import start

    server = start("ch5-navigate", port=0, seed=0, rate_hz=5.0, mode="paused")
    yield server
    server.stop()


def test_the_learner_tab_shows_the_layer_graph_and_a_target_in_two_spaces(lab):
    from lab.learn.snapshots import Ch5Snapshot
    from lab.runtime import StepOnce
    from lab.server.browser import launch, open_dashboard

    lab.runtime.call(StepOnce(200))
    lab.runtime.wait_for(lambda f: f.step >= 200, timeout=120)
    with playwright_api.sync_playwright() as p:
        b = launch(p)
        try:
            page = open_dashboard(b, lab.url, height=900)
            page.get_by_role("tab", name="Learner").click()
            page.get_by_text("Ch. 5: layer graph").first.wait_for(timeout=30000)
            page.get_by_text("Following rate").first.wait_for(timeout=30000)
            page.get_by_text("Chain of command").first.wait_for(timeout=30000)
            page.get_by_text("ball x goal (rows: modules)").first.wait_for(timeout=30000)
            page.get_by_role("tab", name="Cameras").click()
            # (viser's label and its input do not share an id here: the input after the label)
            box = page.locator("label:has-text('Target centroids')").locator("xpath=following::input[1]")
            box.fill("perspective/ball: 0.5, 0.85; perspective/goal: 0.5, 0.25")
            box.press("Enter")
            page.get_by_role("button", name="Set target").click()
            f = lab.runtime.wait_for(lambda f: isinstance(f.learner, Ch5Snapshot) and f.learner.task == "target",
                                     timeout=30)
            assert set(f.learner.target) == {"perspective/ball", "perspective/goal"}
            lab.runtime.call(StepOnce(3))
            f = lab.runtime.wait_for(lambda f: f.step >= 203, timeout=30)
            # a target in both spaces: the strategy's search starts at the layer that holds both (5.4)
            assert f.learner.strategy and f.learner.strategy[0].layer == 2
            page.get_by_role("tab", name="Learner").click()
            page.get_by_text("target (targets reached").first.wait_for(timeout=30000)
        finally:
            b.close()
