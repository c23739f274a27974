"""Layers stacked on layers (4.2.3, 4.2.5) and the task strategy (4.2.6), with hand-made (stub) modules."""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from lab.learn.cq import Contribution
from lab.learn.hierarchy import Clock, Hierarchy, HierarchyParams, Segment, TaskStrategy
from lab.learn.modules import LayerParams

P = HierarchyParams(bottom=LayerParams(replay=0), higher=LayerParams(replay=0), pattern_floor=0.0,
                    handle_threshold=0.3)


def stub_hierarchy() -> Hierarchy:
    """Bottom: a chain of 6 states, modules with goals 0, 2, 5 and values 0.5^distance.
    Layer 1: states and actions = the 3 bottom modules; one module with its goal at bottom module 0 (id 0)."""
    h = Hierarchy(6, 2, P)
    bottom = h.layers[0]
    for g in (0, 2, 5):
        bottom.add(g)
    d = np.abs(np.arange(6)[None, :] - bottom.goals[:, None])
    bottom.Q[:] = (0.5 ** d)[:, :, None]
    bottom.Q[:, :, 0] *= 0.9  # action 1 is the better one everywhere
    bottom.refresh()
    h.add_layer()
    up = h.layers[1]
    assert up.state_keys.tolist() == [0, 1, 2]
    if up.n_modules == 0:
        up.add(0)
    while up.n_modules > 1:
        up.delete(up.n_modules - 1)
    up.goal_keys[:] = 0
    up.goals[:] = 0
    # from states near bottom module 2 (id 2) the way to bottom module 0 is via bottom module 1
    up.Q[:] = 0.0
    up.Q[0, 0, 0] = 1.0
    up.Q[0, 1, 0] = 0.8
    up.Q[0, 2, 1] = 0.64
    up.refresh()
    return h


def situate(h: Hierarchy, state: int) -> None:
    h.prev = Contribution.one(state)
    h.refresh()


def test_strategy_activates_the_bottom_module_when_it_can_handle_the_situation():
    h = stub_hierarchy()
    s = TaskStrategy(P.handle_threshold)
    s.target = Contribution.one(0)  # the goal of bottom module 0
    situate(h, 1)  # g of module 0 at state 1: 0.5 -> can handle
    d = s.decide(h)
    assert [(e.layer, e.module, e.activated) for e in d.chain] == [(0, 0, True)]
    assert d.active == (0, None)
    np.testing.assert_allclose(d.action, [0.0, 1.0])  # its policy: action 1


def test_strategy_escalates_when_the_nearest_module_cannot_and_descends_through_behavior_activations():
    h = stub_hierarchy()
    s = TaskStrategy(P.handle_threshold)
    s.target = Contribution.one(0)
    h.observe(Contribution.one(4), None, learn=False)  # as situate(h, 4), and layer 1's clock starts an action
    assert h.clocks[1].seg is not None and h.clocks[1].seg.command is None
    d = s.decide(h)
    assert d.chain[0].layer == 0 and d.chain[0].module == 0 and not d.chain[0].activated
    assert d.chain[0].q < P.handle_threshold
    assert d.chain[1].layer == 1 and d.chain[1].activated and d.chain[1].q >= P.handle_threshold
    # the layer-1 module sends its behavior activation to the lower module on the way: bottom module 1
    assert d.active == (1, 0)
    assert np.argmax(d.behavior[0]) == 1
    # the command lasts while the higher action lasts (the segment of layer 1's clock)
    seg = h.clocks[1].seg
    assert (seg.command, seg.commander) == (int(h.layers[0].ids[1]), int(h.layers[1].ids[0]))
    # the robot moves to state 1: bottom module 0 can handle it now -> control returns down
    situate(h, 1)
    d = s.decide(h)
    assert [(e.layer, e.activated) for e in d.chain] == [(0, True)] and d.active == (0, None)


def test_the_top_layer_is_used_even_if_nothing_can_handle_the_situation():
    h = stub_hierarchy()
    h.layers[1].Q[:] *= 0.01
    h.layers[1].Q[0, 0, 0] = 1.0
    h.layers[1].refresh()
    s = TaskStrategy(P.handle_threshold)
    s.target = Contribution.one(0)
    situate(h, 5)
    d = s.decide(h)
    assert [e.activated for e in d.chain] == [False, True] and d.chain[1].q < P.handle_threshold
    assert d.active[1] == 0


