"""A layer of learning modules (4.2.1) and the self-distribution of goal states (4.2.4, Fig. 4.3)."""

from __future__ import annotations

import numpy as np
import pytest

from lab.learn.cq import Contribution, multilinear
from lab.learn.modules import Layer, LayerParams

N = 9  # a one-dimensional chain of representative states, as in Fig. 4.3


def chain_layer(goals: list[int], profile: float, **params) -> Layer:
    """Modules on a chain whose values fall off by `profile` per state from their goals."""
    layer = Layer(0, np.arange(N), np.arange(2), LayerParams(replay=0, **{"min_visits": 0, **params}))
    for g in goals:
        layer.add(g)
    d = np.abs(np.arange(N)[None, :] - np.array(goals)[:, None])
    layer.Q[:] = (profile ** d)[:, :, None]
    layer.Q[:, :, 1] *= 0.5
    layer.refresh()
    return layer


def at(x: float) -> Contribution:
    return multilinear((x / (N - 1),), (N,))


def test_all_modules_learn_from_one_transition_each_with_its_own_goal():
    layer = Layer(0, np.arange(N), np.arange(2), LayerParams(replay=0, alpha=0.5, gamma=0.9))
    for g in (2, 5):
        layer.add(g)
    layer.learn(at(1.5), Contribution.one(1), at(2.0))
    assert layer.Q[0, 1, 1] > 0 and layer.Q[0, 2, 1] > 0  # goal 2 reached: rewarded
    assert np.all(layer.Q[1] == 0)  # goal 5: no reward, nothing to learn yet
    assert layer.n_updates == 1


def test_learned_goal_state_activations_rank_the_modules_by_the_distance_to_their_goals():
    """Random walk on the chain; every module learns from every transition. g = 1 at a module's goal holds by
    construction (4.2.1), so what learning must show is elsewhere: g falls off with the distance from the goal
    on both sides (Fig. 4.2), and at every situation the module whose goal is nearer is the more active."""
    rng = np.random.default_rng(0)
    layer = Layer(0, np.arange(N), np.arange(2), LayerParams(replay=0, alpha=0.3, gamma=0.8))
    for g in (1, 4, 7):
        layer.add(g)
    untrained = layer.state_activations(np.arange(N))
    assert np.all(untrained[layer.goals[:, None] != np.arange(N)[None, :]] == 0)  # nothing known yet
    x = 4.0
    for _ in range(20000):
        a = int(rng.integers(2))
        x2 = float(np.clip(x + (0.5 if a else -0.5) + rng.normal(0, 0.05), 0, N - 1))
        layer.learn(at(x), Contribution.one(a), at(x2))
        x = x2
    G = layer.state_activations(np.arange(N))
    for m, g in enumerate(layer.goals):
        left, right = G[m, :g][::-1], G[m, g + 1:]  # from the goal's neighbours outwards
        assert np.all(np.diff(left) < 0) and np.all(np.diff(right) < 0) and G[m].min() > 0, G[m]
    for x in np.arange(0.0, N - 1 + 1e-9, 0.25):  # situations between the representative states too
        g, d = layer.activations(at(float(x))), np.abs(x - layer.goals)
        nearer = d[:, None] + 0.5 <= d[None, :]  # module i's goal at least half a state nearer than j's
        assert np.all((g[:, None] > g[None, :])[nearer]), (x, g)
    # the policy leads to the goal: at state 2, module of goal 4 goes right (action 1), module of goal 1 left
    assert np.argmax(layer.policy(1, Contribution.one(2))) == 1
    assert np.argmax(layer.policy(0, Contribution.one(2))) == 0


def test_add_where_no_goal_is_near_and_the_others_are_low():
    layer = chain_layer([0, 1, 4], profile=0.4, add_below=0.3)  # Fig. 4.3 (a): crowded on the left
    ev = layer.distribute(Contribution.one(8))
    assert ev.kind == "added" and ev.goal == 8 and layer.n_modules == 4
    # near an existing module's region (the others' activation is not low): nothing is added
    layer = chain_layer([0, 1, 4], profile=0.4, add_below=0.3)
    assert layer.distribute(at(5.0)) is None  # g of the module at 4 is 0.4 at 5


