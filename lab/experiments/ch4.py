"""ch4: the multi-layered learning system of chapter 4 builds its own hierarchy, then reaches a target (4.3).

Phase 1 (4.3.2): the robot, which sees only the goal, moves at random for ``[run] steps`` control steps
(240,000 x 30 ms = the thesis's two hours) while every module learns, goal states distribute themselves
and layers are stacked. Phase 2: the reaching task -- from ``[reach] starts`` seeded starts far from the
goal and facing away from it, reach the target situation read from the sensors with the robot in front of
the goal looking at it, within ``[reach] max_steps``; the learned system is not changed by the task.

Outputs: summary.json (modules_per_layer bottom first, steps, reach: success_rate / median_steps / starts,
coverage, wall_s), metrics.csv (modules per layer every ``[reach] log_every`` steps), modules_per_layer.png,
goal_states.png (Figs. 4.8, 4.9), goal_states_steps.png and goal_states.json (Figs. 4.12-4.38 at the
checkpoints), reach_activations.png and reach_activations.json (Fig. 4.10), reach_sequence.json
(Fig. 4.11), reach_trajectories.png, reach.csv.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass

import numpy as np

from lab.agent import SetTarget
from lab.config import Scenario, param
from lab.experiments.base import RunContext, draw_field, pyplot, save_figure, write_csv, write_json
from lab.learn.ch4 import Ch4Agent, Ch4Config, ExploreConfig
from lab.sim import Simulation, seeded
from lab.world.physics import Pose

BUDGET = "steps"
RESUMABLE = True  # lab run --resume continues the exploration from a learner file
AGENT_KIND = "ch4"  # the agent kind its learner files hold (Ch4Agent.name)

CHECKPOINTS = (1000, 2000, 3000, 4000, 5000, 6000, 7000, 8000, 9000, 10000, 20000, 30000, 40000, 50000,
               60000, 70000, 80000, 90000, 100000, 200000)


@dataclass(frozen=True)
class ReachConfig:
    """[reach]: the reaching task of 4.3.2 after the random exploration."""

    starts: int = param(50, "Seeded starts far from the goal, facing away from it.", lo=0, hi=100000)
    max_steps: int = param(600, "Control steps allowed per start.", lo=1, hi=1000000)
    start_x: tuple[float, float] = param((-2.2, -1.0), "Range of the start's x (m; the goal line is at "
                                         "+length/2).")
    start_y: tuple[float, float] = param((-1.2, 1.2), "Range of the start's y (m).")
    start_heading_deg: tuple[float, float] = param((135.0, 225.0), "Range of the start's heading (deg; 180 "
                                                   "faces away from the goal).")
    target_x: float = param(1.5, "Robot x where the target situation is read from the sensors (m).",
                            lo=-10.0, hi=10.0)
    target_y: float = param(0.0, "Robot y of the target (m).", lo=-10.0, hi=10.0)
    target_heading_deg: float = param(0.0, "Robot heading of the target (deg; 0 looks at the goal).",
                                      lo=-180.0, hi=180.0)
    target_first: bool = param(True, "Read the target situation before the exploration and give it to task "
                               "modules (5.5.1) that learn from the whole exploration; false: only at its end.")
    showcase: int = param(0, "Which start's activations are written as Figs. 4.10 and 4.11.", lo=0)
    log_every: int = param(1000, "Steps between rows of metrics.csv during the exploration.", lo=1)

    def check(self) -> str:
        for name in ("start_x", "start_y", "start_heading_deg"):
            lo, hi = getattr(self, name)
            if lo > hi:
                return f"{name} = [{lo}, {hi}]: the lower bound must not exceed the upper bound"
        return ""


SECTIONS = {"learner": Ch4Config, "explore": ExploreConfig, "reach": ReachConfig}


def make_agent(scenario: Scenario, rng: np.random.Generator) -> Ch4Agent:
    return Ch4Agent(scenario.learner, scenario.explore, rng)


def starts(cfg: ReachConfig, seed: int) -> list[Pose]:
    """The seeded far, facing-away start poses of the reaching task."""
    (rng,) = seeded(seed + 7, 1)
    return [Pose(float(rng.uniform(*cfg.start_x)), float(rng.uniform(*cfg.start_y)),
                 math.radians(float(rng.uniform(*cfg.start_heading_deg)))) for _ in range(cfg.starts)]


def bottom_goals(agent: Ch4Agent) -> list[dict]:
    """Where the bottom modules' goals are in the image spaces (for Figs. 4.8, 4.9, 4.12-4.38)."""
    out = []
    for sp in agent.snapshot().spaces:
        for mid, (x, y) in zip(sp.module_ids.tolist(), sp.goal_xy.tolist(), strict=True):
            out.append({"module": mid, "camera": sp.camera, "x": x, "y": y})
    return out


