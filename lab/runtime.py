"""The one loop that owns the lab's mutable state: a scenario's Simulation and Agent, stepped on one thread.

Modes (dm_control's viewer runtime style): paused, single step, real time (one 30 ms control step per
30 ms of wall clock, times a speed factor) and fast (as fast as it can). Wall-clock time decides only how
many fixed steps run per tick, never their size, so a session is as deterministic as a headless run.

Everybody else -- the dashboard, the recorder, tests -- talks to the loop through :meth:`Runtime.submit`,
which puts a command object on a queue and returns a :class:`~concurrent.futures.Future`; the loop applies
commands between steps (world commands through ``sim.request``, agent commands through ``agent.handle``)
and sets the future's result, or its exception (a :class:`~lab.errors.UserError` for a bad value: nothing
is changed then). Readers get the latest :class:`Frame`, a frozen picture the loop publishes.
"""

from __future__ import annotations

import math
import queue
import threading
import time
import traceback
from collections import deque
from collections.abc import Callable, Sequence
from concurrent.futures import Future
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from lab import agent as agent_commands
from lab.agent import Agent
from lab.config import Scenario, load_scenario
from lab.errors import UserError
from lab.sense.senses import SetCameraNoise
from lab.sim import Simulation, Step, seeded
from lab.world import commands as world_commands

MODES = ("paused", "realtime", "fast")
SPEED_RANGE = (0.05, 20.0)
SEED_MAX = 2**32 - 1  # numpy's seeds and viser's number inputs both hold it
HISTORY = 2000  # finished trials kept per session for the dashboard's plots (older ones are summarised)

# -- commands ---------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class Play:
    """Run: in real time (times ``speed``) or as fast as possible."""

    mode: str | None = None  # "realtime" or "fast"; None keeps the current choice


@dataclass(frozen=True)
class Pause:
    """Stop stepping (commands are still applied)."""


@dataclass(frozen=True)
class StepOnce:
    """Pause, then run exactly ``n`` control steps."""

    n: int = 1


@dataclass(frozen=True)
class SetSpeed:
    """Real-time factor (1 = one 30 ms control step per 30 ms of wall clock), or None for fast mode.
    While running, the new speed applies at once; while paused, at the next Play."""

    speed: float | None


@dataclass(frozen=True)
class NewTrial:
    """End the current trial now (the agent learns from it as from any trial end) and start a new one."""


@dataclass(frozen=True)
class LoadScenario:
    """Build a new Simulation and Agent from a scenario (name or path) and a seed (None: the file's)."""

    name: str
    seed: int | None = None


@dataclass(frozen=True)
class LoadLearner:
    """Open a saved learner file (server-side path, never a browser's): build the file's scenario, restore the
    learner and its world, continue its step and trial counts. A bad file leaves the running session as is."""

    path: str


@dataclass(frozen=True)
class SaveLearner:
    """Write the running learner, its world and the session's counters to a learner file (server-side path);
    an existing file is refused unless ``replace``."""

    path: str
    replace: bool = False


@dataclass(frozen=True)
class Notify:
    """Show a message to every page (e.g. an input the dashboard could not parse)."""

    text: str
    level: str = "warning"


@dataclass(frozen=True)
class StartRecording:
    """Record the session from now on into a rerun file."""

    path: str


@dataclass(frozen=True)
class StopRecording:
    """Close the recording (flushed and readable)."""


WORLD_COMMANDS = (world_commands.MoveBall, world_commands.MoveRobot, world_commands.SetBallDiameter,
                  world_commands.SetFriction, world_commands.SetMotorNoise, SetCameraNoise)
AGENT_COMMANDS = (agent_commands.SetExploration, agent_commands.SetTarget, agent_commands.ClearTarget)


# -- what the loop publishes --------------------------------------------------------------------------------


@dataclass(frozen=True)
class Notice:
    """A message for the user (an applied change, a refused value, an error)."""

    serial: int
    text: str
    level: str = "info"  # "info", "warning" or "error"


