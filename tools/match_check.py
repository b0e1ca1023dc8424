"""Where does a stage-1 checkpoint lose its inliers? On pairs spread over a split, print

- coarse: the share of image patches whose nearest node (cosine) is the single most common one (hubness:
  near 100 % when the features collapsed onto one node), the median normalised rank of each patch's best
  positive node (0 = always first, 0.5 = chance), the spread (mean per-channel std) of the coarse features,
  and the PIR of the coarse matches the pipeline keeps;
- fine: the IR of the fine matching run on the ground-truth patch pairs (overlap > 0.3) instead of the
  predicted ones, beside the chance IR of those pairs (any pixel with depth x any point of the node), so the
  coarse and the fine level can be judged apart, and the share of the fine loss's negatives that score
  above the true partner of a ground-truth pixel (0 = separated, 50 % = no information), over all anchors
  and apart for anchors on non-planar points and on planes;
- by geometry: the IR of the pipeline's matches whose level-0 point is non-planar (grip.data.planarity:
  a neighbour's normal within 12.5 cm is > 30 deg from its own) and of those on a plane, and the share of the
  inliers that lie on non-planar points, beside the non-planar share of all level-0 points.

    python -m tools.match_check CKPT --bench BENCH [--split val] [--pairs 6] [--rotate x:90] \
        [--image-aug blur=1,noise=8] [--cloud-noise 0.01]

``--rotate AXIS:DEG`` turns every cloud about the axis of its own frame (the ground truth compensated, so
the task is unchanged): a model whose features are tied to the orientation of the cloud's frame (e.g. the
synthetic rooms' z-up) loses its matches under it. ``--image-aug`` degrades every image with the training
augmentation's operations (model.augment.augment_image: color, vignette, blur, noise, jpeg, seeded per image)
and ``--cloud-noise S`` moves every cloud point by N(0, S) metres per axis, so the sensitivity of a trained
model to each sensor effect can be read before any training with it.
"""

from __future__ import annotations

import argparse
from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:
    from model.config import ModelConfig
    from model.data import Sample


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


def fine_stats(
    img_f: np.ndarray, pcd_f: np.ndarray, sample: Sample, cfg: ModelConfig, overlaps: np.ndarray,
    pos_overlap: float = 0.3, chance_samples: int = 20000,
) -> dict[str, float]:  # fmt: skip
    """img_f (H_f*W_f, C), pcd_f (N_0, C) unit rows, overlaps (M, N_c) ->
    {"fine_ir": IR (PROTOCOL §3) of fine mutual top-k (no similarity floor) inside the valid (patch, node)
    pairs with overlap > ``pos_overlap``; "chance": the IR of all (pixel with depth, point) candidates of
    those pairs (at most ``chance_samples``, seeded)}; NaN where there is no such pair."""
    from grip import metrics
    from grip.runtime.matching import fine_matching
    from model.inference import fine_pixels_original

    valid = overlaps * sample.img_patch_mask[:, None] * sample.pcd_node_mask[None, :]
    gi, gp = np.nonzero(valid > pos_overlap)
    pixels, points = fine_pixels_original(sample, cfg), sample.pyramid.points[0]
    has_depth = sample.depth_f.reshape(-1) > 0

    def ir(pix: np.ndarray, pts: np.ndarray) -> float:
        if len(pix) == 0:
            return float("nan")
        return metrics.inlier_ratio(
            pixels[pix], points[pts], sample.depth, sample.K, sample.T_camera_from_cloud
        )

    pi, qi, _ = fine_matching(
        img_f, pcd_f, sample.img_patch_index, sample.pcd_patch_index, sample.pcd_patch_mask, gi, gp,
        img_pixel_mask=has_depth, k=cfg.matching.fine_k, min_similarity=-2.0,
    )  # fmt: skip
    pix = np.repeat(sample.img_patch_index[gi][:, :, None], sample.pcd_patch_index.shape[1], axis=2)
    pts = np.repeat(sample.pcd_patch_index[gp][:, None, :], pix.shape[1], axis=1)
    ok = np.repeat(sample.pcd_patch_mask[gp][:, None, :], pix.shape[1], axis=1) & has_depth[pix]
    pick = np.random.default_rng(0).permutation(int(ok.sum()))[:chance_samples]
    return {"fine_ir": ir(pi, qi), "chance": ir(pix[ok][pick], pts[ok][pick])}


