"""baselines: the chapter-3 learner against modern deep-RL baselines on the same shooting task (``baselines-shoot``).

One seed runs, in this order and in this process:

1. ``ch3-shoot`` itself through :func:`lab.experiments.ch3.run` (the segmenting learner and the uniform grid on
   the same seeded placements), into ``OUT/ch3/`` -- its summary, metrics and figures as ``lab run ch3-shoot``
   writes them. The control steps the ch. 3 learner used are the budget of every baseline.
2. Stable-Baselines3's DQN and PPO on ``lab/Shoot-v0`` and DQN (CNN policy) on ``lab/ShootPixels-v0``, each for
   that many control steps, seeded (SB3's ``seed`` = the run's seed; the env's first ``reset(seed)`` then
   gives the placements of ``ch3-shoot`` with that seed, trial by trial).

Hyper-parameters are SB3's defaults except what ``[baselines]`` documents (the pixel DQN's replay buffer).
Every agent's success is that of the trials it trained on (the ch. 3 learner's too: 10 % random actions;
DQN's epsilon-greedy, PPO's sampled policy).

Outputs: summary.json (``learners``: per learner ``trials``, ``trials_to_50``, ``success_rate_last100``,
``success_rate_all``, ``steps``, ``wall_s``), metrics.csv (one row per trial per learner), success_steps.png
(success rate over the last 100 trials against control steps, all learners), ch3/ (the ch3-shoot run).
"""

from __future__ import annotations

import csv
import importlib.metadata
import json
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np

from lab.config import Scenario, param
from lab.errors import UserError
from lab.experiments import ch3
from lab.experiments.base import RunContext, mean_of, pyplot, save_figure, write_csv, write_json
from lab.heap import TRAIN_MMAP_THRESHOLD, TRAIN_TRIM_THRESHOLD, tune_heap
from lab.provenance import provenance

BUDGET = "trials"  # [run] trials bounds the ch. 3 learner; the baselines get its control steps
INSTALL = "pip install -e '.[baselines]'"
LEARNERS = {  # name: (SB3 algorithm, policy, env id)
    "dqn": ("DQN", "MlpPolicy", "lab/Shoot-v0"),
    "ppo": ("PPO", "MlpPolicy", "lab/Shoot-v0"),
    "dqn-pixels": ("DQN", "CnnPolicy", "lab/ShootPixels-v0"),
}
LABELS = {"ch3": "ch. 3 learner", "grid": "uniform grid", "dqn": "SB3 DQN (features)",
          "ppo": "SB3 PPO (features)", "dqn-pixels": "SB3 DQN (pixels, CNN)"}


@dataclass(frozen=True)
class BaselinesConfig:
    """[baselines]: which SB3 learners run, for how long, and the departures from SB3's defaults."""

    learners: tuple[str, ...] = param(tuple(LEARNERS), "SB3 learners to run: any of " + ", ".join(LEARNERS) + ".")
    steps: int = param(0, "Control steps per SB3 learner; 0: the steps the ch. 3 learner used in this run.", lo=0)
    pixel_steps: int = param(0, "Control steps of dqn-pixels if smaller than the others' (its CNN is slow on "
                             "one core); 0: the same.", lo=0)
    pixel_buffer: int = param(100_000, "Replay buffer of dqn-pixels in transitions (SB3's default 1,000,000 "
                              "would hold 2 x 14.4 kB per step: 8.6 GB for 300k steps).", lo=1000)
    earlier: str = param("", "Folder of an earlier baselines-shoot run of this seed ('{seed}' stands for the seed, "
                         "e.g. runs/baselines-shoot-s0-2/seed-{seed}): its ch. 3 learner, grid and every learner "
                         "not in `learners` are read from it, not run again; empty: run the ch. 3 learner here.")
    torch_threads: int = param(1, "torch threads (the machine is shared; SB3's small networks gain little).",
                               lo=1, hi=64)

    def check(self) -> str:
        bad = [n for n in self.learners if n not in LEARNERS]
        if bad:
            return f"learners: {bad[0]!r} is not one of " + ", ".join(map(repr, LEARNERS))
        return ""


SECTIONS = {**ch3.SECTIONS, "baselines": BaselinesConfig}


def require_sb3() -> None:
    """One line naming the install command when the optional extra is missing (exit code 2)."""
    try:
        import stable_baselines3  # noqa: F401
        import torch  # noqa: F401
    except ImportError as e:
        raise UserError(f"baselines-shoot needs Stable-Baselines3 and torch ({e.name} is not installed): "
                        f"{INSTALL}") from None


