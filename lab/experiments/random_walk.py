"""random-walk: the robot drives with random wheel torques; shows the world, both cameras and features.

Each random command is held for a random number of control steps (like the thesis's random exploration
of 4.3.2). Outputs: metrics.csv (one row per step: poses, detections), a top-down trajectory, camera
frames at a few steps, and how often each object was seen by each camera.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from lab.config import Scenario, param
from lab.experiments.base import RunContext, draw_field, pyplot, save_figure, write_csv
from lab.sense.features import centroid
from lab.sim import Simulation, Step, seeded

BUDGET = "steps"


@dataclass(frozen=True)
class WalkConfig:
    """[walk]: the random exploration policy."""

    hold_min: int = param(5, "Fewest control steps a random command is held.", lo=1, hi=10000)
    hold_max: int = param(40, "Most control steps a random command is held.", lo=1, hi=10000)
    forward_bias: float = param(0.3, "Added to both random torques so the robot tends to move forward.",
                                lo=-1.0, hi=1.0)

    def check(self) -> str:
        return "hold_min must not exceed hold_max" if self.hold_min > self.hold_max else ""


SECTIONS = {"walk": WalkConfig}


class RandomWalk:
    """Random torque pairs held for random durations (seeded); an :class:`~lab.agent.Agent`."""

    name = "random-walk"

    def __init__(self, cfg: WalkConfig, rng: np.random.Generator):
        self.cfg, self.rng = cfg, rng
        self.left = 0
        self.torques = np.zeros(2)

    def act(self, step: Step | None = None) -> np.ndarray:
        if self.left <= 0:
            self.torques = np.clip(self.rng.uniform(-1, 1, 2) + self.cfg.forward_bias, -1, 1)
            self.left = int(self.rng.integers(self.cfg.hold_min, self.cfg.hold_max + 1))
        self.left -= 1
        return self.torques

    def begin_trial(self, step: Step) -> None:
        self.left = 0

    def end_trial(self, step: Step) -> None:
        pass

    def snapshot(self) -> dict:
        return {"torques": tuple(self.torques.tolist()), "hold_left": self.left}

    def handle(self, command: object) -> bool:
        return False

    def save(self) -> dict:
        return {"rng": self.rng.bit_generator.state, "left": self.left, "torques": self.torques.tolist()}

    def restore(self, state: dict) -> None:
        self.rng.bit_generator.state = state["rng"]
        self.left, self.torques = state["left"], np.array(state["torques"])


def make_agent(scenario: Scenario, rng: np.random.Generator) -> RandomWalk:
    return RandomWalk(scenario.walk, rng)


def run(scenario: Scenario, ctx: RunContext) -> dict:
    steps = scenario.run.steps
    sim = Simulation(scenario)
    (policy_rng,) = seeded(sim.seed + 1, 1)
    walk = make_agent(scenario, policy_rng)
    walk.begin_trial(sim.reset())
    rows = []
    frames: dict[int, dict[str, np.ndarray]] = {}
    keep = set(np.linspace(0, steps - 1, 4).astype(int).tolist())
    seen = {}
    with ctx.bar(steps, scenario.name) as bar:
        for i in range(steps):
            st = sim.step(walk.act())
            ctx.record(st, 0)
            s = st.snapshot
            row = {"step": s.step, "time": s.time, "robot_x": s.robot.x, "robot_y": s.robot.y,
                   "robot_heading": s.robot.heading, "torque_l": s.torques[0], "torque_r": s.torques[1]}
            if s.ball is not None:
                row.update(ball_x=s.ball[0], ball_y=s.ball[1])
            if st.percept is not None:
                for cam, view in st.percept.views.items():
                    for obj in view.blobs:
                        c = centroid(st.percept, cam, obj)
                        row[f"{cam}_{obj}_seen"] = int(c.seen)
                        row[f"{cam}_{obj}_x"] = c.x
                        row[f"{cam}_{obj}_y"] = c.y
                        row[f"{cam}_{obj}_lost"] = c.lost
                        seen[f"{cam}/{obj}"] = seen.get(f"{cam}/{obj}", 0) + int(c.seen)
                if i in keep:
                    frames[s.step] = {k: v.image for k, v in st.percept.views.items()}
            rows.append(row)
            bar.update()
    ctx.save_learner(walk, scenario, {"steps": steps, "trials": 0}, sim=sim)
    write_csv(ctx.out / "metrics.csv", rows)
    _figures(scenario, rows, frames, ctx)
    return {"steps": steps, "seen_fraction": {k: v / steps for k, v in seen.items()},
            "distance_m": float(np.sum(np.hypot(np.diff([r["robot_x"] for r in rows]),
                                                np.diff([r["robot_y"] for r in rows]))))}


def _figures(scenario: Scenario, rows: list[dict], frames: dict[int, dict[str, np.ndarray]],
             ctx: RunContext) -> None:
    plt = pyplot()
    fig, ax = plt.subplots(figsize=(7, 5))
    draw_field(ax, scenario.field)
    ax.plot([r["robot_x"] for r in rows], [r["robot_y"] for r in rows], lw=0.8, label="robot")
    if "ball_x" in rows[0]:
        ax.plot([r["ball_x"] for r in rows], [r["ball_y"] for r in rows], lw=0.8, color="tab:orange",
                label="ball")
    ax.legend(loc="upper left")
    ax.set_title(f"{scenario.name}: top-down trajectory ({len(rows)} steps)")
    save_figure(fig, ctx.out / "trajectory.png")
    if frames:
        cams = list(next(iter(frames.values())))
        fig, axes = plt.subplots(len(cams), len(frames), figsize=(3 * len(frames), 2.6 * len(cams)),
                                 squeeze=False)
        for j, (step, imgs) in enumerate(sorted(frames.items())):
            for i, cam in enumerate(cams):
                axes[i][j].imshow(imgs[cam])
                axes[i][j].set_title(f"{cam} @ step {step}", fontsize=8)
                axes[i][j].axis("off")
        save_figure(fig, ctx.out / "cameras.png")
