"""What every experiment uses: the run context (output folder, progress bar, recorder) and writers."""

from __future__ import annotations

import csv
import json
import math
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Protocol

import numpy as np

from lab.sim import Step


class Recorder(Protocol):
    """Receives what a run produces (implemented by lab.record for rerun recordings)."""

    def step(self, step: Step, trial: int, learner: Mapping[str, Any] | None = None) -> None: ...

    def event(self, text: str, level: str = "INFO") -> None: ...

    def close(self) -> None: ...


@dataclass
class RunContext:
    """Where and how an experiment runs."""

    out: Path
    progress: bool = True
    recorder: Recorder | None = None
    checkpoint_every: int | None = None  # write out/learner.npz every this many steps or trials
    resume: Any = None  # a lab.learnerfile.LearnerFile to continue from (lab run --resume)
    saves: int = 0  # learner files written
    save_s: float = 0.0  # seconds spent writing them
    last_save_s: float = 0.0  # seconds the last one took

    def bar(self, total: int, desc: str, unit: str = "step", initial: int = 0):
        from tqdm import tqdm

        return tqdm(total=total, desc=desc, unit=unit, disable=not self.progress, dynamic_ncols=True,
                    mininterval=0.5, initial=initial)

    def checkpoint_due(self, count: int) -> bool:
        return bool(self.checkpoint_every) and count % self.checkpoint_every == 0

    def save_learner(self, agent: Any, scenario: Any, counters: Mapping[str, int], *, sim: Any = None,
                     run: Any = None, phase: str = "", state: Mapping[str, Any] | None = None) -> Path:
        """Write (atomically) out/learner.npz: the agent, its simulation and the experiment's progress."""
        import time

        from lab.learnerfile import FILE_NAME, save_learner

        t0 = time.perf_counter()
        path = self.out / FILE_NAME
        save_learner(path, agent, scenario, scenario.run.seed, counters, sim=sim, run=run, phase=phase, state=state)
        self.saves += 1
        self.last_save_s = time.perf_counter() - t0
        self.save_s += self.last_save_s
        return path

    def record(self, step: Step, trial: int, learner: Mapping[str, Any] | None = None) -> None:
        if self.recorder is not None:
            self.recorder.step(step, trial, learner)

    def event(self, text: str, level: str = "INFO") -> None:
        if self.recorder is not None:
            self.recorder.event(text, level)


def write_csv(path: Path, rows: Sequence[Mapping[str, Any]]) -> None:
    """One row per dict; the header is the union of keys in first-seen order."""
    keys: dict[str, None] = {}
    for r in rows:
        keys.update(dict.fromkeys(r))
    with open(path, "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=list(keys))
        w.writeheader()
        for r in rows:
            w.writerow({k: _plain(v) for k, v in r.items()})


def _plain(v: Any) -> Any:
    if isinstance(v, (np.floating, float)):
        return "" if math.isnan(float(v)) else round(float(v), 6)
    if isinstance(v, np.integer):
        return int(v)
    return v


def jsonable(obj: Any) -> Any:
    """Numbers, lists and dicts only (numpy scalars and arrays converted, NaN -> None)."""
    if isinstance(obj, Mapping):
        return {str(k): jsonable(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [jsonable(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return jsonable(obj.tolist())
    if isinstance(obj, (np.integer,)):
        return int(obj)
    if isinstance(obj, (np.floating, float)):
        f = float(obj)
        return None if math.isnan(f) or math.isinf(f) else f
    if isinstance(obj, (np.bool_,)):
        return bool(obj)
    return obj


def write_json(path: Path, obj: Any) -> None:
    path.write_text(json.dumps(jsonable(obj), indent=2) + "\n")


def save_figure(fig: Any, path: Path) -> None:
    fig.savefig(path, dpi=110, bbox_inches="tight")
    import matplotlib.pyplot as plt

    plt.close(fig)


def pyplot():
    """matplotlib's pyplot on the headless Agg backend (imported lazily: only figures need it)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def draw_field(ax: Any, field: Any) -> None:
    """The field's walls and goal seen from above, for trajectory plots."""
    from lab.world.field import build_field

    g = build_field(field)
    for a, b in g.wall_segments:
        ax.plot([a[0], b[0]], [a[1], b[1]], color="0.3", lw=1.5)
    hx, y0, y1 = g.goal_mouth
    ax.plot([hx, hx], [y0, y1], color="tab:blue", lw=3)
    ax.set_aspect("equal")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")


def mean_of(values: Iterable[float | None]) -> float | None:
    vals = [v for v in values if v is not None]
    return float(np.mean(vals)) if vals else None
