"""The chapter-4 agent: a multi-layered learning system that builds its own hierarchy (4.2, 4.3).

The bottom layer's space is the goal's image centroid in the perspective and the omnidirectional camera,
each on a 9 x 9 grid (162 representative states); its actions are the wheel torques on a 3 x 3 grid. The
robot moves at random (:class:`GridWalk`) while every module of every layer learns from the stream, the
layers distribute their modules' goal states and new layers are stacked. Given a target situation
(:class:`~lab.agent.SetTarget`) it follows the task strategy of 4.2.6 instead.
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass
from typing import Any

import numpy as np

from lab.agent import ClearTarget, SetExploration, SetTarget, target_centroid
from lab.config import param
from lab.errors import UserError
from lab.learn import snapshots as snap
from lab.learn.cq import Contribution, multilinear
from lab.learn.hierarchy import Hierarchy, HierarchyParams, TaskStrategy
from lab.learn.modules import LayerParams, ModuleEvent
from lab.learn.spaces import CompositeSpace, ImageSpace
from lab.sense.features import Centroid, centroid
from lab.sense.senses import Percept
from lab.sim import Step
from lab.world.actions import torque_grid

LAYER_NAMES = ("bottom", "middle", "upper", "top")


@dataclass(frozen=True)
class ExploreConfig:
    """[explore]: the random exploration of 4.3.2 ("the robot moved at random")."""

    hold_min: int = param(5, "Fewest control steps a random representative action is held.", lo=1, hi=10000)
    hold_max: int = param(40, "Most control steps a random representative action is held.", lo=1, hi=10000)
    forward: float = param(0.2, "Probability of choosing the straight-forward action; otherwise one of the "
                           "representative actions uniformly.", lo=0.0, hi=1.0)

    def check(self) -> str:
        return "hold_min must not exceed hold_max" if self.hold_min > self.hold_max else ""


class GridWalk:
    """Random representative actions (torque pairs of the grid) held for random durations (seeded).

    Why not continuous random torques: an executed action is then a mixture of representative actions,
    learning constrains only those mixtures, and the max of eq. 4.3 picks whichever pure action the mixtures
    left too high -- the values grow without bound (we measured it). With representative actions each Q_ij
    is estimated directly.
    """

    def __init__(self, cfg: ExploreConfig, torques: np.ndarray, rng: np.random.Generator):
        self.cfg, self.torques, self.rng = cfg, torques, rng
        self.forward_index = int(np.argmin(np.abs(torques - 1.0).sum(axis=1)))
        self.left = 0
        self.index = 0

    def act(self) -> np.ndarray:
        if self.left <= 0:
            if self.rng.random() < self.cfg.forward:
                self.index = self.forward_index
            else:
                self.index = int(self.rng.integers(len(self.torques)))
            self.left = int(self.rng.integers(self.cfg.hold_min, self.cfg.hold_max + 1))
        self.left -= 1
        return self.torques[self.index]

    def begin_trial(self) -> None:
        self.left = 0

    def save(self) -> dict:
        return {"left": self.left, "index": self.index}

    def restore(self, state: dict) -> None:
        self.left, self.index = int(state["left"]), int(state["index"])


@dataclass(frozen=True)
class ModulesConfig:
    """The learning modules and layers of chapters 4 and 5 (4.2.2-4.2.6): shared [learner] keys."""

    torque_grid: int = param(3, "Representative torques per wheel (4.3.1: 3, i.e. 3 x 3 actions).", lo=2, hi=9)
    alpha: float = param(0.25, "Learning rate of eq. 4.4.", lo=0.0, hi=1.0)
    gamma: float = param(0.5, "Discount per bottom transition (an action lasts until the state changes).",
                         lo=0.0, hi=1.0)
    activation_gamma: float = param(0.0, "Issue 22: the bottom modules' goal state activations read as this "
                                    "discount per transition (a value gamma^k is read as activation_gamma^k), so "
                                    "the thresholds keep their meaning in transitions whatever gamma is; 0: g is "
                                    "the normalised Q itself.", lo=0.0, hi=1.0)
    gamma_higher: float = param(0.7, "Discount per action of a higher layer.", lo=0.0, hi=1.0)
    neighbor: float = param(0.2, "T of 4.2.4 step 1 at the bottom: neighbours have a larger contribution.",
                            lo=0.0, hi=1.0)
    neighbor_higher: float = param(0.2, "T of 4.2.4 step 1 at higher layers.", lo=0.0, hi=1.0)
    add_below: float = param(0.5, "4.2.4 step 5: the others' activations are 'low' below this (bottom).",
                             lo=0.0, hi=1.0)
    add_below_higher: float = param(0.5, "4.2.4 step 5 at higher layers.", lo=0.0, hi=1.0)
    delete_above: float = param(0.85, "4.2.4 step 6: the others' activations are 'high' above this (bottom).",
                                lo=0.0, hi=1.0)
    delete_above_higher: float = param(0.9, "4.2.4 step 6 at higher layers.", lo=0.0, hi=1.0)
    move_margin: float = param(0.1, "4.2.4 step 7: move only to a neighbour this much less activated.",
                               lo=0.0, hi=1.0)
    min_visits: int = param(20, "A goal state (new or moved) must have been the nearest representative state "
                            "of this many situations.", lo=0, hi=1000000)
    min_visits_higher: int = param(5, "The same at higher layers.", lo=0, hi=1000000)
    min_visits_add: int = param(20, "A new module's goal state must have been the nearest representative state "
                                "of this many situations (bottom; 1: any state the robot is at).", lo=0, hi=1000000)
    replay: int = param(2000, "Recent transitions a module just added is trained on (0: none).", lo=0,
                        hi=100000)
    replay_sweeps: int = param(30, "Most batch sweeps of eq. 4.4 over those transitions (they stop earlier "
                               "when no value changes by more than 0.001).", lo=0, hi=10000)
    replay_on_move: bool = param(False, "Also retrain a moved module on the replay (else it keeps its values).")
    forget_on_move: bool = param(True, "A lower module moved its goal (4.2.4 step 7): the layers above forget "
                                 "what they learned about it, as a state and as an action (false: they keep it "
                                 "and go on learning; a move is to a neighbouring state).")
    max_modules: int = param(200, "Most modules per layer.", lo=1, hi=10000)
    pattern_floor: float = param(0.5, "Lower goal state activations below this fraction of the strongest are "
                                 "left out of a higher layer's state.", lo=0.0, hi=1.0)
    hysteresis: float = param(0.2, "A higher layer's state changes when another lower module's activation "
                              "exceeds the dominant one's by this.", lo=0.0, hi=1.0)
    hold_cap: int = param(300, "Most bottom steps a higher layer's action lasts.", lo=1, hi=100000)
    bottom_cap: int = param(40, "Most steps a bottom transition lasts (it ends when the nearest "
                            "representative state or the action changes).", lo=1, hi=100000)
    action_reading: str = param("region", "Issue 22: how a higher layer reads the action executed while no "
                                "higher module commands: 'region' (the lower module whose region the robot "
                                "moved into, Fig. 5.2) or 'policy' (the lower module whose policy the motion "
                                "followed most; the layer reading the bottom only).", choices=("region", "policy"))
    reached_activation: float = param(0.9, "A commanded lower module has reached its goal above this g.",
                                      lo=0.0, hi=1.0)
    max_layers: int = param(6, "Most layers.", lo=1, hi=20)
    layer_every: int = param(10000, "Bottom steps between checks whether to add a layer (4.2.5).", lo=1)
    record: int = param(5000, "Transitions of the top layer kept to grow a new layer on.", lo=1, hi=1000000)
    handle_threshold: float = param(0.3, "4.2.6: a module can handle the situation if its goal state "
                                    "activation there exceeds this.", lo=0.0, hi=1.0)
    stall_steps: int = param(0, "While pursuing a target: steps without a rise of the active bottom module's "
                             "goal state activation after which it counts as unable until the robot's region "
                             "changes (the strategy escalates or commands another module; 0: never).", lo=0,
                             hi=100000)
    commit: bool = param(True, "4.2.6: a higher module in control of the task keeps it while the action it "
                         "commanded runs (the search for a module that can handle is redone when it ends); "
                         "false: at every step.")
    able_commands: bool = param(False, "4.2.6 applied to commands: a higher module activates only lower modules "
                                "that can handle the situation (goal state activation >= handle_threshold), "
                                "by its eq. 4.2 policy restricted to them; false: any lower module.")
    command_floor: float = param(0.0, "Issue 22: a higher module activates only lower modules whose goal state "
                                 "activation is at least this (the largest component of its eq. 4.2 policy among "
                                 "them), if any is left; 0: any lower module. A softer able_commands.",
                                 lo=0.0, hi=1.0)
    no_return: bool = param(False, "Issue 22: a higher module does not activate the lower module of the region "
                            "the robot just came from (the most active one before the present one).")
    escalate_unable: bool = param(False, "4.2.6: a higher module whose every lower module to activate was found "
                                  "unable (stall_steps) cannot handle the situation either: the search goes on "
                                  "to the layer above; false: it activates its unable goal module again.")

    def hierarchy_params(self) -> HierarchyParams:
        common = dict(alpha=self.alpha, move_margin=self.move_margin, replay=self.replay,
                      replay_sweeps=self.replay_sweeps, replay_on_move=self.replay_on_move,
                      max_modules=self.max_modules)
        bottom = LayerParams(gamma=self.gamma, activation_gamma=self.activation_gamma, neighbor=self.neighbor,
                             add_below=self.add_below,
                             delete_above=self.delete_above, min_visits=self.min_visits,
                             add_min_visits=self.min_visits_add, **common)
        higher = LayerParams(gamma=self.gamma_higher, neighbor=self.neighbor_higher,
                             add_below=self.add_below_higher, delete_above=self.delete_above_higher,
                             min_visits=self.min_visits_higher, add_min_visits=self.min_visits_higher, **common)
        return HierarchyParams(bottom=bottom, higher=higher, pattern_floor=self.pattern_floor,
                               hysteresis=self.hysteresis, hold_cap=self.hold_cap, bottom_cap=self.bottom_cap,
                               reached_activation=self.reached_activation, max_layers=self.max_layers,
                               action_reading=self.action_reading, forget_on_move=self.forget_on_move,
                               layer_every=self.layer_every, record=self.record,
                               handle_threshold=self.handle_threshold)


@dataclass(frozen=True)
class Ch4Config(ModulesConfig):
    """[learner]: the multi-layered learning system of chapter 4 (4.2.2-4.2.6, 4.3.1)."""

    obj: str = param("goal", "The object whose image centroid makes the bottom state (4.3: only the goal).",
                     choices=("goal", "ball"))
    cameras: tuple[str, ...] = param(("perspective", "omni"), "Cameras of the bottom space, in priority order.")
    perspective_grid: tuple[int, int] = param((9, 9), "Representative states (nx, ny) on the perspective image.",
                                              lo=2, hi=64)
    omni_grid: tuple[int, int] = param((9, 9), "Representative states (nx, ny) on the omni image.", lo=2, hi=64)
    lost_states: bool = param(False, "Add 'lost into the left / right' states to each image space (5.5.1).")
    composite: str = param("first", "How the cameras share a situation: 'first' seen camera takes it all, or "
                           "'share' equally (see lab/learn/spaces.py).", choices=("first", "share"))
    epsilon: float = param(0.0, "Probability of a random action while pursuing a target.", lo=0.0, hi=1.0)
    reached: str = param("state", "When a target counts as reached: the situation's nearest representative state "
                         "is the target's ('state'), or the goal of the bottom module nearest the target "
                         "('module', as 4.3.2 reads: 'reached the target position using this module').",
                         choices=("state", "module"))
    learn_in_task: bool = param(False, "Keep learning (and distributing) while pursuing a target.")
    task_modules: bool = param(True, "Give a target to a task module in every layer (5.5.1), which the "
                               "self-distribution never moves or deletes.")

    def check(self) -> str:
        bad = [c for c in self.cameras if c not in ("perspective", "omni")]
        if bad or not self.cameras:
            return f"cameras = {list(self.cameras)}: each must be 'perspective' or 'omni'"
        if len(set(self.cameras)) != len(self.cameras):
            return f"cameras = {list(self.cameras)}: a camera is listed twice"
        return ""


def bottom_space(cfg: Ch4Config) -> CompositeSpace:
    grids = {"perspective": cfg.perspective_grid, "omni": cfg.omni_grid}
    return CompositeSpace([ImageSpace(c, cfg.obj, *grids[c], lost_states=cfg.lost_states) for c in cfg.cameras],
                          mode=cfg.composite)


class Ch4Agent:
    """The multi-layered learning system as an :class:`~lab.agent.Agent`."""

    name = "ch4"

    def __init__(self, cfg: Ch4Config, explore: ExploreConfig, rng: np.random.Generator):
        self.cfg = cfg
        self.rng = rng
        self.space = bottom_space(cfg)
        self.torques = torque_grid(cfg.torque_grid)
        self.h = Hierarchy(self.space.n, len(self.torques), cfg.hierarchy_params())
        self.strategy = TaskStrategy(cfg.handle_threshold, cfg.stall_steps, commit=cfg.commit,
                                     able_commands=cfg.able_commands, escalate_unable=cfg.escalate_unable,
                                     command_floor=cfg.command_floor, no_return=cfg.no_return)
        self.walk = GridWalk(explore, self.torques, rng)
        self.epsilon = cfg.epsilon
        self.learning = True  # learn and distribute while exploring
        self.obs: dict[str, Centroid] = {}
        self.target_obs: dict[str, Centroid] | None = None
        self.last_action: Contribution | None = None
        self._action_key: tuple[float, float] | None = None
        self._control: tuple[int, int] | None = None  # (layer, module id) in control of the task
        self.walked = False  # the last step's torques were the random walk's while a target was pursued
        self.last_torques = np.zeros(2)
        self.step_count = 0
        self.events: deque[str] = deque(maxlen=50)
        self.new_events: list[ModuleEvent | str] = []  # since the last act(): for the run's recorder

    # -- the loop's side ------------------------------------------------------------------------------------
    def observe(self, percept: Percept | None) -> dict[str, Centroid]:
        """The bottom layer's features: the object's centroid in each camera of the space."""
        if percept is None:
            return {}
        return {p.key: centroid(percept, p.camera, p.obj) for p in self.space.parts if p.camera in percept.views}

    def begin_trial(self, step: Step) -> None:
        self.h.begin()
        self.strategy.reset()
        self.walk.begin_trial()
        self.obs = self.observe(step.percept)
        self.last_action = None
        self._action_key = None
        self._control = None
        self.walked = False
        self.h.observe(self.space.contribution(self.obs), None, learn=False)

    def act(self, step: Step) -> np.ndarray:
        return self.act_on(self.observe(step.percept))

    def act_on(self, obs: dict[str, Centroid]) -> np.ndarray:
        """One control step from the bottom features: learn, distribute, stack; then choose the torques."""
        self.obs = obs
        s0 = self.space.contribution(obs)
        pursuing = self.strategy.target is not None
        learn = self.learning and (not pursuing or self.cfg.learn_in_task)
        self.new_events = self.h.observe(s0, self.last_action, learn=learn)
        self.step_count += 1
        for e in self.new_events:
            self.events.append(f"step {self.step_count}: {self.describe(e)}")
        torques = None
        if pursuing:
            d = self.strategy.decide(self.h)
            self._note_escalation(d)
            for text in self.strategy.notes:
                self.new_events.append(text)
                self.events.append(f"step {self.step_count}: {text}")
            self.strategy.notes.clear()
            if d.action is not None and not (self.epsilon > 0 and self.rng.random() < self.epsilon):
                torques = np.clip(d.action @ self.torques, -1.0, 1.0)
        self.walked = pursuing and torques is None  # pursuing a target without a learned action: the walk moves
        if torques is None:
            torques = self.walk.act()
        self.last_torques = np.array(torques, float)
        key = (float(self.last_torques[0]), float(self.last_torques[1]))
        if key != self._action_key:  # the same torques again: the same contribution object
            n = self.cfg.torque_grid
            self.last_action = multilinear(((key[0] + 1) / 2, (key[1] + 1) / 2), (n, n))
            self._action_key = key
        return self.last_torques

    def end_trial(self, step: Step) -> None:
        pass

    def _note_escalation(self, d) -> None:
        """An event when the layer in control (4.2.6) or its module changes."""
        top = next((e for e in reversed(d.chain) if e.activated), None)
        key = None if top is None else (top.layer, top.module)
        if key == self._control:
            return
        self._control = key
        if top is None:
            text = "strategy: no module can be activated"
        else:
            below = [f"layer {e.layer} module {e.module} g={e.q:.2f} < {e.threshold:.2f}" for e in d.chain
                     if not e.activated]
            why = ("; ".join(below) + " -> ") if below else ""
            text = f"strategy: {why}layer {top.layer} module {top.module} activated (g={top.q:.2f})"
        self.new_events.append(text)
        self.events.append(f"step {self.step_count}: {text}")

    def describe(self, e: ModuleEvent | str) -> str:
        if isinstance(e, str):
            return e
        where = self.describe_state(e.layer, e.goal)
        if e.kind == "moved":
            return f"layer {e.layer}: module {e.module} moved {self.describe_state(e.layer, e.old_goal)} -> {where}"
        return f"layer {e.layer}: module {e.module} {e.kind} at {where}"

    def describe_state(self, layer: int, key: int | None) -> str:
        if key is None:
            return "?"
        if layer > 0:
            return f"module {key} of layer {layer - 1}"
        part, i = self.space.locate(key)
        p = self.space.parts[int(part)]
        x, y = p.xy(int(i))
        return f"{p.camera} ({x:.2f}, {y:.2f})" if np.isfinite(x) else f"{p.camera} lost {'LR'[int(i) % 2]}"

    # -- the task (4.2.6) ------------------------------------------------------------------------------------
    def prepare_task(self, obs: dict[str, Centroid]) -> Contribution:
        """Assign the target situation to task modules (5.5.1) without pursuing it yet: they learn from the
        experience that follows (the experiment reads its target before the exploration). Returns the
        target's contribution vector."""
        t = self.space.contribution(obs)
        if t is None:
            raise UserError("target: the object is not seen in any camera of the bottom space")
        if self.cfg.task_modules:
            for e in self.h.assign_task(t):
                self.events.append(f"step {self.step_count}: {self.describe(e)}")
        return t

    def set_target(self, obs: dict[str, Centroid]) -> None:
        self.strategy.target = self.prepare_task(obs)
        self.strategy.reset()  # nothing is held or known unable for the new target
        self.target_obs = dict(obs)
        self.events.append(f"step {self.step_count}: target set at "
                           + ", ".join(f"{k} ({c.x:.2f}, {c.y:.2f})" for k, c in obs.items() if c.seen))

    def nearest_state(self, obs: dict[str, Centroid]) -> int | None:
        """The representative state with the largest contribution in a situation (None: nothing seen)."""
        s = self.space.contribution(obs)
        return None if s is None else int(s.idx[np.argmax(s.w)])

    def target_states(self) -> dict[str, int | None]:
        """The target as representative states: its own nearest one, and the goal of the bottom module
        nearest it (the module the strategy of 4.2.6 starts from)."""
        if self.target_obs is None or self.strategy.target is None:
            return {"state": None, "module": None}
        bottom = self.h.layers[0]
        module = None
        if bottom.n_modules:
            module = int(bottom.goals[TaskStrategy.nearest(bottom, self.strategy.target)])
        return {"state": self.nearest_state(self.target_obs), "module": module}

    def reached_now(self, obs: dict[str, Centroid]) -> dict[str, bool]:
        now = self.nearest_state(obs)
        return {k: now is not None and v is not None and now == v for k, v in self.target_states().items()}

    def is_reached(self, percept: Percept) -> bool:
        """The task's end (for ``Simulation.is_reached``), by ``[learner] reached``: the situation's nearest
        representative state is the target's own, or the goal state of the bottom module nearest the target."""
        return self.reached_now(self.observe(percept))[self.cfg.reached]

    def handle(self, command: object) -> bool:
        if isinstance(command, SetExploration):
            self.epsilon = command.checked()
            return True
        if isinstance(command, ClearTarget):
            self.h.release_task()
            self.strategy.target = None
            self.strategy.reset()
            self.target_obs = None
            self.events.append(f"step {self.step_count}: target cleared")
            return True
        if isinstance(command, SetTarget):
            if command.from_current:
                if not any(c.seen for c in self.obs.values()):
                    raise UserError("target from the current situation: the robot does not see the "
                                    f"{self.cfg.obj} now")
                self.set_target(self.obs)
                return True
            keys = self.space.keys
            obs = {}
            for k, xy in dict(command.centroids).items():
                if k not in keys:
                    raise UserError(f"target: unknown image space {k!r}; allowed: " + ", ".join(keys))
                obs[k] = Centroid(True, *target_centroid(k, xy), 0)
            if not obs:
                raise UserError("target: give a centroid for at least one of " + ", ".join(keys))
            self.set_target(obs)
            return True
        return False

    # -- reading ----------------------------------------------------------------------------------------------
    def snapshot(self) -> snap.HierarchySnapshot:
        d = self.strategy.last if self.strategy.target is not None else None
        layers = []
        for k, layer in enumerate(self.h.layers):
            g = self.h.g[k] if k < len(self.h.g) and self.h.g[k].size == layer.n_modules else np.zeros(
                layer.n_modules)
            b = np.zeros(layer.n_modules)
            active = None
            if d is not None and k < len(d.behavior) and d.behavior[k].size == layer.n_modules:
                b = d.behavior[k].copy()
                if d.active[k] is not None:
                    active = int(layer.ids[d.active[k]])
            name = LAYER_NAMES[k] if len(self.h.layers) == 4 else ("bottom" if k == 0 else f"layer {k}")
            layers.append(snap.LayerSnapshot(k, name, layer.n_states, layer.n_actions, layer.ids.copy(),
                                             layer.goals.copy(), g.copy(), b, active, (k - 1,) if k else ()))
        bottom = self.h.layers[0]
        part, local = self.space.locate(bottom.goals) if bottom.n_modules else (np.zeros(0, int), np.zeros(0, int))
        spaces = []
        for j, p in enumerate(self.space.parts):
            sel = part == j
            c = self.obs.get(p.key)
            spaces.append(snap.ImageSpace(p.camera, p.obj, (p.nx, p.ny), bottom.ids[sel].copy(),
                                          p.xy(local[sel]).reshape(-1, 2),
                                          (c.x, c.y) if c is not None and c.seen else None))
        target = None
        if self.target_obs is not None:
            target = {k: (c.x, c.y) for k, c in self.target_obs.items() if c.seen}
        return snap.HierarchySnapshot(
            step=self.step_count, layers=tuple(layers), spaces=tuple(spaces),
            q_table_sizes=tuple(int(layer.Q.size) for layer in self.h.layers), target=target,
            strategy=d.chain if d is not None else (), events=tuple(self.events))

    def modules_per_layer(self) -> list[int]:
        return [layer.n_modules for layer in self.h.layers]

    # -- save / restore -------------------------------------------------------------------------------------
    def save(self) -> dict[str, Any]:
        def obs_state(o: dict[str, Centroid] | None):
            return None if o is None else {k: (c.seen, c.x, c.y, c.lost) for k, c in o.items()}

        la = self.last_action
        return {"hierarchy": self.h.save(), "walk": self.walk.save(), "rng": self.rng.bit_generator.state,
                "epsilon": self.epsilon, "learning": self.learning, "obs": obs_state(self.obs),
                "target_obs": obs_state(self.target_obs), "step_count": self.step_count,
                "last_action": None if la is None else (la.idx.copy(), la.w.copy()),
                "last_torques": self.last_torques.copy(), "events": list(self.events),
                "strategy": {**self.strategy.save_progress(), "control": self._control}}

    def restore(self, state: dict[str, Any]) -> None:
        def obs_of(o):
            return None if o is None else {k: Centroid(bool(v[0]), float(v[1]), float(v[2]), int(v[3]))
                                           for k, v in o.items()}

        self.h.restore(state["hierarchy"])
        self.walk.restore(state["walk"])
        self.rng.bit_generator.state = state["rng"]
        self.epsilon, self.learning = float(state["epsilon"]), bool(state["learning"])
        self.obs = obs_of(state["obs"]) or {}
        self.target_obs = obs_of(state["target_obs"])
        self.strategy.target = None if self.target_obs is None else self.space.contribution(self.target_obs)
        self.step_count = int(state["step_count"])
        la = state["last_action"]
        self.last_action = None if la is None else Contribution(np.array(la[0]), np.array(la[1]))
        self._action_key = None
        self.last_torques = np.array(state["last_torques"], float)
        self.events = deque(state["events"], maxlen=50)
        st = state.get("strategy")  # the task strategy's progress (a target pursued when it was saved)
        if st is not None:
            self.strategy.restore_progress(st)
            self._control = None if st["control"] is None else tuple(st["control"])
