"""Scenario configuration: frozen dataclasses loaded from TOML files and validated on load.

A scenario file has one table per section (``[field]``, ``[robot]``, ``[perspective]``, ``[learner]``...).
Every section is a frozen dataclass whose fields carry a docstring, and for numbers an allowed range or
for strings a set of choices (see :func:`param`). Errors name the file, the key, the value and what is
allowed, in one line (:class:`lab.errors.UserError`).

``[scenario] extends = "_world.toml"`` merges another file first (path relative to the scenario file), so
the world's sizes are written and documented once. ``--set section.key=value`` overrides are applied last;
the value is read as a TOML literal (``--set run.trials=20``, ``--set noise.pixel_sigma=4.0``).
"""

from __future__ import annotations

import dataclasses
import math
import os
import tomllib
import typing
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from lab.errors import UserError

SCENARIO_DIR = Path(os.environ.get("LAB_SCENARIOS", Path(__file__).resolve().parent.parent / "scenarios"))


def param(default: Any, doc: str, *, lo: float | None = None, hi: float | None = None,
          choices: Sequence[str] | None = None) -> Any:
    """A configuration field with a docstring and its allowed values (range for numbers, choices for str)."""
    if isinstance(default, list):
        default = tuple(default)
    return field(default=default, metadata={"doc": doc, "lo": lo, "hi": hi, "choices": choices})


def describe_allowed(f: dataclasses.Field, typ: Any) -> str:
    """Human text for what a field accepts, e.g. 'a number in [0, 1]'."""
    meta = f.metadata
    lo, hi, choices = meta.get("lo"), meta.get("hi"), meta.get("choices")
    if choices:
        return "one of " + ", ".join(repr(c) for c in choices)
    base, n = _base_type(typ)
    what = {bool: "true or false", int: "an integer", float: "a number", str: "a string"}[base]
    if n is not None:
        what = f"a list of {'any number of' if n < 0 else n} values, each {what}"
    if lo is not None and hi is not None:
        what += f" in [{lo:g}, {hi:g}]"
    elif lo is not None:
        what += f" >= {lo:g}"
    elif hi is not None:
        what += f" <= {hi:g}"
    return what


def _base_type(typ: Any) -> tuple[type, int | None]:
    """(element type, tuple length or -1 for variable or None for a scalar)."""
    if typing.get_origin(typ) is tuple:
        args = typing.get_args(typ)
        if len(args) == 2 and args[1] is Ellipsis:
            return args[0], -1
        return args[0], len(args)
    return typ, None


def _check_scalar(value: Any, base: type, lo: float | None, hi: float | None) -> Any:
    if base is bool:
        if not isinstance(value, bool):
            raise ValueError
        return value
    if base is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise ValueError
    elif base is float:
        if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
            raise ValueError
        value = float(value)
    elif base is str:
        if not isinstance(value, str):
            raise ValueError
        return value
    if (lo is not None and value < lo) or (hi is not None and value > hi):
        raise ValueError
    return value


def coerce(f: dataclasses.Field, typ: Any, value: Any) -> Any:
    """Check one value against its field; returns the stored value or raises ValueError."""
    meta = f.metadata
    choices = meta.get("choices")
    base, n = _base_type(typ)
    if n is None:
        out = _check_scalar(value, base, meta.get("lo"), meta.get("hi"))
        if choices and out not in choices:
            raise ValueError
        return out
    if not isinstance(value, (list, tuple)) or (n >= 0 and len(value) != n):
        raise ValueError
    return tuple(_check_scalar(v, base, meta.get("lo"), meta.get("hi")) for v in value)


def build_section(cls: type, values: Mapping[str, Any], source: str, section: str, check: bool = True) -> Any:
    """Make a section dataclass from a TOML table, naming the source, key and allowed values on error;
    ``check = False``: each value's own key, type and range only (not the section's cross-key ``check``)."""
    hints = typing.get_type_hints(cls)
    fields = {f.name: f for f in dataclasses.fields(cls)}
    kwargs = {}
    for key, value in values.items():
        if key not in fields:
            allowed = ", ".join(sorted(fields)) or "(none)"
            raise UserError(f"{source}: [{section}] unknown key {key!r}; allowed keys: {allowed}")
        f = fields[key]
        try:
            kwargs[key] = coerce(f, hints[key], value)
        except ValueError:
            raise UserError(f"{source}: [{section}] {key} = {_show(value)}: must be "
                            f"{describe_allowed(f, hints[key])}") from None
    obj = cls(**kwargs)
    check_fn = getattr(obj, "check", None) if check else None
    if check_fn is not None:
        problem = check_fn()
        if problem:
            raise UserError(f"{source}: [{section}] {problem}")
    return obj


