"""Where a result came from: the lab's version and commit, the libraries, the machine and the configuration."""

from __future__ import annotations

import os
import platform
import subprocess
import sys
from datetime import UTC, datetime
from functools import cache
from importlib import metadata
from pathlib import Path
from typing import Any

LIBRARIES = ("numpy", "pymunk", "opencv-python-headless", "viser", "rerun-sdk", "gymnasium", "matplotlib")
_ROOT = Path(__file__).resolve().parent.parent


def _version(dist: str) -> str | None:
    try:
        return metadata.version(dist)
    except metadata.PackageNotFoundError:
        return None


@cache
def git_commit() -> dict[str, Any] | None:
    """The commit of the source tree the lab runs from and whether it had uncommitted changes (None: no git)."""
    try:
        head = subprocess.run(["git", "rev-parse", "HEAD"], cwd=_ROOT, capture_output=True, text=True,
                              timeout=5)
        if head.returncode != 0:
            return None
        dirty = subprocess.run(["git", "status", "--porcelain", "--untracked-files=no"], cwd=_ROOT,
                               capture_output=True, text=True, timeout=5)
    except (OSError, subprocess.SubprocessError):
        return None
    return {"commit": head.stdout.strip(), "dirty": bool(dirty.stdout.strip())}


@cache
def environment() -> dict[str, Any]:
    """Lab version, git commit, Python, library versions and the machine (cached: it does not change)."""
    return {
        "lab": _version("lab"),
        "git": git_commit(),
        "python": sys.version.split()[0],
        "libraries": {name: _version(name) for name in LIBRARIES},
        "machine": {"system": platform.system(), "release": platform.release(), "arch": platform.machine(),
                    "cpus": os.cpu_count(), "host": platform.node()},
    }


def provenance(scenario: Any = None) -> dict[str, Any]:
    """:func:`environment`, the time, and the scenario's name, file and resolved configuration (every key)."""
    out: dict[str, Any] = {"created": datetime.now(UTC).isoformat(timespec="seconds"), **environment()}
    if scenario is not None:
        out["scenario"] = {"name": scenario.name, "path": str(scenario.path), "config": scenario.to_dict()}
    return out