def test_clock_infers_the_executed_higher_action_from_the_transition():
    clock = Clock(100)
    ids = np.array([10, 11, 12])
    params = HierarchyParams(hysteresis=0.05, hold_cap=1000)
    g1 = np.array([0.9, 0.3, 0.0])
    assert clock.tick(Contribution.from_dense(g1), g1, ids, params) is None  # a segment starts
    g2 = np.array([0.6, 0.62, 0.0])  # not beyond the hysteresis
    assert clock.tick(Contribution.from_dense(g2), g2, ids, params) is None
    g3 = np.array([0.2, 0.9, 0.1])
    tr = clock.tick(Contribution.from_dense(g3), g3, ids, params)
    assert tr is not None
    sk, sw, action, nk, nw = tr
    assert sk.tolist() == [10, 11] and action == 11  # "a motion to a close region as a behavior"
    assert nk.tolist() == [10, 11, 12] and np.isclose(nw.sum(), 1.0)
    assert clock.seg.dominant == 11
    # under control the executed action is the commanded one
    clock.seg.command, clock.seg.commander = 12, 0
    g4 = np.array([0.95, 0.1, 0.0])
    assert clock.tick(Contribution.from_dense(g4), g4, ids, params)[2] == 12


def test_read_by_policy_the_executed_action_is_the_lower_module_whose_policy_the_motion_followed():
    """action_reading = "policy" (issue 22): the region moved into (11) unless another lower module's policy
    gave more of the executed bottom actions over the transition; ties go to the region moved into."""
    ids = np.array([10, 11, 12])
    params = HierarchyParams(hysteresis=0.05, hold_cap=1000, action_reading="policy")
    g1, g3 = np.array([0.9, 0.3, 0.0]), np.array([0.2, 0.9, 0.1])

    def run(agree):
        clock = Clock(100)
        clock.step((ids, g1 / g1.sum()), [(g1, ids)], params)
        for a in agree[:-1]:
            assert clock.step((ids, g1 / g1.sum()), [(g1, ids)], params, np.array(a, float)) is None
        return clock.step((ids, g3 / g3.sum()), [(g3, ids)], params, np.array(agree[-1], float))[2]

    assert run([[0, 0, 1], [0, 1, 1], [0, 0, 1]]) == 12  # 12's policy gave all three actions, 11's one
    assert run([[0, 1, 1], [0, 1, 1], [0, 1, 1]]) == 11  # a tie: the region moved into
    assert run([[1, 0, 0], [0, 0, 0], [0, 0, 0]]) == 10  # even the module of the region left
    region = HierarchyParams(hysteresis=0.05, hold_cap=1000)  # the default reading ignores the agreement
    clock = Clock(100)
    clock.step((ids, g1 / g1.sum()), [(g1, ids)], region)
    assert clock.step((ids, g3 / g3.sum()), [(g3, ids)], region, np.array([0.0, 0.0, 1.0]))[2] == 11


def test_the_agreement_of_a_bottom_modules_policy_with_the_executed_action():
    """Hand case: two modules on three states and two actions; the situation is 0.75 state 0 + 0.25 state 1.
    Module 0 prefers action 1 at state 0 and action 0 at state 1; module 1 knows nothing at state 0."""
    from lab.learn.graph import LayerGraph
    from lab.learn.modules import Layer

    layer = Layer(0, np.arange(3), np.arange(2), LayerParams(replay=0, min_visits=0))
    layer.add(2)
    layer.add(2)
    layer.Q[0, 0] = [0.1, 0.4]
    layer.Q[0, 1] = [0.3, 0.2]
    layer.Q[1, 1] = [0.0, 0.5]
    s = Contribution(np.array([0, 1]), np.array([0.75, 0.25]))
    got = LayerGraph._agreement(layer, s, Contribution.one(1))
    np.testing.assert_allclose(got, [0.75, 0.25])  # module 1's unknown state 0 gives no agreement
    np.testing.assert_allclose(LayerGraph._agreement(layer, s, Contribution.one(0)), [0.25, 0.0])


