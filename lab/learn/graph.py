"""Layers of learning modules as a graph (5.2, 5.3; Figs. 5.1, 5.7, 5.18); chapter 4's stack is one case.

A *bottom* layer reads one state space of the sensors (an object on a camera, 5.5.1; or, in chapter 4, the
goal on both cameras) and acts with wheel torques. A *higher* layer reads one or more lower layers and
composes their goal state activations into its state (:mod:`lab.learn.spaces`):

* ``single`` (chapter 4, 4.2.3): the normalised activation pattern of one lower layer;
* ``multiplicative`` (5.3.1): the direct product of the lower patterns, n x m representative states;
* ``complementary`` (5.3.2): the lower patterns side by side as one pattern, n + m states.

Its representative actions are the behavior activations of the lower modules (n + m). Above the declared
layers, layers are stacked as in chapter 4 (4.2.5) while the top one has more than one module.

*Time at the bottom.* An action lasts until the state changes (as in ch. 3 and Asada's vision-based
learning): a bottom transition runs from the situation where an action started to the first situation
whose nearest representative state differs, or until the executed action changes, or a cap of steps. Each
bottom layer keeps its own time: the ball layer's transition ends when the ball's cell changes, whatever
the goal does. At 30 ms per step most steps stay within one grid cell; learning from every step makes
"stop" and slow actions self-loops whose Q tracks gamma V, and the differences between actions drown in the
noise.

*Time in a higher layer.* A higher layer's action lasts until its state changes -- the lower module with
the highest goal state activation (the *dominant* one: the region the robot is in, Fig. 5.2) changes, in
any of its inputs -- or the activated lower module reaches its goal, or a cap of lower steps. That interval
is one transition of the higher layer. While the robot does not follow a higher module, the executed
higher action is inferred from the transition: "a motion to a close region as a behavior" (Fig. 5.2), i.e.
the behavior activation of the lower module whose region the robot moved into (of a multiplicative layer:
in the input whose dominant module changed; if several did, the one with the highest activation). When a
higher module is in control, it is the behavior activation that module sent.

*Stacking (4.2.5).* Layers are added while the top layer has more than one module. The top layer's
transitions are recorded even before a layer exists above it, so a new layer is grown by running its
learning and self-distribution over that record (our choice: the thesis does not say how a new layer
starts). A layer built on a single module has a single state and nothing to learn; stacked layers above a
layer with at most one module are removed. A layer keeps fewer modules than states (4.2.5, see
:meth:`~lab.learn.modules.Layer.distribute`), so a layer on two modules has one and the stacking stops.

*Task modules (5.5.1).* :meth:`LayerGraph.assign_tasks`.
"""

from __future__ import annotations

from collections import deque
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np

from lab.learn.cq import Contribution
from lab.learn.modules import Layer, LayerParams, ModuleEvent
from lab.learn.spaces import (
    COMPOSITIONS,
    STRIDE,
    action_key,
    action_keys,
    activation_pattern,
    component,
    compose,
    state_keys,
)


@dataclass(frozen=True)
class HierarchyParams:
    """How the layers are built and clocked (4.2.3, 4.2.5) and how a task is pursued (4.2.6)."""

    bottom: LayerParams = field(default_factory=LayerParams)
    higher: LayerParams = field(default_factory=lambda: LayerParams(gamma=0.8))
    pattern_floor: float = 0.5  # lower activations below this fraction of the strongest are left out
    hysteresis: float = 0.02  # the dominant lower module changes only if another's g is this much higher
    hold_cap: int = 300  # most bottom steps one higher action lasts
    bottom_cap: int = 40  # most steps one bottom transition lasts
    reached_activation: float = 0.9  # a commanded lower module with g above this has reached its goal
    action_reading: str = "region"  # how an uncommanded higher action is read: "region" or "policy" (Clock)
    forget_on_move: bool = True  # a lower module's move voids what the layers above learned about it
    max_layers: int = 6  # most layers in all (declared and stacked)
    layer_every: int = 5000  # bottom steps between checks whether to add (or remove) a layer
    record: int = 5000  # transitions of the top layer's clock kept to grow a new layer on
    handle_threshold: float = 0.3  # 4.2.6: a module can handle the situation if its g there is above this
    stack: bool = True  # stack layers above the declared ones (4.2.5)
    active_floor: float = 0.0  # a lower module is active (part of a higher state) when its g reaches this
    sweep_every: int = 0  # steps between learning sweeps of every module over the recent transitions (0: none)
    sweeps: int = 0  # batch sweeps of eq. 4.4 per learning sweep
    auto_after: int = 5000  # compose = "auto": learning steps before its inputs' dominant modules are sampled
    auto_samples: int = 2000  # samples the test of dependence is made on
    auto_every: int = 5  # learning steps between samples
    auto_threshold: float = 0.1  # the normalised mutual information from which two layers are dependent


@dataclass(frozen=True)
class LayerSpec:
    """One layer of the graph: a bottom layer on a state space of the sensors, or a higher layer on lower
    layers (5.3)."""

    name: str
    inputs: tuple[int, ...] = ()  # indices of the lower layers it reads (none: a bottom layer)
    compose: str = "single"  # how it composes them (5.3): single, multiplicative, complementary, or auto
    space: str = ""  # a bottom layer's state space, e.g. "perspective/ball"
    max_modules: int | None = None  # most modules (None: the layer parameters' max_modules)
    declared: bool = True  # False: stacked above the declared layers (4.2.5)

    @property
    def bottom(self) -> bool:
        return not self.inputs


@dataclass(frozen=True)
class Task:
    """A task given to task modules (5.5.1): a target situation in one or more bottom layers' spaces."""

    name: str
    targets: Mapping[int, Contribution]  # bottom layer index -> target contribution vector
    depth: int | None = None  # assigned up to this level only (0: the bottom layers; None: every layer)