class TrialLog(gym.Wrapper):
    """Records every finished trial (its result, length and the control steps used so far)."""

    def __init__(self, env: gym.Env):
        super().__init__(env)
        self.rows: list[dict[str, Any]] = []
        self.total = 0
        self._n = 0

    def reset(self, **kwargs):
        self._n = 0
        return self.env.reset(**kwargs)

    def step(self, action):
        obs, reward, terminated, truncated, info = self.env.step(action)
        self._n += 1
        self.total += 1
        if terminated or truncated:
            result = info.get("result") or "timeout"
            self.rows.append({"trial": len(self.rows), "result": result, "goal": int(result == "goal"),
                              "steps": self._n, "cum_steps": self.total})
        return obs, reward, terminated, truncated, info


def hyperparameters(name: str, cfg: BaselinesConfig) -> dict[str, Any]:
    """The keyword arguments given to the SB3 algorithm beyond (policy, env, seed): SB3's defaults but these."""
    return {"buffer_size": cfg.pixel_buffer} if name == "dqn-pixels" else {}


def train(name: str, steps: int, seed: int, cfg: BaselinesConfig, ctx: RunContext,
          checkpoint: Callable[[list[dict[str, Any]], int], None] | None = None, every: int = 10_000) -> dict[str, Any]:
    """Train one SB3 learner for `steps` control steps; its trials and the defaults it ran with. `checkpoint`
    (trials so far, steps so far) is called every `every` steps: a run stopped early keeps what it did."""
    import stable_baselines3 as sb3
    import torch
    from stable_baselines3.common.callbacks import BaseCallback

    torch.set_num_threads(cfg.torch_threads)
    tune_heap(TRAIN_MMAP_THRESHOLD, TRAIN_TRIM_THRESHOLD)  # tensors of 1-2 MB every batch (lab.heap)
    algo_name, policy, env_id = LEARNERS[name]
    env = TrialLog(gym.make(env_id))
    algo = getattr(sb3, algo_name)
    model = algo(policy, env, seed=seed, device="cpu", verbose=0, **hyperparameters(name, cfg))

    class Bar(BaseCallback):
        def __init__(self, bar):
            super().__init__()
            self.bar = bar

        def _on_step(self) -> bool:
            self.bar.update(1)
            if checkpoint is not None and env.total % every == 0:
                checkpoint(list(env.rows), env.total)
            return True

    t0 = time.perf_counter()
    with ctx.bar(steps, f"{name} (seed {seed})") as bar:
        model.learn(total_timesteps=steps, callback=Bar(bar))
    wall = time.perf_counter() - t0
    env.close()
    params = {k: _plain(getattr(model, k)) for k in ("learning_rate", "gamma", "batch_size", "buffer_size",
                                                     "learning_starts", "train_freq", "target_update_interval",
                                                     "exploration_fraction", "exploration_final_eps", "n_steps",
                                                     "n_epochs", "gae_lambda", "clip_range", "ent_coef")
              if hasattr(model, k)}
    checksum = float(sum(p.detach().abs().sum().item() for p in model.policy.parameters()))
    return {"rows": env.rows, "steps": env.total, "wall_s": round(wall, 2), "policy_checksum": round(checksum, 6),
            "steps_per_s": round(env.total / wall, 1) if wall > 0 else None,
            "algorithm": f"{algo_name}('{policy}')", "env": env_id, "changed_from_defaults":
            hyperparameters(name, cfg), "hyperparameters": params}


def _plain(v: Any) -> Any:
    if callable(v):
        return "schedule"
    if hasattr(v, "frequency"):  # TrainFreq
        return f"{v.frequency} {v.unit.value}"
    return v if isinstance(v, (int, float, str, bool)) or v is None else str(v)


def _summary(rows: list[dict[str, Any]]) -> dict[str, Any]:
    goals = np.array([r["goal"] for r in rows], float)
    return {"trials": len(rows),
            "trials_to_50": ch3.trials_to(ch3.running_rate(goals, 100)),
            "success_rate_last100": float(goals[-100:].mean()) if len(goals) else None,
            "success_rate_all": float(goals.mean()) if len(goals) else None,
            "steps": int(sum(r["steps"] for r in rows))}


def _ch3_rows(path: Path) -> dict[str, list[dict[str, Any]]]:
    """The ch. 3 learner's and the grid's trials from the ch3 run's metrics.csv."""
    with open(path, newline="") as f:
        table = list(csv.DictReader(f))
    out: dict[str, list[dict[str, Any]]] = {}
    for key, prefix in (("ch3", ""), ("grid", "baseline_")):
        if table and prefix + "goal" not in table[0]:
            continue
        total, rows = 0, []
        for i, r in enumerate(table):
            n = int(r[prefix + "steps"])
            total += n
            rows.append({"trial": i, "result": r[prefix + "result"], "goal": int(r[prefix + "goal"]), "steps": n,
                         "cum_steps": total})
        out[key] = rows
    return out