def test_layers_stack_while_the_top_has_more_than_one_module_and_stop_at_one():
    h = Hierarchy(4, 2, P)
    for g in (0, 3):
        h.layers[0].add(g)
    assert len(h.restack()) >= 1 and len(h.layers) == 2  # two bottom modules -> a layer on them
    top = h.layers[1]
    for key in (0, 1):
        top.add(int(np.flatnonzero(top.state_keys == key)[0]))
    h.restack()
    assert len(h.layers) == 3  # the top had two modules
    h.layers[2].add(0)
    assert h.restack() == [] and len(h.layers) == 3  # one module on top: stop
    h.layers[1].delete(1)
    h.restack()
    assert len(h.layers) == 2 and h.layers[1].n_modules == 1  # a layer on one module is removed


def _chain_with_two_bottom_modules(neighbor: float) -> Hierarchy:
    """A 4-state chain, bottom modules with goals at its ends and values 0.5 ** distance."""
    h = Hierarchy(4, 2, HierarchyParams(bottom=LayerParams(replay=0, gamma=0.5),
                                        higher=LayerParams(replay=100, neighbor=neighbor, min_visits=0),
                                        pattern_floor=0.0))
    for g in (0, 3):
        h.layers[0].add(g)
    b = h.layers[0]
    d = np.abs(np.arange(4)[None, :] - b.goals[:, None])
    b.Q[:] = (0.5 ** d)[:, :, None]
    b.refresh()
    return h


def test_a_new_layer_grows_on_the_record_of_the_top_layers_transitions():
    h = _chain_with_two_bottom_modules(0.3)
    for x in [0, 1, 2, 3, 2, 1, 0] * 5:  # move to and fro: the dominant bottom module changes
        h.observe(Contribution.one(x), Contribution.one(0), learn=True, distribute=False)
    assert len(h.clocks[1].record) > 0
    h.add_layer()
    assert len(h.layers) == 2 and h.layers[1].n_modules >= 1 and h.layers[1].n_updates > 0


def test_a_layer_on_two_lower_modules_has_one_and_the_stacking_stops():
    """4.2.5: fewer modules than states. The layer-1 task module (its goal at bottom module 0) never sees a
    transition into its goal (the robot only goes 0 -> 3), so its activation at the other state stays 0 and
    step 5 would add a second module there; on two states the layer keeps one, and nothing is stacked on it."""
    h = _chain_with_two_bottom_modules(0.5)
    h.assign_task(Contribution.one(0))
    for _ in range(5):
        h.begin()
        for x in (0, 1, 2, 3):
            h.observe(Contribution.one(x), Contribution.one(0), learn=True, distribute=False)
    assert len(h.clocks[1].record) == 5
    h.restack()
    up = h.layers[1]
    assert len(h.layers) == 2 and up.n_modules == 1 and up.fixed.tolist() == [True]
    assert up.state_activations(np.array([1]))[0, 0] < 0.5  # low where the robot went: no module there
    assert h.restack() == [] and len(h.layers) == 2


def test_bottom_module_changes_reach_the_layer_above():
    h = stub_hierarchy()
    up = h.layers[1]
    ev = h.layers[0].add(3)
    h._changed(ev)
    assert up.state_keys.tolist() == [0, 1, 2, 3] and up.Q.shape[1:] == (4, 4)
    ev = h.layers[0].delete(0)  # the goal of the only layer-1 module
    out = h._changed(ev)
    assert [getattr(e, "kind", e) for e in out] == ["deleted", "deleted"] and up.n_modules == 0


def test_a_higher_module_does_not_activate_the_module_of_the_region_the_robot_is_in():
    """Its behavior activation (eq. 4.2) names the dominant lower module: it activates the next largest,
    or its own goal module if a* names no other."""
    h = stub_hierarchy()
    up = h.layers[1]
    up.Q[0, 2] = [0.0, 0.3, 0.5]  # in the region of bottom module 2, a* says "stay in module 2's region"
    up.refresh()
    g = np.array([0.1, 0.3, 0.9])
    j, a_star = TaskStrategy.command(up, 0, Contribution.one(2), g)
    assert np.argmax(a_star) == 2 and j == 0  # only 2 in a*: the module's own goal, bottom module 0
    p = Contribution(np.array([1, 2]), np.array([0.4, 0.6]))
    up.Q[0, 1] = [0.0, 0.0, 0.0]
    up.Q[0, 1, 1] = 0.7
    j, a_star = TaskStrategy.command(up, 0, p, g)
    np.testing.assert_allclose(a_star, [0.0, 0.4, 0.6])
    assert j == 1


