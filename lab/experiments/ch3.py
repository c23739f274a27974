"""ch3: the shooting experiments of 3.12.2 with the incremental sensor-space segmentation learner.

Each scenario runs the learner of :mod:`lab.learn.ch3` for ``[run] trials`` trials and, in the same process
and on the same seeded sequence of starting placements (a second Simulation with the same seed), the
uniform-grid Q-learning baseline with the same features, primitives and exploration. ``[ch3] vary`` runs
several learners that differ in one parameter, all from the same seeds (the optimal-action rates of Figs.
3.10-3.11, each with its own baseline at that rate; the fitting thresholds of Figs. 3.12-3.13, with one
baseline, which does not depend on them); ``[ch3] change_trial`` doubles the ball at that trial (Fig. 3.9).

Outputs: summary.json, metrics.csv (one row per trial), Fig. 3.6 (success rate over the last 20 trials and
number of states), Fig. 3.7 (the state space on ball size x goal size, greedy action per region), Fig. 3.14
(the same during learning), Fig. 3.8 (top-down trajectories early and late) and the figures of the variant.
"""

from __future__ import annotations

import csv
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from lab.agent import Agent, run_trial
from lab.config import Scenario, param
from lab.experiments.base import RunContext, draw_field, mean_of, pyplot, save_figure, write_csv
from lab.learn.ch3 import GOAL_ACTION, BaselineConfig, GridLearner, LearnerConfig, SegmentingLearner
from lab.learn.snapshots import Projection
from lab.sense.camera import PerspectiveCamera
from lab.sense.features import GoalPCA
from lab.sense.goal_pca import goal_pca
from lab.sense.vision import ColorDetector, color_ranges
from lab.sim import Simulation, Step, seeded
from lab.world.actions import PRIMITIVE_NAMES, PRIMITIVE_SHORT, primitives
from lab.world.commands import SetBallDiameter
from lab.world.field import build_field
from lab.world.physics import Pose, WorldSnapshot

BUDGET = "trials"
RESUMABLE = True  # lab run --resume continues the trials from a learner file
AGENT_KIND = "ch3"  # the agent kind its learner files hold (SegmentingLearner.name)
VARIED = {"optimal_rate": "rate of optimal action", "fit_threshold": "fitting threshold"}


@dataclass(frozen=True)
class Ch3Config:
    """[ch3]: what the experiment varies or changes during the run."""

    vary: str = param("none", "Run one learner per value of this [learner] key (Figs. 3.10-3.13).",
                      choices=("none", "optimal_rate", "fit_threshold"))
    values: tuple[float, ...] = param((), "The values of the varied key, the reference (summary top level) first.",
                                      lo=0.0)
    change_trial: int = param(0, "At the start of this trial the ball diameter changes (Fig. 3.9); 0: never.",
                              lo=0)
    change_diameter: float = param(0.4, "The ball diameter from change_trial on (m).", lo=0.05, hi=1.0)
    snapshots: int = param(6, "State-space projections saved during learning (Fig. 3.14).", lo=0, hi=40)
    trajectories: int = param(3, "Trials drawn top-down at the start and at the end (Fig. 3.8).", lo=0, hi=20)

    def check(self) -> str:
        if self.vary != "none" and len(self.values) < 2:
            return f"vary = {self.vary!r} needs at least two values"
        if self.vary == "optimal_rate" and any(v > 1 for v in self.values):
            return "values: an optimal-action rate must be in [0, 1]"
        return ""


SECTIONS = {"learner": LearnerConfig, "baseline": BaselineConfig, "ch3": Ch3Config}


# -- agents -------------------------------------------------------------------------------------------------


