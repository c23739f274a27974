"""Chapter 3 learner as an Agent: eq. 3.2, commands, snapshot, save/restore, determinism, Q carried over."""

from __future__ import annotations

import numpy as np
import pytest

from lab.agent import Agent, SetExploration, SetTarget, run_trial
from lab.config import load_scenario
from lab.errors import UserError
from lab.experiments import ch3
from lab.learn.ch3 import Ch3LearnerSnapshot, goal_directed_primitive
from lab.learn.snapshots import Ch3Snapshot, Projection
from lab.sim import Simulation


def test_eq_3_2_goal_directed_primitive_by_hand():
    # s = 0, s_d = (1, 0): desired gradient (1, 0) per second. Primitive 0 predicts (0.8, 0.5), primitive 1
    # (0.5, 0): squared distances 0.04 + 0.25 = 0.29 and 0.25 -> primitive 1
    A = np.zeros((2, 2, 2))
    b = np.array([[0.8, 0.5], [0.5, 0.0]])
    s, s_d = np.zeros(2), np.array([1.0, 0.0])
    assert goal_directed_primitive(s, s_d, A, b, np.ones(2)) == 1
    # weighting the second feature down: 0.04 + 0.0025 < 0.25 -> primitive 0
    assert goal_directed_primitive(s, s_d, A, b, np.array([1.0, 0.1])) == 0
    # the desired gradient over half a second is (2, 0): 1.44 + 0.25 < 2.25 -> primitive 0
    assert goal_directed_primitive(s, s_d, A, b, np.ones(2), time_s=0.5) == 0
    # the local models' slopes count: A s + b at s = (1, 0) with A_1 = -0.5 I gives primitive 1 (0, 0)
    A[1] = -0.5 * np.eye(2)
    assert goal_directed_primitive(np.array([1.0, 0.0]), np.array([2.0, 0.0]), A, b, np.ones(2)) == 0
    # a primitive without a local model is never chosen
    assert goal_directed_primitive(s, s_d, A, b, np.ones(2), allowed=np.array([True, False])) == 0


@pytest.fixture(scope="module")
def scenario():
    return load_scenario("ch3-shoot", ["task.time_limit=3.0"])


def _trials(sim, agent, n):
    return [run_trial(sim, agent, t)[0].outcome.result for t in range(n)]


def test_learner_is_an_agent_and_handles_exploration(scenario):
    agent = ch3.make_agent(scenario, np.random.default_rng(0))
    assert isinstance(agent, Agent)
    assert agent.epsilon == pytest.approx(1 - scenario.learner.optimal_rate)
    assert agent.handle(SetExploration(0.3)) is True and agent.epsilon == 0.3
    for bad in (-0.1, 1.5, float("nan")):
        with pytest.raises(UserError, match="epsilon"):
            agent.handle(SetExploration(bad))
    assert agent.epsilon == 0.3  # nothing changed by the bad values
    assert agent.handle(SetTarget({})) is False


def test_snapshot_is_a_ch3_snapshot_with_consistent_shapes(scenario):
    sim = Simulation(scenario, 1)
    agent = ch3.make_agent(scenario, np.random.default_rng(1))
    _trials(sim, agent, 4)
    snap = agent.snapshot()
    assert isinstance(snap, Ch3Snapshot) and isinstance(snap, Ch3LearnerSnapshot)
    n_states = len(snap.states)
    assert n_states == agent.n_states and snap.q.shape == (n_states, len(snap.action_names))
    assert snap.action_names[-1] == "G" and len(snap.feature_names) == 5
    assert snap.states.shape[1] == 7 and sum(snap.n_data) == len(agent.space.m) > 0
    assert len(snap.segments) == sum(len(s) for s in agent.space.segments)
    for seg in snap.segments:
        assert seg.A.shape == (5, 5) and seg.b.shape == (5,) and seg.representatives.shape[1] == 5
    assert isinstance(snap.projection, Projection)
    assert snap.projection.state.shape == snap.projection.action.shape == (40, 40)
    assert snap.projection.state.max() < n_states
    snap.q[:] = 123.0  # a copy: the learner is unaffected
    assert not np.any(agent.Q == 123.0)


def test_save_and_restore_round_trip(scenario):
    sim = Simulation(scenario, 2)
    agent = ch3.make_agent(scenario, np.random.default_rng(2))
    _trials(sim, agent, 3)
    saved = agent.save()
    # one trial: the percepts it produced and the learner's commands
    steps, torques = [sim.reset()], []
    agent.begin_trial(steps[0])
    while not steps[-1].outcome.done:
        torques.append(agent.act(steps[-1]).copy())
        steps.append(sim.step(torques[-1]))
    agent.end_trial(steps[-1])
    after = (agent.Q.copy(), agent.n_states, agent.space.s.copy(), agent.epsilon, agent.N.copy())

    def replay(a):
        a.begin_trial(steps[0])
        out = [a.act(s).copy() for s in steps[:-1]]
        a.end_trial(steps[-1])
        return out, (a.Q.copy(), a.n_states, a.space.s.copy(), a.epsilon, a.N.copy())

    agent.restore(saved)
    fresh = ch3.make_agent(scenario, np.random.default_rng(99))
    fresh.restore(saved)
    for a in (agent, fresh):
        out, state = replay(a)
        assert np.array_equal(np.array(out), np.array(torques))
        assert np.array_equal(state[0], after[0]) and state[1] == after[1] and np.array_equal(state[2], after[2])
        assert np.array_equal(state[4], after[4])  # the update counts of the learning-rate schedule