def coverage(agent: Ch4Agent, visits: np.ndarray) -> dict:
    """How well the bottom goals cover the visited representative states (a target of the issue): the
    Chebyshev distance in grid steps from each visited state to the nearest goal in the same image (1 step:
    the two can be neighbours of one situation), and the highest goal state activation there (the add
    rule of 4.2.4 adds a module where it is below add_below)."""
    bottom = agent.h.layers[0]
    visited = np.flatnonzero(visits > 0)
    if bottom.n_modules == 0 or visited.size == 0:
        return {"visited_states": int(visited.size), "max_grid_distance": None, "within_one_step": 0.0,
                "max_activation_min": 0.0}
    d = agent.space.grid_distance(visited[:, None], bottom.goals[None, :]).min(axis=1)
    finite = d[np.isfinite(d)]
    g = bottom.state_activations(visited).max(axis=0)
    return {"visited_states": int(visited.size),
            "max_grid_distance": float(finite.max()) if finite.size == d.size else None,
            "within_one_step": float(np.mean(d <= 1.0)),
            "uncovered_states": [int(i) for i in visited[d > 1.0]],
            "max_activation_min": float(g.min()), "max_activation_median": float(np.median(g))}


def run(scenario: Scenario, ctx: RunContext) -> dict:
    cfg: ReachConfig = scenario.reach
    steps = scenario.run.steps
    sim = Simulation(scenario)
    (agent_rng,) = seeded(sim.seed + 1, 1)
    agent = make_agent(scenario, agent_rng)
    # -- phase 1: random exploration, learning and self-organisation ---------------------------------------
    t0 = time.perf_counter()
    keep = {c for c in CHECKPOINTS if c <= steps} | {steps}
    if ctx.resume is not None:  # lab run --resume: the learner, its world and this loop's progress
        from lab.simstate import restore_simulation

        agent.restore(ctx.resume.agent)
        restore_simulation(sim, ctx.resume.world)
        prog = ctx.resume.run
        start, step = ctx.resume.steps, sim.last
        rows = [r for r in prog["rows"] if r["step"] % cfg.log_every == 0]
        checkpoints = {k: v for k, v in prog["checkpoints"].items() if k in keep}
        visits, counts = prog["visits"], prog["counts"]
        t0 -= prog["explore_s"]
    else:
        if cfg.target_first:
            step = sim.reset(robot=_target_pose(cfg))
            agent.begin_trial(step)
            agent.prepare_task(agent.obs)
        step = sim.reset()
        agent.begin_trial(step)
        start, rows, checkpoints = 0, [], {}
        visits = np.zeros(agent.space.n)
        counts = {"added": 0, "moved": 0, "deleted": 0}

    def save(i: int, phase: str) -> None:
        ctx.save_learner(agent, scenario, {"steps": i, "trials": 0}, sim=sim, phase=phase, run={
            "rows": rows, "checkpoints": checkpoints, "visits": visits, "counts": counts,
            "explore_s": time.perf_counter() - t0})

    with ctx.bar(steps, f"{scenario.name}: exploring", initial=start) as bar:
        for i in range(start + 1, steps + 1):
            step = sim.step(agent.act(step))
            s0 = agent.h.state[0]
            if s0 is not None:
                visits[s0.idx[s0.w > agent.cfg.neighbor]] += 1
            for e in agent.new_events:
                kind = getattr(e, "kind", None)
                if kind in counts:
                    counts[kind] += 1
                ctx.event(agent.describe(e))
            if ctx.recorder is not None:
                ctx.record(step, 0, _scalars(agent))
            if i % cfg.log_every == 0 or i == steps:
                rows.append({"step": i, **{f"layer{k}_modules": m for k, m in enumerate(agent.modules_per_layer())},
                             **counts})
            if i in keep:
                checkpoints[i] = bottom_goals(agent)
            bar.update()
            if i < steps and ctx.checkpoint_due(i):
                save(i, "explore")
    # the learner file: the learned system at the end of the exploration (the reaching task below does not
    # change it; `lab run --resume` continues the exploration from here, `lab serve --load` opens it)
    save(steps, "explore")
    explore_s = time.perf_counter() - t0
    modules = agent.modules_per_layer()
    cover = coverage(agent, visits)  # every state that was ever a neighbour of the situation
    experienced = agent.h.layers[0].visits >= agent.cfg.min_visits  # the states a goal may go to
    cover_experienced = coverage(agent, experienced.astype(float))
    # -- phase 2: the reaching task -------------------------------------------------------------------------
    t1 = time.perf_counter()
    reach = _reach(scenario, sim, agent, ctx)
    reach_s = time.perf_counter() - t1
    write_csv(ctx.out / "metrics.csv", rows)
    write_json(ctx.out / "goal_states.json", {str(k): v for k, v in sorted(checkpoints.items())})
    _figures(scenario, agent, rows, checkpoints, visits, reach, ctx)
    layers = [{"modules": layer.n_modules, "states": layer.n_states, "actions": layer.n_actions}
              for layer in agent.h.layers]
    return {"modules_per_layer": modules, "steps": steps, "thesis_modules_per_layer": [40, 15, 4, 1],
            "reach": {k: reach[k] for k in ("success_rate", "median_steps", "starts", "reached", "criterion",
                                            "readings", "target_state", "target_module_goal", "end_pose",
                                            "random_walk_share")},
            "coverage": cover, "coverage_experienced": cover_experienced, "layers": layers, "events": counts,
            "explore_wall_s": round(explore_s, 2), "reach_wall_s": round(reach_s, 2),
            "learner_file": learner_file_summary(ctx)}


