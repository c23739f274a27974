"""Chapter 3: Q-learning (eq. 3.1), action selection, knowledge transfer (eqs. 3.3-3.4), the uniform grid."""

from __future__ import annotations

import numpy as np
import pytest

from lab.learn.qlearning import (
    UniformGrid,
    greedy,
    learning_rate,
    q_update,
    select_action,
    transfer_counts,
    transfer_matrix,
    transfer_q,
)


def test_eq_3_1_by_hand():
    Q = np.array([[0.0, 0.0], [0.5, -0.2]])
    # Q(0,1) <- (1 - 0.5) * 0 + 0.5 * (-0.1 + 0.9 * max(0.5, -0.2)) = 0.175
    assert q_update(Q, 0, 1, -0.1, 1, alpha=0.5, gamma=0.9) == pytest.approx(0.175)
    assert Q[0, 1] == pytest.approx(0.175) and Q[0, 0] == 0.0 and Q[1].tolist() == [0.5, -0.2]
    # a terminal transition (the goal) has no future: 0.5 * 0.175 + 0.5 * 1 = 0.5875
    assert q_update(Q, 0, 1, 1.0, 1, alpha=0.5, gamma=0.9, terminal=True) == pytest.approx(0.5875)
    # the max runs over the allowed actions only: max(-0.2) -> 0.5 * (-0.1 - 0.18) = -0.14
    Q2 = np.array([[0.0, 0.0], [0.5, -0.2]])
    assert q_update(Q2, 0, 0, -0.1, 1, 0.5, 0.9, allowed=np.array([False, True])) == pytest.approx(-0.14)


def test_greedy_and_epsilon_greedy_selection():
    rng = np.random.default_rng(0)
    q = np.array([0.1, 0.3, 0.3, -1.0])
    picks = {greedy(q, rng) for _ in range(50)}
    assert picks == {1, 2}  # ties broken at random between the best
    assert greedy(q, rng, allowed=np.array([True, False, False, True])) == 0
    # rate of optimal action 1: always greedy; 0: uniform over the allowed actions
    assert all(select_action(q, 0.0, rng)[0] in (1, 2) for _ in range(20))
    allowed = np.array([True, True, False, True])
    random_picks = [select_action(q, 1.0, rng, allowed) for _ in range(400)]
    assert {a for a, _ in random_picks} == {0, 1, 3} and not any(g for _, g in random_picks)
    counts = np.bincount([a for a, _ in random_picks], minlength=4)
    assert counts[2] == 0 and counts.min(initial=400, where=allowed) > 90
    # 10 % exploration: about one decision in ten is random
    n_random = sum(not select_action(q, 0.1, rng)[1] for _ in range(2000))
    assert 150 < n_random < 250


def test_transfer_eqs_3_3_and_3_4_by_hand():
    # representatives: old state of each, new state of each
    old = np.array([0, 0, 0, 1, 1, 1, 1])
    new = np.array([0, 1, 1, 1, 2, 2, 2])
    T = transfer_matrix(old, new, 2, 3)
    assert T.tolist() == [[1, 2, 0], [0, 1, 3]]
    Q_old = np.array([[1.0, -1.0], [0.0, 2.0]])
    Q_new = transfer_q(Q_old, T)
    # w_ji = t(j, i) / sum_l t(l, i): new 0 <- old 0; new 1 <- (2 old 0 + 1 old 1) / 3 -- the counts weigh,
    # not just which old states meet there (that would give (0.5, 0.5)); new 2 <- old 1
    np.testing.assert_allclose(Q_new, [[1.0, -1.0], [2 / 3, 0.0], [0.0, 2.0]], atol=1e-12)
    # a split of one old state into two keeps both halves' values: knowledge is re-used, never reset
    assert transfer_q(Q_old, transfer_matrix([0, 0, 1], [0, 1, 2], 2, 3)).tolist() == [[1, -1], [1, -1], [0, 2]]


def test_learning_rate_schedule_by_hand():
    # max(alpha_min, alpha / (1 + n / n0)) with alpha 0.1, n0 100, floor 0.02
    assert learning_rate(0.1, 0, 100.0, 0.02) == pytest.approx(0.1)
    assert learning_rate(0.1, 100, 100.0, 0.02) == pytest.approx(0.05)  # halved at n = n0
    assert learning_rate(0.1, 300, 100.0, 0.02) == pytest.approx(0.025)
    assert learning_rate(0.1, 1000, 100.0, 0.02) == pytest.approx(0.02)  # 0.1 / 11 < the floor
    assert learning_rate(0.1, np.array([0.0, 50.0]), 100.0, 0.0).tolist() == pytest.approx([0.1, 0.1 / 1.5])


def test_update_counts_are_carried_over_like_q_by_hand():
    # old state 0 (3 representatives) splits into new 0 and 1; new 1 also holds one of old 1's
    T = transfer_matrix([0, 0, 0, 1, 1, 1, 1], [0, 1, 1, 1, 2, 2, 2], 2, 3)
    N_old = np.array([[40.0, 0.0], [10.0, 6.0]])
    # new 0 <- old 0; new 1 <- (2 old 0 + 1 old 1) / 3 = (30, 2); new 2 <- old 1
    np.testing.assert_allclose(transfer_counts(N_old, T), [[40.0, 0.0], [30.0, 2.0], [10.0, 6.0]], atol=1e-12)
    # a new state no representative reaches starts at zero
    assert transfer_counts(N_old, transfer_matrix([0, 1], [0, 1], 2, 3))[2].tolist() == [0.0, 0.0]


def test_uniform_grid_cells_by_hand():
    g = UniformGrid(np.array([0.0, -1.0]), np.array([1.0, 1.0]), bins=2)
    assert g.n_states == 16  # (2 + 2) ** 2
    assert g.cell(np.array([-0.1, -3.0])).tolist() == [0, 0]  # below both ranges (a lost object's constant)
    assert g.cell(np.array([0.2, -0.5])).tolist() == [1, 1]
    assert g.cell(np.array([0.6, 0.5])).tolist() == [2, 2]
    assert g.cell(np.array([1.0, 3.0])).tolist() == [3, 3]
    assert g.classify(np.array([0.6, -0.5])) == 2 * 4 + 1
    S = np.array([[0.6, -0.5], [-0.1, 3.0]])
    assert g.classify_many(S).tolist() == [9, 3]