def test_goals_only_go_to_experienced_states():
    layer = chain_layer([0, 1, 4], profile=0.4, add_below=0.3, min_visits=3)
    assert layer.distribute(Contribution.one(8)) is None  # state 8 was never the nearest state
    for _ in range(3):
        layer.learn(Contribution.one(7), Contribution.one(1), Contribution.one(8))
    assert layer.distribute(Contribution.one(8)).kind == "added"


def test_a_new_module_may_need_fewer_visits_than_a_moved_one():
    layer = chain_layer([0, 1, 4], profile=0.4, add_below=0.3, min_visits=3, add_min_visits=1)
    assert layer.distribute(Contribution.one(8)) is None  # never the nearest state
    layer.learn(Contribution.one(7), Contribution.one(1), Contribution.one(8))
    assert layer.distribute(Contribution.one(8)).kind == "added"


def test_no_neighbour_no_change():
    # step 2 of 4.2.4: no representative state's contribution exceeds T -> exit, whatever steps 5-7 would do.
    # T = 0.6 here; at 2.5 the contributions are 0.5 / 0.5 (states 2, 3), at 2.3 0.7 / 0.3.
    far = chain_layer([8], profile=0.4, neighbor=0.6)  # g of the module at 8 is 0.4^5 or less at 2, 3
    assert far.distribute(at(2.5)) is None and far.n_modules == 1
    ev = far.distribute(at(2.3))  # with a neighbour (state 2) step 5 adds a module there
    assert ev.kind == "added" and ev.goal == 2
    dense = chain_layer([2, 3, 4], profile=0.9, delete_above=0.8, neighbor=0.6)
    assert dense.distribute(at(2.5)) is None and dense.goals.tolist() == [2, 3, 4]
    ev = dense.distribute(at(2.7))  # neighbour 3: its module's others have 0.9 there -> step 6 deletes it
    assert ev.kind == "deleted" and dense.goals.tolist() == [2, 4]


def test_delete_where_the_others_are_high():
    layer = chain_layer([0, 1, 2], profile=0.9, delete_above=0.8)  # Fig. 4.3 (c): too dense
    ids = layer.ids.tolist()
    ev = layer.distribute(Contribution.one(1))
    assert ev.kind == "deleted" and ev.module == ids[1] and layer.goals.tolist() == [0, 2]


def test_move_to_the_neighbour_where_the_others_are_lowest():
    layer = chain_layer([3, 5], profile=0.5, move_margin=0.05, delete_above=0.8)
    ev = layer.distribute(at(5.5))  # neighbours 5 and 6; the module at 3 has 0.25 at 5 and 0.125 at 6
    assert ev.kind == "moved" and ev.old_goal == 5 and ev.goal == 6
    assert layer.goals.tolist() == [3, 6] and ev.module == layer.ids[1]
    assert layer.distribute(at(5.5)) is None  # already where the others are lowest


def test_distribution_on_a_chain_spreads_the_goals_uniformly():
    """Fig. 4.3 (a) -> (d): sweep the situation along the chain; goals end up spread over it."""
    layer = chain_layer([0, 1, 2], profile=0.6, add_below=0.3, delete_above=0.8, move_margin=0.01)
    d = np.abs(np.arange(N)[None, :] - np.arange(N)[:, None])
    for _ in range(4):
        for x in list(np.linspace(0, N - 1, 33)) + list(np.linspace(N - 1, 0, 33)):
            layer.distribute(at(float(x)))
            g = layer.goals
            layer.Q[:] = (0.6 ** d[g])[:, :, None]  # the values each module would learn for its goal
            layer.refresh()
    goals = np.sort(layer.goals)
    assert 3 <= len(goals) <= 5
    gaps = np.diff(np.concatenate([[-goals[0]], goals, [2 * (N - 1) - goals[-1]]]))
    assert gaps.max() <= 4  # no part of the chain is far from every goal