def frontal_goal(scenario: Scenario, pca: GoalPCA, n: int = 40) -> np.ndarray:
    """(PC1, PC2, PC3) of the goal seen centred and frontal from distances along the field's axis, sorted by
    PC1: the fixed features of the Fig. 3.7 projection."""
    field = scenario.field
    cam = PerspectiveCamera(scenario.perspective, build_field(field), field.goal_color)
    det = ColorDetector(scenario.vision, color_ranges(scenario.vision, field.goal_color, with_ball=False),
                        (cam.height, cam.width))
    hx = field.length / 2
    rows = []
    for x in np.linspace(-hx + 0.3, hx - 0.4, n):
        snap = WorldSnapshot(0, 0.0, Pose(float(x), 0.0, 0.0), (0.0, 0.0, 0.0), None, (0.0, 0.0), 0.2, 0.0,
                             (0.0, 0.0), ())
        g = det.detect(cam.render(snap))["goal"]
        if g.seen:
            rows.append(pca.project(g.moments))
    out = np.array(rows).reshape(-1, 3)
    return out[np.argsort(out[:, 0])]


def _pca(scenario: Scenario) -> GoalPCA:
    return goal_pca(scenario.field, scenario.robot, scenario.perspective, scenario.vision)


def make_agent(scenario: Scenario, rng: np.random.Generator) -> SegmentingLearner:
    """The chapter-3 learner for a scenario (the dashboard and `lab run` both use this)."""
    pca = _pca(scenario)
    return SegmentingLearner(scenario.learner, pca, primitives(scenario.actions), rng,
                             scenario.physics.control_period, scenario.task.goal_reward, scenario.task.step_reward,
                             frontal_goal(scenario, pca))


def make_baseline(scenario: Scenario, rng: np.random.Generator) -> GridLearner:
    return GridLearner(scenario.learner, scenario.baseline, _pca(scenario), primitives(scenario.actions), rng,
                       scenario.physics.control_period)


# -- running ------------------------------------------------------------------------------------------------


def trials_to(rate: np.ndarray, level: float = 0.5, window: int = 100) -> int | None:
    """First trial (1-based count) at which the success rate over the last `window` trials reaches level."""
    if len(rate) < window:
        return None
    hit = np.flatnonzero(rate[window - 1:] >= level)
    return int(hit[0] + window) if len(hit) else None


def running_rate(goals: np.ndarray, window: int) -> np.ndarray:
    """Success rate over the last `window` trials at each trial (fewer at the start)."""
    c = np.concatenate([[0], np.cumsum(goals, dtype=float)])
    i = np.arange(1, len(goals) + 1)
    lo = np.maximum(i - window, 0)
    return (c[i] - c[lo]) / (i - lo)


class _Track:
    """One agent on its own simulation: its per-trial rows and a few trajectories."""

    def __init__(self, key: str, sim: Simulation, agent: Agent):
        self.key, self.sim, self.agent = key, sim, agent
        self.rows: list[dict[str, Any]] = []
        self.paths: dict[int, dict[str, Any]] = {}
        self.projections: list[tuple[int, int, Projection]] = []


def _run_trial(track: _Track, trial: int, ctx: RunContext, keep_path: bool) -> None:
    agent = track.agent
    path: list[tuple[float, float, float, float]] = []
    record = ctx.recorder is not None

    def on_step(st: Step, tr: int) -> None:
        if keep_path:
            b = st.snapshot.ball or (math.nan, math.nan)
            path.append((st.snapshot.robot.x, st.snapshot.robot.y, b[0], b[1]))
        if record:
            ctx.record(st, tr, {"states": agent.n_states, "success_rate": agent.success_rate() or 0.0})

    step, n = run_trial(track.sim, agent, trial, on_step=on_step if keep_path or record else None)
    goal = step.outcome.result == "goal"
    row: dict[str, Any] = {"trial": trial, "result": step.outcome.result, "goal": int(goal), "steps": n,
                           "time_s": round(n * track.sim.scenario.physics.control_period, 3),
                           "n_states": agent.n_states}
    if isinstance(agent, SegmentingLearner):
        row["n_data"] = int(agent.space.n_data.sum())
        row["n_goal_data"] = len(agent.goal_s)
        row["n_segments"] = sum(len(s) for s in agent.space.segments)
        row["n_occupied"] = agent.n_occupied
    track.rows.append(row)
    if keep_path:
        track.paths[trial] = {"path": np.array(path).reshape(-1, 4), "result": step.outcome.result}


