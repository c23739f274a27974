"""The `lab` command line: list scenarios, run one headless, measure throughput, serve the dashboard."""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from collections.abc import Sequence
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

from lab.errors import UserError
from lab.heap import tune_heap


def _int_at_least(minimum: int):
    """An argparse type: an integer >= minimum."""

    def parse(text: str) -> int:
        try:
            v = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{text!r} is not an integer") from None
        if v < minimum:
            raise argparse.ArgumentTypeError(f"{text!r} must be >= {minimum}")
        return v

    return parse


_positive_int = _int_at_least(1)
_seed = _int_at_least(0)


def _port(text: str) -> int:
    """An argparse type: a TCP port, 0 (any free one) to 65535."""
    try:
        v = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not an integer") from None
    if not 0 <= v <= 65535:
        raise argparse.ArgumentTypeError(f"{text!r} must be in [0, 65535]")
    return v


def _number(ok, what: str):
    """An argparse type: a finite number for which ``ok`` holds, else "must be <what>"."""

    def parse(text: str) -> float:
        try:
            v = float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{text!r} is not a number") from None
        if v != v or v == float("inf") or not ok(v):
            raise argparse.ArgumentTypeError(f"{text!r} must be {what}")
        return v

    return parse


_positive_float = _number(lambda v: v > 0, "a positive number")
_nonnegative_float = _number(lambda v: v >= 0, "a number >= 0")


def _seed_range(text: str) -> list[int]:
    try:
        if "-" in text:
            a, b = (int(x) for x in text.split("-", 1))
        else:
            a = b = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} must look like A-B, e.g. 0-4") from None
    if a < 0 or b < a:
        raise argparse.ArgumentTypeError(f"{text!r}: need 0 <= A <= B")
    return list(range(a, b + 1))


class _Parser(argparse.ArgumentParser):
    def error(self, message: str) -> None:  # one line, exit code 2
        sys.stderr.write(f"{self.prog}: error: {message}\n")
        sys.exit(2)


def build_parser() -> argparse.ArgumentParser:
    p = _Parser(prog="lab", description="A laboratory for Takahashi (2002): a simulated soccer robot that "
                "builds its own state spaces (ch. 3) and its own hierarchy of learning modules (ch. 4/5).")
    sub = p.add_subparsers(dest="command", required=True, parser_class=_Parser)

    s = sub.add_parser("scenarios", help="list the scenario files with a one-line description each")
    s.add_argument("--keys", metavar="SCENARIO", help="list every key a scenario accepts, with defaults")

    r = sub.add_parser("run", help="run a scenario headless and write summary.json, metrics.csv and figures")
    r.add_argument("scenario", help="a name from scenarios/ (see `lab scenarios`) or a path to a .toml file")
    r.add_argument("--seed", type=_seed, help="seed of the run (default: [run] seed of the scenario)")
    r.add_argument("--seeds", type=_seed_range, metavar="A-B",
                   help="run seeds A..B in parallel processes and plot their mean with a band")
    budget = r.add_mutually_exclusive_group()
    budget.add_argument("--steps", type=_positive_int, help="control steps (step-budgeted scenarios)")
    budget.add_argument("--trials", type=_positive_int, help="trials (trial-budgeted scenarios)")
    r.add_argument("--set", dest="overrides", action="append", default=[], metavar="SECTION.KEY=VALUE",
                   help="override a scenario value, e.g. --set noise.pixel_sigma=4 (repeatable)")
    r.add_argument("--out", type=Path, help="output folder (default: runs/SCENARIO-sSEED)")
    r.add_argument("--record", type=Path, metavar="PATH.rrd", help="also record the run with rerun")
    r.add_argument("--jobs", type=_positive_int, help="parallel processes for --seeds (default: one per core)")
    r.add_argument("--no-progress", action="store_true", help="no progress bar")
    r.add_argument("--checkpoint-every", type=_positive_int, metavar="N",
                   help="also write OUT/learner.npz every N steps (or trials), keeping the last")
    r.add_argument("--resume", type=Path, metavar="DIR",
                   help="continue the run in DIR (its learner.npz) up to --steps / --trials (default: its budget)")

    b = sub.add_parser("bench", help="measure the cost of physics, cameras and features, and steps/s")
    b.add_argument("--json", action="store_true", help="print one JSON object")
    b.add_argument("--repeats", type=_positive_int, default=2000, help="timed calls per component")
    b.add_argument("--serve", action="store_true", help="measure the dashboard (a browser connected)")
    b.add_argument("--runs", type=_positive_int, default=1,
                   help="repeat the whole measurement and report each number's median (default 1)")
    b.add_argument("--soak", type=_positive_float, metavar="MINUTES",
                   help="run a scenario in fast mode with one page connected for MINUTES and report the "
                        "process's RSS at the start, after 5 minutes and at the end")
    b.add_argument("--clients", action="store_true",
                   help="8 pages at once, then connect/disconnect cycles: tracebacks, the loop, RSS")
    b.add_argument("--scenario", default=None,
                   help="scenario of --soak (default ch3-shoot), --clients or --serve (default random-walk)")
    b.add_argument("--pin", action="store_true",
                   help="with --serve: the lab on core 0 and the browser on core 1 (the server's own share)")
    b.add_argument("--settle", type=_nonnegative_float, default=20.0, metavar="SECONDS",
                   help="with --serve: measure the page again this long after the first window (default 20; 0: not)")

    v = sub.add_parser("serve", help="serve the live dashboard on http://127.0.0.1:8080")
    v.add_argument("--scenario", default=None, help="the scenario to start with")
    v.add_argument("--host", default="127.0.0.1", help="address to listen on (default 127.0.0.1)")
    v.add_argument("--port", type=_port, default=8080, help="port (default 8080; the next free one if busy)")
    v.add_argument("--record", type=Path, metavar="PATH.rrd", help="record the session with rerun")
    v.add_argument("--seed", type=_seed, default=None, help="seed of the session")
    v.add_argument("--record-dir", type=Path, default=None, metavar="FOLDER",
                   help="where recordings started from the page go (default runs/recordings)")
    v.add_argument("--no-token", action="store_true",
                   help="no access token in the URL (only on a machine whose every user you trust)")
    v.add_argument("--allow-origin", action="append", default=[], metavar="http://HOST:PORT",
                   help="also accept websocket connections from pages of this origin (repeatable)")
    v.add_argument("--load", type=Path, metavar="PATH",
                   help="open a saved learner (a learner.npz or a run folder) and its scenario")

    from lab.sweep.command import add_parser as add_sweep_parser

    add_sweep_parser(sub)

    g = sub.add_parser("figures", help="copy the README's figures (one per chapter) from real runs into static/")
    g.add_argument("--runs", type=Path, default=Path("runs"), help="where the run folders are (default runs)")
    g.add_argument("--out", type=Path, default=Path("static"), help="where the figures go (default static)")
    g.add_argument("--only", default="", metavar="ch3,ch4", help="only these chapters")
    g.add_argument("--make", action="store_true", help="run the missing runs first (`lab run`, minutes each)")
    return p


