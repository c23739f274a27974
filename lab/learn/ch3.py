"""The chapter-3 learner: Q-learning on a state space it builds by segmenting its own sensor space (3.4-3.11).

The loop calls ``begin_trial / act / end_trial`` (:mod:`lab.agent`); the learner never holds the
environment. Each control step it reads the five features of 3.12.1 from the percept, classifies them into
a composite state (3.7) and continues or ends its current action (3.10): an action is one action primitive
repeated until the state changes (or a cap), or the goal-directed action that executes, step by step, the
primitive whose local model predicts the gradient nearest the desired one (eq. 3.2). When an action ends,
Q is updated by eq. 3.1. While a primitive runs, its gradient is sampled into data (m, s, s_dot); at the end
of a trial these are registered with the reward that followed them (3.5, 3.8), the regions whose data
changed are refitted and split if inconsistent (3.6, 3.9), the composite states are rebuilt and Q is carried
over by the transfer matrix of 3.11 (eqs. 3.3-3.4), never reset.

:class:`GridLearner` is the baseline: the same primitives, actions and exploration on a uniform grid.
"""

from __future__ import annotations

import copy
from dataclasses import dataclass
from typing import Any

import numpy as np

from lab.agent import SetExploration
from lab.config import param
from lab.learn.qlearning import (
    UniformGrid,
    learning_rate,
    q_update,
    select_action,
    transfer_counts,
    transfer_matrix,
    transfer_q,
)
from lab.learn.segmentation import (
    SPLIT_RULES,
    Classifier,
    SegmentationParams,
    SensorSpace,
    Split,
    registration_target,
)
from lab.learn.snapshots import Ch3Snapshot, Projection, Segment, SplitEvent
from lab.sense.features import CH3_NAMES, GoalPCA, ch3_vector
from lab.sim import Step
from lab.world.actions import PRIMITIVE_SHORT

GOAL_ACTION = "G"
COMPOSITES = ("occupied", "product")
MAX_PRODUCT_STATES = 100_000  # the Q table of the direct product (3.7) stays below this many states


