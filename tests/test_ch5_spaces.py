"""5.3: a higher layer's state on several lower layers, multiplicative (n x m) or complementary (n + m), on a
hand case with the exact state vectors; the layer graph builds its Q-tables on them."""

from __future__ import annotations

import numpy as np
import pytest

from lab.learn.graph import HierarchyParams, LayerGraph, LayerSpec
from lab.learn.modules import LayerParams
from lab.learn.spaces import STRIDE, action_keys, complementary, compose, multiplicative, state_keys

GA = np.array([0.8, 0.4])  # goal state activations of the 2 modules of lower layer A
GB = np.array([0.6, 0.3, 0.1])  # ... of the 3 modules of lower layer B


def test_multiplicative_is_the_direct_product_of_the_normalised_patterns():
    v = multiplicative([GA, GB])
    # (2/3, 1/3) x (0.6, 0.3, 0.1), row-major: A's module slowest
    np.testing.assert_allclose(v, [0.4, 0.2, 1 / 15, 0.2, 0.1, 1 / 30])
    assert v.size == 6 and v.sum() == pytest.approx(1.0)


def test_complementary_puts_the_patterns_side_by_side_as_one():
    v = complementary([GA, GB])
    np.testing.assert_allclose(v, np.array([0.8, 0.4, 0.6, 0.3, 0.1]) / 2.2)
    assert v.size == 5
    # 5.3.2: a lower layer with no active module -- the other one tells the situation
    np.testing.assert_allclose(complementary([np.zeros(2), GB]), [0, 0, 0.6, 0.3, 0.1])
    assert multiplicative([np.zeros(2), GB]) is None  # the product has nothing


def test_the_floor_leaves_out_weak_lower_modules_relative_to_the_strongest():
    # per layer for the product: A keeps both (0.4 >= 0.5 x 0.8), B drops 0.1 (< 0.5 x 0.6)
    np.testing.assert_allclose(multiplicative([GA, GB], floor=0.5), [4 / 9, 2 / 9, 0, 2 / 9, 1 / 9, 0])
    np.testing.assert_allclose(complementary([GA, GB], floor=0.5), np.array([0.8, 0.4, 0.6, 0, 0]) / 1.8)


def test_keys_of_states_and_actions_and_the_sparse_form():
    ids = [np.array([0, 1]), np.array([0, 1, 2])]
    mk = state_keys("multiplicative", ids)
    assert mk.tolist() == [0, 1, 2, STRIDE, STRIDE + 1, STRIDE + 2]
    ck = state_keys("complementary", ids)
    assert ck.tolist() == [0, 1, STRIDE, STRIDE + 1, STRIDE + 2]
    for kind in ("multiplicative", "complementary"):
        assert action_keys(kind, ids).tolist() == [0, 1, STRIDE, STRIDE + 1, STRIDE + 2]  # n + m
    for kind, dense, keys in (("multiplicative", multiplicative([GA, GB]), mk),
                              ("complementary", complementary([GA, GB]), ck)):
        k, w = compose(kind, [GA, GB], ids, 0.0)
        got = np.zeros(len(keys))
        got[np.searchsorted(keys, k)] = w
        np.testing.assert_allclose(got, dense)


@pytest.mark.parametrize("kind,n_states", [("multiplicative", 6), ("complementary", 5)])
def test_a_layer_on_two_and_three_lower_modules(kind, n_states):
    specs = [LayerSpec("A", space="perspective/ball"), LayerSpec("B", space="perspective/goal"),
             LayerSpec("AB", (0, 1), kind)]
    g = LayerGraph(specs, [4, 4], 2, HierarchyParams(bottom=LayerParams(replay=0), higher=LayerParams(replay=0),
                                                      pattern_floor=0.0, stack=False))
    for goal in (0, 3):
        g._changed(g.layers[0].add(goal))
    for goal in (0, 2, 3):
        g._changed(g.layers[1].add(goal))
    up = g.layers[2]
    assert (up.n_states, up.n_actions) == (n_states, 5)
    g._changed(up.add(0))
    assert up.Q.shape == (1, n_states, 5)
    g.g[0], g.g[1] = GA, GB
    p, keys, _ = g._compose(2)
    dense = (multiplicative if kind == "multiplicative" else complementary)([GA, GB])
    np.testing.assert_allclose(p.dense(n_states), dense)
    # a new lower module brings its states and its action where their keys sort
    g._changed(g.layers[0].add(1))
    assert up.n_states == (9 if kind == "multiplicative" else 6) and up.n_actions == 6
    assert (np.diff(up.state_keys) > 0).all() and (np.diff(up.action_keys) > 0).all()
    # a deleted one takes them away
    g._changed(g.layers[1].delete(1))
    assert up.n_states == (6 if kind == "multiplicative" else 5) and up.n_actions == 5
