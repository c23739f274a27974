"""`python -m lab.experiments.ch4 RUN_DIR --set ...`: the reaching task again on a finished run's learner file,
with keys that change only the reaching -- the numbers of a whole run with those keys (issue 22)."""

from __future__ import annotations

import json
import subprocess
import sys

import pytest
from test_resume import CH4, _env, lab

from lab.errors import UserError
from lab.experiments.ch4 import reach_again

STEPS = ["--steps", "2400", "--set", "reach.max_steps=300", *CH4]


def test_reaching_again_with_a_strategy_key_gives_the_numbers_of_a_whole_run_with_it(tmp_path):
    plain = lab("run", "ch4-navigate", "--out", "plain", *STEPS, cwd=tmp_path)
    assert plain.returncode == 0, plain.stderr
    keys = ["--set", "learner.able_commands=true", "--set", "learner.escalate_unable=true",
            "--set", "learner.stall_steps=5", "--set", "learner.epsilon=0.2"]
    whole = lab("run", "ch4-navigate", "--out", "whole", *STEPS, *keys, cwd=tmp_path)
    assert whole.returncode == 0, whole.stderr
    again = subprocess.run([sys.executable, "-m", "lab.experiments.ch4", "plain", *keys, "--out", "again"],
                           capture_output=True, text=True, cwd=tmp_path, env=_env(), timeout=600)
    assert again.returncode == 0, again.stderr
    assert (tmp_path / "again" / "reach.csv").read_text() == (tmp_path / "whole" / "reach.csv").read_text()
    s = json.loads((tmp_path / "again" / "reach_summary.json").read_text())
    w = json.loads((tmp_path / "whole" / "summary.json").read_text())
    assert s["reach"]["reached"] == w["reach"]["reached"] and s["modules_per_layer"] == w["modules_per_layer"]
    assert s["overrides"] == {"learner.able_commands": True, "learner.escalate_unable": True,
                              "learner.stall_steps": 5, "learner.epsilon": 0.2}
    # without overrides: the plain run's own reaching, from its file
    reach_again(tmp_path / "plain", (), tmp_path / "same")
    assert (tmp_path / "same" / "reach.csv").read_text() == (tmp_path / "plain" / "reach.csv").read_text()
    assert (tmp_path / "same" / "reach_activations.json").read_text() == \
        (tmp_path / "plain" / "reach_activations.json").read_text()
    with pytest.raises(UserError, match="changes the exploration"):
        reach_again(tmp_path / "plain", ["learner.gamma=0.7"], tmp_path / "no")


def test_the_reaching_reports_the_steps_in_which_the_random_walk_moved_for_want_of_a_learned_action(tmp_path):
    """Where the strategy gives no action the agent's random walk moves the robot: the summary says how often."""
    from lab.config import load_scenario
    from lab.experiments.base import RunContext
    from lab.experiments.ch4 import _reach, make_agent
    from lab.learn.hierarchy import Decision
    from lab.sim import Simulation, seeded

    sc = load_scenario("ch4-navigate", ["reach.starts=1", "reach.max_steps=15"])
    sim = Simulation(sc)
    (rng,) = seeded(1, 1)
    agent = make_agent(sc, rng)

    def none(h):
        agent.strategy.last = Decision((), (None,) * len(h.layers), (), None, False, ())
        return agent.strategy.last

    agent.strategy.decide = none
    r = _reach(sc, sim, agent, RunContext(tmp_path, progress=False))
    assert r["starts"] == 1 and r["random_walk_share"] == 1.0