def test_task_modules_in_every_layer_and_the_strategy_starts_from_them():
    """5.5.1: the target is given to one module per layer; layers stacked later get one too."""
    h = Hierarchy(6, 2, P)
    for g in (0, 3):
        h.layers[0].add(g)
    h.restack()
    assert len(h.layers) == 2
    events = h.assign_task(Contribution(np.array([4, 5]), np.array([0.7, 0.3])))
    bottom, up = h.layers
    tb, tu = h.task_modules()
    assert bottom.goals[bottom.module_index(tb)] == 4 and bottom.fixed.sum() == 1
    assert up.goal_keys[up.module_index(tu)] == tb and up.fixed.sum() == 1
    assert any(getattr(e, "kind", None) == "added" for e in events)
    for key in up.state_keys[:2]:  # a second layer-1 module, then a layer on layer 1
        if not (up.goal_keys == key).any():
            up.add(int(np.searchsorted(up.state_keys, key)))
    h.restack()
    assert len(h.layers) == 3 and h.task_modules()[2] is not None
    assert h.layers[2].goal_keys[h.layers[2].module_index(h.task_modules()[2])] == tu
    s = TaskStrategy(P.handle_threshold)
    t = Contribution(np.array([4, 5]), np.array([0.7, 0.3]))
    assert bottom.ids[s.nearest(bottom, t)] == tb
    h.release_task()
    assert h.task_modules() == [None, None, None] and h.task is None


def test_a_stalled_bottom_module_is_unable_until_the_region_changes():
    """stall_steps: the active bottom module's g does not rise for that many steps (a wall the state
    cannot see) -> the strategy escalates past it; entering another module's region makes it able again."""
    h = stub_hierarchy()
    s = TaskStrategy(P.handle_threshold, stall=3)
    s.target = Contribution.one(0)
    situate(h, 1)  # bottom module 0 can handle it (g = 0.5), but g never rises
    for _ in range(4):
        d = s.decide(h)
        assert [(e.layer, e.activated) for e in d.chain] == [(0, True)]
    d = s.decide(h)
    assert [(e.layer, e.activated) for e in d.chain] == [(0, False), (1, True)] and d.active[1] == 0
    assert s.unable == {0: {0}} and len(s.notes) == 1 and "module 0 stalled" in s.notes[0]
    situate(h, 4)  # another region (bottom module 2's): everything may be able again
    s.decide(h)
    assert s.unable == {}
    situate(h, 1)
    d = s.decide(h)
    assert [(e.layer, e.activated) for e in d.chain] == [(0, True)] and d.active[0] == 0
    s.reset()
    assert s.unable == {} and s._watch is None


def test_a_higher_module_does_not_command_an_unable_lower_module():
    h = stub_hierarchy()
    up = h.layers[1]
    g = np.array([0.1, 0.3, 0.9])
    p = Contribution(np.array([1, 2]), np.array([0.4, 0.6]))
    up.Q[0, 1] = [0.0, 0.7, 0.0]
    up.Q[0, 2] = [0.5, 0.6, 0.0]
    j, _ = TaskStrategy.command(up, 0, p, g)
    assert j == 1
    j, _ = TaskStrategy.command(up, 0, p, g, np.array([False, True, False]))
    assert j == 0


