"""How healthy is a stage-1 checkpoint's coarse matching? On pairs spread over a split, print the share of
image patches whose nearest node (cosine) is the single most common one (hubness: near 100 % when the
features collapsed onto one node), the median normalised rank of each patch's best positive node (0 =
always first, 0.5 = chance), and the spread (mean per-channel std) of the coarse features.

    python -m model.coarse_check CKPT --bench BENCH [--split val] [--pairs 6]
"""

from __future__ import annotations

import argparse

import numpy as np


def coarse_stats(
    img_c: np.ndarray, pcd_c: np.ndarray, overlaps: np.ndarray, img_mask: np.ndarray, node_mask: np.ndarray,
    pos_overlap: float = 0.3,
) -> dict[str, float]:  # fmt: skip
    """img_c (M, C), pcd_c (N, C) unit rows, overlaps (M, N), masks (M,), (N,) ->
    {"hub": share of valid patches whose top-1 valid node is the most common one,
     "rank": median over patches with a positive of (best positive's rank / valid nodes),
     "spread": mean per-channel std of the valid image and node features}."""
    nodes = np.nonzero(node_mask)[0]
    patches = np.nonzero(img_mask)[0]
    if len(nodes) == 0 or len(patches) == 0:
        return {"hub": float("nan"), "rank": float("nan"), "spread": float("nan")}
    sim = img_c[patches] @ pcd_c[nodes].T  # (P, V)
    top = sim.argmax(axis=1)
    hub = np.bincount(top).max() / len(top)
    order = np.argsort(-sim, axis=1)
    rank_of = np.empty_like(order)
    rank_of[np.arange(len(patches))[:, None], order] = np.arange(len(nodes))[None, :]
    pos = overlaps[patches][:, nodes] > pos_overlap
    has = pos.any(axis=1)
    best = np.where(pos, rank_of, len(nodes)).min(axis=1)[has] / len(nodes)
    spread = 0.5 * (img_c[patches].std(axis=0).mean() + pcd_c[nodes].std(axis=0).mean())
    return {"hub": float(hub), "rank": float(np.median(best)) if has.any() else float("nan"),
            "spread": float(spread)}  # fmt: skip


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m model.coarse_check", description=__doc__.splitlines()[0])
    parser.add_argument("checkpoint")
    parser.add_argument("--bench", required=True)
    parser.add_argument("--split", default="val")
    parser.add_argument("--pairs", type=int, default=6)
    args = parser.parse_args(argv)

    import torch

    torch.set_num_threads(1)
    from model.data import PairDataset, coarse_overlaps_of
    from model.inference import features_numpy, load_checkpoint
    from model.train import spread_indices

    net, cfg, card = load_checkpoint(args.checkpoint)
    ds = PairDataset(args.bench, args.split, cfg, train=False)
    rows = []
    for i in spread_indices(len(ds), args.pairs):
        s = ds[int(i)]
        img_c, pcd_c, _, _ = features_numpy(net, s)
        ov = coarse_overlaps_of(s, cfg)
        rows.append(coarse_stats(img_c, pcd_c, ov, s.img_patch_mask, s.pcd_node_mask))
    mean = {k: float(np.nanmean([r[k] for r in rows])) for k in rows[0]}
    print(f"{args.checkpoint} (step {card.get('step')}), {len(rows)} {args.split} pairs: "
          f"hub {100 * mean['hub']:.1f} %, median rank of the best positive node {mean['rank']:.3f} "
          f"(chance 0.5), spread {mean['spread']:.4f}")  # fmt: skip
    return 0


if __name__ == "__main__":  # pragma: no cover
    raise SystemExit(main())