def _read_earlier(folder: Path, seed: int) -> tuple[dict[str, dict[str, Any]], dict[str, list[dict[str, Any]]]]:
    """An earlier run of this seed -- a baselines-shoot folder (finished or not), or only its ch3/ part: every
    learner's summary and trials (UserError naming the folder if it is neither)."""
    path, metrics = folder / "summary.json", folder / "metrics.csv"
    if not (path.is_file() and metrics.is_file()):
        part = folder / "ch3" / "summary.json"
        if not (part.is_file() and (folder / "ch3" / "metrics.csv").is_file()):
            raise UserError(f"[baselines] earlier = {str(folder)!r}: needs the summary.json and metrics.csv of a "
                            "baselines-shoot run, or its ch3/ folder")
        summary = json.loads(part.read_text())
        _check_seed(folder, summary, seed)
        trials = _ch3_rows(folder / "ch3" / "metrics.csv")
        return _ch3_learners(trials, summary, f"read from {folder / 'ch3'}"), trials
    summary = json.loads(path.read_text())
    if "ch3" not in summary.get("learners", {}):
        raise UserError(f"[baselines] earlier = {str(folder)!r}: not a baselines-shoot run (no ch3 learner)")
    _check_seed(folder, summary, seed)
    with open(metrics, newline="") as f:
        table = list(csv.DictReader(f))
    trials: dict[str, list[dict[str, Any]]] = {name: [] for name in summary["learners"]}  # some may have none
    for r in table:  # a learner stopped while it trained (summary: in_progress) is not taken
        if r["learner"] in trials:
            trials[r["learner"]].append({"trial": int(r["trial"]), "result": r["result"], "goal": int(r["goal"]),
                                         "steps": int(r["steps"]), "cum_steps": int(r["cum_steps"])})
    source = f"read from {folder}"
    return {k: {**v, "source": v.get("source") if str(v.get("source", "")).startswith("read") else source}
            for k, v in summary["learners"].items()}, trials


def _check_seed(folder: Path, summary: dict[str, Any], seed: int) -> None:
    if summary.get("seed") != seed:
        raise UserError(f"[baselines] earlier = {str(folder)!r}: that run has seed {summary.get('seed')}, this "
                        f"run seed {seed}")


def _ch3_learners(trials: dict[str, list[dict[str, Any]]], ch3_summary: dict[str, Any],
                  source: str) -> dict[str, dict[str, Any]]:
    learners = {key: {**_summary(rows), "source": source} for key, rows in trials.items()}
    learners["ch3"]["n_states"] = ch3_summary.get("n_states")
    learners["ch3"]["wall_s"] = ch3_summary.get("wall_s")  # learner and grid together
    return learners


def versions() -> dict[str, str | None]:
    """The deep-RL libraries' versions (summary.json's provenance has the lab's own, the commit and the machine)."""
    out = {}
    for pkg in ("stable-baselines3", "torch"):
        try:
            out[pkg] = importlib.metadata.version(pkg)
        except importlib.metadata.PackageNotFoundError:
            out[pkg] = None
    return out


def run(scenario: Scenario, ctx: RunContext) -> dict:
    require_sb3()
    cfg: BaselinesConfig = scenario.baselines
    seed = scenario.run.seed
    # 1. the chapter-3 learner and the uniform grid, as `lab run ch3-shoot` runs them (or an earlier run's)
    if cfg.earlier:
        folder = Path(cfg.earlier.replace("{seed}", str(seed)))
        learners, trials = _read_earlier(folder, seed)
        for name in cfg.learners:  # the ones asked for are trained again
            learners.pop(name, None)
            trials.pop(name, None)
    else:
        ch3_out = ctx.out / "ch3"
        ch3_out.mkdir(parents=True, exist_ok=True)
        t0 = time.perf_counter()
        ch3_summary = ch3.run(scenario, RunContext(ch3_out, progress=ctx.progress))
        ch3_summary = {"scenario": scenario.name, "seed": seed, **ch3_summary,
                       "wall_s": round(time.perf_counter() - t0, 2), "provenance": provenance(scenario)}
        write_json(ch3_out / "summary.json", ch3_summary)
        trials = _ch3_rows(ch3_out / "metrics.csv")
        learners = _ch3_learners(trials, ch3_summary, "run in this scenario: ch3/")
    # 2. the SB3 learners, for the control steps the ch. 3 learner used; what is done is saved after each one
    budget = cfg.steps or learners["ch3"]["steps"]
    out = {"scenario": scenario.name, "seed": seed, "budget_steps": budget, "learners": learners,
           "versions": versions(), "torch_threads": cfg.torch_threads}
    for name in cfg.learners:
        _save(ctx.out, {**out, "complete": False}, trials)
        steps = min(budget, cfg.pixel_steps) if name == "dqn-pixels" and cfg.pixel_steps else budget
        def checkpoint(rows: list[dict[str, Any]], done: int, name: str = name) -> None:
            _save(ctx.out, {**out, "complete": False, "in_progress": {"learner": name, "steps": done}},
                  {**trials, name: rows})

        result = train(name, steps, seed, cfg, ctx, checkpoint)
        trials[name] = result.pop("rows")
        learners[name] = {**_summary(trials[name]), "budget_steps": steps, **result}
    _save(ctx.out, {**out, "complete": True}, trials)
    _figure({k: [_curve(trials[k])] for k in trials}, ctx.out / "success_steps.png",
            f"{scenario.name}, seed {seed}: success rate (last 100 trials) against control steps")
    return {k: v for k, v in out.items() if k not in ("scenario", "seed")} | {"complete": True}