@dataclass(frozen=True)
class LearnerConfig:
    """[learner]: the constants of the chapter-3 learner (3.5-3.12)."""

    optimal_rate: float = param(0.9, "Rate of optimal action: probability of the greedy action (3.12.2).",
                                lo=0.0, hi=1.0)
    alpha: float = param(0.1, "Learning rate of eq. 3.1 (the thesis gives no value; with a schedule: its start).",
                         lo=0.0, hi=1.0)
    alpha_schedule: str = param("constant", "Our choice, the thesis has none: constant alpha; visits: "
                                "max(alpha_min, alpha / (1 + n / alpha_n0)) with n the earlier updates of "
                                "(state, action), carried over re-segmentations like Q; trials: the same with n "
                                "= trials so far and alpha_n0 in trials.",
                                choices=("constant", "visits", "trials"))
    alpha_min: float = param(0.02, "Floor of the decaying learning rate (schedules visits, trials).", lo=0.0,
                             hi=1.0)
    alpha_n0: float = param(100.0, "Updates of a (state, action) (visits) or trials (trials) at which the "
                            "learning rate has halved.", lo=1e-6, hi=1e9)
    gamma: float = param(0.995, "Discount factor of eq. 3.1, per action or per control step (see discount).",
                         lo=0.0, hi=1.0)
    discount: str = param("step", "action: eq. 3.1 as written, r = the reward at the action's end and one "
                          "discount per action; step: the task's per-step rewards summed over the action and "
                          "discounted per step (semi-Markov Q-learning).", choices=("action", "step"))
    q_init: float = param(-10.0, "Initial Q of every state and action (with the defaults about the value of a "
                          "start from which the goal is reached in 5 s).",
                          lo=-1e6, hi=1e6)
    weights: tuple[float, float, float, float, float] = param(
        (4.0, 2.0, 0.2, 0.2, 0.2), "Weights of the weighted Euclidean norm per feature (ball size, ball x, "
        "goal PC1-3): |s| = sqrt(sum (w_k s_k)^2) (3.5).", lo=0.0, hi=1e6)
    eps: float = param(1.0, "Similarity threshold epsilon of the registration rule (3.5), weighted norm.",
                       lo=1e-6, hi=1e6)
    beta: float = param(0.8, "Weight beta of the stored gradient in an update (3.5).", lo=0.0, hi=1.0)
    fit_threshold: float = param(3.0, "Fitting threshold: unbiased residual variance of s_dot (weighted norm, "
                                 "per second squared) above which a region is split by its local model (3.6).",
                                 lo=0.0, hi=1e9)
    reward_threshold: float = param(0.05, "Unbiased residual variance of the reward above which a region is "
                                    "split by the reward distribution (3.8).", lo=0.0, hi=1e9)
    reward_split: bool = param(True, "Split regions by the reward distribution (3.8).")
    min_data: int = param(6, "Fewest data on each side of a split.", lo=1, hi=1000)
    max_segments: int = param(3, "Most segments per action primitive.", lo=1, hi=1000)
    split: str = param("cluster", "Where an inconsistent region is cut in two (3.6 step 3; the reward splits of "
                       "3.8 too). cluster: the thesis's rule, two clusters of the region's sensor values "
                       "(2-means) under the weighted Euclidean norm; residual: ours, of the 2-means partition "
                       "and every cut along one feature, the one whose two local fits leave the smallest "
                       "residual (it measured worse, scenarios/README.md).", choices=SPLIT_RULES)
    composite: str = param("occupied", "The composite state space (3.7). product: the thesis's direct product of "
                           "the primitives' segmentations, every combination a state (one no datum lies in "
                           "keeps its Q, or takes that of the state it was split from); occupied: ours, only the "
                           "combinations stored data occupy, and a sensor vector in any other takes its nearest "
                           "representative's state.", choices=COMPOSITES)
    ridge: float = param(0.1, "Shrinkage of the local models' slopes (lambda / n on standardised inputs; 0: plain "
                         "least squares).", lo=0.0, hi=1e6)
    count_power: float = param(0.5, "A datum weighs count ** count_power in the regressions (0: all equal).",
                               lo=0.0, hi=1.0)
    keep_transitions: bool = param(False, "Keep gradient samples during which the ball or the goal appeared or was "
                                   "lost (their features jump to or from the lost constants).")
    sample_steps: int = param(5, "Control steps of one primitive over which a gradient s_dot is sampled.",
                              lo=1, hi=1000)
    reward_horizon_s: float = param(1.5, "A datum sampled this long (s) or less before the goal carries the "
                                    "goal reward (the sequence before the reward, 3.8).", lo=0.0, hi=1e6)
    action_cap: int = param(10, "Most control steps of one action before it ends anyway (3.10).", lo=1,
                            hi=100000)
    goal_action: bool = param(True, "Offer the goal-directed action of 3.10 (eq. 3.2).")
    goal_q_init: float = param(0.0, "Q of the goal-directed action in every state when it becomes available (at "
                               "the first goal state).", lo=-1e6, hi=1e6)
    goal_state: str = param("last_seen", "The goal state's sensor values: the mean over the reward horizon before "
                            "the goal of the views showing ball and goal (approach), or the last such view.",
                            choices=("approach", "last_seen"))
    goal_time_s: float = param(0.2, "Desired gradient s_dot_d = (s_d - s) / goal_time_s (eq. 3.2).",
                               lo=1e-3, hi=1e6)
    goal_weights: tuple[float, ...] = param((2.0, 2.0, 0.1, 0.1, 0.1), "Weights of the norm in eq. 3.2 per "
                                            "feature; empty: those of the weighted Euclidean norm.", lo=0.0, hi=1e6)
    projection_bins: int = param(40, "Cells per axis of the Fig. 3.7 projection.", lo=2, hi=400)
    projection_ball_size: tuple[float, float] = param((0.03, 0.45), "Ball-size range of the projection.")
    projection_goal_pc1: tuple[float, float] = param((-1.5, 12.0), "Goal-PC1 (size) range of the projection.")

    def check(self) -> str:
        n = len(PRIMITIVE_SHORT)
        if self.composite == "product" and self.max_segments ** n > MAX_PRODUCT_STATES:
            most = int(MAX_PRODUCT_STATES ** (1 / n) + 1e-9)
            return (f"composite = 'product' with max_segments = {self.max_segments}: the direct product of {n} "
                    f"primitives' segments could reach {self.max_segments}^{n} states; max_segments must be "
                    f"<= {most} with it")
        return ""