def test_row_operations_keep_the_other_modules():
    layer = chain_layer([0, 4, 8], profile=0.5)
    q4 = layer.Q[1].copy()
    layer.delete(0)
    np.testing.assert_array_equal(layer.Q[0], q4)
    ev = layer.add(6)
    assert ev.module == 3 and layer.ids.tolist() == [1, 2, 3]
    np.testing.assert_array_equal(layer.Q[0], q4)


def test_a_higher_layer_follows_its_lower_modules_by_key():
    up = Layer(1, np.array([0, 1, 3]), np.array([0, 1, 3]), LayerParams(replay=0))
    up.add(2)  # goal: lower module 3
    up.add(0)  # goal: lower module 0
    up.Q[:] = 1.0
    up.insert_key(7)
    assert up.Q.shape == (2, 4, 4) and up.state_keys.tolist() == [0, 1, 3, 7]
    assert up.Q[:, 3, :].sum() == 0 and up.Q[:, :3, :3].min() == 1.0
    events = up.remove_key(3)  # the lower module that was the first module's goal
    assert [e.kind for e in events] == ["deleted"] and up.n_modules == 1
    assert up.state_keys.tolist() == [0, 1, 7] and up.goal_keys.tolist() == [0] and up.goals.tolist() == [0]
    up.Q[:] = 1.0
    up.forget_key(7)  # lower module 7 moved its goal
    assert up.Q[:, 2, :].max() == 0 and up.Q[:, :, 2].max() == 0 and up.Q[:, :2, :2].min() == 1.0
    c = up.to_index(np.array([1, 3, 7]), np.array([0.2, 0.5, 0.3]))
    assert c.idx.tolist() == [1, 2] and c.w.tolist() == pytest.approx([0.4, 0.6])


def test_an_added_module_is_trained_on_the_replay():
    rng = np.random.default_rng(1)
    layer = Layer(0, np.arange(N), np.arange(2), LayerParams(replay=3000, replay_sweeps=40, gamma=0.8))
    x = 4.0
    for _ in range(3000):  # no module yet: the transitions are only remembered
        a = int(rng.integers(2))
        x2 = float(np.clip(x + (0.5 if a else -0.5), 0, N - 1))
        layer.learn(at(x), Contribution.one(a), at(x2))
        x = x2
    layer.add(6)
    g = layer.state_activations(np.arange(N))[0]
    # it already knows how close each state is to its goal, on both sides (g = 1 at the goal itself holds
    # by construction, trained or not)
    assert np.all(np.diff(g[:6]) > 0) and g[7] > g[8] > 0, g
    assert np.argmax(layer.policy(0, Contribution.one(3))) == 1


def test_layer_state_round_trip():
    layer = chain_layer([1, 5], profile=0.5)
    layer.learn(at(1.2), Contribution.one(0), at(1.0))
    back = Layer.from_state(layer.state(), layer.p)
    np.testing.assert_array_equal(back.Q, layer.Q)
    assert back.ids.tolist() == layer.ids.tolist() and back.goals.tolist() == layer.goals.tolist()
    np.testing.assert_allclose(back.activations(at(3.3)), layer.activations(at(3.3)))


def test_a_task_module_is_never_moved_or_deleted_by_the_self_distribution():
    """5.5.1: a module given a task stays at it; released, it is an ordinary module again."""
    layer = chain_layer([0, 1, 2], profile=0.9, delete_above=0.8)
    mid, ev = layer.assign(1)  # an existing module with that goal becomes the task module
    assert ev is None and mid == layer.ids[1] and layer.fixed.tolist() == [False, True, False]
    assert layer.distribute(Contribution.one(1)) is None  # would be deleted (others high), but not a task module
    assert layer.distribute(at(1.4)) is None  # nor moved
    layer.release()
    assert layer.distribute(Contribution.one(1)).kind == "deleted"


def test_a_task_module_is_added_where_none_has_the_goal_even_on_an_unexperienced_state():
    layer = chain_layer([0, 4], profile=0.5, min_visits=5)
    mid, ev = layer.assign(8)
    assert ev.kind == "added" and ev.goal == 8 and layer.fixed[-1] and layer.ids[-1] == mid
    st = layer.state()
    back = Layer.from_state(st, layer.p)
    assert back.fixed.tolist() == layer.fixed.tolist()


