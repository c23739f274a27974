"""Chapter 5.6: the real robot's hierarchy (Fig. 5.18), Tables 5.1 and 5.2, the strategy of 5.4 escalating from
"ball pers. x goal pers." to "ball x goal" (Fig. 5.21), and a short seeded end-to-end run."""

from __future__ import annotations

import json

import numpy as np
from test_ch5_graph import P, _event, chain_values, situate

from lab.config import load_scenario
from lab.experiments.ch5_robot import monolithic_spaces, table_5_1, table_5_2
from lab.learn.cq import Contribution
from lab.learn.graph import LayerGraph, LayerSpec
from lab.learn.hierarchy import TaskStrategy
from lab.learn.spaces import STRIDE


def small_graph() -> LayerGraph:
    """Two bottoms (5 and 4 states, 3 actions), a complementary and a multiplicative layer on them."""
    specs = [LayerSpec("a", space="perspective/ball"), LayerSpec("b", space="omni/ball"),
             LayerSpec("a+b", (0, 1), "complementary"), LayerSpec("a x b", (0, 1), "multiplicative")]
    g = LayerGraph(specs, [5, 4], 3, P)
    for b, goals in ((0, (0, 4)), (1, (0, 2, 3))):
        for goal in goals:
            g._changed(g.layers[b].add(goal))
    g._changed(g.layers[2].add(0))
    g._changed(g.layers[3].add(0))
    g._changed(g.layers[3].add(5))
    return g


def test_table_5_1_from_the_live_arrays_of_a_small_graph():
    t = table_5_1(small_graph())
    rows = [(r["layer"], r["level"], r["states"], r["actions"], r["q_table_size"], r["modules"], r["memory"])
            for r in t["rows"]]
    assert rows == [
        ("a", 1, 5, 3, 15, 2, 30),  # 5 states x 3 actions, 2 modules
        ("b", 1, 4, 3, 12, 3, 36),
        ("a+b", 2, 2 + 3, 2 + 3, 25, 1, 25),  # 5.3.2: n + m states and actions
        ("a x b", 2, 2 * 3, 2 + 3, 30, 2, 60),  # 5.3.1: n x m states, n + m actions
    ]
    assert t["total"] == {"modules": 8, "memory": 30 + 36 + 25 + 60}


def test_table_5_1_follows_the_arrays_when_a_module_goes():
    g = small_graph()
    ev = g.layers[1].delete(2)
    g._changed(ev)
    t = table_5_1(g)
    by = {r["layer"]: r for r in t["rows"]}
    assert by["b"]["modules"] == 2 and by["a+b"]["states"] == 4 and by["a x b"]["states"] == 4
    assert t["total"]["memory"] == sum(layer.Q.size for layer in g.layers)


def test_the_task_coverage_counts_the_target_visits_and_the_states_its_module_handles():
    """Per layer with a task module: transitions learned from, those in the module's goal, and the other
    representative states where its g reaches handle_threshold (0.3) -- by hand on a two-bottom graph."""
    from lab.learn.graph import Task

    specs = [LayerSpec("ball", space="perspective/ball"), LayerSpec("goal", space="perspective/goal"),
             LayerSpec("ball x goal", (0, 1), "multiplicative")]
    g = LayerGraph(specs, [6, 6], 2, P)
    for b in (0, 1):
        chain_values(g.layers[b], (0, 5), 6)  # Q = 0.5 ** distance from each goal
        for m in range(2):
            g._changed(_event(g, b, m))
    g.assign_tasks([Task("shoot", {0: Contribution.one(0), 1: Contribution.one(5)})])
    ball, goal, up = g.layers
    ball.visits[:] = [3, 1, 0, 0, 2, 4]  # 10 transitions, 3 at the target's state 0
    goal.visits[:] = [5, 0, 0, 0, 0, 0]  # never at the target (state 5)
    m = up.module_index(g.task_ids[("shoot", 2)])
    target = int(up.goals[m])
    up.visits[:] = 1
    up.visits[target] = 0  # the product's target state never experienced
    up.Q[m] = 0.0  # ... so its task module learned nothing
    up.refresh()
    cov = {c["layer"]: c for c in g.task_coverage("shoot")}
    # ball: g = 0.5 ** d from state 0 (the goal excluded): 0.5, 0.25, ... -> 1 state at or above 0.3
    assert cov["ball"] == {"layer": "ball", "states": 6, "transitions": 10, "target_visits": 3, "handles": 1}
    assert cov["goal"] == {"layer": "goal", "states": 6, "transitions": 5, "target_visits": 0, "handles": 1}
    assert cov["ball x goal"] == {"layer": "ball x goal", "states": up.n_states, "transitions": up.n_states - 1,
                                  "target_visits": 0, "handles": 0}
    assert g.task_coverage("no such task") == []


