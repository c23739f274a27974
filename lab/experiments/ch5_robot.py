"""ch5-robot: the real robot's hierarchy of 5.6 (Fig. 5.18) on both cameras, Table 5.1, and shooting.

Learning stage (5.6.2: "the robot moved at random in the environment for about two hours"): ``[run] steps``
control steps of random representative actions (chapter 4's random walk, ``[explore]``) while every module of
every layer learns and the modules self-distribute their goal states (chapter 4); the ball is put at a seeded
random place when it is scored and every ``[shooting] ball_every`` steps (a ball pushed into a corner would
otherwise stay there for the rest of the two hours). The shooting task's modules (5.5.1) are given before the
stage and learn with the others, as ``ch4-navigate``'s ``target_first`` does.

Task stage: shooting from ``[shooting] starts`` seeded starts (5.6.2: "the robot is located far from the goal,
faced opposite direction to it. The ball was located between the robot and the goal"), the learned system not
changed by the task. The target situation is read from the sensors with the robot pushing the ball into the
goal: the ball and the goal at the centre bottom of the perspective image (5.6.1), a target in two bottom
spaces, so the strategy of 5.4 starts at "ball pers. x goal pers." and goes on to "ball x goal" (Fig. 5.21).

Outputs: summary.json (``table_5_1`` and ``table_5_2`` with their rows and ``total``, ``memory_ratio``,
``modules_per_layer``, ``shoot``: ``success_rate``, ``median_steps``, ``starts``, which layer was in control;
``initial_controller``: the initial controller alone from the same starts, the reference; ``explore_wall_s``),
table_5_1.csv, table_5_2.csv, metrics.csv (modules per layer during the learning stage),
modules_per_layer.png, shoot.csv, fig5_20_activations.png and .json (goal state and behavior activations of the
first three levels over one shot), fig5_21_sequence.png and .json (the activated modules and the commands
sent down), shoot_trajectories.png, learner.npz (the graph after the learning stage).
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass
from typing import Any

import numpy as np

from lab.config import Scenario, param
from lab.experiments import ch5
from lab.experiments.base import RunContext, draw_field, pyplot, save_figure, write_csv, write_json
from lab.learn.ch4 import ExploreConfig, GridWalk
from lab.learn.ch5 import Ch5Agent, Ch5Task
from lab.learn.graph import LayerGraph
from lab.sim import Simulation, seeded
from lab.world.commands import MoveBall
from lab.world.physics import Pose

BUDGET = "steps"
AGENT_KIND = "ch5"
THESIS_BOTTOM_MODULES = {"ball pers.": 25, "ball omni.": 18, "goal pers.": 24, "goal omni.": 23}
THESIS_TABLE_5_1_TOTAL = {"modules": 193, "memory": 2465073}


@dataclass(frozen=True)
class ShootingConfig:
    """[shooting]: the task stage of 5.6.2 and the ball during the learning stage."""

    starts: int = param(50, "Seeded shooting starts.", lo=0, hi=100000)
    only: tuple[int, int] = param((0, 0), "Run only the starts first..last-1 of the seeded ones (to share a task "
                                  "stage among processes; (0, 0): all).", lo=0, hi=100000)
    max_steps: int = param(1500, "Control steps allowed per start (1,500 x 30 ms = 45 s).", lo=1, hi=1000000)
    robot_x: tuple[float, float] = param((-1.25, -0.85), "Range of the start's x (m; the goal line is at "
                                         "+length/2): far from the goal.")
    robot_y: tuple[float, float] = param((-0.6, 0.6), "Range of the start's y (m).")
    heading_deg: tuple[float, float] = param((150.0, 210.0), "Range of the start's heading (deg; 180 faces "
                                             "away from the goal).")
    ball_ahead: tuple[float, float] = param((0.5, 0.9), "The ball is this far from the robot towards the goal's "
                                            "centre (m): between the robot and the goal.")
    handover: bool = param(False, "Where no module can handle the situation, the initial controller of 5.5.2 "
                           "acts (true) or the strategy's fallback, the top's nearest module (false; where "
                           "its chain of command ends without a state there is no learned action, and the "
                           "initial controller drives either way: in_control_share counts those steps).")
    showcase: int = param(-1, "Which start is shown as Figs. 5.20 and 5.21 (-1: the first that scores).",
                          lo=-1)
    ball_every: int = param(3000, "Learning stage: control steps between seeded re-placements of the ball "
                            "(0: only when it is scored).", lo=0)
    ball_clearance: float = param(0.5, "A re-placed ball is at least this far from the robot (m).", lo=0.0,
                                  hi=10.0)
    log_every: int = param(1000, "Steps between rows of metrics.csv during the learning stage.", lo=1)
    learner: str = param("", "A ch5-robot run folder (or its learner.npz) whose learned graph the task stage uses "
                         "('{seed}' replaced by this run's seed): the learning stage is skipped. Empty: learn here.")

    def check(self) -> str:
        if self.only[0] > self.only[1]:
            return f"only = [{self.only[0]}, {self.only[1]}]: the first start must not come after the last"
        for name in ("robot_x", "robot_y", "heading_deg", "ball_ahead"):
            lo, hi = getattr(self, name)
            if lo > hi:
                return f"{name} = [{lo}, {hi}]: the lower bound must not exceed the upper bound"
        return ""


SECTIONS = {**{k: v for k, v in ch5.SECTIONS.items() if k != "trace"}, "explore": ExploreConfig,
            "shooting": ShootingConfig}


# -- the tasks -------------------------------------------------------------------------------------------------


def shoot_task(scenario: Scenario) -> Ch5Task:
    """5.6.1: the target read with the robot pushing the ball into the goal -- the ball and the goal at the centre
    bottom of the *perspective* image (its two spaces; the omnidirectional ones are not part of the target)."""
    obs = ch5.read_targets(scenario)["shoot"]
    targets = {k: c for k, c in obs.items() if k.startswith("perspective/")}
    missing = [k for k, c in targets.items() if not c.seen]
    if missing or not targets:
        from lab.errors import UserError

        raise UserError(f"[mission]: the shooting target is not in view of {', '.join(missing) or 'perspective'} "
                        f"where it is read (ball_ahead = {scenario.mission.ball_ahead})")
    return Ch5Task("shoot", targets)


def task_agent(scenario: Scenario, rng: np.random.Generator) -> Ch5Agent:
    """The layer graph with the shooting task; the handover as ``[shooting] handover``."""
    agent = ch5.make_agent(scenario, rng, drive="hierarchy", shadow=False, tasks=([shoot_task(scenario)], ["shoot"]))
    agent.handover = scenario.shooting.handover
    return agent


def make_agent(scenario: Scenario, rng: np.random.Generator) -> Ch5Agent:
    """`lab serve`: the learning stage's random motion drives until a target is set (the task stage)."""
    agent = task_agent(scenario, rng)
    (walk_rng,) = seeded(int(rng.integers(2 ** 31)), 1)
    agent.walk = GridWalk(scenario.explore, agent.torques, walk_rng)
    return agent


