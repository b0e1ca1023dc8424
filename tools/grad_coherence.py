"""Do the training pairs agree on where to go? The full stage-1 loss gradient of each of P training pairs
(prepared as a training step sees them: train=True, augmentation and targets), per module group: the mean
pairwise cosine of the per-pair gradients, the coherence ratio |mean g|^2 / mean |g|^2 (1 = every pair
pulls the same way, 1/P = pure noise: the noise level is printed beside it) and the mean gradient norm.

    python -m tools.grad_coherence (--config CFG.yaml | --checkpoint CKPT.safetensors | both) --bench BENCH
        [--split train] [--pairs 9] [--seed SEED] [--json OUT]

The network: with --config alone the run's reproduced initialisation (torch.manual_seed(train.seed), the
neighbour limits calibrated on the train split, model.train.new_stage1, as model.train.train_stage1 does);
with --checkpoint alone its weights and the config of its card; with both, the config's network with the
checkpoint's weights loaded as ``grip train --init`` does (model.train.init_weights, partial=False: a tensor
that does not fit the config is an error). ``--seed`` is the run's train.seed (the initialisation when
there is one, the augmentation and the fine anchors); default the config's. The gradients are the raw ones
(before the trainer's clipping, which rescales a pair's whole gradient: the cosines are the same).

Module groups (:func:`group_of`): the first component of the parameter name, with the image backbone split
into its bottom-up encoder (``image_backbone.encoder``: the EfficientNet encoder, or the ResNet stem and
levels) and the rest (``image_backbone.fpn``: laterals, top-down reduces / smooths, fine head); plus "all".
"""

from __future__ import annotations

import argparse
import json
import math
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

if TYPE_CHECKING:
    from torch import nn

    from model.config import ModelConfig
    from model.data import Sample
    from model.stage1 import Stage1Net

ALL = "all"
# sub-modules of the image backbone that form its bottom-up path (model.efficientnet / model.resnet_fpn)
ENCODER_PARTS = ("encoder", "stem", "levels")


def group_of(param_name: str) -> str:
    """Module group of a Stage1Net parameter name: "image_backbone.encoder" (the EfficientNet encoder or the
    ResNet stem / levels), "image_backbone.fpn" (the rest of the image backbone), else the name's first
    component ("point_backbone", "img_in", "transformer", "img_ctx", ...)."""
    parts = param_name.split(".")
    if parts[0] == "image_backbone" and len(parts) > 1:
        return "image_backbone.encoder" if parts[1] in ENCODER_PARTS else "image_backbone.fpn"
    return parts[0]


def initial_net(cfg: ModelConfig) -> Stage1Net:
    """The network a fresh ``train_stage1`` run of ``cfg`` (neighbour limits resolved) starts from:
    torch.manual_seed(cfg.train.seed), then model.train.new_stage1(cfg)."""
    import torch

    from model.train import new_stage1

    torch.manual_seed(cfg.train.seed)
    return new_stage1(cfg)


def gram(G: np.ndarray, chunk: int = 1 << 18) -> np.ndarray:
    """G (P, D) -> the Gram matrix G G^T (P, P), float64, accumulated over column chunks of ``chunk``."""
    G = np.asarray(G)
    out = np.zeros((G.shape[0], G.shape[0]))
    for start in range(0, G.shape[1], chunk):
        part = G[:, start : start + chunk].astype(np.float64)
        out += part @ part.T
    return out


def cosine_of_gram(K: np.ndarray) -> float:
    """K (P, P) Gram matrix -> mean cosine over the P(P-1)/2 pairs i < j; NaN when P < 2 or a row is 0."""
    P = K.shape[0]
    if P < 2:
        return float("nan")
    norms = np.sqrt(np.maximum(np.diag(K), 0.0))
    i, j = np.triu_indices(P, k=1)
    with np.errstate(divide="ignore", invalid="ignore"):
        cos = K[i, j] / (norms[i] * norms[j])
    return float(cos.mean()) if np.all(norms > 0) else float("nan")


def ratio_of_gram(K: np.ndarray) -> float:
    """K (P, P) Gram matrix -> |mean g|^2 / mean |g|^2 = sum(K) / (P trace(K)); NaN when all rows are 0."""
    P, trace = K.shape[0], float(np.trace(K))
    return float(K.sum() / (P * trace)) if P and trace > 0 else float("nan")


