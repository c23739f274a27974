"""Issue 15 in a real browser: learn headless (`lab run ch4-navigate --seed 0`, a short budget), open it with
`lab serve --load`, set the target with "Use current view" at the target pose, put the robot far away facing
away, Play: it reaches the target, as the headless reaching task did from that start. Then Save and Load
from the Learner tab, and a corrupt file refused there with the running learner untouched."""

from __future__ import annotations

import csv
import math
import os
import re

import pytest

from lab.server.browser import chromium_path

if chromium_path() is None:  # CI installs it (.ci/run); there the tests must run
    if os.environ.get("CI"):
        raise RuntimeError("chromium is required for the browser tests in CI")
    pytest.skip("chromium is not installed", allow_module_level=True)

playwright_api = pytest.importorskip("playwright.sync_api")
STEP = re.compile(r"step (\d+) · trial (\d+)")
STEPS = 6000  # a short exploration (7 bottom modules on seed 0)
# Its hierarchy does not reach the target from the thesis's far starts (x in [-2.2, -1]: 0 of 6 headless), but
# from 0.7-1.2 m before it, facing away (x in [0.3, 0.8], heading 135-225 deg): 7 of 8 headless.
REACH = ["--set", "reach.starts=3", "--set", "reach.start_x=[0.3, 0.8]", "--set", "reach.start_y=[-0.8, 0.8]"]


@pytest.fixture(scope="module")
def learned(tmp_path_factory):
    """`lab run ch4-navigate --seed 0` with a short budget: runs/ch4-navigate-s0/learner.npz and reach.csv."""
    from lab.cli import main

    runs = tmp_path_factory.mktemp("lab") / "runs"
    out = runs / "ch4-navigate-s0"
    assert main(["run", "ch4-navigate", "--seed", "0", "--steps", str(STEPS), *REACH, "--out", str(out),
                 "--no-progress"]) == 0
    with open(out / "reach.csv") as f:
        rows = list(csv.DictReader(f))
    reached = [r for r in rows if r["reached"] == "1"]
    assert reached, "the short headless run reached the target from none of its starts"
    return runs, reached[0]


@pytest.fixture(scope="module")
def lab(learned):
    from lab.server.app import start

    runs, _ = learned
    server = start(port=0, rate_hz=5.0, mode="paused", runs_dir=runs, record_dir=runs / "recordings",
                   load=runs / "ch4-navigate-s0")
    yield server
    server.stop()


@pytest.fixture(scope="module")
def page(lab):
    from lab.server.browser import launch, open_dashboard

    with playwright_api.sync_playwright() as p:
        b = launch(p)
        pg = open_dashboard(b, lab.url, height=900)
        pg.get_by_text(STEP).first.wait_for(timeout=30000)
        yield pg
        b.close()


def shown_step(page) -> int:
    return int(STEP.search(page.get_by_text(STEP).first.inner_text()).group(1))


def test_the_loaded_learner_reaches_a_target_set_in_the_browser(page, lab, learned):
    from lab.runtime import Pause, SetSpeed, StepOnce
    from lab.world.commands import MoveRobot

    _, start = learned
    rt = lab.runtime
    page.get_by_text("ch4-navigate · seed 0 · agent ch4").first.wait_for(timeout=20000)
    assert shown_step(page) == STEPS  # the step count continues from the file's
    assert rt.frame.learner.layers[0].module_ids.size >= 1
    # the target situation: the robot in front of the goal looking at it (the scenario's [reach] target)
    rt.call(MoveRobot(1.5, 0.0, 0.0))
    rt.call(StepOnce(2))  # the agent's current view is the percept it last acted on: one step behind the move
    rt.wait_for(lambda f: f.step == STEPS + 2)
    page.get_by_role("tab", name="Cameras").click()
    page.get_by_role("button", name="Use current view").click()
    rt.wait_for(lambda f: f.learner.target is not None, timeout=20)
    # far away, facing away: a start from which the headless reaching task reached the target
    x, y, heading = float(start["x"]), float(start["y"]), math.radians(float(start["heading_deg"]))
    rt.call(MoveRobot(x, y, heading))
    rt.call(SetSpeed(None))  # as fast as it goes
    trials = rt.frame.trial
    page.get_by_role("button", name="Play").click()
    f = rt.wait_for(lambda f: f.trial > trials, timeout=300)
    rt.call(Pause())
    steps = int(f.history.steps[-1]) - 2  # the trial began at loading; two steps were taken at the target pose
    print(f"dashboard: reached after {steps} steps; headless: start {start['start']} reached after "
          f"{start['steps']} steps")
    assert f.history.success[-1] == 1 and steps <= lab.runtime.session.scenario.reach.max_steps
    page.get_by_role("tab", name="Learning").click()
    page.get_by_text(re.compile(r"last trial: .* success")).first.wait_for(timeout=20000)


def test_save_and_load_from_the_learner_tab(page, lab, learned):
    runs, _ = learned
    rt = lab.runtime
    page.get_by_role("tab", name="Learner").click()
    row = page.locator("label:text-is('Save as')").locator("xpath=../../..")
    row.locator("input, textarea").first.fill("from-the-page")
    page.get_by_role("button", name="Save").click()
    saved = runs / "learners" / "from-the-page.npz"
    rt.wait_for(lambda f: saved.is_file(), timeout=30)
    page.get_by_text(re.compile(r"saved: from-the-page\.npz.*ch4-navigate seed 0")).first.wait_for(timeout=20000)
    # Load the headless run again: its step count comes back
    page.get_by_label("Open").click()
    page.get_by_role("option", name="run: ch4-navigate-s0").click()
    page.get_by_role("button", name="Load").click()
    rt.wait_for(lambda f: f.step == STEPS, timeout=60)
    page.get_by_text(re.compile(rf"step {STEPS} · trial 0")).first.wait_for(timeout=20000)


def test_a_corrupt_file_is_refused_on_the_page_and_the_learner_stays(page, lab, learned):
    runs, _ = learned
    rt = lab.runtime
    good = (runs / "learners" / "from-the-page.npz").read_bytes()
    (runs / "learners" / "cut.npz").write_bytes(good[: len(good) // 3])
    session, step = rt.session, rt.frame.step
    page.get_by_role("tab", name="Learner").click()
    page.get_by_role("button", name="Refresh").click()
    page.get_by_label("Open").click()
    page.get_by_role("option", name="saved: cut.npz").click()
    page.get_by_role("button", name="Load").click()
    page.get_by_text(re.compile(r"learner file .*cut\.npz: truncated or corrupt")).first.wait_for(timeout=20000)
    assert rt.session is session and rt.frame.step == step