def cmd_scenarios(args: argparse.Namespace) -> int:
    from lab.config import common_sections, field_docs, load_scenario, scenario_files
    from lab.experiments import experiment_sections

    if args.keys:
        sc = load_scenario(args.keys)
        sections = {**common_sections(), **experiment_sections(sc.scenario.kind)}
        for name, cls in sections.items():
            print(f"[{name}]  {(cls.__doc__ or '').strip().splitlines()[0]}")
            for key, _default, allowed, doc in field_docs(cls):
                value = getattr(sc.sections[name], key)
                print(f"  {key} = {json.dumps(value) if not isinstance(value, tuple) else list(value)}"
                      f"  # {doc} ({allowed})")
        return 0
    files = scenario_files()
    width = max((len(f.stem) for f in files), default=0)
    for f in files:
        try:
            desc = load_scenario(f).scenario.description
        except UserError as e:
            desc = f"(invalid: {e})"
        print(f"{f.stem:<{width}}  {desc}")
    return 0


def _run_one(name: str, overrides: Sequence[str], out: Path, progress: bool, record: Path | None,
             checkpoint_every: int | None = None) -> dict:
    """Run one seed of a scenario in this process and write its summary.json."""
    from lab.config import load_scenario

    return _run_scenario(load_scenario(name, overrides), out, progress, record, checkpoint_every)


def _run_scenario(scenario, out: Path, progress: bool, record: Path | None, checkpoint_every: int | None = None,
                  resume=None) -> dict:
    from lab.experiments import experiment
    from lab.experiments.base import RunContext, write_json

    module = experiment(scenario.scenario.kind)
    out.mkdir(parents=True, exist_ok=True)
    recorder = None
    if record is not None:
        from lab.record import FileRecorder

        recorder = FileRecorder(record, scenario)
    ctx = RunContext(out, progress=progress and scenario.run.progress, recorder=recorder,
                     checkpoint_every=checkpoint_every, resume=resume)
    from lab.provenance import environment

    environment()  # read once (git, versions) before the run: learner files and the summary reuse it
    t0 = time.perf_counter()
    try:
        summary = module.run(scenario, ctx)
    finally:
        if recorder is not None:
            recorder.close()
    summary = {"scenario": scenario.name, "seed": scenario.run.seed, **summary,
               "wall_s": round(time.perf_counter() - t0, 3)}
    if record is not None:
        summary["recording"] = str(record)
    from lab.provenance import provenance

    summary["provenance"] = provenance(scenario)
    write_json(out / "summary.json", summary)
    return summary


