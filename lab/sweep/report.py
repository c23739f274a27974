"""A sweep's results, from what its folder holds: ``sweep.csv`` (one row per run: the grid values, the seed,
every scalar of its summary), ``sweep.json`` (per cell: mean, s.d., standard error and n of each number) and
one figure per main metric (``sweep_METRIC.png``: the cells side by side, each seed a dot, the mean with a bar
of one s.d.).

The report reads every ``DIR/CELL/seed-S/summary.json``. A run's cell is given by the keys of its resolved
configuration (recorded in the summary's ``provenance``) that the sweep varied -- the ``--grid`` keys in
``sweep.json`` and any other key whose value differs between the runs there -- so the report can be rebuilt
from the folders alone (``lab sweep --report DIR``).
"""

from __future__ import annotations

import json
import math
import re
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from lab.experiments.base import pyplot, save_figure, write_csv, write_json
from lab.provenance import provenance
from lab.sweep.grid import IGNORED_KEYS, cell_label, format_value, read_summary, recorded_config

# The metrics drawn per scenario kind (summary keys, nested ones dotted); other kinds: their first numbers.
MAIN_METRICS: dict[str, tuple[str, ...]] = {
    "ch3": ("success_rate_last100", "n_states", "trials_to_50", "baseline.success_rate_last100"),
    "ch4": ("reach.success_rate", "reach.median_steps", "coverage"),
    "approach": ("success_rate", "median_steps"),
    "random-walk": ("distance_m",),
    "pca-goal": ("contribution_ratio_pct.0",),
}
NOT_METRICS = ("seed", "wall_s", "steps", "trials")
MAX_LIST = 16  # lists of numbers up to this length are spread over columns KEY.0, KEY.1, ...


def scalars(summary: dict[str, Any], prefix: str = "") -> dict[str, Any]:
    """Every scalar of a summary (numbers, booleans, strings, nulls), nested keys dotted ('baseline.n_states',
    'modules_per_layer.0'); the provenance and longer lists are left out."""
    out: dict[str, Any] = {}
    for k, v in summary.items():
        if not prefix and k == "provenance":
            continue
        name = f"{prefix}{k}"
        if isinstance(v, dict):
            out.update(scalars(v, name + "."))
        elif isinstance(v, list):
            if len(v) <= MAX_LIST and all(x is None or isinstance(x, (int, float, str)) for x in v):
                out.update({f"{name}.{i}": x for i, x in enumerate(v)})
        elif v is None or isinstance(v, (int, float, str)):
            out[name] = v
    return out


def number(v: Any) -> float | None:
    """A value as a float for statistics (booleans as 0 / 1), or None."""
    if isinstance(v, bool):
        return float(v)
    if isinstance(v, (int, float)) and math.isfinite(v):
        return float(v)
    return None


def stats(values: Sequence[Any]) -> dict[str, float | int | None]:
    """Mean, sample s.d. (n - 1), standard error of the mean (s.d. / sqrt n) and n, over the numbers given
    (nulls and strings skipped; s.d. and s.e. need two numbers)."""
    v = np.array([x for x in map(number, values) if x is not None], float)
    n = int(v.size)
    mean = float(v.mean()) if n else None
    sd = float(v.std(ddof=1)) if n > 1 else None
    return {"mean": mean, "sd": sd, "sem": sd / math.sqrt(n) if sd is not None else None, "n": n}


@dataclass
class RunResult:
    folder: str  # CELL/seed-S, relative to the sweep folder
    seed: int | None
    config: dict[str, Any]
    summary: dict[str, Any]


def collect(out: Path) -> list[RunResult]:
    """Every finished run in a sweep folder (a readable summary.json in CELL/seed-S)."""
    found = []
    for path in sorted(out.glob("*/seed-*/summary.json")):
        summary = read_summary(path.parent)
        if summary is None:
            continue
        found.append(RunResult(str(path.parent.relative_to(out)), summary.get("seed"),
                               recorded_config(summary) or {}, summary))
    return found


def _flat_config(config: dict[str, Any]) -> dict[str, Any]:
    return {f"{s}.{k}": v for s, table in config.items() if isinstance(table, dict) for k, v in table.items()}


def varied_keys(runs: Sequence[RunResult], declared: Sequence[str] = ()) -> list[str]:
    """The keys that tell the cells apart: those declared by --grid, then any other whose value differs."""
    flats = [_flat_config(r.config) for r in runs]
    skip = {"run.seed", *(f"{s}.{k}" for s, k in IGNORED_KEYS)}
    keys = [k for k in declared if k not in skip]
    for k in dict.fromkeys(k for f in flats for k in f):
        if k in skip or k in keys:
            continue
        if len({json.dumps(f.get(k), sort_keys=True) for f in flats}) > 1:
            keys.append(k)
    return keys


def _order(value: Any, known: list[Any]) -> tuple:
    if value in known:
        return (0, known.index(value), "")
    n = number(value)
    return (1, n if n is not None else math.inf, json.dumps(value, sort_keys=True))


