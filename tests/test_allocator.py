"""grip.allocator: glibc malloc keeps freed memory (fewer page faults), GRIP_MALLOC=default opts out."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import textwrap

import pytest

from grip.allocator import _libc

# allocate and free arrays of 0.2-24 MB the way a training step's temporaries come and go, and count the
# minor page faults (pages the kernel had to hand back to the process)
_WORKLOAD = textwrap.dedent(
    """
    import json, resource
    import numpy as np
    from grip.allocator import tune_malloc

    tuned = tune_malloc()
    rng = np.random.default_rng(0)
    before = resource.getrusage(resource.RUSAGE_SELF).ru_minflt
    for _ in range(30):
        arrays = [np.ones(int(n)) for n in rng.integers(20_000, 3_000_000, 8)]
        total = sum(float(a.sum()) for a in arrays)
        del arrays
    faults = resource.getrusage(resource.RUSAGE_SELF).ru_minflt - before
    print(json.dumps({"tuned": tuned, "again": tune_malloc(), "faults": faults}))
    """
)


def _run(malloc: str | None) -> dict:
    env = {k: v for k, v in os.environ.items() if k != "GRIP_MALLOC"}
    if malloc is not None:
        env["GRIP_MALLOC"] = malloc
    out = subprocess.run(
        [sys.executable, "-c", _WORKLOAD], env=env, capture_output=True, text=True, check=True
    )
    return json.loads(out.stdout.strip().splitlines()[-1])


@pytest.mark.skipif(_libc() is None, reason="not glibc: tune_malloc is a no-op there")
def test_tuned_malloc_keeps_freed_memory_and_the_default_can_be_asked_for():
    tuned, default = _run(None), _run("default")
    assert tuned["tuned"] and tuned["again"]  # in force, and idempotent
    assert not default["tuned"] and not default["again"]
    # glibc's defaults trim the freed heap and fault it in again on the next allocation
    assert default["faults"] > 20_000
    assert tuned["faults"] * 4 < default["faults"], (tuned, default)


# glibc's mallopt freezes the mmap threshold once the trim threshold is set: without a threshold of its own
# every block above ~128 KiB would be a fresh mmap (faulted in, zeroed, unmapped on free). mallinfo2's hblks
# counts them.
_MMAP_CHECK = textwrap.dedent(
    """
    import ctypes, ctypes.util, json
    from grip.allocator import tune_malloc

    tuned = tune_malloc()
    libc = ctypes.CDLL(ctypes.util.find_library("c"))
    names = ("arena", "ordblks", "smblks", "hblks", "hblkhd", "usmblks", "fsmblks", "uordblks", "fordblks",
             "keepcost")

    class MallInfo2(ctypes.Structure):
        _fields_ = [(n, ctypes.c_size_t) for n in names]

    libc.mallinfo2.restype = MallInfo2
    libc.malloc.restype, libc.malloc.argtypes = ctypes.c_void_p, [ctypes.c_size_t]
    libc.free.argtypes = [ctypes.c_void_p]
    mmapped = []
    for _ in range(2):  # a step's temporaries, twice: 1-24 MiB
        before = libc.mallinfo2().hblks
        blocks = [libc.malloc(n << 20) for n in (1, 4, 8, 24)]
        mmapped.append(libc.mallinfo2().hblks - before)
        for b in blocks:
            libc.free(b)
    print(json.dumps({"tuned": tuned, "mmapped": mmapped}))
    """
)


@pytest.mark.skipif(_libc() is None or not hasattr(_libc(), "mallinfo2"), reason="needs glibc >= 2.33")
def test_tuned_malloc_serves_a_steps_tensors_from_the_heap_not_fresh_mmaps():
    def run(malloc: str | None) -> dict:
        env = {k: v for k, v in os.environ.items() if k != "GRIP_MALLOC"}
        env.update({"GRIP_MALLOC": malloc} if malloc else {})
        out = subprocess.run([sys.executable, "-c", _MMAP_CHECK], env=env, capture_output=True, text=True,
                             check=True)  # fmt: skip
        return json.loads(out.stdout.strip().splitlines()[-1])

    tuned, default = run(None), run("default")
    assert tuned == {"tuned": True, "mmapped": [0, 0]}, tuned
    assert default["mmapped"][0] == 4  # glibc's start: every block above 128 KiB mmap'd until one is freed