def _summary(track: _Track) -> dict[str, Any]:
    rows = track.rows
    goals = np.array([r["goal"] for r in rows], float)
    sr100 = running_rate(goals, 100)
    out: dict[str, Any] = {
        "trials": len(rows),
        "success_rate_last20": float(goals[-20:].mean()) if len(goals) else None,
        "success_rate_last100": float(goals[-100:].mean()) if len(goals) else None,
        "success_rate_all": float(goals.mean()) if len(goals) else None,
        "n_states": rows[-1]["n_states"] if rows else 0,
        "trials_to_50": trials_to(sr100),
        "steps": int(sum(r["steps"] for r in rows)),
    }
    agent = track.agent
    if isinstance(agent, SegmentingLearner):
        out["n_data"] = {PRIMITIVE_NAMES[i]: int(c) for i, c in enumerate(agent.space.n_data)}
        out["n_data_total"] = int(agent.space.n_data.sum())
        out["n_goal_data"] = len(agent.goal_s)
        out["n_segments"] = [len(s) for s in agent.space.segments]
        out["n_states_occupied"] = agent.n_occupied  # states holding data (< n_states with composite = "product")
    else:
        out["n_data"] = None
        out["grid_states"] = agent.grid.n_states
    return out


def _change_summary(rows: list[dict], change: int) -> dict[str, Any]:
    """Recovery after the ball change (Fig. 3.9): the last-100 success rate just before the change, and the
    first trial after it whose last-100 window (all after the change) is back to >= 80 % of that."""
    goals = np.array([r["goal"] for r in rows], float)
    sr100 = running_rate(goals, 100)
    before = float(sr100[change - 1]) if change >= 1 else None
    after = sr100[change + 99: change + 300]  # windows wholly after the change, up to change + 300
    rec = None
    if before is not None and len(after):
        hit = np.flatnonzero(after >= 0.8 * before)
        rec = int(hit[0] + 100) if len(hit) else None
    return {"trial": change, "sr100_before": before,
            "sr100_min_after": float(sr100[change:change + 300].min()) if len(sr100) > change else None,
            "sr100_at_plus300": float(sr100[min(change + 299, len(sr100) - 1)]) if len(sr100) > change else None,
            "recovered_after_trials": rec, "recovered_within_300": rec is not None and rec <= 300,
            "n_states_before": rows[change - 1]["n_states"] if change >= 1 else None}


def _variants(scenario: Scenario) -> list[tuple[str, Scenario]]:
    c = scenario.ch3
    if c.vary == "none":
        return [("", scenario)]
    return [(f"{c.vary}={v:g}", scenario.replace("learner", **{c.vary: v})) for v in c.values]


