"""Continuous Q-learning (4.2.2): eqs. 4.1-4.4 on a hand-computed case, and contribution vectors."""

from __future__ import annotations

import numpy as np
import pytest

from lab.learn import cq
from lab.learn.cq import Batch, Contribution, multilinear
from lab.learn.spaces import CompositeSpace, ImageSpace, activation_pattern
from lab.sense.features import Centroid

# two representative states x two representative actions, one module
Q0 = np.array([[[1.0, 2.0], [3.0, 0.5]]])
S = Contribution(np.array([0, 1]), np.array([0.25, 0.75]))
A = Contribution(np.array([0, 1]), np.array([0.6, 0.4]))


def test_eq_4_1_q_at_any_state_and_action():
    # 0.25 (0.6 * 1 + 0.4 * 2) + 0.75 (0.6 * 3 + 0.4 * 0.5) = 0.35 + 1.5
    assert cq.q_value(Q0, S, A)[0] == pytest.approx(1.85)


def test_eq_4_2_optimal_action_contribution():
    # argmax of state 0 is action 1, of state 1 action 0: a* = 0.25 e(1) + 0.75 e(0)
    np.testing.assert_allclose(cq.optimal_action(Q0, S)[0], [0.75, 0.25])


def test_eq_4_3_max_q_uses_the_optimal_action_contribution():
    # 0.25 (0.75 * 1 + 0.25 * 2) + 0.75 (0.75 * 3 + 0.25 * 0.5) = 0.3125 + 1.78125
    assert cq.max_q(Q0, S)[0] == pytest.approx(2.09375)
    # at a representative state it is that state's best Q
    assert cq.max_q(Q0, Contribution.one(1))[0] == pytest.approx(3.0)


def test_eq_4_4_update():
    Q = Q0.copy()
    s_next = Contribution.one(0)  # V(s') = max_j Q_0j = 2
    delta = cq.update(Q, S, A, 0.5, s_next, alpha=0.1, gamma=0.9)
    assert delta[0] == pytest.approx(0.5 + 0.9 * 2.0 - 1.85)  # 0.45
    step = 0.1 * 0.45 * np.outer([0.25, 0.75], [0.6, 0.4])
    np.testing.assert_allclose(Q[0], Q0[0] + step)
    np.testing.assert_allclose(Q[0], [[1.00675, 2.0045], [3.02025, 0.5135]])


def test_update_is_vectorised_over_modules_with_their_own_rewards():
    Q = np.stack([Q0[0], 2 * Q0[0]])
    one = Q0.copy()
    cq.update(one, S, A, 1.0, Contribution.one(1), 0.2, 0.8)
    both = Q.copy()
    cq.update(both, S, A, np.array([1.0, 0.0]), Contribution.one(1), 0.2, 0.8)
    np.testing.assert_allclose(both[0], one[0])
    two = 2 * Q0.copy()
    cq.update(two, S, A, 0.0, Contribution.one(1), 0.2, 0.8)
    np.testing.assert_allclose(both[1], two[0])


def test_terminal_part_of_the_next_situation_is_not_bootstrapped():
    Q = Q0.copy()
    delta = cq.update(Q, S, A, 1.0, Contribution.one(0), 0.1, 0.9, terminal=1.0)
    assert delta[0] == pytest.approx(1.0 - 1.85)


def test_the_target_can_be_clipped_to_the_range_of_the_values():
    Q = Q0.copy()
    delta = cq.update(Q, S, A, 0.5, Contribution.one(0), 0.1, 0.9, bounds=(0.0, 1.0))
    assert delta[0] == pytest.approx(1.0 - 1.85)


def test_batch_update_of_one_transition_is_eq_4_4():
    Q = Q0[0].copy()
    seq = Q0.copy()
    cq.update(seq, S, A, 0.5, Contribution.one(0), 0.1, 0.9)
    b = Batch.make(S.idx[None], S.w[None], A.idx[None], A.w[None], np.array([[0]]), np.array([[1.0]]), 2, 2)
    cq.batch_update(Q, b, np.array([0.5]), 0.1, 0.9)
    np.testing.assert_allclose(Q, seq[0])


@pytest.mark.parametrize("point", [(0.0, 0.0), (0.3, 0.77), (1.0, 0.5), (0.999, 0.001), (0.5, 0.25)])
def test_contribution_vectors_sum_to_one_and_touch_the_enclosing_cell(point):
    c = multilinear(point, (9, 9))
    assert c.w.sum() == pytest.approx(1.0)
    assert (c.w > 0).all() and len(set(c.idx.tolist())) == c.idx.size <= 4
    iy, ix = np.divmod(c.idx, 9)
    assert np.ptp(iy) <= 1 and np.ptp(ix) <= 1
    # the weighted mean of the corners is the point (multilinear interpolation)
    np.testing.assert_allclose([c.w @ (iy / 8), c.w @ (ix / 8)], point, atol=1e-12)


def test_a_grid_point_is_reproduced_exactly():
    c = multilinear((0.25, 0.75), (9, 9))  # y = 2/8, x = 6/8
    assert c.idx.tolist() == [2 * 9 + 6] and c.w.tolist() == [1.0]
    space = ImageSpace("omni", "goal")
    assert space.contribution(Centroid(True, 0.75, 0.25, 0)).idx.tolist() == [24]
    np.testing.assert_allclose(space.xy(24), [0.75, 0.25])


def test_bottom_space_of_two_cameras_has_162_states():
    sp = CompositeSpace([ImageSpace("perspective", "goal"), ImageSpace("omni", "goal")])
    assert sp.n == 162
    both = {"perspective/goal": Centroid(True, 0.5, 0.5, 0), "omni/goal": Centroid(True, 0.5, 0.0, 0)}
    c = sp.contribution(both)  # "first": the perspective view takes the situation
    assert c.idx.tolist() == [40] and c.w.sum() == pytest.approx(1.0)
    lost = {"perspective/goal": Centroid(False, np.nan, np.nan, -1), "omni/goal": Centroid(True, 0.5, 0.0, 0)}
    assert sp.contribution(lost).idx.tolist() == [81 + 4]
    shared = CompositeSpace(sp.parts, mode="share").contribution(both)
    assert sorted(shared.idx.tolist()) == [40, 85] and shared.w.tolist() == [0.5, 0.5]
    assert sp.contribution({"omni/goal": Centroid(False, np.nan, np.nan, 1)}) is None
    with_lost = ImageSpace("omni", "goal", lost_states=True)
    assert with_lost.n == 83 and with_lost.contribution(Centroid(False, np.nan, np.nan, 1)).idx.tolist() == [82]


def test_higher_layer_state_is_the_normalised_activation_pattern():
    p = activation_pattern(np.array([0.0, 0.5, 0.02, 1.5]), floor=0.05)
    assert p.idx.tolist() == [1, 3] and p.w.tolist() == [0.25, 0.75]
    p = activation_pattern(np.array([0.6, 0.2, 0.9, 0.5]), floor=0.6)  # relative to the strongest (0.9)
    assert p.idx.tolist() == [0, 2] and p.w.tolist() == pytest.approx([0.4, 0.6])
    assert activation_pattern(np.zeros(3)) is None
    assert activation_pattern(np.array([0.0, 3e-13, 1e-14])) is None  # all but nil: no lower module is active
