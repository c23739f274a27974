"""A sweep's plan: the grid axes (``--grid SECTION.KEY=V1,V2,...``), their cells times the seeds, and each run's
resolved configuration and folder.

Everything is checked before anything runs: every grid value on its own (the same one-line errors as
``--set``, naming ``--grid``), then every cell as a whole (cross-key checks such as ``hold_min <= hold_max``).
A run is finished when its folder holds a ``summary.json`` whose recorded configuration (``provenance``) is
the run's resolved configuration: that is what makes a sweep resumable.
"""

from __future__ import annotations

import hashlib
import itertools
import json
import re
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from lab.config import Scenario, load_scenario, parse_override
from lab.errors import UserError

# Keys of the resolved configuration that do not change a result (ignored when deciding whether a run is done).
IGNORED_KEYS = (("run", "progress"),)


@dataclass(frozen=True)
class Axis:
    """One ``--grid`` flag: a key and the values it takes (as typed, each a TOML literal)."""

    section: str
    key: str
    raw: tuple[str, ...]

    @property
    def name(self) -> str:
        return f"{self.section}.{self.key}"


@dataclass(frozen=True)
class Cell:
    """One combination of grid values; ``values`` are the resolved (validated) values by ``section.key``."""

    values: dict[str, Any]
    overrides: tuple[str, ...]
    folder: str

    @property
    def label(self) -> str:
        return cell_label(self.values)


@dataclass(frozen=True)
class Run:
    """One cell with one seed: what `lab run` gets (scenario, overrides) and where its outputs go."""

    cell: Cell
    seed: int
    overrides: tuple[str, ...]
    folder: str  # relative to the sweep's output folder: CELL/seed-S
    config: dict[str, Any]  # the resolved configuration, canonical (see :func:`canonical`)


@dataclass(frozen=True)
class Plan:
    scenario: str  # as the user gave it (a name from scenarios/ or a path): what each run loads
    name: str  # the scenario's name
    kind: str
    axes: tuple[Axis, ...]
    base_overrides: tuple[str, ...]  # --set and the budget flags
    seeds: tuple[int, ...]
    cells: tuple[Cell, ...]
    runs: tuple[Run, ...]

    def describe(self) -> dict[str, Any]:
        """What sweep.json records of the sweep's definition."""
        return {"scenario": self.name, "kind": self.kind, "grid": {c: v for c, v in self.grid_values().items()},
                "seeds": list(self.seeds), "overrides": list(self.base_overrides), "cells": len(self.cells),
                "runs": len(self.runs)}

    def grid_values(self) -> dict[str, list[Any]]:
        out: dict[str, list[Any]] = {a.name: [] for a in self.axes}
        for cell in self.cells:
            for k, v in cell.values.items():
                if v not in out[k]:
                    out[k].append(v)
        return out


def split_values(text: str) -> list[str]:
    """'1,2,[0, 1],"a,b"' -> ['1', '2', '[0, 1]', '"a,b"']: commas inside brackets or quotes do not split."""
    parts, depth, quote, cur = [], 0, "", []
    for ch in text:
        if quote:
            quote = "" if ch == quote else quote
        elif ch in "\"'":
            quote = ch
        elif ch in "[{":
            depth += 1
        elif ch in "]}":
            depth -= 1
        elif ch == "," and depth == 0:
            parts.append("".join(cur).strip())
            cur = []
            continue
        cur.append(ch)
    parts.append("".join(cur).strip())
    return parts


def parse_axis(text: str) -> Axis:
    """``section.key=v1,v2,...`` -> :class:`Axis` (the values are checked against the scenario later)."""
    form = "must look like section.key=v1,v2,..., e.g. noise.pixel_sigma=0,2,4"
    if "=" not in text or "." not in text.split("=", 1)[0]:
        raise UserError(f"--grid {text!r}: {form}")
    lhs, rhs = text.split("=", 1)
    section, key = lhs.strip().split(".", 1)
    raw = split_values(rhs)
    if not section or not key or any(not v for v in raw):
        raise UserError(f"--grid {text!r}: {form} (an empty value)")
    return Axis(section, key, tuple(raw))


def canonical(config: dict[str, Any]) -> dict[str, Any]:
    """A resolved configuration as plain JSON data (tuples -> lists), without the keys that change no result."""
    from lab.experiments.base import jsonable

    out = json.loads(json.dumps(jsonable(config), sort_keys=True))
    for section, key in IGNORED_KEYS:
        out.get(section, {}).pop(key, None)
    return out


def config_hash(config: dict[str, Any]) -> str:
    return hashlib.sha256(json.dumps(config, sort_keys=True).encode()).hexdigest()


def format_value(v: Any) -> str:
    return v if isinstance(v, str) else json.dumps(v, separators=(",", ":"))


def cell_label(values: dict[str, Any]) -> str:
    return ", ".join(f"{k}={format_value(v)}" for k, v in values.items()) or "default"


def _folder_name(values: dict[str, Any]) -> str:
    """A plain, readable folder name for a cell ('noise.pixel_sigma=4.0__walk.hold_max=10'); long or unusual
    names are cut and carry a hash of the values, so two cells never share a folder."""
    if not values:
        return "default"
    text = "__".join(f"{k}={format_value(v)}" for k, v in values.items())
    safe = re.sub(r"[^A-Za-z0-9._,=+\-\[\]]", "_", text)
    if safe != text or len(safe) > 100:
        digest = hashlib.sha256(json.dumps(values, sort_keys=True).encode()).hexdigest()[:8]
        safe = f"{safe[:90]}-{digest}"
    return safe