@dataclass
class Segment:
    """One running action of a higher layer (keys are the layer's action keys: lower modules)."""

    start_keys: np.ndarray
    start_w: np.ndarray
    dominant: int | tuple[int, ...]  # dominant lower module key of each input (an int for one input)
    length: int = 0
    command: int | None = None  # action key commanded by a module of this layer, if any
    commander: int | None = None  # id of that module
    agree: np.ndarray | None = None  # action_reading "policy": per lower module, its policy's share of the
    agree_ids: np.ndarray | None = None  # executed bottom actions so far (and the lower ids it is aligned to)

    def dominants(self) -> tuple[int, ...]:
        return self.dominant if isinstance(self.dominant, tuple) else (self.dominant,)

    def state(self) -> dict[str, Any]:
        st = {"start_keys": self.start_keys.copy(), "start_w": self.start_w.copy(),
              "dominant": list(self.dominants()), "length": self.length, "command": self.command,
              "commander": self.commander}
        if self.agree is not None and self.agree_ids is not None:
            st["agree"], st["agree_ids"] = self.agree.copy(), self.agree_ids.copy()
        return st


Transition = tuple[np.ndarray, np.ndarray, int, np.ndarray, np.ndarray]  # s keys, s w, action key, s' keys, s' w


def _position(sorted_ids: np.ndarray, key: int) -> int | None:
    """Index of key in an increasing id array, None if absent."""
    i = int(np.searchsorted(sorted_ids, key))
    return i if i < len(sorted_ids) and sorted_ids[i] == key else None


class Clock:
    """The time of a higher layer: turns its inputs' activations into transitions of the layer."""

    def __init__(self, record: int):
        self.seg: Segment | None = None
        self.record: deque[Transition] = deque(maxlen=max(record, 1))

    def tick(self, p: Contribution | None, g: np.ndarray, lower_ids: np.ndarray,
             params: HierarchyParams) -> Transition | None:
        """One input (chapter 4): p is the pattern over the lower modules (by index), g their activations."""
        pk = None if p is None else (lower_ids[p.idx], p.w)
        return self.step(pk, [(g, lower_ids)], params)

    def step(self, p: tuple[np.ndarray, np.ndarray] | None, inputs: Sequence[tuple[np.ndarray, np.ndarray]],
             params: HierarchyParams, agree: np.ndarray | None = None) -> Transition | None:
        """Advance one bottom step; returns the finished transition of the layer, if one finished.

        ``p`` is the layer's state as (state keys, weights), None if it has none; ``inputs`` are, per input,
        the lower modules' goal state activations and their action keys in this layer. ``agree`` (one input
        on a bottom layer, ``action_reading = "policy"``): per lower module, how much of this step's executed
        bottom action its eq. 4.2 policy gave (see :meth:`LayerGraph._agreement`)."""
        if p is None:
            self.seg = None
            return None
        doms = [int(np.argmax(g)) for g, _ in inputs]
        one = len(inputs) == 1
        seg = self.seg

        def start(new: Sequence[int]) -> Segment:
            d = tuple(int(keys[i]) for (_, keys), i in zip(inputs, new, strict=True))
            return Segment(p[0], p[1], d[0] if one else d)

        if seg is None:
            self.seg = start(doms)
            return None
        curs = [_position(keys, d) for (_, keys), d in zip(inputs, seg.dominants(), strict=False)]
        if len(curs) != len(inputs) or any(c is None for c in curs):
            self.seg = start(doms)
            return None
        seg.length += 1
        if params.action_reading != "policy":
            agree = None
        if agree is not None:
            if seg.agree is None or seg.agree_ids is None or not np.array_equal(seg.agree_ids, inputs[0][1]):
                seg.agree, seg.agree_ids = np.zeros(agree.size), inputs[0][1].copy()
            seg.agree += agree
        changed = [d != c and g[d] > g[c] + params.hysteresis for (g, _), d, c in zip(inputs, doms, curs,
                                                                                         strict=True)]
        reached = False
        if seg.command is not None:
            for g, keys in inputs:
                ci = _position(keys, seg.command)
                if ci is not None:
                    reached = g[ci] >= params.reached_activation
                    break
        if not (any(changed) or reached or seg.length >= params.hold_cap):
            return None
        new = [d if ch else c for d, c, ch in zip(doms, curs, changed, strict=True)]
        if seg.command is not None:
            action = seg.command
        else:
            moved = [i for i, ch in enumerate(changed) if ch] or [0]
            i = max(moved, key=lambda i: (inputs[i][0][new[i]], -i))  # the strongest region moved into
            action = int(inputs[i][1][new[i]])
            if agree is not None and seg.agree.max() > 0:  # seg.agree was aligned to the inputs just above
                action = self._by_policy(seg.agree, inputs[0], action)
        tr = (seg.start_keys, seg.start_w, action, p[0], p[1])
        self.seg = start(new)
        return tr

    @staticmethod
    def _by_policy(a: np.ndarray, inp: tuple[np.ndarray, np.ndarray], region: int) -> int:
        """``action_reading = "policy"`` (issue 22, our reading of 4.2.3's "behavior activations of the lower
        modules"): the executed higher action is the lower module whose policy the motion followed most --
        the largest share of the executed bottom actions over the transition -- the region moved into if its
        policy followed it as much as any, else among the tied modules the most active now. Why: read as the
        region moved into, "module j" means "reach j's region", but commanding j runs j's policy towards j's
        goal; where j's region begins far from its goal (g 0.002-0.03), the layer above learned commands whose
        policies drove the robots into the far wall."""
        g, keys = inp
        best = a >= a.max() - 1e-9
        r = _position(keys, region)
        if r is not None and best[r]:
            return region
        j = int(np.flatnonzero(best)[np.argmax(g[best])])
        return int(keys[j])

    def forget(self, key: int) -> None:
        """A lower module vanished: a running action that refers to it ends without a transition."""
        if self.seg is not None and (key in self.seg.dominants() or key == self.seg.command):
            self.seg = None


