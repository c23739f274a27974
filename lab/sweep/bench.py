"""The measurements of issue 20, rerunnable on a quiet machine: ``python -m lab.sweep.bench``.

One sweep -- ``random-walk``, ``--grid walk.forward_bias=0.2,0.4``, ``--seeds 0-1``, ``--steps N`` (a step
budget, so every run costs the same and the ratio measures the backend, not an unlucky split of long and short
runs) -- run four ways, each as its own ``lab sweep ... --force`` process, timed from start to exit:

1. local processes, ``--jobs 1``;  2. local processes, ``--jobs 2`` (target: >= 1.7x faster than 1);
3. Ray on a local cluster of 2 CPUs started for the purpose (``ray start --head --num-cpus 2 --block`` on a
   free port, ended by its own process id afterwards), ``--ray HOST:PORT`` (target: within 15 % of 2, and the
   same numbers: every run's metrics.csv byte for byte and sweep.csv apart from ``wall_s``);
4. optionally (``--private``) ``--ray --jobs 2``: a private Ray instance started by the sweep itself.

Prints one JSON object (also written to OUT/bench.json) with each wall time, the load average before and after
each, the ratios, and whether the results are identical. ``--repeats N`` interleaves N rounds of the three
and takes each one's median (a shared machine's load drifts during a long measurement).
"""

from __future__ import annotations

import argparse
import csv
import json
import os
import re
import shlex
import shutil
import signal
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

GRID = ("--grid", "walk.forward_bias=0.2,0.4")


def sweep_args(steps: int, out: Path, *extra: str) -> list[str]:
    return ["lab", "sweep", "random-walk", "--seeds", "0-1", *GRID, "--steps", str(steps), "--out", str(out),
            "--force", "--no-progress", *extra]


def _timed(args: list[str]) -> dict[str, Any]:
    load0 = os.getloadavg()
    t0 = time.perf_counter()
    proc = subprocess.run([sys.executable, "-m", "lab", *args[1:]], capture_output=True, text=True)
    wall = time.perf_counter() - t0
    if proc.returncode != 0:
        raise SystemExit(f"failed ({proc.returncode}): {shlex.join(args)}\n{proc.stderr[-2000:]}")
    out = Path(args[args.index("--out") + 1])
    inner = json.loads((out / "sweep.json").read_text())["sweep"]
    return {"command": shlex.join(args), "wall_s": round(wall, 2), "sweep_wall_s": inner["wall_s"],
            "load_before": [round(x, 2) for x in load0], "load_after": [round(x, 2) for x in os.getloadavg()]}


def _rows(out: Path) -> list[dict[str, str]]:
    with open(out / "sweep.csv", newline="") as f:
        return [{k: v for k, v in r.items() if k != "wall_s"} for r in csv.DictReader(f)]


def identical(a: Path, b: Path) -> bool:
    """Same numbers: sweep.csv apart from wall_s, and every run's metrics.csv byte for byte."""
    if _rows(a) != _rows(b):
        return False
    runs_a = sorted(p.relative_to(a) for p in a.glob("*/seed-*/metrics.csv"))
    return runs_a == sorted(p.relative_to(b) for p in b.glob("*/seed-*/metrics.csv")) and all(
        (a / r).read_bytes() == (b / r).read_bytes() for r in runs_a)


class RayHead:
    """A local Ray cluster of N CPUs on a free port, in its own session; stopped by its process id."""

    def __init__(self, cpus: int = 2):
        self.tmp = tempfile.mkdtemp(prefix="rl")  # short: Ray's socket paths must stay under 107 bytes
        self.log = open(Path(self.tmp) / "head.log", "w+")  # noqa: SIM115 -- closed in stop()
        ray = Path(sys.executable).with_name("ray")
        self.proc = subprocess.Popen([str(ray), "start", "--head", "--block", "--port=0", f"--num-cpus={cpus}",
                                      "--include-dashboard=false", "--disable-usage-stats",
                                      f"--temp-dir={self.tmp}"], stdout=self.log, stderr=subprocess.STDOUT,
                                     start_new_session=True)
        deadline = time.monotonic() + 180
        self.address = None
        while self.address is None:
            if time.monotonic() > deadline or self.proc.poll() is not None:
                text = Path(self.log.name).read_text()
                self.stop()
                raise SystemExit(f"ray start did not come up; its log:\n{text[-3000:]}")
            time.sleep(0.5)
            m = re.search(r"ray start --address='([^']+)'", Path(self.log.name).read_text())
            self.address = m.group(1) if m else None

    def stop(self) -> None:
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGTERM)  # `ray start --block` stops the processes it started
            try:
                self.proc.wait(60)
            except subprocess.TimeoutExpired:
                os.killpg(self.proc.pid, signal.SIGKILL)
                self.proc.wait()
        self.log.close()
        shutil.rmtree(self.tmp, ignore_errors=True)  # the cluster's session folder and logs


