"""Does ``cloud_up: "auto"`` find the up axis? Benchmark pairs are stored in another frame (``--store-up``:
each cloud and its ground truth turned so that the scene's up points along that axis), then registered
through the engine (``grip.Registrar.register``, the user's path: no depth masks) three ways: as given (no
hint), with the true ``cloud_up``, and with ``"auto"``. Prints how often auto chose the true axis, IR / RR
of the three, and the time per pair. ``--store-up +z`` keeps the clouds as stored (e.g. SUN3D's y-up frame,
``--true-up +y``).

    python benchmarks/up_auto.py --bench data/synth-c1 --split val --shard 1/20 --store-up +y
    python benchmarks/up_auto.py --bench data/sun3d-bench --split test --store-up +z --true-up +y
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np

from grip import geometry, metrics
from grip.cli.evaluate import select_pairs
from grip.data.benchmark import load_pairs, turned_pairs
from grip.runtime import preprocess
from grip.runtime.engine import Registrar


def score(reg, pair, depth: np.ndarray, cloud: np.ndarray) -> tuple[float, bool]:
    """(IR %, registered at RMSE < 10 cm) of a Registration on a pair (every cloud point in the RMSE)."""
    f = reg.final
    ir = 100.0 * metrics.inlier_ratio(f.pixels, f.points, depth, pair.K, pair.T_camera_from_cloud)
    T = f.T_camera_from_cloud
    rmse = metrics.registration_rmse(cloud, pair.T_camera_from_cloud, T) if T is not None else np.inf
    return ir, bool(rmse < metrics.RR_THRESHOLD)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--bundle", type=Path, default=Path("weights/default.bundle"))
    ap.add_argument("--bench", type=Path, required=True)
    ap.add_argument("--split", default="val")
    ap.add_argument("--shard", default=None, metavar="I/N")
    ap.add_argument("--limit", type=int, default=None)
    ap.add_argument("--store-up", default="+y", help="the axis the scene's up points along as stored")
    ap.add_argument("--true-up", default=None, help="the clouds' up as read (default: --store-up's)")
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--json", type=Path, default=None, help="write the per-pair rows here")
    args = ap.parse_args()

    pairs = load_pairs(args.bench, args.split)
    pairs = [pairs[i] for i in select_pairs([p.scene for p in pairs], None, args.limit, args.shard)]
    store = geometry.parse_up(args.store_up, "--store-up")
    pairs = turned_pairs(pairs, geometry.up_rotation(store).T)  # z-up -> up along store
    true_up = geometry.parse_up(args.true_up or args.store_up, "--true-up")
    registrar = Registrar(args.bundle, intra_op_threads=args.threads)
    rows = []
    for pair in pairs:
        rgb, cloud = pair.read_image(), pair.read_cloud()
        depth = pair.read_depth(max_depth=preprocess.MAX_DEPTH)
        row = {"scene": pair.scene, "image": str(pair.image)}
        for name, up in (("plain", None), ("true", true_up.tolist()), ("auto", "auto")):
            t = time.perf_counter()
            reg = registrar.register(rgb, cloud, pair.K, cloud_up=up)
            ms = 1000.0 * (time.perf_counter() - t)
            ir, ok = score(reg, pair, depth, cloud.astype(np.float64))
            row[name] = {"IR": ir, "registered": ok, "ms": ms, "inliers": int(reg.num_inliers),
                         "cloud_up": None if reg.cloud_up is None else list(reg.cloud_up)}  # fmt: skip
        row["auto_found"] = bool(np.allclose(row["auto"]["cloud_up"], true_up, atol=1e-6))
        rows.append(row)
        print(f"{pair.scene:<12} auto up {row['auto']['cloud_up']} found {row['auto_found']}  "
              + "  ".join(f"{k} IR {row[k]['IR']:5.1f} reg {int(row[k]['registered'])}"
                          for k in ("plain", "true", "auto")), flush=True)  # fmt: skip
    n = len(rows)
    print(f"\n{args.bench} {args.split} {args.shard or ''}: {n} pairs stored {args.store_up}-up, "
          f"true up {true_up.tolist()}")  # fmt: skip
    print(f"auto chose the true axis on {sum(r['auto_found'] for r in rows)} / {n}")
    for k in ("plain", "true", "auto"):
        print(f"{k:<6} IR {np.mean([r[k]['IR'] for r in rows]):6.2f} %  RR "
              f"{100.0 * np.mean([r[k]['registered'] for r in rows]):5.1f} %  "
              f"{np.median([r[k]['ms'] for r in rows]):7.0f} ms / pair (median)")  # fmt: skip
    if args.json:
        args.json.write_text(json.dumps({"args": {k: str(v) for k, v in vars(args).items()}, "pairs": rows}))


if __name__ == "__main__":
    main()
