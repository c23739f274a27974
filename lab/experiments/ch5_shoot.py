"""ch5-shoot: shooting the ball into the goal (5.5.3, Figs. 5.13-5.15) by three learners on the same seed.

* ``with_experience`` -- the layer graph whose lower layers are those a navigation run (5.5.2: round trips
  between the ball and the goal, ``[experience] steps``) learned; that run is made here first, in this process
  (no saved learner is read). Its higher layer starts afresh with the shooting task's module.
* ``from_scratch`` -- the same layer graph learning everything from the shooting trials.
* ``monolithic`` -- one module on the 83 x 83 product states for the shooting task (5.5.1).

Each learner drives ``[run] trials`` shooting trials from the same seeded placements (the ball between the
robot and the goal), starting with the initial controller (5.5.2: turn to the ball, drive forward) and handing
over to its learned policy where a module can handle the situation (the rule of
:class:`~lab.learn.ch5.Ch5Agent`). The shooting target is read from the sensors with the robot pushing the
ball into the goal (5.6.1: "the robot captures the ball and the goal at the center bottom of the perspective
camera image"): a target in both bottom spaces, so the strategy starts at the multiplicative layer (the second
procedure of 5.4).

Outputs: summary.json (``learners``: ``with_experience``, ``from_scratch``, ``monolithic``, each with
``steps_to_follow_90``, ``following_last``, ``success_rate_last100``; ``experience``; ``wall_s``),
metrics.csv (per trial: each learner's result, steps and following rate), fig5_13_ball_layer.png,
fig5_14_goal_layer.png (goal state activations in one shot of the learner with experience),
fig5_15_following.png, success_rate.png. ``initial_controller``: the initial controller alone on the same
trials, the reference a learner's success has to beat (it is what they all start from).
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Any

import numpy as np

from lab.config import Scenario, param
from lab.experiments import ch5
from lab.experiments.base import RunContext, pyplot, save_figure, write_csv, write_json
from lab.learn.ch5 import Ch5Agent, HierarchyLearner, following_rates, lost_tasks, steps_to
from lab.learn.modules import Layer
from lab.sim import Simulation, seeded

BUDGET = "trials"
LEARNERS = ("with_experience", "from_scratch", "monolithic")


@dataclass(frozen=True)
class ExperienceConfig:
    """[experience]: the navigation run whose lower layers the learner with experience reuses (5.5.3)."""

    learner: str = param("", "A ch5-navigate run folder (or its learner.npz) whose layer graph to reuse, '{seed}' "
                         "replaced by this run's seed (e.g. runs/ch5-navigate-s0-4/seed-{seed}); empty: make the "
                         "navigation run here first, in this process.")
    steps: int = param(10000, "Control steps of that navigation run, when it is made here (5.5.2).", lo=1)
    keep_goals: bool = param(True, "The reused lower layers keep their modules' goal states while the shooting "
                             "is learned (their values go on learning; 5.6.3 (1): the already learned structure "
                             "is left as it is); false: they self-distribute again (4.2.4) as in the navigation.")


@dataclass(frozen=True)
class ShootTraceConfig:
    """[trace]: what the run writes besides the summary."""

    window: int = param(100, "Trials over which the shooting success rate is taken (the summary's last 100).",
                        lo=1, hi=100000)


SECTIONS = {**{k: v for k, v in ch5.SECTIONS.items() if k != "trace"}, "experience": ExperienceConfig,
            "trace": ShootTraceConfig}


def make_agent(scenario: Scenario, rng: np.random.Generator) -> Ch5Agent:
    return ch5.make_agent(scenario, rng)


def navigation_scenario(scenario: Scenario) -> Scenario:
    """The same world and learner, the navigation mission, one long run."""
    return scenario.replace("mission", kind="navigate").replace("task", kind="explore")


def experienced(scenario: Scenario, ctx: RunContext) -> tuple[HierarchyLearner, dict]:
    """The layer graph of a navigation run (5.5.2): read from ``[experience] learner`` (a ch5-navigate run's
    learner file) or made here by round trips between the ball and the goal; returns it and a summary."""
    if scenario.experience.learner:
        return loaded(scenario)
    nav = navigation_scenario(scenario)
    steps = scenario.experience.steps
    r = ch5.drive_run(nav, "hierarchy", steps, ctx, ch5.tasks_of(nav), desc=f"{scenario.name}: experience")
    h = r["agent"].hierarchy
    s = ch5.summarise(r, steps, scenario.learner.window)
    return h, {"source": "learned in this run: ch5-navigate's round trips (no saved learner)", "steps": steps,
               "following_last": s["following_last"], "round_trips_per_1000": s["round_trips_per_1000"],
               "modules_per_layer": s["modules_per_layer"]}


def loaded(scenario: Scenario) -> tuple[HierarchyLearner, dict]:
    """The hierarchy of a ch5-navigate learner file, in that file's own configuration."""
    from lab.learnerfile import read_learner, scenario_of

    path = scenario.experience.learner.replace("{seed}", str(scenario.run.seed))
    f = read_learner(path, expect_kind=ch5.AGENT_KIND, expect_scenario="ch5-navigate")
    nav = scenario_of(f.manifest)
    if [s.space for s in nav.graph.specs() if s.bottom] != [s.space for s in scenario.graph.specs() if s.bottom]:
        from lab.errors import UserError

        raise UserError(f"[experience] learner = {scenario.experience.learner!r}: its bottom layers read "
                        f"{[s.space for s in nav.graph.specs() if s.bottom]}, this graph's "
                        f"{[s.space for s in scenario.graph.specs() if s.bottom]}")
    (rng,) = seeded(nav.run.seed + 1, 1)
    agent = ch5.make_agent(nav, rng, drive="hierarchy", shadow=False)
    agent.restore(f.agent)
    m = f.manifest
    return agent.hierarchy, {"source": f"loaded from {f.path} (saved by {m['scenario']['name']}, seed {m['seed']})",
                             "steps": int(m.get("steps") or 0),
                             "modules_per_layer": [layer.n_modules for layer in agent.hierarchy.graph.layers]}


