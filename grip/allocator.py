"""glibc malloc settings for the torch CPU loops: keep freed memory instead of handing it back to the kernel.

PyTorch's CPU allocator is the C library's. With glibc's defaults every training step frees its large
temporaries, the heap top is trimmed back to the kernel and the next step faults the same pages in again:
~1.4 M minor page faults and ~20 % system time per 10 stage-1 steps on this project's machines
(``benchmarks/allocator.sh`` measures it). A large trim threshold and top pad keep the freed memory in the
process, at a few percent more resident memory (one process: step 0.72x).

Setting either of them also freezes glibc's mmap threshold where it stands (``mallopt`` turns its dynamic
adjustment off), as low as 128 KiB: every larger block is then a fresh ``mmap`` that the kernel zeroes and
faults in, and ``munmap`` on free, which halved the speed of long training runs (docs/stage1.md, "The frozen
mmap threshold"). So the threshold is set too, to glibc's largest on 64 bits (32 MiB): the tensors of a step
come from the kept heap.

``tune_malloc()`` applies that through ``mallopt`` (``ctypes``; no install, no environment variable needed
before start). It is a no-op off glibc and when ``GRIP_MALLOC=default`` is set (the escape hatch, and the
control arm of the benchmark). Torch-free.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import os

M_TRIM_THRESHOLD = -1  # glibc's mallopt parameter numbers (malloc.h)
M_TOP_PAD = -2
M_MMAP_THRESHOLD = -3
TRIM_THRESHOLD = 2**31 - 1  # mallopt takes an int: the largest it accepts, ~2 GiB of free heap top kept
TOP_PAD = 1 << 30  # each heap growth asks the kernel for 1 GiB more than it needs (address space only)
MMAP_THRESHOLD = 32 << 20  # glibc's DEFAULT_MMAP_THRESHOLD_MAX on 64 bits: only larger blocks are mmap'd

_applied: bool | None = None


def _libc() -> ctypes.CDLL | None:
    name = ctypes.util.find_library("c")
    if name is None:
        return None
    try:
        libc = ctypes.CDLL(name)
    except OSError:
        return None
    if not hasattr(libc, "mallopt") or not hasattr(libc, "gnu_get_libc_version"):
        return None  # not glibc (musl, macOS): nothing to tune
    return libc


def tune_malloc() -> bool:
    """Set glibc's trim threshold, top pad and mmap threshold for this process (and the children it forks).

    Returns whether the settings are in force. Idempotent; ``GRIP_MALLOC=default`` leaves malloc alone.
    """
    global _applied
    if _applied is not None:
        return _applied
    _applied = False
    if os.environ.get("GRIP_MALLOC", "").strip().lower() == "default":
        return False
    libc = _libc()
    if libc is None:
        return False
    libc.mallopt.argtypes = [ctypes.c_int, ctypes.c_int]
    libc.mallopt.restype = ctypes.c_int
    settings = ((M_TRIM_THRESHOLD, TRIM_THRESHOLD), (M_TOP_PAD, TOP_PAD), (M_MMAP_THRESHOLD, MMAP_THRESHOLD))
    _applied = all(bool(libc.mallopt(param, value)) for param, value in settings)
    return _applied