def test_table_5_2_by_the_thesis_rule_gives_its_numbers():
    t = table_5_2({"ball": [231, 225], "goal": [231, 225]}, 25)
    first = t["rows"][0]
    assert first["states"] == 207936 and first["q_table_size"] == 5198400  # Table 5.2, level 1
    assert first["modules"] == 20794 and 1e11 <= first["memory"] < 2e11  # "10^4" modules, "10^11" memory
    second = t["rows"][1]
    assert second["states"] == second["actions"] == 20794 and second["modules"] == 2079  # 10^4, 10^4, 10^3
    assert t["rows"][-1]["modules"] == 1
    assert t["total"]["memory"] >= 1e4 * 2465073  # the issue's ratio against Table 5.1's total


def test_the_graph_of_fig_5_18_loads_with_the_thesis_sizes():
    from lab.learn.ch5 import image_spaces

    sc = load_scenario("ch5-robot")
    specs = sc.graph.specs()
    assert [s.compose for s in specs] == ["single"] * 4 + ["complementary", "complementary", "multiplicative",
                                                         "single", "single", "multiplicative"]
    sizes = {sp.key: sp.n for sp in image_spaces(specs, sc.learner).values()}
    assert sizes == {"perspective/ball": 231, "omni/ball": 225, "perspective/goal": 231, "omni/goal": 225}
    assert sc.learner.torque_grid ** 2 == 25
    names = [s.name for s in specs]
    assert [names[i] for i in specs[names.index("ball x goal")].inputs] == ["ball pers.+omni.", "goal pers.+omni."]
    g = LayerGraph(specs, [231, 225, 231, 225], 25, P)
    assert monolithic_spaces(g) == {"ball": [231, 225], "goal": [231, 225]}


def fig_5_18_stub() -> LayerGraph:
    """Fig. 5.18's first three levels on chains of 6 states (modules at both ends of each bottom layer)."""
    specs = [LayerSpec("ball pers.", space="perspective/ball"), LayerSpec("ball omni.", space="omni/ball"),
             LayerSpec("goal pers.", space="perspective/goal"), LayerSpec("goal omni.", space="omni/goal"),
             LayerSpec("ball p+o", (0, 1), "complementary"), LayerSpec("goal p+o", (2, 3), "complementary"),
             LayerSpec("ball p x goal p", (0, 2), "multiplicative"), LayerSpec("ball x goal", (4, 5), "multiplicative")]
    g = LayerGraph(specs, [6, 6, 6, 6], 2, P)
    for b in range(4):
        chain_values(g.layers[b], (0, 5), 6)
        for m in range(2):
            g._changed(_event(g, b, m))
    for k, part in ((4, 0), (5, 0)):  # each complementary layer: modules at its pers. layer's two modules
        lay = g.layers[k]
        for mid in (0, 1):
            g._changed(lay.add(int(np.searchsorted(lay.state_keys, part * STRIDE + mid))))
        lay.Q[:] = 0.4
        lay.refresh()
    return g


def test_a_target_in_two_spaces_escalates_from_pers_x_pers_to_ball_x_goal():
    """Fig. 5.21: the ball pers. x goal pers. module cannot handle the situation (both objects out of the
    perspective image); the ball x goal module at level 3 can, and commands a complementary layer's module,
    which commands a bottom module."""
    g = fig_5_18_stub()
    low = g.layers[6]  # ball p x goal p: its module at (ball pers. module 0, goal pers. module 0), no values
    low.add(int(np.searchsorted(low.state_keys, 0 * STRIDE + 0)))
    up = g.layers[7]  # ball x goal: its module at (ball p+o module 0, goal p+o module 0)
    up.add(int(np.searchsorted(up.state_keys, 0 * STRIDE + 0)))
    gl = g.layers[5]
    gl.Q[0, :, int(np.searchsorted(gl.action_keys, 0))] = 0.7  # goal p+o module 0: activate goal pers. module 0
    gl.Q[1] = 0.9  # goal p+o module 1 dominates here (the robot is in its region)
    gl.refresh()
    situate(g, [None, 5, None, 5])  # the ball and the goal only in the omni image, at the far ends
    here = g.state[7]
    up.Q[0, here.idx, int(np.searchsorted(up.action_keys, 1 * STRIDE + 0))] = 0.8  # activate goal p+o module 0
    up.refresh()
    g.refresh()
    s = TaskStrategy(0.3)
    s.targets = {0: Contribution.one(0), 2: Contribution.one(0)}  # ball and goal in the perspective image
    assert s.path(g) == [6, 7]
    d = s.decide(g)
    assert [(e.layer, e.activated) for e in d.chain] == [(6, False), (7, True)] and d.able
    assert d.command == (7, 5, 2)  # ball x goal -> goal p+o -> goal pers.
    assert d.active[7] == 0 and d.active[5] == 0 and d.active[2] == 0
    # once the ball pers. x goal pers. module can handle the situation, it takes over all control
    low.Q[0] = 0.6
    low.refresh()
    situate(g, [1, 5, 1, 5])
    d = s.decide(g)
    assert [(e.layer, e.activated) for e in d.chain] == [(6, True)] and d.command[0] == 6