def test_same_seed_same_trajectory_and_learning(scenario):
    def run(seed):
        sim = Simulation(scenario, seed)
        agent = ch3.make_agent(scenario, np.random.default_rng(seed))
        torques = []
        for t in range(3):
            run_trial(sim, agent, t, on_step=lambda st, tr: torques.append(st.snapshot.torques))
        return np.array(torques), agent.Q.copy(), agent.space.s.copy()

    a, b, c = run(5), run(5), run(6)
    assert np.array_equal(a[0], b[0]) and np.array_equal(a[1], b[1]) and np.array_equal(a[2], b[2])
    assert len(a[0]) != len(c[0]) or not np.array_equal(a[0], c[0])


def _hand_transfer(old, new, reps, Q_old, parent):
    """T (3.11) and Q by eqs. 3.3-3.4 with loops: t(j, i) = how many stored representatives s_k the old state
    space puts in state j and the new one in state i (each classified one at a time); Q(new_i, a) =
    sum_j t(j, i) Q(old_j, a) / sum_l t(l, i), and a new state no representative reaches takes the values
    of old state parent(i)."""
    T = np.zeros((old.n_states, new.n_states))
    for s_k in reps:
        T[old.classify(s_k), new.classify(s_k)] += 1
    Q = np.zeros((new.n_states, Q_old.shape[1]))
    for i in range(new.n_states):
        total = sum(T[j, i] for j in range(old.n_states))
        if total:
            Q[i] = sum(T[j, i] * Q_old[j] for j in range(old.n_states)) / total
        else:
            Q[i] = Q_old[parent(i)]
    return T, Q


def _hand_parent(old, new, segments_before, split_events):
    """The old product state a new one comes from: each primitive's segment, a segment made by this trial's
    splits (numbered on from the segments there were, in the order made) replaced by the one it was split
    from, a primitive that had no data by -1; found by its row in the old states."""
    made = {p: {} for p in range(len(segments_before))}
    for e in split_events:
        made[e.primitive][segments_before[e.primitive] + len(made[e.primitive])] = e.region
    rows = {tuple(r): j for j, r in enumerate(old.states.tolist())}

    def parent(i):
        combo = []
        for p, c in enumerate(new.states[i].tolist()):
            while c >= segments_before[p] > 0:
                c = made[p][c]
            combo.append(c if segments_before[p] else -1)
        return rows[tuple(combo)]

    return parent


@pytest.mark.parametrize("composite", ["occupied", "product"])
def test_re_segmentation_carries_q_over_by_eqs_3_3_and_3_4(scenario, composite):
    # settings that re-segment often in 3 s trials (the residual rule splits sooner than 2-means here)
    sc = scenario.replace("learner", fit_threshold=0.3, min_data=4, max_segments=3, composite=composite,
                          split="residual")
    sim = Simulation(sc, 3)
    agent = ch3.make_agent(sc, np.random.default_rng(3))
    before = {}
    resegment = agent.space.resegment

    def spy():  # the moment of the re-segmentation: Q and the state space still the old ones
        before.update(Q=agent.Q.copy(), classifier=agent.classifier,
                      segments=[len(s) for s in agent.space.segments])
        return resegment()

    agent.space.resegment = spy
    changed, unreached = 0, 0
    for t in range(40):
        n_splits = sum(agent.n_splits.values())
        run_trial(sim, agent, t)
        new_splits = sum(agent.n_splits.values()) - n_splits
        events = agent.splits[len(agent.splits) - new_splits:] if new_splits else []
        old, new = before["classifier"], agent.classifier
        parent = _hand_parent(old, new, before["segments"], events) if composite == "product" else None
        T, Q = _hand_transfer(old, new, agent.space.s, before["Q"], parent)
        assert agent.Q.shape == (new.n_states, 8)
        np.testing.assert_allclose(agent.Q, Q, rtol=1e-12, atol=1e-12)
        reached = T.sum(axis=0) > 0
        unreached += int((~reached).sum())
        if events and old.n_states > 1:
            changed += 1
            assert np.array_equal(events[-1].transfer, T)  # the matrix the learner used, entry by entry
            # each reached state's values are weighted means of old ones: re-used, never reset
            assert np.all(agent.Q[reached] <= before["Q"].max(axis=0) + 1e-9)
            assert np.all(agent.Q[reached] >= before["Q"].min(axis=0) - 1e-9)
        if changed >= 3:
            break
    assert changed >= 3
    # only the direct product has states no stored datum lies in
    assert (unreached > 0) == (composite == "product"), unreached