def test_the_policy_leaves_out_the_modules_own_goal_state():
    """Approaching its goal a module follows the greedy actions of the other states of the situation."""
    layer = Layer(0, np.arange(N), np.arange(2), LayerParams(replay=0))
    layer.add(4)
    layer.Q[0, 3] = [0.0, 0.5]  # at state 3: action 1 (towards 4)
    layer.Q[0, 4] = [0.6, 0.0]  # at the goal itself: action 0 (how to come back after leaving)
    np.testing.assert_allclose(layer.policy(0, at(3.6)), [0.0, 1.0])  # eq. 4.2 would give [0.6, 0.4]
    np.testing.assert_allclose(layer.policy(0, Contribution.one(4)), [1.0, 0.0])  # all at the goal


def test_a_layer_keeps_fewer_modules_than_states():
    """4.2.5: "it assigns fewer learning modules than the number of states": step 5 adds no module once a
    layer has n_states - 1, however low the others' activations are."""
    up = Layer(1, np.array([3, 7]), np.array([3, 7]), LayerParams(replay=0, min_visits=0))
    up.assign(0)  # the task module, its goal at lower module 3; it knows nothing yet (g = 0 at state 1)
    assert up.distribute(Contribution.one(1)) is None and up.n_modules == 1  # on two states: one module
    up = Layer(1, np.array([3, 7, 9]), np.array([3, 7, 9]), LayerParams(replay=0, min_visits=0))
    up.assign(0)
    ev = up.distribute(Contribution.one(2))
    assert ev.kind == "added" and ev.goal == 9 and up.n_modules == 2
    assert up.distribute(Contribution.one(1)) is None and up.n_modules == 2  # three states: two modules


def test_a_layer_left_with_as_many_modules_as_states_deletes_one():
    """The lower layer deleted a module that was no goal here: two modules on two states. Step 6 deletes the
    query module although the others' activation is low (0 < delete_above); never the task module."""
    up = Layer(1, np.array([3, 7, 9]), np.array([3, 7, 9]), LayerParams(replay=0, min_visits=0))
    up.assign(0)  # the task module, at lower module 3
    up.add(1)  # at lower module 7
    assert up.remove_key(9) == [] and up.n_states == 2 and up.n_modules == 2
    assert up.distribute(Contribution.one(0)) is None  # the query is the task module: kept
    ev = up.distribute(Contribution.one(1))
    assert ev.kind == "deleted" and ev.goal == 7 and up.n_modules == 1 and up.fixed.tolist() == [True]


def test_the_cap_does_not_touch_a_layer_with_room():
    layer = chain_layer([0, 1, 4], profile=0.4, add_below=0.3)  # 9 states, 3 modules
    assert layer.distribute(Contribution.one(8)).kind == "added"


def test_activations_read_with_another_discount_count_the_same_transitions():
    """Issue 22: with ``activation_gamma`` c, a value gamma^k (k transitions from the goal) reads as g = c^k,
    at the representative states and between them; the goal stays at 1 and the Q table is untouched."""
    layer = chain_layer([4], 0.8, gamma=0.8, activation_gamma=0.5)
    plain = chain_layer([4], 0.8, gamma=0.8)
    G = layer.state_activations(np.arange(N))[0]
    np.testing.assert_allclose(G, 0.5 ** np.abs(np.arange(N) - 4))  # 0.8^3 = 0.512 -> 0.125
    np.testing.assert_allclose(plain.state_activations(np.arange(N))[0], 0.8 ** np.abs(np.arange(N) - 4))
    g = layer.activations(at(1.5))[0]  # halfway between 0.8^2 and 0.8^3 in value: 0.576 -> 0.576^(ln .5/ln .8)
    assert g == pytest.approx((0.5 * 0.8 ** 3 + 0.5 * 0.8 ** 2) ** (np.log(0.5) / np.log(0.8)))
    assert layer.activations(at(4.0))[0] == 1.0
    np.testing.assert_array_equal(layer.Q, plain.Q)
