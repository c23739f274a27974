"""Chapter 3, 3.5-3.9: registration rule, local models, splits (model and reward), NN and composite states."""

from __future__ import annotations

import numpy as np
import pytest

from lab.learn.segmentation import (
    Classifier,
    SegmentationParams,
    SensorSpace,
    best_split,
    blend,
    cluster_split,
    fit_local_model,
    nearest,
    registration_target,
    weighted_sq_dist,
)


def params(**kw) -> SegmentationParams:
    base = dict(weights=np.ones(1), eps=0.05, beta=0.8, fit_threshold=1e-3, reward_threshold=1e-3, min_data=3,
                max_segments=8, count_power=0.0)
    base.update(kw)
    return SegmentationParams(**base)


def test_weighted_norm_by_hand():
    a, b = np.array([[0.0, 0.0]]), np.array([[1.0, 3.0]])
    assert weighted_sq_dist(a, b, np.array([1.0, 1.0]))[0, 0] == pytest.approx(10.0)
    assert weighted_sq_dist(a, b, np.array([2.0, 0.1]))[0, 0] == pytest.approx(4.0 + 0.09)


def test_registration_rule_updates_a_similar_datum_of_the_same_primitive():
    # 3.5: |s_i - s_j| < eps and m_i = m_j -> s_dot_i = (1 - beta) s_dot_j + beta s_dot_i, else register
    assert blend(np.array([1.0, 2.0]), np.array([3.0, 0.0]), 0.8) == pytest.approx([1.4, 1.6])
    S = np.array([[0.0, 0.0], [1.0, 0.0]])
    m = np.array([0, 1])
    w = np.array([1.0, 1.0])
    assert registration_target(S, m, np.array([0.05, 0.05]), 0, 0.1, w) == 0  # |d| = 0.0707 < 0.1
    assert registration_target(S, m, np.array([0.05, 0.05]), 1, 0.1, w) == -1  # other primitive's datum
    assert registration_target(S, m, np.array([0.08, 0.08]), 0, 0.1, w) == -1  # |d| = 0.113 >= 0.1
    # the weights of the norm decide: feature 2 counts ten times less
    assert registration_target(S, m, np.array([0.05, 0.5]), 0, 0.1, np.array([1.0, 0.1])) == 0


def test_sensor_space_registers_and_updates():
    sp = SensorSpace(2, 1, params(eps=0.1, beta=0.75))
    assert sp.register(0, np.array([0.0]), np.array([1.0]), -0.1) == (0, True)
    assert sp.register(0, np.array([0.05]), np.array([3.0]), 1.0) == (0, False)
    assert sp.sdot[0, 0] == pytest.approx(0.25 * 3.0 + 0.75 * 1.0)  # 1.5
    assert sp.r[0] == pytest.approx(0.25 * 1.0 + 0.75 * -0.1)
    assert sp.s[0, 0] == 0.0 and sp.count[0] == 2  # the representative stays
    assert sp.register(1, np.array([0.05]), np.array([0.0]), 0.0) == (1, True)  # another primitive
    assert sp.n_data.tolist() == [1, 1]


def test_weighted_linear_regression_and_unbiased_residual_variance_by_hand():
    # s = 0..3, y = 0, 1, 2, 4: slope 6.5 / 5 = 1.3, b = 1.75 - 1.3 * 1.5 = -0.2,
    # residuals 0.2, -0.1, -0.4, 0.3 -> RSS 0.30 over n - p = 4 - 2 -> 0.15
    S = np.array([[0.0], [1.0], [2.0], [3.0]])
    model = fit_local_model(S, np.array([0.0, 1.0, 2.0, 4.0]))
    assert model.A[0, 0] == pytest.approx(1.3, abs=1e-6)
    assert model.b[0] == pytest.approx(-0.2, abs=1e-6)
    assert model.residual_variance == pytest.approx(0.15, abs=1e-6)
    assert model.dof == 2
    # data weights: doubling one datum's weight equals counting it twice
    w = fit_local_model(S, np.array([0.0, 1.0, 2.0, 4.0]), c=np.array([1.0, 1.0, 1.0, 2.0]))
    S5, y5 = np.array([[0.0], [1.0], [2.0], [3.0], [3.0]]), np.array([0.0, 1.0, 2.0, 4.0, 4.0])
    assert w.A[0, 0] == pytest.approx(fit_local_model(S5, y5).A[0, 0], abs=1e-6)