def _save(folder: Path, summary: dict[str, Any], trials: dict[str, list[dict[str, Any]]]) -> None:
    """summary.json and metrics.csv as they stand (a stopped run can be continued with [baselines] earlier)."""
    write_json(folder / "summary.json", summary)
    write_csv(folder / "metrics.csv", [{"learner": k, **r} for k, rows in trials.items() for r in rows])


# -- figures ------------------------------------------------------------------------------------------------


def _curve(rows: list[dict[str, Any]]) -> tuple[np.ndarray, np.ndarray]:
    """(control steps at each trial's end, success rate over the last 100 trials there)."""
    goals = np.array([r["goal"] for r in rows], float)
    return np.array([r["cum_steps"] for r in rows], float), ch3.running_rate(goals, 100)


def _figure(curves: dict[str, list[tuple[np.ndarray, np.ndarray]]], path: Path, title: str) -> None:
    """One line per learner (the mean over seeds on a common grid of steps, a band of one s.d.)."""
    plt = pyplot()
    fig, ax = plt.subplots(figsize=(8.5, 4.5))
    for name, runs in curves.items():
        runs = [(x, y) for x, y in runs if len(x)]
        if not runs:
            continue
        end = min(x[-1] for x, _ in runs)
        grid = np.linspace(0.0, end, 300)
        ys = np.array([np.interp(grid, x, y, left=np.nan) for x, y in runs])
        m = np.nanmean(ys, axis=0) if len(ys) > 1 else ys[0]
        line, = ax.plot(grid, m, lw=1.3, label=LABELS.get(name, name))
        if len(ys) > 1:
            sd = np.nanstd(ys, axis=0)
            ax.fill_between(grid, m - sd, m + sd, color=line.get_color(), alpha=0.18, lw=0)
    ax.set_xlabel("control steps (30 ms)")
    ax.set_ylabel("success rate (last 100 trials)")
    ax.set_ylim(-0.02, 1.02)
    ax.legend(loc="upper left", fontsize=8)
    ax.set_title(title, fontsize=10)
    save_figure(fig, path)


# -- several seeds ------------------------------------------------------------------------------------------

KEYS = ("trials", "trials_to_50", "success_rate_last100", "success_rate_all", "steps", "wall_s")


def aggregate(summaries: list[dict], ctx: RunContext) -> dict:
    """Per learner: the mean of each number over seeds and every seed's value; the figure with bands."""
    names = list(summaries[0]["learners"])
    table: dict[str, dict[str, Any]] = {}
    for name in names:
        per = [s["learners"].get(name, {}) for s in summaries]
        row: dict[str, Any] = {}
        for k in KEYS:
            vals = [p.get(k) for p in per]
            row[k] = mean_of(vals)
            row[f"{k}_seeds"] = vals
        table[name] = row
    curves: dict[str, list] = {n: [] for n in names}
    for s in summaries:
        path = ctx.out / f"seed-{s['seed']}" / "metrics.csv"
        if not path.is_file():
            continue
        with open(path, newline="") as f:
            rows = list(csv.DictReader(f))
        for n in names:
            mine = [{"goal": int(r["goal"]), "cum_steps": int(r["cum_steps"])} for r in rows if r["learner"] == n]
            curves[n].append(_curve(mine))
    _figure(curves, ctx.out / "success_steps.png",
            f"{summaries[0].get('scenario', '')}: mean of {len(summaries)} seeds (band: 1 s.d.)")
    return {"learners": table, "budget_steps_seeds": [s["budget_steps"] for s in summaries],
            "versions": summaries[0].get("versions")}