def test_with_commit_a_higher_module_keeps_control_while_the_action_it_commanded_runs():
    """4.2.3 / 4.2.6 with ``commit``: the layer-1 module that took over at state 4 keeps control at state 1,
    where bottom module 0 could handle the situation, until the action it commanded ends; then control
    returns down. Without ``commit`` control returns down at once."""
    for commit in (False, True):
        h = stub_hierarchy()
        s = TaskStrategy(P.handle_threshold, commit=commit)
        s.target = Contribution.one(0)
        situate(h, 4)
        h.clocks[1].seg = Segment(np.array([2]), np.ones(1), dominant=2)  # layer 1's running action
        d = s.decide(h)
        assert d.active == (1, 0) and h.clocks[1].seg.command == 1 and h.clocks[1].seg.commander == 0
        situate(h, 1)  # g of bottom module 0: 0.5, it can handle the situation
        d = s.decide(h)
        if commit:
            assert d.active == (1, 0) and [e.activated for e in d.chain] == [False, True]
            assert [e.held for e in d.chain] == [True, True] and d.chain[0].q >= P.handle_threshold
        else:
            assert d.active == (0, None)
        h.clocks[1].seg = Segment(np.array([1]), np.ones(1), dominant=1)  # that action ended
        d = s.decide(h)
        assert d.active == (0, None) and [(e.layer, e.activated) for e in d.chain] == [(0, True)]


def test_with_able_commands_a_higher_module_commands_only_a_lower_module_that_can_handle():
    """Issue 22: a higher action is read as the region the robot moved into, so one transition ever seen
    from a region into the goal's makes the goal module a*'s choice there, at any distance. With
    ``able_commands`` the higher module's eq. 4.2 policy is restricted to lower modules whose g at the
    situation reaches the threshold (4.2.6's "can handle"), the dominant one left out."""
    h = stub_hierarchy()
    up = h.layers[1]
    up.Q[0, 2] = [0.9, 0.64, 0.0]  # "into module 0's region" is the best action seen from module 2's
    up.refresh()
    p = Contribution.one(2)
    g = np.array([0.02, 0.6, 0.9])  # bottom module 0 cannot handle it (0.02), module 1 can
    j, a_star = TaskStrategy.command(up, 0, p, g)
    assert j == 0 and np.argmax(a_star) == 0  # the rule without: the goal module, at g 0.02
    j, a_star = TaskStrategy.command(up, 0, p, g, able=g >= 0.3)
    assert j == 1 and np.argmax(a_star) == 0  # a* itself (what the layer shows) is unchanged
    j, _ = TaskStrategy.command(up, 0, p, np.array([0.02, 0.1, 0.9]), able=np.array([False, False, True]))
    assert j == 0  # only the dominant one can handle it: the rule without


def test_able_commands_through_the_strategy():
    h = stub_hierarchy()
    bottom, up = h.layers
    bottom.Q[1, 4] = [0.36, 0.4]  # bottom module 1 can handle state 4 (g 0.4); module 0 cannot (0.0625)
    bottom.refresh()
    up.Q[0, 2] = [0.9, 0.64, 0.0]
    up.refresh()
    for able, lower in ((False, 0), (True, 1)):
        s = TaskStrategy(P.handle_threshold, able_commands=able)
        s.target = Contribution.one(0)
        situate(h, 4)
        d = s.decide(h)
        assert [(e.layer, e.activated) for e in d.chain] == [(0, False), (1, True)]
        assert d.active == (lower, 0) and d.command == (1, 0)


def test_with_a_command_floor_a_higher_module_commands_only_lower_modules_at_least_that_active():
    """command_floor (issue 22): as able_commands with a lower bar; the layer-1 module still handles the
    situation (its own g is what 4.2.6 judges), only its choice of lower module changes."""
    h = stub_hierarchy()
    bottom, up = h.layers
    bottom.Q[1, 4] = [0.36, 0.4]  # at state 4: bottom module 0 at g 0.0625, module 1 at 0.4, module 2 dominant
    bottom.refresh()
    up.Q[0, 2] = [0.9, 0.64, 0.0]
    up.refresh()
    for floor, lower in ((0.0, 0), (0.05, 0), (0.1, 1), (0.45, 0)):  # 0.45: none left but the dominant: the rule
        s = TaskStrategy(P.handle_threshold, command_floor=floor)
        s.target = Contribution.one(0)
        situate(h, 4)
        d = s.decide(h)
        assert [(e.layer, e.activated) for e in d.chain] == [(0, False), (1, True)]
        assert d.active == (lower, 0), floor