@dataclass(frozen=True)
class TrialHistory:
    """One entry per finished trial, the last :data:`HISTORY` of them (arrays are copies); ``total`` trials
    finished in all, ``successes`` of them reached the goal."""

    trial: np.ndarray  # (n,) trial index
    success: np.ndarray  # (n,) 1 if the trial reached its goal ("goal" or "reached")
    steps: np.ndarray  # (n,) control steps
    reward: np.ndarray  # (n,) summed reward
    n_states: np.ndarray  # (n,) states of the learner at the trial's end (NaN if it has none)
    success_rate: np.ndarray  # (n,) moving average of success over the last `window` trials
    window: int
    total: int = 0
    successes: int = 0


@dataclass(frozen=True)
class LogEntry:
    step: int
    trial: int
    text: str
    level: str = "INFO"


@dataclass(frozen=True)
class Recording:
    path: str
    size_bytes: int
    active: bool


@dataclass(frozen=True)
class Frame:
    """A frozen picture of the running lab for the dashboard (published at most every publish period)."""

    serial: int
    scenario: Scenario
    seed: int
    agent_name: str
    mode: str
    speed: float
    step: int  # control steps since the scenario was loaded
    trial: int
    trial_step: int
    reward_sum: float  # in the current trial
    last: Step
    learner: Any  # agent.snapshot()
    trail: np.ndarray  # (n, 2) recent robot positions, oldest first
    rewards: np.ndarray  # (n,) recent per-step rewards
    history: TrialHistory
    steps_per_s: float
    log: tuple[LogEntry, ...]
    notice: Notice | None
    recording: Recording | None
    session: int  # increases when a scenario is (re)loaded


# -- the session: one scenario's sim + agent -----------------------------------------------------------------


@dataclass
class Session:
    """The mutable state of one loaded scenario (touched by the loop thread only)."""

    scenario: Scenario
    seed: int
    sim: Simulation
    agent: Agent
    note: str = ""
    last: Step | None = None
    step: int = 0
    trial: int = 0
    trial_step: int = 0
    reward_sum: float = 0.0
    # (trial, success, steps, reward, n_states, success rate) of the last HISTORY trials: a ring, not a log
    trials: deque[tuple[int, int, int, float, float, float]] = field(default_factory=lambda: deque(maxlen=HISTORY))
    recent: deque[int] = field(default_factory=deque)  # successes of the last `window` trials
    successes: int = 0


AgentFactory = Callable[[Scenario, Simulation, np.random.Generator], tuple[Agent, str]]


def default_agent(scenario: Scenario, sim: Simulation, rng: np.random.Generator) -> tuple[Agent, str]:
    """The scenario kind's ``make_agent``; kinds without one (e.g. pca-goal) drive a random walk instead.

    A module's optional ``reached_fn(scenario, sim)`` becomes ``sim.is_reached`` (reach tasks), and so does
    an agent's own ``is_reached(percept)`` method.
    """
    from lab.experiments import experiment
    from lab.experiments.random_walk import RandomWalk, WalkConfig

    module = experiment(scenario.scenario.kind, str(scenario.path))
    make = getattr(module, "make_agent", None)
    note = ""
    if make is None:
        agent: Agent = RandomWalk(WalkConfig(), rng)
        note = f"scenario kind {scenario.scenario.kind!r} has no live agent: the robot drives a random walk"
    else:
        agent = make(scenario, rng)
    reached = getattr(module, "reached_fn", None)
    if reached is not None:
        sim.is_reached = reached(scenario, sim)
    elif callable(getattr(agent, "is_reached", None)):
        sim.is_reached = agent.is_reached
    return agent, note


