"""The multi-layered learning system of chapter 4 (4.2.3, 4.2.5, 4.2.6) and the task strategy of 4.2.6 / 5.4.

Chapter 4's stack is the layer graph of :mod:`lab.learn.graph` with one bottom layer (the goal on both
cameras) and one input per layer: layer k+1's state is the normalised pattern of the goal state activations
of layer k's modules, its representative actions the behavior activations of layer k's modules (4.2.3).
The time of the layers, the stacking and the task modules are described there.

*Task strategy (4.2.6, 5.4).* :class:`TaskStrategy`.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from lab.learn.cq import Contribution
from lab.learn.graph import (  # noqa: F401 -- re-exported: chapter 4's names
    BottomSegment,
    Clock,
    HierarchyParams,
    LayerGraph,
    LayerSpec,
    Segment,
    Task,
    Transition,
    nearest_state,
)
from lab.learn.modules import Layer, ModuleEvent
from lab.learn.snapshots import Escalation
from lab.learn.spaces import STRIDE, action_key, component, split_action

_nearest = nearest_state


class Hierarchy(LayerGraph):
    """Chapter 4: layers of learning modules over one bottom state space, stacked (4.2.5)."""

    def __init__(self, n_states: int, n_actions: int, params: HierarchyParams):
        super().__init__([LayerSpec("bottom")], [n_states], n_actions, params)

    @property
    def seg(self) -> BottomSegment | None:
        return self.segs[0]

    @property
    def task(self) -> int | None:
        """The bottom representative state given as the task's target, if any."""
        t = self.tasks[0].targets.get(0) if self.tasks else None
        return None if t is None else _nearest(t)

    def observe(self, s0: Contribution | None, a0: Contribution | None, learn: bool = True,
                distribute: bool = True) -> list[ModuleEvent | str]:
        """The bottom situation after the executed action a0 (see :meth:`LayerGraph.observe_all`)."""
        return self.observe_all([s0], a0, learn, distribute)

    def assign_task(self, target: Contribution) -> list[ModuleEvent | str]:
        """Give the task of reaching ``target`` to one module of every layer (5.5.1): at the bottom, the
        module whose goal is the target's nearest representative state; at layer k+1 the module whose goal
        is layer k's task module (see :meth:`LayerGraph.assign_tasks`)."""
        return self.assign_tasks([Task("target", {0: target})])

    def release_task(self) -> None:
        self.release_tasks()

    def task_modules(self) -> list[int | None]:
        """The id of the task module in each layer (None where a layer has none)."""
        out: list[int | None] = []
        for layer in self.layers:
            hit = np.flatnonzero(layer.fixed)
            out.append(int(layer.ids[hit[0]]) if hit.size else None)
        return out


@dataclass(frozen=True)
class Decision:
    """What the task strategy decided at one step."""

    chain: tuple[Escalation, ...]  # bottom first
    active: tuple[int | None, ...]  # module index activated in each layer
    behavior: tuple[np.ndarray, ...]  # behavior activation each layer's modules receive
    action: np.ndarray | None  # the bottom action contribution (eq. 4.2) of the active bottom module
    able: bool = True  # a module could handle the situation (False: the top's nearest was activated anyway)
    command: tuple[int, ...] = ()  # the chain of command: layers from the one in control down to a bottom