def starts(scenario: Scenario, seed: int) -> list[tuple[Pose, tuple[float, float]]]:
    """The seeded starts: the robot far from the goal facing away, the ball between it and the goal."""
    cfg: ShootingConfig = scenario.shooting
    (rng,) = seeded(seed + 7, 1)
    gx = scenario.field.length / 2
    out = []
    for _ in range(cfg.starts):
        x, y = float(rng.uniform(*cfg.robot_x)), float(rng.uniform(*cfg.robot_y))
        h = math.radians(float(rng.uniform(*cfg.heading_deg)))
        d = float(rng.uniform(*cfg.ball_ahead))
        dx, dy = gx - x, -y
        n = math.hypot(dx, dy)
        out.append((Pose(x, y, h), (x + d * dx / n, y + d * dy / n)))
    return out


# -- Tables 5.1 and 5.2 ------------------------------------------------------------------------------------------


def table_5_1(graph: LayerGraph) -> dict[str, Any]:
    """Table 5.1 from the live arrays: per layer its states (A), actions (B), Q table size C = A x B, modules D
    and memory, the size of the layer's Q array (modules x states x actions, = C x D), and the total."""
    rows = []
    for k, (spec, layer) in enumerate(zip(graph.specs, graph.layers, strict=True)):
        rows.append({"level": graph.level(k) + 1, "layer": spec.name,
                     "compose": "bottom" if spec.bottom else spec.compose, "states": layer.n_states,
                     "actions": layer.n_actions, "q_table_size": layer.n_states * layer.n_actions,
                     "modules": layer.n_modules, "memory": int(layer.Q.size)})
    total = {"modules": sum(r["modules"] for r in rows), "memory": sum(r["memory"] for r in rows)}
    return {"rows": rows, "total": total}


