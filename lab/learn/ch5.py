"""Chapter 5 (5.2-5.5): layers merged multiplicatively or complementarily, against a monolithic learner.

* :class:`GraphConfig` -- the layer graph declared in the scenario file (``[graph] layers``), checked on load.
* :class:`HierarchyLearner` -- the layer graph (:class:`~lab.learn.graph.LayerGraph`) with its task modules
  (5.5.1) and the task strategy of 5.4 (:class:`~lab.learn.hierarchy.TaskStrategy`).
* :class:`MonolithicLearner` -- 5.5.1's comparison: one module per task on the direct product of the bottom
  spaces (83 x 83 = 6,889 representative states), the same actions and the same continuous-valued Q-learning,
  fed the same experience.
* :func:`initial_action` -- the initial controller of 5.5.2: rotate until the object is at the centre of the
  image, then drive forward.
* :class:`Ch5Agent` -- one learner drives (the other may learn in its shadow, from the same stream): the robot
  starts with the initial controller and hands over to the learned policy where that can handle the situation
  (:meth:`Ch5Agent.act` states the rule); the policy-following rate of 5.5.2 is the share of the last 100
  control steps whose action came from the learned policy.
"""

from __future__ import annotations

import math
import re
from collections import deque
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, replace
from typing import Any

import numpy as np

from lab.agent import ClearTarget, SetExploration, SetTarget, target_centroid
from lab.config import param
from lab.errors import UserError
from lab.learn import snapshots as snap
from lab.learn.ch4 import ModulesConfig
from lab.learn.cq import Contribution, multilinear
from lab.learn.graph import COMPOSITIONS, LayerGraph, LayerSpec, Task, check_graph, nearest_state, order_graph
from lab.learn.hierarchy import TaskStrategy
from lab.learn.modules import Layer, ModuleEvent
from lab.learn.spaces import STRIDE, ImageSpace, state_keys
from lab.sense.features import Centroid, centroid
from lab.sense.senses import Percept
from lab.sim import Step
from lab.world.actions import torque_grid

SPACES = ("perspective/ball", "perspective/goal", "omni/ball", "omni/goal")
_DECL = re.compile(r"^\s*(?P<name>[^=]+?)\s*=\s*(?P<rhs>.+?)\s*$")
_COMPOSE = re.compile(r"^(?P<comp>[A-Za-z_]+)\s*\((?P<args>.*)\)$")


def parse_layer(text: str) -> tuple[str, str, tuple[str, ...], str]:
    """One declaration of ``[graph] layers``: ``"NAME = camera/object"`` (a bottom layer on that image space)
    or ``"NAME = compose(A, B, ...)"`` with compose one of single, multiplicative, complementary.
    Returns (name, compose or "bottom", inputs, space); ValueError with a one-line reason."""
    m = _DECL.match(text)
    if not m:
        raise ValueError(f"{text!r}: write NAME = camera/object or NAME = compose(A, B)")
    name, rhs = m["name"], m["rhs"]
    c = _COMPOSE.match(rhs)
    if c:
        args = tuple(a.strip() for a in c["args"].split(",") if a.strip())
        return name, c["comp"], args, ""
    if "(" in rhs or ")" in rhs:
        raise ValueError(f"layer {name!r}: {rhs!r}: write compose(A, B) with compose one of "
                         + ", ".join(COMPOSITIONS))
    if "/" in rhs:
        return name, "bottom", (), rhs.strip()
    if rhs.strip() in COMPOSITIONS:
        return name, rhs.strip(), (), ""
    raise ValueError(f"layer {name!r}: {rhs!r} is neither a space (one of {', '.join(SPACES)}) nor "
                     f"compose(A, B) with compose one of {', '.join(COMPOSITIONS)}")


@dataclass(frozen=True)
class GraphConfig:
    """[graph]: the layers of the hierarchy and how they are built on each other (5.2, 5.3; Fig. 5.7)."""

    layers: tuple[str, ...] = param(
        ("ball = perspective/ball", "goal = perspective/goal", "ball x goal = multiplicative(ball, goal)"),
        "The layers, lower ones first: 'NAME = camera/object' (a bottom layer on one image space) or "
        "'NAME = compose(A, B, ...)' with compose single, multiplicative (5.3.1), complementary (5.3.2) or auto "
        "(two inputs: a test of dependence on their recorded activations picks one of the two, chapter 6).")
    max_modules: tuple[int, ...] = param((10, 10, 2), "Most modules of each layer, in the order of layers.",
                                         lo=1, hi=10000)

    def declarations(self) -> list[tuple[str, str, tuple[str, ...], str]]:
        return [parse_layer(t) for t in self.layers]

    def check(self) -> str:
        if not self.layers:
            return "layers = []: declare at least one layer, e.g. 'ball = perspective/ball'"
        try:
            decl = self.declarations()
        except ValueError as e:
            return f"layers: {e}"
        problem = check_graph(decl, SPACES)
        if problem:
            return f"layers: {problem}"
        if len(self.max_modules) != len(self.layers):
            return (f"max_modules = {list(self.max_modules)}: give one number per layer "
                    f"({len(self.layers)} layers)")
        return ""

    def specs(self) -> list[LayerSpec]:
        """The layers in graph order (bottoms first), inputs as indices into that order."""
        decl = self.declarations()
        order = order_graph(decl)
        pos = {decl[j][0]: n for n, j in enumerate(order)}
        out = []
        for j in order:
            name, comp, inputs, space = decl[j]
            out.append(LayerSpec(name, tuple(pos[i] for i in inputs), "single" if comp == "bottom" else comp,
                                 space, int(self.max_modules[j])))
        return out


