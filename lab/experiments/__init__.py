"""Experiments: one module per scenario kind, each running a scenario headless and writing its outputs.

An experiment module defines

* ``SECTIONS: dict[str, type]`` -- the extra TOML tables it reads (e.g. ``learner``), as config dataclasses;
* ``BUDGET``: ``"steps"`` or ``"trials"`` -- which of ``[run]`` steps / trials bounds it;
* ``run(scenario, ctx) -> dict`` -- runs and returns the summary (written to ``summary.json`` by the CLI);
* optionally ``aggregate(summaries, ctx) -> dict`` -- combines the summaries of several seeds.
"""

from __future__ import annotations

import importlib
from types import ModuleType

from lab.errors import UserError

KINDS: dict[str, str] = {
    "random-walk": "lab.experiments.random_walk",
    "pca-goal": "lab.experiments.pca_goal",
    "approach": "lab.experiments.approach",
    "ch3": "lab.experiments.ch3",
    "ch4": "lab.experiments.ch4",
    "ch5-navigate": "lab.experiments.ch5",
    "ch5-shoot": "lab.experiments.ch5_shoot",
    "ch5-robot": "lab.experiments.ch5_robot",
    "ch5-robot-growth": "lab.experiments.ch5_growth",
    "baselines": "lab.experiments.baselines",
}


def experiment(kind: str, source: str = "scenario") -> ModuleType:
    """The experiment module of a scenario kind."""
    if kind not in KINDS:
        raise UserError(f"{source}: [scenario] kind = {kind!r}: must be one of " + ", ".join(map(repr, KINDS)))
    return importlib.import_module(KINDS[kind])


def experiment_sections(kind: str, source: str = "scenario") -> dict[str, type]:
    return dict(getattr(experiment(kind, source), "SECTIONS", {}))