def _as_grid_error(e: UserError, axis: Axis, raw: str) -> UserError:
    """The --set error for one grid value, naming --grid (same wording otherwise), and the value if the
    message does not (a cross-key check such as 'hold_min must not exceed hold_max')."""
    msg = str(e)
    if msg.startswith("--set "):
        msg = "--grid " + msg[len("--set "):]
        msg = msg.replace(f"'{axis.name}={raw}'", repr(f"{axis.name}={','.join(axis.raw)}"), 1)
    if raw not in msg and "unknown" not in msg:
        msg += f" (the value {raw})"
    return UserError(msg)


def budget_overrides(scenario: Scenario, steps: int | None, trials: int | None) -> list[str]:
    """`lab run`'s --steps / --trials as overrides, refused where they do not bound the scenario."""
    from lab.experiments import experiment

    budget = getattr(experiment(scenario.scenario.kind), "BUDGET", "steps")
    out = []
    for flag, value in (("steps", steps), ("trials", trials)):
        if value is None:
            continue
        if flag != budget:
            raise UserError(f"lab sweep {scenario.name}: --{flag} does not apply; this scenario is bounded by "
                            f"--{budget}")
        out.append(f"run.{flag}={value}")
    return out


def make_plan(scenario: str, seeds: Sequence[int], grid: Sequence[str] = (), overrides: Sequence[str] = (),
              steps: int | None = None, trials: int | None = None) -> Plan:
    """Parse and check everything, then expand the grid: cells in the order given (the last axis fastest),
    each with every seed."""
    base_sc = load_scenario(scenario, overrides)  # --set errors first, as `lab run` gives them
    base = [*overrides, *budget_overrides(base_sc, steps, trials)]
    given = {parse_override(o)[0] + "." + parse_override(o)[1]: o for o in base}
    axes: list[Axis] = []
    for text in grid:
        axis = parse_axis(text)
        if axis.name == "run.seed":
            raise UserError(f"--grid {text!r}: the seeds are given by --seeds A-B")
        if (axis.section, axis.key) in IGNORED_KEYS:
            raise UserError(f"--grid {text!r}: {axis.name} changes no result; nothing to sweep")
        if any(a.name == axis.name for a in axes):
            raise UserError(f"--grid {axis.name}: given twice; give all its values in one --grid")
        if axis.name in given:
            flag = "--set" if given[axis.name] in overrides else f"--{axis.key}"
            raise UserError(f"--grid {axis.name}: also given by {flag}; give it in one place")
        axes.append(axis)
    # every value on its own: the --set errors, naming --grid
    resolved: list[list[tuple[str, Any]]] = []
    for axis in axes:
        vals: list[tuple[str, Any]] = []
        for raw in axis.raw:
            try:
                sc = load_scenario(scenario, [*base, f"{axis.name}={raw}"])
            except UserError as e:
                raise _as_grid_error(e, axis, raw) from None
            value = canonical(sc.to_dict())[axis.section][axis.key]
            if any(value == v for _, v in vals):
                raise UserError(f"--grid {axis.name}: the value {format_value(value)} is given twice")
            vals.append((raw, value))
        resolved.append(vals)
    cells: list[Cell] = []
    runs: list[Run] = []
    for combo in itertools.product(*resolved):
        values = {a.name: v for a, (_, v) in zip(axes, combo, strict=True)}
        cell_over = tuple(f"{a.name}={raw}" for a, (raw, _) in zip(axes, combo, strict=True))
        try:  # the cell as a whole (cross-key checks)
            load_scenario(scenario, [*base, *cell_over])
        except UserError as e:
            raise UserError(f"--grid cell {cell_label(values)}: {e}") from None
        cell = Cell(values, cell_over, _folder_name(values))
        cells.append(cell)
        for s in seeds:
            over = (*base, *cell_over, f"run.seed={s}")
            config = canonical(load_scenario(scenario, over).to_dict())
            runs.append(Run(cell, s, over, f"{cell.folder}/seed-{s}", config))
    return Plan(_portable(scenario, base_sc), base_sc.name, base_sc.scenario.kind, tuple(axes), tuple(base),
                tuple(seeds), tuple(cells), tuple(runs))


def _portable(scenario: str, sc: Scenario) -> str:
    """What each run loads: a name from scenarios/ stays a name (every node resolves it in its own lab), a file
    becomes an absolute path (a worker's current folder is not the driver's)."""
    from lab.config import SCENARIO_DIR

    if sc.path.resolve() == (SCENARIO_DIR / f"{scenario}.toml").resolve():
        return scenario
    return str(sc.path.resolve())


def recorded_config(summary: dict[str, Any]) -> dict[str, Any] | None:
    """The resolved configuration a summary.json says it ran with (None: it does not say)."""
    config = summary.get("provenance", {}).get("scenario", {}).get("config") if isinstance(summary, dict) else None
    return canonical(config) if isinstance(config, dict) else None


def read_summary(folder: Path) -> dict[str, Any] | None:
    """The folder's summary.json, or None if there is none or it is cut off (a run killed while writing)."""
    try:
        data = json.loads((folder / "summary.json").read_text())
    except (OSError, ValueError):
        return None
    return data if isinstance(data, dict) else None


def is_finished(out: Path, run: Run) -> bool:
    """Resume: the run's folder holds a summary for the same resolved configuration and seed."""
    summary = read_summary(out / run.folder)
    return summary is not None and summary.get("seed") == run.seed and recorded_config(summary) == run.config