def pairwise_cosine(G: np.ndarray) -> float:
    """G (P, D) per-pair gradients -> mean cosine of the P(P-1)/2 pairs (1: identical directions, 0:
    orthogonal); NaN when P < 2 or a row is zero."""
    return cosine_of_gram(gram(G))


def coherence_ratio(G: np.ndarray) -> float:
    """G (P, D) -> |mean_i g_i|^2 / mean_i |g_i|^2: 1 when all rows are equal, 1/P when they are mutually
    orthogonal (noise), 0 when they cancel."""
    return ratio_of_gram(gram(G))


def gram_stats(K: np.ndarray, params: int) -> dict[str, Any]:
    """Gram matrix (P, P) of a group's gradients with ``params`` parameters -> {"params", "cosine", "ratio",
    "grad_norm" (mean |g_i|)}."""
    norms = np.sqrt(np.maximum(np.diag(K), 0.0))
    return {"params": int(params), "cosine": cosine_of_gram(K), "ratio": ratio_of_gram(K),
            "grad_norm": float(norms.mean()) if len(norms) else float("nan")}  # fmt: skip


def coherence(grads: dict[str, np.ndarray]) -> dict[str, dict[str, Any]]:
    """Per-group gradients {group: (P, D_g)} -> {group: :func:`gram_stats`} plus "all" (the concatenation:
    its Gram matrix is the sum of the groups')."""
    out, total, count = {}, None, 0
    for group, G in grads.items():
        K = gram(G)
        out[group] = gram_stats(K, G.shape[1])
        total = K if total is None else total + K
        count += G.shape[1]
    if total is not None:
        out[ALL] = gram_stats(total, count)
    return out


def pair_gradients(net: nn.Module, samples: list[Sample]) -> tuple[dict[str, np.ndarray], list[float]]:
    """The full loss gradient (model.train.Stage1Training, train mode) of each sample, flattened per
    group: ({group: (P, D_g) float32}, the P losses). Parameters that get no gradient count as zeros."""
    import torch

    from model.inference import torch_inputs
    from model.train import Stage1Training, target_tensors

    params = [(n, p) for n, p in net.named_parameters() if p.requires_grad]
    sizes: dict[str, int] = {}
    slots = []  # (param, group, offset)
    for name, p in params:
        g = group_of(name)
        slots.append((p, g, sizes.get(g, 0)))
        sizes[g] = sizes.get(g, 0) + p.numel()
    grads = {g: np.zeros((len(samples), d), np.float32) for g, d in sizes.items()}
    wrapper = Stage1Training(net).train()
    losses = []
    for i, sample in enumerate(samples):
        net.zero_grad(set_to_none=True)
        loss = wrapper(torch_inputs(sample), target_tensors(sample))["loss"]
        loss.backward()
        losses.append(float(loss.detach()))
        with torch.no_grad():
            for p, g, offset in slots:
                if p.grad is not None:
                    grads[g][i, offset : offset + p.numel()] = p.grad.reshape(-1).float().numpy()
    net.zero_grad(set_to_none=True)
    return grads, losses


def build_net(config: str | None, checkpoint: str | None, bench: str, seed: int | None) -> tuple[Any, ...]:
    """(net, cfg, description) as the module docstring says; GripInputError for a missing / unfitting
    checkpoint, a bad config or an empty train split."""
    import dataclasses

    import torch

    from grip.errors import GripInputError
    from model.config import load_config
    from model.data import PairDataset
    from model.inference import load_checkpoint
    from model.stage1 import Stage1Net
    from model.train import calibrate, init_weights

    if config is None and checkpoint is None:
        raise GripInputError("arguments", "give --config, --checkpoint or both", field="config")

    def with_seed(cfg: Any) -> Any:
        return cfg if seed is None else cfg.replace(train=dataclasses.replace(cfg.train, seed=seed))

    if config is None:
        net, cfg, card = load_checkpoint(checkpoint)
        return net, with_seed(cfg), f"{checkpoint} (step {card.get('step')})"
    cfg = with_seed(load_config(config))
    train_set = PairDataset(bench, "train", cfg, train=True, seed=cfg.train.seed)
    if len(train_set) == 0:
        raise GripInputError(str(bench), "the train split has no pairs", field="train")
    cfg = calibrate(cfg, train_set)  # NumPy only: no torch random number is drawn before the network
    if checkpoint is None:
        return initial_net(cfg), cfg, f"{config}: reproduced initialisation (seed {cfg.train.seed})"
    src, _, card = load_checkpoint(checkpoint)
    torch.manual_seed(cfg.train.seed)
    net = Stage1Net(cfg)  # as train_stage1 with --init
    kept, _ = init_weights(net, src.state_dict(), checkpoint, partial=False)
    fresh = len(net.state_dict()) - len(kept)
    note = f", {fresh} tensors keep their initialisation" if fresh else ""
    return net, cfg, f"{config} with the weights of {checkpoint} (step {card.get('step')}{note})"


