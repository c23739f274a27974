"""The multi-layered learning system (4.2.3, 4.2.5, 4.2.6; Fig. 5.2): layers stacked on layers.

Layer 0 sees the bottom situation (a contribution vector over the image grids) and acts with wheel torques.
Layer k+1's state is the normalised pattern of the goal state activations of layer k's modules; its
representative actions are behavior activations of layer k's modules (4.2.3).

*Time at the bottom.* An action lasts until the state changes (as in ch. 3 and Asada's vision-based
learning): a bottom transition runs from the situation where an action started to the first situation
whose nearest representative state differs, or until the executed action changes, or a cap of steps. At
30 ms per step most steps stay within one grid cell; learning from every step makes "stop" and slow actions
self-loops whose Q tracks gamma V, and the differences between actions drown in the noise.

*Time in a higher layer.* A higher layer's action lasts until its state changes -- the lower module with
the highest goal state activation (the *dominant* one: the region the robot is in, Fig. 5.2) changes --
or the activated lower module reaches its goal, or a cap of lower steps. That interval is one transition
of the higher layer. While the robot only explores, the executed higher action is inferred from the
transition: "a motion to a close region as a behavior" (Fig. 5.2), i.e. the behavior activation of the lower
module whose region the robot moved into. When a higher module is in control, it is the behavior
activation that module sent.

*Stacking (4.2.5).* Layers are added while the top layer has more than one module. The top layer's
transitions are recorded even before a layer exists above it, so a new layer is grown by running its
learning and self-distribution over that record (our choice: the thesis does not say how a new layer
starts). A layer built on a single module has a single state and nothing to learn; layers above a layer
with at most one module are removed. A layer keeps fewer modules than states (4.2.5, see
:meth:`~lab.learn.modules.Layer.distribute`), so a layer on two modules has one and the stacking stops.

*Task strategy (4.2.6).* :class:`TaskStrategy`.
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from lab.learn.cq import Contribution
from lab.learn.modules import Layer, LayerParams, ModuleEvent
from lab.learn.snapshots import Escalation
from lab.learn.spaces import activation_pattern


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
    max_layers: int = 6
    layer_every: int = 5000  # bottom steps between checks whether to add (or remove) a layer
    record: int = 5000  # transitions of the top layer's clock kept to grow a new layer on
    handle_threshold: float = 0.3  # 4.2.6: a module can handle the situation if its g there is above this


@dataclass
class Segment:
    """One running action of a higher layer (keys are lower module ids)."""

    start_keys: np.ndarray
    start_w: np.ndarray
    dominant: int  # lower module id
    length: int = 0
    command: int | None = None  # lower module id commanded by a module of this layer, if any
    commander: int | None = None  # id of that module

    def state(self) -> dict[str, Any]:
        return {"start_keys": self.start_keys.copy(), "start_w": self.start_w.copy(), "dominant": self.dominant,
                "length": self.length, "command": self.command, "commander": self.commander}


Transition = tuple[np.ndarray, np.ndarray, int, np.ndarray, np.ndarray]  # s keys, s w, action key, s' keys, s' w


def _position(sorted_ids: np.ndarray, key: int) -> int | None:
    """Index of key in an increasing id array, None if absent."""
    i = int(np.searchsorted(sorted_ids, key))
    return i if i < len(sorted_ids) and sorted_ids[i] == key else None


class Clock:
    """The time of higher layer k: turns the lower layer's activations into transitions of layer k."""

    def __init__(self, record: int):
        self.seg: Segment | None = None
        self.record: deque[Transition] = deque(maxlen=max(record, 1))

    def tick(self, p: Contribution | None, g: np.ndarray, lower_ids: np.ndarray,
             params: HierarchyParams) -> Transition | None:
        """Advance one bottom step; returns the finished transition of layer k, if one finished."""
        if p is None:
            self.seg = None
            return None
        dom = int(np.argmax(g))
        seg = self.seg
        if seg is None:
            self.seg = Segment(lower_ids[p.idx], p.w, int(lower_ids[dom]))
            return None
        cur = _position(lower_ids, seg.dominant)
        if cur is None:
            self.seg = Segment(lower_ids[p.idx], p.w, int(lower_ids[dom]))
            return None
        seg.length += 1
        changed = dom != cur and g[dom] > g[cur] + params.hysteresis
        reached = False
        if seg.command is not None:
            ci = _position(lower_ids, seg.command)
            reached = ci is not None and g[ci] >= params.reached_activation
        if not (changed or reached or seg.length >= params.hold_cap):
            return None
        new_dom = dom if changed else cur
        action = seg.command if seg.command is not None else int(lower_ids[new_dom])
        tr = (seg.start_keys, seg.start_w, action, lower_ids[p.idx], p.w)
        self.seg = Segment(lower_ids[p.idx], p.w, int(lower_ids[new_dom]))
        return tr

    def forget(self, lower_id: int) -> None:
        """A lower module vanished: a running action that refers to it ends without a transition."""
        if self.seg is not None and lower_id in (self.seg.dominant, self.seg.command):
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


