"""ch5-navigate: round trips between the ball and the goal, the layer graph against a monolithic learner (5.5.2).

Each learner drives its own run of ``[run] steps`` control steps on the same seed (the same world, the same
placements and, while both follow the initial controller, literally the same stream of experience): the
robot starts with the initial controller (5.5.2) and hands over to the learned policy where a module can
handle the situation (:class:`~lab.learn.ch5.Ch5Agent`). Round trips: the target is the ball, then the
goal, then the ball... (reached when the target's image cell is reached); with ``[mission] replace_ball``
the ball is put at a seeded random place whenever the goal is reached (the same places for every learner).

Outputs: summary.json (``learners``: ``hierarchy`` and ``monolithic``, each with ``steps_to_follow_90``,
``following_last``, ``round_trips_per_1000`` (over the run and over its last quarter), ``modules_per_layer``;
``wall_s``), metrics.csv (the following rates and round trips of both every ``[trace] log_every`` steps),
fig5_9_ball_layer.png, fig5_10_goal_layer.png, fig5_11_higher_layer.png (goal state activations over a
window of the hierarchy's run), fig5_12_following.png, activations.json.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass
from typing import Any

import numpy as np

from lab.config import Scenario, param
from lab.experiments.base import RunContext, pyplot, save_figure, write_csv, write_json
from lab.learn.ch5 import (
    Ch5Agent,
    Ch5Config,
    Ch5Task,
    GraphConfig,
    InitialConfig,
    MissionConfig,
    following_rates,
    steps_to,
)
from lab.sense.features import centroid
from lab.sim import Simulation, seeded
from lab.world.commands import MoveBall, MoveRobot
from lab.world.physics import Pose

BUDGET = "steps"
LEARNERS = ("hierarchy", "monolithic")
AGENT_KIND = "ch5"  # the agent kind its learner file holds (Ch5Agent.name)


@dataclass(frozen=True)
class TraceConfig:
    """[trace]: what the run writes besides the summary."""

    log_every: int = param(100, "Steps between rows of metrics.csv.", lo=1)
    window: int = param(600, "Steps of the hierarchy's run whose goal state activations Figs. 5.9-5.11 show "
                        "(from the first target reached after 3/4 of the run).", lo=10, hi=100000)


SECTIONS = {"learner": Ch5Config, "graph": GraphConfig, "initial": InitialConfig, "mission": MissionConfig,
            "trace": TraceConfig}


# -- targets and tasks -----------------------------------------------------------------------------------------


def space_keys(scenario: Scenario) -> list[str]:
    return sorted({s.space for s in scenario.graph.specs() if s.bottom})


def read_targets(scenario: Scenario) -> dict[str, dict[str, Any]]:
    """The target situations read from the sensors (as 4.3.2 and 5.6.1 do): the ball ``ball_ahead`` in front
    of the robot; the robot ``goal_distance`` in front of the goal line facing it; for shooting the robot
    pushing the ball into the goal (the ball just before the goal line)."""
    m: MissionConfig = scenario.mission
    sim = Simulation(scenario, scenario.run.seed)
    keys = space_keys(scenario)
    half = scenario.field.length / 2
    r = scenario.ball.diameter / 2

    def read(robot: Pose, ball: tuple[float, float], obj: str | None) -> dict[str, Any]:
        st = sim.reset(robot=robot, ball=ball)
        out = {}
        for k in keys:
            cam, o = k.split("/")
            if obj is None or o == obj:
                out[k] = centroid(st.percept, cam, o)
        return out

    far = (-half + 0.3, scenario.field.width / 2 - 0.3)
    x0 = -half / 2
    return {"ball": read(Pose(x0, 0.0, 0.0), (x0 + m.ball_ahead, 0.0), "ball"),
            "goal": read(Pose(half - m.goal_distance, 0.0, 0.0), far, "goal"),
            "shoot": read(Pose(half - r - 0.05 - m.ball_ahead, 0.0, 0.0), (half - r - 0.05, 0.0), None)}


def tasks_of(scenario: Scenario) -> tuple[list[Ch5Task], list[str]]:
    """The mission's tasks and the order they are pursued in."""
    t = read_targets(scenario)
    for name, obs in t.items():
        missing = [k for k, c in obs.items() if not c.seen]
        if missing and (scenario.mission.kind == "shoot") == (name == "shoot"):
            from lab.errors import UserError

            raise UserError(f"[mission]: the {name} target is not in view of {', '.join(missing)} where it is "
                            f"read (ball_ahead = {scenario.mission.ball_ahead}, goal_distance = "
                            f"{scenario.mission.goal_distance})")
    if scenario.mission.kind == "shoot":
        return [Ch5Task("shoot", t["shoot"])], ["shoot"]
    return [Ch5Task("ball", t["ball"]), Ch5Task("goal", t["goal"])], ["ball", "goal"]


