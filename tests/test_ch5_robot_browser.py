"""The real robot's hierarchy in a real browser (Debian's chromium via playwright): Fig. 5.18's graph grows
while it runs (5.6.3 (1)) -- the goal side's layers appear on the Learner tab -- and Table 5.1 shows live."""

from __future__ import annotations

import os

import pytest

from lab.server.browser import chromium_path

if chromium_path() is None:
    if os.environ.get("CI"):
        raise RuntimeError("chromium is required for the browser tests in CI")
    pytest.skip("chromium is not installed", allow_module_level=True)

playwright_api = pytest.importorskip("playwright.sync_api")

GROW_AT = 60


def growing_agent(scenario, sim, rng):
    from lab.experiments import ch5_growth

    agent = ch5_growth.make_agent(scenario, rng)
    agent.grow_at = (GROW_AT, *agent.grow_at[1:])  # the goal side is added at step 60 (not after 20,000)
    return agent, ""


@pytest.fixture(scope="module")
def lab():
    from lab.server.app import start

    server = start("ch5-robot-growth", port=0, seed=0, rate_hz=5.0, mode="paused", make_agent=growing_agent)
    yield server
    server.stop()


def test_the_goal_side_appears_on_the_learner_tab_and_table_5_1_is_live(lab):
    from lab.runtime import StepOnce
    from lab.server.browser import launch, open_dashboard

    lab.runtime.call(StepOnce(20))
    lab.runtime.wait_for(lambda f: f.step >= 20, timeout=120)
    with playwright_api.sync_playwright() as p:
        b = launch(p)
        try:
            page = open_dashboard(b, lab.url, height=900)
            page.get_by_role("tab", name="Learner").click()
            page.get_by_text("Table 5.1 (live)").first.wait_for(timeout=30000)
            page.get_by_text("ball pers.+omni. L3 (rows: modules)").first.wait_for(timeout=30000)
            assert page.get_by_text("goal pers.+omni. (rows: modules)").count() == 0  # not yet: the ball side only
            lab.runtime.call(StepOnce(GROW_AT))
            f = lab.runtime.wait_for(lambda f: f.step >= 20 + GROW_AT, timeout=120)
            assert len(f.learner.layers) == 10
            page.get_by_text("goal pers.+omni. (rows: modules)").first.wait_for(timeout=30000)
            page.get_by_text("ball x goal (rows: modules)").first.wait_for(timeout=30000)
            assert sum("layer goal pers. added on perspective/goal" in e for e in f.learner.events) == 1
            page.get_by_text("The graph's changes").first.wait_for(timeout=30000)
            page.get_by_text("layer goal pers. added on perspective/goal").first.wait_for(timeout=30000)
        finally:
            b.close()