def learner_file_summary(ctx: RunContext) -> dict:
    """The learner file written: its size and how long the writes took (the last one alone, and all)."""
    from lab.learnerfile import FILE_NAME

    path = ctx.out / FILE_NAME
    return {"path": str(path), "bytes": path.stat().st_size if path.exists() else None, "saves": ctx.saves,
            "last_save_s": round(ctx.last_save_s, 3), "save_s_total": round(ctx.save_s, 3)}


def _scalars(agent: Ch4Agent) -> dict:
    out: dict = {f"layer{k}/modules": m for k, m in enumerate(agent.modules_per_layer())}
    d = agent.strategy.last if agent.strategy.target is not None else None
    if d is not None:
        for k, a in enumerate(d.active):
            out[f"layer{k}/active"] = -1 if a is None else int(agent.h.layers[k].ids[a])
    return out


def _target_pose(cfg: ReachConfig) -> Pose:
    return Pose(cfg.target_x, cfg.target_y, math.radians(cfg.target_heading_deg))


def _end_pose(cfg: ReachConfig, reached: list[dict]) -> dict | None:
    """Where the robots stood when they reached the target situation (a check that "reached" means in front
    of the goal looking at it): distance from the target position (m) and heading error (deg), median and
    largest, and the largest distance from the field's centre line (m; the posts are at +-goal_width / 2)."""
    if not reached:
        return None
    d = np.array([math.hypot(r["end_x"] - cfg.target_x, r["end_y"] - cfg.target_y) for r in reached])
    h = np.array([abs((r["end_heading_deg"] - cfg.target_heading_deg + 180.0) % 360.0 - 180.0) for r in reached])
    y = np.array([abs(r["end_y"]) for r in reached])
    return {"distance_m_median": round(float(np.median(d)), 3), "distance_m_max": round(float(d.max()), 3),
            "end_abs_y_max": round(float(y.max()), 3),
            "heading_err_deg_median": round(float(np.median(h)), 1), "heading_err_deg_max": round(float(h.max()), 1)}