def test_local_model_recovers_an_exact_multivariate_linear_map():
    rng = np.random.default_rng(0)
    S = rng.uniform(-1, 1, (30, 3))
    A = np.array([[1.0, -2.0, 0.5], [0.0, 3.0, 1.0], [-1.0, 0.0, 0.0]])
    b = np.array([0.3, -0.1, 2.0])
    model = fit_local_model(S, S @ A.T + b)
    assert np.allclose(model.A, A, atol=1e-4) and np.allclose(model.b, b, atol=1e-4)
    assert model.residual_variance < 1e-8
    assert np.allclose(model.predict(S[:2]), S[:2] @ A.T + b, atol=1e-4)


def kinked_data(n: int = 40, boundary: float = 0.4):
    """A 1D sensor with two linear regimes (Fig. 3.2): no change below the boundary (as in a lost state),
    a gradient growing linearly above it."""
    s = np.linspace(0.0, 1.0, n)[:, None]
    sdot = np.where(s < boundary, 0.0, 2.0 * (s - boundary))
    return s, sdot


def test_best_split_cuts_two_linear_regimes_at_their_boundary():
    s, sdot = kinked_data()
    mask = best_split(s, sdot, np.ones(len(s)), np.ones(1), np.ones(1), min_size=3)
    side = mask if mask[0] else ~mask
    assert np.array_equal(side, s[:, 0] < 0.4)


def test_cluster_split_is_two_clusters_of_the_sensor_values_not_the_regimes_boundary():
    # 3.6 step 3 as written: "divide the data into two with a method of cluster analysis using weighted
    # Euclidean norm as similarity". 40 equally spaced values on [0, 1]: 2-means from the two farthest data (0
    # and 1) puts 0..0.487 (centroid 0.244) and 0.513..1 (0.756) apart, halfway, whatever the gradients --
    # where the residual rule cuts at the kink (0.4, the test above)
    s, sdot = kinked_data()
    mask = cluster_split(s, np.ones(len(s)), np.ones(1), min_size=3)
    side = mask if mask[0] else ~mask
    assert np.array_equal(side, s[:, 0] < 0.5)
    # the weighted norm is the similarity: feature 2 spreads 0..10 but weighs 0.01, so feature 1 decides
    S2 = np.hstack([s, 10 * np.random.default_rng(0).permutation(s[:, 0])[:, None]])
    mask = cluster_split(S2, np.ones(len(s)), np.array([1.0, 0.01]), min_size=3)
    assert np.array_equal(mask if mask[0] else ~mask, s[:, 0] < 0.5)
    # a side with fewer than min_size data: no split (0 and 0.1 against 0.9..1.0)
    lopsided = np.array([[0.0], [0.1], [0.9], [0.92], [0.94], [0.96], [1.0]])
    assert cluster_split(lopsided, np.ones(7), np.ones(1), min_size=3) is None
    assert cluster_split(lopsided, np.ones(7), np.ones(1), min_size=2).tolist() == [True, True] + [False] * 5


def test_cluster_rule_splits_where_the_clusters_are_until_each_region_fits():
    # the same kinked data under split = "cluster": halves at 0.5 (the upper one is linear and stays), the
    # lower half again at 0.25 (the lower quarter is flat and stays), then 0.256..0.487 at 0.375; the last
    # piece (0.385..0.487, 5 data with the kink) is below 2 * min_data and stays -- four regions where the
    # residual rule made two
    s, sdot = kinked_data()
    sp = SensorSpace(1, 1, params(eps=0.01, split="cluster"))
    for x, y in zip(s, sdot, strict=True):
        sp.register(0, x, y, -0.1)
    assert [(x.criterion, x.segment, x.new_segment) for x in sp.resegment()] == [
        ("model", 0, 1), ("model", 0, 2), ("model", 2, 3)]
    ranges = sorted((s[sp.label == g, 0].min(), s[sp.label == g, 0].max()) for g in range(4))
    assert np.round(ranges, 3).tolist() == [[0.0, 0.231], [0.256, 0.359], [0.385, 0.487], [0.513, 1.0]]
    residual = SensorSpace(1, 1, params(eps=0.01, split="residual"))
    for x, y in zip(s, sdot, strict=True):
        residual.register(0, x, y, -0.1)
    assert len(residual.resegment()) == 1


