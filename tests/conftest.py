"""Shared fixtures: scenarios loaded with small overrides, and a way to run the `lab` command."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent


def run_lab(*args: str, timeout: float = 600, cwd: Path | None = None) -> subprocess.CompletedProcess:
    """Run `python -m lab ARGS` and capture its output."""
    return subprocess.run([sys.executable, "-m", "lab", *args], capture_output=True, text=True, timeout=timeout,
                          cwd=cwd or ROOT)


@pytest.fixture
def lab_cmd():
    return run_lab