def _reach(scenario: Scenario, sim: Simulation, agent: Ch4Agent, ctx: RunContext) -> dict:
    cfg: ReachConfig = scenario.reach
    step = sim.reset(robot=_target_pose(cfg))
    agent.begin_trial(step)
    agent.handle(SetTarget(from_current=True))
    sim.is_reached = agent.is_reached
    results, paths, showcase = [], [], None
    with ctx.bar(cfg.starts, f"{scenario.name}: reaching", unit="start") as bar:
        for n, pose in enumerate(starts(cfg, sim.seed)):
            step = sim.reset(robot=pose)
            agent.begin_trial(step)
            trace: list[dict] = []
            path = [(pose.x, pose.y)]
            k = walked = 0
            first = {"state": None, "module": None}  # first step each reading of "reached" held
            while not (step.outcome.done or k >= cfg.max_steps or agent.is_reached(step.percept)):
                step = sim.step(agent.act(step))
                k += 1
                walked += int(agent.walked)  # no learned action: the random walk moved
                for key, hit in agent.reached_now(agent.observe(step.percept)).items():
                    if hit and first[key] is None:
                        first[key] = k
                path.append((step.snapshot.robot.x, step.snapshot.robot.y))
                if n == cfg.showcase:
                    trace.append(_trace(agent, k))
                if ctx.recorder is not None:
                    ctx.record(step, n + 1, _scalars(agent))
            ok = agent.is_reached(step.percept)
            end = step.snapshot.robot
            results.append({"start": n, "x": pose.x, "y": pose.y, "heading_deg": math.degrees(pose.heading),
                            "reached": int(ok), "steps": k, "no_action_steps": walked,
                            "state_reached_at": first["state"],
                            "module_goal_reached_at": first["module"], "end_x": round(end.x, 4),
                            "end_y": round(end.y, 4), "end_heading_deg": round(math.degrees(end.heading), 2)})
            ctx.event(f"reach start {n}: {'reached' if ok else 'not reached'} after {k} steps")
            paths.append((np.array(path), ok))
            if n == cfg.showcase:
                showcase = trace
            bar.update()
    write_csv(ctx.out / "reach.csv", results)
    ok_steps = [r["steps"] for r in results if r["reached"]]
    n = len(results)
    readings = {}
    for key, col in (("state", "state_reached_at"), ("module", "module_goal_reached_at")):
        hits = [r[col] for r in results if r[col] is not None]
        readings[key] = {"success_rate": len(hits) / n if n else None,
                         "median_steps": float(np.median(hits)) if hits else None}
    states = agent.target_states()
    return {"success_rate": len(ok_steps) / n if n else None,
            "end_pose": _end_pose(cfg, [r for r in results if r["reached"]]),
            "median_steps": float(np.median(ok_steps)) if ok_steps else None, "starts": n,
            "reached": len(ok_steps), "criterion": agent.cfg.reached, "readings": readings,
            "random_walk_share": round(sum(r["no_action_steps"] for r in results)
                                       / max(sum(r["steps"] for r in results), 1), 4),
            "target_state": agent.describe_state(0, states["state"]),
            "target_module_goal": agent.describe_state(0, states["module"]),
            "paths": paths, "showcase": showcase or []}