@dataclass(frozen=True)
class BaselineConfig:
    """[baseline]: the uniform-grid Q-learning a user would choose instead (same features, primitives and
    exploration as the learner)."""

    enabled: bool = param(True, "Run the baseline beside the learner, on the same trials.")
    bins: int = param(3, "Equal cells per feature inside its range (plus one below and one above).", lo=1,
                      hi=50)
    low: tuple[float, float, float, float, float] = param((0.05, -1.0, -1.5, -2.5, -2.5),
                                                          "Lower end of each feature's range.")
    high: tuple[float, float, float, float, float] = param((0.45, 1.0, 10.0, 2.5, 2.5),
                                                           "Upper end of each feature's range.")

    def check(self) -> str:
        if any(lo >= hi for lo, hi in zip(self.low, self.high, strict=True)):
            return "low must be below high for every feature"
        return ""


def goal_directed_primitive(s: np.ndarray, s_d: np.ndarray, A: np.ndarray, b: np.ndarray, w: np.ndarray,
                            time_s: float = 1.0, allowed: np.ndarray | None = None) -> int:
    """Eq. 3.2: m_d = argmin_m |s_dot_d - s_dot_m|^2 with s_dot_d = (s_d - s) / time_s and s_dot_m = A_m s + b_m
    the gradient predicted by primitive m's local model at s (A: (P, d, d), b: (P, d), weighted norm)."""
    desired = (np.asarray(s_d, float) - s) / time_s
    predicted = np.einsum("pij,j->pi", A, s) + b
    diff = (desired - predicted) * w
    cost = np.einsum("pi,pi->p", diff, diff)
    if allowed is not None:
        cost = np.where(allowed, cost, np.inf)
    return int(np.argmin(cost))


@dataclass(frozen=True)
class Ch3LearnerSnapshot(Ch3Snapshot):
    """Ch3Snapshot with the learner's extras (readers that know only Ch3Snapshot ignore them)."""

    sensor: np.ndarray | None = None  # the current feature vector (CH3_NAMES)
    goal_data: np.ndarray | None = None  # (k, 5) stored sensor values of the goal state (s_d of eq. 3.2)
    success_rate: float | None = None  # over the last 20 trials


