"""ch5-robot-growth: behaviors on new state features without forgetting (5.6.3 (1)).

Phase 1: the robot perceives only the ball ("In the case the robot perceives only a ball in the environment, the
system trains the learning modules on the left side of the hierarchical structure shown in Figure 5.18"): only the
ball side of ``[graph] layers`` exists -- the layers every one of whose bottom spaces is a ball space ("ball
pers.", "ball omni.", "ball pers.+omni." and its level-3 layer) -- and learns from random motion for ``[growth]
first_share`` of ``[run] steps``. (The world has no switch to take the goal away; it is on the field, but nothing
of the graph reads it: the robot does not perceive it.) Ball reaching is measured: ``[growth] starts`` seeded
starts, reached when the ball's perspective cell is the target's (the ball just in front of the robot), within
``[growth] max_steps``.

Then, while the run goes on (no reset of the world), the goal is perceived and the rest of the graph is added --
the goal side ("goal pers.", "goal omni.", "goal pers.+omni.", its level-3 layer) and the layers on both ("ball
pers. x goal pers.", "ball x goal") -- with a goal-reaching task for its task modules, and it learns for the rest
steps. A digest (SHA-256) of every array of every ball-side layer is taken just before and just after the addition:
they must be identical. Ball reaching is measured again at the end, and goal reaching.

Outputs: summary.json (``digests``: per ball-side layer before / after and ``identical``; ``ball_reaching`` before
and after; ``goal_reaching``; ``modules_per_layer`` after each phase; the events of the addition), metrics.csv
(modules per layer over both phases), modules_per_layer.png, reach.csv, learner.npz (the grown graph).
"""

from __future__ import annotations

import hashlib
import math
import time
from dataclasses import dataclass, replace
from typing import Any

import numpy as np

from lab.config import Scenario, param
from lab.experiments import ch5, ch5_robot
from lab.experiments.base import RunContext, pyplot, save_figure, write_csv
from lab.learn.ch5 import Ch5Agent, Ch5Task, GraphConfig
from lab.learn.graph import LayerGraph, LayerSpec
from lab.sim import Simulation, seeded
from lab.world.physics import Pose

BUDGET = "steps"
AGENT_KIND = "ch5"
ARRAYS = ("Q", "V", "goal_keys", "goals", "goal_part", "ids", "fixed", "visits", "state_keys", "action_keys")


@dataclass(frozen=True)
class GrowthConfig:
    """[growth]: the two phases of 5.6.3 (1) and the reaching tests."""

    first_share: float = param(0.5, "The share of ``[run] steps`` (random motion) before the other side is "
                               "added (phase 1); the rest is phase 2.", lo=0.0, hi=1.0)
    starts: int = param(20, "Seeded starts of each reaching test.", lo=0, hi=100000)
    max_steps: int = param(600, "Control steps allowed per reaching start.", lo=1, hi=1000000)
    side: str = param("ball", "The object whose layers exist from the start (the others are added).",
                      choices=("ball", "goal"))
    live_first_steps: int = param(20000, "`lab serve`: the steps of random motion before the other side is "
                                  "added live (0: first_share of [run] steps, as headless).", lo=0, hi=10000000)


SECTIONS = {**ch5_robot.SECTIONS, "growth": GrowthConfig}


def split(graph: GraphConfig, side: str) -> tuple[GraphConfig, list[str]]:
    """The first phase's graph (the layers all of whose bottom spaces show ``side``) and the names of the
    others, in graph order."""
    decl = graph.declarations()
    specs = graph.specs()
    names = [s.name for s in specs]

    def objects(k: int) -> set[str]:
        s = specs[k]
        return {s.space.split("/")[1]} if s.bottom else set().union(*(objects(i) for i in s.inputs))

    first = {names[k] for k in range(len(specs)) if objects(k) == {side}}
    keep = [j for j, d in enumerate(decl) if d[0] in first]
    cfg = GraphConfig(layers=tuple(graph.layers[j] for j in keep), max_modules=tuple(graph.max_modules[j]
                                                                                     for j in keep))
    return cfg, [n for n in names if n not in first]