def run(scenario: Scenario, ctx: RunContext) -> dict:
    cfg = scenario.ch3
    trials = scenario.run.trials
    seed = scenario.run.seed
    tracks: list[tuple[str, _Track, _Track | None]] = []
    for i, (label, sc) in enumerate(_variants(scenario)):
        # every variant starts from the same seeds: the same placements and the same random streams
        learner_rng, baseline_rng = seeded(seed + 7919, 2)
        learner = _Track("", Simulation(sc, seed), make_agent(sc, learner_rng))
        # the baseline depends on the varied key only through the exploration rate
        own_baseline = i == 0 or cfg.vary == "optimal_rate"
        base = _Track("baseline", Simulation(sc, seed), make_baseline(sc, baseline_rng)) \
            if sc.baseline.enabled and own_baseline else None
        tracks.append((label, learner, base))
    k = cfg.trajectories
    keep = set(range(min(k, trials))) | set(range(max(trials - k, 0), trials))
    snap_at = set(np.linspace(0, trials, cfg.snapshots).round().astype(int).tolist()) if cfg.snapshots else set()
    n_agents = sum(1 + (b is not None) for _, _, b in tracks)
    start = 0
    if ctx.resume is not None:  # lab run --resume: every track's learner, world and rows
        start = ctx.resume.trials
        saved_tracks = list(ctx.resume.run["tracks"])
        saved_tracks[0] = {**saved_tracks[0], "learner": {**saved_tracks[0]["learner"], "agent": ctx.resume.agent,
                                                          "world": ctx.resume.world}}
        for (_label, learner, base), saved in zip(tracks, saved_tracks, strict=True):
            for track, st in ((learner, saved["learner"]), (base, saved["baseline"])):
                if track is not None:
                    _restore_track(track, st, keep)

    def save(done: int) -> None:
        first = tracks[0][1]
        run = {"tracks": [{"learner": _track_state(learner), "baseline": None if base is None else _track_state(base)}
                          for _label, learner, base in tracks]}
        top = run["tracks"][0]["learner"]  # the file's learner and world: stored once, at the top level
        state = {"agent": top.pop("agent"), "world": top.pop("world")}
        ctx.save_learner(first.agent, scenario, {"steps": sum(r["steps"] for r in first.rows), "trials": done},
                         state=state, run=run, phase="trials")

    with ctx.bar(trials * n_agents, scenario.name, unit="trial", initial=start * n_agents) as bar:
        for trial in range(start, trials):
            if trial > start and ctx.checkpoint_due(trial):
                save(trial)
            for label, learner, base in tracks:
                for track in (learner, base):
                    if track is None:
                        continue
                    if cfg.change_trial and trial == cfg.change_trial:
                        track.sim.request(SetBallDiameter(cfg.change_diameter))
                        if track is learner:
                            ctx.event(f"{label or 'learner'}: ball diameter -> {cfg.change_diameter} m")
                    if track is learner and trial in snap_at:
                        _keep_projection(learner, trial)
                    n_splits = sum(learner.agent.n_splits.values())
                    _run_trial(track, trial, ctx, trial in keep and track is tracks[0][1])
                    bar.update()
                    if ctx.recorder is not None and track is learner:
                        new = sum(learner.agent.n_splits.values()) - n_splits
                        for ev in learner.agent.splits[len(learner.agent.splits) - new:] if new else ():
                            ctx.event(f"{label or 'learner'} trial {trial}: split region {ev.region} of "
                                      f"{PRIMITIVE_NAMES[ev.primitive]} by {ev.criterion} (residual variance "
                                      f"{ev.residual_variance:.3g}), {ev.n_states_before} -> {ev.n_states_after} "
                                      "states")
                row = learner.rows[-1]
                if ctx.recorder is not None:
                    ctx.event(f"{label or 'learner'} trial {trial}: {row['result']} after {row['steps']} steps, "
                              f"{row['n_states']} states")
    save(trials)  # the learner file (before the last projection: a resumed run takes it again)
    if cfg.snapshots:
        for _label, learner, _base in tracks:
            _keep_projection(learner, trials)
    metrics = _metrics(tracks)
    write_csv(ctx.out / "metrics.csv", metrics)
    summaries = {}
    for label, learner, base in tracks:
        s = _summary(learner)
        s["splits"] = _split_counts(learner.agent)
        if base is not None:
            s["baseline"] = _summary(base)
        if cfg.change_trial and cfg.change_trial < trials:
            s["change"] = _change_summary(learner.rows, cfg.change_trial)
            if base is not None:
                s["baseline"]["change"] = _change_summary(base.rows, cfg.change_trial)
        summaries[label] = s
    first = tracks[0][0]
    out = dict(summaries[first])
    if cfg.vary != "none":
        out["varied"] = cfg.vary
        out["variants"] = summaries
        out["ordering"] = _ordering(cfg, summaries)
    out["steps"] = int(sum(s["steps"] + (s.get("baseline") or {}).get("steps", 0) for s in summaries.values()))
    _figures(scenario, tracks, ctx)
    return out


