"""Every scenario of this stage runs end to end with a tiny budget and writes its outputs."""

from __future__ import annotations

import json


def test_random_walk_writes_summary_metrics_and_figures(lab_cmd, tmp_path):
    proc = lab_cmd("run", "random-walk", "--steps", "40", "--out", str(tmp_path), "--no-progress")
    assert proc.returncode == 0, proc.stderr
    summary = json.loads((tmp_path / "summary.json").read_text())
    assert summary["steps"] == 40 and summary["wall_s"] > 0
    rows = (tmp_path / "metrics.csv").read_text().splitlines()
    assert len(rows) == 41 and "perspective_goal_x" in rows[0] and "omni_ball_seen" in rows[0]
    assert (tmp_path / "trajectory.png").stat().st_size > 1000
    assert (tmp_path / "cameras.png").stat().st_size > 1000


def test_summary_records_its_provenance(lab_cmd, tmp_path):
    import importlib.metadata as md

    proc = lab_cmd("run", "random-walk", "--steps", "5", "--set", "noise.pixel_sigma=2.5", "--out", str(tmp_path),
                   "--no-progress")
    assert proc.returncode == 0, proc.stderr
    p = json.loads((tmp_path / "summary.json").read_text())["provenance"]
    assert p["libraries"]["numpy"] == md.version("numpy") and p["libraries"]["viser"] == md.version("viser")
    assert p["libraries"]["rerun-sdk"] == md.version("rerun-sdk") and p["lab"] == md.version("lab")
    assert p["python"].count(".") == 2 and p["machine"]["cpus"] >= 1
    assert p["git"] is None or len(p["git"]["commit"]) == 40
    cfg = p["scenario"]["config"]
    assert p["scenario"]["name"] == "random-walk" and cfg["noise"]["pixel_sigma"] == 2.5 and cfg["run"]["steps"] == 5


def test_pca_goal_finds_size_as_the_first_component(lab_cmd, tmp_path):
    proc = lab_cmd("run", "pca-goal", "--set", "pca.samples=400", "--out", str(tmp_path), "--no-progress")
    assert proc.returncode == 0, proc.stderr
    s = json.loads((tmp_path / "summary.json").read_text())
    ratios = s["contribution_ratio_pct"]
    assert abs(sum(ratios) - 100) < 0.1 and ratios == sorted(ratios, reverse=True)
    assert 40 < ratios[0] < 65  # the thesis: 52 %
    # Table 3.1: PC1 ~ size, its largest weights are area and the two second moments (then y)
    assert {"area", "mu20", "mu02"} <= set(s["pc1_largest_weights"])
    assert (tmp_path / "contribution_ratio.png").exists() and (tmp_path / "weights.png").exists()


def test_approach_controller_reaches_the_ball(lab_cmd, tmp_path):
    proc = lab_cmd("run", "approach", "--trials", "4", "--out", str(tmp_path), "--no-progress")
    assert proc.returncode == 0, proc.stderr
    s = json.loads((tmp_path / "summary.json").read_text())
    assert s["success_rate"] >= 0.75
    assert len((tmp_path / "metrics.csv").read_text().splitlines()) == 5


def test_scripted_agents_follow_the_agent_protocol():
    import numpy as np

    from lab.agent import Agent, run_trial
    from lab.config import load_scenario
    from lab.experiments import approach, random_walk
    from lab.sim import Simulation

    sc = load_scenario("approach")
    sim = Simulation(sc)
    sim.is_reached = approach.reached_fn(sc, sim)
    agent = approach.make_agent(sc, np.random.default_rng(0))
    assert isinstance(agent, Agent)
    step, n = run_trial(sim, agent, max_steps=2000)
    assert step.outcome.result == "reached" and 0 < n < 2000
    walk = random_walk.make_agent(load_scenario("random-walk"), np.random.default_rng(0))
    assert isinstance(walk, Agent)
    state = walk.save()
    a = [walk.act().copy() for _ in range(50)]
    walk.restore(state)
    assert np.array_equal(a, [walk.act().copy() for _ in range(50)])