def added_specs(graph: GraphConfig, current: LayerGraph, names: list[str]) -> list[LayerSpec]:
    """The layers to add, their inputs as indices of the graph after the addition -- which removes the layers
    stacked above the declared ones first (:meth:`LayerGraph.add_layers`), so only the declared ones count."""
    full = {s.name: s for s in graph.specs()}
    order = [s.name for s in graph.specs()]
    pos = {s.name: k for k, s in enumerate(current.specs[:current.stack_base() + 1])}
    out = []
    for n in names:
        pos[n] = len(pos)
    for n in names:
        s = full[n]
        out.append(replace(s, inputs=tuple(pos[order[i]] for i in s.inputs)))
    return out


def digest(layer) -> dict[str, str]:
    """SHA-256 of each of a layer's learned arrays (and of its keys)."""
    return {a: hashlib.sha256(np.ascontiguousarray(getattr(layer, a)).tobytes()).hexdigest()[:16] for a in ARRAYS}


def tasks(scenario: Scenario) -> dict[str, Ch5Task]:
    """The ball target (the ball just in front of the robot) and the goal target (in front of the goal, facing
    it) in the perspective image, read from the sensors (5.6.1)."""
    t = ch5.read_targets(scenario)
    return {"ball": Ch5Task("ball", {k: c for k, c in t["ball"].items() if k == "perspective/ball"}),
            "goal": Ch5Task("goal", {k: c for k, c in t["goal"].items() if k == "perspective/goal"})}


def reach(scenario: Scenario, sim: Simulation, agent: Ch5Agent, task: str, ctx: RunContext, label: str
          ) -> dict[str, Any]:
    """Reaching the task's target from seeded random starts with the learned structure (no learning)."""
    cfg = scenario.growth
    pl = scenario.placement
    (rng,) = seeded(sim.seed + 17, 1)
    agent.learning, agent.handover = False, scenario.shooting.handover
    agent.mission, agent.mission_pos = [task], 0
    rows = []
    with ctx.bar(cfg.starts, f"{scenario.name}: {label}", unit="start") as bar:
        for n in range(cfg.starts):
            pose = Pose(float(rng.uniform(*pl.robot_x)), float(rng.uniform(*pl.robot_y)),
                        float(rng.uniform(-math.pi, math.pi)))
            ball = (float(rng.uniform(*pl.ball_x)), float(rng.uniform(*pl.ball_y)))
            if math.hypot(ball[0] - pose.x, ball[1] - pose.y) < pl.min_separation:
                ball = (float(np.clip(pose.x + pl.min_separation, *pl.ball_x)), ball[1])
            step = sim.reset(robot=pose, ball=ball)
            agent.begin_trial(step)
            k, ok, none = 0, False, 0
            while k < cfg.max_steps and not step.outcome.done:
                step = sim.step(agent.act(step))
                k += 1
                none += int(agent.by_initial)  # no learned action: the initial controller drove
                if agent.just_reached == task:
                    ok = True
                    break
            rows.append({"test": label, "start": n, "reached": int(ok), "steps": k, "no_action_steps": none})
            bar.update()
    hits = [r["steps"] for r in rows if r["reached"]]
    return {"success_rate": len(hits) / len(rows) if rows else None,
            "median_steps": float(np.median(hits)) if hits else None, "starts": len(rows),
            "initial_controller_share": round(sum(r["no_action_steps"] for r in rows)
                                              / max(sum(r["steps"] for r in rows), 1), 4), "rows": rows}


def make_agent(scenario: Scenario, rng: np.random.Generator) -> Ch5Agent:
    """`lab serve`: the first side learns by random motion; after ``first_share`` of ``[run] steps`` the other
    side is added while it runs (the dashboard shows the new layers appear)."""
    from lab.learn.ch4 import GridWalk

    g: GrowthConfig = scenario.growth
    first, rest = split(scenario.graph, g.side)
    t = tasks(scenario)
    agent = Ch5Agent(scenario.learner, first, scenario.initial, [t[g.side]], [g.side], rng, drive="hierarchy",
                     shadow=False)
    agent.handover = scenario.shooting.handover
    (walk_rng,) = seeded(int(rng.integers(2 ** 31)), 1)
    agent.walk = GridWalk(scenario.explore, agent.torques, walk_rng)
    other = "goal" if g.side == "ball" else "ball"
    agent.grow_at = (g.live_first_steps or int(round(scenario.run.steps * g.first_share)),
                     added_specs(scenario.graph, agent.hierarchy.graph, rest), [t[other]])
    return agent