def test_a_short_seeded_run_writes_the_tables_and_the_shots(tmp_path):
    from lab.experiments.base import RunContext
    from lab.experiments.ch5_robot import run

    sc = load_scenario("ch5-robot", ["run.steps=1500", "shooting.starts=2", "shooting.max_steps=60"])
    out = []
    for n in range(2):
        d = tmp_path / f"r{n}"
        d.mkdir()
        out.append(run(sc, RunContext(d, progress=False)))
    s = out[0]
    assert s["table_5_1"]["total"]["memory"] == sum(r["memory"] for r in s["table_5_1"]["rows"])
    assert s["table_5_1"]["total"]["memory"] > 0 and len(s["table_5_1"]["rows"]) >= 10
    assert s["table_5_2"]["rows"][0]["states"] == 207936
    assert s["shoot"]["starts"] == 2 and set(s["modules_per_layer"]) >= {"ball pers.", "ball x goal"}
    cov = {c["layer"]: c for c in s["target_coverage"]}  # what the shooting's task modules learned from
    assert {"ball pers.", "goal pers.", "ball pers. x goal pers.", "ball x goal"} <= set(cov)
    assert "ball omni." not in cov  # the target is in the perspective spaces only
    assert all(0 <= c["target_visits"] <= c["transitions"] for c in cov.values())
    assert json.dumps(out[0]["table_5_1"]) == json.dumps(out[1]["table_5_1"])  # the same seed, the same numbers
    assert out[0]["shoot"]["results_by_kind"] == out[1]["shoot"]["results_by_kind"]
    ref = s["initial_controller"]  # the controller alone from the same starts
    assert ref["starts"] == 2 and ref["learned_steps"] == 0 and ref == out[1]["initial_controller"]
    assert (tmp_path / "r0" / "table_5_1.csv").read_text().splitlines()[0].startswith("level,layer")
    for f in ("fig5_21_sequence.json", "fig5_20_activations.json", "shoot.csv", "learner.npz"):
        assert (tmp_path / "r0" / f).is_file()


def test_the_steps_in_which_the_strategy_gives_no_action_are_counted_as_the_initial_controllers(tmp_path):
    """A chain of command that ends without a state (the object out of that camera) gives no action, and the
    agent's initial controller drives then, even with handover = false: the shooting says so."""
    from lab.experiments.base import RunContext
    from lab.experiments.ch5_robot import shoot, task_agent
    from lab.learn.hierarchy import Decision
    from lab.sim import Simulation, seeded

    sc = load_scenario("ch5-robot", ["run.steps=300", "shooting.starts=1", "shooting.max_steps=20"])
    sim = Simulation(sc)
    (rng,) = seeded(1, 1)
    agent = task_agent(sc, rng)
    agent.hierarchy.strategy.decide = lambda h: Decision((), (), (), None, False, ())
    r = shoot(sc, sim, agent, RunContext(tmp_path, progress=False))
    assert r["in_control_share"] == {"initial controller (no action)": 1.0}


