"""``grip eval (--checkpoint CKPT | --bundle DIR) --bench BENCH [--split test] [--stage {1,2}]
[--solver {ransac,weighted,opencv}] [--initial-pose-noise DEG,CM] [--json OUT]``: per-scene IR / FMR / RR /
RRE / RTE (PROTOCOL §3) and the eval JSON of DESIGN §5.

``--checkpoint`` runs the torch model: a stage-1 checkpoint, or a stage-2 one (card ``"stage": 2``) whose
default ``--stage 2`` reports the refined results (T0 from its frozen stage 1) and ``--stage 1`` the frozen
stage 1's own. ``--initial-pose-noise DEG,CM`` starts stage 2 from the ground truth moved by a rotation of
exactly DEG degrees (random axis through the cloud centre) and a translation of exactly CM cm (random
direction), seeded per pair by (``--noise-seed``, pair index), instead of stage 1's T0 (the robustness
curve; the training T0 of ``stage2.t0_source: perturbed`` at fixed magnitudes: T0's rotation error is DEG
and the cloud centre moves by CM in the camera frame).
``--bundle`` is delegated to the ONNX engine (``grip.evaluate``) when that module exists.
"""

from __future__ import annotations

import argparse
import dataclasses
import importlib
import json
import sys
import time
from pathlib import Path

from grip.errors import GripInputError

SOLVERS = {"ransac": "score_ransac", "weighted": "weighted", "opencv": "opencv"}


def add_arguments(parser: argparse.ArgumentParser) -> None:
    src = parser.add_mutually_exclusive_group(required=True)
    src.add_argument("--checkpoint", help="stage-1 or stage-2 checkpoint: .safetensors / .json card / run "
                     "folder (best, else last)")  # fmt: skip
    src.add_argument("--bundle", help="ONNX bundle folder")
    parser.add_argument("--bench", type=Path, required=True)
    parser.add_argument("--split", default="test")
    parser.add_argument("--stage", type=int, choices=(1, 2), default=None,
                        help="which stage's results (default: the checkpoint's; 1 on a stage-2 checkpoint: "
                             "its frozen stage 1)")  # fmt: skip
    parser.add_argument("--solver", choices=sorted(SOLVERS), default="ransac")
    parser.add_argument("--initial-pose-noise", default=None, metavar="DEG,CM",
                        help="stage 2 only: start from the ground truth rotated by DEG degrees and moved by "
                             "CM cm instead of stage 1's T0")  # fmt: skip
    parser.add_argument("--noise-seed", type=int, default=0,
                        help="seed of --initial-pose-noise (pair i draws from (seed, i))")  # fmt: skip
    parser.add_argument("--json", type=Path, default=None, help="write the eval JSON here")
    parser.add_argument("--limit", type=int, default=None, help="evaluate only the first N pairs")
    parser.add_argument("--shard", default=None, metavar="I/N",
                        help="evaluate pairs i with i %% N == I (merge the JSONs with "
                             "`python -m model.commands_eval OUT.json IN.json...`)")  # fmt: skip
    parser.add_argument("--no-depth-mask", action="store_true",
                        help="do not mask image patches without sensor depth at matching (default: masked, "
                             "as the peers evaluate)")  # fmt: skip
    parser.add_argument("--no-t0-hypothesis", action="store_true",
                        help="stage 2: do not score T0 as a RANSAC hypothesis (the paper's PnP)")  # fmt: skip
    parser.add_argument("--threads", type=int, default=None)


def parse_noise(text: str | None) -> tuple[float, float] | None:
    """``"DEG,CM"`` -> (degrees, metres), both finite and >= 0; None -> None."""
    if text is None:
        return None
    try:
        deg, cm = (float(x) for x in text.split(","))
    except ValueError:
        raise GripInputError("--initial-pose-noise", f"expected DEG,CM (e.g. 10,20), got {text!r}",
                             field="values") from None  # fmt: skip
    if not (0.0 <= deg < float("inf") and 0.0 <= cm < float("inf")):
        raise GripInputError("--initial-pose-noise", f"DEG and CM must be finite and >= 0, got {text!r}",
                             field="values")  # fmt: skip
    return deg, cm / 100.0


def _indices(n: int, shard: str | None) -> list[int]:
    indices = list(range(n))
    if shard:
        try:
            i, count = (int(x) for x in shard.split("/"))
        except ValueError:
            raise GripInputError("--shard", f"expected I/N, got {shard!r}") from None
        indices = indices[i::count]
    return indices


def run(args: argparse.Namespace) -> int:
    if args.bundle is not None:
        try:
            engine_eval = importlib.import_module("grip.evaluate")
        except ModuleNotFoundError as exc:
            raise GripInputError("--bundle", "bundle evaluation is not available in this build") from exc
        return int(engine_eval.run(args) or 0)
    import numpy as np
    import torch

    from grip import metrics
    from model.data import PairDataset
    from model.inference import checkpoint_stage, pair_result, register_sample
    from model.inference_stage2 import evaluate_sample_stage2, load_any_checkpoint, perturbed_sample_pose

    if args.threads:
        torch.set_num_threads(args.threads)
    noise = parse_noise(args.initial_pose_noise)
    net, cfg, card = load_any_checkpoint(args.checkpoint)
    if args.no_t0_hypothesis:
        cfg = cfg.replace(pnp=dataclasses.replace(cfg.pnp, t0_hypothesis=False))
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
    n = len(dataset) if args.limit is None else min(args.limit, len(dataset))
    indices = _indices(n, args.shard)
    method = SOLVERS[args.solver]
    depth_mask = not args.no_depth_mask
    results, init_rmse = [], []
    t0 = time.time()
    from tqdm import tqdm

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
        result, _ = evaluate_sample_stage2(
            net, sample, cfg, method=method, initial_pose=T_init, use_depth_mask=depth_mask
        )
        results.append(result)
    initial_pose = None
    if stage == 2:
        initial_pose = "stage1" if noise is None else {
            "source": "ground_truth_noise", "rotation_deg": noise[0], "translation_cm": 100.0 * noise[1],
            "seed": args.noise_seed,
            # share of pairs whose initial pose is already registered (RMSE < RR threshold), over pairs
            "registered_percent": 100.0 * float(np.mean(np.asarray(init_rmse) < metrics.RR_THRESHOLD)),
            "median_rmse_m": float(np.median(init_rmse)),
        }  # fmt: skip
    summary = metrics.aggregate(results, config={
        "checkpoint": str(args.checkpoint), "model": cfg.name, "stage": stage, "checkpoint_stage": ckpt_stage,
        "initial_pose": initial_pose, "split": args.split, "bench": str(args.bench), "solver": args.solver,
        "depth_mask": depth_mask, "t0_hypothesis": stage == 2 and cfg.pnp.t0_hypothesis,
        "pairs_evaluated": len(indices), "seconds": round(time.time() - t0, 2),
        "step": card.get("step"), "shard": args.shard,
    })  # fmt: skip
    print(metrics.format_table(summary))
    if args.json is not None:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(summary, indent=1))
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
    Path(out).write_text(json.dumps(summary, indent=1))
    print(metrics.format_table(summary))
    return summary


if __name__ == "__main__":  # pragma: no cover
    if len(sys.argv) < 3:
        print("usage: python -m model.commands_eval OUT.json IN.json [IN.json ...]", file=sys.stderr)
        raise SystemExit(2)
    merge(Path(sys.argv[1]), [Path(p) for p in sys.argv[2:]])