def _trace(agent: Ch4Agent, k: int) -> dict:
    d = agent.strategy.last
    layers = []
    for j, layer in enumerate(agent.h.layers):
        g = agent.h.g[j] if agent.h.g[j].size == layer.n_modules else np.zeros(layer.n_modules)
        active = None if d is None or d.active[j] is None else int(layer.ids[d.active[j]])
        layers.append({"ids": layer.ids.tolist(), "g": np.round(g, 4).tolist(), "active": active})
    chain = [] if d is None else [{"layer": e.layer, "module": e.module, "q": round(e.q, 4),
                                   "activated": e.activated, "held": e.held} for e in d.chain]
    return {"step": k, "layers": layers, "chain": chain}


def _sequence(trace: list[dict]) -> list[list[dict]]:
    """Fig. 4.11: per layer, the activated modules in order with the steps they were active."""
    n = len(trace[0]["layers"]) if trace else 0
    out: list[list[dict]] = [[] for _ in range(n)]
    for t in trace:
        for j, lay in enumerate(t["layers"]):
            a = lay["active"]
            seq = out[j]
            if a is None:
                continue
            if seq and seq[-1]["module"] == a and seq[-1]["to"] == t["step"] - 1:
                seq[-1]["to"] = t["step"]
            else:
                seq.append({"module": a, "from": t["step"], "to": t["step"]})
    return out


def _figures(scenario: Scenario, agent: Ch4Agent, rows: list[dict], checkpoints: dict, visits: np.ndarray,
             reach: dict, ctx: RunContext) -> None:
    plt = pyplot()
    # modules per layer over time
    fig, ax = plt.subplots(figsize=(7, 3.5))
    n_layers = max(len([k for k in r if k.endswith("_modules")]) for r in rows) if rows else 0
    for k in range(n_layers):
        ax.plot([r["step"] for r in rows], [r.get(f"layer{k}_modules", np.nan) for r in rows], label=f"layer {k}")
    ax.set_xlabel("step (30 ms)")
    ax.set_ylabel("learning modules")
    ax.set_title(f"{scenario.name}: modules per layer (thesis: 40 / 15 / 4 / 1)")
    ax.legend()
    save_figure(fig, ctx.out / "modules_per_layer.png")
    # the bottom goal states over each image space (Figs. 4.8, 4.9)
    parts = agent.space.parts
    final = max(checkpoints)
    fig, axes = plt.subplots(1, len(parts), figsize=(4.2 * len(parts), 4), squeeze=False)
    for j, p in enumerate(parts):
        _goal_panel(axes[0][j], p, checkpoints[final], visits[agent.space.offsets[j]:agent.space.offsets[j] + p.n],
                    labels=True)
        axes[0][j].set_title(f"{p.camera} image: {sum(g['camera'] == p.camera for g in checkpoints[final])} "
                             f"bottom modules (step {final})", fontsize=9)
    save_figure(fig, ctx.out / "goal_states.png")
    # the same at the checkpoints (Figs. 4.12-4.38)
    keys = sorted(checkpoints)
    cols = 5
    rows_n = math.ceil(len(keys) / cols)
    fig, axes = plt.subplots(rows_n * len(parts), cols, figsize=(2.4 * cols, 2.3 * rows_n * len(parts)),
                             squeeze=False)
    for n, key in enumerate(keys):
        r, c = divmod(n, cols)
        for j, p in enumerate(parts):
            ax = axes[r * len(parts) + j][c]
            _goal_panel(ax, p, checkpoints[key], None, labels=False)
            ax.set_title(f"{key} steps: {p.camera}", fontsize=7)
    for n in range(len(keys), rows_n * cols):
        r, c = divmod(n, cols)
        for j in range(len(parts)):
            axes[r * len(parts) + j][c].axis("off")
    save_figure(fig, ctx.out / "goal_states_steps.png")
    # the reaching task
    fig, ax = plt.subplots(figsize=(7, 5))
    draw_field(ax, scenario.field)
    for path, ok in reach["paths"][:20]:
        ax.plot(path[:, 0], path[:, 1], lw=0.9, color="tab:green" if ok else "tab:red")
        ax.plot(path[0, 0], path[0, 1], "k.", ms=4)
    cfg = scenario.reach
    ax.plot(cfg.target_x, cfg.target_y, "b*", ms=12)
    ax.set_title(f"reaching: {reach['reached']}/{reach['starts']} starts reached the target (first 20 shown)")
    save_figure(fig, ctx.out / "reach_trajectories.png")
    trace = reach["showcase"]
    write_json(ctx.out / "reach_activations.json", trace)
    write_json(ctx.out / "reach_sequence.json", {"showcase_start": cfg.showcase,
                                                  "layers": _sequence(trace)})
    if trace:
        n = len(trace[-1]["layers"])
        fig, axes = plt.subplots(n, 1, figsize=(9, 2.4 * n), sharex=True, squeeze=False)
        t = [tr["step"] for tr in trace]
        for j in range(n):
            ax = axes[n - 1 - j][0]
            ids = trace[-1]["layers"][j]["ids"]
            g = np.array([tr["layers"][j]["g"] for tr in trace])
            for col in range(g.shape[1]):
                ax.plot(t, g[:, col], lw=0.8)
            seq = _sequence(trace)[j]
            for s in seq:
                ax.plot([s["from"], s["to"]], [1.08, 1.08], lw=4, color="k")
                col = ids.index(s["module"]) if s["module"] in ids else None
                if col is not None:
                    ax.text(s["from"], 1.12, str(s["module"]), fontsize=7)
            ax.set_ylim(0, 1.25)
            ax.set_ylabel(f"layer {j} g")
        axes[-1][0].set_xlabel("step")
        axes[0][0].set_title(f"Fig. 4.10: goal state activations (lines) and behavior activations (bars), "
                             f"start {cfg.showcase}", fontsize=9)
        save_figure(fig, ctx.out / "reach_activations.png")