class _PrimitiveActions:
    """What the learner and the baseline share: actions of 3.10 (a primitive repeated until the state
    changes, capped), epsilon-greedy selection with the rate of optimal action, and eq. 3.1 when an action
    ends. Subclasses provide the state space."""

    name = "primitive-actions"

    def __init__(self, cfg: LearnerConfig, pca: GoalPCA, primitives: np.ndarray, rng: np.random.Generator,
                 control_period: float):
        self.cfg, self.pca, self.rng = cfg, pca, rng
        self.torques = np.asarray(primitives, float)
        self.n_primitives = len(self.torques)
        self.dt = control_period
        self.epsilon = 1.0 - cfg.optimal_rate
        self.step_count = 0
        self.trial = 0
        self.results: list[bool] = []
        self._reset_action()

    # -- hooks ---------------------------------------------------------------------------------------
    def classify(self, s: np.ndarray) -> int:
        raise NotImplementedError

    def allowed(self) -> np.ndarray:
        return np.ones(self.n_primitives, bool)

    def primitive_of(self, action: int, s: np.ndarray, x: int) -> int:
        return action

    def observe(self, s: np.ndarray, t: int) -> None:
        """Called every step with the new sensor vector, before the next primitive is chosen."""

    def executed(self, s: np.ndarray, prim: int, t: int) -> None:
        """Called every step with the primitive about to run from s."""

    # -- the loop's calls ----------------------------------------------------------------------------
    def features(self, step: Step) -> np.ndarray:
        return ch3_vector(step.percept, self.pca)

    def _reset_action(self) -> None:
        self.action: int | None = None
        self.x0 = 0
        self.k = 0
        self.ret = 0.0  # the running action's reward (discounted sum of its steps' rewards in "step" mode)
        self.disc = 1.0  # the discount of the value after it
        self.prim: int | None = None
        self.t = 0
        self.s: np.ndarray | None = None
        self.x: int | None = None

    def begin_trial(self, step: Step) -> None:
        self._reset_action()

    def _accumulate(self, r: float) -> None:
        """One step of the running action with reward r: eq. 3.1 takes the action's reward and discounts the
        next state's value once per action ("action"), or sums the steps' rewards discounted per step, the
        semi-Markov form of eq. 3.1 ("step")."""
        g = self.cfg.gamma
        if self.cfg.discount == "step":
            self.ret += self.disc * r
            self.disc *= g
        else:
            self.ret, self.disc = r, g

    def act(self, step: Step) -> np.ndarray:
        s = self.features(step)
        self.s = s
        if self.t > 0:
            self.observe(s, self.t)
            if self.action is not None:
                self._accumulate(step.outcome.reward)
        x = self.classify(s)
        self.x = x
        if self.action is not None and (x != self.x0 or self.k >= self.cfg.action_cap):
            q_update(self.Q, self.x0, self.action, self.ret, x, self.alpha_now(), self.disc, allowed=self.allowed())
            self.action = None
        if self.action is None:
            self.action, _ = select_action(self.Q[x], self.epsilon, self.rng, self.allowed())
            self.x0, self.k, self.ret, self.disc = x, 0, 0.0, 1.0
        prim = self.primitive_of(self.action, s, x)
        self.executed(s, prim, self.t)
        self.prim = prim
        self.k += 1
        self.t += 1
        self.step_count += 1
        return self.torques[prim]

    def end_trial(self, step: Step) -> None:
        s = self.features(step)
        goal = step.outcome.result == "goal"
        if self.action is not None:
            x = self.classify(s)
            self._accumulate(step.outcome.reward)
            q_update(self.Q, self.x0, self.action, self.ret, x, self.alpha_now(), self.disc, terminal=goal,
                     allowed=self.allowed())
        self.results.append(goal)
        self.finish_trial(s, goal, step)
        self.trial += 1
        self._reset_action()

    def finish_trial(self, s: np.ndarray, goal: bool, step: Step) -> None:
        """Learning at the end of a trial (the learner re-segments here)."""

    def alpha_now(self) -> float:
        """The learning rate of this update of (x0, action) by eq. 3.1 (alpha_schedule); counts the update."""
        cfg = self.cfg
        n = self.N[self.x0, self.action]
        self.N[self.x0, self.action] = n + 1.0
        if cfg.alpha_schedule == "constant":
            return cfg.alpha
        n_sched = n if cfg.alpha_schedule == "visits" else self.trial
        return float(learning_rate(cfg.alpha, n_sched, cfg.alpha_n0, cfg.alpha_min))

    def handle(self, command: object) -> bool:
        if isinstance(command, SetExploration):
            self.epsilon = command.checked()
            return True
        return False

    def success_rate(self, last: int = 20) -> float | None:
        r = self.results[-last:]
        return float(np.mean(r)) if r else None

    _BASE_STATE = ("Q", "N", "epsilon", "step_count", "trial", "results", "action", "x0", "k", "ret", "disc", "prim",
                   "t", "s", "x")
    _STATE: tuple[str, ...] = ()

    def save(self) -> dict[str, Any]:
        """Everything learned and the position in the current trial (deep copies) and the generator."""
        st = {k: copy.deepcopy(getattr(self, k)) for k in self._BASE_STATE + self._STATE}
        st["rng"] = copy.deepcopy(self.rng.bit_generator.state)
        return st

    def restore(self, state: dict[str, Any]) -> None:
        for k in self._BASE_STATE + self._STATE:
            setattr(self, k, copy.deepcopy(state[k]))
        self.rng.bit_generator.state = copy.deepcopy(state["rng"])


