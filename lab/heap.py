"""The C heap (issue 14): glibc's allocator is told to give large blocks back, and freed pages are trimmed.

Measured (ch3-shoot, 2,000 trials headless, seed 0; scenarios/README.md, "Server hardening"): with glibc's
defaults the RSS rose 72.9 -> 77.7 MiB over the run and was still rising, with the Python heap flat. The cause is
glibc's *dynamic* mmap threshold: a large block (a numpy temporary over 128 KiB) is first mapped on its own, and
when it is freed glibc raises the threshold to its size, so every later block of that size comes from the heap,
which the learner's mixed sizes then fragment. With the threshold fixed (``M_MMAP_THRESHOLD``, which also turns
the dynamic rule off) the same run stayed at 72.5 -> 73.1 MiB (at 64 KiB) and 72.9 -> 73.3 (at 1 MiB).
``M_ARENA_MAX`` alone changed nothing. Why 1 MiB and not lower: a block over the threshold is mapped and unmapped
every time, so its pages fault in anew -- a camera-sized image (240 x 320 x 3, 230 kB) copied and blurred cost
0.47 ms of CPU at 64 KiB, 0.34 ms at 256 KiB and 0.076 ms at 1 MiB, as with glibc's default (0.073 ms).

Training a network is the other way round (issue 19): SB3's pixel DQN allocates and frees tensors of 1-2 MB at
every gradient step (a batch of 32 camera images as float32 is 1.8 MB), so at 1 MiB each was mapped, unmapped
and faulted in anew -- 260 munmap calls a second, a third of its CPU in the kernel. 4,000 steps of it took
52.4 s user + 25.3 s system at 1 MiB, 48.2 + 9.6 s with a 32 MiB threshold, 49.4 + 0.8 s with also a 256 MiB
trim threshold (the heap's top is not given back after every batch), with the same policy to the digit; so the
baselines train with ``TRAIN_MMAP_THRESHOLD`` and ``TRAIN_TRIM_THRESHOLD``.
"""

from __future__ import annotations

import ctypes
import functools
import os

M_TRIM_THRESHOLD = -1  # glibc's mallopt parameters (malloc.h)
M_MMAP_THRESHOLD = -3
MMAP_THRESHOLD = 1024 * 1024  # blocks of this size or more are mapped on their own and unmapped when freed
TRAIN_MMAP_THRESHOLD = 32 * 1024 * 1024  # network training (see the module docstring)
TRAIN_TRIM_THRESHOLD = 256 * 1024 * 1024  # free memory at the heap's top kept up to this much


@functools.cache
def _libc() -> ctypes.CDLL | None:
    try:
        libc = ctypes.CDLL("libc.so.6")
        libc.mallopt  # noqa: B018 -- glibc only
        libc.malloc_trim  # noqa: B018
        return libc
    except (OSError, AttributeError):
        return None


def tune_heap(mmap_threshold: int = MMAP_THRESHOLD, trim_threshold: int | None = None) -> bool:
    """Fix glibc's mmap threshold, and its trim threshold if given (see the module docstring); False where
    there is no glibc, or where the user set ``MALLOC_MMAP_THRESHOLD_`` themselves (theirs is kept)."""
    if "MALLOC_MMAP_THRESHOLD_" in os.environ:
        return False
    libc = _libc()
    if libc is None:
        return False
    ok = bool(libc.mallopt(M_MMAP_THRESHOLD, int(mmap_threshold)))
    if trim_threshold is not None and "MALLOC_TRIM_THRESHOLD_" not in os.environ:
        ok = bool(libc.mallopt(M_TRIM_THRESHOLD, int(trim_threshold))) and ok
    return ok


def trim_heap() -> bool:
    """Give the C heap's free pages back to the OS (glibc ``malloc_trim``); False where there is none.

    Measured on ch3-shoot in fast mode: freed blocks of the loop's, viser's and the encoders' threads stay in
    glibc's per-thread arenas; after ``malloc_trim(0)`` the RSS is back at its early level. So a soak measures
    what is live, not what the allocator keeps.
    """
    libc = _libc()
    if libc is None:
        return False
    libc.malloc_trim(0)
    return True
