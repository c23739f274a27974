"""The runtime's SaveLearner / LoadLearner commands (issue 15): a live session saved and opened again, its
counts continued; bad files refused with the running learner untouched."""

from __future__ import annotations

import re

import numpy as np
import pytest
from test_learnerfile import bad_files, rewrite_manifest

from lab.errors import UserError
from lab.learnerfile import read_manifest
from lab.runtime import LoadLearner, Runtime, SaveLearner


@pytest.fixture
def ch4_live():
    rt = Runtime("ch4-navigate", seed=1, mode="paused")
    rt.advance(400)
    return rt


def test_save_then_load_continues_the_learner_its_world_and_counts(ch4_live, tmp_path):
    rt = ch4_live
    path = tmp_path / "s.npz"
    m = rt.apply(SaveLearner(str(path)))
    assert (m["steps"], m["scenario"]["name"], m["seed"], m["agent"]["kind"]) == (400, "ch4-navigate", 1, "ch4")
    with pytest.raises(UserError, match="already exists"):  # never overwritten
        rt.apply(SaveLearner(str(path)))
    ahead = rt.advance(300)
    other = Runtime("random-walk", seed=0, mode="paused")
    other.apply(LoadLearner(str(path)))
    f = other.frame
    assert f.scenario.name == "ch4-navigate" and f.seed == 1 and f.step == 400 and f.agent_name == "ch4"
    again = other.advance(300)  # the same 300 steps as the original's
    assert again.step == ahead.step == 700
    assert again.last.snapshot == ahead.last.snapshot
    for a, b in zip(rt.session.agent.h.layers, other.session.agent.h.layers, strict=True):
        np.testing.assert_array_equal(a.Q, b.Q)


def test_bad_files_leave_the_running_learner_untouched(ch4_live, tmp_path):
    rt = ch4_live
    good = tmp_path / "good.npz"
    rt.apply(SaveLearner(str(good)))
    cases = bad_files(good, tmp_path)
    cases.append(("another agent kind", rewrite_manifest(good, tmp_path / "kind.npz", **{"agent.kind": "ch3"}),
                  "holds a 'ch3' agent, but scenario 'ch4-navigate' builds a 'ch4' one"))
    session, agent, step = rt.session, rt.session.agent, rt.session.step
    q = rt.session.agent.h.layers[0].Q.copy()
    for name, path, what in cases:
        with pytest.raises(UserError, match=what):
            rt.apply(LoadLearner(str(path)))
        assert rt.session is session and rt.session.agent is agent and rt.session.step == step, name
    np.testing.assert_array_equal(rt.session.agent.h.layers[0].Q, q)
    assert read_manifest(good)["steps"] == step


# -- the dashboard's Save / Load panel: names from a browser, never paths -------------------------------------


@pytest.fixture
def panel(tmp_path):
    import viser

    from lab.server.learners import LearnerFilesPanel

    rt = Runtime("random-walk", seed=0, mode="paused")
    server = viser.ViserServer(host="127.0.0.1", port=0, verbose=False)
    sent = []

    def send(cmd, event=None):
        sent.append(cmd)
        fut = rt.submit(cmd)
        rt.advance(0)  # applies the queued command on this thread (the loop thread is not running)
        return fut

    p = LearnerFilesPanel(server.gui, rt, send, tmp_path / "runs")
    yield p, rt, sent, tmp_path / "runs"
    server.stop()


def test_save_takes_a_plain_name_and_never_overwrites(panel):
    p, rt, sent, runs = panel
    for bad in ("../evil.npz", "/tmp/evil.npz", "a/b.npz", ".hidden.npz", "x.txt", "", "~/.npz"):
        assert p.save(bad) is None, bad
        assert not any(isinstance(c, SaveLearner) for c in sent), bad
    assert not (runs.parent / "evil.npz").exists()
    fut = p.save("mine")
    assert fut.exception() is None and (runs / "learners" / "mine.npz").is_file()
    _wait(lambda: p.pick.value == "saved: mine.npz" and p.name.value != "mine.npz")
    before = (runs / "learners" / "mine.npz").read_bytes()
    fut = p.save("mine.npz")
    assert isinstance(fut.exception(), UserError) and "already exists" in str(fut.exception())
    assert (runs / "learners" / "mine.npz").read_bytes() == before
    _wait(lambda: p.name.value == "mine-2.npz")  # the next free name is proposed


