"""``grip eval --checkpoint CKPT ...``: the torch half of grip/cli/evaluate.py (options and the JSON there),
imported only when a checkpoint is given; and ``python -m model.commands_eval OUT.json IN.json...`` to merge
the JSONs of shards.

A stage-1 checkpoint, or a stage-2 one (card ``"stage": 2``) whose default ``--stage 2`` reports the refined
results (T0 from its frozen stage 1) and ``--stage 1`` the frozen stage 1's own.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
import time
from pathlib import Path

from grip.allocator import tune_malloc
from grip.errors import GripInputError
from grip.runtime.evaluation import (
    SOLVERS,
    add_t0,
    hypotheses_used,
    initial_pose_config,
    parse_noise,
    parse_prior_window,
    parse_scenes,
    primary_t0_inliers,
    prior_window_config,
    report,
    select_pairs,
    t0_entries_from_pairs,
    t0_pair,
)
from grip.runtime.matching import check_guided_screen, format_guided, parse_guided
from grip.runtime.pipeline import check_hypotheses

__all__ = ["merge", "parse_noise", "run_checkpoint"]


def run_checkpoint(args: argparse.Namespace) -> int:
    tune_malloc()  # keep freed memory in the process (grip.allocator; docs/stage1.md measures it)
    import torch
    from tqdm import tqdm

    from grip import metrics
    from grip.data.benchmark import up_pairs
    from model.data import PairDataset
    from model.inference import checkpoint_stage, pair_result, register_sample
    from model.inference_stage2 import load_any_checkpoint, perturbed_sample_pose, register_sample_stage2

    if args.threads:
        torch.set_num_threads(args.threads)
    noise = parse_noise(args.initial_pose_noise)
    check_hypotheses(args.hypotheses, "--hypotheses")
    net, cfg, card = load_any_checkpoint(args.checkpoint)
    if args.no_t0_hypothesis:
        cfg = cfg.replace(pnp=dataclasses.replace(cfg.pnp, t0_hypothesis=False))
    if args.no_keep_t0:
        cfg = cfg.replace(pnp=dataclasses.replace(cfg.pnp, keep_t0=False))
    window = parse_prior_window(args.prior_window)
    if window is not None:
        cfg = cfg.replace(matching=dataclasses.replace(cfg.matching, **window))
    if args.guided is not None:
        cfg = cfg.replace(
            matching=dataclasses.replace(cfg.matching, guided=parse_guided(args.guided, "--guided"))
        )
    if args.guided_starts is not None:
        check_hypotheses(args.guided_starts, "--guided-starts")  # the same range, 1..8
        cfg = cfg.replace(matching=dataclasses.replace(cfg.matching, guided_starts=args.guided_starts))
    if args.guided_screen is not None:
        screen = check_guided_screen(args.guided_screen, "--guided-screen")
        cfg = cfg.replace(matching=dataclasses.replace(cfg.matching, guided_screen=screen))
    ckpt_stage = checkpoint_stage(card)
    stage = ckpt_stage if args.stage is None else args.stage
    if stage > ckpt_stage:
        raise GripInputError(args.checkpoint, f"--stage {stage} asked of a stage-{ckpt_stage} checkpoint",
                             field="stage")  # fmt: skip
    if noise is not None and stage != 2:
        raise GripInputError("--initial-pose-noise", "perturbs stage 2's initial pose: it needs a stage-2 "
                             "checkpoint and --stage 2")  # fmt: skip
    stage1 = net.stage1 if ckpt_stage == 2 else net  # the frozen stage 1 inside a stage-2 model
    dataset = PairDataset(args.bench, args.split, cfg, train=False)
    dataset.pairs = up_pairs(dataset.pairs, args.cloud_up)
    scenes = parse_scenes(args.scenes)
    indices = select_pairs([p.scene for p in dataset.pairs], scenes, args.limit, args.shard)
    method = SOLVERS[args.solver]
    depth_mask = not args.no_depth_mask
    results, init_rmse, t0_entries = [], [], []
    t0 = time.time()
    import numpy as np

    for i in tqdm(indices, desc=f"eval {args.split}", file=sys.stderr, disable=None, mininterval=5.0):
        sample = dataset[i]
        if stage == 1:
            reg = register_sample(stage1, sample, cfg, method=method, use_depth_mask=depth_mask)
            results.append(pair_result(sample, reg))
            continue
        T_init = None
        if noise is not None:
            rng = np.random.default_rng([args.noise_seed, i])
            T_init = perturbed_sample_pose(sample, rng, *noise, exact=True)
            init_rmse.append(
                metrics.registration_rmse(sample.eval_points, sample.T_camera_from_cloud, T_init)
            )
        reg = register_sample_stage2(net, sample, cfg, initial_pose=T_init, method=method,
                                     use_depth_mask=depth_mask, hypotheses=args.hypotheses)  # fmt: skip
        results.append(pair_result(sample, reg.final))
        T0 = T_init if T_init is not None else reg.stage1.T_camera_from_cloud
        kept = reg.refined and reg.final.kept_initial_pose
        t0_entries.append(t0_pair(sample.scene, sample.T_camera_from_cloud, T0, sample.eval_points,
                                  primary_t0_inliers(reg), kept, hypotheses_used(reg)))  # fmt: skip
    summary = metrics.aggregate(results, config={
        "checkpoint": str(args.checkpoint), "model": cfg.name, "stage": stage, "checkpoint_stage": ckpt_stage,
        "initial_pose": initial_pose_config(noise, args.noise_seed, init_rmse) if stage == 2 else None,
        "split": args.split, "bench": str(args.bench), "solver": args.solver,
        "depth_mask": depth_mask, "t0_hypothesis": stage == 2 and cfg.pnp.t0_hypothesis,
        "keep_t0": stage == 2 and cfg.pnp.keep_t0, "hypotheses": args.hypotheses if stage == 2 else None,
        "pairs_evaluated": len(indices), "seconds": round(time.time() - t0, 2),
        "prior_window": prior_window_config(cfg.matching) if stage == 2 else None,
        "guided": format_guided(cfg.matching.guided), "guided_starts": cfg.matching.guided_starts,
        "guided_screen": cfg.matching.guided_screen, "cloud_up": args.cloud_up,
        "step": card.get("step"), "shard": args.shard, "scenes": scenes, "limit": args.limit,
    })  # fmt: skip
    if stage == 2:
        add_t0(summary, t0_entries)
    report(summary, args.json)
    return 0


def merge(out: Path, inputs: list[Path]) -> dict:
    """Merge eval JSONs of shards (their per-pair entries) into one aggregate, written to ``out``."""
    from grip import metrics

    pairs, config = [], {}
    for path in inputs:
        data = json.loads(Path(path).read_text())
        pairs.extend(data["pairs"])
        config = dict(data.get("config", {}))
    config.update(shard=None, merged_from=[str(p) for p in inputs], pairs_evaluated=len(pairs))
    summary = metrics.aggregate(pairs, config=config)
    entries = t0_entries_from_pairs(pairs)
    if entries is not None:
        add_t0(summary, entries)
    Path(out).write_text(json.dumps(summary, indent=1))
    report(summary, None)
    return summary


if __name__ == "__main__":  # pragma: no cover
    if len(sys.argv) < 3:
        print("usage: python -m model.commands_eval OUT.json IN.json [IN.json ...]", file=sys.stderr)
        raise SystemExit(2)
    merge(Path(sys.argv[1]), [Path(p) for p in sys.argv[2:]])