def test_the_task_stages_reference_is_the_initial_controller_alone_even_where_the_structure_would_act(
        tmp_path, monkeypatch):
    """With a strategy that can handle every situation the learned structure drives every step; the reference
    from the same starts must still be the initial controller's alone."""
    from lab.experiments.base import RunContext
    from lab.experiments.ch5_robot import controller_alone, shoot, task_agent
    from lab.learn.hierarchy import Decision
    from lab.sim import Simulation, seeded

    sc = load_scenario("ch5-robot", ["run.steps=300", "shooting.starts=1", "shooting.max_steps=20"])
    (rng,) = seeded(1, 1)
    agent = task_agent(sc, rng)
    able = Decision((), (), (), np.eye(len(agent.torques))[0], True, ())  # always able: representative action 0
    monkeypatch.setattr(TaskStrategy, "decide", lambda self, h: able)
    r = shoot(sc, Simulation(sc), agent, RunContext(tmp_path, progress=False))
    assert r["able_share"] == 1.0  # the structure does act here
    ref = controller_alone(sc, RunContext(tmp_path, progress=False))
    assert ref["starts"] == 1 and ref["learned_steps"] == 0


# -- growth (5.6.3 (1)) ------------------------------------------------------------------------------------------


def test_adding_the_goal_side_leaves_every_ball_side_array_as_it_was():
    from lab.experiments.ch5_growth import digest

    specs = [LayerSpec("ball pers.", space="perspective/ball"), LayerSpec("ball omni.", space="omni/ball"),
             LayerSpec("ball p+o", (0, 1), "complementary")]
    g = LayerGraph(specs, [6, 6], 2, P)
    for b in (0, 1):
        chain_values(g.layers[b], (0, 5), 6)
        for m in range(2):
            g._changed(_event(g, b, m))
    mid = g.layers[2]
    g._changed(mid.add(0))
    mid.Q[:] = 0.3
    mid.refresh()
    for s in range(6):  # some learning first, so that the arrays hold more than zeros
        g.observe_all([Contribution.one(s), Contribution.one(5 - s)], Contribution.one(1))
    before = [digest(layer) for layer in g.layers]
    events = g.add_layers([LayerSpec("goal pers.", space="perspective/goal"),
                           LayerSpec("ball p x goal p", (0, 3), "multiplicative")], [6], 2)
    assert [digest(layer) for layer in g.layers[:3]] == before
    assert "layer goal pers. added on perspective/goal" in events and g.bottoms == (0, 1, 3)
    assert g.layers[4].n_states == 0  # the goal layer has no modules yet: the product is empty
    chain_values(g.layers[3], (0,), 6)
    g._changed(_event(g, 3, 0))
    assert g.layers[4].n_states == 2 * 1 and g.layers[4].n_actions == 2 + 1
    g.observe_all([Contribution.one(1), Contribution.one(4), Contribution.one(2)], Contribution.one(1))
    assert g.state[4] is not None and g.g[3].size == 1  # the new layers run with the old ones


def test_the_goal_side_is_added_above_a_stacked_layer():
    """After the first phase's learning the ball side has grown a stacked layer (4.2.5); the addition removes
    it first, so the new layers' inputs are counted without it (a 40,000-step run raised "its inputs must come
    before it" here)."""
    from lab.experiments.ch5_growth import added_specs, split

    sc = load_scenario("ch5-robot-growth")
    first, rest = split(sc.graph, "ball")
    specs = first.specs()
    g = LayerGraph(specs + [LayerSpec("layer 4", (len(specs) - 1,), declared=False)], [6, 6], 2, P)
    assert g.stack_base() == len(specs) - 1
    new = added_specs(sc.graph, g, rest)
    names = [s.name for s in specs] + [s.name for s in new]
    for s in new:
        assert all(i < names.index(s.name) for i in s.inputs)
    events = g.add_layers(new, [6, 6], 2)
    assert [s.name for s in g.specs[:len(names)]] == names and "layer 4" not in [s.name for s in g.specs]
    assert any("removed (stacked" in e for e in events if isinstance(e, str))
    by = {s.name: s for s in g.specs}
    assert [g.specs[i].name for i in by["ball x goal"].inputs] == ["ball pers.+omni.", "goal pers.+omni."]