@dataclass
class BottomSegment:
    """The running bottom transition: where the action started, the action, how many steps so far."""

    start: Contribution
    action: Contribution
    length: int = 0

    def state(self) -> dict[str, Any]:
        return {"start": (self.start.idx.copy(), self.start.w.copy()),
                "action": (self.action.idx.copy(), self.action.w.copy()), "length": self.length}


def nearest_state(c: Contribution) -> int:
    return int(c.idx[np.argmax(c.w)])


def _same(a: Contribution, b: Contribution) -> bool:
    if a is b:
        return True
    return a.idx.size == b.idx.size and bool((a.idx == b.idx).all()) and bool((np.abs(a.w - b.w) < 1e-9).all())


def _contrib(st: Any) -> Contribution | None:
    return None if st is None else Contribution(np.array(st[0]), np.array(st[1]))


class LayerGraph:
    """Layers of learning modules over one or more bottom state spaces, learning from one stream of
    experience: every module of every layer learns from every transition of its layer (off-policy)."""

    def __init__(self, specs: Sequence[LayerSpec], n_states: Sequence[int], n_actions: int,
                 params: HierarchyParams):
        self.p = params
        self.specs: list[LayerSpec] = list(specs)
        self.layers: list[Layer] = []
        bottoms = [k for k, s in enumerate(self.specs) if s.bottom]
        if len(n_states) != len(bottoms):
            raise ValueError(f"{len(bottoms)} bottom layers but {len(n_states)} state space sizes")
        self.bottoms: tuple[int, ...] = tuple(bottoms)
        sizes = dict(zip(bottoms, n_states, strict=True))
        for k, spec in enumerate(self.specs):
            if any(i >= k for i in spec.inputs):
                raise ValueError(f"layer {spec.name!r}: its inputs must come before it")
            if spec.bottom:
                self.layers.append(Layer(k, np.arange(sizes[k]), np.arange(n_actions),
                                         self._params(spec), bottom=True))
            else:
                self.layers.append(self._new_layer(k, spec))
        L = len(self.layers)
        self.clocks: list[Clock | None] = [None if s.bottom else Clock(params.record) for s in self.specs]
        self.clocks.append(Clock(params.record))  # clocks[L]: the record of the top layer, to stack on
        self.state: list[Contribution | None] = [None] * L  # each layer's current state
        self.g: list[np.ndarray] = [np.zeros(0) for _ in range(L)]  # each layer's goal state activations now
        self.prevs: list[Contribution | None] = [None] * len(bottoms)
        self.segs: list[BottomSegment | None] = [None] * len(bottoms)
        self.steps = 0  # learning steps so far
        self.tasks: list[Task] = []
        self.task_ids: dict[tuple[str, int], int] = {}  # (task, layer) -> id of its task module
        self.auto_samples: dict[int, list[tuple[int, int]]] = {k: [] for k, s in enumerate(self.specs)
                                                              if s.compose == "auto"}
        self.auto_choices: dict[int, dict] = {}  # layer -> the test of dependence that chose its composition

    # -- structure ------------------------------------------------------------------------------------
    def _params(self, spec: LayerSpec) -> LayerParams:
        base = self.p.bottom if spec.bottom else self.p.higher
        return base if spec.max_modules is None else replace(base, max_modules=spec.max_modules)

    def _new_layer(self, k: int, spec: LayerSpec) -> Layer:
        if spec.compose == "auto":  # undecided: no states, no actions until the test of dependence
            return Layer(k, np.zeros(0, np.int64), np.zeros(0, np.int64), self._params(spec), bottom=False)
        ids = [self.layers[i].ids for i in spec.inputs]
        n_parts = len(spec.inputs) if spec.compose == "multiplicative" else 1
        return Layer(k, state_keys(spec.compose, ids), action_keys(spec.compose, ids), self._params(spec),
                     n_parts, bottom=False)

    def is_bottom(self, k: int) -> bool:
        return self.specs[k].bottom

    def uppers(self, k: int) -> list[int]:
        """The layers that read layer k."""
        return [u for u, s in enumerate(self.specs) if k in s.inputs]

    def spaces_below(self, k: int) -> frozenset[int]:
        """The bottom layers under layer k (itself, for a bottom layer)."""
        if self.specs[k].bottom:
            return frozenset((k,))
        return frozenset().union(*(self.spaces_below(i) for i in self.specs[k].inputs))

    def level(self, k: int) -> int:
        s = self.specs[k]
        return 0 if s.bottom else 1 + max(self.level(i) for i in s.inputs)

    def reads_one_bottom(self) -> bool:
        """Whether some layer's clock reads exactly one bottom layer -- the only place ``action_reading =
        "policy"`` acts (a layer on one bottom, or layers stacked on a bottom top)."""
        one = any(len(s.inputs) == 1 and self.specs[s.inputs[0]].bottom for s in self.specs)
        return one or (self.p.stack and self.specs[self.stack_base()].bottom)

    def stack_base(self) -> int:
        """The last declared layer: stacked layers grow above it (4.2.5)."""
        return max(k for k, s in enumerate(self.specs) if s.declared)

    @property
    def prev(self) -> Contribution | None:
        return self.prevs[0]

    @prev.setter
    def prev(self, c: Contribution | None) -> None:
        self.prevs[0] = c

    # -- one step --------------------------------------------------------------------------------------
    def begin(self) -> None:
        """A new trial: no transition joins the last situation of the previous trial to the next."""
        self.prevs = [None] * len(self.bottoms)
        self.segs = [None] * len(self.bottoms)
        for c in self.clocks:
            if c is not None:
                c.seg = None

    def observe_all(self, situations: Sequence[Contribution | None], a0: Contribution | None, learn: bool = True,
                    distribute: bool = True) -> list[ModuleEvent | str]:
        """The bottom situations (one per bottom layer) after the executed action a0: learn (all modules of
        all layers, off-policy), self-distribute, and update every layer's state and goal state activations."""
        events: list[ModuleEvent | str] = []
        agree: dict[int, np.ndarray] = {}
        for j, b in enumerate(self.bottoms):
            s0 = situations[j]
            layer = self.layers[b]
            if learn and self.p.action_reading == "policy" and a0 is not None and self.prevs[j] is not None:
                agree[b] = self._agreement(layer, self.prevs[j], a0)
            if learn and self._bottom_tick(j, s0, a0):
                seg = self.segs[j]
                layer.learn(seg.start, seg.action, s0)
                self.segs[j] = None
                if distribute and not layer.keep_goals:
                    ev = layer.distribute(s0)
                    if ev is not None:
                        events += self._changed(ev)
            self.prevs[j] = s0
            self.state[b] = s0
            self.g[b] = layer.activations(s0)
        L = len(self.layers)
        for k in range(L + 1):
            if k < L and self.specs[k].bottom:
                continue
            p, pk, inputs = self._compose(k)
            tr = self.clocks[k].step(pk, inputs, self.p, self._agreement_of(k, inputs, agree) if agree else None)
            if tr is not None and learn:
                if k < L:
                    events += self._learn_higher(k, tr, distribute)
                else:
                    self.clocks[k].record.append(tr)
            if k < L:
                self.state[k] = p
                self.g[k] = self.layers[k].activations(p)
        if learn:
            self.steps += 1
            if self.auto_samples:
                events += self._sample_auto()
            if self.p.sweep_every and self.steps % self.p.sweep_every == 0:
                for layer in self.layers:
                    layer.sweep(self.p.sweeps)
            if self.p.stack and self.steps % self.p.layer_every == 0:
                events += self.restack()
        return events

    def _agreement_of(self, k: int, inputs: list[tuple[np.ndarray, np.ndarray]],
                      agree: dict[int, np.ndarray]) -> np.ndarray | None:
        """The agreement (see :meth:`_agreement`) for the clock of layer k (k = len(layers): the record above
        the top), if k reads one bottom layer and the agreement covers that layer's modules."""
        lower = k - 1 if k >= len(self.layers) else (self.specs[k].inputs[0] if len(self.specs[k].inputs) == 1
                                                      else None)
        ag = agree.get(lower) if lower is not None and len(inputs) == 1 else None
        return ag if ag is not None and ag.size == inputs[0][0].size else None

    @staticmethod
    def _agreement(layer: Layer, s: Contribution, a: Contribution) -> np.ndarray:
        """Per module of a bottom layer: the share of the executed action a (a contribution over the
        representative actions) that its eq. 4.2 policy gives at the situation s it was executed from,
        counting only the representative states where the module has learned a value -> (M,)."""
        if layer.n_modules == 0:
            return np.zeros(0)
        Qs = layer.Q[:, s.idx, :]  # (M, k, A)
        best = Qs.argmax(axis=2)
        known = Qs.max(axis=2) > 0
        wa = np.zeros(layer.n_actions)
        wa[a.idx] = a.w
        return (known * wa[best]) @ s.w

    def _compose(self, k: int) -> tuple[Contribution | None, tuple[np.ndarray, np.ndarray] | None,
                                        list[tuple[np.ndarray, np.ndarray]]]:
        """Layer k's state (by index and by keys) from its inputs, and its inputs' activations with their
        action keys (for its clock). k = len(layers): the would-be layer above the top."""
        if k < len(self.layers) and self.specs[k].compose == "auto":
            return None, None, []
        if k >= len(self.layers) or self.specs[k].compose == "single":
            lo = k - 1 if k >= len(self.layers) else self.specs[k].inputs[0]
            lower = self.layers[lo]
            p = activation_pattern(self._active(self.g[lo]), self.p.pattern_floor) if lower.n_modules else None
            return p, None if p is None else (lower.ids[p.idx], p.w), [(self.g[lo], lower.ids)]
        spec, layer = self.specs[k], self.layers[k]
        gs = [self._active(self.g[i]) for i in spec.inputs]
        ids = [self.layers[i].ids for i in spec.inputs]
        if any(g.size != len(i) for g, i in zip(gs, ids, strict=True)):
            return None, None, []
        out = compose(spec.compose, gs, ids, self.p.pattern_floor)
        akeys = [np.asarray(i, np.int64) + part * STRIDE for part, i in enumerate(ids)]
        if spec.compose == "complementary":  # one pattern: one dominant module over all inputs
            inputs = [(np.concatenate(gs), np.concatenate(akeys))]
        else:
            inputs = list(zip(gs, akeys, strict=True))
        if out is None:
            return None, None, inputs
        p = layer.to_index(*out)
        return p, out, inputs

    def _active(self, g: np.ndarray) -> np.ndarray:
        """The active lower modules' activations (the others 0): "no active modules on the lower layer"
        (5.3.2) needs a notion of active; ours is g >= ``active_floor`` (0: every module, as in ch. 4)."""
        f = self.p.active_floor
        return g if f <= 0 else np.where(g >= f, g, 0.0)

    def _bottom_tick(self, j: int, s0: Contribution | None, a0: Contribution | None) -> bool:
        """Advance bottom layer j's transition by the step prev -(a0)-> s0; True when it ends at s0."""
        prev = self.prevs[j]
        if s0 is None or a0 is None or prev is None:
            self.segs[j] = None
            return False
        seg = self.segs[j]
        if seg is not None and not _same(seg.action, a0):
            seg = None  # the action changed before the state did: start again from here
        if seg is None:
            seg = BottomSegment(prev, a0)
        self.segs[j] = seg
        seg.length += 1
        return nearest_state(s0) != nearest_state(seg.start) or seg.length >= self.p.bottom_cap

    def _learn_higher(self, k: int, tr: Transition, distribute: bool) -> list[ModuleEvent | str]:
        layer = self.layers[k]
        sk, sw, akey, nk, nw = tr
        self.clocks[k].record.append(tr)
        s, a, s2 = layer.to_index(sk, sw), layer.to_index(np.array([akey]), np.ones(1), True), \
            layer.to_index(nk, nw)
        events: list[ModuleEvent | str] = []
        if s is None or a is None or s2 is None:
            return events
        layer.learn(s, a, s2)
        if distribute and not layer.keep_goals:
            ev = layer.distribute(s2)
            if ev is not None:
                events += self._changed(ev)
        return events

    def _keys_of(self, u: int, part: int, module_id: int) -> tuple[np.ndarray, np.ndarray]:
        """The state and action keys of layer u that refer to lower module ``module_id`` of its input
        ``part`` (the states: those present now, and for an added module those it brings)."""
        spec, up = self.specs[u], self.layers[u]
        akey = np.array([action_key(spec.compose, part, module_id)], np.int64)
        if spec.compose != "multiplicative":
            return akey.copy(), akey
        ids = [self.layers[i].ids for i in spec.inputs]
        ids[part] = np.array([module_id], np.int64)
        new = state_keys(spec.compose, ids)
        have = up.state_keys[component(up.state_keys, part, len(spec.inputs)) == module_id]
        return np.union1d(new, have), akey

    def _changed(self, ev: ModuleEvent) -> list[ModuleEvent | str]:
        """Propagate a module change of layer k to the layers that read it (and further up)."""
        out: list[ModuleEvent | str] = [ev]
        k = ev.layer
        ups = self.uppers(k)
        for u in ups:
            up, spec = self.layers[u], self.specs[u]
            if spec.compose == "auto":  # undecided: built on the lower modules present when it is decided
                continue
            part = spec.inputs.index(k)
            sk, ak = self._keys_of(u, part, ev.module)
            if ev.kind == "added":
                up.insert_keys(sk, ak)
            elif ev.kind == "moved":  # same id, another goal: the layer above learns about it afresh
                if self.p.forget_on_move:
                    up.forget_keys(sk, ak)
                self.clocks[u].forget(int(ak[0]))
            elif ev.kind == "deleted":
                self.clocks[u].forget(int(ak[0]))
                lower = (part, ev.module) if spec.compose == "multiplicative" else None
                for e in up.remove_keys(sk, ak, lower):
                    out += self._changed(e)
        if not ups and ev.kind == "deleted" and k == len(self.layers) - 1:
            self.clocks[k + 1].forget(ev.module)
        return out

    # -- growth (5.6.3 (1)) ------------------------------------------------------------------------------
    def add_layers(self, specs: Sequence[LayerSpec], n_states: Sequence[int], n_actions: int
                   ) -> list[ModuleEvent | str]:
        """New state features (5.6.3 (1)): append layers -- bottom ones on new spaces (their sizes in
        ``n_states``, in order) and higher ones on any layers -- while the graph runs. The layers already there
        are left as they are: no array of theirs changes (their keys, modules and Q-tables); new layers start
        with no modules and get their task modules. ``specs``' inputs index the graph after the addition.
        Stacked layers (4.2.5) above the declared ones are removed first (they are grown again on the new top)."""
        events: list[ModuleEvent | str] = []
        base = self.stack_base()
        if base < len(self.layers) - 1:
            events.append(f"layers {base + 1}-{len(self.layers) - 1} removed (stacked; layers are added)")
            for j in range(base + 1, len(self.layers)):
                for task in self.tasks:
                    self.task_ids.pop((task.name, j), None)
            del self.layers[base + 1:]
            del self.specs[base + 1:]
            del self.clocks[base + 2:]
            del self.state[base + 1:]
            del self.g[base + 1:]
        sizes = list(n_states)
        if sum(1 for sp in specs if sp.bottom) != len(sizes):
            raise ValueError(f"{sum(1 for sp in specs if sp.bottom)} new bottom layers but {len(sizes)} sizes")
        k0 = len(self.layers)
        for spec in specs:
            k = len(self.layers)
            if any(i >= k for i in spec.inputs):
                raise ValueError(f"layer {spec.name!r}: its inputs must come before it")
            if spec.bottom:
                self.layers.append(Layer(k, np.arange(sizes.pop(0)), np.arange(n_actions), self._params(spec),
                                         bottom=True))
                self.bottoms = self.bottoms + (k,)
                self.prevs.append(None)
                self.segs.append(None)
            else:
                self.layers.append(self._new_layer(k, spec))
            self.specs.append(spec)
            self.clocks.insert(k, None if spec.bottom else Clock(self.p.record))
            self.state.append(None)
            self.g.append(np.zeros(0))
            if spec.compose == "auto":
                self.auto_samples[k] = []
            events.append(f"layer {spec.name} added" + (f" on {spec.space}" if spec.bottom else
                                                         " on " + ", ".join(self.specs[i].name for i in spec.inputs)))
        self.clocks[-1] = Clock(self.p.record)  # the top's record starts again on the new top
        if self.tasks:
            events += self._assign_from(k0)
        return events

    # -- the choice of approach (chapter 6's future work) ---------------------------------------------------
    def dominant(self, k: int) -> int:
        """Layer k's dominant module: the id of its active module with the highest goal state activation, -1
        if none is active."""
        g = self._active(self.g[k]) if self.g[k].size == self.layers[k].n_modules else np.zeros(0)
        if g.size == 0 or g.max() <= 0:
            return -1
        return int(self.layers[k].ids[int(np.argmax(g))])

    def _sample_auto(self) -> list[ModuleEvent | str]:
        """compose = "auto": sample the inputs' dominant modules every ``auto_every`` steps from step
        ``auto_after``; with ``auto_samples`` samples, the test of dependence (:func:`lab.learn.dependence.choose`)
        picks complementary for dependent inputs, multiplicative for independent ones, and the layer is built."""
        from lab.learn.dependence import choose

        p = self.p
        events: list[ModuleEvent | str] = []
        if self.steps < p.auto_after or (self.steps - p.auto_after) % max(p.auto_every, 1):
            return events
        for k in list(self.auto_samples):
            spec = self.specs[k]
            self.auto_samples[k].append(tuple(self.dominant(i) for i in spec.inputs))
            if len(self.auto_samples[k]) < p.auto_samples:
                continue
            x = np.array(self.auto_samples.pop(k))
            c = choose(x[:, 0], x[:, 1], threshold=p.auto_threshold, seed=k)
            self.auto_choices[k] = {"layer": spec.name, "inputs": [self.specs[i].name for i in spec.inputs],
                                    "step": self.steps, **c.as_dict()}
            events.append(f"layer {spec.name}: auto chose {c.compose} for "
                          f"{' and '.join(self.specs[i].name for i in spec.inputs)}: {c.reason()}")
            events += self.decide_compose(k, c.compose)
        return events

    def decide_compose(self, k: int, compose_kind: str) -> list[ModuleEvent | str]:
        """Give an undecided layer its composition: it is built on its inputs' modules now, and gets its task
        modules."""
        self.specs[k] = replace(self.specs[k], compose=compose_kind)
        self.auto_samples.pop(k, None)
        self.layers[k] = self._new_layer(k, self.specs[k])
        self.clocks[k] = Clock(self.p.record)
        self.g[k] = np.zeros(0)
        self.state[k] = None
        for u in self.uppers(k):  # layers on it were built on its (empty) modules: nothing to carry over
            if self.specs[u].compose != "auto":
                self.layers[u] = self._new_layer(u, self.specs[u])
        return self._assign_from(k) if self.tasks else []

    # -- task modules (5.5.1) -----------------------------------------------------------------------------
    def assign_tasks(self, tasks: Sequence[Task]) -> list[ModuleEvent | str]:
        """Give each task to one module of every layer that contains the task's spaces (5.5.1: "We assign tasks
        ... to several modules for stability of assignment system of other modules"): in a bottom layer, the
        module whose goal is the target's nearest representative state; in a higher layer, the module whose
        goal is the state of its inputs' task modules -- on a multiplicative layer whose inputs hold the task
        in one input only, the *marginal* of that input's task module (every state in which that input is at
        its task module: "reach the ball", whatever the goal does). Layers stacked later get theirs when they
        are added. Task modules learn like the others; the self-distribution never moves or deletes them.
        Assigning tasks releases the old task modules."""
        self.release_tasks()
        self.tasks = list(tasks)
        return self._assign_from(0)

    def release_tasks(self) -> None:
        """No tasks any more: the task modules become ordinary modules (4.2.4 may move or delete them)."""
        self.tasks = []
        self.task_ids = {}
        for layer in self.layers:
            layer.release()

    def task_module(self, task: str, k: int) -> int | None:
        """The index of the task's module in layer k (None if it has none)."""
        mid = self.task_ids.get((task, k))
        return None if mid is None else self.layers[k].module_index(mid)

    def task_coverage(self, task: str) -> list[dict[str, Any]]:
        """What the task's modules have learned from, per layer holding one (5.5.1): the learning transitions
        the layer counted (``Layer.visits``: the nearest state of each), how many of them were in the task
        module's goal -- 0: the layer never experienced the target, and its task module's values are 0
        everywhere (eq. 4.4 has no reward to spread) -- and at how many other representative states the task
        module could handle the situation (g >= ``handle_threshold``, 4.2.6)."""
        out = []
        for k, layer in enumerate(self.layers):
            m = self.task_module(task, k)
            if m is None or layer.n_states == 0:
                continue
            idx = np.arange(layer.n_states)
            at = layer.at_goal(idx)[m]
            g = layer.state_activations(idx)[m]
            out.append({"layer": self.specs[k].name, "states": int(layer.n_states),
                        "transitions": int(layer.visits.sum()), "target_visits": int(layer.visits[at].sum()),
                        "handles": int((g[~at] >= self.p.handle_threshold).sum())})
        return out

    def _assign_from(self, k0: int) -> list[ModuleEvent | str]:
        events: list[ModuleEvent | str] = []
        for k in range(k0, len(self.layers)):
            layer = self.layers[k]
            for task in self.tasks:
                if task.depth is not None and self.level(k) > task.depth:
                    continue
                goal = self._task_goal(k, task)
                if goal is None:
                    continue
                if goal[0] == "state":
                    mid, ev = layer.assign(goal[1])
                else:
                    mid, ev = layer.assign_marginal(goal[1], goal[2])
                self.task_ids[(task.name, k)] = mid
                if ev is not None:
                    events += self._changed(ev)
                name = "" if len(self.tasks) == 1 and task.name == "target" else f" ({task.name})"
                events.append(f"layer {k}: module {mid} is the task module{name}")
        return events

    def _task_goal(self, k: int, task: Task) -> tuple | None:
        """Where the task's module of layer k has its goal: ("state", index) or ("marginal", input, id)."""
        spec, layer = self.specs[k], self.layers[k]
        if spec.compose == "auto":
            return None
        if spec.bottom:
            t = task.targets.get(k)
            return None if t is None else ("state", nearest_state(t))
        subs = []
        for i in spec.inputs:
            m = self.task_module(task.name, i)
            subs.append(None if m is None else int(self.layers[i].ids[m]))
        if all(s is None for s in subs):
            return None
        if spec.compose == "multiplicative":
            if any(s is None for s in subs):
                part = next(p for p, s in enumerate(subs) if s is not None)
                return "marginal", part, subs[part]
            key = state_keys("multiplicative", [np.array([s]) for s in subs])[0]
        else:
            part = next(p for p, s in enumerate(subs) if s is not None)
            key = action_key(spec.compose, part, subs[part])
        i = _position(layer.state_keys, int(key))
        return None if i is None else ("state", i)

    # -- the target in a layer (5.4) --------------------------------------------------------------------
    def target_in(self, k: int, targets: Mapping[int, Contribution], nearest) -> Contribution | None:
        """5.4 step 4: the target state in layer k's space from target situations in bottom spaces: the
        states of the lower modules nearest the target (``nearest(layer, target) -> module index``); on a
        multiplicative layer whose inputs do not all hold the target, every state of the others (uniform)."""
        spec = self.specs[k]
        if spec.bottom:
            return targets.get(k)
        subs = []
        for i in spec.inputs:
            t = self.target_in(i, targets, nearest)
            lower = self.layers[i]
            subs.append(None if t is None or lower.n_modules == 0 else int(lower.ids[nearest(lower, t)]))
        return self._target_from(k, subs)

    def target_above(self, k: int, m: int, up: int) -> Contribution | None:
        """4.2.6: the target moves to a higher layer -- the state that is module m of layer k there."""
        subs = [int(self.layers[k].ids[m]) if i == k else None for i in self.specs[up].inputs]
        return self._target_from(up, subs)

    def _target_from(self, k: int, subs: Sequence[int | None]) -> Contribution | None:
        spec, layer = self.specs[k], self.layers[k]
        if all(s is None for s in subs) or layer.n_states == 0:
            return None
        if spec.compose == "multiplicative":
            hit = np.ones(layer.n_states, bool)
            for part, s in enumerate(subs):
                if s is not None:
                    hit &= component(layer.state_keys, part, len(subs)) == s
            idx = np.flatnonzero(hit)
            return None if idx.size == 0 else Contribution(idx, np.full(idx.size, 1.0 / idx.size))
        keys = [action_key(spec.compose, part, s) for part, s in enumerate(subs) if s is not None]
        idx = np.array([i for i in (_position(layer.state_keys, key) for key in keys) if i is not None], np.int64)
        if idx.size == 0:
            return None
        return Contribution.one(int(idx[0])) if idx.size == 1 else Contribution(idx, np.full(idx.size,
                                                                                           1.0 / idx.size))

    # -- stacking (4.2.5) --------------------------------------------------------------------------------
    def restack(self) -> list[ModuleEvent | str]:
        """Remove stacked layers above a layer with at most one module; add a layer if the top has more than
        one."""
        events: list[ModuleEvent | str] = []
        for k in range(self.stack_base(), len(self.layers) - 1):
            if self.layers[k].n_modules <= 1:
                for j in range(len(self.layers) - 1, k, -1):
                    events.append(f"layer {j} removed (layer {k} has {self.layers[k].n_modules} module)")
                for j in range(k + 1, len(self.layers)):
                    for task in self.tasks:
                        self.task_ids.pop((task.name, j), None)
                del self.layers[k + 1:]
                del self.specs[k + 1:]
                del self.clocks[k + 2:]
                del self.state[k + 1:]
                del self.g[k + 1:]
                break
        top = self.layers[-1]
        if top.n_modules > 1 and len(self.layers) < self.p.max_layers:
            events += self.add_layer()
        return events

    def add_layer(self) -> list[ModuleEvent | str]:
        """A new top layer on the current top's modules, grown on the record of the top's transitions."""
        k = len(self.layers)
        lower = self.layers[-1]
        spec = LayerSpec(f"layer {k}", (k - 1,), "single", declared=False)
        layer = Layer(k, lower.ids, lower.ids, self.p.higher)
        self.specs.append(spec)
        self.layers.append(layer)
        self.state.append(None)
        self.g.append(np.zeros(0))
        clock = self.clocks[k]
        record = list(clock.record)
        clock.record.clear()
        self.clocks.append(Clock(self.p.record))
        events: list[ModuleEvent | str] = [f"layer {k} added on {lower.n_modules} modules of layer {k - 1}"]
        events += self._assign_from(k)
        for tr in record:
            events += self._learn_higher(k, tr, True)
        return events

    # -- save / restore -------------------------------------------------------------------------------------
    def save(self) -> dict[str, Any]:
        def contrib(c: Contribution | None):
            return None if c is None else (c.idx.copy(), c.w.copy())

        return {"specs": [{"name": s.name, "inputs": list(s.inputs), "compose": s.compose, "space": s.space,
                           "max_modules": s.max_modules, "declared": s.declared} for s in self.specs],
                "layers": [layer.state() for layer in self.layers],
                "clocks": [None if c is None else {"seg": c.seg.state() if c.seg else None,
                                                   "record": [tuple(np.array(x) for x in t) for t in c.record]}
                           for c in self.clocks],
                "prevs": [contrib(c) for c in self.prevs],
                "segs": [s.state() if s else None for s in self.segs], "steps": self.steps,
                "tasks": [{"name": t.name, "targets": {int(k): contrib(c) for k, c in t.targets.items()},
                           "depth": t.depth} for t in self.tasks],
                "task_ids": [[name, int(k), int(mid)] for (name, k), mid in self.task_ids.items()],
                "auto_choices": [[int(k), c] for k, c in self.auto_choices.items()]}

    def restore(self, st: dict[str, Any]) -> None:
        self.specs = [LayerSpec(s["name"], tuple(s["inputs"]), s["compose"], s["space"], s["max_modules"],
                                s["declared"]) for s in st["specs"]]
        self.layers = [Layer.from_state(ls, self._params(spec)) for ls, spec in zip(st["layers"], self.specs,
                                                                                     strict=True)]
        self.clocks = []
        for cs in st["clocks"]:
            if cs is None:
                self.clocks.append(None)
                continue
            c = Clock(self.p.record)
            if cs["seg"] is not None:
                s = cs["seg"]
                d = tuple(int(x) for x in s["dominant"])
                c.seg = Segment(np.array(s["start_keys"]), np.array(s["start_w"]), d[0] if len(d) == 1 else d,
                                int(s["length"]), s["command"], s["commander"])
                if s.get("agree") is not None:
                    c.seg.agree, c.seg.agree_ids = np.array(s["agree"], float), np.array(s["agree_ids"], np.int64)
            c.record.extend((np.array(t[0]), np.array(t[1]), int(t[2]), np.array(t[3]), np.array(t[4]))
                            for t in cs["record"])
            self.clocks.append(c)
        self.prevs = [_contrib(c) for c in st["prevs"]]
        self.segs = [None if sg is None else BottomSegment(_contrib(sg["start"]), _contrib(sg["action"]),
                                                           int(sg["length"])) for sg in st["segs"]]
        self.steps = int(st["steps"])
        self.tasks = [Task(t["name"], {int(k): _contrib(c) for k, c in t["targets"].items()}, t.get("depth"))
                      for t in st["tasks"]]
        self.task_ids = {(name, int(k)): int(mid) for name, k, mid in st["task_ids"]}
        self.auto_choices = {int(k): c for k, c in st.get("auto_choices", [])}
        self.auto_samples = {k: [] for k, s in enumerate(self.specs) if s.compose == "auto"}  # sampled anew
        self.state = [None] * len(self.layers)
        self.g = [np.zeros(layer.n_modules) for layer in self.layers]
        self.refresh()

    def refresh(self) -> None:
        """Recompute every layer's state and activations from the bottom situations (no learning)."""
        for j, b in enumerate(self.bottoms):
            self.state[b] = self.prevs[j]
            self.g[b] = self.layers[b].activations(self.prevs[j])
        for k in range(len(self.layers)):
            if self.specs[k].bottom:
                continue
            p, _, _ = self._compose(k)
            self.state[k] = p
            self.g[k] = self.layers[k].activations(p)


