"""The runtime's SaveLearner / LoadLearner commands (issue 15): a live session saved and opened again, its
counts continued; bad files refused with the running learner untouched."""

from __future__ import annotations

import numpy as np
import pytest

from lab.errors import UserError
from lab.learnerfile import read_manifest
from lab.runtime import LoadLearner, Runtime, SaveLearner
from tests.test_learnerfile import bad_files, rewrite_manifest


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