def _fmt(x: float, spec: str) -> str:
    return "nan" if not math.isfinite(x) else format(x, spec)


def format_table(stats: dict[str, dict[str, Any]], pairs: int) -> str:
    """The table printed by main: one row per group ("all" last)."""
    noise = 1.0 / pairs
    lines = [f"{'group':<24} {'params':>10} {'mean cos':>9} {'|mean g|^2/mean |g|^2':>22} {'noise 1/P':>9} "
             f"{'mean |g|':>10}"]  # fmt: skip
    for group, s in stats.items():
        cos, ratio, norm = _fmt(s["cosine"], ".4f"), _fmt(s["ratio"], ".4f"), _fmt(s["grad_norm"], ".3e")
        lines.append(f"{group:<24} {s['params']:>10,} {cos:>9} {ratio:>22} {noise:>9.4f} {norm:>10}")
    return "\n".join(lines)


def finite(x: Any) -> Any:
    """x, or None for a float that is not finite (JSON has no inf / nan)."""
    return x if not isinstance(x, float) or math.isfinite(x) else None


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="python -m tools.grad_coherence", description=__doc__.splitlines()[0]
    )
    parser.add_argument(
        "--config", default=None, help="the run's YAML config (its reproduced initialisation)"
    )
    parser.add_argument("--checkpoint", default=None, help="a stage-1 checkpoint (.safetensors, card or run)")
    parser.add_argument("--bench", required=True)
    parser.add_argument("--split", default="train")
    parser.add_argument("--pairs", type=int, default=9, help="P: pairs spread over the split (>= 2)")
    parser.add_argument("--seed", type=int, default=None, help="override train.seed (default: the config's)")
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--json", default=None, metavar="OUT", help="write the numbers to this JSON file")
    args = parser.parse_args(argv)

    import torch

    from grip.errors import GripInputError

    torch.set_num_threads(args.threads)
    from model.data import PairDataset
    from model.train import spread_indices

    try:
        if args.pairs < 2:
            raise GripInputError("--pairs", f"needs at least 2 pairs, got {args.pairs}", field="pairs")
        net, cfg, what = build_net(args.config, args.checkpoint, args.bench, args.seed)
        ds = PairDataset(args.bench, args.split, cfg, train=True, seed=cfg.train.seed)
        indices = [int(i) for i in spread_indices(len(ds), args.pairs)]
        if len(indices) < 2:
            raise GripInputError(str(args.bench), f"the {args.split} split has {len(ds)} pairs; need 2",
                                 field=args.split)  # fmt: skip
    except GripInputError as exc:
        print(f"error: {exc}")
        return 2
    grads, losses = pair_gradients(net, [ds[i] for i in indices])
    stats = coherence(grads)
    P = len(indices)
    print(f"{what}: gradient coherence over {P} {args.split} pairs {indices} (seed {cfg.train.seed}, mean "
          f"loss {np.mean(losses):.4f}); noise level 1/P = {1 / P:.4f}")  # fmt: skip
    print(format_table(stats, P))
    if args.json:
        out = {"source": what, "split": args.split, "pairs": indices, "P": P, "noise": 1.0 / P,
               "seed": cfg.train.seed, "losses": losses,
               "groups": {g: {k: finite(v) for k, v in s.items()} for g, s in stats.items()}}  # fmt: skip
        Path(args.json).write_text(json.dumps(out, indent=1) + "\n")
    return 0


if __name__ == "__main__":  # pragma: no cover
    raise SystemExit(main())
