"""``grip train --config CFG --bench BENCH --stage {1,2} --out RUN [--resume] [--init RUN1] [--init-partial] [--init-skip P,...]``."""  # noqa: E501

from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import TYPE_CHECKING

from grip.allocator import tune_malloc
from grip.errors import GripInputError

if TYPE_CHECKING:
    from model.config import ModelConfig


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--config", type=Path, help="YAML config (configs/*.yaml); with --resume the run's own"
    )
    parser.add_argument("--bench", type=Path, required=True, help="benchmark folder (metadata/*.jsonl)")
    parser.add_argument("--stage", type=int, choices=(1, 2), default=1)
    parser.add_argument("--out", type=Path, required=True, help="run folder (checkpoints, logs)")
    parser.add_argument("--resume", action="store_true", help="continue from RUN/last.safetensors")
    parser.add_argument(
        "--init", help="initialise from a checkpoint or run folder (stage 2: the stage-1 run)"
    )
    parser.add_argument(
        "--init-partial", action="store_true",
        help="with --init: skip the checkpoint's tensors the config lacks or shapes differently (logged)",
    )  # fmt: skip
    parser.add_argument(
        "--init-skip", default="", metavar="PREFIX[,PREFIX...]",
        help="with --init: leave the tensors whose names start with these at their initialisation",
    )  # fmt: skip
    parser.add_argument("--max-steps", type=int, default=None, help="stop after this many steps (smoke runs)")
    parser.add_argument("--max-hours", type=float, default=None, help="override train.max_hours")
    parser.add_argument("--epochs", type=int, default=None, help="override train.epochs (with --resume: "
                        "extend the run)")  # fmt: skip
    parser.add_argument("--seed", type=int, default=None, help="override train.seed (the initialisation, the "
                        "pair order, augmentation and fine anchors): a new run from --init takes a new one, "
                        "or it replays the samples of the run it starts from")  # fmt: skip
    parser.add_argument("--device", default="cpu", help="stage 1: cpu, cuda or cuda:N (default cpu)")
    parser.add_argument("--bf16", action="store_true", help="stage 1: the network's forward under bfloat16 "
                        "autocast (the losses in float32)")  # fmt: skip
    parser.add_argument("--workers", type=int, default=None, help="override train.num_workers (data-loader "
                        "processes preparing samples)")  # fmt: skip
    parser.add_argument("--threads", type=int, default=None, help="torch intra-op threads")
    parser.add_argument("--quiet", action="store_true", help="no progress bars")


def train_overrides(cfg: ModelConfig, args: argparse.Namespace) -> ModelConfig:
    """cfg with ``--max-hours`` / ``--epochs`` / ``--seed`` / ``--workers`` applied to its train section (both
    stages)."""
    import dataclasses

    given = (("max_hours", args.max_hours), ("epochs", args.epochs), ("seed", args.seed),
             ("num_workers", args.workers))  # fmt: skip
    changes = {k: v for k, v in given if v is not None}
    if "epochs" in changes and changes["epochs"] < 1:
        raise GripInputError("--epochs", f"must be >= 1, got {changes['epochs']}")
    return cfg.replace(train=dataclasses.replace(cfg.train, **changes)) if changes else cfg


def resolve_config(args: argparse.Namespace) -> ModelConfig:
    """The run's config, for both stages: ``--config``, else (``--resume``) the resolved config the run
    folder's last checkpoint card holds; then ``--max-hours`` / ``--epochs``."""
    from model.config import config_from_dict, load_config

    if args.config is not None:
        cfg = load_config(args.config)
    elif args.resume:
        card = Path(args.out) / "last.json"
        if not card.is_file():
            raise GripInputError(
                str(card), "--resume: no last checkpoint in the run folder", code="not_found"
            )
        cfg = config_from_dict(json.loads(card.read_text())["config"], str(card))
    else:
        raise GripInputError("--config", "a config is required (unless --resume)")
    return train_overrides(cfg, args)


def run(args: argparse.Namespace) -> int:
    # a missing package of the train extra (torch, ...) raises ModuleNotFoundError here, which grip.cli
    # reports by name; a missing module of the project itself is a bug and surfaces as it is
    tune_malloc()  # keep freed memory in the process (grip.allocator; docs/stage1.md measures it)
    import torch

    if args.threads:
        torch.set_num_threads(args.threads)
    if args.init_partial and (args.stage == 2 or not args.init):
        raise GripInputError("--init-partial", "applies to --init of a stage-1 run")
    init_skip = tuple(p for p in args.init_skip.split(",") if p)
    if init_skip and (args.stage == 2 or not args.init):
        raise GripInputError("--init-skip", "applies to --init of a stage-1 run")
    if (args.device != "cpu" or args.bf16) and args.stage == 2:
        raise GripInputError("--device", "--device / --bf16 apply to stage 1 (stage 2 trains on the CPU)")
    if args.device.startswith("cuda") and not torch.cuda.is_available():
        raise GripInputError("--device", f"{args.device} asked for, but this torch sees no CUDA device")
    cfg = resolve_config(args)
    if args.stage == 2:
        from model.train_stage2 import train_stage2

        summary = train_stage2(
            cfg, args.bench, args.out, stage1=args.init, resume=args.resume, max_steps=args.max_steps,
            quiet=args.quiet,
        )  # fmt: skip
    else:
        from model.train import train_stage1

        summary = train_stage1(cfg, args.bench, args.out, resume=args.resume, init=args.init,
                               init_partial=args.init_partial, init_skip=init_skip,
                               max_steps=args.max_steps, quiet=args.quiet, device=args.device,
                               bf16=args.bf16)  # fmt: skip
    print(json.dumps(summary, indent=1))
    return 0
