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
"""

from __future__ import annotations

import ctypes
import functools
import os

M_MMAP_THRESHOLD = -3  # glibc's mallopt parameter (malloc.h)
MMAP_THRESHOLD = 1024 * 1024  # blocks of this size or more are mapped on their own and unmapped when freed


@functools.cache
def _libc() -> ctypes.CDLL | None:
    try:
        libc = ctypes.CDLL("libc.so.6")
        libc.mallopt  # noqa: B018 -- glibc only
        libc.malloc_trim  # noqa: B018
        return libc
    except (OSError, AttributeError):
        return None


def tune_heap(mmap_threshold: int = MMAP_THRESHOLD) -> bool:
    """Fix glibc's mmap threshold (see the module docstring); False where there is no glibc, or where the
    user set ``MALLOC_MMAP_THRESHOLD_`` themselves (theirs is kept)."""
    if "MALLOC_MMAP_THRESHOLD_" in os.environ:
        return False
    libc = _libc()
    if libc is None:
        return False
    return bool(libc.mallopt(M_MMAP_THRESHOLD, int(mmap_threshold)))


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