def run(scenario: Scenario, ctx: RunContext) -> dict:
    g: GrowthConfig = scenario.growth
    n1 = int(round(scenario.run.steps * g.first_share))
    n2 = scenario.run.steps - n1
    first, rest = split(scenario.graph, g.side)
    other = "goal" if g.side == "ball" else "ball"
    t = tasks(scenario)
    sim = Simulation(scenario)
    (rng,) = seeded(sim.seed + 1, 1)
    agent = Ch5Agent(scenario.learner, first, scenario.initial, [t[g.side]], [g.side], rng, drive="hierarchy",
                     shadow=False)
    graph = agent.hierarchy.graph
    side_layers = list(range(len(graph.layers)))
    t0 = time.perf_counter()
    p1 = ch5_robot.learn(scenario, sim, agent, n1, ctx, desc=f"{scenario.name}: {g.side} side")
    modules_1 = {s.name: layer.n_modules for s, layer in zip(graph.specs, graph.layers, strict=True)}
    before_reach = reach(scenario, sim, agent, g.side, ctx, f"{g.side} reaching before")
    before = {graph.specs[k].name: digest(graph.layers[k]) for k in side_layers}
    agent.new_events = []
    agent.add_layers(added_specs(scenario.graph, graph, rest), [t[other]])
    added_events = [agent.describe(e) for e in agent.new_events]
    for e in added_events:
        ctx.event(e)
    after = {graph.specs[k].name: digest(graph.layers[k]) for k in side_layers}
    agent.mission, agent.mission_pos = [other], 0
    p2 = ch5_robot.learn(scenario, sim, agent, n2, ctx, desc=f"{scenario.name}: grown", reset=False)
    modules_2 = {s.name: layer.n_modules for s, layer in zip(graph.specs, graph.layers, strict=True)}
    end = {graph.specs[k].name: digest(graph.layers[k]) for k in side_layers}
    after_reach = reach(scenario, sim, agent, g.side, ctx, f"{g.side} reaching after")
    other_reach = reach(scenario, sim, agent, other, ctx, f"{other} reaching")
    wall = time.perf_counter() - t0
    ctx.save_learner(agent, scenario, {"steps": scenario.run.steps, "trials": 0}, sim=sim, phase="grown")
    rows = p1["rows"] + [{**r, "step": r["step"] + n1} for r in p2["rows"]]
    write_csv(ctx.out / "metrics.csv", rows)
    write_csv(ctx.out / "reach.csv", before_reach["rows"] + after_reach["rows"] + other_reach["rows"])
    _figure(scenario, rows, n1, ctx)
    strip = lambda r: {k: v for k, v in r.items() if k != "rows"}  # noqa: E731
    return {"side": g.side, "added": rest, "added_events": added_events,
            "digests": {"before": before, "after": after, "identical": before == after,
                        "after_phase_2": end, "changed_by_phase_2_learning": end != after},
            "ball_reaching" if g.side == "ball" else f"{g.side}_reaching": {"before": strip(before_reach),
                                                                           "after": strip(after_reach)},
            f"{other}_reaching": strip(other_reach), "modules_per_layer": {"phase_1": modules_1,
                                                                          "phase_2": modules_2},
            "table_5_1": ch5_robot.table_5_1(graph), "steps": {"phase_1": n1, "phase_2": n2},
            "explore_wall_s": round(p1["wall_s"] + p2["wall_s"], 2), "wall_s": round(wall, 2)}


def _figure(scenario: Scenario, rows: list[dict], at: int, ctx: RunContext) -> None:
    if not rows:
        return
    plt = pyplot()
    names = [s.name for s in scenario.graph.specs()]
    fig, ax = plt.subplots(figsize=(8, 4))
    for n in names:
        ax.plot([r["step"] for r in rows], [r.get(f"{n}_modules", np.nan) for r in rows], label=n)
    ax.axvline(at, color="0.5", ls=":", lw=1)
    ax.text(at, ax.get_ylim()[1] * 0.95, " goal side added", fontsize=7)
    ax.set_xlabel("step (30 ms)")
    ax.set_ylabel("learning modules")
    ax.set_title(f"{scenario.name}: modules per layer (5.6.3 (1): growth)", fontsize=9)
    ax.legend(fontsize=6, ncol=2)
    save_figure(fig, ctx.out / "modules_per_layer.png")