def _track_state(track: _Track) -> dict[str, Any]:
    from lab.simstate import save_simulation

    return {"agent": track.agent.save(), "world": save_simulation(track.sim), "rows": track.rows,
            "paths": track.paths, "projections": track.projections}


def _restore_track(track: _Track, st: dict[str, Any], keep: set[int]) -> None:
    from lab.simstate import restore_simulation

    track.agent.restore(st["agent"])
    restore_simulation(track.sim, st["world"])
    track.rows = list(st["rows"])
    track.paths = {t: p for t, p in st["paths"].items() if t in keep}
    track.projections = [tuple(p) for p in st["projections"]]


def _keep_projection(track: _Track, trial: int) -> None:
    p = track.agent.projection()
    if p is not None and (not track.projections or track.projections[-1][0] != trial):
        track.projections.append((trial, track.agent.n_states, p))


def _split_counts(agent: SegmentingLearner) -> dict[str, int]:
    return {"model": agent.n_splits.get("model", 0), "reward": agent.n_splits.get("reward", 0)}


def _ordering(cfg: Ch3Config, summaries: dict[str, dict]) -> dict[str, Any]:
    """The thesis's orderings (3.12.2): higher optimal-action rate -> higher success, fewer states; lower
    fitting threshold -> more states."""
    labels = list(summaries)
    vals = list(cfg.values)
    order = np.argsort(vals)[::-1]  # from the highest value
    succ = [summaries[labels[i]]["success_rate_all"] for i in order]
    states = [summaries[labels[i]]["n_states"] for i in order]
    out: dict[str, Any] = {"values_high_to_low": [vals[i] for i in order], "success_rate_all": succ,
                           "n_states": states}
    if cfg.vary == "optimal_rate":
        out["success_decreases_with_exploration"] = bool(all(a > b for a, b in zip(succ, succ[1:], strict=False)))
        out["states_increase_with_exploration"] = bool(all(a < b for a, b in zip(states, states[1:],
                                                                                  strict=False)))
    else:
        out["lower_threshold_more_states"] = bool(all(a < b for a, b in zip(states, states[1:], strict=False)))
    return out


def _metrics(tracks: list[tuple[str, _Track, _Track | None]]) -> list[dict[str, Any]]:
    """One row per trial: every agent's columns side by side (baseline ones prefixed baseline_)."""
    rows: list[dict[str, Any]] = [{"trial": i} for i in range(len(tracks[0][1].rows))]
    for label, learner, base in tracks:
        for track, prefix in ((learner, ""), (base, "baseline_")):
            if track is None:
                continue
            p = (f"{label}_" if label else "") + prefix
            s = _series(track)
            for i, (row, r) in enumerate(zip(rows, track.rows, strict=True)):
                row.update({p + k: v for k, v in r.items() if k != "trial"})
                row[p + "sr20"] = s["sr20"][i]
                row[p + "sr100"] = s["sr100"][i]
    return rows


# -- figures ------------------------------------------------------------------------------------------------

ACTION_COLOURS = ("tab:blue", "tab:orange", "tab:green", "tab:purple", "tab:brown", "tab:pink", "tab:gray",
                  "tab:red")


