"""Can the model fit a few fixed pairs? A sanity check that the whole path (targets, losses, matching, PnP)
can learn, separate from how fast it generalises.

Stage 1: Adam on ``--pairs`` train pairs (augmented as in training; the config's encoder lr scale and
pretrained encoder apply), then PIR (the peers' definition, and ours: overlap > 0) / IR on the same pairs
without augmentation, and the fine level alone (tools.match_check.fine_stats: fine IR on the ground-truth
patch pairs beside its chance level). Stage 2: stage 1 frozen from ``--stage1``, T0 = the ground truth,
``--pairs`` val pairs; IR / RR of stage 2 on the same pairs. With ``--t0-noise DEG,CM`` stage 2 trains from
the ground truth x a random motion of up to DEG degrees / CM cm (drawn per step) and is evaluated from the
ground truth moved by exactly DEG / CM (seeded per pair), with the RR of those T0 beside it.

    python benchmarks/fit_check.py --stage 1 --config configs/cpu-small.yaml --bench data/synth-s2 --steps 120
    python benchmarks/fit_check.py --stage 2 --config configs/cpu-small.yaml --bench data/synth-s2 \
        --stage1 runs/s1c-step400/last.safetensors --steps 180 --lr 1e-3 [--t0-noise 5,10]
"""

from __future__ import annotations

import argparse
import dataclasses
from pathlib import Path