def test_the_grown_agent_runs_on_after_an_addition_above_a_stacked_layer():
    """The agent's image spaces of the new bottom layers are registered where those layers are after the
    stacked one is removed (they were registered one index too far: KeyError at the next step)."""
    from lab.experiments.ch5_growth import added_specs, split, tasks
    from lab.learn.ch5 import Ch5Agent
    from lab.sim import Simulation, seeded

    sc = load_scenario("ch5-robot-growth")
    first, rest = split(sc.graph, "ball")
    t = tasks(sc)
    (rng,) = seeded(1, 1)
    agent = Ch5Agent(sc.learner, first, sc.initial, [t["ball"]], ["ball"], rng, drive="hierarchy", shadow=False)
    graph = agent.hierarchy.graph
    graph.add_layer()  # what 40,000 steps of the first phase had grown
    assert not graph.specs[-1].declared
    agent.add_layers(added_specs(sc.graph, graph, rest), [t["goal"]])
    assert sorted(agent.hierarchy.spaces) == list(graph.bottoms)
    assert {agent.hierarchy.spaces[b].key for b in graph.bottoms} == {
        "perspective/ball", "omni/ball", "perspective/goal", "omni/goal"}
    sim = Simulation(sc)
    step = sim.reset()
    agent.begin_trial(step)
    for _ in range(5):
        step = sim.step(agent.act(step))


def test_a_short_growth_run_adds_the_goal_side_with_identical_ball_digests(tmp_path):
    from lab.experiments.base import RunContext
    from lab.experiments.ch5_growth import run

    sc = load_scenario("ch5-robot-growth", ["run.steps=1200", "growth.starts=1", "growth.max_steps=20"])
    s = run(sc, RunContext(tmp_path, progress=False))
    assert s["digests"]["identical"] is True
    assert set(s["digests"]["before"]) == {"ball pers.", "ball omni.", "ball pers.+omni.", "ball pers.+omni. L3"}
    assert s["added"] == ["goal pers.", "goal omni.", "goal pers.+omni.", "ball pers. x goal pers.",
                          "goal pers.+omni. L3", "ball x goal"]
    assert set(s["modules_per_layer"]["phase_2"]) == set(s["digests"]["before"]) | set(s["added"])
    assert s["ball_reaching"]["after"]["starts"] == 1
    assert 0.0 <= s["ball_reaching"]["after"]["initial_controller_share"] <= 1.0


def test_the_growth_reaching_reports_the_share_the_initial_controller_drove(tmp_path):
    """Where the strategy gives no action the initial controller drives the reaching too: its share is said."""
    from lab.experiments.base import RunContext
    from lab.experiments.ch5_growth import make_agent, reach
    from lab.learn.hierarchy import Decision
    from lab.sim import Simulation, seeded

    sc = load_scenario("ch5-robot-growth", ["growth.starts=1", "growth.max_steps=15"])
    sim = Simulation(sc)
    (rng,) = seeded(1, 1)
    agent = make_agent(sc, rng)  # the ball side only
    agent.walk = agent.grow_at = None
    agent.hierarchy.strategy.decide = lambda h: Decision((), (), (), None, False, ())
    r = reach(sc, sim, agent, "ball", RunContext(tmp_path, progress=False), "test")
    assert r["starts"] == 1 and r["initial_controller_share"] == 1.0


def test_the_live_growth_adds_the_layers_while_it_runs():
    from lab.experiments.ch5_growth import make_agent
    from lab.sim import Simulation, seeded

    sc = load_scenario("ch5-robot-growth", ["run.steps=60", "growth.live_first_steps=0"])
    sim = Simulation(sc)
    (rng,) = seeded(1, 1)
    a = make_agent(sc, rng)
    step = sim.reset()
    a.begin_trial(step)
    counts = []
    for _ in range(40):
        step = sim.step(a.act(step))
        counts.append(len(a.snapshot().layers))
    assert counts[0] == 4 and counts[-1] == 10 and counts.index(10) == 29  # added at step 30 of 60 x 0.5
    assert any("layer goal pers. added" in e for e in a.events)
    live = load_scenario("ch5-robot-growth", ["run.steps=60", "growth.live_first_steps=45"])
    assert make_agent(live, rng).grow_at[0] == 45  # live, the addition need not wait for the headless phase 1


def test_the_dashboard_shows_table_5_1_live():
    from lab.experiments.ch5_robot import make_agent
    from lab.server.views.ch5 import table_5_1 as live_table
    from lab.sim import Simulation, seeded

    sc = load_scenario("ch5-robot")
    sim = Simulation(sc)
    (rng,) = seeded(1, 1)
    a = make_agent(sc, rng)
    step = sim.reset()
    a.begin_trial(step)
    for _ in range(400):
        step = sim.step(a.act(step))
    s = a.snapshot()
    md = live_table(s)
    t = table_5_1(a.hierarchy.graph)
    assert f"**{t['total']['memory']:,}**" in md and f"**{t['total']['modules']}**" in md
    assert "| 1 | ball pers. | 231 | 25 | 5,775 |" in md and "| 2 | ball pers. x goal pers. |" in md