def _figures(scenario: Scenario, tracks: list[tuple[str, _Track, _Track | None]], ctx: RunContext) -> None:
    plt = pyplot()
    cfg = scenario.ch3
    label, learner, base = tracks[0]
    # Fig. 3.6 / 3.9: success rate and number of states
    series = {"learner": _series(learner)}
    if base is not None:
        series["uniform grid"] = _series(base)
    _plot_success_states(plt, series, ctx.out / ("fig3_9_ball_change.png" if cfg.change_trial else
                                                 "fig3_6_success_states.png"),
                         f"{scenario.name}: success rate (last 20 trials) and number of states",
                         change=cfg.change_trial or None)
    if cfg.vary != "none":
        series = {lab: _series(t) for lab, t, _ in tracks}
        name = VARIED[cfg.vary]
        nums = ("3_10", "3_11") if cfg.vary == "optimal_rate" else ("3_12", "3_13")
        _plot_variant(plt, series, "sr20", f"success rate (last 20) by {name}",
                      ctx.out / f"fig{nums[0]}_success_by_{cfg.vary}.png")
        _plot_variant(plt, series, "n_states", f"number of states by {name}",
                      ctx.out / f"fig{nums[1]}_states_by_{cfg.vary}.png")
    if learner.projections:
        trial, n, proj = learner.projections[-1]
        fig, ax = plt.subplots(figsize=(6, 5))
        _draw_projection(ax, proj, learner.agent)
        ax.set_title(f"Fig. 3.7: state space after {trial} trials ({n} states)")
        save_figure(fig, ctx.out / "fig3_7_state_space.png")
        k = len(learner.projections)
        cols = min(k, 3)
        fig, axes = plt.subplots(math.ceil(k / cols), cols, figsize=(4.2 * cols, 3.6 * math.ceil(k / cols)),
                                 squeeze=False, constrained_layout=True)
        for ax, (t, n, p) in zip(axes.ravel(), learner.projections, strict=False):
            _draw_projection(ax, p, learner.agent, small=True)
            ax.set_title(f"trial {t}: {n} states", fontsize=9)
        for ax in axes.ravel()[k:]:
            ax.axis("off")
        fig.suptitle("Fig. 3.14: change of the state space segmentation")
        save_figure(fig, ctx.out / "fig3_14_state_space_sequence.png")
    if learner.paths:
        trials = sorted(learner.paths)
        k = max(1, len(trials) // 2)
        fig, axes = plt.subplots(1, 2, figsize=(13, 4.6))
        for ax, group, title in ((axes[0], trials[:k], "early trials"), (axes[1], trials[k:], "late trials")):
            draw_field(ax, scenario.field)
            for j, t in enumerate(group):
                p = learner.paths[t]["path"]
                col = ACTION_COLOURS[j % len(ACTION_COLOURS)]
                ax.plot(p[:, 0], p[:, 1], color=col, lw=1.2, label=f"trial {t}: {learner.paths[t]['result']}")
                ax.plot(p[:, 2], p[:, 3], color=col, lw=0.8, ls="--")
                ax.plot(p[0, 0], p[0, 1], "o", color=col, ms=4)
                ax.plot(p[0, 2], p[0, 3], "o", color="tab:orange", ms=5, mec=col)
            ax.legend(fontsize=7, loc="lower left")
            ax.set_title(f"Fig. 3.8: {title} (robot solid, ball dashed)")
        save_figure(fig, ctx.out / "fig3_8_trajectories.png")


def _series(track: _Track) -> dict[str, np.ndarray]:
    goals = np.array([r["goal"] for r in track.rows], float)
    return {"sr20": running_rate(goals, 20), "sr100": running_rate(goals, 100),
            "n_states": np.array([r["n_states"] for r in track.rows], float)}


def _band(ax: Any, x: np.ndarray, y: np.ndarray, label: str, color: str | None = None, ls: str = "-") -> None:
    """A mean line (y: (n,) or (seeds, n)) with a band of one standard deviation when there are seeds."""
    y = np.atleast_2d(y)
    m = y.mean(0)
    line, = ax.plot(x, m, label=label, color=color, ls=ls, lw=1.2)
    if len(y) > 1:
        sd = y.std(0)
        ax.fill_between(x, m - sd, m + sd, color=line.get_color(), alpha=0.2, lw=0)


def _plot_success_states(plt: Any, series: dict[str, dict[str, np.ndarray]], path: Path, title: str,
                         change: int | None = None) -> None:
    fig, (a1, a2) = plt.subplots(2, 1, figsize=(8, 6), sharex=True)
    for name, s in series.items():
        x = np.arange(1, np.atleast_2d(s["sr20"]).shape[-1] + 1)
        _band(a1, x, s["sr20"], name)
        if name == "learner":
            _band(a2, x, s["n_states"], "learner: states")
    a1.set_ylabel("success rate (last 20)")
    a1.set_ylim(-0.02, 1.02)
    a1.legend(loc="upper left")
    a2.set_ylabel("number of states")
    a2.set_xlabel("trial")
    if "uniform grid" in series:
        s = series["uniform grid"]
        ax3 = a2.twinx()
        _band(ax3, np.arange(1, np.atleast_2d(s["n_states"]).shape[-1] + 1), s["n_states"],
              "uniform grid: visited cells", color="tab:orange", ls="--")
        ax3.set_ylabel("visited grid cells", color="tab:orange")
        a2.legend(loc="upper left")
        ax3.legend(loc="lower right")
    else:
        a2.legend(loc="upper left")
    for ax in (a1, a2):
        if change:
            ax.axvline(change, color="k", ls=":", lw=1)
    a1.set_title(title)
    save_figure(fig, path)


def _plot_variant(plt: Any, series: dict[str, dict[str, np.ndarray]], key: str, title: str, path: Path) -> None:
    fig, ax = plt.subplots(figsize=(8, 3.6))
    for name, s in series.items():
        y = s[key]
        _band(ax, np.arange(1, np.atleast_2d(y).shape[-1] + 1), y, name)
    ax.set_xlabel("trial")
    ax.set_ylabel(key.replace("sr20", "success rate (last 20)").replace("n_states", "number of states"))
    ax.legend()
    ax.set_title(title)
    save_figure(fig, path)


def _draw_projection(ax: Any, proj: Projection, agent: SegmentingLearner | None = None,
                     small: bool = False) -> None:
    """Regions (states) in colour, each labelled by its greedy action (LF, F, ..., G)."""
    names = tuple(PRIMITIVE_SHORT) + (GOAL_ACTION,)
    xs, ys = proj.x_values, proj.y_values
    states = proj.state
    palette = np.random.default_rng(0).uniform(0.35, 0.95, (max(int(states.max()) + 1, 1), 3))
    dx, dy = (xs[1] - xs[0]) / 2, (ys[1] - ys[0]) / 2
    ax.imshow(palette[states], origin="lower", aspect="auto", interpolation="nearest",
              extent=(xs[0] - dx, xs[-1] + dx, ys[0] - dy, ys[-1] + dy))
    for u in np.unique(states):
        iy, ix = np.nonzero(states == u)
        # the label goes on the region's cell nearest its centroid (regions need not be convex)
        k = int(np.argmin((ix - ix.mean()) ** 2 + (iy - iy.mean()) ** 2))
        a = int(proj.action[iy[k], ix[k]])
        ax.text(xs[ix[k]], ys[iy[k]], names[a] if a < len(names) else str(a), ha="center", va="center",
                fontsize=6 if small else 8, weight="bold")
    ax.set_xlabel(proj.x_feature)
    ax.set_ylabel(proj.y_feature + " (goal size)")


# -- several seeds ------------------------------------------------------------------------------------------


def aggregate(summaries: list[dict], ctx: RunContext) -> dict:
    """Means over seeds of the summary keys, and the figures as means with a band of one s.d."""
    out = _mean_dict(summaries)
    out["spread"] = _spread(summaries)
    plt = pyplot()
    metrics = [_read_metrics(ctx.out / f"seed-{s['seed']}" / "metrics.csv") for s in summaries]
    if not metrics or not metrics[0]:
        return out
    cols = metrics[0][0].keys()
    n = min(len(m) for m in metrics)

    def stack(col: str) -> np.ndarray:
        return np.array([[float(r[col]) for r in m[:n]] for m in metrics])

    prefixes = sorted({c[: -len("goal")] for c in cols if c.endswith("goal")})
    series = {}
    for p in prefixes:
        goals = stack(p + "goal")
        series[p] = {"sr20": np.array([running_rate(g, 20) for g in goals]),
                     "n_states": stack(p + "n_states")}
    main = {"learner": series.get("", next(iter(series.values())))}
    if "baseline_" in series:
        main["uniform grid"] = series["baseline_"]
    change = summaries[0].get("change", {}).get("trial")
    _plot_success_states(plt, main, ctx.out / ("fig3_9_ball_change.png" if change else "fig3_6_success_states.png"),
                         f"{summaries[0].get('scenario', '')}: mean of {len(summaries)} seeds (band: 1 s.d.)",
                         change=change)
    if "variants" in summaries[0]:
        vary = summaries[0]["varied"]
        labels = list(summaries[0]["variants"])
        vs = {lab: series[lab + "_"] for lab in labels if lab + "_" in series}
        nums = ("3_10", "3_11") if vary == "optimal_rate" else ("3_12", "3_13")
        _plot_variant(plt, vs, "sr20", f"success rate (last 20) by {VARIED[vary]}, mean of seeds",
                      ctx.out / f"fig{nums[0]}_success_by_{vary}.png")
        _plot_variant(plt, vs, "n_states", f"number of states by {VARIED[vary]}, mean of seeds",
                      ctx.out / f"fig{nums[1]}_states_by_{vary}.png")
    return out


def _read_metrics(path: Path) -> list[dict[str, str]]:
    if not path.is_file():
        return []
    with open(path, newline="") as f:
        return list(csv.DictReader(f))


SPREAD_KEYS = ("success_rate_last20", "success_rate_last100", "success_rate_all", "n_states")


def _spread(summaries: list[dict]) -> dict[str, dict[str, float | None]]:
    """How far the seeds' readings of the main keys scatter: sample s.d. over seeds and the standard error of
    their mean (a mean of five last-100 rates is a noisy reading of a learner, README)."""
    out: dict[str, dict[str, float | None]] = {}
    for key in SPREAD_KEYS:
        v = np.array([s[key] for s in summaries if isinstance(s.get(key), (int, float))], float)
        sd = float(v.std(ddof=1)) if v.size > 1 else None
        out[key] = {"sd": sd, "sem": sd / float(np.sqrt(v.size)) if sd is not None else None}
    return out


def _mean_dict(dicts: list[Any]) -> Any:
    """Means of numbers, key by key (None where no seed has a number; booleans: fraction true)."""
    first = dicts[0]
    if isinstance(first, dict):
        keys = [k for k in first if k not in ("seed", "scenario", "wall_s")]
        out = {k: _mean_dict([d.get(k) for d in dicts if isinstance(d, dict)]) for k in keys}
        if "trials_to_50" in first:
            out["trials_to_50_seeds"] = [d.get("trials_to_50") for d in dicts]
        if "wall_s" in first:
            out["wall_s_per_seed"] = [d.get("wall_s") for d in dicts]
        return out
    if isinstance(first, bool) or all(isinstance(d, bool) for d in dicts if d is not None) and any(
            isinstance(d, bool) for d in dicts):
        return mean_of([float(d) for d in dicts if d is not None])
    if all(d is None or isinstance(d, (int, float)) for d in dicts):
        return mean_of(dicts)
    if isinstance(first, list) and all(isinstance(x, (int, float)) for x in first):
        return [mean_of(col) for col in zip(*dicts, strict=False)]
    return first
