"""The layer graph of chapter 5: declared in TOML and checked on load, the task strategy's two procedures of
5.4 on stub layers, task modules (5.5.1), save / restore of a whole graph."""

from __future__ import annotations

import numpy as np
import pytest

from lab.config import load_scenario
from lab.errors import UserError
from lab.learn.ch5 import GraphConfig, parse_layer
from lab.learn.cq import Contribution
from lab.learn.graph import HierarchyParams, LayerGraph, LayerSpec, Task
from lab.learn.hierarchy import TaskStrategy
from lab.learn.modules import LayerParams
from lab.learn.spaces import STRIDE

P = HierarchyParams(bottom=LayerParams(replay=0), higher=LayerParams(replay=0), pattern_floor=0.0,
                    handle_threshold=0.3, stack=False)


def test_the_graph_of_fig_5_7_loads_from_the_scenario_file():
    sc = load_scenario("ch5-navigate")
    specs = sc.graph.specs()
    assert [(s.name, s.inputs, s.compose, s.space, s.max_modules) for s in specs] == [
        ("ball", (), "single", "perspective/ball", 10), ("goal", (), "single", "perspective/goal", 10),
        ("ball x goal", (0, 1), "multiplicative", "", 2)]


def test_declarations_in_any_order_are_put_in_graph_order():
    cfg = GraphConfig(layers=("top = single(bp+o)", "bp+o = complementary(bp, bo)", "bp = perspective/ball",
                              "bo = omni/ball"), max_modules=(5, 6, 7, 8))
    assert cfg.check() == ""
    specs = cfg.specs()
    assert [s.name for s in specs] == ["bp", "bo", "bp+o", "top"]
    assert specs[2].inputs == (0, 1) and specs[3].inputs == (2,) and specs[2].max_modules == 6
    assert parse_layer("ball x goal = multiplicative(ball, goal)") == ("ball x goal", "multiplicative",
                                                                       ("ball", "goal"), "")


@pytest.mark.parametrize("layers,words", [
    ('["a = perspective/ball", "b = single(c)", "c = single(b)"]', ["'b'", "cycle", "b -> c -> b"]),
    ('["a = perspective/ball", "b = multiplicative(a, z)"]', ["'b'", "unknown input 'z'", "allowed: a, b"]),
    ('["a = perspective/ball", "b = additive(a)"]', ["'b'", "unknown composition 'additive'",
                                                      "single, multiplicative, complementary"]),
    ('["a = perspective/ball", "b = complementary()"]', ["'b'", "needs at least one input", "allowed: a, b"]),
    ('["a = perspective/ball", "b = multiplicative"]', ["'b'", "needs at least one input"]),
    ('["a = perspective/cat"]', ["'a'", "unknown space 'perspective/cat'", "perspective/goal"]),
    ('["a = perspective/ball", "a = perspective/goal"]', ["'a'", "declared twice"]),
    ('["a = perspective/ball", "b = single(a, a)"]', ["'b'", "listed twice"]),
])
def test_a_bad_graph_is_refused_on_load_with_one_line(layers, words):
    with pytest.raises(UserError) as e:
        load_scenario("ch5-navigate", [f"graph.layers={layers}", "graph.max_modules=[10, 10, 10]"])
    msg = str(e.value)
    assert "\n" not in msg and "[graph] layers" in msg
    for w in words:
        assert w in msg, msg


def test_the_policy_reading_of_actions_is_refused_where_no_layer_reads_one_bottom():
    """action_reading = "policy" acts only on a clock that reads one bottom layer; Fig. 5.7's graph has none,
    so the key would change nothing: refused with one line naming it. A graph with such a layer accepts it."""
    from lab.experiments.ch5 import make_agent

    rng = np.random.default_rng(0)
    with pytest.raises(UserError) as e:
        make_agent(load_scenario("ch5-navigate", ["learner.action_reading=policy"]), rng)
    msg = str(e.value)
    assert "\n" not in msg and "learner.action_reading = 'policy'" in msg and "'region'" in msg
    sc = load_scenario("ch5-navigate", ["learner.action_reading=policy", "graph.max_modules=[10, 10, 2, 2]",
                                        'graph.layers=["ball = perspective/ball", "goal = perspective/goal", '
                                        '"ball x goal = multiplicative(ball, goal)", "ball L2 = single(ball)"]'])
    agent = make_agent(sc, rng)
    assert agent.hierarchy.graph.reads_one_bottom()


