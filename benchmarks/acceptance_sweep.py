"""Calibrate the acceptance rule (docs/engine.md) of a bundle on val: the engine registers every pair as it
does at serve time (no depth masks), each PnP pose is labelled right or wrong by the ground truth (RMSE
< 10 cm, PROTOCOL's RR threshold), and every (min_inliers, min_inlier_ratio) of the grid is scored:

- ``wrong_accepted``: share of the wrong poses the rule reports as found (what the rule must keep rare);
- ``right_accepted``: share of the right poses it keeps (recall);
- ``precision``: share of the accepted poses that are right.

The recommended rule is the one with the highest ``right_accepted`` (> 0) among those with
``wrong_accepted <= --max-wrong`` (ties: the smaller thresholds). It is printed as the config snippet the
export writes into the manifest (``extra: {acceptance: {...}}``).

    python benchmarks/acceptance_sweep.py --bench data/synth-s2 --split val --pairs 200 \\
        [--bundle DIR] [--initial-pose-noise 2,5] [--min-inliers 6,10,20,30,50] \\
        [--min-ratio 0,0.05,0.1,0.2,0.3] [--max-wrong 0.01] [--json OUT]
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any

import numpy as np


def sweep(rows: list[dict[str, Any]], min_inliers: list[int], min_ratio: list[float]) -> list[dict[str, Any]]:
    """rows: {"has_pose", "right", "num_inliers", "inlier_ratio"} per pair -> one dict per rule."""
    has = np.array([r["has_pose"] for r in rows], bool)
    right = np.array([r["right"] for r in rows], bool) & has
    wrong = has & ~right
    inl = np.array([r["num_inliers"] for r in rows], np.int64)
    ratio = np.array([r["inlier_ratio"] for r in rows], np.float64)
    out = []
    for n in min_inliers:
        for q in min_ratio:
            acc = has & (inl >= n) & (ratio >= q)
            out.append({
                "min_inliers": int(n), "min_inlier_ratio": float(q), "accepted": int(acc.sum()),
                "wrong_accepted": float((acc & wrong).sum() / max(wrong.sum(), 1)),
                "right_accepted": float((acc & right).sum() / max(right.sum(), 1)),
                "precision": float((acc & right).sum() / acc.sum()) if acc.any() else None,
            })  # fmt: skip
    return out


def recommend(table: list[dict[str, Any]], max_wrong: float) -> dict[str, Any] | None:
    """The rule keeping the most right poses among those with wrong_accepted <= max_wrong (ties: smaller)."""
    ok = [r for r in table if r["wrong_accepted"] <= max_wrong and r["right_accepted"] > 0]
    if not ok:  # no rule keeps a right pose without accepting too many wrong ones
        return None
    return max(ok, key=lambda r: (r["right_accepted"], -r["min_inliers"], -r["min_inlier_ratio"]))


def collect(args: argparse.Namespace) -> list[dict[str, Any]]:
    from grip import metrics
    from grip.data.benchmark import load_pairs
    from grip.runtime import preprocess
    from grip.runtime.engine import Registrar
    from grip.runtime.evaluation import pair_indices, parse_noise
    from grip.runtime.pipeline import perturbed_pose

    registrar = Registrar(args.bundle, intra_op_threads=args.threads)
    noise = parse_noise(args.initial_pose_noise)
    pairs = load_pairs(args.bench, args.split)
    n = len(pairs) if args.pairs is None else min(args.pairs, len(pairs))
    rows = []
    for i in pair_indices(n, args.shard):
        pair = pairs[i]
        prep = preprocess.prepare(pair.read_image(), pair.read_cloud(), pair.K, registrar.spec)
        T_init = None
        if noise is not None:
            rng = np.random.default_rng([args.noise_seed, i])
            T_init = perturbed_pose(
                pair.T_camera_from_cloud, prep.eval_points.mean(axis=0), rng, *noise, exact=True
            )
        final = registrar.register_prepared(prep, T_init).final
        T = final.T_camera_from_cloud
        rmse = None if T is None else metrics.registration_rmse(prep.eval_points, pair.T_camera_from_cloud, T)
        rows.append({"pair": i, "scene": pair.scene, "has_pose": T is not None,
                     "right": rmse is not None and rmse < metrics.RR_THRESHOLD, "rmse": rmse,
                     "num_inliers": int(final.num_inliers), "num_correspondences": final.num_correspondences,
                     "inlier_ratio": final.inlier_ratio})  # fmt: skip
        print(f"pair {i}: {rows[-1]['num_inliers']} inliers ({100 * final.inlier_ratio:.1f} %), rmse {rmse}",
              file=sys.stderr)  # fmt: skip
    return rows


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--bundle", type=Path, default=None, help="default: the shipped bundle")
    parser.add_argument("--bench", type=Path, required=True)
    parser.add_argument("--split", default="val")
    parser.add_argument("--pairs", type=int, default=None)
    parser.add_argument("--shard", default=None, metavar="I/N")
    parser.add_argument("--initial-pose-noise", default=None, metavar="DEG,CM",
                        help="stage 2 from the ground truth moved by DEG / CM, not stage 1's T0")  # fmt: skip
    parser.add_argument("--noise-seed", type=int, default=0)
    parser.add_argument("--min-inliers", default="6,10,15,20,30,50,80")
    parser.add_argument("--min-ratio", default="0,0.05,0.1,0.15,0.2,0.3")
    parser.add_argument("--max-wrong", type=float, default=0.01, help="largest share of wrong poses accepted")
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--json", type=Path, default=None)
    args = parser.parse_args(argv)
    rows = collect(args)
    table = sweep(
        rows, [int(x) for x in args.min_inliers.split(",")], [float(x) for x in args.min_ratio.split(",")]
    )
    best = recommend(table, args.max_wrong)
    right = sum(r["right"] for r in rows)
    wrong = sum(r["has_pose"] and not r["right"] for r in rows)
    none = len(rows) - right - wrong
    print(f"{len(rows)} pairs: {right} right poses, {wrong} wrong poses, {none} without one")
    print("| min_inliers | min_inlier_ratio | accepted | wrong accepted % | right accepted % | precision % |")
    print("|---:|---:|---:|---:|---:|---:|")
    for r in table:
        prec = "–" if r["precision"] is None else f"{100 * r['precision']:.1f}"
        print(f"| {r['min_inliers']} | {r['min_inlier_ratio']:.2f} | {r['accepted']} | "
              f"{100 * r['wrong_accepted']:.1f} | {100 * r['right_accepted']:.1f} | {prec} |")  # fmt: skip
    if best is None:
        print(f"no rule of the grid keeps a right pose with wrong accepted <= {100 * args.max_wrong:.1f} %")
    else:
        snippet = {"min_inliers": best["min_inliers"], "min_inlier_ratio": best["min_inlier_ratio"]}
        print(
            f"recommended (wrong accepted <= {100 * args.max_wrong:.1f} %): extra: {{acceptance: {snippet}}}"
        )
    if args.json is not None:
        args.json.write_text(json.dumps({"rows": rows, "table": table, "recommended": best}, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