@dataclass(frozen=True)
class Ch5Config(ModulesConfig):
    """[learner]: the layer graph's modules (4.2, 5.2-5.4), the monolithic learner (5.5.1) and the handover."""

    grid: tuple[int, int] = param((9, 9), "Representative states (nx, ny) on the perspective image (5.5.1: 9 x 9; "
                                  "5.6.1: 11 x 21).", lo=2, hi=64)
    omni_grid: tuple[int, int] = param((9, 9), "Representative states (nx, ny) on the omnidirectional image "
                                       "(5.6.1: 15 x 15).", lo=2, hi=64)
    lost_states: bool = param(True, "Add the 'lost into the left / right' states to each image space "
                              "(5.5.1: 9 x 9 + 2 = 83).")
    window: int = param(100, "Control steps over which the policy-following rate is taken (5.5.2: 100).",
                        lo=1, hi=100000)
    drive: str = param("hierarchy", "Which learner's policy drives the robot (live; the experiments run each).",
                       choices=("hierarchy", "monolithic"))
    shadow: bool = param(True, "Live: the other learner learns from the same stream and shows the rate at "
                         "which its policy would have been followed.")
    active_floor: float = param(0.1, "A lower module is active -- part of a higher layer's state -- when its "
                                "goal state activation reaches this (5.3.2: 'if there is no active modules on "
                                "the lower layer'); a higher layer with no active module below has no state.",
                                lo=0.0, hi=1.0)
    sweep_every: int = param(0, "Steps between learning sweeps: every module of every learner learns again from "
                             "the recent transitions it remembers (``replay`` of them; 0: never).", lo=0,
                             hi=10000000)
    sweeps: int = param(10, "Batch sweeps of eq. 4.4 per learning sweep (fewer when the values settle).", lo=0,
                        hi=1000)
    stack: bool = param(False, "Stack layers above the declared ones (4.2.5) while the top has more than one "
                        "module (see scenarios/README.md for why the ch. 5 scenarios do not).")
    auto_after: int = param(5000, "compose = auto: learning steps before the test of dependence starts sampling "
                            "its two inputs' dominant modules (they must have modules first).", lo=0, hi=100000000)
    auto_samples: int = param(2000, "compose = auto: samples the test of dependence is made on.", lo=10,
                              hi=10000000)
    auto_every: int = param(5, "compose = auto: learning steps between two samples.", lo=1, hi=100000)
    auto_threshold: float = param(0.1, "compose = auto: the normalised mutual information (share of the smaller "
                                  "entropy) from which two layers are dependent -> complementary.", lo=0.0, hi=1.0)


@dataclass(frozen=True)
class InitialConfig:
    """[initial]: the initial controller of 5.5.2 ("rotate the body until the object comes to the center on
    the image, and drives it forward"), on the learners' representative torques."""

    centred: float = param(0.12, "|x - 0.5| of the object's centroid below which it counts as centred.",
                           lo=0.0, hi=0.5)
    camera: str = param("perspective", "The camera the controller looks with.", choices=("perspective", "omni"))
    too_close: float = param(0.1, "Back up when the centred object is this much lower in the image than its "
                             "target (image heights).", lo=0.0, hi=1.0)


@dataclass(frozen=True)
class MissionConfig:
    """[mission]: the task of 5.5.2 (round trips between the ball and the goal) or 5.5.3 (shoot), and where its
    target situations are read from the sensors."""

    kind: str = param("navigate", "navigate: round trips between the ball and the goal (5.5.2); shoot: push "
                      "the ball into the goal (5.5.3).", choices=("navigate", "shoot"))
    ball_ahead: float = param(0.35, "The ball target is read with the ball this far ahead of the robot's "
                              "centre (m).", lo=0.0, hi=5.0)
    goal_distance: float = param(0.6, "The goal target is read with the robot this far in front of the goal "
                                 "line, facing it (m).", lo=0.0, hi=10.0)
    replace_ball: bool = param(True, "Navigation: when the robot reaches the goal, the ball is put at a seeded "
                               "random place, so that round trips differ.")
    ball_clearance: float = param(0.8, "The replaced ball is at least this far from the robot (m).", lo=0.0,
                                  hi=10.0)
    rescue_steps: int = param(600, "Navigation: when no target was reached for this many steps, the robot is "
                              "put at a seeded random place (a stuck robot; counted in the summary; 0: never).",
                              lo=0, hi=10000000)


# -- the initial controller (5.5.2) ------------------------------------------------------------------------