def test_one_number_of_modules_per_layer():
    with pytest.raises(UserError, match=r"max_modules = \[10, 10\]: give one number per layer \(3 layers\)"):
        load_scenario("ch5-navigate", ["graph.max_modules=[10, 10]"])


# -- stub graphs for the strategy ----------------------------------------------------------------------------


def chain_values(layer, goals, n):
    """Bottom modules on a chain of n states with goals ``goals`` and Q = 0.5 ** distance, action 1 better."""
    for g in goals:
        layer.add(g)
    d = np.abs(np.arange(n)[None, :] - layer.goals[:, None])
    layer.Q[:] = (0.5 ** d)[:, :, None]
    layer.Q[:, :, 0] *= 0.9
    layer.refresh()


def five_layer_graph() -> LayerGraph:
    """Fig. 5.18's first levels. Bottoms: ball in the perspective image (0), ball in the omni image (1), goal in
    the perspective image (2), each a chain of 6 states with modules at its ends (ids 0: goal state 0, 1: goal
    state 5); layer 3 "ball p x goal p" multiplicative on 0 and 2; layer 4 "ball p+o" complementary on 0 and 1,
    with two modules whose goals are the two "ball pers." modules; layer 5 "ball x goal" multiplicative on 4
    and 2."""
    specs = [LayerSpec("ball pers.", space="perspective/ball"), LayerSpec("ball omni", space="omni/ball"),
             LayerSpec("goal pers.", space="perspective/goal"), LayerSpec("ball p x goal p", (0, 2), "multiplicative"),
             LayerSpec("ball p+o", (0, 1), "complementary"), LayerSpec("ball x goal", (4, 2), "multiplicative")]
    g = LayerGraph(specs, [6, 6, 6], 2, P)
    for b in (0, 1, 2):
        chain_values(g.layers[b], (0, 5), 6)
        for m in range(2):
            g._changed(_event(g, b, m))
    mid = g.layers[4]
    for key in (0, 1):  # "ball pers." module 0 and module 1 (keys 0 * STRIDE + id)
        g._changed(mid.add(int(np.searchsorted(mid.state_keys, key))))
    return g


def _event(g: LayerGraph, b: int, m: int):
    from lab.learn.modules import ModuleEvent

    return ModuleEvent("added", b, int(g.layers[b].ids[m]), int(g.layers[b].goal_keys[m]))


def situate(g: LayerGraph, states: list[int | None]) -> None:
    g.prevs = [None if s is None else Contribution.one(s) for s in states]
    g.refresh()