def test_model_segmentation_splits_once_at_the_boundary_and_stops():
    # the residual rule (split = "residual", ours): one cut at the kink makes both regions exact
    s, sdot = kinked_data()
    sp = SensorSpace(1, 1, params(eps=0.01, split="residual"))
    for x, y in zip(s, sdot, strict=True):
        sp.register(0, x, y, -0.1)
    splits = sp.resegment()
    assert [(x.criterion, x.segment, x.new_segment) for x in splits] == [("model", 0, 1)]
    assert splits[0].residual_variance > 1e-3
    low = sp.label[s[:, 0] < 0.4]
    high = sp.label[s[:, 0] >= 0.4]
    assert len(set(low.tolist())) == 1 and len(set(high.tolist())) == 1 and low[0] != high[0]
    # each region's local model is exact: zero gradient below, slope 2 above
    seg_low, seg_high = sp.segments[0][low[0]], sp.segments[0][high[0]]
    assert seg_low["A"][0, 0] == pytest.approx(0.0, abs=1e-5)
    assert seg_high["A"][0, 0] == pytest.approx(2.0, abs=1e-5)
    assert seg_high["b"][0] == pytest.approx(-0.8, abs=1e-5)
    assert sp.resegment() == []  # consistent now: nothing changes


def test_reward_split_has_priority_and_its_regions_are_not_split_by_the_model():
    # 2D sensor: the gradient has a kink along s1 = 0.5 (model inconsistency) and the reward steps at s0 = 0.6
    g = np.linspace(0.0, 1.0, 9)
    s = np.array([[a, b] for a in g for b in g])
    sdot = np.stack([np.zeros(len(s)), np.where(s[:, 1] < 0.5, 0.0, s[:, 1] - 0.5)], axis=1)
    r = np.where(s[:, 0] > 0.6, 1.0, -0.1)
    kw = dict(weights=np.ones(2), eps=0.01, fit_threshold=1e-4, reward_threshold=1e-3, min_data=5,
              split="residual")  # the residual rule cuts where the reward steps (2-means cuts the square diagonally)

    sp = SensorSpace(1, 2, params(**kw))
    for x, y, rr in zip(s, sdot, r, strict=True):
        sp.register(0, x, y, rr)
    splits = sp.resegment()
    assert [x.criterion for x in splits] == ["reward"]
    assert all(seg["by_reward"] for seg in sp.segments[0])
    labels = sp.label
    assert len(set(labels[s[:, 0] > 0.6].tolist())) == 1 and len(set(labels[s[:, 0] < 0.6].tolist())) == 1
    assert labels[0] != labels[-1]

    no_reward = SensorSpace(1, 2, params(**kw, reward_split=False))
    for x, y, rr in zip(s, sdot, r, strict=True):
        no_reward.register(0, x, y, rr)
    model_splits = no_reward.resegment()
    assert model_splits and all(x.criterion == "model" for x in model_splits)
    assert len(set(no_reward.label[s[:, 1] < 0.5].tolist()) & set(no_reward.label[s[:, 1] >= 0.5].tolist())) == 0


def test_nearest_neighbour_uses_the_weighted_norm():
    reps = np.array([[0.0, 0.0], [1.0, 3.0]])
    q = np.array([[0.6, 0.0]])
    assert nearest(reps, q, np.array([1.0, 1.0]))[0][0] == 0  # 0.36 vs 9.16
    idx, d = nearest(reps, q, np.array([1.0, 0.1]))  # 0.36 vs 0.16 + 0.09
    assert idx[0] == 1 and d[0] == pytest.approx(0.5)