class GridLearner(_PrimitiveActions):
    """Baseline: Q-learning (eq. 3.1) on a uniform grid over the five features, with the learner's
    primitives, actions (a primitive until the grid cell changes, capped) and exploration."""

    name = "uniform-grid"

    def __init__(self, cfg: LearnerConfig, grid_cfg: BaselineConfig, pca: GoalPCA, primitives: np.ndarray,
                 rng: np.random.Generator, control_period: float):
        self.grid = UniformGrid(np.array(grid_cfg.low), np.array(grid_cfg.high), grid_cfg.bins)
        self.Q = np.full((self.grid.n_states, len(primitives)), cfg.q_init)
        self.N = np.zeros_like(self.Q)  # updates of each (state, action) by eq. 3.1
        self.visited = np.zeros(self.grid.n_states, bool)
        super().__init__(cfg, pca, primitives, rng, control_period)

    def classify(self, s: np.ndarray) -> int:
        x = self.grid.classify(s)
        self.visited[x] = True
        return x

    @property
    def n_states(self) -> int:
        """States visited so far (the grid has grid.n_states)."""
        return int(self.visited.sum())

    _STATE = ("visited",)

    def snapshot(self) -> dict:
        return {"step": self.step_count, "trial": self.trial, "n_states": self.grid.n_states,
                "visited_states": self.n_states, "current_state": self.x, "current_action": self.action,
                "epsilon": self.epsilon, "q": self.Q.copy()}