def initial_action(c: Centroid, cfg: InitialConfig, torques: np.ndarray, target_y: float | None = None
                   ) -> np.ndarray:
    """Rotate until the object is centred (towards the side it was lost to), then drive forward -- backward if
    the object is lower in the image than the target by ``too_close`` (the robot came too near: forward would
    push it against a wall or a post for ever); the nearest representative torque pair (so that every action
    the learners see is a representative action)."""
    if not c.seen:
        side = c.lost if c.lost else 1
        u = np.array([1.0, -1.0]) * side  # lost into the right -> turn right
    elif abs(c.x - 0.5) > cfg.centred:
        u = np.array([1.0, -1.0]) * np.sign(c.x - 0.5)
    elif target_y is not None and c.y > target_y + cfg.too_close:
        u = np.array([-1.0, -1.0])
    else:
        u = np.array([1.0, 1.0])
    return torques[int(np.argmin(np.abs(torques - u).sum(axis=1)))]


# -- the learners --------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class Ch5Task:
    """A task (5.5.1): a target situation in one or more image spaces ("camera/object" -> centroid)."""

    name: str
    targets: Mapping[str, Centroid]
    lower_only: bool = False  # a task of the bottom layers only (the lost-into-left / right tasks)


def image_spaces(specs: Sequence[LayerSpec], cfg: Ch5Config) -> dict[int, ImageSpace]:
    """The image space of each bottom layer."""
    out = {}
    for k, s in enumerate(specs):
        if s.bottom:
            cam, obj = s.space.split("/")
            nx, ny = cfg.omni_grid if cam == "omni" else cfg.grid
            out[k] = ImageSpace(cam, obj, nx, ny, lost_states=cfg.lost_states)
    return out


def lost_tasks(spaces: Mapping[int, ImageSpace]) -> list[Ch5Task]:
    """5.5.1: "lose the ball and goal into the left side, and ... into the right side"."""
    out = []
    for sp in spaces.values():
        if sp.lost_states:
            for side, name in ((-1, "left"), (1, "right")):
                out.append(Ch5Task(f"{sp.obj} lost {name}", {sp.key: Centroid(False, math.nan, math.nan, side)},
                                   lower_only=True))
    return out


class HierarchyLearner:
    """The layer graph of 5.2-5.3 with task modules (5.5.1) and the task strategy of 5.4."""

    name = "hierarchy"

    def __init__(self, cfg: Ch5Config, specs: Sequence[LayerSpec], tasks: Sequence[Ch5Task]):
        self.cfg = cfg
        self.spaces = image_spaces(specs, cfg)
        self.n_actions = len(torque_grid(cfg.torque_grid))
        params = replace(cfg.hierarchy_params(), stack=cfg.stack, active_floor=cfg.active_floor,
                         sweep_every=cfg.sweep_every, sweeps=cfg.sweeps, auto_after=cfg.auto_after,
                         auto_samples=cfg.auto_samples, auto_every=cfg.auto_every,
                         auto_threshold=cfg.auto_threshold)
        self.graph = LayerGraph(specs, [self.spaces[b].n for b in sorted(self.spaces)], self.n_actions, params)
        if params.action_reading == "policy" and not self.graph.reads_one_bottom():
            raise UserError("learner.action_reading = 'policy': it acts on a layer that reads exactly one bottom "
                            "layer, and no layer of this graph does (every layer on the bottoms composes "
                            "several); allowed here: 'region'")
        self.strategy = TaskStrategy(cfg.handle_threshold, cfg.stall_steps, commit=cfg.commit, strict=True,
                                     able_commands=cfg.able_commands, escalate_unable=cfg.escalate_unable,
                                     command_floor=cfg.command_floor, no_return=cfg.no_return)
        self.tasks: list[Ch5Task] = []
        self.task: str | None = None
        self.decision = None
        self.assign(tasks)

    def _graph_task(self, t: Ch5Task) -> Task:
        targets = {}
        for b, sp in self.spaces.items():
            if sp.key in t.targets:
                c = sp.contribution(t.targets[sp.key])
                if c is not None:
                    targets[b] = c
        return Task(t.name, targets, 0 if t.lower_only else None)

    def assign(self, tasks: Sequence[Ch5Task]) -> list[ModuleEvent | str]:
        """The tasks' modules in every layer (5.5.1); the lost tasks in the bottom layers only."""
        self.tasks = list(tasks)
        return self.graph.assign_tasks([self._graph_task(t) for t in self.tasks])

    def add_layers(self, specs: Sequence[LayerSpec], tasks: Sequence[Ch5Task] = ()) -> list[ModuleEvent | str]:
        """5.6.3 (1): new layers on new state features while the graph runs (see
        :meth:`~lab.learn.graph.LayerGraph.add_layers`), and new tasks whose modules only the new layers get."""
        k0 = self.graph.stack_base() + 1  # where the new layers begin: the stacked ones are removed first
        spaces = image_spaces(specs, self.cfg)
        events = self.graph.add_layers(specs, [spaces[j].n for j in sorted(spaces)], self.n_actions)
        for j, sp in spaces.items():
            self.spaces[k0 + j] = sp
        self.tasks += list(tasks)
        self.graph.tasks += [self._graph_task(t) for t in tasks]
        if tasks:
            events += self.graph._assign_from(k0)
        self.task = None
        return events

    def situations(self, obs: Mapping[str, Centroid]) -> list[Contribution | None]:
        return [self.spaces[b].contribution(obs.get(self.spaces[b].key)) for b in self.graph.bottoms]

    def observe(self, obs: Mapping[str, Centroid], a0: Contribution | None, learn: bool = True
                ) -> list[ModuleEvent | str]:
        """Every module of every layer learns from the step (off-policy, whoever acted)."""
        return self.graph.observe_all(self.situations(obs), a0, learn=learn, distribute=learn)

    def begin(self) -> None:
        self.graph.begin()
        self.strategy.reset()

    def decide(self, task: str) -> tuple[np.ndarray | None, bool]:
        """The task strategy (5.4) for a task: (the bottom action contribution of the chain's bottom module,
        whether a module could handle the situation)."""
        if task != self.task:
            self.task = task
            t = next(x for x in self.tasks if x.name == task)
            self.strategy.targets = dict(self._graph_task(t).targets)
            self.strategy.reset()
        d = self.strategy.decide(self.graph)
        self.decision = d
        return d.action, bool(d.able and d.action is not None)

    def save(self) -> dict[str, Any]:
        return {"graph": self.graph.save(), "task": self.task, "strategy": self.strategy.save_progress()}

    def restore(self, st: dict[str, Any]) -> None:
        self.graph.restore(st["graph"])
        self.spaces = image_spaces(self.graph.specs, self.cfg)  # a grown graph has more spaces (5.6.3 (1))
        self.task = None
        if st.get("task"):
            t = next(x for x in self.tasks if x.name == st["task"])
            self.task = t.name
            self.strategy.targets = dict(self._graph_task(t).targets)
        if st.get("strategy") is not None:  # the strategy's progress: unable modules, region, stall watch, ...
            self.strategy.restore_progress(st["strategy"])