def reuse_lower_layers(scenario: Scenario, nav: HierarchyLearner, tasks) -> HierarchyLearner:
    """A layer graph for shooting whose bottom layers are copies of ``nav``'s, its higher layers new; with
    ``[experience] keep_goals`` the copies keep their goal states (no 4.2.4 on them) and only learn values."""
    specs = scenario.graph.specs()
    h = HierarchyLearner(scenario.learner, specs, [])
    g = h.graph
    for b in g.bottoms:
        g.layers[b] = Layer.from_state(nav.graph.layers[b].state(), g._params(g.specs[b]))
        g.layers[b].keep_goals = scenario.experience.keep_goals
    for k, spec in enumerate(g.specs):
        if not spec.bottom:
            g.layers[k] = g._new_layer(k, spec)
    h.assign(list(tasks) + lost_tasks(h.spaces))
    return h


def shoot_run(scenario: Scenario, name: str, drive: str, trials: int, ctx: RunContext, tasks,
              hierarchy: HierarchyLearner | None = None, initial_only: bool = False) -> dict:
    """One learner drives ``trials`` shooting trials; per-step and per-trial records. ``initial_only``: the
    initial controller drives every step and nothing learns (the reference the learners are measured
    against: the same trials, the controller they start from)."""
    sim = Simulation(scenario)
    (rng,) = seeded(sim.seed + 1, 1)
    agent = ch5.make_agent(scenario, rng, drive=drive, shadow=False, hierarchy=hierarchy, tasks=tasks)
    if initial_only:
        agent.controller_only = True
    learned: list[int] = []
    results: list[dict] = []
    trace: list[dict] = []
    t0 = time.perf_counter()
    with ctx.bar(trials, f"{scenario.name}: {name}", unit="trial") as bar:
        for trial in range(trials):
            step = sim.reset()
            agent.begin_trial(step)
            n = 0
            shot: list[dict] = []
            while not step.outcome.done:
                step = sim.step(agent.act(step))
                learned.append(int(agent.learned_now[drive]))
                n += 1
                if drive == "hierarchy":
                    shot.append(ch5._trace(agent, n))
                if ctx.recorder is not None and not initial_only:
                    ctx.record(step, trial, agent.snapshot())
            agent.end_trial(step)
            results.append({"trial": trial, "result": step.outcome.result, "steps": n,
                            "goal": int(step.outcome.result == "goal")})
            if shot and step.outcome.result == "goal":
                trace = shot  # the last shot that scored (Figs. 5.13, 5.14)
            bar.update()
    return {"learned": np.array(learned, np.int8), "results": results, "trace": trace, "agent": agent,
            "wall_s": time.perf_counter() - t0}


