"""`lab sweep`: a scenario over a grid of settings times a range of seeds, resumable, on local processes or Ray."""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path
from typing import Any

from lab.errors import UserError

LOCAL = "local"  # `--ray` with no address: a private local Ray instance


def add_parser(sub: Any) -> None:
    from lab.cli import _positive_int, _seed_range

    w = sub.add_parser("sweep", help="run a scenario over a grid of settings and seeds; a table, a summary per "
                       "setting and figures (resumable; local processes or a Ray cluster)")
    w.add_argument("scenario", nargs="?", help="a name from scenarios/ or a path to a .toml file")
    w.add_argument("--seeds", type=_seed_range, metavar="A-B", help="the seeds of every setting, e.g. 0-4")
    w.add_argument("--grid", action="append", default=[], metavar="SECTION.KEY=V1,V2,...",
                   help="a key and its values, e.g. --grid learner.optimal_rate=0.9,0.7 (repeatable: every "
                   "combination)")
    w.add_argument("--set", dest="overrides", action="append", default=[], metavar="SECTION.KEY=VALUE",
                   help="override a scenario value in every run (repeatable)")
    budget = w.add_mutually_exclusive_group()
    budget.add_argument("--steps", type=_positive_int, help="control steps of each run (step-budgeted scenarios)")
    budget.add_argument("--trials", type=_positive_int, help="trials of each run (trial-budgeted scenarios)")
    w.add_argument("--jobs", type=_positive_int,
                   help="runs at a time (default: one per core; with --ray ADDRESS: as many as the cluster takes)")
    w.add_argument("--out", type=Path, help="output folder (default: runs/sweep-SCENARIO)")
    w.add_argument("--force", action="store_true", help="rerun runs that are already done")
    w.add_argument("--report", type=Path, metavar="DIR",
                   help="only rewrite DIR's sweep.csv, sweep.json and figures from the runs there")
    w.add_argument("--ray", nargs="?", const=LOCAL, metavar="ADDRESS",
                   help="run each run as a Ray task: HOST:PORT of a cluster, 'auto' "
                   "(a running local one), or nothing (a private local instance); needs pip install -e '.[ray]'")
    w.add_argument("--no-progress", action="store_true", help="no progress bar")


def _check_address(address: str) -> str | None:
    if address == LOCAL:
        return None
    if address != "auto" and ":" not in address:
        raise UserError(f"--ray {address!r}: must be 'auto' or HOST:PORT, or nothing for a "
                        f"private local instance (give SCENARIO before --ray)")
    return address


def cmd(args: argparse.Namespace) -> int:
    from lab.sweep.backends import RAY_MISSING, ray_available

    if args.report is not None:
        others = [f for f, v in (("SCENARIO", args.scenario), ("--seeds", args.seeds), ("--grid", args.grid),
                                 ("--set", args.overrides), ("--ray", args.ray), ("--out", args.out)) if v]
        if others:
            raise UserError(f"lab sweep --report DIR rewrites the results of the runs in DIR; it takes no "
                            f"{', '.join(others)}")
        return _report_only(args.report)
    if args.scenario is None:
        raise UserError("lab sweep: give a SCENARIO (see `lab scenarios`), or --report DIR")
    if args.seeds is None:
        raise UserError("lab sweep: --seeds A-B is required, e.g. --seeds 0-4")
    address = _check_address(args.ray) if args.ray is not None else None
    if args.ray is not None and not ray_available():
        raise UserError(RAY_MISSING)
    from lab.sweep.grid import make_plan

    plan = make_plan(args.scenario, args.seeds, args.grid, args.overrides, args.steps, args.trials)
    out = args.out or Path("runs") / f"sweep-{plan.name}"
    return run_plan(plan, out, jobs=args.jobs, force=args.force, ray=args.ray is not None, address=address,
                    progress=not args.no_progress)