class SegmentingLearner(_PrimitiveActions):
    """The learner of chapter 3: incremental sensor-space segmentation (3.5-3.9), composite states (3.7),
    actions incl. the goal-directed one (3.10), Q-learning (3.2) with knowledge re-use (3.11)."""

    name = "ch3"

    def __init__(self, cfg: LearnerConfig, pca: GoalPCA, primitives: np.ndarray, rng: np.random.Generator,
                 control_period: float, goal_reward: float = 1.0, step_reward: float = -0.1,
                 frontal_goal: np.ndarray | None = None):
        self.w = np.array(cfg.weights, float)
        self.goal_w = np.array(cfg.goal_weights, float) if cfg.goal_weights else self.w
        self.params = SegmentationParams(self.w, cfg.eps, cfg.beta, cfg.fit_threshold, cfg.reward_threshold,
                                         cfg.min_data, cfg.max_segments, cfg.count_power, cfg.reward_split,
                                         cfg.ridge, cfg.split)
        n_prim = len(primitives)
        self.space = SensorSpace(n_prim, len(CH3_NAMES), self.params)
        self.n_actions = n_prim + (1 if cfg.goal_action else 0)
        self.goal_reward, self.step_reward = goal_reward, step_reward
        # (PC1, PC2, PC3) of a centred, frontal goal at several distances, sorted by PC1 (Fig. 3.7)
        self.frontal_goal = None if frontal_goal is None else np.asarray(frontal_goal, float)
        self.goal_s = np.zeros((0, len(CH3_NAMES)))
        self.goal_count = np.zeros(0, int)
        self.splits: list[SplitEvent] = []
        self.n_splits: dict[str, int] = {"model": 0, "reward": 0}
        self.samples: list[tuple[int, np.ndarray, np.ndarray, int]] = []
        self._win: tuple[int, np.ndarray, int, tuple[bool, bool]] | None = None
        self._seen = (False, False)
        self._last_seen: np.ndarray | None = None  # the last sensor vector with both ball and goal seen
        self._both_seen: list[tuple[int, np.ndarray]] = []  # (step in trial, s) with both objects seen
        self.Q = np.full((1, self.n_actions), cfg.q_init)
        self.N = np.zeros_like(self.Q)  # updates of each (state, action) by eq. 3.1, carried over like Q
        super().__init__(cfg, pca, primitives, rng, control_period)
        self._rebuild()

    # -- state space ---------------------------------------------------------------------------------
    def _rebuild(self) -> None:
        sp = self.space
        old = getattr(self, "classifier", None)
        self.classifier = Classifier(sp.s, sp.m, sp.label, self.n_primitives, self.w,
                                     product=self.cfg.composite == "product")
        self.A, self.b, self.offset = sp.model_arrays()
        same = (old is not None and np.array_equal(old.states, self.classifier.states)
                and np.array_equal(old.reps, self.classifier.reps)
                and np.array_equal(old.padded_label, self.classifier.padded_label))
        if not same:  # the state space changed: the projection's grid of states is recomputed when asked
            self._projection_states: np.ndarray | None = None

    def classify(self, s: np.ndarray) -> int:
        return self.classifier.classify(s)

    @property
    def n_states(self) -> int:
        return self.classifier.n_states

    def allowed(self) -> np.ndarray:
        a = np.ones(self.n_actions, bool)
        if self.cfg.goal_action:
            a[-1] = len(self.goal_s) > 0 and len(self.classifier.reps) > 0
        return a

    def goal_sensor(self) -> np.ndarray:
        """s_d of eq. 3.2: the count-weighted mean of the stored goal-state sensor values."""
        c = self.goal_count.astype(float)
        return (c[:, None] * self.goal_s).sum(0) / c.sum()

    def primitive_of(self, action: int, s: np.ndarray, x: int) -> int:
        if action < self.n_primitives:
            return action
        combo = self.classifier.states[x]
        has = self.offset[1:] > self.offset[:-1]  # primitives with a local model
        rows = np.minimum(self.offset[:-1] + combo, len(self.A) - 1)
        return goal_directed_primitive(s, self.goal_sensor(), self.A[rows], self.b[rows], self.goal_w,
                                       self.cfg.goal_time_s, has)

    # -- data (3.5) ----------------------------------------------------------------------------------
    def features(self, step: Step) -> np.ndarray:
        view = step.percept.views["perspective"]
        self._seen = (view.blobs["ball"].seen, view.blobs["goal"].seen)
        s = super().features(step)
        if all(self._seen):
            self._last_seen = s
            self._both_seen.append((self.t, s))
        return s

    def observe(self, s: np.ndarray, t: int) -> None:
        """One more step of the running primitive: complete a gradient sample every sample_steps. A window in
        which the ball or the goal appeared or was lost has no gradient (the features jump to or from the
        lost constants) and is dropped."""
        if self._win is None:
            return
        m, s0, t0, seen0 = self._win
        if seen0 != self._seen and not self.cfg.keep_transitions:
            self._win = None
        elif t - t0 >= self.cfg.sample_steps:
            self.samples.append((m, s0, (s - s0) / ((t - t0) * self.dt), t0))
            self._win = None

    def executed(self, s: np.ndarray, prim: int, t: int) -> None:
        if self._win is None or self._win[0] != prim:
            self._win = (prim, s, t, self._seen)

    def begin_trial(self, step: Step) -> None:
        self.samples = []
        self._win = None
        self._last_seen = None
        self._both_seen = []
        super().begin_trial(step)

    def finish_trial(self, s: np.ndarray, goal: bool, step: Step) -> None:
        """Register the trial's data with their rewards, re-segment, rebuild the states, transfer Q."""
        t_end = self.t
        horizon = self.cfg.reward_horizon_s / self.dt
        if goal and self._last_seen is not None:
            # the goal state's sensor values (s_d of eq. 3.2): at the goal itself the ball is often hidden by a
            # post or the robot (lost codes), so we take the sensor values of the sequence before the reward
            # (3.8): the mean over the reward horizon of the views showing both the ball and the goal, or
            # ("last_seen") the last such view
            recent = [v for k, v in self._both_seen if k >= t_end - horizon]
            s = np.mean(recent, axis=0) if recent and self.cfg.goal_state == "approach" else self._last_seen
            j = registration_target(self.goal_s, np.zeros(len(self.goal_s), int), s, 0, self.cfg.eps, self.w)
            if j >= 0:
                self.goal_count[j] += 1
            else:
                if len(self.goal_s) == 0 and self.cfg.goal_action:
                    # the goal-directed action becomes available with the first goal state: it starts at
                    # goal_q_init in every state (optimistic, so that it is tried everywhere)
                    self.Q[:, -1] = self.cfg.goal_q_init
                self.goal_s = np.vstack([self.goal_s, s[None]])
                self.goal_count = np.append(self.goal_count, 1)
        for m, s0, sdot, t0 in self.samples:
            r = self.goal_reward if goal and t_end - t0 <= horizon else self.step_reward
            self.space.register(m, s0, sdot, r)
        self.samples = []
        splits = self.space.resegment()
        old = self.classifier
        self._rebuild()
        new = self.classifier
        n_old, n_new = old.n_states, new.n_states
        old_states = old.classify_many(new.reps) if len(old.reps) else np.zeros(len(new.reps), int)
        self.Q, self.N, T = self._transfer(old_states, new.state_of_rep, n_old, n_new, old, splits)
        for sp in splits:
            self.n_splits[sp.criterion] += 1
            self.splits.append(SplitEvent(self.step_count, self.trial, sp.primitive, sp.segment, sp.criterion,
                                          sp.residual_variance, n_old, n_new, T))
        self.splits = self.splits[-50:]

    def _transfer(self, old_states: np.ndarray, new_states: np.ndarray, n_old: int, n_new: int,
                  old: Classifier, splits: list[Split]) -> tuple[np.ndarray, np.ndarray, np.ndarray | None]:
        """Q and the update counts of the new state space by eqs. 3.3-3.4 (3.11), and T when it is small.

        T is built over the states the representatives reach only (the direct product of 3.7 can have far
        more states than data; the other rows and columns of T are zero). A new state no representative
        reaches -- only the product has them; eq. 3.4 divides by zero there -- takes the values of the old
        state it comes from (:meth:`_parent_states`): its own when nothing was split, so what the robot
        learned in a state no datum lies in is kept, and the values of the state it was split from after a
        split (our choice)."""
        old_used, old_i = np.unique(old_states, return_inverse=True)
        new_used, new_i = np.unique(new_states, return_inverse=True)
        T_used = transfer_matrix(old_i.reshape(-1), new_i.reshape(-1), len(old_used), len(new_used))
        Q = np.empty((n_new, self.n_actions))
        N = np.zeros((n_new, self.n_actions))
        Q[new_used] = transfer_q(self.Q[old_used], T_used)
        N[new_used] = transfer_counts(self.N[old_used], T_used)
        rest = np.setdiff1d(np.arange(n_new), new_used)
        if rest.size:
            parents = self._parent_states(old, self.classifier, splits, rest)
            Q[rest], N[rest] = self.Q[parents], self.N[parents]
        T = None
        if n_old * n_new <= 10000:
            T = np.zeros((n_old, n_new))
            T[np.ix_(old_used, new_used)] = T_used
        return Q, N, T

    @staticmethod
    def _parent_states(old: Classifier, new: Classifier, splits: list[Split], states: np.ndarray) -> np.ndarray:
        """The old product state each new product state comes from: its combination of segments with every
        segment made by this re-segmentation's splits replaced by the one it was split from (a primitive that
        had no data before: the dummy -1)."""
        combos = new.states[states].copy()
        had = old.padded_label.max(axis=1) >= 0
        for p in range(new.n_primitives):
            origin = np.arange(int(new.n_segments[p]))
            for sp in splits:  # in the order they were made: a half split again resolves to its origin
                if sp.primitive == p:
                    origin[sp.new_segment] = origin[sp.segment]
            col = combos[:, p]
            combos[:, p] = np.where(col < 0, -1, origin[np.maximum(col, 0)]) if had[p] else -1
        return old._product_index(combos)

    @property
    def n_occupied(self) -> int:
        """States that hold stored data (= n_states unless composite = "product")."""
        return self.classifier.n_occupied

    # -- the frozen picture --------------------------------------------------------------------------
    def projection(self) -> Projection | None:
        """Fig. 3.7: the states on ball size x goal size with the ball centred and the goal centred and frontal
        (the fixed features), each cell with its state's greedy action. The grid of states is recomputed only
        when the state space changed; the greedy actions are read from the current Q."""
        if self.frontal_goal is None:
            return None
        cfg = self.cfg
        xs = np.linspace(*cfg.projection_ball_size, cfg.projection_bins)
        ys = np.linspace(*cfg.projection_goal_pc1, cfg.projection_bins)
        fg = self.frontal_goal
        pc2 = np.interp(ys, fg[:, 0], fg[:, 1])
        pc3 = np.interp(ys, fg[:, 0], fg[:, 2])
        if self._projection_states is None:
            X, Yi = np.meshgrid(xs, np.arange(len(ys)))
            S = np.stack([X.ravel(), np.zeros(X.size), ys[Yi.ravel()], pc2[Yi.ravel()], pc3[Yi.ravel()]], axis=1)
            self._projection_states = self.classifier.classify_many(S).reshape(X.shape)
        states = self._projection_states
        q = np.where(self.allowed(), self.Q, -np.inf)
        actions = np.argmax(q, axis=1)[states]
        return Projection("ball size", "goal PC1", xs, ys, states.copy(), actions,
                          {"ball x": 0.0, "goal PC2": float(np.median(pc2)), "goal PC3": float(np.median(pc3))})

    def snapshot(self) -> Ch3LearnerSnapshot:
        sp = self.space
        segs = []
        for m, seglist in enumerate(sp.segments):
            for g, seg in enumerate(seglist):
                idx = sp.members(m, g)
                segs.append(Segment(m, g, sp.s[idx].copy(), seg["A"].copy(), seg["b"].copy(),
                                    float(seg["variance"]), bool(seg["by_reward"])))
        names = tuple(PRIMITIVE_SHORT) + ((GOAL_ACTION,) if self.cfg.goal_action else ())
        return Ch3LearnerSnapshot(
            step=self.step_count, trial=self.trial, feature_names=tuple(CH3_NAMES), action_names=names,
            segments=tuple(segs), n_data=tuple(int(n) for n in sp.n_data), states=self.classifier.states.copy(),
            q=self.Q.copy(), current_state=self.x, current_action=self.action, epsilon=self.epsilon,
            splits=tuple(self.splits[-20:]), projection=self.projection(),
            sensor=None if self.s is None else self.s.copy(), goal_data=self.goal_s.copy(),
            success_rate=self.success_rate())

    # -- persistence ---------------------------------------------------------------------------------
    _STATE = ("goal_s", "goal_count", "splits", "n_splits", "samples", "_win", "_seen", "_last_seen",
              "_both_seen")

    def save(self) -> dict[str, Any]:
        st = super().save()
        st["space"] = self.space.state()
        return st

    def restore(self, state: dict[str, Any]) -> None:
        self.space.load(state["space"])
        super().restore(state)
        self._rebuild()