def cmd_run(args: argparse.Namespace) -> int:
    from lab.config import load_scenario
    from lab.experiments import experiment
    from lab.paths import output_folder, recording_target

    scenario = load_scenario(args.scenario, args.overrides)  # validates before any work starts
    module = experiment(scenario.scenario.kind)
    if args.out is not None:
        output_folder(args.out)
    if args.record is not None:
        args.record = recording_target(args.record)
    budget = getattr(module, "BUDGET", "steps")
    overrides = list(args.overrides)
    if args.steps is not None:
        if budget != "steps":
            raise UserError(f"lab run {scenario.name}: --steps does not apply; this scenario is bounded by "
                            f"--trials")
        overrides.append(f"run.steps={args.steps}")
    if args.trials is not None:
        if budget != "trials":
            raise UserError(f"lab run {scenario.name}: --trials does not apply; this scenario is bounded by "
                            f"--steps")
        overrides.append(f"run.trials={args.trials}")
    if args.seed is not None and args.seeds is not None:
        raise UserError("lab run: give --seed or --seeds, not both")
    if args.resume is not None:
        return _resume(args, scenario, module, budget)
    if args.checkpoint_every is not None and not getattr(module, "RESUMABLE", False):
        raise UserError(f"lab run {scenario.name}: --checkpoint-every: scenario kind {scenario.scenario.kind!r} "
                        "cannot resume a run (kinds that can: ch3, ch4)")
    if args.seeds is None or len(args.seeds) == 1:
        seed = args.seeds[0] if args.seeds else args.seed
        if seed is not None:
            overrides.append(f"run.seed={seed}")
        seed = scenario.run.seed if seed is None else seed
        out = args.out or Path("runs") / f"{scenario.name}-s{seed}"
        summary = _run_one(str(scenario.path), overrides, out, not args.no_progress, args.record,
                           args.checkpoint_every)
        _print_summary(summary, out)
        return 0
    if args.record is not None:
        raise UserError("lab run: --record records one seed; use --seed with --record")
    out = args.out or Path("runs") / f"{scenario.name}-s{args.seeds[0]}-{args.seeds[-1]}"
    jobs = args.jobs or os.cpu_count() or 1
    from lab.provenance import environment

    environment()  # the commit and versions the seeds start from, not those at the end
    t0 = time.perf_counter()
    with ProcessPoolExecutor(max_workers=min(jobs, len(args.seeds))) as pool:
        futures = [pool.submit(_run_one, str(scenario.path), overrides + [f"run.seed={s}"], out / f"seed-{s}",
                               False, None, args.checkpoint_every) for s in args.seeds]
        summaries = []
        from tqdm import tqdm

        for f in tqdm(futures, desc=f"{scenario.name} seeds {args.seeds[0]}-{args.seeds[-1]}", unit="seed",
                      disable=args.no_progress):
            summaries.append(f.result())
    from lab.experiments.base import RunContext, write_json

    ctx = RunContext(out, progress=False)
    agg = getattr(module, "aggregate", None)
    combined = agg(summaries, ctx) if agg else _mean_summary(summaries)
    from lab.provenance import provenance

    combined = {"scenario": scenario.name, **combined, "seeds": summaries,
                "wall_s": round(time.perf_counter() - t0, 3), "provenance": provenance(scenario)}
    write_json(out / "summary.json", combined)
    _print_summary(combined, out)
    return 0


