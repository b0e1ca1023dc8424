"""How far have a stage-1 checkpoint's weights moved from where its run started? Per module group
(tools.grad_coherence.group_of, plus "all"): the relative displacement |w - w0| / |w0|, the rms of
w - w0 per weight and the number of parameters; parameters that only one side has are listed apart.

    python -m tools.weight_displacement CKPT [--from INIT_CKPT] [--json OUT]

w0: without ``--from`` the run's initialisation, reproduced from the config of the checkpoint's card as
model.train.train_stage1 makes it (:func:`initial_net`: torch.manual_seed(train.seed), then
model.train.new_stage1 with a pretrained encoder's ImageNet weights; the dataset and the neighbour-limit
calibration in between draw NumPy random numbers only). A run started with ``grip train --init`` began from
another checkpoint, which its card does not record: give that one as ``--from``. Parameters only: the
buffers (the EfficientNet's frozen BatchNorm statistics) do not train.
"""

from __future__ import annotations

import argparse
import json
import math
from pathlib import Path
from typing import TYPE_CHECKING, Any

from tools.grad_coherence import ALL, finite, group_of, initial_net

if TYPE_CHECKING:
    from torch import Tensor


def unmatched(w: dict[str, Tensor], w0: dict[str, Tensor]) -> tuple[list[str], list[str]]:
    """(names of ``w`` that ``w0`` lacks or shapes differently, names only ``w0`` has)."""
    only_w = [k for k, v in w.items() if k not in w0 or tuple(w0[k].shape) != tuple(v.shape)]
    only_w0 = [k for k in w0 if k not in w]
    return only_w, only_w0


def displacement(w: dict[str, Tensor], w0: dict[str, Tensor]) -> dict[str, dict[str, Any]]:
    """Weights w and their start w0 ({name: tensor}) -> {group: {"params", "relative" (|w - w0| / |w0|;
    0 when both are 0, inf when only w0 is 0), "rms" (|w - w0| / sqrt(params)), "norm_init" (|w0|)}} over
    the floating-point tensors both have with the same shape (:func:`unmatched` lists the others), groups
    in the order of ``w`` and "all" last (float64 sums)."""
    skip = set(unmatched(w, w0)[0])
    sums: dict[str, list[float]] = {}  # group -> [count, |w - w0|^2, |w0|^2]
    for name, value in w.items():
        if name in skip or not value.is_floating_point():
            continue
        a, b = value.detach().double(), w0[name].detach().double()
        acc = sums.setdefault(group_of(name), [0, 0.0, 0.0])
        acc[0] += a.numel()
        acc[1] += float(((a - b) ** 2).sum())
        acc[2] += float((b**2).sum())
    if sums:
        sums[ALL] = [sum(s[i] for s in sums.values()) for i in range(3)]
    out = {}
    for group, (count, diff2, init2) in sums.items():
        diff, init = math.sqrt(diff2), math.sqrt(init2)
        relative = diff / init if init > 0 else (0.0 if diff == 0 else math.inf)
        out[group] = {"params": int(count), "relative": relative,
                      "rms": diff / math.sqrt(count) if count else 0.0, "norm_init": init}  # fmt: skip
    return out


def parameters(net: Any) -> dict[str, Tensor]:
    """{name: tensor} of a network's parameters (no buffers)."""
    return {name: p.detach() for name, p in net.named_parameters()}


def format_table(stats: dict[str, dict[str, Any]]) -> str:
    """The table printed by main: one row per group ("all" last)."""
    lines = [f"{'group':<24} {'params':>10} {'|w-w0|/|w0|':>12} {'rms(w-w0)':>11} {'|w0|':>10}"]
    for group, s in stats.items():
        lines.append(f"{group:<24} {s['params']:>10,} {s['relative']:>12.4e} {s['rms']:>11.4e} "
                     f"{s['norm_init']:>10.4g}")  # fmt: skip
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="python -m tools.weight_displacement", description=__doc__.splitlines()[0]
    )
    parser.add_argument("checkpoint", help="a stage-1 checkpoint (.safetensors, its card or a run folder)")
    parser.add_argument("--from", dest="init", default=None, metavar="INIT_CKPT",
                        help="compare with this checkpoint (an --init run's start) instead of the reproduced "
                        "initialisation")  # fmt: skip
    parser.add_argument("--json", default=None, metavar="OUT", help="write the numbers to this JSON file")
    args = parser.parse_args(argv)

    from grip.errors import GripInputError
    from model.inference import load_checkpoint

    try:
        net, cfg, card = load_checkpoint(args.checkpoint)
        if args.init:
            net0, _, card0 = load_checkpoint(args.init)
            source = f"{args.init} (step {card0.get('step')})"
        else:
            net0 = initial_net(cfg)
            source = f"the reproduced initialisation (train.seed {cfg.train.seed}" + (
                ", ImageNet encoder)" if cfg.image.pretrained else ")"
            )
    except GripInputError as exc:
        print(f"error: {exc}")
        return 2
    w, w0 = parameters(net), parameters(net0)
    stats = displacement(w, w0)
    only_w, only_w0 = unmatched(w, w0)
    print(f"{args.checkpoint} (step {card.get('step')}, epoch {card.get('epoch')}) against {source}:")
    print(format_table(stats))
    if only_w:
        print(f"{len(only_w)} parameters of the checkpoint not in the init (or shaped differently): {only_w}")
    if only_w0:
        print(f"{len(only_w0)} parameters only in the init: {only_w0}")
    if args.json:
        out = {"checkpoint": str(args.checkpoint), "step": card.get("step"), "init": source,
               "groups": {g: {k: finite(v) for k, v in s.items()} for g, s in stats.items()},
               "only_in_checkpoint": only_w, "only_in_init": only_w0}  # fmt: skip
        Path(args.json).write_text(json.dumps(out, indent=1) + "\n")
    return 0


if __name__ == "__main__":  # pragma: no cover
    raise SystemExit(main())