def _nearest(c: Contribution) -> int:
    return int(c.idx[np.argmax(c.w)])


def _same(a: Contribution, b: Contribution) -> bool:
    if a is b:
        return True
    return a.idx.size == b.idx.size and bool((a.idx == b.idx).all()) and bool((np.abs(a.w - b.w) < 1e-9).all())


class Hierarchy:
    """Layers of learning modules over one bottom state space, learning from one stream of experience."""

    def __init__(self, n_states: int, n_actions: int, params: HierarchyParams):
        self.p = params
        self.layers: list[Layer] = [Layer(0, np.arange(n_states), np.arange(n_actions), params.bottom)]
        self.clocks: list[Clock | None] = [None, Clock(params.record)]  # clocks[k] drives layer k (k >= 1)
        self.state: list[Contribution | None] = [None]  # each layer's current state
        self.g: list[np.ndarray] = [np.zeros(0)]  # each layer's goal state activations now
        self.prev: Contribution | None = None
        self.seg: BottomSegment | None = None
        self.steps = 0  # learning steps so far
        self.task: int | None = None  # the bottom representative state given as the task's target, if any

    # -- one step --------------------------------------------------------------------------------------
    def begin(self) -> None:
        """A new trial: no transition joins the last situation of the previous trial to the next."""
        self.prev = None
        self.seg = None
        for c in self.clocks[1:]:
            c.seg = None

    def observe(self, s0: Contribution | None, a0: Contribution | None, learn: bool = True,
                distribute: bool = True) -> list[ModuleEvent | str]:
        """The bottom situation after the executed action a0: learn (all modules of all layers, off-policy),
        self-distribute, and update every layer's state and goal state activations."""
        events: list[ModuleEvent | str] = []
        bottom = self.layers[0]
        if learn and self._bottom_tick(s0, a0):
            bottom.learn(self.seg.start, self.seg.action, s0)
            self.seg = None
            if distribute:
                ev = bottom.distribute(s0)
                if ev is not None:
                    events += self._changed(ev)
        self.prev = s0
        self.state[0] = s0
        self.g[0] = bottom.activations(s0)
        for k in range(1, len(self.layers) + 1):
            lower = self.layers[k - 1]
            p = activation_pattern(self.g[k - 1], self.p.pattern_floor) if lower.n_modules else None
            tr = self.clocks[k].tick(p, self.g[k - 1], lower.ids, self.p)
            if tr is not None and learn:
                if k < len(self.layers):
                    events += self._learn_higher(k, tr, distribute)
                else:
                    self.clocks[k].record.append(tr)
            if k < len(self.layers):
                self.state[k] = p
                self.g[k] = self.layers[k].activations(p)
        if learn:
            self.steps += 1
            if self.steps % self.p.layer_every == 0:
                events += self.restack()
        return events

    def _bottom_tick(self, s0: Contribution | None, a0: Contribution | None) -> bool:
        """Advance the bottom transition by the step prev -(a0)-> s0; True when it ends at s0."""
        if s0 is None or a0 is None or self.prev is None:
            self.seg = None
            return False
        if self.seg is not None and not _same(self.seg.action, a0):
            self.seg = None  # the action changed before the state did: start again from here
        if self.seg is None:
            self.seg = BottomSegment(self.prev, a0)
        self.seg.length += 1
        return _nearest(s0) != _nearest(self.seg.start) or self.seg.length >= self.p.bottom_cap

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
        if distribute:
            ev = layer.distribute(s2)
            if ev is not None:
                events += self._changed(ev)
        return events

    def _changed(self, ev: ModuleEvent) -> list[ModuleEvent | str]:
        """Propagate a module change of layer k to layer k+1's states and actions (and further up)."""
        out: list[ModuleEvent | str] = [ev]
        k = ev.layer
        if k + 1 < len(self.layers):
            up = self.layers[k + 1]
            if ev.kind == "added":
                up.insert_key(ev.module)
            elif ev.kind == "moved":  # same id, another goal: the layer above learns about it afresh
                up.forget_key(ev.module)
                self.clocks[k + 1].forget(ev.module)
            elif ev.kind == "deleted":
                self.clocks[k + 1].forget(ev.module)
                for e in up.remove_key(ev.module):
                    out += self._changed(e)
        elif ev.kind == "deleted" and k + 1 < len(self.clocks):
            self.clocks[k + 1].forget(ev.module)
        return out

    # -- task modules (5.5.1) -----------------------------------------------------------------------------
    def assign_task(self, target: Contribution) -> list[ModuleEvent | str]:
        """Give the task of reaching ``target`` to one module of every layer (5.5.1: "We assign tasks ... to
        several modules for stability"): at the bottom, the module whose goal is the target's nearest
        representative state; at layer k+1 the module whose goal is layer k's task module. Layers stacked
        later get theirs when they are added. The task modules learn like the others; the self-distribution
        never moves or deletes them. Assigning a new task releases the old task modules."""
        self.release_task()
        self.task = _nearest(target)
        return self._assign_from(0)

    def release_task(self) -> None:
        """No task any more: the task modules become ordinary modules (4.2.4 may move or delete them)."""
        self.task = None
        for layer in self.layers:
            layer.release()

    def task_modules(self) -> list[int | None]:
        """The id of the task module in each layer (None where a layer has none)."""
        out: list[int | None] = []
        for layer in self.layers:
            hit = np.flatnonzero(layer.fixed)
            out.append(int(layer.ids[hit[0]]) if hit.size else None)
        return out

    def _assign_from(self, k0: int) -> list[ModuleEvent | str]:
        events: list[ModuleEvent | str] = []
        if self.task is None:
            return events
        for k in range(k0, len(self.layers)):
            layer = self.layers[k]
            if k == 0:
                goal = self.task
            else:
                below = self.task_modules()[k - 1]
                if below is None:
                    break
                goal = int(np.searchsorted(layer.state_keys, below))
            mid, ev = layer.assign(goal)
            if ev is not None:
                events += self._changed(ev)
            events.append(f"layer {k}: module {mid} is the task module")
        return events

    # -- stacking (4.2.5) --------------------------------------------------------------------------------
    def restack(self) -> list[ModuleEvent | str]:
        """Remove layers above a layer with at most one module; add a layer if the top has more than one."""
        events: list[ModuleEvent | str] = []
        for k in range(len(self.layers) - 1):
            if self.layers[k].n_modules <= 1:
                for j in range(len(self.layers) - 1, k, -1):
                    events.append(f"layer {j} removed (layer {k} has {self.layers[k].n_modules} module)")
                del self.layers[k + 1:]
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
        layer = Layer(k, lower.ids, lower.ids, self.p.higher)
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

        return {"layers": [layer.state() for layer in self.layers],
                "clocks": [{"seg": c.seg.state() if c.seg else None,
                            "record": [tuple(np.array(x) for x in t) for t in c.record]} for c in self.clocks[1:]],
                "prev": contrib(self.prev), "seg": self.seg.state() if self.seg else None, "steps": self.steps,
                "task": self.task}

    def restore(self, st: dict[str, Any]) -> None:
        self.layers = [Layer.from_state(ls, self.p.bottom if i == 0 else self.p.higher)
                       for i, ls in enumerate(st["layers"])]
        self.clocks = [None]
        for cs in st["clocks"]:
            c = Clock(self.p.record)
            if cs["seg"] is not None:
                s = cs["seg"]
                c.seg = Segment(np.array(s["start_keys"]), np.array(s["start_w"]), int(s["dominant"]),
                                int(s["length"]), s["command"], s["commander"])
            c.record.extend((np.array(t[0]), np.array(t[1]), int(t[2]), np.array(t[3]), np.array(t[4]))
                            for t in cs["record"])
            self.clocks.append(c)
        self.prev = None if st["prev"] is None else Contribution(np.array(st["prev"][0]), np.array(st["prev"][1]))
        self.steps = int(st["steps"])
        self.task = st.get("task")
        sg = st["seg"]
        self.seg = None if sg is None else BottomSegment(
            Contribution(np.array(sg["start"][0]), np.array(sg["start"][1])),
            Contribution(np.array(sg["action"][0]), np.array(sg["action"][1])), int(sg["length"]))
        self.state = [None] * len(self.layers)
        self.g = [np.zeros(layer.n_modules) for layer in self.layers]
        self.refresh()

    def refresh(self) -> None:
        """Recompute every layer's state and activations from the bottom situation (no learning)."""
        self.state[0] = self.prev
        self.g[0] = self.layers[0].activations(self.prev)
        for k in range(1, len(self.layers)):
            lower = self.layers[k - 1]
            p = activation_pattern(self.g[k - 1], self.p.pattern_floor) if lower.n_modules else None
            self.state[k] = p
            self.g[k] = self.layers[k].activations(p)