def _resume(args: argparse.Namespace, scenario, module, budget: str) -> int:
    """lab run SCENARIO --resume DIR: continue DIR's run from its learner.npz, with the file's configuration."""
    from lab.learnerfile import read_learner, scenario_of

    what = f"lab run {scenario.name} --resume {args.resume}"
    if not getattr(module, "RESUMABLE", False):
        raise UserError(f"{what}: scenario kind {scenario.scenario.kind!r} cannot resume a run (kinds that can: "
                        "ch3, ch4)")
    if args.overrides:
        raise UserError(f"{what}: --set does not apply; a resumed run keeps the configuration of its file")
    if args.seeds is not None:
        raise UserError(f"{what}: --seeds does not apply; resume one run folder at a time")
    f = read_learner(args.resume, expect_scenario=scenario.name, expect_kind=getattr(module, "AGENT_KIND", None))
    m = f.manifest
    if args.seed is not None and args.seed != m["seed"]:
        raise UserError(f"{what}: --seed {args.seed}: the run in the file has seed {m['seed']}")
    if m.get("phase") not in ("explore", "trials"):
        raise UserError(f"learner file {f.path}: was not written by `lab run {scenario.name}` (phase "
                        f"{m.get('phase')!r}); it cannot be resumed")
    done = f.steps if budget == "steps" else f.trials
    target = getattr(args, budget)
    if target is None:
        target = m["scenario"]["config"]["run"][budget]
    if target < done:
        raise UserError(f"{what}: --{budget} {target}: the run in the file is already at {done} {budget}")
    resumed = scenario_of(m, {f"run.{budget}": target})
    out = args.out or args.resume
    summary = _run_scenario(resumed, out, not args.no_progress, args.record, args.checkpoint_every, resume=f)
    summary["resumed_from"] = {"file": str(f.path), budget: done}
    from lab.experiments.base import write_json

    write_json(out / "summary.json", summary)
    _print_summary(summary, out)
    return 0


def _mean_summary(summaries: list[dict]) -> dict:
    """Means of the numeric top-level keys over seeds."""
    import numpy as np

    out = {}
    for k in summaries[0]:
        vals = [s.get(k) for s in summaries]
        if all(isinstance(x, (int, float)) and not isinstance(x, bool) for x in vals):
            out[k] = float(np.mean(vals))
    return out


def _print_summary(summary: dict, out: Path) -> None:
    short = {k: v for k, v in summary.items() if not isinstance(v, (dict, list))}
    print(json.dumps(short, indent=None))
    print(f"wrote {out}/summary.json, metrics.csv and figures")


def cmd_bench(args: argparse.Namespace) -> int:
    import contextlib

    from lab.bench import median_of_runs

    if args.soak is not None or args.clients:
        from lab.server.bench import bench_clients, bench_soak

        with contextlib.redirect_stdout(sys.stderr):
            if args.soak is not None:
                result = bench_soak(args.soak, args.scenario or "ch3-shoot")
            else:
                result = bench_clients(args.scenario or "random-walk")
        print(json.dumps(result) if args.json else "\n".join(f"{k:32s} {v}" for k, v in result.items()))
        return 0
    if args.serve:
        from lab.server.bench import bench_serve

        def once() -> dict:
            return bench_serve(args.scenario or "random-walk", pinned=args.pin, settle_s=args.settle)
    else:
        from lab.bench import bench

        def once() -> dict:
            return bench(repeats=args.repeats)
    with contextlib.redirect_stdout(sys.stderr):  # viser's banner must not mix with the JSON on stdout
        runs = [once() for _ in range(args.runs)]
    result = median_of_runs(runs)
    if args.json:
        print(json.dumps(result))
    else:
        for k, v in result.items():
            print(f"{k:32s} {v}")
    return 0


def cmd_serve(args: argparse.Namespace) -> int:
    from lab.server.app import serve

    if args.load is not None:
        from lab.learnerfile import read_manifest

        if args.scenario is not None or args.seed is not None:
            raise UserError("lab serve --load: the file names its scenario and seed; drop --scenario / --seed")
        read_manifest(args.load)  # a bad file is refused before anything starts
    return serve(scenario=args.scenario, host=args.host, port=args.port, record=args.record, seed=args.seed,
                 record_dir=args.record_dir, token=not args.no_token, allow_origins=tuple(args.allow_origin),
                 **({"load": args.load} if args.load is not None else {}))


def cmd_figures(args: argparse.Namespace) -> int:
    from lab.figures import make_figures

    make_figures(args.runs, args.out, tuple(c for c in args.only.split(",") if c), make=args.make)
    return 0


def cmd_sweep(args: argparse.Namespace) -> int:
    from lab.sweep.command import cmd

    return cmd(args)


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    tune_heap()  # before the work allocates: a flat RSS over long runs (lab.heap, issue 14)
    try:
        return {"scenarios": cmd_scenarios, "run": cmd_run, "bench": cmd_bench, "serve": cmd_serve,
                "sweep": cmd_sweep, "figures": cmd_figures}[
            args.command](args)
    except UserError as e:
        sys.stderr.write(f"lab: error: {e}\n")
        return 2
    except KeyboardInterrupt:
        sys.stderr.write("lab: interrupted\n")
        return 130


if __name__ == "__main__":
    sys.exit(main())