def check_graph(decl: Sequence[tuple[str, str, tuple[str, ...], str]], spaces: Sequence[str]) -> str:
    """A declared graph's problem in one line ('' if none): ``decl`` holds (name, compose or 'bottom',
    inputs, space) per layer. Refused: a duplicate name, an unknown space, composition or input, a higher
    layer with no input, a single layer with more than one input, a cycle."""
    names = [d[0] for d in decl]
    allowed = ", ".join(names) or "(none)"
    for name, comp, inputs, space in decl:
        if names.count(name) > 1:
            return f"layer {name!r} is declared twice"
        if comp == "bottom":
            if space not in spaces:
                return f"layer {name!r}: unknown space {space!r}; allowed: " + ", ".join(spaces)
            continue
        if comp not in COMPOSITIONS + ("auto",):
            return f"layer {name!r}: unknown composition {comp!r}; allowed: " + ", ".join(COMPOSITIONS + ("auto",))
        if not inputs:
            return f"layer {name!r}: a {comp} layer needs at least one input (a lower layer); allowed: {allowed}"
        for i in inputs:
            if i not in names:
                return f"layer {name!r}: unknown input {i!r}; allowed: {allowed}"
            if i == name:
                return f"layer {name!r}: reads itself (a cycle); a layer reads lower layers only"
        if len(set(inputs)) != len(inputs):
            return f"layer {name!r}: an input is listed twice"
        if comp == "single" and len(inputs) != 1:
            return f"layer {name!r}: a single layer reads exactly one lower layer, got {len(inputs)}"
        if comp == "auto" and len(inputs) != 2:
            return f"layer {name!r}: an auto layer reads exactly two lower layers (the test of dependence), " \
                   f"got {len(inputs)}"
    graph = {d[0]: d[2] for d in decl}
    state: dict[str, int] = {}

    def visit(n: str, path: tuple[str, ...]) -> str:
        if state.get(n) == 2:
            return ""
        if state.get(n) == 1:
            cyc = path[path.index(n):] + (n,)
            return f"layer {n!r}: a cycle ({' -> '.join(cyc)}); a layer reads lower layers only"
        state[n] = 1
        for i in graph[n]:
            problem = visit(i, path + (n,))
            if problem:
                return problem
        state[n] = 2
        return ""

    for n in names:
        problem = visit(n, ())
        if problem:
            return problem
    return ""


def order_graph(decl: Sequence[tuple[str, str, tuple[str, ...], str]]) -> list[int]:
    """Declaration indices ordered by level (bottoms first), declaration order within a level."""
    graph = {d[0]: d[2] for d in decl}
    memo: dict[str, int] = {}

    def level(n: str) -> int:
        if n not in memo:
            memo[n] = 0 if not graph[n] else 1 + max(level(i) for i in graph[n])
        return memo[n]

    return sorted(range(len(decl)), key=lambda j: (level(decl[j][0]), j))