def _median_of(rounds: list[dict[str, Any]]) -> dict[str, Any]:
    walls = [r["wall_s"] for r in rounds]
    return {**rounds[0], "wall_s": round(statistics.median(walls), 2), "wall_s_rounds": [r["wall_s"] for r in rounds],
            "load_rounds": [r["load_before"][0] for r in rounds]}


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m lab.sweep.bench", description=__doc__.splitlines()[0])
    p.add_argument("--steps", type=int, default=40000, help="steps of each run (default 40000: ~30 s per run "
                   "on an idle core)")
    p.add_argument("--out", type=Path, default=Path("runs/sweep-bench"))
    p.add_argument("--repeats", type=int, default=1, help="rounds of (jobs 1, jobs 2, Ray), interleaved; each "
                   "wall time is the median over the rounds (default 1)")
    p.add_argument("--no-ray", action="store_true", help="only the local backend")
    p.add_argument("--private", action="store_true", help="also `--ray --jobs 2` (a private Ray instance)")
    a = p.parse_args(argv)
    res: dict[str, Any] = {"scenario": "random-walk", "steps": a.steps, "cpus": os.cpu_count(),
                           "repeats": a.repeats}
    rounds: dict[str, list[dict[str, Any]]] = {}
    head = None if a.no_ray else RayHead(2)
    try:
        for _ in range(a.repeats):
            rounds.setdefault("jobs1", []).append(_timed(sweep_args(a.steps, a.out / "jobs1", "--jobs", "1")))
            rounds.setdefault("jobs2", []).append(_timed(sweep_args(a.steps, a.out / "jobs2", "--jobs", "2")))
            if head is not None:
                rounds.setdefault("ray_cluster", []).append(
                    _timed(sweep_args(a.steps, a.out / "ray", "--ray", head.address)))
            if head is not None and a.private:
                rounds.setdefault("ray_private", []).append(
                    _timed(sweep_args(a.steps, a.out / "ray-private", "--ray", "--jobs", "2")))
    finally:
        if head is not None:
            head.stop()
    res.update({k: _median_of(v) for k, v in rounds.items()})
    res["speedup_jobs2"] = round(res["jobs1"]["wall_s"] / res["jobs2"]["wall_s"], 3)
    res["identical_jobs1_jobs2"] = identical(a.out / "jobs1", a.out / "jobs2")
    res["targets"] = {"speedup_jobs2 >= 1.7": res["speedup_jobs2"] >= 1.7}
    for key, folder in (("ray_cluster", "ray"), ("ray_private", "ray-private")):
        if key in res:
            res[f"{key}_over_local"] = round(res[key]["wall_s"] / res["jobs2"]["wall_s"], 3)
            res[f"identical_{key}_local"] = identical(a.out / "jobs2", a.out / folder)
    if "ray_cluster" in res:
        res["ray_cluster"]["started_with"] = "ray start --head --num-cpus=2 --block --port=0"
        res["targets"]["ray_cluster_over_local <= 1.15"] = res["ray_cluster_over_local"] <= 1.15
        res["targets"]["identical_ray_cluster_local"] = res["identical_ray_cluster_local"]
    a.out.mkdir(parents=True, exist_ok=True)
    (a.out / "bench.json").write_text(json.dumps(res, indent=2) + "\n")
    print(json.dumps(res, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
