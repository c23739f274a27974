"""approach: the scripted initial controller of 5.5.2 -- turn until the object is centred, then drive on.

It shows the world working end to end (physics -> camera -> vision -> motor command): from random starts
the robot turns toward the ball (or the goal) seen in its perspective camera and drives to it. A trial
succeeds when the robot touches the ball (or its front reaches the goal line).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from lab.agent import run_trial
from lab.config import Scenario, param
from lab.experiments.base import RunContext, draw_field, pyplot, save_figure, write_csv
from lab.sense.features import centroid
from lab.sense.senses import Percept
from lab.sim import Simulation, Step

BUDGET = "trials"


@dataclass(frozen=True)
class ApproachConfig:
    """[approach]: the initial controller of 5.5.2."""

    target: str = param("ball", "The object to approach.", choices=("ball", "goal"))
    camera: str = param("perspective", "The camera the controller looks with.", choices=("perspective", "omni"))
    centred: float = param(0.12, "|x - 0.5| below which the object counts as centred.", lo=0.0, hi=0.5)
    turn: float = param(0.5, "Wheel torque magnitude while turning on the spot.", lo=0.05, hi=1.0)
    forward: float = param(0.8, "Wheel torque while driving forward.", lo=0.05, hi=1.0)
    gain: float = param(1.2, "Steering gain on the centroid offset while driving.", lo=0.0, hi=10.0)


SECTIONS = {"approach": ApproachConfig}


def controller(percept: Percept, cfg: ApproachConfig) -> np.ndarray:
    """Turn toward the object (the side it was lost to) until centred, then drive forward steering on it."""
    c = centroid(percept, cfg.camera, cfg.target)
    if not c.seen:
        side = c.lost if c.lost else 1
        return np.array([cfg.turn, -cfg.turn]) * side  # lost into the right -> turn right
    off = c.x - 0.5
    if cfg.camera == "omni":  # in the mirror, ahead is up: bearing from the image centre
        off = float(np.arctan2(c.x - 0.5, 0.5 - c.y)) / np.pi
    if abs(off) > cfg.centred:
        return np.array([cfg.turn, -cfg.turn]) * np.sign(off)
    steer = cfg.gain * off
    return np.clip(np.array([cfg.forward + steer, cfg.forward - steer]), -1, 1)


class Approach:
    """The controller as an :class:`~lab.agent.Agent` (it does not learn)."""

    name = "approach"

    def __init__(self, cfg: ApproachConfig):
        self.cfg = cfg
        self.torques = np.zeros(2)

    def begin_trial(self, step: Step) -> None:
        self.torques = np.zeros(2)

    def act(self, step: Step) -> np.ndarray:
        self.torques = controller(step.percept, self.cfg)
        return self.torques

    def end_trial(self, step: Step) -> None:
        pass

    def snapshot(self) -> dict:
        return {"torques": tuple(self.torques.tolist()), "target": self.cfg.target}

    def handle(self, command: object) -> bool:
        return False

    def save(self) -> dict:
        return {}

    def restore(self, state: dict) -> None:
        pass


def make_agent(scenario: Scenario, rng: np.random.Generator) -> Approach:
    return Approach(scenario.approach)


def reached_fn(scenario: Scenario, sim: Simulation):
    """Reached when the robot touches the ball (or its front reaches the goal line)."""
    cfg = scenario.approach
    hx, front = scenario.field.length / 2, scenario.robot.length / 2

    def reached(percept: Percept) -> bool:
        s = sim.snapshot
        if cfg.target == "ball":
            return "touch" in s.events
        return s.robot.x + front * np.cos(s.robot.heading) >= hx - 0.05

    return reached


def run(scenario: Scenario, ctx: RunContext) -> dict:
    cfg = scenario.approach
    sim = Simulation(scenario)
    sim.is_reached = reached_fn(scenario, sim)
    agent = make_agent(scenario, np.random.default_rng(scenario.run.seed))
    trials = scenario.run.trials
    rows, paths = [], []
    with ctx.bar(trials, scenario.name, unit="trial") as bar:
        for trial in range(trials):
            path: list[tuple[float, float]] = []

            def on_step(st: Step, trial: int, path=path) -> None:
                ctx.record(st, trial)
                path.append((st.snapshot.robot.x, st.snapshot.robot.y))

            st, steps = run_trial(sim, agent, trial, on_step=on_step)
            result = st.outcome.result
            rows.append({"trial": trial, "result": result, "steps": steps, "time_s": st.snapshot.time})
            paths.append(np.array(path))
            ctx.event(f"trial {trial}: {result} after {steps} steps")
            bar.update()
    ctx.save_learner(agent, scenario, {"steps": sum(r["steps"] for r in rows), "trials": trials}, sim=sim)
    write_csv(ctx.out / "metrics.csv", rows)
    plt = pyplot()
    fig, ax = plt.subplots(figsize=(7, 5))
    draw_field(ax, scenario.field)
    for p, r in zip(paths[:12], rows[:12], strict=False):
        ax.plot(p[:, 0], p[:, 1], lw=1, color="tab:green" if r["result"] == "reached" else "tab:red")
        ax.plot(p[0, 0], p[0, 1], "k.", ms=4)
    ax.set_title(f"{scenario.name}: first trials (green: reached the {cfg.target})")
    save_figure(fig, ctx.out / "trajectories.png")
    ok = [r["steps"] for r in rows if r["result"] == "reached"]
    return {"trials": trials, "success_rate": len(ok) / trials,
            "median_steps": float(np.median(ok)) if ok else None}
