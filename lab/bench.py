"""`lab bench`: median cost of each stage of the control loop and the steps per second it allows.

Components are timed on the snapshots of a seeded random walk (so images change as in a run), in blocks
of calls; each figure is the median over blocks of the mean cost per call, in microseconds. One core.
"""

from __future__ import annotations

import time
from collections.abc import Callable

import numpy as np

from lab.config import load_scenario
from lab.experiments.random_walk import RandomWalk
from lab.sim import Simulation, seeded


def _median_us(fn: Callable[[int], object], repeats: int, block: int = 50) -> float:
    """Median over blocks of the mean cost of fn(i) in microseconds."""
    for i in range(min(block, repeats)):  # warm up
        fn(i)
    means = []
    i = 0
    while i < repeats:
        n = min(block, repeats - i)
        t0 = time.perf_counter()
        for j in range(i, i + n):
            fn(j)
        means.append((time.perf_counter() - t0) / n * 1e6)
        i += n
    return float(np.median(means))


def _interleaved_median_us(fns: dict[str, Callable[[int], object]], repeats: int, block: int = 50) -> dict[str, float]:
    """Like :func:`_median_us` for several functions whose blocks alternate, so that a shared machine's load
    falls on all of them alike (their ratio is then fair)."""
    for fn in fns.values():
        for i in range(min(block, repeats)):
            fn(i)
    means: dict[str, list[float]] = {k: [] for k in fns}
    i = 0
    while i < repeats:
        n = min(block, repeats - i)
        for k, fn in fns.items():
            t0 = time.perf_counter()
            for j in range(i, i + n):
                fn(j)
            means[k].append((time.perf_counter() - t0) / n * 1e6)
        i += n
    return {k: float(np.median(v)) for k, v in means.items()}


def bench_shoot_env(repeats: int = 2000) -> dict[str, float]:
    """``lab/Shoot-v0``'s env.step beside the plain headless loop of the same scenario (ch3-shoot: one 80 x 60
    perspective camera), both from seed 0 with the same random primitives and a reset at each trial's end:
    the same trajectories, so the difference is what the environment adds (features, wrappers)."""
    import gymnasium as gym

    from lab.world.actions import primitives

    env = gym.make("lab/Shoot-v0")
    env.reset(seed=0)
    sim = Simulation(env.unwrapped.scenario, seed=0)
    sim.reset()
    prims = [tuple(p) for p in primitives(sim.scenario.actions).tolist()]
    actions = np.random.default_rng(2).integers(0, len(prims), 4096).tolist()

    def plain(i: int) -> None:
        if sim.step(prims[actions[i % 4096]]).outcome.done:
            sim.reset()

    def env_step(i: int) -> None:
        _, _, terminated, truncated, _ = env.step(actions[i % 4096])
        if terminated or truncated:
            env.reset()

    t = _interleaved_median_us({"loop": plain, "env": env_step}, repeats)
    env.close()
    return {"shoot_loop_us": t["loop"], "shoot_env_step_us": t["env"]}


def median_of_runs(runs: list[dict]) -> dict:
    """One result from several runs of a benchmark: each number's median, and under ``runs`` every run's
    numbers (a shared machine's noise is in their spread). One run is returned as it is."""
    if len(runs) == 1:
        return runs[0]
    out: dict = {}
    for k, v in runs[0].items():
        vals = [r.get(k) for r in runs]
        if all(isinstance(x, (int, float)) and not isinstance(x, bool) for x in vals):
            out[k] = round(float(np.median(vals)), 3)
        else:
            out[k] = v
    out["runs"] = {k: [r.get(k) for r in runs] for k in runs[0] if isinstance(out.get(k), float)}
    return out


def bench(repeats: int = 2000, scenario: str = "random-walk", ch3_scenario: str = "pca-goal") -> dict:
    sc = load_scenario(scenario)
    sim = Simulation(sc, seed=0)
    walk = RandomWalk(sc.walk, seeded(1, 1)[0])
    sim.reset()
    snaps = [sim.world.step(walk.act()) for _ in range(min(repeats, 500))]
    senses = sim.senses
    out: dict[str, float] = {}
    out["physics_step_us"] = _median_us(lambda i: sim.world.step(walk.act()), repeats)
    noise_free = senses.pixel_sigma == 0.0  # then the loop's vision reads palette indices (Senses.observe)
    for cam in senses.cameras:
        c, det = senses.cameras[cam], senses.detectors[cam]
        render, detect = (c.render_index, det.detect_index) if noise_free else (c.render, det.detect)
        out[f"{cam}_render_us"] = _median_us(lambda i, r=render: r(snaps[i % len(snaps)]), repeats)
        frames = [render(s).copy() for s in snaps[:100]]
        out[f"{cam}_features_us"] = _median_us(lambda i, d=detect, fr=frames: d(fr[i % len(fr)]), repeats)
    sim.reset()
    out["full_loop_us"] = _median_us(lambda i: sim.step(walk.act()), repeats)
    # chapter 3: one perspective camera (65 deg), ball and goal, no omni camera
    sc3 = load_scenario(ch3_scenario, ["ball.enabled=true"])
    sim3 = Simulation(sc3, seed=0)
    sim3.reset()
    out["ch3_loop_us"] = _median_us(lambda i: sim3.step(walk.act()), repeats)
    out.update(bench_shoot_env(repeats))
    bound = out["physics_step_us"] + sum(out[f"{c}_render_us"] + out[f"{c}_features_us"] for c in senses.cameras)
    result = {k: round(v, 1) for k, v in out.items()}
    result["steps_per_s_full"] = round(1e6 / out["full_loop_us"])
    result["steps_per_s_ch3"] = round(1e6 / out["ch3_loop_us"])
    result["steps_per_s_shoot_loop"] = round(1e6 / out["shoot_loop_us"])
    result["steps_per_s_shoot_env"] = round(1e6 / out["shoot_env_step_us"])
    result["shoot_env_over_loop"] = round(out["shoot_loop_us"] / out["shoot_env_step_us"], 3)
    result["component_bound_steps_per_s"] = round(1e6 / bound)
    result["full_over_bound"] = round(result["steps_per_s_full"] / result["component_bound_steps_per_s"], 3)
    return result