def _goal_panel(ax, part, goals: list[dict], visits: np.ndarray | None, labels: bool) -> None:
    if visits is not None:
        grid = visits[:part.nx * part.ny].reshape(part.ny, part.nx)
        ax.imshow(np.log1p(grid), extent=(-0.5 / (part.nx - 1), 1 + 0.5 / (part.nx - 1),
                                          1 + 0.5 / (part.ny - 1), -0.5 / (part.ny - 1)),
                  cmap="Greys", alpha=0.5)
    pts = [g for g in goals if g["camera"] == part.camera]
    ax.scatter([g["x"] for g in pts], [g["y"] for g in pts], s=18, c="tab:red")
    if labels:
        for g in pts:
            ax.annotate(str(g["module"]), (g["x"], g["y"]), fontsize=7, xytext=(2, 2), textcoords="offset points")
    ax.set_xlim(-0.08, 1.08)
    ax.set_ylim(1.08, -0.08)
    ax.set_aspect("equal")
    ax.set_xticks([0, 0.5, 1])
    ax.set_yticks([0, 0.5, 1])
    ax.tick_params(labelsize=6)


def aggregate(summaries: list[dict], ctx: RunContext) -> dict:
    """Several seeds: the mean success rate and the modules per layer of each seed."""
    rates = [s["reach"]["success_rate"] for s in summaries if s["reach"]["success_rate"] is not None]
    return {"success_rate_mean": float(np.mean(rates)) if rates else None,
            "modules_per_layer": [s["modules_per_layer"] for s in summaries]}