def test_procedure_1_goes_up_the_complementary_layers_first():
    g = five_layer_graph()
    assert (g.layers[3].n_states, g.layers[3].n_actions) == (2 * 2, 2 + 2)  # ball p x goal p
    assert (g.layers[4].n_states, g.layers[4].n_actions) == (4, 4)  # ball p+o: 2 + 2 lower modules
    assert (g.layers[5].n_states, g.layers[5].n_actions) == (2 * 2, 2 + 2)  # its 2 modules x the goal's 2
    s = TaskStrategy(0.3)
    s.targets = {0: Contribution.one(0)}  # a target in one space: the ball in the perspective image
    # the bottom, then "ball p+o" (complementary) -- not "ball p x goal p", declared first --, then "ball x goal"
    assert s.path(g) == [0, 4, 5]
    s.targets = {1: Contribution.one(0)}
    assert s.path(g) == [1, 4, 5]
    s.targets = {2: Contribution.one(0)}
    assert s.path(g) == [2, 3]  # no complementary layer holds the goal: on to the lowest multiplicative one
    # the target moves up: "ball pers." module 1 is a state of ball p+o, then the marginal in ball x goal
    t = g.target_above(0, 1, 4)
    assert t.idx.tolist() == [1] and g.layers[4].state_keys[1] == 1
    t = g.target_above(4, 1, 5)
    assert t.idx.size == 2 and np.allclose(t.w, 0.5)
    assert {int(k) // STRIDE for k in g.layers[5].state_keys[t.idx]} == {int(g.layers[4].ids[1])}


def test_procedure_2_starts_at_the_lowest_layer_holding_all_the_target_spaces():
    g = five_layer_graph()
    s = TaskStrategy(0.3)
    s.targets = {0: Contribution.one(0), 2: Contribution.one(5)}
    # the lowest layer holding both first: ball p x goal p (level 1); then the higher layer of the list (step 2:
    # every layer holding both), ball x goal (level 2), though it does not read ball p x goal p (Fig. 5.21)
    assert s.path(g) == [3, 5]
    s.targets = {1: Contribution.one(0), 2: Contribution.one(5)}
    assert s.path(g) == [5]
    s.targets = {0: Contribution.one(0), 1: Contribution.one(0)}
    assert s.path(g) == [4, 5]
    # step 4: the target state is the state of the lower modules nearest the target: "ball pers." module 1
    # (goal 5) -> ball p+o's module 1 (its goal is that module) and goal module 1 (goal 5)
    t = g.target_in(5, {0: Contribution.one(5), 2: Contribution.one(5)}, TaskStrategy.nearest)
    assert t.idx.size == 1 and int(g.layers[5].state_keys[t.idx[0]]) == 1 * STRIDE + 1
    t = g.target_in(5, {0: Contribution.one(5)}, TaskStrategy.nearest)  # the ball only: the marginal
    assert t.idx.size == 2 and np.allclose(t.w, 0.5)


def test_procedure_2_activates_a_multiplicative_module_which_commands_down_one_chain():
    g = five_layer_graph()
    up = g.layers[5]  # ball x goal: a module whose goal is (ball p+o module 0, goal module 0)
    up.add(int(np.searchsorted(up.state_keys, 0 * STRIDE + 0)))
    # from (ball p+o module 1, goal module 0) its way is to activate ball p+o's module 0 (action key 0)
    here = int(np.searchsorted(up.state_keys, 1 * STRIDE + 0))
    up.Q[0, here, int(np.searchsorted(up.action_keys, 0))] = 0.8
    up.refresh()
    mid = g.layers[4]
    mid.Q[:] = 0.0
    mid.Q[0, 1, 0] = 0.7  # ball p+o module 0 (goal: "ball pers." module 0): from module 1's region, activate it
    mid.refresh()
    s = TaskStrategy(0.3)
    s.targets = {1: Contribution.one(0), 2: Contribution.one(0)}  # the ball (omni) and the goal at once
    situate(g, [5, None, 0])
    assert int(np.argmax(g.g[4])) == 1 and g.g[5][0] >= 0.3  # ball p+o module 1 dominates; the module can
    d = s.decide(g)
    assert [(e.layer, e.activated) for e in d.chain] == [(5, True)] and d.able
    assert d.command == (5, 4, 0)  # ball x goal -> ball p+o -> ball pers.: one chain down to one bottom
    assert d.active[5] == 0 and d.active[4] == 0 and d.active[0] == 0 and d.active[2] is None
    assert d.action is not None and np.argmax(d.action) == 1  # bottom module 0's policy: action 1


def test_the_fallback_of_an_unable_search_is_not_counted_as_handling():
    g = five_layer_graph()
    up = g.layers[5]
    up.add(0)
    s = TaskStrategy(0.3, commit=True, strict=True)
    s.targets = {1: Contribution.one(0), 2: Contribution.one(0)}
    situate(g, [5, None, 5])
    d = s.decide(g)
    assert not d.able and d.chain[-1].activated  # the top's nearest module is activated anyway
    d = s.decide(g)  # held by the commitment: still no module that can handle the situation
    assert not d.able


def test_task_modules_with_marginal_goals_on_a_multiplicative_layer():
    """5.5.1: "reach the ball" on ball x goal is every state in which the ball layer is at its task module."""
    specs = [LayerSpec("ball", space="perspective/ball"), LayerSpec("goal", space="perspective/goal"),
             LayerSpec("ball x goal", (0, 1), "multiplicative")]
    g = LayerGraph(specs, [6, 6], 2, P)
    for b in (0, 1):
        chain_values(g.layers[b], (2, 4), 6)
        for m in range(2):
            g._changed(_event(g, b, m))
    g.assign_tasks([Task("ball", {0: Contribution.one(0)}), Task("goal", {1: Contribution.one(5)}),
                    Task("ball lost", {0: Contribution.one(1)}, depth=0)])
    ball, goal, up = g.layers
    tb = ball.module_index(g.task_ids[("ball", 0)])
    assert ball.goals[tb] == 0 and ball.fixed[tb] and ("ball lost", 2) not in g.task_ids
    mb = up.module_index(g.task_ids[("ball", 2)])
    mg = up.module_index(g.task_ids[("goal", 2)])
    assert up.goal_part[mb] == 0 and up.goal_keys[mb] == ball.ids[tb] and up.goal_part[mg] == 1
    hit = up.at_goal(np.arange(up.n_states))[mb]
    from lab.learn.spaces import component

    assert hit.sum() == goal.n_modules and (component(up.state_keys[hit], 0, 2) == ball.ids[tb]).all()
    # reward on arriving at any of those states, whatever the goal layer does
    s2 = Contribution.one(int(np.flatnonzero(hit)[0]))  # (the ball task module, goal module 0)
    assert up.rewards(s2)[mb] == 1.0 and up.rewards(s2)[mg] == 0.0


def test_save_and_restore_a_whole_graph_continues_identically():
    rng = np.random.default_rng(3)
    specs = [LayerSpec("ball", space="perspective/ball"), LayerSpec("goal", space="perspective/goal"),
             LayerSpec("ball x goal", (0, 1), "multiplicative"), LayerSpec("ball + goal", (0, 1), "complementary")]
    params = HierarchyParams(bottom=LayerParams(replay=200, min_visits=2, add_min_visits=2),
                             higher=LayerParams(replay=200, min_visits=1), pattern_floor=0.3, stack=True,
                             layer_every=300, active_floor=0.05)

    def walk(g: LayerGraph, n: int, x: list[float], r: np.random.Generator) -> None:
        for _ in range(n):
            a = int(r.integers(2))
            x[0] = float(np.clip(x[0] + (0.4 if a else -0.4) + r.normal(0, 0.1), 0, 7))
            x[1] = float(np.clip(x[1] + (0.3 if a else -0.3), 0, 7))
            s = [_at(x[0]), _at(x[1])]
            g.observe_all(s, Contribution.one(a))

    g = LayerGraph(specs, [8, 8], 2, params)
    g.assign_tasks([Task("ball", {0: Contribution.one(7)}), Task("goal", {1: Contribution.one(0)})])
    x = [3.0, 4.0]
    walk(g, 900, x, rng)
    assert [layer.n_modules for layer in g.layers][:2] != [0, 0] and g.layers[2].n_states > 0
    st = g.save()
    r1, r2 = np.random.default_rng(9), np.random.default_rng(9)
    x1, x2 = list(x), list(x)
    h = LayerGraph(specs, [8, 8], 2, params)
    h.restore(st)
    walk(g, 400, x1, r1)
    walk(h, 400, x2, r2)
    assert len(g.layers) == len(h.layers)
    for a, b in zip(g.layers, h.layers, strict=True):
        np.testing.assert_array_equal(a.Q, b.Q)
        np.testing.assert_array_equal(a.goal_keys, b.goal_keys)
        np.testing.assert_array_equal(a.state_keys, b.state_keys)
    assert g.task_ids == h.task_ids


def _at(x: float) -> Contribution:
    i = min(int(x), 6)
    t = x - i
    if t < 1e-9:
        return Contribution.one(i)
    return Contribution(np.array([i, i + 1]), np.array([1 - t, t]))


def test_a_capped_bottom_transition_in_its_own_state_is_learned_as_a_discounted_stay():
    """A state crossed slower than ``bottom_cap`` steps: the cut transition is learned as s -> s, discounted by
    gamma like a change of state (issue 22: two other readings, not discounting it or not learning it, were
    measured and not kept -- scenarios/README.md, "Capped transitions")."""
    from dataclasses import replace

    params = replace(P, bottom=LayerParams(replay=0, gamma=0.5), bottom_cap=40)
    g = LayerGraph([LayerSpec("ball", space="perspective/ball")], [8], 2, params)
    layer = g.layers[0]
    g.assign_tasks([Task("ball", {0: Contribution.one(4)})])
    layer.Q[0, 3, 0] = 0.5  # V(3) = 0.5 through action 0
    layer.refresh()
    for k in range(41):  # 41 observations: 40 steps inside state 3 (x < 3.5) with action 1, then the cap
        g.observe_all([_at(3.0 + 0.009 * k)], Contribution.one(1))
    v_next = (1 - 0.36) * 0.5  # s' = x 3.36: weight 0.64 on state 3 (V 0.5), 0.36 on state 4 (V 0)
    assert layer.Q[0, 3, 1] == pytest.approx(layer.p.alpha * 0.5 * v_next, rel=1e-6)
    assert layer.Q[0, 3, 0] == 0.5


def test_a_layer_that_keeps_its_goals_learns_values_but_is_not_redistributed():
    """``Layer.keep_goals`` (the reused lower layers of ch5-shoot, ``[experience] keep_goals``): the walk that
    adds and moves modules on a free layer (4.2.4) changes no goal of a layer that keeps them, while its
    modules' Q still learn from the same stream; the flag survives save / restore."""
    specs = [LayerSpec("ball", space="perspective/ball"), LayerSpec("goal", space="perspective/goal"),
             LayerSpec("ball x goal", (0, 1), "multiplicative")]
    params = HierarchyParams(bottom=LayerParams(replay=0, min_visits=2, add_min_visits=2),
                             higher=LayerParams(replay=0, min_visits=1), pattern_floor=0.3, stack=False)

    def walk(g: LayerGraph, n: int) -> None:
        r, x = np.random.default_rng(5), [3.0, 4.0]
        for _ in range(n):
            a = int(r.integers(2))
            x[0] = float(np.clip(x[0] + (0.4 if a else -0.4) + r.normal(0, 0.1), 0, 7))
            x[1] = float(np.clip(x[1] + (0.3 if a else -0.3), 0, 7))
            g.observe_all([_at(x[0]), _at(x[1])], Contribution.one(a))

    tasks = [Task("ball", {0: Contribution.one(7)}), Task("goal", {1: Contribution.one(0)})]
    free = LayerGraph(specs, [8, 8], 2, params)
    free.assign_tasks(tasks)
    kept = LayerGraph(specs, [8, 8], 2, params)
    kept.assign_tasks(tasks)
    kept.layers[0].keep_goals = True
    before = (kept.layers[0].goal_keys.copy(), kept.layers[0].ids.copy(), kept.layers[0].Q.copy())
    walk(free, 600)
    walk(kept, 600)
    assert free.layers[0].n_modules > len(before[1])  # the walk distributes a free layer
    np.testing.assert_array_equal(kept.layers[0].goal_keys, before[0])
    np.testing.assert_array_equal(kept.layers[0].ids, before[1])
    assert not np.array_equal(kept.layers[0].Q, before[2])  # its values learned
    assert kept.layers[1].n_modules > 1  # the other layers still distribute
    back = LayerGraph(specs, [8, 8], 2, params)
    back.restore(kept.save())
    assert back.layers[0].keep_goals and not back.layers[1].keep_goals


def test_ch5_shoot_reuses_the_navigation_layers_with_their_goals_kept_unless_told_otherwise():
    from lab.experiments import ch5, ch5_shoot

    for value, want in (("true", True), ("false", False)):
        sc = load_scenario("ch5-shoot", [f"experience.keep_goals={value}"])
        tasks = ch5.tasks_of(sc)
        nav = ch5.make_agent(ch5_shoot.navigation_scenario(sc), np.random.default_rng(0), drive="hierarchy",
                             shadow=False).hierarchy
        h = ch5_shoot.reuse_lower_layers(sc, nav, tasks[0])
        assert [h.graph.layers[b].keep_goals for b in h.graph.bottoms] == [want, want]
        assert not any(h.graph.layers[k].keep_goals for k in range(len(h.graph.layers)) if k not in h.graph.bottoms)