def test_with_escalate_unable_a_higher_module_left_with_unable_commands_cannot_handle():
    """Issue 22: the stall rule found every lower module the layer-1 module would activate unable (its a*
    components and its own goal module); without ``escalate_unable`` it activates its unable goal module
    again and is said to handle the situation; with it, it cannot, and the search goes on (here there is no
    layer above: the top's module is activated anyway, as a fallback, ``able`` false)."""
    h = stub_hierarchy()
    for esc, able in ((False, True), (True, False)):
        s = TaskStrategy(P.handle_threshold, escalate_unable=esc)
        s.target = Contribution.one(0)
        situate(h, 4)
        s._region = 2  # the robot is in bottom module 2's region, where modules 0 and 1 were found unable
        s.unable = {0: {0, 1}}
        d = s.decide(h)
        assert [(e.layer, e.activated) for e in d.chain] == [(0, False), (1, True)]
        assert d.able is able and d.active[0] == 0
    s = TaskStrategy(P.handle_threshold, escalate_unable=True)
    s.target = Contribution.one(0)
    s._region = 2
    s.unable = {0: {0}}  # module 1 is left to activate: layer 1 can handle it
    d = s.decide(h)
    assert d.able and d.active == (1, 0)


def test_a_lower_modules_move_voids_what_the_layer_above_knew_of_it_unless_told_to_keep_it():
    """4.2.4 step 7 under a higher layer: by default the layer above forgets lower module 1 as a state and as
    an action when it moves its goal; with ``forget_on_move = False`` it keeps what it learned (and the
    other lower modules' entries are untouched either way)."""
    for forget in (True, False):
        h = stub_hierarchy()
        h.p = replace(h.p, forget_on_move=forget)
        up = h.layers[1]
        before = up.Q.copy()
        ev = h.layers[0].move(1, 3)  # lower module 1 moves its goal from state 2 to state 3
        h._changed(ev)
        i = int(np.flatnonzero(up.state_keys == 1)[0])
        assert before[0, i, 0] == 0.8 and before[0, 2, 1] == 0.64  # what the layer above knew of module 1
        if forget:
            assert up.Q[:, i, :].max() == 0.0 and up.Q[:, :, i].max() == 0.0
        else:
            np.testing.assert_array_equal(up.Q, before)
        np.testing.assert_array_equal(up.Q[0, 0, 0], before[0, 0, 0])


def test_with_no_return_a_higher_module_does_not_command_the_region_the_robot_just_left():
    """Issue 22: the robot moves from bottom module 1's region into module 2's; the layer-1 module's a* there
    names module 1 (back where it came from) before module 0. Without ``no_return`` it activates module 1
    (the two-region cycle traced on ch4-navigate seed 1); with it, module 0."""
    for no_return, lower in ((False, 1), (True, 0)):
        h = stub_hierarchy()
        up = h.layers[1]
        up.Q[0, 2] = [0.5, 0.64, 0.0]
        up.refresh()
        s = TaskStrategy(P.handle_threshold, no_return=no_return)
        s.target = Contribution.one(0)
        situate(h, 2)  # at bottom module 1's goal: its region
        s.decide(h)
        situate(h, 4)  # in module 2's region now
        d = s.decide(h)
        assert [(e.layer, e.activated) for e in d.chain] == [(0, False), (1, True)]
        assert d.active == (lower, 0), no_return
        assert s._came.get(0) == 1  # the region it came from


def test_a_frame_that_sees_nothing_keeps_the_region_and_what_was_found_unable():
    """Issue 22 (noise cell, ``miss_prob`` 0.05): a missed frame (every bottom g 0) is no move into another
    region; it used to clear the stall rule's findings every ~20 steps. A real region change still does."""
    h = stub_hierarchy()
    s = TaskStrategy(P.handle_threshold, stall=5)
    situate(h, 4)
    s._region_changed(h)
    assert s._region == 2
    s.unable = {0: {0}}
    h.prev = None  # the object missed in this frame
    h.refresh()
    assert not h.g[0].any()
    s._region_changed(h)
    assert s._region == 2 and s.unable == {0: {0}}
    situate(h, 2)  # bottom module 1's region
    s._region_changed(h)
    assert s._region == 1 and s.unable == {}
