"""`lab figures`: the README's figures, one per chapter, copied from real runs into ``static/``.

Each figure comes from the run folder that `lab run` writes for it (``runs/SCENARIO-s...``); ``--make`` runs
what is missing first, through `lab run`'s own code path. ``static/figures.json`` says where every figure came
from: the run folder, its scenario and seeds, and the run's provenance (commit, versions, machine, time).
"""

from __future__ import annotations

import json
import shutil
from dataclasses import dataclass
from pathlib import Path

from lab.errors import UserError


@dataclass(frozen=True)
class Figure:
    """One README figure: which run makes it and which of that run's files it is."""

    chapter: str
    scenario: str
    run_args: tuple[str, ...]  # `lab run` arguments after the scenario
    folder: str  # the run folder those arguments write, under the runs folder
    source: str  # the file of the run folder
    target: str  # the file under static/
    caption: str


FIGURES = (
    Figure("ch3", "ch3-shoot", ("--seeds", "0-4"), "ch3-shoot-s0-4", "fig3_6_success_states.png",
           "ch3_success_states.png", "Fig. 3.6: success rate and number of states per trial, seeds 0-4 (mean and "
           "band), the learner against the uniform grid"),
    Figure("ch4", "ch4-navigate", ("--seed", "0"), "ch4-navigate-s0", "goal_states.png", "ch4_goal_states.png",
           "Figs. 4.8-4.9: the bottom modules' goal states on both image spaces after 240,000 steps, seed 0"),
    Figure("ch5", "ch5-navigate", ("--seeds", "0-4"), "ch5-navigate-s0-4", "fig5_12_following.png",
           "ch5_following.png", "Fig. 5.12: the policy-following rate of the layer graph and of the monolithic "
           "learner over 30,000 steps of round trips, seeds 0-4 (mean and band)"),
)


def _summary(folder: Path) -> dict | None:
    try:
        return json.loads((folder / "summary.json").read_text())
    except (OSError, ValueError):
        return None


def make_figures(runs: Path = Path("runs"), out: Path = Path("static"), only: tuple[str, ...] = (),
                 make: bool = False) -> dict:
    """Copy every available figure into ``out``; with ``make``, run the missing runs first. Returns the index
    written to ``out/figures.json``."""
    chosen = [f for f in FIGURES if not only or f.chapter in only]
    unknown = set(only) - {f.chapter for f in FIGURES}
    if unknown:
        raise UserError(f"lab figures --only {','.join(sorted(unknown))}: unknown; allowed: "
                        f"{', '.join(f.chapter for f in FIGURES)}")
    out.mkdir(parents=True, exist_ok=True)
    index_path = out / "figures.json"
    try:
        index = json.loads(index_path.read_text())
    except (OSError, ValueError):
        index = {}
    missing = []
    for f in chosen:
        folder = runs / f.folder
        if make and (_summary(folder) is None or not (folder / f.source).is_file()):
            from lab.cli import main as lab_main

            code = lab_main(["run", f.scenario, *f.run_args, "--out", str(folder)])
            if code != 0:
                raise UserError(f"lab figures: lab run {f.scenario} {' '.join(f.run_args)} failed (exit {code})")
        summary = _summary(folder)
        if summary is None or not (folder / f.source).is_file():
            missing.append(f)
            continue
        shutil.copyfile(folder / f.source, out / f.target)
        prov = summary.get("provenance", {})
        index[f.chapter] = {"file": f.target, "caption": f.caption, "run": str(folder),
                            "command": f"lab run {f.scenario} {' '.join(f.run_args)}",
                            "seeds": [s.get("seed") for s in summary.get("seeds", [])] or [summary.get("seed")],
                            "provenance": {k: prov.get(k) for k in ("created", "lab", "git", "python", "libraries",
                                                                    "machine")}}
        print(f"{out / f.target}  <- {folder / f.source}")
    index_path.write_text(json.dumps(index, indent=1) + "\n")
    for f in missing:
        print(f"missing: {runs / f.folder}/{f.source}; make it with `lab run {f.scenario} {' '.join(f.run_args)}` "
              f"(or `lab figures --make`)")
    if missing and len(missing) == len(chosen):
        raise UserError("lab figures: none of the runs is there yet; `lab figures --make` runs them first")
    return index
