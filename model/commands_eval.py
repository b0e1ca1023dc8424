"""``grip eval (--checkpoint CKPT | --bundle DIR) --bench BENCH [--split test] [--stage {1,2}]
[--solver {ransac,weighted,opencv}] [--json OUT]``: per-scene IR / FMR / RR / RRE / RTE (PROTOCOL §3).

``--checkpoint`` runs the torch model (stage-1 checkpoints here); ``--bundle`` is delegated to the
ONNX engine (``grip.evaluate``) when that module exists.
"""

from __future__ import annotations

import argparse
import importlib
import json
import sys
import time
from pathlib import Path

from grip.errors import GripInputError

SOLVERS = {"ransac": "score_ransac", "weighted": "weighted", "opencv": "opencv"}


def add_arguments(parser: argparse.ArgumentParser) -> None:
    src = parser.add_mutually_exclusive_group(required=True)
    src.add_argument(
        "--checkpoint", help="checkpoint .safetensors / .json card / run folder (best, else last)"
    )
    src.add_argument("--bundle", help="ONNX bundle folder")
    parser.add_argument("--bench", type=Path, required=True)
    parser.add_argument("--split", default="test")
    parser.add_argument("--stage", type=int, choices=(1, 2), default=None)
    parser.add_argument("--solver", choices=sorted(SOLVERS), default="ransac")
    parser.add_argument("--json", type=Path, default=None, help="write the eval JSON here")
    parser.add_argument("--limit", type=int, default=None, help="evaluate only the first N pairs")
    parser.add_argument("--shard", default=None, metavar="I/N",
                        help="evaluate pairs i with i %% N == I (merge the JSONs with "
                             "`python -m model.commands_eval OUT.json IN.json...`)")  # fmt: skip
    parser.add_argument("--no-depth-mask", action="store_true",
                        help="do not mask image patches without sensor depth at matching (default: masked, "
                             "as the peers evaluate)")  # fmt: skip
    parser.add_argument("--threads", type=int, default=None)


def run(args: argparse.Namespace) -> int:
    if args.bundle is not None:
        try:
            engine_eval = importlib.import_module("grip.evaluate")
        except ModuleNotFoundError as exc:
            raise GripInputError("--bundle", "bundle evaluation is not available in this build") from exc
        return int(engine_eval.run(args) or 0)
    import torch

    from grip import metrics
    from model.data import PairDataset
    from model.inference import load_checkpoint, register_sample

    if args.threads:
        torch.set_num_threads(args.threads)
    model, cfg, card = load_checkpoint(args.checkpoint)
    stage = int(card.get("stage", 1))
    if args.stage is not None and args.stage != stage and not (args.stage == 1 and stage == 2):
        raise GripInputError(args.checkpoint, f"--stage {args.stage} asked of a stage-{stage} checkpoint")
    if stage != 1:
        raise GripInputError(args.checkpoint, "stage-2 checkpoints are evaluated by the stage-2 module")
    dataset = PairDataset(args.bench, args.split, cfg, train=False)
    n = len(dataset) if args.limit is None else min(args.limit, len(dataset))
    indices = list(range(n))
    if args.shard:
        try:
            shard, count = (int(x) for x in args.shard.split("/"))
        except ValueError:
            raise GripInputError("--shard", f"expected I/N, got {args.shard!r}") from None
        indices = indices[shard::count]
    method = SOLVERS[args.solver]
    results = []
    t0 = time.time()
    from tqdm import tqdm

    for i in tqdm(indices, desc=f"eval {args.split}", file=sys.stderr, disable=None, mininterval=5.0):
        sample = dataset[i]
        reg = register_sample(model, sample, cfg, method=method, use_depth_mask=not args.no_depth_mask)
        results.append(metrics.evaluate_pair(
            sample.scene, sample.image_path, sample.cloud_path, reg.pixels, reg.points, sample.depth,
            sample.K,
            sample.T_camera_from_cloud, reg.T_camera_from_cloud, sample.eval_points,
        ))  # fmt: skip
    summary = metrics.aggregate(results, config={
        "checkpoint": str(args.checkpoint), "model": cfg.name, "stage": 1, "split": args.split,
        "bench": str(args.bench), "solver": args.solver, "depth_mask": not args.no_depth_mask,
        "pairs_evaluated": len(indices), "seconds": round(time.time() - t0, 2), "step": card.get("step"),
        "shard": args.shard,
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