def _show(value: Any) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, str):
        return repr(value)
    return str(value)


def field_docs(cls: type) -> list[tuple[str, Any, str, str]]:
    """(name, default, allowed, doc) for each field of a section: used by `lab scenarios --keys`."""
    hints = typing.get_type_hints(cls)
    return [(f.name, f.default, describe_allowed(f, hints[f.name]), f.metadata.get("doc", ""))
            for f in dataclasses.fields(cls)]


# --------------------------------------------------------------------------------------------------
# Scenario files


@dataclass(frozen=True)
class ScenarioMeta:
    """The [scenario] table: what the scenario is and which experiment runs it."""

    description: str = param("", "One line shown by `lab scenarios`.")
    kind: str = param("random-walk", "Which experiment runner executes the scenario (lab/experiments).")
    extends: str = param("", "Another scenario file merged first (relative path), e.g. '_world.toml'.")
    live_speed: float = param(1.0, "Speed `lab serve` runs the scenario at when it is loaded (x real time; "
                              "the page's Speed changes it).", lo=0.05, hi=20.0)
    hint: str = param("", "What the dashboard shows and what to try, in a sentence or two (shown on the page).")


@dataclass(frozen=True)
class RunConfig:
    """The [run] table: budget and seed of a headless run."""

    seed: int = param(0, "Seed of every random generator of the run.", lo=0)
    steps: int = param(2000, "Control steps to run (30 ms each) for step-budgeted scenarios.", lo=1)
    trials: int = param(100, "Trials to run for trial-budgeted scenarios.", lo=1)
    progress: bool = param(True, "Show a progress bar on the terminal.")


def common_sections() -> dict[str, type]:
    """Sections every scenario has, by table name."""
    from lab.sense.config import NoiseConfig, OmniConfig, PerspectiveConfig, VisionConfig
    from lab.world.config import (
        ActionsConfig,
        BallConfig,
        FieldConfig,
        PhysicsConfig,
        PlacementConfig,
        RobotConfig,
        TaskConfig,
    )

    return {"scenario": ScenarioMeta, "run": RunConfig, "field": FieldConfig, "robot": RobotConfig,
            "ball": BallConfig, "physics": PhysicsConfig, "placement": PlacementConfig, "task": TaskConfig,
            "actions": ActionsConfig, "perspective": PerspectiveConfig, "omni": OmniConfig, "vision": VisionConfig,
            "noise": NoiseConfig}


@dataclass(frozen=True)
class Scenario:
    """A loaded, validated scenario: one dataclass per section, by table name."""

    name: str
    path: Path
    sections: Mapping[str, Any]

    def __getattr__(self, item: str) -> Any:
        sections = object.__getattribute__(self, "sections")
        if item in sections:
            return sections[item]
        raise AttributeError(item)

    def replace(self, section: str, **changes: Any) -> Scenario:
        """A copy with some fields of one section changed (validated like a file)."""
        current = dataclasses.asdict(self.sections[section])
        current.update(changes)
        new = build_section(type(self.sections[section]), current, "replace", section)
        return Scenario(self.name, self.path, {**self.sections, section: new})

    def to_dict(self) -> dict[str, dict[str, Any]]:
        return {k: dataclasses.asdict(v) for k, v in self.sections.items()}


def scenario_files() -> list[Path]:
    """Scenario files shown by `lab scenarios` (files starting with '_' are shared bases)."""
    return sorted(p for p in SCENARIO_DIR.glob("*.toml") if not p.name.startswith("_"))