def table_5_2(spaces: dict[str, list[int]], n_actions: int, per_module: int = 10) -> dict[str, Any]:
    """Table 5.2 by the thesis's own rule for a monolithic system: the bottom states are the product of the
    objects' spaces, each object's cameras side by side (the thesis's 207,936 = (231 + 225) x (231 + 225)), with
    the wheel actions; "the system would assign about 1/10 learning modules than the number of states"; each
    higher layer's states and actions are the modules below it, until a layer of one module."""
    states = int(np.prod([sum(v) for v in spaces.values()]))
    actions = n_actions
    rows = []
    level = 1
    while True:
        modules = max(1, int(round(states / per_module)))
        q = states * actions
        rows.append({"level": level, "layer": "full state-action", "states": states, "actions": actions,
                     "q_table_size": q, "modules": modules, "memory": q * modules})
        if modules <= 1:
            break
        states = actions = modules
        level += 1
    return {"rows": rows, "total": {"modules": sum(r["modules"] for r in rows),
                                    "memory": sum(r["memory"] for r in rows)},
            "rule": "bottom states = the product over the objects of the sum of their cameras' spaces; modules = "
                    f"states / {per_module}; a higher layer's states and actions = the modules below"}


def monolithic_spaces(graph: LayerGraph) -> dict[str, list[int]]:
    """The bottom layers' sizes grouped by object (for Table 5.2's rule)."""
    out: dict[str, list[int]] = {}
    for b in graph.bottoms:
        obj = graph.specs[b].space.split("/")[-1]
        out.setdefault(obj, []).append(graph.layers[b].n_states)
    return out


# -- the learning stage ------------------------------------------------------------------------------------------


class BallKeeper:
    """The learning stage's ball: put at a seeded random place when scored and every ``ball_every`` steps."""

    def __init__(self, scenario: Scenario, seed: int):
        (self.rng,) = seeded(seed + 13, 1)
        self.pl, self.cfg = scenario.placement, scenario.shooting
        self.placed = 0

    def after(self, sim: Simulation, step, i: int) -> None:
        if "goal" in step.snapshot.events or (self.cfg.ball_every and i % self.cfg.ball_every == 0):
            r = sim.snapshot.robot
            for _ in range(100):
                x, y = float(self.rng.uniform(*self.pl.ball_x)), float(self.rng.uniform(*self.pl.ball_y))
                if math.hypot(x - r.x, y - r.y) >= self.cfg.ball_clearance:
                    break
            sim.request(MoveBall(x, y))
            self.placed += 1


def learn(scenario: Scenario, sim: Simulation, agent: Ch5Agent, steps: int, ctx: RunContext,
          desc: str = "", reset: bool = True) -> dict[str, Any]:
    """The learning stage: random motion; every module learns and self-distributes. Returns its records."""
    (walk_rng,) = seeded(sim.seed + 3, 1)
    agent.walk = GridWalk(scenario.explore, agent.torques, walk_rng)
    agent.learning = True
    keeper = BallKeeper(scenario, sim.seed)
    graph = agent.hierarchy.graph
    step = sim.reset() if reset or sim.last is None else sim.last
    if reset:
        agent.begin_trial(step)
    counts = {"added": 0, "moved": 0, "deleted": 0}
    rows: list[dict] = []
    every = scenario.shooting.log_every
    t0 = time.perf_counter()
    with ctx.bar(steps, desc or f"{scenario.name}: learning stage") as bar:
        for i in range(1, steps + 1):
            step = sim.step(agent.act(step))
            keeper.after(sim, step, i)
            for e in agent.new_events:
                kind = getattr(e, "kind", None)
                if kind in counts:
                    counts[kind] += 1
                ctx.event(agent.describe(e))
            if ctx.recorder is not None:
                ctx.record(step, 0, _scalars(agent))
            if i % every == 0 or i == steps:
                rows.append({"step": i, **{f"{s.name}_modules": layer.n_modules
                                          for s, layer in zip(graph.specs, graph.layers, strict=True)}, **counts})
            bar.update()
    agent.walk = None
    return {"wall_s": time.perf_counter() - t0, "rows": rows, "events": counts, "balls_placed": keeper.placed}