def build_session(name: str | Path, seed: int | None = None, make_agent: AgentFactory = default_agent,
                  overrides: Sequence[str] = ()) -> Session:
    """Load a scenario and build its Simulation and Agent; the agent's generator is seeded like a headless run
    of random-walk (seed + 1), so a live session with seed s drives as `lab run random-walk --seed s`."""
    scenario = load_scenario(name, overrides)
    seed = scenario.run.seed if seed is None else int(seed)
    sim = Simulation(scenario, seed)
    (rng,) = seeded(seed + 1, 1)
    agent, note = make_agent(scenario, sim, rng)
    return Session(scenario, seed, sim, agent, note)


def load_session(path: str | Path, make_agent: AgentFactory = default_agent) -> Session:
    """A Session from a learner file: the file's scenario (its saved configuration), the agent restored, the
    world restored when the file has it (else a new trial starts), the step and trial counts continued."""
    from lab.learnerfile import LearnerFileError, agent_kind, describe, read_learner, scenario_of
    from lab.simstate import restore_simulation

    f = read_learner(path)
    m = f.manifest
    scenario = scenario_of(m)
    seed = int(m["seed"])
    sim = Simulation(scenario, seed)
    (rng,) = seeded(seed + 1, 1)
    agent, note = make_agent(scenario, sim, rng)
    if agent_kind(agent) != m["agent"]["kind"]:
        raise LearnerFileError(f"learner file {f.path}: holds a {m['agent']['kind']!r} agent, but scenario "
                               f"{scenario.name!r} builds a {agent_kind(agent)!r} one")
    try:
        agent.restore(f.agent)
        exact = restore_simulation(sim, f.world) if f.world is not None else None
    except (KeyError, IndexError, TypeError, ValueError, AttributeError) as e:
        raise LearnerFileError(f"learner file {f.path}: corrupt learner state ({type(e).__name__}: "
                               f"{str(e)[:60]})") from None
    s = Session(scenario, seed, sim, agent, describe(m))
    s.step, s.trial = f.steps, f.trials
    if f.world is not None and sim.last is not None and not sim.last.outcome.done:  # else a new trial starts
        s.last = sim.last
        if exact is False:
            s.note += " (the world continues from a nearby state: its replay did not end bit-exact)"
    sess = (f.run or {}).get("session") if isinstance(f.run, dict) else None
    if sess:
        s.trial_step, s.reward_sum = int(sess["trial_step"]), float(sess["reward_sum"])
        s.trials = [tuple(t) for t in sess["trials"]]
    return s


def n_states_of(snapshot: Any) -> float:
    """How many states a learner has now (ch. 3: composite states; ch. 4: modules over all layers)."""
    from lab.learn.snapshots import Ch3Snapshot, HierarchySnapshot

    if isinstance(snapshot, Ch3Snapshot):
        return float(len(snapshot.states))
    if isinstance(snapshot, HierarchySnapshot):
        return float(sum(len(layer.module_ids) for layer in snapshot.layers))
    return math.nan


def new_items(previous: Sequence[Any], current: Sequence[Any]) -> list[Any]:
    """Items of a "most recent, oldest first" window that were not in the previous window."""
    prev, cur = list(previous), list(current)
    for k in range(min(len(prev), len(cur)), 0, -1):  # longest suffix of prev that is a prefix of cur
        if prev[-k:] == cur[:k]:
            return cur[k:]
    return cur


# -- the loop ----------------------------------------------------------------------------------------------


