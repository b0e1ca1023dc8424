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
(guided_passes run in parts is guided_passes, tests/test_guided.py). ``--json`` writes every row.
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
    ds = PairDataset(args.bench, args.split, cfg, train=False)
    index = tuning_pairs(len(ds), args)
    runs = []
    for i in tqdm(list(index), desc="pairs", unit="pair"):
        s = ds[int(i)]
        feats = features_numpy(net, s)
        masks = {"img_patch_mask": s.img_patch_mask, "img_pixel_mask": s.depth_f.reshape(-1) > 0}
        first = match_and_solve(feats, s, unguided_cfg)
        poses, _ = pipeline.stage1_hypotheses(first, s, spec, args.starts, None)
        run = {"pair": int(i), "support": [], "registered": [], "ir": []}
        for T in poses:
            current = dataclasses.replace(first, T_camera_from_cloud=T)
            for key in ("support", "registered", "ir"):
                run[key].append([])
            for radii in passes:  # one pass at a time: the same as all at once (tests/test_guided.py)
                current = pipeline.guided_passes(
                    current, feats, s, spec, passes=(radii,), unguided=first, **masks
                )
                result = pair_result(s, current)
                run["support"][-1].append(current.support[0])
                run["registered"][-1].append(result.registered())
                run["ir"][-1].append(result.inlier_ratio)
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
    if args.json:
        out = {"checkpoint": str(args.checkpoint), "split": args.split, "shard": args.shard, "rows": rows,
               "runs": runs}  # fmt: skip
        Path(args.json).write_text(json.dumps(out, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
