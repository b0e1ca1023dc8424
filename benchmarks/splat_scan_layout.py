"""Why grip.splat uses a blocked scan in (N, pixels) layout for the transmittance.

    .venv/bin/python benchmarks/splat_scan_layout.py [--n 1024] [--pixels 4800] [--repeat 20]

Times three ways of computing the exclusive transmittance T[i] = prod_{j<i} (1 - g_j) for every
pixel, single-threaded NumPy, float32, and checks they agree:
  cumprod_last:  layout (pixels, N), np.cumprod along the contiguous N axis (ONNX.md's suggestion)
  cumprod_first: layout (N, pixels), np.cumprod along axis 0
  blocked:       layout (N, pixels), grip.splat's scan (16-step in-block products vectorised over
                 blocks and pixels, np.multiply.accumulate over block totals, one offset multiply)
and the matching exp step (np.exp vs cv2.exp).
"""

from __future__ import annotations

import argparse
import statistics
import time

import cv2
import numpy as np

BLOCK = 16


def blocked_exclusive(one_minus_g: np.ndarray) -> np.ndarray:
    """(N, P) -> (N + 1, P): row i = prod of rows < i (as in grip.splat._splat_kernel)."""
    n, p = one_minus_g.shape
    t = np.empty((n + 1, p), np.float32)
    t[0] = 1.0
    t[1:] = one_minus_g
    blocks = t[1:].reshape(n // BLOCK, BLOCK, p)
    for k in range(1, BLOCK):
        np.multiply(blocks[:, k], blocks[:, k - 1], out=blocks[:, k])
    offsets = np.multiply.accumulate(blocks[:, -1], axis=0)
    np.multiply(blocks[1:], offsets[:-1, None, :], out=blocks[1:])
    return t


def _ms(fn, repeat: int) -> float:
    fn()
    out = []
    for _ in range(repeat):
        t = time.perf_counter()
        fn()
        out.append(time.perf_counter() - t)
    return statistics.median(out) * 1e3


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--n", type=int, default=1024)
    ap.add_argument("--pixels", type=int, default=4800)
    ap.add_argument("--repeat", type=int, default=20)
    args = ap.parse_args(argv)
    n = -(-args.n // BLOCK) * BLOCK
    rng = np.random.default_rng(0)
    om_np = (1.0 - rng.uniform(0.0, 0.02, (n, args.pixels))).astype(np.float32)  # (N, P)
    om_pn = np.ascontiguousarray(om_np.T)  # (P, N)
    ref = np.cumprod(om_np.astype(np.float64), axis=0)
    res = {
        "cumprod_last (P,N)": _ms(lambda: np.cumprod(om_pn, axis=1), args.repeat),
        "cumprod_first (N,P)": _ms(lambda: np.cumprod(om_np, axis=0), args.repeat),
        "blocked (N,P)": _ms(lambda: blocked_exclusive(om_np), args.repeat),
    }
    err = float(np.abs(blocked_exclusive(om_np)[1:] - ref).max())
    x = -rng.uniform(0, 30, (n, args.pixels)).astype(np.float32)
    res["np.exp"] = _ms(lambda: np.exp(x), args.repeat)
    res["cv2.exp"] = _ms(lambda: cv2.exp(x), args.repeat)
    print(f"N={n}, pixels={args.pixels}, float32, median of {args.repeat} (ms)")
    for k, v in res.items():
        print(f"  {k:<22} {v:8.2f}")
    print(f"  blocked vs float64 cumprod: max abs diff {err:.2e}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