def test_composite_states_are_the_occupied_combinations_only():
    # two primitives on a 1D sensor: primitive 0 cut at 0.5, primitive 1 cut at 0.25 and 0.75 (Fig. 3.3)
    s = np.array([[0.1], [0.4], [0.6], [0.9], [0.1], [0.4], [0.6], [0.9]])
    m = np.array([0, 0, 0, 0, 1, 1, 1, 1])
    label = np.array([0, 0, 1, 1, 0, 1, 1, 2])
    c = Classifier(s, m, label, 2, np.ones(1))
    # occupied combinations: (0,0) at 0.1, (0,1) at 0.4, (1,1) at 0.6, (1,2) at 0.9 -- not the full 2 x 3
    assert c.states.tolist() == [[0, 0], [0, 1], [1, 1], [1, 2]]
    assert c.n_states == 4
    assert c.classify(np.array([0.05])) == 0
    assert c.classify(np.array([0.45])) == 1
    assert c.classify(np.array([0.55])) == 2
    assert c.classify(np.array([2.0])) == 3
    assert c.classify_many(np.array([[0.05], [0.45], [0.55], [2.0]])).tolist() == [0, 1, 2, 3]


def test_an_unoccupied_combination_takes_the_state_of_the_nearest_representative():
    # primitive 0 cuts the line at 0.5 (representatives 0.0, 1.0), primitive 1 at 0.7 (0.2, 1.2): the data
    # occupy (0, 0) and (1, 1) only. At 0.62 the combination would be (1, 0), which holds no datum, so the
    # state is that of the nearest representative (1.0, at 0.38; 0.2 is at 0.42): (1, 1).
    s = np.array([[0.0], [1.0], [0.2], [1.2]])
    m = np.array([0, 0, 1, 1])
    label = np.array([0, 1, 0, 1])
    c = Classifier(s, m, label, 2, np.ones(1))
    assert c.states.tolist() == [[0, 0], [1, 1]]
    assert c.combos(np.array([[0.62]])).tolist() == [[1, 0]]
    assert c.classify(np.array([0.62])) == 1
    assert c.classify_many(np.array([[0.62], [0.1]])).tolist() == [1, 0]


def test_the_direct_product_has_every_combination_as_a_state():
    # 3.7 as written (composite = "product"), the example of Fig. 3.3: primitive 0 cut at 0.5 (2 segments),
    # primitive 1 at 0.25 and 0.75 (3): 2 x 3 = 6 states, numbered (segment of 0) * 3 + (segment of 1);
    # the data occupy four of them
    s = np.array([[0.1], [0.4], [0.6], [0.9], [0.1], [0.4], [0.6], [0.9]])
    m = np.array([0, 0, 0, 0, 1, 1, 1, 1])
    label = np.array([0, 0, 1, 1, 0, 1, 1, 2])
    c = Classifier(s, m, label, 2, np.ones(1), product=True)
    assert c.states.tolist() == [[0, 0], [0, 1], [0, 2], [1, 0], [1, 1], [1, 2]]
    assert c.n_states == 6 and c.n_occupied == 4
    assert c.state_of_rep.tolist() == [0, 1, 4, 5, 0, 1, 4, 5]
    assert [c.classify(np.array([x])) for x in (0.05, 0.45, 0.55, 2.0)] == [0, 1, 4, 5]
    assert c.classify_many(np.array([[0.05], [0.45], [0.55], [2.0]])).tolist() == [0, 1, 4, 5]


def test_the_direct_product_keeps_each_primitives_own_segments_where_no_datum_lies():
    # the case of the occupied reading above: at 0.62 primitive 0 says segment 1 and primitive 1 says
    # segment 0. The product has that combination as a state of its own (1 * 2 + 0 = 2); the occupied reading
    # sends it to the state of the nearest representative, (1, 1)
    s = np.array([[0.0], [1.0], [0.2], [1.2]])
    m = np.array([0, 0, 1, 1])
    label = np.array([0, 1, 0, 1])
    product = Classifier(s, m, label, 2, np.ones(1), product=True)
    assert product.states.tolist() == [[0, 0], [0, 1], [1, 0], [1, 1]] and product.n_occupied == 2
    assert product.classify(np.array([0.62])) == 2 and product.classify_many(np.array([[0.62]])).tolist() == [2]
    occupied = Classifier(s, m, label, 2, np.ones(1))
    assert occupied.states[occupied.classify(np.array([0.62]))].tolist() == [1, 1]
    # a primitive without data is one "segment" (-1) of the product
    c = Classifier(s, m, label, 3, np.ones(1), product=True)
    assert c.states.tolist() == [[0, 0, -1], [0, 1, -1], [1, 0, -1], [1, 1, -1]]
    assert c.classify(np.array([0.62])) == 2