def run_plan(plan: Any, out: Path, jobs: int | None = None, force: bool = False, ray: bool = False,
             address: str | None = None, progress: bool = True) -> int:
    """Run a plan's missing runs (all with ``force``), then write the report; 1 if a run failed."""
    from tqdm import tqdm

    from lab.experiments.base import write_json
    from lab.sweep.backends import Outcome, connect_ray, run_local, run_ray
    from lab.sweep.grid import is_finished
    from lab.sweep.report import report

    todo = [r for r in plan.runs if force or not is_finished(out, r)]
    skipped = len(plan.runs) - len(todo)
    if ray:
        import ray as ray_lib

        where = "the connection already open" if ray_lib.is_initialized() else address or "a private local instance"
        backend = f"Ray ({where})"
    else:
        backend = "local processes"
    local_jobs = min(jobs or os.cpu_count() or 1, max(len(todo), 1))
    sys.stderr.write(f"lab sweep {plan.name}: {len(plan.cells)} settings x {len(plan.seeds)} seeds = "
                     f"{len(plan.runs)} runs in {out}; {skipped} already done, {len(todo)} to run on "
                     f"{backend}{'' if ray else f' ({local_jobs} at a time)'}\n")
    out.mkdir(parents=True, exist_ok=True)
    desc = plan.describe()
    if todo:  # a sweep killed before its report still says what it was (lab sweep --report DIR)
        write_json(out / "sweep.json", {"sweep": desc})
    failures: list[Outcome] = []
    bar = tqdm(total=len(todo), desc=f"sweep {plan.name}", unit="run", disable=not progress or not todo,
               dynamic_ncols=True)

    def on_done(o: Outcome) -> None:
        if o.error:
            failures.append(o)
            bar.write(f"lab sweep: run {o.run.folder} failed: {o.error}")
        bar.update()

    t0 = time.perf_counter()
    start_s = 0.0
    try:
        if ray:
            connected = connect_ray(address, jobs) if todo else False
            start_s = time.perf_counter() - t0
            try:
                run_ray(plan.scenario, todo, out, jobs, on_done)
            finally:
                if connected:
                    ray_lib.shutdown()
        else:
            run_local(plan.scenario, todo, out, local_jobs, on_done)
    finally:
        bar.close()
    desc.update(backend="ray" if ray else "local", address=address, jobs=jobs if ray else local_jobs,
                ran=len(todo) - len(failures), skipped=skipped, failed=len(failures),
                wall_s=round(time.perf_counter() - t0, 3), backend_start_s=round(start_s, 3))
    if ray:
        desc["ray_version"] = ray_lib.__version__
    result = report(out, desc)
    _print(result, out)
    if failures:
        sys.stderr.write(f"lab sweep: {len(failures)} of {len(todo)} runs failed (each folder has error.txt); "
                         f"the first: {failures[0].run.folder}: {failures[0].error}\n")
        return 1
    return 0


def _report_only(out: Path) -> int:
    from lab.sweep.report import report

    if not out.is_dir():
        raise UserError(f"--report {str(out)!r}: no such folder")
    result = report(out)
    if not result["n_runs"]:
        raise UserError(f"--report {str(out)!r}: no finished runs there (CELL/seed-S/summary.json)")
    _print(result, out)
    return 0


def _print(result: dict[str, Any], out: Path) -> None:
    """One line per setting: n and each main metric's mean ± s.d."""
    metrics = result["metrics"]
    for c in result["cells"]:
        parts = []
        for m in metrics:
            s = c["metrics"].get(m)
            if s is None or s["mean"] is None:
                continue
            parts.append(f"{m} {s['mean']:.4g}" + (f" ± {s['sd']:.2g}" if s["sd"] is not None else ""))
        print(f"{c['cell']}  (n={len(c['runs'])})  " + "; ".join(parts))
    figs = ", ".join(result["figures"]) or "no figures"
    print(f"wrote {out}/sweep.csv, sweep.json ({result['n_runs']} runs), {figs}")
    print(json.dumps({k: result["sweep"].get(k) for k in ("ran", "skipped", "failed", "wall_s")
                      if k in result["sweep"]}))
