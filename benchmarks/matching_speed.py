"""The fast matching against its plain form (grip.runtime.matching vs grip.runtime.matching_reference), in one
run so the ratio shares the machine's load (issue 27 part 4).

    python benchmarks/matching_speed.py [--bundle DIR] [--pair data/sun3d-bench:0] [--runs 15] [--threads 1]
        [--json OUT]

On one benchmark pair, whole registrations (``Registrar.register``, the bundle's matching: the shipped one is
sixteen matchings, one unguided and five guided passes from each of three starts) with the fast coarse / fine
matching and as before (the reference forms swapped in), interleaved run by run; prints the median ms of
each, the ratio, and whether the fast and reference forms registered the same pose with the same
correspondences (the parity tests, tests/test_matching_parity.py, hold them to the same matches on random
inputs; on real features a near-tie of two fine similarities can fall the other way: 2 of 159 synth-c1v pairs
moved by 1 and 5 of ~400 correspondences).
"""

from __future__ import annotations

import argparse
import json
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

import numpy as np

from export.bench_splat import interleaved_medians
from grip.data.benchmark import load_pairs
from grip.runtime import matching, matching_reference
from grip.runtime.engine import Registrar


@contextmanager
def reference_matching() -> Iterator[None]:
    """grip.runtime.matching.match runs the reference coarse / fine matching inside the block (the coarse
    similarity computed by every matching, as before it was shared)."""
    fast = matching.coarse_matching, matching.fine_matching

    def coarse(*args: object, similarity: object = None, **kwargs: object) -> object:
        return matching_reference.coarse_matching_reference(*args, **kwargs)  # computes its own similarity

    matching.coarse_matching = coarse
    matching.fine_matching = matching_reference.fine_matching_reference
    try:
        yield
    finally:
        matching.coarse_matching, matching.fine_matching = fast


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--bundle", default=None, help="bundle folder (default: the shipped one)")
    ap.add_argument("--pair", default="data/sun3d-bench:0", metavar="BENCH[:I]")
    ap.add_argument("--runs", type=int, default=15)
    ap.add_argument("--threads", type=int, default=1, help="onnxruntime / KD-tree threads")
    ap.add_argument("--json", type=Path, default=None)
    args = ap.parse_args()
    bench, _, index = args.pair.partition(":")
    pair = load_pairs(Path(bench), "test")[int(index or 0)]
    rgb, cloud = pair.read_image(), pair.read_cloud()
    reg = Registrar(args.bundle, intra_op_threads=args.threads)

    def fast() -> object:
        return reg.register(rgb, cloud, pair.K)

    def reference() -> object:
        with reference_matching():
            return reg.register(rgb, cloud, pair.K)

    a, b = fast(), reference()
    fa, fb = a.final, b.final
    same = (
        np.array_equal(fa.pixels, fb.pixels)
        and np.array_equal(fa.points, fb.points)
        and np.allclose(fa.T_camera_from_cloud, fb.T_camera_from_cloud, atol=1e-9)
    )
    variants = {"before": reference, "fast": fast}
    ms = interleaved_medians(variants, repeat=args.runs, warmup=1)
    result = {"pair": args.pair, "bundle": args.bundle or "shipped", "runs": args.runs,
              "threads": args.threads, "ms": ms, "ratio": ms["fast"] / ms["before"],
              "same_result": bool(same), "correspondences": int(len(fa.pixels))}  # fmt: skip
    print(f"{args.pair}, {len(cloud)} points, {args.threads} thread(s), medians of {args.runs}:")
    for name, v in ms.items():
        print(f"  {name:30s} {v:7.1f} ms  (x{v / ms['before']:.2f})")
    print(f"  same pose and correspondences: {'yes' if same else 'NO'} ({len(fa.pixels)} correspondences)")
    if args.json:
        args.json.write_text(json.dumps(result, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
