"""Chapter 5's learners: the policy-following rate (5.5.2), the monolithic learner on the product space
(5.5.1), the initial controller, and the agent (handover rule, determinism, save / restore)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from lab.config import load_scenario
from lab.learn.ch5 import (
    Ch5Config,
    Ch5Task,
    Following,
    InitialConfig,
    MonolithicLearner,
    following_rates,
    initial_action,
    steps_to,
)
from lab.learn.cq import Contribution
from lab.learn.spaces import ImageSpace
from lab.sense.features import Centroid
from lab.world.actions import torque_grid


def test_following_rate_on_a_hand_made_sequence():
    """The share of the last `window` steps that followed the learned policy; steps before the first count
    as the initial controller's."""
    seq = [0, 0, 1, 1, 1, 0, 1, 1, 1, 1]
    r = following_rates(seq, window=4)
    np.testing.assert_allclose(r, [0, 0, 0.25, 0.5, 0.75, 0.75, 0.75, 0.75, 0.75, 1.0])
    assert steps_to(r, 0.75) == 5 and steps_to(r, 1.0) == 10 and steps_to(r, 0.9) == 10
    assert steps_to(following_rates([0, 1, 0, 1], 4), 0.9) is None
    f = Following(4)
    assert [f.add(bool(x)) for x in seq] == pytest.approx(r.tolist())


def test_the_initial_controller_turns_to_the_object_then_drives_forward():
    tg = torque_grid(3)
    cfg = InitialConfig(centred=0.12, too_close=0.1)
    np.testing.assert_array_equal(initial_action(Centroid(True, 0.9, 0.5, 0), cfg, tg), [1, -1])  # turn right
    np.testing.assert_array_equal(initial_action(Centroid(True, 0.2, 0.5, 0), cfg, tg), [-1, 1])
    np.testing.assert_array_equal(initial_action(Centroid(True, 0.55, 0.5, 0), cfg, tg), [1, 1])  # centred
    np.testing.assert_array_equal(initial_action(Centroid(False, math.nan, math.nan, -1), cfg, tg), [-1, 1])
    np.testing.assert_array_equal(initial_action(Centroid(True, 0.5, 0.5, 0), cfg, tg, target_y=0.3), [-1, -1])
    np.testing.assert_array_equal(initial_action(Centroid(True, 0.5, 0.35, 0), cfg, tg, target_y=0.3), [1, 1])


SPACES = [ImageSpace("perspective", "ball", lost_states=True), ImageSpace("perspective", "goal", lost_states=True)]


def seen(x: float, y: float) -> Centroid:
    return Centroid(True, x, y, 0)