def loaded(scenario: Scenario, agent: Ch5Agent) -> dict[str, Any]:
    """``[shooting] learner``: the learned graph of a saved ch5-robot run (its learning stage's records)."""
    from lab.learnerfile import read_learner

    path = scenario.shooting.learner.replace("{seed}", str(scenario.run.seed))
    f = read_learner(path, expect_kind=AGENT_KIND)
    agent.restore(f.agent)
    m = f.manifest
    prev = f.path.parent / "summary.json"
    old: dict[str, Any] = {}
    if prev.is_file():
        import json

        old = json.loads(prev.read_text())
    return {"wall_s": old.get("explore_wall_s"), "rows": [], "events": old.get("learning_events", {}),
            "balls_placed": old.get("balls_placed"), "steps": int(m.get("steps") or 0),
            "source": f"loaded from {f.path} (saved by {m['scenario']['name']}, seed {m['seed']})"}


def _scalars(agent: Ch5Agent) -> dict:
    g = agent.hierarchy.graph
    return {f"layer{k}/modules": layer.n_modules for k, layer in enumerate(g.layers)}


# -- the task stage ----------------------------------------------------------------------------------------------


def _todo(scenario: Scenario, seed: int) -> list[tuple[int, tuple[Pose, tuple[float, float]]]]:
    """The task stage's numbered starts, ``[shooting] only`` applied."""
    todo = list(enumerate(starts(scenario, seed)))
    only = scenario.shooting.only
    return todo if only == (0, 0) else todo[only[0]:only[1]]


def shoot(scenario: Scenario, sim: Simulation, agent: Ch5Agent, ctx: RunContext) -> dict[str, Any]:
    """The task stage: from each start, the strategy of 5.4 for the shooting target; the system does not learn."""
    cfg: ShootingConfig = scenario.shooting
    agent.learning = False
    agent.handover = cfg.handover
    graph = agent.hierarchy.graph
    results, paths, traces = [], [], {}
    control_all: dict[str, int] = {}
    todo = _todo(scenario, sim.seed)
    partial = ctx.out / "shoot_partial.csv"
    with ctx.bar(len(todo), f"{scenario.name}: shooting", unit="start") as bar:
        for n, (pose, ball) in todo:
            step = sim.reset(robot=pose, ball=ball)
            agent.begin_trial(step)
            k, path, trace = 0, [(pose.x, pose.y)], []
            control: dict[str, int] = {}
            learned = 0
            while not step.outcome.done and k < cfg.max_steps:
                step = sim.step(agent.act(step))
                k += 1
                path.append((step.snapshot.robot.x, step.snapshot.robot.y))
                d = agent.hierarchy.decision
                top = graph.specs[d.command[0]].name if d is not None and d.command else "none"
                if agent.learned_now["hierarchy"]:
                    who = top
                elif agent.by_initial:  # no module could handle it (handover), or the chain had no action
                    who = "initial controller" if cfg.handover else "initial controller (no action)"
                else:  # no module could handle the situation: the strategy's fallback acted
                    who = f"{top} (fallback)"
                control[who] = control.get(who, 0) + 1
                learned += int(agent.learned_now["hierarchy"])
                trace.append(_trace(agent, k))
                if ctx.recorder is not None:
                    ctx.record(step, n + 1, _scalars(agent))
            result = step.outcome.result if step.outcome.done else "timeout"
            ok = result == "goal"
            for who, c in control.items():
                control_all[who] = control_all.get(who, 0) + c
            results.append({"start": n, "x": round(pose.x, 3), "y": round(pose.y, 3),
                            "heading_deg": round(math.degrees(pose.heading), 1), "ball_x": round(ball[0], 3),
                            "ball_y": round(ball[1], 3), "result": result, "scored": int(ok), "steps": k,
                            "able_share": round(learned / max(k, 1), 3),
                            "in_control": max(control, key=control.get) if control else "none"})
            ctx.event(f"shooting start {n}: {result} after {k} steps")
            write_csv(partial, results)  # each start as it ends (a long task stage can be followed)
            paths.append((np.array(path), ok, ball))
            if cfg.showcase == n or (cfg.showcase < 0 and ok and not traces):
                traces = {"start": n, "trace": trace}
            bar.update()
    scored = [r["steps"] for r in results if r["scored"]]
    total = sum(control_all.values()) or 1
    return {"success_rate": len(scored) / len(results) if results else None,
            "median_steps": float(np.median(scored)) if scored else None, "starts": len(results),
            "scored": len(scored), "max_steps": cfg.max_steps, "handover": cfg.handover,
            "results_by_kind": {k: sum(1 for r in results if r["result"] == k) for k in
                                sorted({r["result"] for r in results})},
            "in_control_share": {k: round(v / total, 4) for k, v in sorted(control_all.items(),
                                                                          key=lambda kv: -kv[1])},
            "able_share": round(float(np.mean([r["able_share"] for r in results])), 4) if results else None,
            "results": results, "paths": paths, "showcase": traces}