def _wait(cond, timeout: float = 10.0) -> None:
    import time

    t0 = time.monotonic()
    while not cond():
        assert time.monotonic() - t0 < timeout, "timed out"
        time.sleep(0.01)


def test_load_takes_only_an_entry_the_server_listed(panel, tmp_path):
    p, rt, sent, runs = panel
    p.save("first")
    _wait(lambda: p.pick.value == "saved: first.npz")
    outside = tmp_path / "outside"
    outside.mkdir()
    rt.apply(SaveLearner(str(outside / "learner.npz")))
    (runs / "linked").symlink_to(outside)  # a link out of runs/ is not offered
    (runs / "learners" / "link.npz").symlink_to(outside / "learner.npz")
    p.refresh_list()
    assert set(p.pick.options) == {"saved: first.npz"}
    n = len(sent)
    for bad in ("run: linked", "saved: link.npz", "saved: ../outside/learner.npz", str(outside / "learner.npz"), 3):
        assert p.load(bad) is None
        assert not any(isinstance(c, LoadLearner) for c in sent[n:]), bad
    # a corrupt saved file is listed (by name) but refused on load, and the running learner stays
    (runs / "learners" / "broken.npz").write_bytes(b"PK\x03\x04 broken")
    p.refresh_list()
    session = rt.session
    fut = p.load("saved: broken.npz")
    assert isinstance(fut.exception(), UserError) and "broken.npz: truncated or corrupt" in str(fut.exception())
    assert rt.session is session
    # every kind of bad file, offered by name in runs/learners: refused from the page, the learner stays
    import shutil

    good = runs / "learners" / "first.npz"
    cases = bad_files(good, tmp_path)
    cases.append(("another agent kind", rewrite_manifest(good, tmp_path / "kind.npz", **{"agent.kind": "ch4"}),
                  "holds a 'ch4' agent"))
    for name, src, what in cases:
        label = f"saved: bad-{name.replace(' ', '-')}.npz"
        dst = runs / "learners" / label.removeprefix("saved: ")
        if src.exists():
            shutil.copyfile(src, dst)
            p.refresh_list()
            fut = p.load(label)
            assert isinstance(fut.exception(), UserError), name
            msg = str(fut.exception())
            assert re.search(what.replace(str(src), ""), msg) and str(dst) in msg, (name, msg)
            dst.unlink()
        else:  # listed, then gone before Load
            shutil.copyfile(good, dst)
            p.refresh_list()
            dst.unlink()
            assert p.load(label) is None
        assert rt.session is session, name
    assert p.load("saved: first.npz").exception() is None and rt.session is not session


def test_a_ch3_run_file_opens_live_with_its_trial_count_and_a_new_trial(tmp_path):
    from lab.cli import main

    out = tmp_path / "ch3"
    assert main(["run", "ch3-shoot", "--trials", "2", "--set", "task.time_limit=2.0", "--set", "baseline.enabled=false",
                 "--set", "ch3.snapshots=0", "--out", str(out), "--no-progress"]) == 0
    rt = Runtime("random-walk", seed=0, mode="paused")
    rt.apply(LoadLearner(str(out)))
    f = rt.frame
    assert (f.scenario.name, f.trial, f.agent_name, f.trial_step) == ("ch3-shoot", 2, "ch3", 0)
    assert rt.session.agent.trial == 2 and not f.last.outcome.done  # the saved trial had ended: a new one
    assert rt.advance(20).step == f.step + 20
