"""Score stage 1's guided search for every start count k and screening depth d from one run per pair: the
network and the passes run once from each of up to ``--starts`` starting poses (stage 1's own, then the
sequential-RANSAC modes, grip.runtime.pipeline.stage1_hypotheses), one pass at a time, and every
(``matching.guided_starts`` k, ``matching.guided_screen`` d) is scored from those runs as guided_search would
run it (pick the start with the most unguided support after its first d passes; ties: the first). The oracle
column registers a pair when any of the k starts' full runs does (what a perfect pick would give).

    python benchmarks/guided_starts_sweep.py CKPT --bench data/synth-c1v --split test --shard 1/8 \\
        --pairs 100 --starts 6

The checkpoint's guided passes are the ones run. Cheaper than benchmarks/matching_sweep.py with a
guided_starts x guided_screen grid, which reruns the passes per setting, and it gives the same numbers
(guided_passes run in parts is guided_passes, tests/test_guided.py). A second table ranks the starts after
their last pass by other measures than the unguided support (RANKINGS). ``--json`` writes every row and run.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from matching_sweep import add_pair_arguments, tuning_pairs  # noqa: E402

# per start and pass: the unguided support guided_search ranks by, whether it registers, its IR, its own
# guided inliers and matches, the fine similarity summed over those inliers, and over its unguided inliers
RUN_KEYS = ("support", "registered", "ir", "inliers", "matches", "score_sum", "support_score")


def pick(support: np.ndarray, d: int) -> int:
    """support (k, P): unguided support of each start after each pass -> the start guided_search keeps with
    screening depth d (1..P): the most support after pass d, the first on ties."""
    return int(np.argmax(support[:, d - 1]))  # argmax takes the first maximum


def score(runs: list[dict], k: int, d: int) -> tuple[float, float, float]:
    """runs: per pair {"support": (S, P), "registered": (S, P), "ir": (S, P)} (S >= 1 starts; S = 0 when
    stage 1 found no pose) -> (RR %, IR %, oracle RR %) over the pairs with the first k starts and depth d."""
    rows = []  # (registered, IR, any start registers) per pair
    for run in runs:
        sup = np.asarray(run["support"])[:k]
        if sup.size == 0:
            rows.append((False, 0.0, False))
            continue
        reg, inl = np.asarray(run["registered"])[:k], np.asarray(run["ir"])[:k]
        j = pick(sup, d)
        rows.append((bool(reg[j, -1]), float(inl[j, -1]), bool(reg[:, -1].any())))
    rr, ir, oracle = (100 * float(np.mean(col)) for col in zip(*rows))
    return rr, ir, oracle


# what else a start could be ranked by after its last pass (run arrays (k,) -> score; the highest is kept)
RANKINGS = {
    "unguided support (guided_search's)": lambda r: r["support"],
    "own guided inliers": lambda r: r["inliers"],
    "own guided inlier ratio": lambda r: r["inliers"] / np.maximum(r["matches"], 1),
    "fine similarity summed over own inliers": lambda r: r["score_sum"],
    "mean fine similarity of own inliers": lambda r: r["score_sum"] / np.maximum(r["inliers"], 1),
    "fine similarity summed over unguided inliers": lambda r: r["support_score"],
}


def ranking_table(runs: list[dict], k: int) -> list[tuple[str, float, float]]:
    """(ranking, RR %, IR %) over the pairs when the start kept among the first k after every pass is the
    one each RANKINGS entry scores highest (the first on ties)."""
    rows = []
    for name, rank in RANKINGS.items():
        got = []
        for run in runs:
            if not run["support"]:
                got.append((False, 0.0))
                continue
            last = {key: np.asarray(run[key], float)[:k, -1] for key in RUN_KEYS}
            j = int(np.argmax(rank(last)))
            got.append((bool(last["registered"][j]), float(last["ir"][j])))
        registered, ir = zip(*got)
        rows.append((name, 100 * float(np.mean(registered)), 100 * float(np.mean(ir))))
    return rows


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    add_pair_arguments(p)
    p.add_argument("--starts", type=int, default=4, help="the most starting poses scored (1..8)")
    p.add_argument("--json", help="write the per-pair runs and the table here")
    args = p.parse_args(argv)

    import torch
    from tqdm import tqdm

    torch.set_num_threads(1)
    from grip.runtime import pipeline
    from model.data import PairDataset
    from model.inference import (
        features_numpy,
        inference_spec,
        load_checkpoint,
        match_and_solve,
        pair_result,
        replace_matching,
    )

    pipeline.check_hypotheses(args.starts, "--starts")
    net, cfg, card = load_checkpoint(args.checkpoint)
    spec = inference_spec(cfg)
    passes = spec.matching.guided
    if not passes:
        raise SystemExit(f"{args.checkpoint}: its matching has no guided passes to start")
    unguided_cfg = replace_matching(cfg, guided=())
    from grip.pnp import pose_inliers

    ds = PairDataset(args.bench, args.split, cfg, train=False)
    index = tuning_pairs(len(ds), args)
    runs = []
    for i in tqdm(list(index), desc="pairs", unit="pair"):
        s = ds[int(i)]
        feats = features_numpy(net, s)
        masks = {"img_patch_mask": s.img_patch_mask, "img_pixel_mask": s.depth_f.reshape(-1) > 0}
        first = match_and_solve(feats, s, unguided_cfg)
        threshold = pipeline.pose_threshold(spec.pose, s.image_hw[1])
        poses, _ = pipeline.stage1_hypotheses(first, s, spec, args.starts, None)
        run = {"pair": int(i), **{key: [] for key in RUN_KEYS}}
        for T in poses:
            current = dataclasses.replace(first, T_camera_from_cloud=T)
            for key in RUN_KEYS:
                run[key].append([])
            for radii in passes:  # one pass at a time: the same as all at once (tests/test_guided.py)
                current = pipeline.guided_passes(
                    current, feats, s, spec, passes=(radii,), unguided=first, **masks
                )
                result = pair_result(s, current)
                run["support"][-1].append(current.support[0])
                run["registered"][-1].append(result.registered())
                run["ir"][-1].append(result.inlier_ratio)
                run["inliers"][-1].append(current.num_inliers)  # on the run's own guided matches
                run["matches"][-1].append(current.num_correspondences)
                own = current.scores[current.inliers] if current.inliers is not None else current.scores[:0]
                run["score_sum"][-1].append(float(own.sum()))  # fine similarity of its own inliers
                T_now = current.T_camera_from_cloud
                on_unguided = pose_inliers(T_now, first.points, first.pixels, s.K, threshold)
                run["support_score"][-1].append(float(first.scores[on_unguided].sum()))
        runs.append(run)
    rows = [
        dict(zip(("starts", "screen", "RR", "IR", "oracle_RR"), (k, d, *score(runs, k, d))))
        for k in range(1, args.starts + 1)
        for d in range(1, len(passes) + 1)
    ]
    where = f"{args.split}{' ' + args.shard if args.shard else ''}"
    print(f"{args.checkpoint} (step {card.get('step')}), {where}, {len(index)} pairs, {len(passes)} passes; "
          f"screen d = {len(passes)} is every start every pass (guided_screen 0)")  # fmt: skip
    print(
        "| starts k | "
        + " | ".join(f"d = {d}: IR / RR %" for d in range(1, len(passes) + 1))
        + " | oracle RR % |"
    )
    print("|---:|" + "---:|" * (len(passes) + 1))
    for k in range(1, args.starts + 1):
        mine = [r for r in rows if r["starts"] == k]
        cells = " | ".join(f"{r['IR']:.2f} / {r['RR']:.0f}" for r in mine)
        print(f"| {k} | {cells} | {mine[0]['oracle_RR']:.0f} |")
    print(f"\n| the start kept of {args.starts}, every pass, ranked by | RR % | IR % |\n|---|---:|---:|")
    for name, rr, ir in ranking_table(runs, args.starts):
        print(f"| {name} | {rr:.1f} | {ir:.2f} |")
    if args.json:
        out = {"checkpoint": str(args.checkpoint), "split": args.split, "shard": args.shard, "rows": rows,
               "runs": runs}  # fmt: skip
        Path(args.json).write_text(json.dumps(out, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