def summarise(r: dict, window: int, rate_window: int) -> dict:
    rates = following_rates(r["learned"], rate_window)
    goals = [x["goal"] for x in r["results"]]
    lr = next(iter(r["agent"].learners.values()))
    modules = [layer.n_modules for layer in lr.graph.layers] if lr.name == "hierarchy" else [lr.layer.n_modules]
    return {"steps_to_follow_90": steps_to(rates, 0.9), "following_last": float(rates[-1]) if rates.size else 0.0,
            "following_mean_last_quarter": float(rates[3 * rates.size // 4:].mean()) if rates.size else 0.0,
            "success_rate_last100": float(np.mean(goals[-window:])) if goals else None,
            "success_rate_first100": float(np.mean(goals[:window])) if goals else None,
            "trials": len(goals), "steps": int(rates.size), "modules_per_layer": modules,
            "learner_wall_s": round(r["wall_s"], 2)}


def run(scenario: Scenario, ctx: RunContext) -> dict:
    trials = scenario.run.trials
    tasks = ch5.tasks_of(scenario)
    nav, experience = experienced(scenario, ctx)
    runs = {"with_experience": shoot_run(scenario, "with_experience", "hierarchy", trials, ctx, tasks,
                                         reuse_lower_layers(scenario, nav, tasks[0])),
            "from_scratch": shoot_run(scenario, "from_scratch", "hierarchy", trials, ctx, tasks),
            "monolithic": shoot_run(scenario, "monolithic", "monolithic", trials, ctx, tasks)}
    w = scenario.trace.window
    learners = {n: summarise(r, w, scenario.learner.window) for n, r in runs.items()}
    ref = shoot_run(scenario, "initial controller", "monolithic", trials, ctx, tasks, initial_only=True)
    ref_goals = [x["goal"] for x in ref["results"]]
    reference = {"success_rate_last100": float(np.mean(ref_goals[-w:])),
                 "success_rate_first100": float(np.mean(ref_goals[:w])), "learned_steps": int(ref["learned"].sum()),
                 "learner_wall_s": round(ref["wall_s"], 2),
                 "what": "the initial controller alone on the same trials (no learner acts or learns)"}
    rows = []
    for i in range(trials):
        row: dict[str, Any] = {"trial": i}
        for n, r in runs.items():
            res = r["results"][i]
            row[f"{n}_goal"] = res["goal"]
            row[f"{n}_steps"] = res["steps"]
        row["initial_controller_goal"] = ref["results"][i]["goal"]
        rows.append(row)
    per_step = {n: following_rates(r["learned"], scenario.learner.window) for n, r in runs.items()}
    for i, row in enumerate(rows):
        for n, r in runs.items():
            end = sum(x["steps"] for x in r["results"][:i + 1])
            row[f"{n}_following"] = float(per_step[n][end - 1]) if end else 0.0
            row[f"{n}_step"] = end
    write_csv(ctx.out / "metrics.csv", rows)
    write_json(ctx.out / "activations.json", runs["with_experience"]["trace"])
    _figures(scenario, {**runs, "initial_controller": ref}, per_step, ctx, w)
    e, s, m = (learners[n]["steps_to_follow_90"] for n in LEARNERS)
    order = None if None in (e, s, m) else bool(e < s < m)
    return {"learners": learners, "initial_controller": reference, "experience": experience, "trials": trials,
            "ordered_as_fig_5_15": order,
            "targets": {t.name: {k: [round(c.x, 4), round(c.y, 4)] for k, c in t.targets.items()} for t in tasks[0]}}


def _figures(scenario: Scenario, runs: dict, per_step: dict, ctx: RunContext, window: int) -> None:
    plt = pyplot()
    fig, ax = plt.subplots(figsize=(7, 3.5))
    for n, rates in per_step.items():
        ax.plot(np.arange(1, rates.size + 1), rates, label=n.replace("_", " "), lw=0.9)
    ax.axhline(0.9, color="0.6", lw=0.8, ls="--")
    ax.set_ylim(-0.02, 1.02)
    ax.set_xlabel("step (30 ms)")
    ax.set_ylabel("learned policy following rate")
    ax.set_title(f"{scenario.name}: Fig. 5.15, learned policy following rate (last 100 steps)", fontsize=9)
    ax.legend()
    save_figure(fig, ctx.out / "fig5_15_following.png")
    fig, ax = plt.subplots(figsize=(7, 3.5))
    for n, r in runs.items():
        g = np.array([x["goal"] for x in r["results"]], float)
        ax.plot(np.arange(1, g.size + 1), following_rates(g, window) * window / np.minimum(
            np.arange(1, g.size + 1), window), label=n.replace("_", " "),
            **({"color": "0.5", "ls": "--", "lw": 0.9} if n == "initial_controller" else {}))
    ax.set_ylim(-0.02, 1.02)
    ax.set_xlabel("trial")
    ax.set_ylabel(f"goals in the last {window} shots")
    ax.set_title(f"{scenario.name}: shooting success rate", fontsize=9)
    ax.legend()
    save_figure(fig, ctx.out / "success_rate.png")
    agent = runs["with_experience"]["agent"]
    ch5.plot_activations(plt, agent, runs["with_experience"]["trace"], ctx,
                         {"ball": "fig5_13_ball_layer.png", "goal": "fig5_14_goal_layer.png"}, "", ("5.13", "5.14", ""))


def aggregate(summaries: list[dict], ctx: RunContext) -> dict:
    """Several seeds: the mean of each learner's numbers, and Fig. 5.15 as means with a band of one s.d."""
    out = ch5.aggregate_learners(summaries, ctx, LEARNERS, "fig5_15_following.png", "Fig. 5.15",
                                 x="trial")
    orders = [s.get("ordered_as_fig_5_15") for s in summaries]
    out["ordered_as_fig_5_15_seeds"] = orders
    means = [out["learners"][n].get("steps_to_follow_90") for n in LEARNERS]
    out["ordered_as_fig_5_15_means"] = None if None in means else bool(means[0] < means[1] < means[2])
    ref = [s["initial_controller"]["success_rate_last100"] for s in summaries if "initial_controller" in s]
    if ref:
        out["initial_controller"] = {"success_rate_last100": float(np.mean(ref)), "seeds": ref}
    return out