class Runtime:
    """Owns a Session on its own thread; readers use :attr:`frame`, writers :meth:`submit`."""

    def __init__(self, scenario: str | Path = "random-walk", seed: int | None = None, *,
                 make_agent: AgentFactory = default_agent, mode: str = "realtime", speed: float | None = None,
                 publish_hz: float = 40.0, trail: int = 400, window: int = 20,
                 recorder_factory: Callable[[str, Scenario], Any] | None = None):
        self.make_agent = make_agent
        self.session = build_session(scenario, seed, make_agent)
        self._check_mode(mode)
        self.mode = mode
        self.choice = "fast" if mode == "fast" else "realtime"  # what Play resumes
        # None: the scenario's own [scenario] live_speed (x4 for a learner, so it visibly learns at once)
        self.speed = self._check_speed(self.session.scenario.scenario.live_speed if speed is None else speed)
        self.publish_period = 1.0 / publish_hz
        self.window = window
        self._trail: deque[tuple[float, float]] = deque(maxlen=trail)
        self._rewards: deque[float] = deque(maxlen=trail)
        self._trial_history: TrialHistory | None = None  # rebuilt when a trial ends
        self._log: deque[LogEntry] = deque(maxlen=50)
        self._queue: queue.Queue[tuple[object, Future]] = queue.Queue()
        self._notice: Notice | None = None
        self._notices = 0
        self._serial = 0
        self._session_no = 0
        self._to_step = 0
        self._publish_soon = False
        self._anchor = (time.perf_counter(), 0)
        self._rate = (time.perf_counter(), 0, 0.0)  # (t, step count, steps/s)
        self._learner: Any = None
        self._prev_learner: Any = None
        self.recorder: Any = None
        self._last_recording: str | None = None
        self._recorder_factory = recorder_factory
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self.frame: Frame  # set by _start_session
        self._start_session(self.session)

    # -- public API -----------------------------------------------------------------------------------
    def start(self) -> Runtime:
        self._thread = threading.Thread(target=self._run, name="lab-loop", daemon=True)
        self._thread.start()
        return self

    def stop(self, timeout: float = 5.0) -> None:
        """Stop the loop and close a recording."""
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout)
        self._close_recording()

    def submit(self, command: object) -> Future:
        """Queue a command for the loop; the future resolves when it was applied (or was refused)."""
        fut: Future = Future()
        self._queue.put((command, fut))
        return fut

    def call(self, command: object, timeout: float = 10.0) -> Any:
        """Submit and wait (raises the command's UserError)."""
        return self.submit(command).result(timeout)

    def advance(self, n: int) -> Frame:
        """Run n control steps on the calling thread and publish (only while the loop thread is not running:
        for tests and benchmarks)."""
        if self._thread is not None and self._thread.is_alive():
            raise RuntimeError("advance() is for a runtime whose loop thread is not running")
        self._drain(timeout=None)
        for _ in range(n):
            self._step()
        self._publish()
        return self.frame

    def wait_for(self, pred: Callable[[Frame], bool], timeout: float = 10.0) -> Frame:
        """Block until a published frame satisfies pred (for tests and benchmarks)."""
        t0 = time.perf_counter()
        while True:
            f = self.frame
            if pred(f):
                return f
            if time.perf_counter() - t0 > timeout:
                raise TimeoutError("no frame satisfied the condition")
            time.sleep(0.005)

    # -- the loop -------------------------------------------------------------------------------------
    def _run(self) -> None:
        last_pub = 0.0
        while not self._stop.is_set():
            block = self.mode == "paused" and self._to_step == 0
            self._drain(timeout=0.05 if block else None)
            if self.recorder is not None:
                self.recorder.tick()  # flushed on a timer, also while paused
            changed = False
            now = time.perf_counter()
            stepped = 0
            try:
                if self._to_step > 0:
                    self._step()
                    self._to_step -= 1
                    stepped = 1
                elif self.mode == "fast":
                    while (time.perf_counter() - now < self.publish_period and self._queue.empty()
                           and not (stepped and self._publish_soon)):
                        self._step()
                        stepped += 1
                elif self.mode == "realtime":
                    t_anchor, s_anchor = self._anchor
                    period = self.session.scenario.physics.control_period / self.speed
                    due = int((now - t_anchor) / period) - (self.session.step - s_anchor)
                    if due > 10:  # fell behind (a slow step, a load): do not try to catch up
                        self._anchor = (now, self.session.step)
                        due = 1
                    for _ in range(max(due, 0)):
                        self._step()
                        stepped += 1
                    if due <= 0:
                        next_t = t_anchor + (self.session.step - s_anchor + 1) * period
                        self._sleep_until(min(next_t, now + self.publish_period))
            except Exception as e:  # a bug in an agent must not end the lab: pause and say so
                traceback.print_exc()
                self.mode, self._to_step = "paused", 0
                self._say(f"the loop stopped at step {self.session.step}: {type(e).__name__}: {e}", "error")
                changed = True
            now = time.perf_counter()
            if changed or (stepped and (self._publish_soon or now - last_pub >= self.publish_period)) or (
                    self.mode == "paused" and self._to_step == 0 and stepped):
                self._publish()
                last_pub = now
                self._publish_soon = False

    def _sleep_until(self, t: float) -> None:
        """Sleep until t, waking early for a command."""
        dt = t - time.perf_counter()
        if dt <= 0:
            return
        try:
            item = self._queue.get(timeout=dt)
        except queue.Empty:
            return
        self._settle([self._apply(*item)])

    def _drain(self, timeout: float | None) -> bool:
        """Apply every queued command; publish once, then resolve their futures (so a caller that waited
        for its command sees its effect in :attr:`frame`)."""
        try:
            item = self._queue.get(timeout=timeout) if timeout else self._queue.get_nowait()
        except queue.Empty:
            return False
        done = []
        while True:
            done.append(self._apply(*item))
            try:
                item = self._queue.get_nowait()
            except queue.Empty:
                break
        self._settle(done)
        return True

    def _settle(self, done: list[tuple[Future, Any, BaseException | None]]) -> None:
        self._publish()
        for fut, result, err in done:
            if err is None:
                fut.set_result(result)
            else:
                fut.set_exception(err)

    def _apply(self, command: object, fut: Future) -> tuple[Future, Any, BaseException | None]:
        try:
            return fut, self.apply(command), None
        except UserError as e:
            self._say(str(e), "warning")
            return fut, None, e
        except Exception as e:  # a bug: report it, keep running
            traceback.print_exc()
            self._say(f"{type(command).__name__} failed: {type(e).__name__}: {e}", "error")
            return fut, None, e

    def apply(self, c: object) -> Any:
        """Apply one command at a step boundary (loop thread only)."""
        s = self.session
        if isinstance(c, Play):
            if c.mode is not None:
                self._check_mode(c.mode)
                if c.mode == "paused":
                    raise UserError("play: mode must be 'realtime' or 'fast'")
                self.choice = c.mode
            self.mode, self._to_step = self.choice, 0
            self._anchor = (time.perf_counter(), s.step)
        elif isinstance(c, Pause):
            self.mode, self._to_step = "paused", 0
        elif isinstance(c, StepOnce):
            if not isinstance(c.n, int) or not 1 <= c.n <= 100000:
                raise UserError(f"step: n = {c.n!r}: must be an integer in [1, 100000]")
            self.mode, self._to_step = "paused", c.n
        elif isinstance(c, SetSpeed):
            if c.speed is None:
                self.choice = "fast"
            else:
                self.speed = self._check_speed(c.speed)
                self.choice = "realtime"
            if self.mode != "paused":
                self.mode = self.choice
            self._anchor = (time.perf_counter(), s.step)
        elif isinstance(c, Notify):
            self._say(c.text, c.level)
        elif isinstance(c, NewTrial):
            self._end_trial(s.last, "reset")
        elif isinstance(c, LoadScenario):
            self._load(c)
        elif isinstance(c, LoadLearner):
            self._load_learner(c.path)
        elif isinstance(c, SaveLearner):
            return self._save_learner(c.path, c.replace)
        elif isinstance(c, WORLD_COMMANDS):
            s.sim.request(c)  # validated now, applied at the next physics step
            self._publish_soon = True  # show its effect right after that step
        elif isinstance(c, AGENT_COMMANDS):
            check_agent_command(c, s.scenario)
            if not s.agent.handle(c):
                raise UserError(f"{_command_name(c)}: the {s.agent.name} agent does not take this command")
            self._learner = None  # take a fresh snapshot at the next publish
        elif isinstance(c, StartRecording):
            self._start_recording(c.path)
        elif isinstance(c, StopRecording):
            if self.recorder is None:
                raise UserError("stop recording: nothing is being recorded")
            self._close_recording()
        else:
            raise UserError(f"unknown command {type(c).__name__}")
        return None

    # -- stepping -------------------------------------------------------------------------------------
    def _step(self) -> None:
        s = self.session
        st = s.sim.step(s.agent.act(s.last))
        s.last = st
        s.step += 1
        s.trial_step += 1
        s.reward_sum += st.outcome.reward
        r = st.snapshot.robot
        self._trail.append((r.x, r.y))
        self._rewards.append(st.outcome.reward)
        if self.recorder is not None:
            self.recorder.step(st, s.trial, None)
        if "goal" in st.snapshot.events:
            self._event(f"goal at step {s.step}")
        if st.outcome.done:
            self._end_trial(st, st.outcome.result)

    def _end_trial(self, st: Step, result: str) -> None:
        s = self.session
        s.agent.end_trial(st)
        learner = self._take_snapshot()
        success = int(result in ("goal", "reached"))
        s.recent.append(success)
        if len(s.recent) > self.window:
            s.recent.popleft()
        s.successes += success
        s.trials.append((s.trial, success, s.trial_step, s.reward_sum, n_states_of(learner),
                         sum(s.recent) / len(s.recent)))
        self._trial_history = None
        self._event(f"trial {s.trial} ended: {result or 'stopped'} after {s.trial_step} steps, "
                    f"reward {s.reward_sum:.2f}")
        s.trial += 1
        s.trial_step, s.reward_sum = 0, 0.0
        s.last = s.sim.reset()
        s.agent.begin_trial(s.last)

    def _take_snapshot(self) -> Any:
        try:
            snap = self.session.agent.snapshot()
        except Exception as e:  # a broken snapshot must not stop the loop
            traceback.print_exc()
            snap = {"error": f"snapshot failed: {type(e).__name__}: {e}"}
        self._learner = snap
        self._learner_events(snap)
        if self.recorder is not None:
            self.recorder.learner(snap, self.session.step, self.session.trial)
        return snap

    def _learner_events(self, snap: Any) -> None:
        """Turn new split / module / escalation records of a learner snapshot into log events."""
        from lab.learn.snapshots import Ch3Snapshot, HierarchySnapshot

        prev = self._prev_learner
        self._prev_learner = snap
        if isinstance(snap, Ch3Snapshot):
            old = prev.splits if isinstance(prev, Ch3Snapshot) else ()
            for e in new_items([(x.step, x.primitive, x.region) for x in old],
                               [(x.step, x.primitive, x.region) for x in snap.splits]):
                ev = next(x for x in snap.splits if (x.step, x.primitive, x.region) == e)
                self._event(f"split ({ev.criterion}): primitive {ev.primitive} region {ev.region}, states "
                            f"{ev.n_states_before} -> {ev.n_states_after}", "INFO")
        elif isinstance(snap, HierarchySnapshot):
            old = prev.events if isinstance(prev, HierarchySnapshot) else ()
            for text in new_items(old, snap.events):
                self._event(text)
            chain = tuple((e.layer, e.module, e.activated) for e in snap.strategy)
            old_chain = tuple((e.layer, e.module, e.activated) for e in prev.strategy) \
                if isinstance(prev, HierarchySnapshot) else ()
            if chain and chain != old_chain:
                self._event("escalation: " + " -> ".join(
                    f"layer {e.layer} module {e.module} (Q {e.q:.2f} {'>=' if e.activated else '<'} "
                    f"{e.threshold:.2f})" for e in snap.strategy))

    # -- sessions -------------------------------------------------------------------------------------
    def _start_session(self, s: Session) -> None:
        self.session = s
        self._session_no += 1
        self._trail.clear()
        self._rewards.clear()
        self._trial_history = None
        self._prev_learner = None
        if s.last is None:  # a loaded learner continues its saved trial
            s.last = s.sim.reset()
            s.agent.begin_trial(s.last)
        self._anchor = (time.perf_counter(), 0)
        self._event(f"loaded scenario {s.scenario.name} (seed {s.seed}, agent {s.agent.name})")
        if s.note:
            self._say(s.note, "info")
        self._take_snapshot()
        self._publish()

    def _load(self, c: LoadScenario) -> None:
        if c.seed is not None and (not isinstance(c.seed, int) or isinstance(c.seed, bool)
                                   or not 0 <= c.seed <= SEED_MAX):
            v = repr(c.seed)
            raise UserError(f"seed = {v if len(v) <= 30 else v[:27] + '...'}: must be an integer in [0, {SEED_MAX}]")
        old = self.session
        s = build_session(c.name, c.seed, self.make_agent)  # a UserError leaves the running session as it is
        stopped = ""
        if self.recorder is not None:
            self._close_recording()
            stopped = "; recording stopped"
        self._start_session(s)
        self.speed = self._check_speed(s.scenario.scenario.live_speed)
        lost = f"{old.trial} trials of learning on {old.scenario.name} (seed {old.seed})" if old.trial else \
            f"the learner of {old.scenario.name} (seed {old.seed})"
        self._say(f"loaded {s.scenario.name} (seed {s.seed}): the learner starts anew, {lost} discarded"
                  f"{stopped}; speed x{self.speed:g}" + (f"; {s.note}" if s.note else ""),
                  "warning" if old.trial else "info")

    def _load_learner(self, path: str) -> None:
        s = load_session(path, self.make_agent)  # a LearnerFileError leaves the running session as it is
        if self.recorder is not None:
            self._close_recording()
            self._say("recording stopped: the scenario changed", "info")
        self._start_session(s)
        self.speed = self._check_speed(s.scenario.scenario.live_speed)
        self._say(f"loaded learner {path}: {s.note}; speed x{self.speed:g}", "info")

    def _save_learner(self, path: str, replace: bool) -> dict:
        from lab.learnerfile import save_learner
        from lab.simstate import save_simulation

        s = self.session
        state = {"agent": s.agent.save(), "world": save_simulation(s.sim)}
        run = {"session": {"trial_step": s.trial_step, "reward_sum": s.reward_sum, "trials": list(s.trials)}}
        m = save_learner(path, s.agent, s.scenario, s.seed, {"steps": s.step, "trials": s.trial}, state=state,
                         run=run, phase="session", replace=replace)
        self._event(f"saved learner {path} ({_size(path)} bytes)")
        return m

    # -- recording ------------------------------------------------------------------------------------
    def _start_recording(self, path: str) -> None:
        if self.recorder is not None:
            raise UserError(f"record: already recording to {self.recorder.path}")
        p = Path(str(path).strip())  # a trusted path: the command line's, or one the dashboard built
        if p.suffix != ".rrd":
            raise UserError(f"record: path {str(path)[:60]!r} must end in .rrd")
        if not p.parent.is_dir():
            raise UserError(f"record: folder {str(p.parent)[:60]!r} does not exist")
        if self._recorder_factory is not None:
            self.recorder = self._recorder_factory(str(p), self.session.scenario)
        else:
            from lab.record import FileRecorder

            self.recorder = FileRecorder(p, self.session.scenario)
        self._last_recording = str(p)
        self._event(f"recording to {p}")
        if self._learner is not None:
            self.recorder.learner(self._learner, self.session.step, self.session.trial)

    def _close_recording(self) -> None:
        if self.recorder is not None:
            rec, self.recorder = self.recorder, None
            rec.close()
            self._event(f"recording closed: {rec.path} ({_size(rec.path)} bytes)")

    # -- publishing -----------------------------------------------------------------------------------
    def _event(self, text: str, level: str = "INFO") -> None:
        s = self.session
        self._log.append(LogEntry(s.step, s.trial, text, level))
        if self.recorder is not None:
            self.recorder.event(text, level)

    def _say(self, text: str, level: str = "info") -> None:
        self._notices += 1
        self._notice = Notice(self._notices, text, level)
        if level != "info":
            self._event(text, level.upper())

    def _history(self) -> TrialHistory:
        """The trial history of the frame (built once per finished trial, from the bounded ring)."""
        if self._trial_history is None:
            s = self.session
            t = np.array(s.trials, float).reshape(-1, 6)
            self._trial_history = TrialHistory(t[:, 0].astype(int), t[:, 1], t[:, 2], t[:, 3], t[:, 4], t[:, 5],
                                               self.window, s.trial, s.successes)
        return self._trial_history

    def _publish(self) -> None:
        s = self.session
        now = time.perf_counter()
        t0, n0, rate = self._rate
        if now - t0 >= 0.5:
            rate = (s.step - n0) / (now - t0) if s.step >= n0 else 0.0
            self._rate = (now, s.step, rate)
        if self.mode == "paused" and self._to_step == 0:
            rate = 0.0
        learner = self._take_snapshot()
        rec = None
        if self.recorder is not None:
            rec = Recording(str(self.recorder.path), _size(self.recorder.path), True)
        elif self._last_recording:
            rec = Recording(self._last_recording, _size(self._last_recording), False)
        self._serial += 1
        self.frame = Frame(
            serial=self._serial, scenario=s.scenario, seed=s.seed, agent_name=s.agent.name, mode=self.mode,
            speed=self.speed, step=s.step, trial=s.trial, trial_step=s.trial_step, reward_sum=s.reward_sum,
            last=s.last, learner=learner, trail=np.array(self._trail, float).reshape(-1, 2),
            rewards=np.array(self._rewards, float), history=self._history(), steps_per_s=rate,
            log=tuple(self._log), notice=self._notice, recording=rec, session=self._session_no)

    # -- checks ---------------------------------------------------------------------------------------
    @staticmethod
    def _check_mode(mode: str) -> None:
        if mode not in MODES:
            raise UserError(f"mode = {mode!r}: must be one of " + ", ".join(map(repr, MODES)))

    @staticmethod
    def _check_speed(speed: float) -> float:
        lo, hi = SPEED_RANGE
        if isinstance(speed, bool) or not isinstance(speed, (int, float)) or not lo <= speed <= hi:
            raise UserError(f"speed = {speed!r}: must be a number in [{lo:g}, {hi:g}] (x real time)")
        return float(speed)


def check_agent_command(c: object, scenario: Scenario) -> None:
    """Range checks of agent commands that do not depend on the agent (UserError naming the value)."""
    if isinstance(c, agent_commands.SetExploration):
        c.checked()
    elif isinstance(c, agent_commands.SetTarget):
        cams = [n for n in ("perspective", "omni") if scenario.sections[n].enabled]
        objs = ["goal"] + (["ball"] if scenario.ball.enabled else [])
        if not c.from_current and not c.centroids:
            raise UserError("target: give at least one centroid, e.g. perspective/goal: 0.5, 0.4")
        for key, xy in c.centroids.items():
            cam, _, obj = str(key).partition("/")
            if cam not in cams or obj not in objs:
                raise UserError(f"target {key!r}: must be camera/object with camera one of "
                                f"{', '.join(cams)} and object one of {', '.join(objs)}")
            agent_commands.target_centroid(key, xy)


def _command_name(c: object) -> str:
    return {"SetExploration": "exploration rate", "SetTarget": "target", "ClearTarget": "clear target"}.get(
        type(c).__name__, type(c).__name__)


def _size(path: str | Path) -> int:
    try:
        return Path(path).stat().st_size
    except OSError:
        return 0