def resolve(name_or_path: str | Path) -> Path:
    p = Path(name_or_path)
    if p.suffix == ".toml" or p.exists() or os.sep in str(name_or_path):
        if not p.is_file():
            raise UserError(f"scenario file {str(p)!r} does not exist")
        return p
    cand = SCENARIO_DIR / f"{name_or_path}.toml"
    if cand.is_file():
        return cand
    names = ", ".join(f.stem for f in scenario_files())
    raise UserError(f"unknown scenario {str(name_or_path)!r}; available: {names}")


def _read_toml(path: Path, seen: tuple[Path, ...] = ()) -> dict[str, Any]:
    try:
        data = tomllib.loads(path.read_text(encoding="utf-8"))
    except tomllib.TOMLDecodeError as e:
        raise UserError(f"{path}: not valid TOML: {e}") from None
    except UnicodeDecodeError as e:
        raise UserError(f"{path}: not UTF-8 text (byte {e.start}); a scenario file is UTF-8 TOML") from None
    except OSError as e:
        raise UserError(f"{path}: cannot read: {e.strerror}") from None
    for section, table in data.items():
        if not isinstance(table, dict):
            raise UserError(f"{path}: top-level key {section!r} must be a [table]")
    base = data.get("scenario", {}).get("extends", "")
    if base:
        base_path = (path.parent / base).resolve()
        if base_path in seen:
            raise UserError(f"{path}: [scenario] extends = {base!r}: circular")
        if not base_path.is_file():
            raise UserError(f"{path}: [scenario] extends = {base!r}: no such file {str(base_path)!r}")
        merged = _read_toml(base_path, seen + (base_path,))
        for section, table in data.items():
            merged.setdefault(section, {}).update(table)
        return merged
    return data


def parse_override(text: str) -> tuple[str, str, Any]:
    """'section.key=value' -> (section, key, value); the value is a TOML literal or a bare string."""
    if "=" not in text or "." not in text.split("=", 1)[0]:
        raise UserError(f"--set {text!r}: must look like section.key=value, e.g. run.trials=20")
    lhs, raw = text.split("=", 1)
    section, key = lhs.strip().split(".", 1)
    try:
        value = tomllib.loads(f"v = {raw.strip()}")["v"]
    except tomllib.TOMLDecodeError:
        value = raw.strip()
    return section, key, value


def load_scenario(name_or_path: str | Path, overrides: Sequence[str] = ()) -> Scenario:
    """Read, merge and validate a scenario; overrides are 'section.key=value' strings (`--set`)."""
    from lab.experiments import experiment_sections

    path = resolve(name_or_path)
    data = _read_toml(path)
    meta = build_section(ScenarioMeta, data.get("scenario", {}), str(path), "scenario")
    sections = dict(common_sections())
    sections.update(experiment_sections(meta.kind, str(path)))
    sources: dict[tuple[str, str], str] = {}
    for text in overrides:
        section, key, value = parse_override(text)
        if section not in sections:
            raise UserError(f"--set {text!r}: unknown section {section!r}; allowed: "
                            + ", ".join(sorted(sections)))
        data.setdefault(section, {})[key] = value
        sources[(section, key)] = "--set"
    for section in data:
        if section not in sections:
            raise UserError(f"{path}: unknown section [{section}]; allowed: " + ", ".join(sorted(sections)))
    built = {}
    for section, cls in sections.items():
        table = data.get(section, {})
        override_keys = {k for (s, k) in sources if s == section}
        file_part = {k: v for k, v in table.items() if k not in override_keys}
        set_part = {k: v for k, v in table.items() if k in override_keys}
        if not set_part:
            built[section] = build_section(cls, table, str(path), section)
            continue
        # a value's own errors name where it came from; the section's cross-key check (e.g. one max_modules
        # per layer) runs on the merged table, so that overrides that only agree together are accepted
        build_section(cls, file_part, str(path), section, check=False)
        for k, v in set_part.items():
            build_section(cls, {k: v}, f"--set {section}.{k}", section, check=False)
        flags = ", ".join(f"--set {section}.{k}" for k in set_part)
        built[section] = build_section(cls, table, f"{path} with {flags}", section)
    if built["scenario"].kind != meta.kind:
        raise UserError("--set scenario.kind: the experiment kind cannot be overridden")
    return Scenario(path.stem, path, built)