def fine_negatives_above(
    img_f: np.ndarray, pcd_f: np.ndarray, targets: dict[str, np.ndarray], anchors: np.ndarray | None = None
) -> float:
    """Mean over the sampled ground-truth pixel anchors (model.targets.FineCandidates in ``targets``; only
    those where ``anchors`` (S,) is True when given) of the share of their fine-loss negatives whose
    similarity beats the true partner's: 0 = every negative below the partner, 0.5 = features that carry no
    information, 1 = inverted."""
    pad = np.concatenate([pcd_f, np.zeros((1, pcd_f.shape[1]), pcd_f.dtype)])
    sim = np.einsum("sc,sac->sa", img_f[targets["pixel"]], pad[targets["pix_cand"]])  # column 0 = partner
    neg = targets["pix_neg"]
    keep = neg.any(axis=1) if anchors is None else neg.any(axis=1) & np.asarray(anchors, bool)
    if not keep.any():
        return float("nan")
    above = ((sim > sim[:, :1]) & neg).sum(axis=1) / np.maximum(neg.sum(axis=1), 1)
    return float(above[keep].mean())


def planarity_stats(
    sample: Sample, pixels: np.ndarray, points: np.ndarray, nonplanar: np.ndarray | None = None
) -> dict[str, float]:
    """IR of the matches (pixels (K, 2) original image, points (K, 3) = level-0 points) split by whether the
    matched point is non-planar (``nonplanar`` (N_0,) bool over the level-0 points, default
    grip.data.planarity.nonplanar_mask): {"ir_nonplanar", "ir_planar", "inliers_nonplanar" (share of the
    inliers), "nonplanar_matches", "nonplanar_points" (shares of the matches / of all level-0 points)}."""
    from scipy.spatial import cKDTree

    from grip import metrics
    from grip.data.planarity import nonplanar_mask

    level0 = sample.pyramid.points[0].astype(np.float64)
    flag = nonplanar_mask(level0) if nonplanar is None else np.asarray(nonplanar, bool)
    nan = float("nan")
    if len(points) == 0:
        return {"ir_nonplanar": nan, "ir_planar": nan, "inliers_nonplanar": nan, "nonplanar_matches": nan,
                "nonplanar_points": float(flag.mean())}  # fmt: skip
    matched = flag[cKDTree(level0).query(np.asarray(points, np.float64))[1]]
    inl = metrics.inlier_mask(pixels, points, sample.depth, sample.K, sample.T_camera_from_cloud)

    def share(mask: np.ndarray, of: np.ndarray) -> float:
        return float(mask[of].mean()) if of.any() else nan

    return {"ir_nonplanar": share(inl, matched), "ir_planar": share(inl, ~matched),
            "inliers_nonplanar": share(matched, inl), "nonplanar_matches": float(matched.mean()),
            "nonplanar_points": float(flag.mean())}  # fmt: skip


def axis_rotation(spec: str) -> np.ndarray:
    """'x:90' -> (3, 3) rotation by 90 degrees about the x axis (right-handed)."""
    from grip import geometry

    axis, _, deg = spec.partition(":")
    if axis not in geometry.AXES or not deg:
        raise SystemExit(f"match_check: --rotate {spec!r}: expected AXIS:DEG with AXIS x, y or z")
    return geometry.axis_angle_to_matrix(np.deg2rad(float(deg)) * np.eye(3)[geometry.AXES[axis]])


class DegradedPair:
    """A benchmark pair (duck-typed as grip.data.benchmark.Pair) whose image and cloud are read degraded:
    ``image_aug`` the keyword arguments of model.augment.augment_image, ``cloud_noise`` a per-axis Gaussian
    std in metres; both seeded by the pair's image and cloud names."""

    def __init__(self, pair, image_aug: dict[str, float], cloud_noise: float):
        self.pair, self.image_aug, self.cloud_noise = pair, image_aug, cloud_noise

    def __getattr__(self, name: str):
        return getattr(self.pair, name)

    def _rng(self, path) -> np.random.Generator:
        import zlib

        return np.random.default_rng(zlib.crc32(str(path).encode()))

    def read_image(self) -> np.ndarray:
        from model.augment import augment_image

        return augment_image(self.pair.read_image(), self._rng(self.pair.image), **self.image_aug)

    def read_cloud(self) -> np.ndarray:
        cloud = self.pair.read_cloud()
        if not self.cloud_noise:
            return cloud
        noise = self._rng(self.pair.cloud).normal(scale=self.cloud_noise, size=cloud.shape)
        return (cloud + noise).astype(np.float32)