# keys that change only the reaching task (phase 2), not what the exploration learns
REACH_ONLY_KEYS = frozenset({"learner.handle_threshold", "learner.stall_steps", "learner.commit",
                             "learner.able_commands", "learner.escalate_unable", "learner.command_floor",
                             "learner.no_return",
                             "learner.epsilon", "learner.reached"}) \
    | {f"reach.{k}" for k in ("starts", "max_steps", "start_x", "start_y", "start_heading_deg", "showcase")}


def reach_again(folder, overrides=(), out=None, progress: bool = False) -> dict:
    """The reaching task (phase 2) again on the learner a finished ``lab run`` saved at the end of its
    exploration, with keys that change only the reaching (:data:`REACH_ONLY_KEYS`) overridden: the same
    numbers as a whole run with those keys, without the exploration (the file holds the learner and its
    world). Writes ``out/reach.csv``, ``out/reach_summary.json`` and ``out/reach_activations.json`` (the trace of
    start ``[reach] showcase``); returns the summary."""
    from pathlib import Path

    from lab.config import parse_override
    from lab.errors import UserError
    from lab.learnerfile import read_learner, scenario_of
    from lab.simstate import restore_simulation

    f = read_learner(folder, expect_kind=AGENT_KIND)
    m = f.manifest
    if m.get("phase") != "explore" or f.steps != m["scenario"]["config"]["run"]["steps"]:
        raise UserError(f"learner file {f.path}: not at the end of its run's exploration")
    changes = {}
    for text in overrides:
        section, key, value = parse_override(text)
        if f"{section}.{key}" not in REACH_ONLY_KEYS:
            raise UserError(f"--set {text!r}: {section}.{key} changes the exploration; allowed: "
                            + ", ".join(sorted(REACH_ONLY_KEYS)))
        changes[f"{section}.{key}"] = value
    scenario = scenario_of(m, changes)
    out = Path(out) if out is not None else Path(folder)
    out.mkdir(parents=True, exist_ok=True)
    sim = Simulation(scenario)
    (agent_rng,) = seeded(sim.seed + 1, 1)
    agent = make_agent(scenario, agent_rng)
    agent.restore(f.agent)
    if "learner.epsilon" in changes:  # the file holds the agent's live exploration rate; the override wins
        agent.epsilon = scenario.learner.epsilon
    restore_simulation(sim, f.world)
    ctx = RunContext(out, progress=progress)
    reach = _reach(scenario, sim, agent, ctx)
    summary = {"scenario": scenario.name, "seed": scenario.run.seed, "learner_file": str(f.path),
               "overrides": changes, "modules_per_layer": agent.modules_per_layer(),
               "reach": {k: reach[k] for k in ("success_rate", "median_steps", "starts", "reached", "criterion",
                                               "end_pose", "random_walk_share")}}
    write_json(out / "reach_summary.json", summary)
    write_json(out / "reach_activations.json", reach["showcase"])  # the trace of start [reach] showcase
    return summary


if __name__ == "__main__":  # python -m lab.experiments.ch4 RUN_DIR [--set learner.KEY=V]... [--out DIR]
    import argparse
    import sys

    from lab.errors import UserError

    ap = argparse.ArgumentParser(prog="python -m lab.experiments.ch4",
                                 description="The reaching task again on a finished ch4 run's learner file.")
    ap.add_argument("folder")
    ap.add_argument("--set", dest="overrides", action="append", default=[], metavar="SECTION.KEY=VALUE")
    ap.add_argument("--out")
    a = ap.parse_args()
    try:
        s = reach_again(a.folder, a.overrides, a.out)
    except UserError as e:
        print(f"error: {e}", file=sys.stderr)
        sys.exit(2)
    r = s["reach"]
    print(f"{a.folder} {' '.join(a.overrides)}: reached {r['reached']} of {r['starts']}, median "
          f"{r['median_steps']}, modules {s['modules_per_layer']}")
