"""Where a sweep's runs execute: local processes (one per core) or Ray tasks on a cluster.

Both run each run through `lab run`'s own code path (:func:`lab.cli._run_one`) and leave the same files in
``DIR/CELL/seed-S``: the local backend lets the worker write there; a Ray task runs in a temporary folder on
whichever node it lands, returns every file it wrote, and the driver writes them under ``DIR``, the summary
last (a folder with a summary is a finished run, see :func:`lab.sweep.grid.is_finished`).
"""

from __future__ import annotations

import contextlib
import os
import shutil
import tempfile
import traceback
from collections.abc import Callable, Iterator, Sequence
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from lab.errors import UserError
from lab.sweep.grid import Run, canonical

RAY_MISSING = ("--ray needs Ray, an optional extra of lab: pip install -e '.[ray]' "
               "(or pip install 'ray>=2.40')")
# One thread per math library in each worker: the runs already use every core, and Ray does the same for its
# tasks (so the two backends compute with the same number of threads).
ONE_THREAD = {"OMP_NUM_THREADS": "1", "OPENBLAS_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}


@dataclass
class Outcome:
    """A finished run: its summary, or the error that ended it."""

    run: Run
    summary: dict[str, Any] | None = None
    error: str | None = None


def _execute(scenario: str, overrides: Sequence[str], folder: Path) -> dict[str, Any]:
    """One run exactly as `lab run` runs it, into an empty folder; a failure leaves its traceback in error.txt."""
    from lab.cli import _run_one

    shutil.rmtree(folder, ignore_errors=True)
    folder.mkdir(parents=True)
    try:
        return _run_one(scenario, list(overrides), folder, False, None)
    except BaseException:
        (folder / "error.txt").write_text(traceback.format_exc())
        raise


def _first_line(e: BaseException) -> str:
    lines = [ln for ln in str(e).strip().splitlines() if ln.strip()]
    return f"{type(e).__name__}: {lines[-1] if lines else ''}".strip()


@contextlib.contextmanager
def _env(values: dict[str, str]) -> Iterator[None]:
    """Set environment variables (those the user has not set) for the processes started inside."""
    added = {k: v for k, v in values.items() if k not in os.environ}
    os.environ.update(added)
    try:
        yield
    finally:
        for k in added:
            os.environ.pop(k, None)


def run_local(scenario: str, runs: Sequence[Run], out: Path, jobs: int, on_done: Callable[[Outcome], None]) -> None:
    """Each run in one of ``jobs`` fresh worker processes (spawned, so each starts with one math thread)."""
    import multiprocessing

    if not runs:
        return
    with _env(ONE_THREAD), ProcessPoolExecutor(max_workers=min(jobs, len(runs)),
                                               mp_context=multiprocessing.get_context("spawn")) as pool:
        pending = {pool.submit(_execute, scenario, r.overrides, out / r.folder): r for r in runs}
        try:
            while pending:
                done, _ = wait(pending, return_when=FIRST_COMPLETED)
                for f in done:
                    run = pending.pop(f)
                    e = f.exception()
                    on_done(Outcome(run, error=_first_line(e)) if e else Outcome(run, f.result()))
        except BaseException:
            pool.shutdown(wait=False, cancel_futures=True)
            raise


# -- Ray ------------------------------------------------------------------------------------------------------


def ray_available() -> bool:
    try:
        import ray  # noqa: F401
    except ImportError:
        return False
    return True


def _ray_task(scenario: str, overrides: Sequence[str], expected: dict[str, Any]) -> dict[str, Any]:
    """On a Ray worker: check that this node resolves the same configuration, run, return the folder's files."""
    import platform

    from lab.config import load_scenario

    if canonical(load_scenario(scenario, overrides).to_dict()) != expected:
        raise RuntimeError(f"node {platform.node()} resolves another configuration for this run (a different "
                           f"lab version or scenario file there?)")
    with tempfile.TemporaryDirectory(prefix="lab-sweep-") as tmp:
        folder = Path(tmp) / "run"
        summary = _execute(scenario, overrides, folder)
        files = {str(p.relative_to(folder)): p.read_bytes() for p in sorted(folder.rglob("*")) if p.is_file()}
    return {"summary": summary, "files": files}


def write_files(folder: Path, files: dict[str, bytes]) -> None:
    """A run's files under its folder, as the local backend leaves them; summary.json last."""
    shutil.rmtree(folder, ignore_errors=True)
    folder.mkdir(parents=True)
    for rel in sorted(files, key=lambda r: r == "summary.json"):
        path = (folder / rel).resolve()
        if folder.resolve() not in path.parents:
            raise RuntimeError(f"a Ray task returned a file outside its folder: {rel!r}")
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_bytes(files[rel])


def connect_ray(address: str | None, jobs: int | None) -> bool:
    """Join a Ray cluster (ADDRESS, or 'auto' for a running local one) or start a private local instance
    (address None). Returns whether we connected (and so must disconnect); an existing connection is used."""
    try:
        import ray
    except ImportError:
        raise UserError(RAY_MISSING) from None
    if ray.is_initialized():
        return False
    try:
        if address is None:
            ray.init(address="local", num_cpus=jobs, include_dashboard=False, logging_level="WARNING")
        else:
            ray.init(address=address, logging_level="WARNING")
    except Exception as e:  # noqa: BLE001 -- ray raises ConnectionError, ValueError, RuntimeError...
        where = "start a local Ray instance" if address is None else f"join the Ray cluster at {address!r}"
        raise UserError(f"--ray: cannot {where}: {_first_line(e)}") from None
    return True


def run_ray(scenario: str, runs: Sequence[Run], out: Path, jobs: int | None,
            on_done: Callable[[Outcome], None]) -> None:
    """Each run as a Ray task (num_cpus=1); at most ``jobs`` in flight if given, else as many as the cluster
    takes. The driver writes each returned folder under ``out``."""
    import ray

    if not runs:
        return
    task = ray.remote(num_cpus=1, max_retries=0)(_ray_task)
    queue = list(runs)
    limit = jobs or len(queue)
    pending: dict[Any, Run] = {}
    try:
        while queue or pending:
            while queue and len(pending) < limit:
                r = queue.pop(0)
                pending[task.remote(scenario, list(r.overrides), r.config)] = r
            ready, _ = ray.wait(list(pending), num_returns=1)
            for ref in ready:
                run = pending.pop(ref)
                try:
                    result = ray.get(ref)
                except Exception as e:  # noqa: BLE001 -- a task's failure is reported, the sweep goes on
                    folder = out / run.folder
                    shutil.rmtree(folder, ignore_errors=True)
                    folder.mkdir(parents=True)
                    (folder / "error.txt").write_text(str(e))
                    on_done(Outcome(run, error=_first_line(e)))
                    continue
                write_files(out / run.folder, result["files"])
                on_done(Outcome(run, result["summary"]))
    except BaseException:
        for ref in pending:
            ray.cancel(ref, force=True)
        raise