def make_agent(scenario: Scenario, rng: np.random.Generator, drive: str | None = None,
               shadow: bool | None = None, hierarchy=None, tasks=None) -> Ch5Agent:
    tasks, mission = tasks if tasks is not None else tasks_of(scenario)
    return Ch5Agent(scenario.learner, scenario.graph, scenario.initial, tasks, mission, rng, drive=drive,
                    shadow=shadow, hierarchy=hierarchy)


class Referee:
    """Navigation: the ball is put at a seeded random place when the goal is reached (or the ball went into
    the goal), at least ``ball_clearance`` from the robot; a robot that reached no target for ``rescue_steps``
    is put at a seeded random place (and counted). Its own generators: the same sequence of places for every
    learner."""

    def __init__(self, scenario: Scenario, seed: int):
        self.rng, self.robot_rng = seeded(seed + 11, 2)
        self.pl, self.m = scenario.placement, scenario.mission
        self.since = 0
        self.rescues = 0

    def place(self, sim: Simulation) -> None:
        r = sim.snapshot.robot
        for _ in range(100):
            x, y = float(self.rng.uniform(*self.pl.ball_x)), float(self.rng.uniform(*self.pl.ball_y))
            if math.hypot(x - r.x, y - r.y) >= self.m.ball_clearance:
                break
        sim.request(MoveBall(x, y))

    def after(self, sim: Simulation, step, reached: str | None) -> None:
        if reached == "goal" and self.m.replace_ball or "goal" in step.snapshot.events:
            self.place(sim)
        self.since = 0 if reached else self.since + 1
        if self.m.rescue_steps and self.since >= self.m.rescue_steps:
            b = sim.snapshot.ball or (0.0, 0.0)
            for _ in range(100):
                x, y = float(self.robot_rng.uniform(*self.pl.robot_x)), float(self.robot_rng.uniform(*self.pl.robot_y))
                if math.hypot(x - b[0], y - b[1]) >= self.pl.min_separation:
                    break
            sim.request(MoveRobot(x, y, float(self.robot_rng.uniform(-math.pi, math.pi))))
            self.since = 0
            self.rescues += 1


# -- the run -------------------------------------------------------------------------------------------------


def drive_run(scenario: Scenario, learner: str, steps: int, ctx: RunContext, tasks=None, trace_window=None,
              hierarchy=None, desc: str = "") -> dict:
    """One learner drives ``steps`` control steps of the navigation mission; per-step records."""
    sim = Simulation(scenario)
    (rng,) = seeded(sim.seed + 1, 1)
    agent = make_agent(scenario, rng, drive=learner, shadow=False, hierarchy=hierarchy, tasks=tasks)
    referee = Referee(scenario, sim.seed)
    step = sim.reset()
    agent.begin_trial(step)
    learned = np.zeros(steps, np.int8)
    reached: list[tuple[int, str]] = []
    trace: list[dict] = []
    t0 = time.perf_counter()
    start_trace = None
    with ctx.bar(steps, desc or f"{scenario.name}: {learner}") as bar:
        for i in range(steps):
            step = sim.step(agent.act(step))
            learned[i] = agent.learned_now[learner]
            if agent.just_reached is not None:
                reached.append((i + 1, agent.just_reached))
            referee.after(sim, step, agent.just_reached)
            if trace_window and learner == "hierarchy":
                if start_trace is None and agent.just_reached and i >= 3 * steps // 4:
                    start_trace = i
                if start_trace is not None and i < start_trace + trace_window:
                    trace.append(_trace(agent, i + 1))
            if ctx.recorder is not None:
                ctx.record(step, 0, agent.snapshot())
            for e in agent.new_events:
                if not isinstance(e, str):
                    ctx.event(agent.describe(e))
            bar.update()
    wall = time.perf_counter() - t0
    return {"learned": learned, "reached": reached, "trace": trace, "wall_s": wall, "agent": agent,
            "rescues": referee.rescues}