import numpy as np
import torch


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--stage", type=int, choices=(1, 2), required=True)
    p.add_argument("--config", required=True)
    p.add_argument("--bench", required=True)
    p.add_argument("--stage1", help="stage 2: the frozen stage-1 checkpoint")
    p.add_argument("--pairs", type=int, default=4)
    p.add_argument("--steps", type=int, default=120)
    p.add_argument("--lr", type=float, default=5e-4)
    p.add_argument("--every", type=int, default=60)
    p.add_argument("--seed", type=int, default=0, help="torch seed (initialisation)")
    p.add_argument("--threads", type=int, default=1)
    p.add_argument("--t0-noise", default=None, metavar="DEG,CM", help="stage 2: T0 = the ground truth moved")
    p.add_argument("--save", help="write the fitted network here (.safetensors + card) for diagnostics")
    args = p.parse_args(argv)
    torch.set_num_threads(args.threads)
    torch.manual_seed(args.seed)

    from model.config import load_config
    from model.data import PairDataset, coarse_overlaps_of, compute_targets
    from model.inference import features_numpy, load_checkpoint, match_and_solve, pair_result, torch_inputs
    from model.train import (
        Stage1Training,
        calibrate,
        new_stage1,
        patch_inlier_ratio,
        stage1_param_groups,
        target_tensors,
    )
    from tools.match_check import fine_stats

    cfg = load_config(args.config)
    if args.stage == 1:
        train_set = PairDataset(args.bench, "train", cfg, train=True)
        cfg = calibrate(cfg, train_set)
        train_set.cfg = cfg
        net = new_stage1(cfg)  # with image.pretrained: the ImageNet encoder
        tc = cfg.train
        params = stage1_param_groups(net, tc.context_lr_scale, tc.encoder_lr_scale)
        for g in params:
            g["lr"] = args.lr * g.get("lr_scale", 1.0)
        wrapper, split = Stage1Training(net), "train"
    else:
        from model.inference_stage2 import perturbed_sample_pose
        from model.stage2 import GripNet, coarse_intrinsics
        from model.train_stage2 import Stage2Training, stage2_config

        s1, s1cfg, _ = load_checkpoint(args.stage1)
        cfg = stage2_config(cfg, s1cfg)
        net = GripNet(cfg, s1)
        wrapper, params, split = Stage2Training(net), net.stage2.parameters(), "val"
    opt = torch.optim.Adam(params, lr=args.lr)
    noise = None if args.t0_noise is None else tuple(float(x) for x in args.t0_noise.split(","))
    if noise is not None and args.stage == 1:
        p.error("--t0-noise is for --stage 2")
    eval_set = PairDataset(args.bench, split, cfg, train=False)
    idx = [int(i) for i in np.linspace(0, len(eval_set) - 1, args.pairs).astype(int)]
    evals = []
    for i in idx:
        s = eval_set[i]
        s.targets = compute_targets(s, cfg, np.random.default_rng(0))
        evals.append(s)
    ov_min = {id(s): coarse_overlaps_of(s, cfg, reduce="min") for s in evals} if args.stage == 1 else {}

    def report(step: int) -> None:
        net.eval()
        if args.stage == 1:
            pir, pir_any, res, fine, no_prior = [], [], [], [], []
            for s in evals:
                feats = features_numpy(net, s)
                reg, ov = match_and_solve(feats, s, cfg), s.targets["overlaps"]
                if cfg.pnp.coarse_prior:  # the same matches solved without the coarse prior (ablation)
                    plain = match_and_solve(
                        feats, s, cfg.replace(pnp=dataclasses.replace(cfg.pnp, coarse_prior=False))
                    )
                    no_prior.append(pair_result(s, plain).registered())
                pir.append(patch_inlier_ratio(s, cfg, reg, ov_min[id(s)], peers=True))
                pir_any.append(patch_inlier_ratio(s, cfg, reg, ov))
                res.append(pair_result(s, reg))
                fine.append(fine_stats(feats[2], feats[3], s, cfg, ov))
            extra = (f"PIR {100 * np.mean(pir):.1f} % (>0: {100 * np.mean(pir_any):.1f} %), "
                     + (f"registered without the coarse prior {sum(no_prior)} of {len(no_prior)}, "
                        if no_prior else "")
                     + "fine IR on the ground-truth patch pairs "
                     f"{100 * np.nanmean([f['fine_ir'] for f in fine]):.1f} % "
                     f"(chance {100 * np.nanmean([f['chance'] for f in fine]):.1f} %)")  # fmt: skip
        else:
            from grip import metrics
            from model.inference_stage2 import evaluate_sample_stage2

            res, t0_reg = [], 0
            for k, s in enumerate(evals):
                T0 = s.T_camera_from_cloud
                if noise is not None:
                    T0 = perturbed_sample_pose(
                        s, np.random.default_rng([7, k]), noise[0], noise[1] / 100, exact=True
                    )
                    t0_reg += (
                        metrics.registration_rmse(s.eval_points, s.T_camera_from_cloud, T0)
                        < metrics.RR_THRESHOLD
                    )
                res.append(evaluate_sample_stage2(net, s, cfg, initial_pose=T0)[0])
            extra = "T0 = ground truth"
            if noise is not None:
                extra = f"T0 = ground truth moved by {args.t0_noise} (registered: {t0_reg} of {len(evals)}),"
        ir = 100 * np.mean([r.inlier_ratio for r in res])
        reg_n = sum(bool(r.registered()) for r in res)
        detail = ", ".join(f"{r.num_correspondences} / {r.rmse:.2f} m" for r in res)
        print(f"step {step}: {extra} IR {ir:.2f} % registered {reg_n} of {len(res)} "
              f"(correspondences / RMSE per pair: {detail})", flush=True)  # fmt: skip
        net.train()

    report(0)
    for step in range(1, args.steps + 1):
        if args.stage == 1:
            train_set.set_epoch(step)
            s = train_set[idx[step % len(idx)]]
            out = wrapper(torch_inputs(s), target_tensors(s))
        else:
            s = evals[step % len(evals)]
            K_c = coarse_intrinsics(s.K_input, cfg.image.coarse_stride)
            T0 = s.T_camera_from_cloud
            if noise is not None:
                T0 = perturbed_sample_pose(
                    s, np.random.default_rng([args.seed, step]), noise[0], noise[1] / 100
                )
            T0 = torch.tensor(T0, dtype=torch.float32)
            out = wrapper(torch_inputs(s), K_c, T0, target_tensors(s))
        opt.zero_grad()
        out["loss"].backward()
        torch.nn.utils.clip_grad_norm_([q for g in opt.param_groups for q in g["params"]], 10.0)
        opt.step()
        if step % args.every == 0 or step == args.steps:
            report(step)
    if args.save:
        from model.train import save_checkpoint

        save_checkpoint(Path(args.save), net, cfg, {"stage": args.stage, "step": args.steps}, None)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