def controller_alone(scenario: Scenario, ctx: RunContext) -> dict[str, Any]:
    """The task stage's reference: the initial controller of 5.5.2 alone (turn to the ball, drive forward; no
    module acts, nothing learns) from the same starts, in a world of its own on the same seed -- what the learned
    structure, which hands over to this controller, has to do better than."""
    cfg: ShootingConfig = scenario.shooting
    sim = Simulation(scenario)
    (rng,) = seeded(sim.seed + 1, 1)
    agent = task_agent(scenario, rng)
    agent.controller_only = True
    todo = _todo(scenario, sim.seed)
    results, learned = [], 0
    with ctx.bar(len(todo), f"{scenario.name}: the initial controller alone", unit="start") as bar:
        for _, (pose, ball) in todo:
            step = sim.reset(robot=pose, ball=ball)
            agent.begin_trial(step)
            k = 0
            while not step.outcome.done and k < cfg.max_steps:
                step = sim.step(agent.act(step))
                k += 1
                learned += int(agent.learned_now["hierarchy"])
            results.append((step.outcome.result if step.outcome.done else "timeout", k))
            bar.update()
    scored = [k for r, k in results if r == "goal"]
    return {"success_rate": len(scored) / len(results) if results else None, "scored": len(scored),
            "starts": len(results), "median_steps": float(np.median(scored)) if scored else None,
            "results_by_kind": {x: sum(1 for r, _ in results if r == x) for x in sorted({r for r, _ in results})},
            "learned_steps": learned}


def _trace(agent: Ch5Agent, k: int) -> dict:
    """One step of a shot: each layer's goal state activations, behavior activations and active module, the
    chain of command (layers from the one in control down to a bottom layer) and the strategy's search."""
    h = agent.hierarchy
    d = h.decision
    layers = []
    for j, layer in enumerate(h.graph.layers):
        g = h.graph.g[j] if h.graph.g[j].size == layer.n_modules else np.zeros(layer.n_modules)
        b = d.behavior[j] if d is not None and j < len(d.behavior) and d.behavior[j].size == layer.n_modules \
            else np.zeros(layer.n_modules)
        active = None if d is None or j >= len(d.active) or d.active[j] is None else int(layer.ids[d.active[j]])
        layers.append({"ids": layer.ids.tolist(), "g": np.round(g, 4).tolist(), "b": np.round(b, 4).tolist(),
                       "active": active})
    command = [] if d is None else [{"layer": int(c), "module": layers[c]["active"]} for c in d.command]
    search = [] if d is None else [{"layer": e.layer, "module": e.module, "g": round(e.q, 4),
                                    "activated": e.activated} for e in d.chain]
    return {"step": k, "layers": layers, "command": command, "search": search,
            "learned": bool(agent.learned_now.get("hierarchy"))}


def sequence(trace: list[dict], names: list[str]) -> list[dict]:
    """Fig. 5.21: the runs of one chain of command (the searched modules, the one in control and the commands
    sent down), as segments of consecutive steps."""
    out: list[dict] = []
    for t in trace:
        chain = [f"{names[c['layer']]}:{c['module']}" for c in t["command"]]
        tried = [f"{names[s['layer']]}:{s['module']}" for s in t["search"] if not s["activated"]]
        if out and out[-1]["chain"] == chain and out[-1]["tried"] == tried and out[-1]["to"] == t["step"] - 1:
            out[-1]["to"] = t["step"]
        else:
            out.append({"from": t["step"], "to": t["step"], "tried": tried, "chain": chain})
    return out


# -- the run ------------------------------------------------------------------------------------------------------


