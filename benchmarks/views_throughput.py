"""Pairs per hour with K images of one fragment per step (``train.images_per_step``) against one image per
step, measured interleaved in one process so both see the same machine load.

For each of ``--fragments`` train fragments with >= K images (spread over the split): K single-image
training steps (each prepares its own sample: subset, augmentation, pyramid, targets) and one K-image step
(the fragment prepared once, ``model.data.prepare_views``), each with Adam on the same network; preparation
and optimisation are timed apart. Prints the median seconds per pair of both and the ratio of pairs per hour.

    python benchmarks/views_throughput.py --config configs/cpu-e16-fix.yaml --bench data/synth-c1 --k 4
"""

from __future__ import annotations

import argparse
import json
import time

import numpy as np


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--config", required=True)
    p.add_argument("--bench", required=True)
    p.add_argument("--k", type=int, default=4, help="images per fragment in the multi-image step")
    p.add_argument("--fragments", type=int, default=8)
    p.add_argument("--threads", type=int, default=1)
    p.add_argument("--json", help="write the numbers here")
    args = p.parse_args(argv)

    import torch

    torch.set_num_threads(args.threads)
    from grip.errors import GripInputError
    from model.config import load_config
    from model.data import PairDataset, prepare_views
    from model.train import Stage1Training, calibrate, new_stage1, views_inputs

    cfg = load_config(args.config)
    data = PairDataset(args.bench, "train", cfg, train=True)
    cfg = calibrate(cfg, data)
    groups = [g for g in data.by_cloud.values() if len(g) >= args.k]
    if not groups:
        raise GripInputError(args.bench, f"no train fragment has {args.k} images", field="k")
    torch.manual_seed(0)
    net = new_stage1(cfg)
    wrapper = Stage1Training(net)
    opt = torch.optim.Adam(net.parameters(), lr=1e-5)

    def step(samples: list) -> float:
        t0 = time.perf_counter()
        out = wrapper(*views_inputs(samples))
        opt.zero_grad()
        out["loss"].backward()
        opt.step()
        return time.perf_counter() - t0

    rows = []
    picks = np.unique(np.linspace(0, len(groups) - 1, args.fragments).round().astype(int))
    for n, g in enumerate(picks):
        views, cloud = [data.view(i) for i in groups[g][: args.k]], data.pairs[groups[g][0]].read_cloud()
        rng = np.random.default_rng(n)
        single_prep = single_step = 0.0
        for v in views:
            t0 = time.perf_counter()
            s = prepare_views([v], cloud, cfg, train=True, rng=rng)
            single_prep += time.perf_counter() - t0
            single_step += step(s)
        t0 = time.perf_counter()
        ss = prepare_views(views, cloud, cfg, train=True, rng=rng)
        multi_prep = time.perf_counter() - t0
        multi_step = step(ss)
        rows.append([single_prep, single_step, multi_prep, multi_step])
        print(
            f"fragment {n}: {args.k} single steps prep {single_prep:.2f} s + step {single_step:.2f} s; one "
            f"{args.k}-image step prep {multi_prep:.2f} s + step {multi_step:.2f} s",
            flush=True,
        )
    r = np.array(rows[1:] if len(rows) > 1 else rows) / args.k  # the first fragment warms up
    single, multi = float(np.median(r[:, 0] + r[:, 1])), float(np.median(r[:, 2] + r[:, 3]))
    out = {"config": cfg.name, "k": args.k, "fragments": len(r), "threads": args.threads,
           "single_s_per_pair": round(single, 3), "multi_s_per_pair": round(multi, 3),
           "single_prep_s_per_pair": round(float(np.median(r[:, 0])), 3),
           "multi_prep_s_per_pair": round(float(np.median(r[:, 2])), 3),
           "pairs_per_hour_ratio": round(single / multi, 3)}  # fmt: skip
    print(
        f"seconds per pair: one image per step {single:.3f}, {args.k} images per step {multi:.3f} "
        f"-> {single / multi:.2f}x the pairs per hour (data preparation included, one process)"
    )
    if args.json:
        with open(args.json, "w") as fh:
            json.dump(out, fh, indent=1)
    return 0


if __name__ == "__main__":  # pragma: no cover
    raise SystemExit(main())