def report(out: Path, sweep: dict[str, Any] | None = None) -> dict[str, Any]:
    """Write sweep.csv, sweep.json and the figures from the runs in ``out``; returns what sweep.json holds.
    ``sweep`` describes the sweep (scenario, grid, seeds...); without it, what sweep.json said is kept."""
    if sweep is None:
        try:
            old = json.loads((out / "sweep.json").read_text())
        except (OSError, ValueError):
            old = {}
        sweep = old.get("sweep", {}) if isinstance(old, dict) else {}
    declared = dict(sweep.get("grid", {}))
    runs = collect(out)
    keys = varied_keys(runs, list(declared))
    cells: dict[str, dict[str, Any]] = {}
    rows = []
    for r in runs:
        flat = _flat_config(r.config)
        values = {k: flat.get(k) for k in keys}
        label = cell_label(values)
        cell = cells.setdefault(label, {"cell": label, "grid": values, "seeds": [], "runs": [], "commits": [],
                                        "scalars": []})
        sc = scalars(r.summary)
        git = r.summary.get("provenance", {}).get("git")
        if git not in cell["commits"]:  # where the runs came from: the commits they ran at (and whether dirty)
            cell["commits"].append(git)
        cell["seeds"].append(r.seed)
        cell["runs"].append(r.folder)
        cell["scalars"].append(sc)
        rows.append({"cell": label, **values, "seed": r.seed, "folder": r.folder,
                     **{k: v for k, v in sc.items() if k != "seed"}})
    ordered = sorted(cells.values(), key=lambda c: tuple(_order(c["grid"][k], list(declared.get(k, [])))
                                                          for k in keys))
    for c in ordered:
        order = np.argsort([s if s is not None else -1 for s in c["seeds"]], kind="stable")
        for k in ("seeds", "runs", "scalars"):
            c[k] = [c[k][i] for i in order]
    rows.sort(key=lambda row: ([c["cell"] for c in ordered].index(row["cell"]), row["seed"] or 0))
    for c in ordered:
        names = dict.fromkeys(k for sc in c["scalars"] for k in sc)
        c["metrics"] = {k: stats([sc.get(k) for sc in c["scalars"]]) for k in names
                        if k != "seed" and any(number(sc.get(k)) is not None for sc in c["scalars"])}
        del c["scalars"]
    if rows:
        write_csv(out / "sweep.csv", rows)
    else:
        (out / "sweep.csv").unlink(missing_ok=True)
    kind = next((r.config.get("scenario", {}).get("kind") for r in runs), None)
    metrics = main_metrics(kind, ordered)
    for stale in out.glob("sweep_*.png"):
        stale.unlink()
    scenario = sweep.get("scenario") or next((r.summary.get("scenario") for r in runs), None)
    figures = [name for m in metrics if (name := _figure(out, m, ordered, runs, scenario))]
    result = {"sweep": sweep, "provenance": provenance(), "grid_keys": keys, "n_runs": len(runs),
              "metrics": metrics, "figures": figures, "cells": ordered}
    write_json(out / "sweep.json", result)
    return result


def main_metrics(kind: str | None, cells: Sequence[dict[str, Any]]) -> list[str]:
    """The metrics to draw: the kind's main ones that some run has, else its first four numbers."""
    have = dict.fromkeys(k for c in cells for k in c["metrics"])
    chosen = [m for m in MAIN_METRICS.get(kind or "", ()) if m in have]
    return chosen or [k for k in have if k not in NOT_METRICS][:4]


def _figure(out: Path, metric: str, cells: Sequence[dict[str, Any]], runs: Sequence[RunResult],
            scenario: str | None) -> str | None:
    """The cells side by side: each seed's value a dot, the mean a bar with one s.d. either side."""
    by_folder = {r.folder: scalars(r.summary) for r in runs}
    plt = pyplot()
    fig, ax = plt.subplots(figsize=(max(4.5, 1.2 * len(cells) + 2), 4))
    drawn = False
    for i, c in enumerate(cells):
        vals = [number(by_folder[f].get(metric)) for f in c["runs"]]
        vals = [v for v in vals if v is not None]
        if not vals:
            continue
        drawn = True
        jitter = np.linspace(-0.15, 0.15, len(vals)) if len(vals) > 1 else np.zeros(1)
        ax.plot(i + jitter, vals, "o", color="tab:blue", alpha=0.6, ms=5)
        s = c["metrics"][metric]
        ax.errorbar(i + 0.3, s["mean"], yerr=s["sd"] or 0, fmt="_", color="black", ms=14, capsize=4, lw=1.5)
    if not drawn:
        plt.close(fig)
        return None
    ax.set_xticks(range(len(cells)))
    keys = list(cells[0]["grid"])
    if len(keys) == 1:  # one key: its values on the axis
        ax.set_xlabel(keys[0])
        labels = [format_value(c["grid"][keys[0]]) for c in cells]
    else:
        labels = [c["cell"].replace(", ", "\n") for c in cells]
    ax.set_xticklabels(labels, fontsize=8,
                       rotation=30 if len(cells) > 4 else 0, ha="right" if len(cells) > 4 else "center")
    ax.set_xlim(-0.6, len(cells) - 0.4)
    ax.set_ylabel(metric)
    n = sorted({c["metrics"].get(metric, {}).get("n", 0) for c in cells})
    ax.set_title(f"{scenario or ''}: {metric}\n(dots: seeds, {'/'.join(map(str, n))} per cell; bar: mean ± 1 s.d.)",
                 fontsize=9)
    ax.grid(axis="y", alpha=0.3)
    name = "sweep_" + re.sub(r"[^A-Za-z0-9._-]", "_", metric) + ".png"
    save_figure(fig, out / name)
    return name
