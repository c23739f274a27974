"""lab.heap (issue 14): glibc's dynamic mmap threshold is turned off, so large freed blocks go back to the OS."""

import subprocess
import sys

import pytest

PROBE = r"""
import ctypes, sys
libc = ctypes.CDLL("libc.so.6")
class MallInfo2(ctypes.Structure):
    _fields_ = [(n, ctypes.c_size_t) for n in
                ("arena", "ordblks", "smblks", "hblks", "hblkhd", "usmblks", "fsmblks", "uordblks", "fordblks",
                 "keepcost")]
libc.mallinfo2.restype = MallInfo2
libc.malloc.restype = ctypes.c_void_p
libc.free.argtypes = [ctypes.c_void_p]
if sys.argv[1] == "tuned":
    from lab.heap import tune_heap
    assert tune_heap()
if sys.argv[1] == "training":
    from lab.heap import TRAIN_MMAP_THRESHOLD, TRAIN_TRIM_THRESHOLD, tune_heap
    assert tune_heap(TRAIN_MMAP_THRESHOLD, TRAIN_TRIM_THRESHOLD)
size = 2_000_000  # over glibc's initial threshold (128 KiB) and over ours (1 MiB)
base = libc.mallinfo2().hblks  # the blocks mapped on their own so far (the interpreter's)
a = libc.malloc(size)
first = libc.mallinfo2().hblks - base
libc.free(a)  # glibc's dynamic rule now raises its threshold to 2,000,000
b = libc.malloc(size)
print(first, libc.mallinfo2().hblks - base)
libc.free(b)
"""


def _probe(mode: str) -> tuple[int, int]:
    r = subprocess.run([sys.executable, "-c", PROBE, mode], capture_output=True, text=True, timeout=60,
                       env={"PATH": "/usr/bin:/bin"})
    if r.returncode != 0 and "mallinfo2" in r.stderr:
        pytest.skip("no glibc mallinfo2 here")
    assert r.returncode == 0, r.stderr
    first, second = map(int, r.stdout.split())
    return first, second


def test_large_block_mapped_again_after_free_once_tuned():
    if not sys.platform.startswith("linux"):
        pytest.skip("glibc only")
    # glibc's default: the first large block is mapped, the one after its free comes from the heap
    assert _probe("plain") == (1, 0)
    # tuned: the threshold is fixed, so the second one is mapped too (and unmapped when freed)
    assert _probe("tuned") == (1, 1)


TRIM_PROBE = PROBE.split("size = ")[0] + r"""
size = 8_000_000  # under the training mmap threshold: at the heap's top
a = libc.malloc(size)
before = libc.mallinfo2().arena
libc.free(a)
print(int(libc.mallinfo2().arena < before))  # 1: the heap's top was given back (trimmed) at the free
"""


def test_training_keeps_batch_sized_blocks_in_the_heap():
    """The baselines' setting (issue 19): a 2 MB block, a batch of camera images, is never mapped on its own,
    and a freed block at the heap's top is not trimmed away, so a network's batches do not fault their pages in
    anew each time."""
    if not sys.platform.startswith("linux"):
        pytest.skip("glibc only")
    assert _probe("training") == (0, 0)
    r = subprocess.run([sys.executable, "-c", TRIM_PROBE, "training"], capture_output=True, text=True, timeout=60,
                       env={"PATH": "/usr/bin:/bin"})
    assert r.returncode == 0, r.stderr
    assert r.stdout.split() == ["0"]  # kept: glibc's default trim threshold (128 KiB) would give it back