class MonolithicLearner:
    """5.5.1: one learning module per task on the direct product of the bottom spaces (83 x 83 = 6,889
    representative states for the ball and the goal), the same representative actions and the same
    continuous-valued Q-learning (eq. 4.4) as the layers' modules, its own bottom time (a transition ends when
    the product state's nearest representative state changes). A task with a target in some of the spaces
    has the marginal goal (every product state with the target's cell there); with all, one state."""

    name = "monolithic"

    def __init__(self, cfg: Ch5Config, spaces: Sequence[ImageSpace], tasks: Sequence[Ch5Task]):
        self.cfg = cfg
        self.spaces = list(spaces)
        self.sizes = [sp.n for sp in self.spaces]
        self.n_actions = len(torque_grid(cfg.torque_grid))
        keys = state_keys("multiplicative", [np.arange(n) for n in self.sizes])
        base = cfg.hierarchy_params().bottom
        self.params = replace(base, max_modules=max(len(tasks), 1))
        self.layer = Layer(0, keys, np.arange(self.n_actions), self.params, n_parts=len(self.spaces), bottom=True)
        self.strides = np.cumprod([1] + self.sizes[::-1])[:-1][::-1]  # row-major index strides
        self.task_module: dict[str, int] = {}
        self.tasks: list[Ch5Task] = []
        self.prev: Contribution | None = None
        self.seg: tuple[Contribution, Contribution, int] | None = None
        self.state: Contribution | None = None
        self.g = np.zeros(0)
        self.task: str | None = None
        self.steps = 0
        self._watch: tuple[float, int] | None = None  # (best g, steps since) of its task module in control
        self._unable: int | None = None  # the nearest state where it was found unable (the stall rule)
        for t in tasks:
            self.add_task(t)

    def add_task(self, t: Ch5Task) -> None:
        """A module for the task: its goal is the target's cells (a marginal where the target leaves spaces
        out)."""
        cells = []
        for sp in self.spaces:
            c = sp.contribution(t.targets[sp.key]) if sp.key in t.targets else None
            cells.append(None if c is None else nearest_state(c))
        if all(c is None for c in cells):
            raise UserError(f"task {t.name!r}: its target is in none of the monolithic learner's spaces")
        if all(c is not None for c in cells):
            goal = int(np.dot(cells, self.strides))
            mid, _ = self.layer.assign(goal)
        else:
            part = next(i for i, c in enumerate(cells) if c is not None)
            mid, _ = self.layer.assign_marginal(part, cells[part])
        self.task_module[t.name] = mid
        self.tasks = [x for x in self.tasks if x.name != t.name] + [t]

    def situation(self, obs: Mapping[str, Centroid]) -> Contribution | None:
        """The product contribution vector: outer product of the spaces' contributions."""
        idx, w = np.zeros(1, np.int64), np.ones(1)
        for sp, stride in zip(self.spaces, self.strides, strict=True):
            c = sp.contribution(obs.get(sp.key))
            if c is None:
                return None
            idx = (idx[:, None] + stride * c.idx[None, :]).ravel()
            w = (w[:, None] * c.w[None, :]).ravel()
        return Contribution(idx, w)

    def begin(self) -> None:
        self.prev = None
        self.seg = None
        self._watch = self._unable = None

    def observe(self, obs: Mapping[str, Centroid], a0: Contribution | None, learn: bool = True) -> list:
        s0 = self.situation(obs)
        if learn and s0 is not None and a0 is not None and self.prev is not None:
            seg = self.seg
            if seg is not None and not (seg[1].idx.size == a0.idx.size and (seg[1].idx == a0.idx).all()
                                        and np.allclose(seg[1].w, a0.w)):
                seg = None
            if seg is None:
                seg = (self.prev, a0, 0)
            seg = (seg[0], seg[1], seg[2] + 1)
            self.seg = seg
            if nearest_state(s0) != nearest_state(seg[0]) or seg[2] >= self.cfg.bottom_cap:
                self.layer.learn(seg[0], seg[1], s0, remember=self.cfg.sweep_every > 0)
                self.seg = None
        elif s0 is None or a0 is None:
            self.seg = None
        self.prev = s0
        self.state = s0
        if learn:
            self.steps += 1
            if self.cfg.sweep_every and self.steps % self.cfg.sweep_every == 0:
                self.layer.sweep(self.cfg.sweeps)
        self.g = self.layer.activations(s0)
        return []

    def decide(self, task: str) -> tuple[np.ndarray | None, bool]:
        """The task's module: its greedy action (eq. 4.2) where its goal state activation reaches the
        threshold -- and, as for the layers' bottom modules (``stall_steps``), not where it has made no
        progress (its g has not risen by 0.01) for ``stall_steps`` steps of its own control: then it is unable
        until the situation's nearest representative state changes."""
        if task != self.task:
            self.task = task
            self._watch = None
        m = self.layer.module_index(self.task_module[task])
        if m is None or self.state is None:
            return None, False
        here = nearest_state(self.state)
        g = float(self.g[m])
        if self._unable is not None and self._unable != here:
            self._unable = None
        able = g >= self.cfg.handle_threshold and self._unable is None
        if able and self.cfg.stall_steps > 0:
            w = self._watch
            if w is None or g > w[0] + 0.01:
                self._watch = (g, 0)
            elif w[1] + 1 >= self.cfg.stall_steps:
                self._unable, self._watch, able = here, None, False
            else:
                self._watch = (w[0], w[1] + 1)
        elif not able:
            self._watch = None
        return self.layer.policy(m, self.state), able

    def save(self) -> dict[str, Any]:
        c = self.prev
        return {"layer": self.layer.state(), "task_module": dict(self.task_module), "steps": self.steps,
                "task": self.task, "watch": self._watch, "unable": self._unable,
                "prev": None if c is None else (c.idx.copy(), c.w.copy()),
                "seg": None if self.seg is None else ((self.seg[0].idx.copy(), self.seg[0].w.copy()),
                                                      (self.seg[1].idx.copy(), self.seg[1].w.copy()), self.seg[2])}

    def restore(self, st: dict[str, Any]) -> None:
        def c(x):
            return None if x is None else Contribution(np.array(x[0]), np.array(x[1]))

        self.layer = Layer.from_state(st["layer"], self.params)
        self.task_module = {str(k): int(v) for k, v in st["task_module"].items()}
        self.steps = int(st["steps"])
        self.prev = c(st["prev"])
        s = st["seg"]
        self.seg = None if s is None else (c(s[0]), c(s[1]), int(s[2]))
        self.state = self.prev
        self.g = self.layer.activations(self.prev)
        self.task = st.get("task")
        self._watch = None if st.get("watch") is None else tuple(st["watch"])
        self._unable = st.get("unable")