def run(scenario: Scenario, ctx: RunContext) -> dict:
    steps = scenario.run.steps
    sim = Simulation(scenario)
    (rng,) = seeded(sim.seed + 1, 1)
    agent = task_agent(scenario, rng)
    graph = agent.hierarchy.graph
    if scenario.shooting.learner:
        stage = loaded(scenario, agent)
        steps = stage["steps"]
    else:
        stage = learn(scenario, sim, agent, steps, ctx)
        ctx.save_learner(agent, scenario, {"steps": steps, "trials": 0}, sim=sim, phase="learn")
    graph = agent.hierarchy.graph
    t51 = table_5_1(graph)
    t52 = table_5_2(monolithic_spaces(graph), agent.hierarchy.n_actions)
    t1 = time.perf_counter()
    result = shoot(scenario, sim, agent, ctx)
    shoot_s = time.perf_counter() - t1
    reference = controller_alone(scenario, ctx)
    names = [s.name for s in graph.specs]
    write_csv(ctx.out / "table_5_1.csv", t51["rows"] + [{"level": "", "layer": "total", **t51["total"]}])
    write_csv(ctx.out / "table_5_2.csv", t52["rows"] + [{"level": "", "layer": "total", **t52["total"]}])
    write_csv(ctx.out / "metrics.csv", stage["rows"])
    write_csv(ctx.out / "shoot.csv", result["results"])
    show = result["showcase"]
    seq = sequence(show["trace"], names) if show else []
    write_json(ctx.out / "fig5_20_activations.json", {"start": show.get("start") if show else None,
                                                      "layers": names, "trace": show["trace"] if show else []})
    write_json(ctx.out / "fig5_21_sequence.json", {"start": show.get("start") if show else None, "sequence": seq})
    _figures(scenario, graph, stage["rows"], result, seq, ctx)
    modules = {s.name: layer.n_modules for s, layer in zip(graph.specs, graph.layers, strict=True)}
    return {"steps": steps, "table_5_1": t51, "table_5_2": t52,
            "memory_ratio": t52["total"]["memory"] / max(t51["total"]["memory"], 1),
            "thesis_table_5_1_total": THESIS_TABLE_5_1_TOTAL, "modules_per_layer": modules,
            "thesis_bottom_modules": THESIS_BOTTOM_MODULES,
            "shoot": {k: v for k, v in result.items() if k not in ("results", "paths", "showcase")},
            "initial_controller": reference,
            "target": {k: [round(c.x, 4), round(c.y, 4)] for k, c in agent.base_tasks[0].targets.items()},
            "target_coverage": graph.task_coverage(agent.base_tasks[0].name),
            "learning_events": stage["events"], "balls_placed": stage["balls_placed"],
            "auto_choices": list(graph.auto_choices.values()), "learned_by": stage.get("source", "this run"),
            "explore_wall_s": stage["wall_s"] and round(stage["wall_s"], 2), "shoot_wall_s": round(shoot_s, 2),
            "learner_file": {"path": str(ctx.out / "learner.npz"), "save_s": round(ctx.last_save_s, 3)}}