def _trace(agent: Ch5Agent, k: int) -> dict:
    h = agent.hierarchy
    layers = []
    for j, layer in enumerate(h.graph.layers):
        g = h.graph.g[j] if h.graph.g[j].size == layer.n_modules else np.zeros(layer.n_modules)
        d = h.decision
        active = None if d is None or d.active[j] is None else int(layer.ids[d.active[j]])
        layers.append({"ids": layer.ids.tolist(), "g": np.round(g, 4).tolist(), "active": active})
    return {"step": k, "task": agent.task.name, "learned": bool(agent.learned_now.get("hierarchy")),
            "layers": layers}


def trips_per_1000(reached: list[tuple[int, str]], steps: int, since: int = 0) -> float:
    """Round trips (a ball and a goal target reached) per 1,000 steps in (since, steps]."""
    n = sum(1 for s, _ in reached if s > since)
    return 1000.0 * n / 2.0 / max(steps - since, 1)


def summarise(run: dict, steps: int, window: int) -> dict:
    rates = following_rates(run["learned"], window)
    agent: Ch5Agent = run["agent"]
    lr = next(iter(agent.learners.values()))
    if lr.name == "hierarchy":
        modules = [layer.n_modules for layer in lr.graph.layers]
    else:
        modules = [lr.layer.n_modules]
    return {"steps_to_follow_90": steps_to(rates, 0.9), "following_last": float(rates[-1]) if rates.size else 0.0,
            "following_mean_last_quarter": float(rates[3 * steps // 4:].mean()) if rates.size else 0.0,
            "round_trips_per_1000": round(trips_per_1000(run["reached"], steps), 3),
            "round_trips_per_1000_last_quarter": round(trips_per_1000(run["reached"], steps, 3 * steps // 4), 3),
            "targets_reached": len(run["reached"]), "rescues": run["rescues"], "modules_per_layer": modules,
            "learner_wall_s": round(run["wall_s"], 2)}


def run(scenario: Scenario, ctx: RunContext) -> dict:
    steps = scenario.run.steps
    tasks = tasks_of(scenario)
    runs = {}
    for name in LEARNERS:
        runs[name] = drive_run(scenario, name, steps, ctx, tasks, scenario.trace.window)
        if name == "hierarchy":  # learner.npz: the layer graph at the end (ch5-shoot's experience)
            ctx.save_learner(runs[name]["agent"], scenario, {"steps": steps, "trials": 0}, phase="navigate")
    window = scenario.learner.window
    learners = {n: summarise(r, steps, window) for n, r in runs.items()}
    rows = _rows(runs, steps, window, scenario.trace.log_every)
    write_csv(ctx.out / "metrics.csv", rows)
    trace = runs["hierarchy"]["trace"]
    write_json(ctx.out / "activations.json", trace)
    _figures(scenario, runs, rows, trace, ctx)
    h, m = learners["hierarchy"]["steps_to_follow_90"], learners["monolithic"]["steps_to_follow_90"]
    return {"learners": learners, "steps": steps,
            "speedup_to_follow_90": (m / h) if h and m else None,
            "targets": {t.name: {k: [round(c.x, 4), round(c.y, 4)] for k, c in t.targets.items()}
                        for t in tasks[0]},
            "layers": _layers(runs["hierarchy"]["agent"]),
            "learner_file": {"path": str(ctx.out / "learner.npz"), "learner": "hierarchy",
                             "save_s": round(ctx.last_save_s, 3)}}


def _layers(agent: Ch5Agent) -> list[dict]:
    g = agent.hierarchy.graph
    return [{"name": s.name, "compose": "bottom" if s.bottom else s.compose, "inputs": [g.specs[i].name for i in
                                                                                        s.inputs],
             "modules": layer.n_modules, "states": layer.n_states, "actions": layer.n_actions}
            for s, layer in zip(g.specs, g.layers, strict=True)]


def _rows(runs: dict, steps: int, window: int, every: int) -> list[dict]:
    rates = {n: following_rates(r["learned"], window) for n, r in runs.items()}
    rows = []
    for i in range(every, steps + 1, every):
        row: dict[str, Any] = {"step": i}
        for n, r in runs.items():
            row[f"{n}_following"] = float(rates[n][i - 1])
            row[f"{n}_targets_reached"] = sum(1 for s, _ in r["reached"] if s <= i)
        rows.append(row)
    return rows


def _figures(scenario: Scenario, runs: dict, rows: list[dict], trace: list[dict], ctx: RunContext) -> None:
    plt = pyplot()
    fig, ax = plt.subplots(figsize=(7, 3.5))
    for n in runs:
        ax.plot([r["step"] for r in rows], [r[f"{n}_following"] for r in rows], label=n)
    ax.axhline(0.9, color="0.6", lw=0.8, ls="--")
    ax.set_ylim(-0.02, 1.02)
    ax.set_xlabel("step (30 ms)")
    ax.set_ylabel("learned policy following rate")
    ax.set_title(f"{scenario.name}: Fig. 5.12, learned policy following rate (last 100 steps)", fontsize=9)
    ax.legend()
    save_figure(fig, ctx.out / "fig5_12_following.png")
    agent: Ch5Agent = runs["hierarchy"]["agent"]
    plot_activations(plt, agent, trace, ctx, {"ball": "fig5_9_ball_layer.png", "goal": "fig5_10_goal_layer.png"},
                     "fig5_11_higher_layer.png", ("5.9", "5.10", "5.11"))


def plot_activations(plt, agent: Ch5Agent, trace: list[dict], ctx: RunContext, bottoms: dict[str, str],
                     higher: str, numbers: tuple[str, str, str]) -> None:
    """Figs. 5.9-5.11 (5.13, 5.14): each layer's goal state activations over the traced window, with the
    targets reached (vertical lines) and the active module (a bar on top)."""
    if not trace:
        return
    graph = agent.hierarchy.graph
    files: dict[int, tuple[str, str]] = {}
    for k, s in enumerate(graph.specs):
        obj = s.space.split("/")[-1] if s.bottom else None
        if s.bottom and obj in bottoms:
            files[k] = (bottoms[obj], numbers[0 if obj == "ball" else 1])
        elif not s.bottom and higher:
            files[k] = (higher if k == max(j for j, x in enumerate(graph.specs) if not x.bottom) else
                        higher.replace(".png", f"_{k}.png"), numbers[2])
    t = np.array([tr["step"] for tr in trace])
    for k, (name, num) in files.items():
        ids = trace[-1]["layers"][k]["ids"]
        fig, ax = plt.subplots(figsize=(9, 3.2))
        for mid in ids:
            col = [tr["layers"][k]["g"][tr["layers"][k]["ids"].index(mid)] if mid in tr["layers"][k]["ids"]
                   else np.nan for tr in trace]
            ax.plot(t, col, lw=0.9, label=f"module {mid}")
        for a, b in zip(trace, trace[1:], strict=False):
            if b["task"] != a["task"]:
                ax.axvline(b["step"], color="0.5", lw=0.8, ls=":")
                ax.text(b["step"], 1.12, f"-> {b['task']}", fontsize=7)
        act = [tr["layers"][k]["active"] for tr in trace]
        for i, a in enumerate(act):
            if a is not None:
                ax.plot([t[i], t[i] + 1], [1.05, 1.05], color="k", lw=3)
        ax.set_ylim(0, 1.2)
        ax.set_xlabel("step")
        ax.set_ylabel("goal state activation")
        ax.set_title(f"Fig. {num}: layer {graph.specs[k].name!r} (bar: a module of it is active)", fontsize=9)
        ax.legend(fontsize=6, ncol=5, loc="lower right")
        save_figure(fig, ctx.out / name)


def aggregate(summaries: list[dict], ctx: RunContext) -> dict:
    """Several seeds: the mean of each learner's numbers, and Fig. 5.12 as means with a band of one s.d."""
    return aggregate_learners(summaries, ctx, LEARNERS, "fig5_12_following.png", "Fig. 5.12")


def aggregate_learners(summaries: list[dict], ctx: RunContext, names: tuple[str, ...], fig: str,
                       title: str, x: str = "step") -> dict:
    """Each learner's numbers as means over the seeds (with their s.d. and each seed's value). A seed whose
    rate never reached 0.9 has ``steps_to_follow_90`` null: the mean is over the seeds that reached it, and
    ``steps_to_follow_90_censored_mean`` counts the others at their run's length (a lower bound)."""
    import csv

    out: dict[str, Any] = {"learners": {}}
    for n in names:
        vals = [s["learners"][n] for s in summaries]
        entry: dict[str, Any] = {}
        for key in vals[0]:
            xs = [v.get(key) for v in vals]
            nums = [x for x in xs if isinstance(x, (int, float)) and not isinstance(x, bool)]
            if nums and len(nums) == len([x for x in xs if x is not None]):
                entry[key] = float(np.mean(nums)) if nums else None
                entry[f"{key}_sd"] = float(np.std(nums, ddof=1)) if len(nums) > 1 else None
            entry[f"{key}_seeds"] = xs
        reached = [v for v in entry.get("steps_to_follow_90_seeds", []) if v is not None]
        entry["steps_to_follow_90_reached_by"] = f"{len(reached)} of {len(vals)} seeds"
        censored = [v.get("steps_to_follow_90") or v.get("steps") or s.get("steps") for v, s in zip(vals, summaries,
                                                                                                  strict=True)]
        if all(isinstance(c, (int, float)) for c in censored):
            entry["steps_to_follow_90_censored_mean"] = float(np.mean(censored))
        out["learners"][n] = entry
    metrics = []
    for s in summaries:
        p = ctx.out / f"seed-{s['seed']}" / "metrics.csv"
        if p.is_file():
            with open(p, newline="") as f:
                metrics.append(list(csv.DictReader(f)))
    if metrics and metrics[0]:
        n = min(len(m) for m in metrics)
        steps = np.array([float(r[x]) for r in metrics[0][:n]])
        plt = pyplot()
        fig_, ax = plt.subplots(figsize=(7, 3.5))
        for name in names:
            col = f"{name}_following"
            if col not in metrics[0][0]:
                continue
            y = np.array([[float(r[col]) for r in m[:n]] for m in metrics])
            mu, sd = y.mean(axis=0), y.std(axis=0)
            ax.plot(steps, mu, label=name)
            ax.fill_between(steps, np.clip(mu - sd, 0, 1), np.clip(mu + sd, 0, 1), alpha=0.2)
        ax.axhline(0.9, color="0.6", lw=0.8, ls="--")
        ax.set_ylim(-0.02, 1.02)
        ax.set_xlabel(x)
        ax.set_ylabel("learned policy following rate")
        ax.set_title(f"{title}: mean of {len(metrics)} seeds (band: 1 s.d.)", fontsize=9)
        ax.legend()
        save_figure(fig_, ctx.out / fig)
    return out