class Following:
    """5.5.2's learned policy following rate: the share of the last ``window`` control steps whose action came
    from the learned policy."""

    def __init__(self, window: int):
        self.window = window
        self.last: deque[int] = deque(maxlen=window)
        self.total = 0

    def add(self, learned: bool) -> float:
        self.last.append(int(learned))
        self.total += int(learned)
        return self.rate

    @property
    def rate(self) -> float:
        return sum(self.last) / self.window  # the first steps count as steps of the initial controller


def following_rates(learned: Sequence[int], window: int = 100) -> np.ndarray:
    """The following rate after each step of a 0/1 sequence (steps before the first count as not following)."""
    x = np.asarray(learned, float)
    c = np.concatenate([[0.0], np.cumsum(x)])
    i = np.arange(1, x.size + 1)
    return (c[i] - c[np.maximum(i - window, 0)]) / window


def steps_to(rates: np.ndarray, level: float = 0.9) -> int | None:
    """The first step (1-based) at which the rate reaches ``level``; None if never."""
    hit = np.flatnonzero(np.asarray(rates) >= level - 1e-12)
    return int(hit[0]) + 1 if hit.size else None


# -- the agent -----------------------------------------------------------------------------------------------


def observe_spaces(percept: Percept | None, keys: Sequence[str]) -> dict[str, Centroid]:
    """The centroid of each "camera/object" space the learners read."""
    if percept is None:
        return {}
    out = {}
    for k in keys:
        cam, obj = k.split("/")
        if cam in percept.views:
            out[k] = centroid(percept, cam, obj)
    return out