class TaskStrategy:
    """4.2.6 / 5.4: reach a target situation given in the spaces of one or more bottom layers.

    *Which layers (5.4).* A target in one bottom space: start at that bottom layer and go up through the
    layers built on it by the complementary approach (or chapter 4's single one), the lowest first (5.4,
    steps 2-3); past them -- the thesis stops there -- on through the lowest layer that reads the last one,
    whatever its composition (our continuation, "as the proposed method in the previous chapter does"). A
    target in several bottom spaces: start at the lowest layer that contains all of them (steps 2-3 of the
    second procedure), and go up from there. Chapter 4's stack gives the chain bottom, layer 1, layer 2, ...
    The target state in the first layer is the state of the lower modules nearest the target (step 4; on a
    multiplicative layer that holds only some of the target's spaces, all the states of the others).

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

    def __init__(self, threshold: float, stall: int = 0, progress: float = 0.01, commit: bool = False,
                 strict: bool = False, able_commands: bool = False, escalate_unable: bool = False,
                 command_floor: float = 0.0, no_return: bool = False):
        self.threshold = threshold
        self.no_return = no_return  # a higher module does not command the lower module of the region just left
        self._dominant: dict[int, int] = {}  # layer -> id of its most active module now
        self._came: dict[int, int] = {}  # layer -> id of the most active module before it
        self.command_floor = command_floor  # a higher module commands only lower modules with g >= this
        self.escalate_unable = escalate_unable  # a higher module left with only unable commands cannot handle
        self.able_commands = able_commands  # a higher module commands only lower modules that can handle
        self.strict = strict  # a chain of command that ends at an unable module does not handle the situation
        self.commit = commit  # a higher module in control keeps it while the action it commanded runs
        self.stall = stall  # steps without progress after which the active bottom module is unable (0: never)
        self.progress = progress  # the rise of its goal state activation that counts as progress
        self.targets: dict[int, Contribution] = {}  # bottom layer index -> target contribution vector
        self.last: Decision | None = None
        self.unable: dict[int, set[int]] = {}  # layer -> ids of modules found unable in the current region
        self._region: Any = None  # ids of the dominant bottom modules
        self._watch: tuple[int, float, int] | None = None  # (active bottom module id, best g, steps since)
        self._hold: tuple[int, int] | None = None  # (layer, module id) that handled the task at the last step
        self._hold_able = False  # whether that module could handle it (not the fallback of an unable search)
        self.notes: list[str] = []  # what the stall rule did since the caller last emptied it (for events)

    @property
    def target(self) -> Contribution | None:
        """The target in the (first) bottom layer's space (chapter 4: the only one)."""
        return next(iter(self.targets.values()), None)

    @target.setter
    def target(self, t: Contribution | None) -> None:
        self.targets = {} if t is None else {0: t}

    def reset(self) -> None:
        """A new start: nothing is known to be unable."""
        self.unable = {}
        self._region = None
        self._watch = None
        self._hold = None
        self._dominant, self._came = {}, {}

    def save_progress(self) -> dict[str, Any]:
        """What the strategy found while pursuing the current target (for a saved learner)."""
        return {"unable": {int(k): sorted(v) for k, v in self.unable.items()}, "region": self._region,
                "watch": self._watch, "hold": self._hold, "hold_able": self._hold_able,
                "dominant": dict(self._dominant), "came": dict(self._came)}

    def restore_progress(self, st: dict[str, Any]) -> None:
        """The inverse of :meth:`save_progress` (keys a file from before a key existed lacks keep their reset
        values)."""
        self.unable = {int(k): set(v) for k, v in st["unable"].items()}
        r = st["region"]
        self._region = tuple(r) if isinstance(r, (list, tuple)) else r
        self._watch = None if st["watch"] is None else tuple(st["watch"])
        self._hold = None if st["hold"] is None else tuple(st["hold"])
        self._hold_able = bool(st.get("hold_able", False))
        self._dominant = {int(k): int(v) for k, v in st.get("dominant", {}).items()}
        self._came = {int(k): int(v) for k, v in st.get("came", {}).items()}

    def _region_changed(self, h: LayerGraph) -> None:
        """The robot entered the region of another bottom module (the most active one, see
        :meth:`_track_dominant`): every module may be able again. A bottom layer that sees nothing now (every g
        0: the object missed in this frame) keeps its region -- else one missed frame (issue 22's noise cell:
        ``miss_prob`` 0.05) cleared what the stall rule had found."""
        self._track_dominant(h)
        regions = [self._dominant.get(b) for b in h.bottoms]
        region = regions[0] if len(regions) == 1 else tuple(regions)
        if region != self._region:
            self._region = region
            self.unable = {}
            self._watch = None

    def _watch_progress(self, h: LayerGraph, b: int, mid: int, g: float) -> None:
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
        self.unable.setdefault(b, set()).add(mid)
        self._watch = None
        self.notes.append(f"strategy: layer {b} module {mid} stalled (g={g:.2f} for {self.stall} steps): unable "
                          f"until the region changes")
        for u in h.uppers(b):
            c = h.clocks[u]
            akey = action_key(h.specs[u].compose, h.specs[u].inputs.index(b), mid)
            if c is not None and c.seg is not None and c.seg.command == akey:
                c.seg.command = None

    @staticmethod
    def nearest(layer: Layer, t: Contribution) -> int:
        """The module whose goal is nearest the target: a task module at the target's nearest state (5.5.1),
        else the largest contribution of its goal in the target, then the highest activation there."""
        hit = layer.at_goal(t.idx)
        at_goal = (hit * t.w[None, :]).sum(axis=1)
        task = (layer.fixed & hit[:, int(np.argmax(t.w))]).astype(int)
        best = (task == task.max()) & (at_goal == at_goal[task == task.max()].max())
        if best.sum() == 1:  # no tie for the activations to break
            return int(np.flatnonzero(best)[0])
        return int(np.lexsort((-layer.activations(t), -at_goal, -task))[0])

    @staticmethod
    def command(layer: Layer, m: int, p: Contribution, g_lower: np.ndarray,
                unable: np.ndarray | None = None, dominant: np.ndarray | None = None,
                fallback: int | None = None, able: np.ndarray | None = None) -> tuple[int, np.ndarray]:
        """Module m of a higher layer at its state p: its behavior activation a* of the lower modules
        (eq. 4.2) and the one lower module (action index) it activates -- the largest component of a* other
        than the dominant lower module (the region the robot is in: activating it is no "motion to a close
        region", Fig. 5.2) and other than lower modules found ``unable`` (a boolean mask, see :meth:`decide`),
        or m's own goal module if a* names no other. ``g_lower`` are the lower activations in the layer's
        action order; ``dominant`` (action indices), if given, replaces their argmax -- one per input of a
        layer on several lower layers; ``fallback`` is the action of m's goal (default: its goal index).

        ``able`` (a boolean mask over the actions: the lower modules that can handle the situation, their g
        at least the strategy's threshold), if given: m activates one of those -- the largest component of
        its eq. 4.2 policy restricted to them (other than the dominant and unable ones) -- and the rule above
        applies only when none is left. Why (issue 22): a higher layer's action is read from its transitions
        as the lower module whose region the robot moved into, so any transition ever seen from a region
        into the goal's region makes "the goal module" the best action there, however far its goal is; on a
        world variant the robots then handed control from the layer-1 task module back to the target's own
        bottom module at g 0.002-0.02, whose greedy action at such values is noise (they stopped 2 m short)."""
        a_star = layer.policy(m, p)
        pick = a_star.copy()
        if g_lower.size == layer.n_actions and g_lower.size:
            out = np.zeros(pick.size, bool)
            out[[int(np.argmax(g_lower))] if dominant is None else dominant] = True
            if unable is not None and unable.size == pick.size:
                out |= unable
            pick[out] = 0.0
            if able is not None and able.size == pick.size and (able & ~out).any():
                pick = layer.policy(m, p, able & ~out)
        j = int(np.argmax(pick)) if pick.max() > 0 else int(layer.goals[m] if fallback is None else fallback)
        return j, a_star

    # -- which layers (5.4) ---------------------------------------------------------------------------
    def path(self, h: LayerGraph) -> list[int]:
        """The layers the search goes through, lowest first (see the class docstring)."""
        spaces = frozenset(self.targets)
        if not spaces:
            return []
        L = len(h.layers)
        if len(spaces) == 1:
            path = [next(iter(spaces))]
        else:  # 5.4, second procedure, step 2: every layer that contains all the target's spaces
            have = sorted((k for k in range(L) if spaces <= h.spaces_below(k)), key=lambda k: (h.level(k), k))
            if not have:
                return []
            path = have[:1]
            for k in have[1:]:  # Fig. 5.18: "ball x goal" (level 3) does not read "ball pers. x goal pers."
                if k not in h.uppers(path[-1]):
                    path.append(k)
                else:
                    break
        while True:
            ups = h.uppers(path[-1])
            if not ups:
                return path
            if len(spaces) == 1:
                listed = [u for u in ups if h.specs[u].compose in ("complementary", "single")]
                ups = listed or ups
            path.append(min(ups, key=lambda u: (h.level(u), u)))

    def _inputs_g(self, h: LayerGraph, k: int) -> tuple[np.ndarray, np.ndarray | None, np.ndarray]:
        """Layer k's lower activations in its action order, the action indices of the dominant lower
        modules (None for one input: their argmax), and the unable mask over its actions."""
        spec = h.specs[k]
        gs = [h.g[i] for i in spec.inputs]
        g = np.concatenate(gs) if gs else np.zeros(0)
        unable = np.concatenate([np.isin(h.layers[i].ids, list(self.unable.get(i, ()))) for i in spec.inputs])
        if len(spec.inputs) == 1:
            return g, None, unable
        dom, off = [], 0
        for gi in gs:
            if gi.size and gi.max() > 0:
                dom.append(off + int(np.argmax(gi)))
            off += gi.size
        return g, np.array(dom, np.int64), unable

    def _can_command(self, h: LayerGraph, k: int) -> bool:
        """With ``able_commands``: whether a lower module of layer k other than the dominant and the unable
        ones can handle the situation (g >= threshold) -- else a module of layer k has no one to activate
        and cannot handle it either, and the search of 4.2.6 goes on to the layer above ("If the learning
        module module_g^1 cannot deal with the current situation, the system does same way at upper
        layer")."""
        g, dominant, unable = self._inputs_g(h, k)
        if not g.size:
            return False
        out = unable.copy()
        out[[int(np.argmax(g))] if dominant is None else dominant] = True
        return bool(((g >= self.threshold) & ~out).any())

    def _has_command(self, h: LayerGraph, k: int, m: int) -> bool:
        """With ``escalate_unable``: whether module m of layer k has a lower module to activate that was not
        found unable -- a component of its a* other than the dominant one, or else its goal module (see
        :meth:`command`). If not, it cannot handle the situation, and the search of 4.2.6 goes on to the
        layer above; without this, it re-activated its unable goal module every ``stall_steps`` (issue 22:
        robots backed into a wall under the target's own module at g 0.003 for 500 steps)."""
        p = h.state[k]
        g, dominant, unable = self._inputs_g(h, k)
        if p is None or not g.size:
            return True
        a = h.layers[k].policy(m, p)
        out = unable.copy()
        out[[int(np.argmax(g))] if dominant is None else dominant] = True
        if (a[~out] > 0).any():
            return True
        goal = int(h.layers[k].goals[m]) if h.specs[k].compose == "single" else self._goal_action(h, k, m)
        return not unable[goal]

    def _goal_action(self, h: LayerGraph, k: int, m: int) -> int:
        """The action index of module m's goal among layer k's lower modules (when a* names no other)."""
        spec, layer = h.specs[k], h.layers[k]
        if spec.compose == "single":
            return int(layer.goals[m])
        key = int(layer.goal_keys[m])
        if int(layer.goal_part[m]) >= 0:
            akey = int(layer.goal_part[m]) * STRIDE + key
        elif spec.compose == "complementary":
            akey = key
        else:
            n = len(spec.inputs)
            comps = [int(component(np.array([key]), part, n)[0]) for part in range(n)]
            doms = [int(h.layers[i].ids[np.argmax(h.g[i])]) if h.g[i].size else None for i in spec.inputs]
            part = next((q for q in range(n) if comps[q] != doms[q]), 0)
            akey = part * STRIDE + comps[part]
        hit = np.flatnonzero(layer.action_keys == akey)
        return int(hit[0]) if hit.size else 0

    def _track_dominant(self, h: LayerGraph) -> None:
        """Each layer's most active module now and the one before it: the region the robot came from, which
        with ``no_return`` a higher module does not activate (our choice; the thesis's strategy says nothing of
        it). Why (issue 22, after the world's contacts were fixed): a higher layer's Q is read from random
        motion, and the largest component of a* other than the dominant module can point back where the robot
        came from; from bottom module 6's region the layer-1 task module commanded module 22, from 22's it
        commanded 6, and the robots of ch4-navigate seed 1 crept along that boundary into a wall (16 of 50
        reached). Leaving the region just left out of the choice breaks every two-region cycle whatever the
        world: seeds 0-4 reached 50 / 50 / 50 / 50 / 49 of 50 (without: 50 / 16 / 50 / 48 / 34)."""
        for k, layer in enumerate(h.layers):
            g = h.g[k] if k < len(h.g) else np.zeros(0)
            if not g.size or g.size != layer.n_modules or g.max() <= 0.0:  # nothing seen: no region
                continue
            d = int(layer.ids[int(np.argmax(g))])
            old = self._dominant.get(k)
            if old is not None and old != d:
                self._came[k] = old
            self._dominant[k] = d

    def decide(self, h: LayerGraph) -> Decision:
        L = len(h.layers)
        self._region_changed(h)
        chain: list[Escalation] = []
        cand: list[int] = []
        handled = None
        held = self._held(h)
        path = self.path(h)
        t = h.target_in(path[0], self.targets, self.nearest) if path else None
        for n, k in enumerate(path):
            layer = h.layers[k]
            if t is None or layer.n_modules == 0:
                break
            m = held[1] if held is not None and k == held[0] else self.nearest(layer, t)
            q = float(h.g[k][m]) if h.g[k].size == layer.n_modules else 0.0
            ok = q >= self.threshold and int(layer.ids[m]) not in self.unable.get(k, ())
            if ok and self.able_commands and not h.is_bottom(k) and not self._can_command(h, k):
                ok = False  # no lower module it may activate can handle the situation: it cannot either
            if ok and self.escalate_unable and not h.is_bottom(k) and not self._has_command(h, k, m):
                ok = False  # every lower module it would activate was found unable: it cannot either
            if held is not None:  # the module in control of a running higher action keeps it
                ok = k == held[0]
            cand.append(m)
            chain.append(Escalation(k, int(layer.ids[m]), q, self.threshold, ok, held is not None))
            if ok:
                handled = n
                break
            if n + 1 >= len(path):
                t = None
            elif k in h.specs[path[n + 1]].inputs:  # 4.2.6: the state that is module m there
                t = h.target_above(k, m, path[n + 1])
            else:  # 5.4 step 4 on a layer of the list that does not read this one
                t = h.target_in(path[n + 1], self.targets, self.nearest)
        able = handled is not None and (held is None or self._hold_able)  # a fallback's hold is no handling
        if handled is None and cand:
            handled = len(cand) - 1
            e = chain[-1]
            chain[-1] = Escalation(e.layer, e.module, e.q, e.threshold, True, e.held)
        active: list[int | None] = [None] * L
        behavior = [np.zeros(layer.n_modules) for layer in h.layers]
        action = None
        command: list[int] = []
        top = None
        if handled is not None:
            k, m = path[handled], cand[handled]
            top = k
            active[k] = m
            behavior[k][m] = 1.0
            command.append(k)
            while not h.is_bottom(k):
                layer, spec = h.layers[k], h.specs[k]
                p = h.state[k]
                if p is None or all(h.layers[i].n_modules == 0 for i in spec.inputs):
                    break
                g_lower, dominant, unable = self._inputs_g(h, k)
                fallback = None if spec.compose == "single" else self._goal_action(h, k, m)
                can = g_lower >= self.threshold if self.able_commands else \
                    (g_lower >= self.command_floor if self.command_floor > 0 else None)
                out = unable
                if self.no_return:  # not back to the region the robot just came from
                    out = unable | np.concatenate([h.layers[i].ids == self._came.get(i, -1) for i in spec.inputs])
                choice, a_star = self.command(layer, m, p, g_lower, out, dominant, fallback, can)
                if int(layer.goal_part[m]) >= 0 and layer.at_goal(np.array([_nearest(p)]))[m, 0]:
                    choice = fallback  # at a marginal goal (5.5.1): its input's task module finishes the task
                seg = h.clocks[k].seg
                j = None
                if seg is not None and seg.command is not None and seg.commander == int(layer.ids[m]):
                    hit = np.flatnonzero(layer.action_keys == seg.command)  # the running higher action goes on
                    j = int(hit[0]) if hit.size and not unable[hit[0]] else None
                if j is None:
                    j = choice
                    if seg is not None:
                        seg.command, seg.commander = int(layer.action_keys[j]), int(layer.ids[m])
                off = 0
                for i in spec.inputs:
                    n_i = h.layers[i].n_modules
                    behavior[i] = a_star[off:off + n_i]
                    off += n_i
                part, mid = split_action(spec.compose, int(layer.action_keys[j]))
                lower_k = spec.inputs[part]
                jm = h.layers[lower_k].module_index(mid)
                if jm is None:
                    break
                if self.strict and unable[j]:  # only an unable lower module is left to command
                    able = False
                active[lower_k] = jm
                command.append(lower_k)
                k, m = lower_k, jm
            if h.is_bottom(k) and active[k] is not None and h.state[k] is not None:
                action = h.layers[k].policy(active[k], h.state[k])
                self._watch_progress(h, k, int(h.layers[k].ids[active[k]]), float(h.g[k][active[k]]))
        self._hold = None if top is None else (top, int(h.layers[top].ids[cand[handled]]))
        self._hold_able = able
        self.last = Decision(tuple(chain), tuple(active), tuple(behavior), action, able, tuple(command))
        return self.last

    def _held(self, h: LayerGraph) -> tuple[int, int] | None:
        """With ``commit``: (layer, module index) of the higher module that handled the task at the last step,
        if the action it commanded is still running (4.2.3: a higher action lasts until the higher layer's
        state changes or the activated lower module reaches its goal, see :class:`Clock`), else None.

        Our reading of "control returns down as soon as a lower module can handle the situation" (4.2.6):
        at the end of the running higher action, as with any action. Searching anew at every step, the
        robot of seed 3 (start 0) turned to and fro for 600 steps behind the goal: at the rear-left state
        the layer-1 task module (g 0.36) commanded a module that turns right; directly behind its g was
        0.23, the search escalated to the top, whose chain commanded a module that turns left."""
        if not self.commit or self._hold is None or (self.strict and not self._hold_able):
            return None
        k, mid = self._hold
        if k >= len(h.layers) or h.is_bottom(k) or k >= len(h.clocks):
            return None
        seg = h.clocks[k].seg
        m = h.layers[k].module_index(mid)
        if m is None or seg is None or seg.command is None or seg.commander != mid:
            return None
        if mid in self.unable.get(k, ()):
            return None
        return k, m