@dataclass(frozen=True)
class Decision:
    """What the task strategy decided at one step."""

    chain: tuple[Escalation, ...]  # bottom first
    active: tuple[int | None, ...]  # module index activated in each layer
    behavior: tuple[np.ndarray, ...]  # behavior activation each layer's modules receive
    action: np.ndarray | None  # the bottom action contribution (eq. 4.2) of the active bottom module


class TaskStrategy:
    """4.2.6: reach a target situation given in the bottom layer's space.

    Find the module whose goal is nearest the target (the largest contribution of its goal state in the
    target, then the highest goal state activation at the target); if its Q at the current situation
    exceeds the threshold it is activated; otherwise the target moves to the higher layer -- the
    representative state of that module -- and the search repeats there. Our reading of "its Q": the
    normalised Q, i.e. its goal state activation g at the current situation, so one threshold serves every
    layer. If no layer can handle the situation the top layer's nearest module is activated anyway. One
    module per layer is active. An active higher module sends its behavior activation a* (eq. 4.2 over its
    representative actions, the lower modules) down and activates one lower module, which keeps it until the
    higher layer's action ends (see :class:`Clock`): the largest component of a* other than the dominant
    lower module (see :meth:`command`). Our choice, from measurements: the first round scored each lower
    module by the higher Q times the lower module's own activation, which mostly picked the module of the
    region the robot was already in (its activation is the highest) -- a "stay here" that never ends; the
    robots drove a limit cycle or backed towards the goal, and 0 of 50 starts reached the target. Measured
    on seed 0 after 240,000 steps against the largest component of a* (50 of 50 reached): the largest
    component among lower modules with g >= 0.3 (28 of 50); Q times g, or Q, or Q times g among lower modules
    with g >= 0.3, always leaving out the dominant one (0 of 50 each). The search is redone every step, so
    control returns down as soon as a lower module can handle the situation -- with ``commit`` (the
    scenario's default) only once the higher action that the module in control commanded has ended (see
    :meth:`_held`). A stall rule (``stall``, see
    :meth:`_watch_progress`) marks a bottom module that makes no progress as unable.
    """

    def __init__(self, threshold: float, stall: int = 0, progress: float = 0.01, commit: bool = False):
        self.threshold = threshold
        self.commit = commit  # a higher module in control keeps it while the action it commanded runs
        self.stall = stall  # steps without progress after which the active bottom module is unable (0: never)
        self.progress = progress  # the rise of its goal state activation that counts as progress
        self.target: Contribution | None = None
        self.last: Decision | None = None
        self.unable: dict[int, set[int]] = {}  # layer -> ids of modules found unable in the current region
        self._region: int | None = None  # id of the dominant bottom module
        self._watch: tuple[int, float, int] | None = None  # (active bottom module id, best g, steps since)
        self._hold: tuple[int, int] | None = None  # (layer, module id) that handled the task at the last step
        self.notes: list[str] = []  # what the stall rule did since the caller last emptied it (for events)

    def reset(self) -> None:
        """A new start: nothing is known to be unable."""
        self.unable = {}
        self._region = None
        self._watch = None
        self._hold = None

    def _region_changed(self, h: Hierarchy) -> None:
        """The robot entered the region of another bottom module: every module may be able again."""
        g = h.g[0]
        bottom = h.layers[0]
        region = int(bottom.ids[int(np.argmax(g))]) if g.size and g.size == bottom.n_modules else None
        if region != self._region:
            self._region = region
            self.unable = {}
            self._watch = None

    def _watch_progress(self, h: Hierarchy, mid: int, g: float) -> None:
        """A stall (our choice; the thesis's strategy has none): the active bottom module's goal state
        activation has not risen by ``progress`` for ``stall`` steps -- the robot is pushing against a wall
        (the state cannot see it) or its policy cycles. That module is unable until the robot's region
        changes: if it was the target's module the search escalates; if a higher module commanded it, that
        module commands another one (the running higher action's command is dropped)."""
        if self.stall <= 0:
            return
        w = self._watch
        if w is None or w[0] != mid:
            self._watch = (mid, g, 0)
            return
        if g > w[1] + self.progress:
            self._watch = (mid, g, 0)
            return
        if w[2] + 1 < self.stall:
            self._watch = (mid, w[1], w[2] + 1)
            return
        self.unable.setdefault(0, set()).add(mid)
        self._watch = None
        self.notes.append(f"strategy: layer 0 module {mid} stalled (g={g:.2f} for {self.stall} steps): unable "
                          f"until the region changes")
        for c in h.clocks[1:2]:
            if c is not None and c.seg is not None and c.seg.command == mid:
                c.seg.command = None

    @staticmethod
    def nearest(layer: Layer, t: Contribution) -> int:
        """The module whose goal is nearest the target: a task module at the target's nearest state (5.5.1),
        else the largest contribution of its goal in the target, then the highest activation there."""
        at_goal = t.dense(layer.n_states)[layer.goals]
        task = (layer.fixed & (layer.goals == _nearest(t))).astype(int)
        return int(np.lexsort((-layer.activations(t), -at_goal, -task))[0])

    @staticmethod
    def command(layer: Layer, m: int, p: Contribution, g_lower: np.ndarray,
                unable: np.ndarray | None = None) -> tuple[int, np.ndarray]:
        """Module m of a higher layer at its state p: its behavior activation a* of the lower modules
        (eq. 4.2) and the one lower module it activates -- the largest component of a* other than the
        dominant lower module (the region the robot is in: activating it is no "motion to a close region",
        Fig. 5.2) and other than lower modules found ``unable`` (a boolean mask, see :meth:`decide`), or
        m's own goal module if a* names no other."""
        a_star = layer.policy(m, p)
        pick = a_star.copy()
        if g_lower.size == layer.n_actions and g_lower.size:
            pick[int(np.argmax(g_lower))] = 0.0
            if unable is not None and unable.size == pick.size:
                pick[unable] = 0.0
        j = int(np.argmax(pick)) if pick.max() > 0 else int(layer.goals[m])
        return j, a_star

    def decide(self, h: Hierarchy) -> Decision:
        L = len(h.layers)
        self._region_changed(h)
        chain: list[Escalation] = []
        cand: list[int] = []
        t = self.target
        handled = None
        held = self._held(h)
        for k in range(L):
            layer = h.layers[k]
            if t is None or layer.n_modules == 0:
                break
            m = held[1] if held is not None and k == held[0] else self.nearest(layer, t)
            q = float(h.g[k][m]) if h.g[k].size == layer.n_modules else 0.0
            ok = q >= self.threshold and int(layer.ids[m]) not in self.unable.get(k, ())
            if held is not None:  # the module in control of a running higher action keeps it
                ok = k == held[0]
            cand.append(m)
            chain.append(Escalation(k, int(layer.ids[m]), q, self.threshold, ok, held is not None))
            if ok:
                handled = k
                break
            t = Contribution.one(m)
        if handled is None and cand:
            handled = len(cand) - 1
            e = chain[-1]
            chain[-1] = Escalation(e.layer, e.module, e.q, e.threshold, True, e.held)
        active: list[int | None] = [None] * L
        behavior = [np.zeros(layer.n_modules) for layer in h.layers]
        action = None
        if handled is not None:
            active[handled] = cand[handled]
            behavior[handled][cand[handled]] = 1.0
            for k in range(handled, 0, -1):
                m, layer, lower = active[k], h.layers[k], h.layers[k - 1]
                p = h.state[k]
                if p is None or lower.n_modules == 0:
                    break
                unable = np.isin(lower.ids, list(self.unable.get(k - 1, ())))
                choice, a_star = self.command(layer, m, p, h.g[k - 1], unable)
                seg = h.clocks[k].seg
                j = None
                if seg is not None and seg.command is not None and seg.commander == int(layer.ids[m]):
                    hit = np.flatnonzero(lower.ids == seg.command)  # the running higher action goes on
                    j = int(hit[0]) if hit.size and not unable[hit[0]] else None
                if j is None:
                    j = choice
                    if seg is not None:
                        seg.command, seg.commander = int(lower.ids[j]), int(layer.ids[m])
                behavior[k - 1] = a_star
                active[k - 1] = j
            if active[0] is not None and h.state[0] is not None:
                action = h.layers[0].policy(active[0], h.state[0])
                self._watch_progress(h, int(h.layers[0].ids[active[0]]), float(h.g[0][active[0]]))
        self._hold = None if handled is None else (handled, int(h.layers[handled].ids[cand[handled]]))
        self.last = Decision(tuple(chain), tuple(active), tuple(behavior), action)
        return self.last

    def _held(self, h: Hierarchy) -> tuple[int, int] | None:
        """With ``commit``: (layer, module index) of the higher module that handled the task at the last step,
        if the action it commanded is still running (4.2.3: a higher action lasts until the higher layer's
        state changes or the activated lower module reaches its goal, see :class:`Clock`), else None.

        Our reading of "control returns down as soon as a lower module can handle the situation" (4.2.6):
        at the end of the running higher action, as with any action. Searching anew at every step, the
        robot of seed 3 (start 0) turned to and fro for 600 steps behind the goal: at the rear-left state
        the layer-1 task module (g 0.36) commanded a module that turns right; directly behind its g was
        0.23, the search escalated to the top, whose chain commanded a module that turns left."""
        if not self.commit or self._hold is None:
            return None
        k, mid = self._hold
        if k == 0 or k >= len(h.layers) or k >= len(h.clocks):
            return None
        seg = h.clocks[k].seg
        m = h.layers[k].module_index(mid)
        if m is None or seg is None or seg.command is None or seg.commander != mid:
            return None
        if mid in self.unable.get(k, ()):
            return None
        return k, m