def test_the_monolithic_learner_lives_on_the_product_of_the_bottom_spaces():
    ball_t = Ch5Task("ball", {"perspective/ball": seen(0.5, 0.875)})
    shoot = Ch5Task("shoot", {"perspective/ball": seen(0.5, 0.875), "perspective/goal": seen(0.5, 0.25)})
    mono = MonolithicLearner(Ch5Config(), SPACES, [ball_t, shoot])
    L = mono.layer
    assert (L.n_states, L.n_actions, L.n_modules) == (83 * 83, 9, 2)
    # the situation is the outer product of the two image spaces' contribution vectors
    obs = {"perspective/ball": seen(0.5625, 0.875), "perspective/goal": Centroid(False, math.nan, math.nan, 1)}
    s = mono.situation(obs)
    b = SPACES[0].contribution(obs["perspective/ball"])
    assert s.w.sum() == pytest.approx(1.0)
    np.testing.assert_array_equal(np.sort(s.idx), np.sort(b.idx * 83 + 82))  # goal lost into the right: 82
    # "reach the ball" has the marginal goal: the ball's target cell whatever the goal does (83 states);
    # shooting, the one state of both targets
    ball_cell, goal_cell = 7 * 9 + 4, 2 * 9 + 4
    mb, ms = (L.module_index(mono.task_module[n]) for n in ("ball", "shoot"))
    hit = L.at_goal(np.arange(L.n_states))
    assert hit[mb].sum() == 83 and (np.flatnonzero(hit[mb]) // 83 == ball_cell).all()
    assert np.flatnonzero(hit[ms]).tolist() == [ball_cell * 83 + goal_cell]


def test_the_monolithic_learner_learns_to_reach_on_the_product_space():
    """A ball moving down the image column 4 with the forward action, the goal lost: the reach-the-ball
    module's value rises along the way, only on the product states that were experienced."""
    mono = MonolithicLearner(Ch5Config(alpha=0.5, gamma=0.9), SPACES,
                             [Ch5Task("ball", {"perspective/ball": seen(0.5, 0.875)})])
    fwd = Contribution.one(8)  # (1, 1) on the 3 x 3 torque grid
    lost = Centroid(False, math.nan, math.nan, -1)
    for _ in range(30):
        mono.begin()
        for row in range(1, 8):
            mono.observe({"perspective/ball": seen(0.5, row / 8), "perspective/goal": lost}, fwd)
    m = mono.layer.module_index(mono.task_module["ball"])
    v = [mono.layer.V[m, (r * 9 + 4) * 83 + 81] for r in range(1, 7)]
    assert all(a < b for a, b in zip(v, v[1:], strict=False)) and v[0] > 0.3
    assert mono.layer.V[m, (1 * 9 + 4) * 83 + 82] == 0.0  # the same ball cell, the goal lost right: never seen
    mono.observe({"perspective/ball": seen(0.5, 3 / 8), "perspective/goal": lost}, None, learn=False)
    action, able = mono.decide("ball")
    assert able and int(np.argmax(action)) == 8
    mono.observe({"perspective/ball": seen(0.5, 3 / 8), "perspective/goal": Centroid(False, math.nan, math.nan, 1)},
                 None, learn=False)
    assert mono.decide("ball")[1] is False  # a product state it has not experienced: it cannot handle it


def test_the_agent_hands_over_by_the_rule_and_is_deterministic():
    from lab.experiments import ch5
    from lab.sim import Simulation, seeded

    sc = load_scenario("ch5-navigate", ["learner.gamma=0.9", "learner.alpha=0.5"])
    tasks = ch5.tasks_of(sc)

    def initial(agent) -> tuple:
        """What the initial controller would do at the agent's current percept and task."""
        key = f"{agent.initial_cfg.camera}/{agent.object_of(agent.task)}"
        t = agent.task.targets.get(key)
        return tuple(initial_action(agent.obs.get(key, Centroid(False, 0, 0, 0)), agent.initial_cfg, agent.torques,
                                    t.y if t is not None and t.seen else None))

    def run(n: int, drive: str):
        sim = Simulation(sc)
        (rng,) = seeded(sim.seed + 1, 1)
        agent = ch5.make_agent(sc, rng, drive=drive, shadow=True, tasks=tasks)
        step = sim.reset()
        agent.begin_trial(step)
        out = []
        for _ in range(n):
            step = sim.step(agent.act(step))
            out.append((tuple(agent.last_torques), agent.learned_now["hierarchy"], agent.learned_now["monolithic"],
                        initial(agent)))
        return agent, out, sim

    a1, o1, _ = run(400, "hierarchy")
    a2, o2, _ = run(400, "hierarchy")
    assert o1 == o2  # the same seed, the same run
    state = a1.save()
    a3, _, _ = run(1, "hierarchy")
    a3.restore(state)
    for x, y in zip(a1.hierarchy.graph.layers, a3.hierarchy.graph.layers, strict=True):
        np.testing.assert_array_equal(x.Q, y.Q)
    # the rule: where the driver (the hierarchy) cannot handle the situation the initial controller drives,
    # where it can, its own action does (seed 0: 9 of the 400 steps, 2 of them between the grid's torques)
    tg = {tuple(t) for t in torque_grid(3)}
    assert all(t == init and t in tg for t, h, _, init in o1 if not h)
    assert any(h for _, h, _, _ in o1) and any(t != init for t, h, _, init in o1 if h)


def test_a_monolithic_module_that_makes_no_progress_is_unable_until_the_situation_changes():
    """The stall rule, as for the layers' bottom modules: g has not risen for stall_steps steps of its control."""
    mono = MonolithicLearner(Ch5Config(alpha=0.5, gamma=0.9, stall_steps=3), SPACES,
                             [Ch5Task("ball", {"perspective/ball": seen(0.5, 0.875)})])
    fwd = Contribution.one(8)
    lost = Centroid(False, math.nan, math.nan, -1)
    for _ in range(30):
        mono.begin()
        for row in range(1, 8):
            mono.observe({"perspective/ball": seen(0.5, row / 8), "perspective/goal": lost}, fwd)
    here = {"perspective/ball": seen(0.5, 3 / 8), "perspective/goal": lost}
    mono.observe(here, None, learn=False)
    got = [mono.decide("ball")[1] for _ in range(5)]
    assert got == [True, True, True, False, False]  # stuck at one situation: unable after 3 steps
    mono.observe({"perspective/ball": seen(0.5, 4 / 8), "perspective/goal": lost}, None, learn=False)
    assert mono.decide("ball")[1] is True  # the situation changed: able again


def test_targets_in_one_or_two_spaces_and_bad_ones():
    from lab.agent import ClearTarget, SetTarget
    from lab.errors import UserError
    from lab.experiments import ch5
    from lab.sim import Simulation, seeded

    sc = load_scenario("ch5-navigate")
    sim = Simulation(sc)
    (rng,) = seeded(1, 1)
    agent = ch5.make_agent(sc, rng, shadow=True)
    step = sim.reset()
    agent.begin_trial(step)
    for _ in range(50):
        step = sim.step(agent.act(step))
    with pytest.raises(UserError,
                       match=r"unknown image space 'omni/ball'; allowed: perspective/ball, perspective/goal"):
        agent.handle(SetTarget({"omni/ball": (0.5, 0.5)}))
    with pytest.raises(UserError, match=r"x and y must be in \[0, 1\]"):
        agent.handle(SetTarget({"perspective/ball": (1.5, 0.5)}))
    assert agent.task.name in ("ball", "goal")  # nothing changed
    assert agent.handle(SetTarget({"perspective/ball": (0.5, 0.85), "perspective/goal": (0.5, 0.25)}))
    assert agent.task.name == "target" and set(agent.task.targets) == {"perspective/ball", "perspective/goal"}
    g = agent.hierarchy.graph
    up = g.layers[2]
    m = up.module_index(g.task_ids[("target", 2)])
    assert up.goal_part[m] == -1 and up.fixed[m]  # a target in both spaces: one state of ball x goal
    mono = agent.learners["monolithic"]
    assert "target" in mono.task_module and mono.layer.n_modules == 3
    step = sim.step(agent.act(step))
    assert agent.hierarchy.strategy.path(g) == [2]  # the second procedure of 5.4 starts at ball x goal
    assert agent.handle(ClearTarget()) and agent.task.name in ("ball", "goal")


def test_a_learner_file_holds_the_whole_graph_and_the_run_continues_identically(tmp_path):
    """lab/learnerfile.py: the agent with both learners is written and read back; the restored agent's layers
    equal the saved ones and it acts as the original does on the same stream."""
    from lab.experiments import ch5
    from lab.learnerfile import load_learner, save_learner
    from lab.sim import Simulation, seeded

    sc = load_scenario("ch5-navigate")
    tasks = ch5.tasks_of(sc)
    sim = Simulation(sc)
    (rng,) = seeded(1, 1)
    a = ch5.make_agent(sc, rng, shadow=True, tasks=tasks)
    step = sim.reset()
    a.begin_trial(step)
    for _ in range(300):
        step = sim.step(a.act(step))
    save_learner(tmp_path / "learner.npz", a, sc, 0, {"steps": 300, "trials": 0})
    state, manifest = load_learner(tmp_path, expect_kind="ch5", expect_scenario="ch5-navigate")
    assert manifest["steps"] == 300
    (rng2,) = seeded(99, 1)
    b = ch5.make_agent(sc, rng2, shadow=True, tasks=tasks)
    b.restore(state)
    for x, y in zip(a.hierarchy.graph.layers, b.hierarchy.graph.layers, strict=True):
        np.testing.assert_array_equal(x.Q, y.Q)
        np.testing.assert_array_equal(x.state_keys, y.state_keys)
        assert x.goal_part.tolist() == y.goal_part.tolist()
    np.testing.assert_array_equal(a.learners["monolithic"].layer.Q, b.learners["monolithic"].layer.Q)
    obs = dict(a.obs)
    ta, tb = [], []
    for _ in range(20):  # the same percepts to both: the same decisions
        ta.append(tuple(a.act_on(obs)))
        tb.append(tuple(b.act_on(obs)))
    assert ta == tb