def _figures(scenario: Scenario, graph: LayerGraph, rows: list[dict], result: dict, seq: list[dict],
             ctx: RunContext) -> None:
    plt = pyplot()
    names = [s.name for s in graph.specs]
    if rows:
        fig, ax = plt.subplots(figsize=(8, 4))
        for name in names:
            ax.plot([r["step"] for r in rows], [r.get(f"{name}_modules", np.nan) for r in rows], label=name)
        ax.set_xlabel("step (30 ms)")
        ax.set_ylabel("learning modules")
        ax.set_title(f"{scenario.name}: modules per layer (thesis bottom: 25 / 18 / 24 / 23)", fontsize=9)
        ax.legend(fontsize=6, ncol=2)
        save_figure(fig, ctx.out / "modules_per_layer.png")
    fig, ax = plt.subplots(figsize=(7, 5))
    draw_field(ax, scenario.field)
    for path, ok, ball in result["paths"][:20]:
        ax.plot(path[:, 0], path[:, 1], lw=0.9, color="tab:green" if ok else "tab:red")
        ax.plot(path[0, 0], path[0, 1], "k.", ms=4)
        ax.plot(ball[0], ball[1], "o", color="orange", ms=3)
    ax.set_title(f"shooting: {result['scored']}/{result['starts']} scored (first 20 shown; dots: the ball)",
                 fontsize=9)
    save_figure(fig, ctx.out / "shoot_trajectories.png")
    show = result["showcase"]
    if not show:
        return
    trace = show["trace"]
    t = np.array([tr["step"] for tr in trace])
    shown = [k for k in range(len(names)) if graph.level(k) <= 2]
    fig, axes = plt.subplots(len(shown), 1, figsize=(9, 1.6 * len(shown)), sharex=True, squeeze=False)
    for row, k in enumerate(shown):
        ax = axes[row][0]
        ids = trace[-1]["layers"][k]["ids"]
        for mid in ids:
            col = [tr["layers"][k]["g"][tr["layers"][k]["ids"].index(mid)] if mid in tr["layers"][k]["ids"]
                   else np.nan for tr in trace]
            ax.plot(t, col, lw=0.7)
        act = [tr["layers"][k]["active"] for tr in trace]
        for i, a in enumerate(act):
            if a is not None:
                ax.plot([t[i], t[i] + 1], [1.08, 1.08], color="k", lw=3)
        prev = None
        for i, a in enumerate(act):
            if a is not None and a != prev:
                ax.text(t[i], 1.14, str(a), fontsize=6)
            prev = a
        ax.set_ylim(0, 1.3)
        ax.set_ylabel(f"L{graph.level(k) + 1}\n{names[k]}", fontsize=6, rotation=0, ha="right")
        ax.tick_params(labelsize=6)
    axes[-1][0].set_xlabel("step")
    axes[0][0].set_title(f"Fig. 5.20: goal state activations (lines) and behavior activations (bars: the active "
                         f"module), start {show['start']}", fontsize=8)
    save_figure(fig, ctx.out / "fig5_20_activations.png")
    # Fig. 5.21: per layer the activated modules over time, arrows from a commanding module to the commanded one
    fig, ax = plt.subplots(figsize=(10, 0.45 * len(names) + 1.5))
    for s in seq:
        for j, link in enumerate(s["chain"]):
            name, mid = link.rsplit(":", 1)
            k = names.index(name)
            ax.plot([s["from"], s["to"] + 1], [k, k], color="tab:blue" if j == 0 else "tab:green", lw=5,
                    solid_capstyle="butt")
            ax.text(s["from"], k + 0.18, mid, fontsize=6)
            if j + 1 < len(s["chain"]):
                k2 = names.index(s["chain"][j + 1].rsplit(":", 1)[0])
                ax.annotate("", (s["from"], k2), (s["from"], k), arrowprops={"arrowstyle": "->", "lw": 0.6,
                                                                               "color": "0.4"})
        for link in s["tried"]:
            k = names.index(link.rsplit(":", 1)[0])
            ax.plot([s["from"], s["to"] + 1], [k, k], color="tab:red", lw=2, alpha=0.5, solid_capstyle="butt")
    ax.set_yticks(range(len(names)))
    ax.set_yticklabels([f"L{graph.level(k) + 1} {n}" for k, n in enumerate(names)], fontsize=6)
    ax.set_xlabel("step")
    ax.set_title("Fig. 5.21: the module in control (blue), the modules it activated below (green, arrows: the "
                 "commands sent down) and the modules tried that could not handle the situation (red)",
                 fontsize=7)
    save_figure(fig, ctx.out / "fig5_21_sequence.png")


def aggregate(summaries: list[dict], ctx: RunContext) -> dict:
    """Several seeds: each seed's shooting rate, Table 5.1 total, bottom module counts and choices of ``auto``."""
    shoot_rates = [s["shoot"]["success_rate"] for s in summaries]
    auto: dict[str, list] = {}
    for s in summaries:
        for c in s.get("auto_choices", []):
            auto.setdefault(c["layer"], []).append({"seed": s.get("seed"), "compose": c["compose"],
                                                    "statistic": c["statistic"], "p_value": c["p_value"]})
    ref = [s["initial_controller"]["success_rate"] for s in summaries if "initial_controller" in s]
    return {"success_rate_seeds": shoot_rates, "initial_controller_success_rate_seeds": ref,
            "success_rate_mean": float(np.mean([r for r in shoot_rates if r is not None]))
            if any(r is not None for r in shoot_rates) else None,
            "table_5_1_total_memory_seeds": [s["table_5_1"]["total"]["memory"] for s in summaries],
            "modules_per_layer_seeds": [s["modules_per_layer"] for s in summaries], "auto_choices": auto}