def parse_image_aug(spec: str | None) -> dict[str, float]:
    """'blur=1,noise=8' -> {"blur": 1.0, "noise": 8.0} (the names of model.augment.augment_image)."""
    out: dict[str, float] = {}
    for item in filter(None, (spec or "").split(",")):
        name, _, value = item.partition("=")
        if name not in ("color", "vignette", "blur", "noise", "jpeg") or not value:
            raise SystemExit(f"match_check: --image-aug {item!r}: expected NAME=VALUE, NAME one of color, "
                             "vignette, blur, noise, jpeg")  # fmt: skip
        out[name] = float(value)
    return out


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m tools.match_check", description=__doc__.splitlines()[0])
    parser.add_argument("checkpoint")
    parser.add_argument("--bench", required=True)
    parser.add_argument("--split", default="val")
    parser.add_argument("--pairs", type=int, default=6)
    parser.add_argument("--rotate", default=None, help="AXIS:DEG: turn every cloud about its frame's axis")
    parser.add_argument("--image-aug", default=None, help="NAME=VALUE,...: degrade every image (module doc)")
    parser.add_argument("--cloud-noise", type=float, default=0.0, help="per-axis point noise std (metres)")
    args = parser.parse_args(argv)
    image_aug = parse_image_aug(args.image_aug)

    import torch

    torch.set_num_threads(1)
    from grip.data.benchmark import turned_pairs
    from grip.data.planarity import nonplanar_mask
    from model.data import PairDataset, compute_targets
    from model.inference import features_numpy, load_checkpoint, match_and_solve
    from model.train import patch_inlier_ratio, spread_indices

    net, cfg, card = load_checkpoint(args.checkpoint)
    ds = PairDataset(args.bench, args.split, cfg, train=False)
    if args.rotate:
        ds.pairs = turned_pairs(ds.pairs, axis_rotation(args.rotate))
    if image_aug or args.cloud_noise:
        ds.pairs = [DegradedPair(p, image_aug, args.cloud_noise) for p in ds.pairs]
    rows = []
    for i in spread_indices(len(ds), args.pairs):
        s = ds[int(i)]
        feats = features_numpy(net, s)
        img_c, pcd_c, img_f, pcd_f = feats
        targets = compute_targets(s, cfg, np.random.default_rng(0))
        ov = targets["overlaps"]
        row = coarse_stats(img_c, pcd_c, ov, s.img_patch_mask, s.pcd_node_mask)
        reg = match_and_solve(feats, s, cfg)
        row["pir"] = patch_inlier_ratio(s, cfg, reg, ov)
        flag = nonplanar_mask(s.pyramid.points[0].astype(np.float64))
        row |= planarity_stats(s, reg.pixels, reg.points, flag)
        row["neg_above"] = fine_negatives_above(img_f, pcd_f, targets)
        row["neg_above_np"] = fine_negatives_above(img_f, pcd_f, targets, flag[targets["point"]])
        row["neg_above_pl"] = fine_negatives_above(img_f, pcd_f, targets, ~flag[targets["point"]])
        rows.append(row | fine_stats(img_f, pcd_f, s, cfg, ov))
    mean = {k: float(np.nanmean([r[k] for r in rows])) for k in rows[0]}
    turned = f", clouds turned {args.rotate}" if args.rotate else ""
    turned += f", images degraded {args.image_aug}" if image_aug else ""
    turned += f", cloud noise {args.cloud_noise} m" if args.cloud_noise else ""
    print(f"{args.checkpoint} (step {card.get('step')}), {len(rows)} {args.split} pairs{turned}: "
          f"hub {100 * mean['hub']:.1f} %, median rank of the best positive node {mean['rank']:.3f} "
          f"(chance 0.5), spread {mean['spread']:.4f}, PIR {100 * mean['pir']:.1f} %; fine IR on the "
          f"ground-truth patch pairs {100 * mean['fine_ir']:.1f} % "
          f"(chance {100 * mean['chance']:.1f} %); fine-loss negatives above the true partner "
          f"{100 * mean['neg_above']:.1f} % (chance 50 %; anchors on non-planar points "
          f"{100 * mean['neg_above_np']:.1f} %, on planes {100 * mean['neg_above_pl']:.1f} %); "
          f"IR of the matches on non-planar points "
          f"{100 * mean['ir_nonplanar']:.1f} %, on planes {100 * mean['ir_planar']:.1f} % "
          f"({100 * mean['nonplanar_matches']:.0f} % of the matches and "
          f"{100 * mean['inliers_nonplanar']:.0f} % of the inliers on non-planar points, "
          f"{100 * mean['nonplanar_points']:.0f} % of all level-0 points)")  # fmt: skip
    return 0


if __name__ == "__main__":  # pragma: no cover
    raise SystemExit(main())