class Ch5Agent:
    """A chapter-5 learner on the robot: the initial controller hands over to the learned policy (5.5.2).

    *The handover rule* (the thesis does not say how the robot decides): at every control step the driving
    learner is asked for its action for the current task -- the hierarchy through the task strategy of 5.4
    (the search for a module that can handle the situation, i.e. whose goal state activation g at the current
    situation reaches ``handle_threshold``; a higher module in control keeps it while its commanded action
    runs), the monolithic learner through its task's module (g reaching the same threshold). If a module can
    handle the situation, its policy acts (eq. 4.2 through the chain of command down to the torques);
    otherwise the initial controller acts. The same rule serves every learner. A learner in the *shadow* is
    asked the same question at every step, and its answer counted, but it does not act.

    Every module of every learner learns from every step, whoever acted (off-policy).
    """

    name = "ch5"

    def __init__(self, cfg: Ch5Config, graph: GraphConfig, initial: InitialConfig, tasks: Sequence[Ch5Task],
                 mission: Sequence[str], rng: np.random.Generator, drive: str | None = None,
                 shadow: bool | None = None, hierarchy: HierarchyLearner | None = None):
        self.cfg, self.initial_cfg, self.rng = cfg, initial, rng
        self.torques = torque_grid(cfg.torque_grid)
        self.base_tasks = list(tasks)
        specs = graph.specs()
        drive = cfg.drive if drive is None else drive
        shadow = cfg.shadow if shadow is None else shadow
        all_tasks = self.base_tasks + lost_tasks(image_spaces(specs, cfg))
        self.learners: dict[str, HierarchyLearner | MonolithicLearner] = {}
        if drive == "hierarchy" or shadow:
            self.learners["hierarchy"] = hierarchy or HierarchyLearner(cfg, specs, all_tasks)
        if drive == "monolithic" or shadow:
            spaces = image_spaces(specs, cfg)
            self.learners["monolithic"] = MonolithicLearner(cfg, [spaces[b] for b in sorted(spaces)],
                                                            self.base_tasks)
        self.driver = drive
        self.keys = sorted({sp.key for sp in image_spaces(specs, cfg).values()})
        self.mission = list(mission)  # task names pursued in turn (navigation: ball, goal, ball, ...)
        self.mission_pos = 0
        self.user_task: Ch5Task | None = None
        self.following = {n: Following(cfg.window) for n in self.learners}
        self.learned_now = {n: False for n in self.learners}
        self.learning = True
        self.epsilon = 0.0
        self.obs: dict[str, Centroid] = {}
        self.last_action: Contribution | None = None
        self._action_key: tuple[float, float] | None = None
        self.last_torques = np.zeros(2)
        self.step_count = 0
        self.trips = 0
        self.just_reached: str | None = None
        self.events: deque[str] = deque(maxlen=50)
        self.new_events: list[ModuleEvent | str] = []
        self._spaces: dict[str, ImageSpace] | None = None
        self.walk = None  # a random walk (lab.learn.ch4.GridWalk) that drives instead of the learners (5.6.2)
        self.by_initial = False  # the last step's torques were the initial controller's (no learned action)
        self.handover = True  # False: the driver's action even where no module can handle (no initial controller)
        self.controller_only = False  # the initial controller alone: no learner observes, learns or decides
        self.grow_at: tuple[int, list[LayerSpec], list[Ch5Task]] | None = None  # live growth (5.6.3 (1))
        self._percept: Percept | None = None
        self.structure: deque[str] = deque(maxlen=20)  # layers added and auto's choices (the dashboard)

    # -- tasks ---------------------------------------------------------------------------------------------
    @property
    def hierarchy(self) -> HierarchyLearner | None:
        return self.learners.get("hierarchy")  # type: ignore[return-value]

    @property
    def task(self) -> Ch5Task:
        if self.user_task is not None:
            return self.user_task
        name = self.mission[self.mission_pos % len(self.mission)]
        return next(t for t in self.base_tasks if t.name == name)

    def reached(self, obs: Mapping[str, Centroid], task: Ch5Task | None = None) -> bool:
        """The task's target is reached when, in each of its spaces, the situation's nearest representative
        state is the target's (the same reading for every learner)."""
        task = task or self.task
        if self._spaces is None:
            self._spaces = {sp.key: sp for sp in image_spaces(self._specs(), self.cfg).values()}
        spaces = self._spaces
        for key, c in task.targets.items():
            sp = spaces[key]
            now, t = sp.contribution(obs.get(key)), sp.contribution(c)
            if now is None or t is None or nearest_state(now) != nearest_state(t):
                return False
        return True

    def _specs(self) -> list[LayerSpec]:
        h = self.hierarchy
        if h is not None:
            return h.graph.specs
        mono = self.learners["monolithic"]
        return [LayerSpec(sp.key, space=sp.key) for sp in mono.spaces]  # type: ignore[union-attr]

    def object_of(self, task: Ch5Task) -> str:
        """The object the initial controller turns to: the ball if the task's target has it, else the goal."""
        objs = [k.split("/")[1] for k in task.targets]
        return "ball" if "ball" in objs else objs[0]

    # -- the loop's side ------------------------------------------------------------------------------------
    def begin_trial(self, step: Step) -> None:
        learners = self._active_learners()
        for lr in learners.values():
            lr.begin()
        self.obs = observe_spaces(step.percept, self.keys)
        self.last_action = None
        self._action_key = None
        for lr in learners.values():
            lr.observe(self.obs, None, learn=False)

    def _active_learners(self) -> dict[str, HierarchyLearner | MonolithicLearner]:
        """The learners that take part in a step: none with ``controller_only`` (the experiments' reference)."""
        return {} if self.controller_only else self.learners

    def act(self, step: Step) -> np.ndarray:
        self._percept = step.percept
        return self.act_on(observe_spaces(step.percept, self.keys))

    def act_on(self, obs: dict[str, Centroid]) -> np.ndarray:
        """One control step: every learner learns from it; the task is checked; the driver (or the initial
        controller) chooses the torques (see the class docstring for the rule)."""
        self.obs = obs
        self.step_count += 1
        self.new_events = []
        if self.grow_at is not None and self.step_count >= self.grow_at[0]:
            _, specs, tasks = self.grow_at
            self.grow_at = None
            self.add_layers(specs, tasks)
            self.obs = obs = {**obs, **observe_spaces(self._percept, [k for k in self.keys if k not in obs])} \
                if self._percept is not None else obs
        n0 = len(self.new_events)  # the growth's events are in self.events already
        learners = self._active_learners()
        for name, lr in learners.items():
            evs = lr.observe(obs, self.last_action, learn=self.learning)
            if name == "hierarchy":
                self.new_events += evs
        self.just_reached = None
        if self.reached(obs):
            self.just_reached = self.task.name
            self.trips += 1
            if self.user_task is None:
                self.mission_pos += 1
            self.new_events.append(f"reached the {self.just_reached} target")
        for e in self.new_events[n0:]:
            self.events.append(f"step {self.step_count}: {self.describe(e)}")
            if isinstance(e, str) and ("auto chose" in e or " added on " in e):
                self.structure.append(f"step {self.step_count}: {e}")
        task = self.task
        torques = None
        if self.walk is not None:  # the learning stage of 5.6.2: random motion, the learners only learn
            torques = self.walk.act()
        for name, lr in learners.items():
            if self.walk is not None:
                break
            action, able = lr.decide(task.name)
            self.learned_now[name] = able
            self.following[name].add(able)
            if name == self.driver and (able or not self.handover) and action is not None:
                if not (self.epsilon > 0 and self.rng.random() < self.epsilon):
                    torques = np.clip(action @ self.torques, -1.0, 1.0)
                else:
                    self.learned_now[name] = False
        self.by_initial = torques is None and self.walk is None  # the initial controller chose the torques
        if torques is None:
            key = f"{self.initial_cfg.camera}/{self.object_of(task)}"
            c = self.obs.get(key, Centroid(False, 0, 0, 0))
            t = task.targets.get(key)
            torques = initial_action(c, self.initial_cfg, self.torques, t.y if t is not None and t.seen else None)
        self.last_torques = np.array(torques, float)
        key = (float(self.last_torques[0]), float(self.last_torques[1]))
        if key != self._action_key:
            n = self.cfg.torque_grid
            self.last_action = multilinear(((key[0] + 1) / 2, (key[1] + 1) / 2), (n, n))
            self._action_key = key
        return self.last_torques

    def end_trial(self, step: Step) -> None:
        pass

    def describe(self, e: ModuleEvent | str) -> str:
        if isinstance(e, str):
            return e
        h = self.hierarchy
        name = h.graph.specs[e.layer].name if h is not None and e.layer < len(h.graph.specs) else e.layer
        if e.kind == "moved":
            return f"layer {name}: module {e.module} moved {e.old_goal} -> {e.goal}"
        return f"layer {name}: module {e.module} {e.kind} at {e.goal}"

    def handle(self, command: object) -> bool:
        if isinstance(command, SetExploration):
            self.epsilon = command.checked()
            return True
        if isinstance(command, ClearTarget):
            if self.user_task is not None:
                self.user_task = None
                self._reassign()
            self.events.append(f"step {self.step_count}: target cleared (back to the mission)")
            return True
        if isinstance(command, SetTarget):
            self.walk = None  # a target ends the random motion of a learning stage (5.6.2): the task stage
            if command.from_current:
                seen = {k: c for k, c in self.obs.items() if c.seen}
                if not seen:
                    raise UserError("target from the current situation: the robot sees neither the ball nor the "
                                    "goal now")
                targets = seen
            else:
                targets = {}
                for k, xy in dict(command.centroids).items():
                    if k not in self.keys:
                        raise UserError(f"target: unknown image space {k!r}; allowed: " + ", ".join(self.keys))
                    targets[k] = Centroid(True, *target_centroid(k, xy), 0)
                if not targets:
                    raise UserError("target: give a centroid for at least one of " + ", ".join(self.keys))
            self.user_task = Ch5Task("target", targets)
            self._reassign()
            self.events.append(f"step {self.step_count}: target set at "
                               + ", ".join(f"{k} ({c.x:.2f}, {c.y:.2f})" for k, c in targets.items()))
            return True
        return False

    def add_layers(self, specs: Sequence[LayerSpec], tasks: Sequence[Ch5Task] = ()) -> None:
        """5.6.3 (1): the hierarchy grows new layers on new state features while it runs."""
        h = self.hierarchy
        for e in h.add_layers(specs, tasks):
            self.new_events.append(e)
            self.events.append(f"step {self.step_count}: {self.describe(e)}")
            if isinstance(e, str) and " added on " in e:
                self.structure.append(f"step {self.step_count}: {e}")
        self.base_tasks += list(tasks)
        self.keys = sorted({sp.key for sp in h.spaces.values()})
        self._spaces = None

    def _reassign(self) -> None:
        """Task modules for the mission's tasks, the lost tasks and the user's target, if any."""
        tasks = self.base_tasks + ([self.user_task] if self.user_task is not None else [])
        h = self.hierarchy
        if h is not None:
            for e in h.assign(tasks + lost_tasks(h.spaces)):
                self.events.append(f"step {self.step_count}: {self.describe(e)}")
            h.task = None
        mono = self.learners.get("monolithic")
        if mono is not None and self.user_task is not None:
            mono.add_task(self.user_task)  # type: ignore[union-attr]

    # -- reading ----------------------------------------------------------------------------------------------
    def snapshot(self) -> snap.Ch5Snapshot:
        h = self.hierarchy
        mono = self.learners.get("monolithic")
        mono_g = {}
        if mono is not None:
            for t, mid in mono.task_module.items():  # type: ignore[union-attr]
                m = mono.layer.module_index(mid)  # type: ignore[union-attr]
                mono_g[t] = float(mono.g[m]) if m is not None and mono.g.size > m else 0.0  # type: ignore
        target = {k: (c.x, c.y) for k, c in self.task.targets.items() if c.seen}
        common = dict(task=self.task.name, driver=self.driver,
                      following={n: f.rate for n, f in self.following.items()},
                      learned_now=dict(self.learned_now), trips=self.trips, monolithic=mono_g)
        if h is None:
            return snap.Ch5Snapshot(step=self.step_count, layers=(), spaces=(), q_table_sizes=(), target=target,
                                    strategy=(), events=tuple(self.events), compose=(), chain=(), **common)
        graph = h.graph
        d = h.decision if h.decision is not None else None
        layers = []
        for k, layer in enumerate(graph.layers):
            g = graph.g[k] if graph.g[k].size == layer.n_modules else np.zeros(layer.n_modules)
            b = np.zeros(layer.n_modules)
            active = None
            if d is not None and k < len(d.behavior) and d.behavior[k].size == layer.n_modules:
                b = d.behavior[k].copy()
                if d.active[k] is not None and d.active[k] < layer.n_modules:
                    active = int(layer.ids[d.active[k]])
            spec = graph.specs[k]
            layers.append(snap.LayerSnapshot(k, spec.name, layer.n_states, layer.n_actions, layer.ids.copy(),
                                             layer.goals.copy(), g.copy(), b, active, spec.inputs))
        spaces = []
        for b, sp in sorted(h.spaces.items()):
            layer = graph.layers[b]
            grid = layer.goals < sp.nx * sp.ny
            c = self.obs.get(sp.key)
            spaces.append(snap.ImageSpace(sp.camera, sp.obj, (sp.nx, sp.ny), layer.ids[grid].copy(),
                                          sp.xy(layer.goals[grid]).reshape(-1, 2),
                                          (c.x, c.y) if c is not None and c.seen else None))
        compose = tuple("bottom" if s.bottom else s.compose for s in graph.specs)
        return snap.Ch5Snapshot(
            step=self.step_count, layers=tuple(layers), spaces=tuple(spaces),
            q_table_sizes=tuple(int(layer.Q.size) for layer in graph.layers), target=target,
            strategy=d.chain if d is not None else (), events=tuple(self.events), compose=compose,
            chain=tuple(d.command) if d is not None else (), structure=tuple(self.structure), **common)

    # -- save / restore -------------------------------------------------------------------------------------
    def save(self) -> dict[str, Any]:
        la = self.last_action
        return {"learners": {n: lr.save() for n, lr in self.learners.items()}, "rng": self.rng.bit_generator.state,
                "mission_pos": self.mission_pos, "step_count": self.step_count, "trips": self.trips,
                "following": {n: list(f.last) for n, f in self.following.items()},
                "last_action": None if la is None else (la.idx.copy(), la.w.copy()),
                "last_torques": self.last_torques.copy(), "epsilon": self.epsilon, "learning": self.learning,
                "events": list(self.events)}

    def restore(self, state: dict[str, Any]) -> None:
        for n, st in state["learners"].items():
            self.learners[n].restore(st)
        h = self.hierarchy
        if h is not None:
            self.keys = sorted({sp.key for sp in h.spaces.values()})
            self._spaces = None
        self.rng.bit_generator.state = state["rng"]
        self.mission_pos, self.step_count = int(state["mission_pos"]), int(state["step_count"])
        self.trips = int(state["trips"])
        for n, xs in state["following"].items():
            self.following[n].last = deque(xs, maxlen=self.cfg.window)
        la = state["last_action"]
        self.last_action = None if la is None else Contribution(np.array(la[0]), np.array(la[1]))
        self._action_key = None
        self.last_torques = np.array(state["last_torques"], float)
        self.epsilon, self.learning = float(state["epsilon"]), bool(state["learning"])
        self.events = deque(state["events"], maxlen=50)


__all__ = ["STRIDE", "Ch5Agent", "Ch5Config", "Ch5Task", "Following", "GraphConfig", "HierarchyLearner",
           "InitialConfig", "MissionConfig", "MonolithicLearner", "following_rates", "initial_action",
           "parse_layer", "steps_to"]
