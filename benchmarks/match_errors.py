"""How far from the truth are a stage-1 checkpoint's matches? On pairs spread over a split, the 3D error of
each match (grip.metrics.inlier_distances: PROTOCOL §3's IR distance; no depth = infinitely far) for

- ``pipeline``: the correspondences the pipeline outputs (coarse + fine matching, the checkpoint's settings,
  guided passes included when it has them);
- ``true patches``: the fine matching run inside the ground-truth patch pairs (overlap > 0.3) instead of the
  predicted ones (mutual top-k, no similarity floor, as tools.match_check), i.e. the fine level alone;
- ``nearest point``: for every pixel of those matches, the nearest level-0 point under the ground truth,
  i.e. what the 5-cm voxels of level 0 allow at best.

Printed as the share within 2.5 / 5 / 7.5 / 10 / 20 cm and the median.

    python benchmarks/match_errors.py CKPT --bench data/synth-c1 --split val --pairs 16
"""

from __future__ import annotations

import argparse

import numpy as np

EDGES_M = (0.025, 0.05, 0.075, 0.10, 0.20)


def summary(dist: np.ndarray) -> dict[str, float]:
    """{"n", "<X cm" share in % for each of EDGES_M, "median_cm" over the finite ones}."""
    out: dict[str, float] = {"n": len(dist)}
    out.update({f"<{100 * e:g}cm": 100.0 * float(np.mean(dist < e)) for e in EDGES_M})
    finite = dist[np.isfinite(dist)]
    out["median_cm"] = 100.0 * float(np.median(finite)) if len(finite) else float("nan")
    return out


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("checkpoint")
    p.add_argument("--bench", required=True)
    p.add_argument("--split", default="val")
    p.add_argument("--pairs", type=int, default=16)
    args = p.parse_args(argv)

    import torch
    from scipy.spatial import cKDTree

    torch.set_num_threads(1)
    from grip import geometry
    from grip.metrics import inlier_distances
    from grip.runtime.matching import fine_matching
    from model.data import PairDataset, compute_targets
    from model.inference import features_numpy, fine_pixels_original, load_checkpoint, match_and_solve
    from model.train import spread_indices

    net, cfg, card = load_checkpoint(args.checkpoint)
    ds = PairDataset(args.bench, args.split, cfg, train=False)
    found: dict[str, list[np.ndarray]] = {"pipeline": [], "true patches": [], "nearest point": []}
    for i in spread_indices(len(ds), args.pairs):
        s = ds[int(i)]
        feats = features_numpy(net, s)
        reg = match_and_solve(feats, s, cfg)
        T = s.T_camera_from_cloud
        found["pipeline"].append(inlier_distances(reg.pixels, reg.points, s.depth, s.K, T))
        overlaps = compute_targets(s, cfg, np.random.default_rng(0))["overlaps"]
        valid = overlaps * s.img_patch_mask[:, None] * s.pcd_node_mask[None, :]
        gi, gp = np.nonzero(valid > 0.3)
        pi, qi, _ = fine_matching(  # as tools.match_check.fine_stats (not importable from a script here)
            feats[2], feats[3], s.img_patch_index, s.pcd_patch_index, s.pcd_patch_mask, gi, gp,
            img_pixel_mask=s.depth_f.reshape(-1) > 0, k=cfg.matching.fine_k, min_similarity=-2.0,
        )  # fmt: skip
        pixels, points = fine_pixels_original(s, cfg), s.pyramid.points[0].astype(np.float64)
        found["true patches"].append(inlier_distances(pixels[pi], points[qi], s.depth, s.K, T))
        uv = np.rint(pixels[np.unique(pi)])
        cam = geometry.backproject_pixels(uv, geometry.sample_depth_nearest(s.depth, uv), s.K)
        tree = cKDTree(geometry.transform_points(T, points))
        found["nearest point"].append(tree.query(cam)[0])
    print(f"{args.checkpoint} (step {card.get('step')}), {args.pairs} {args.split} pairs of {args.bench}: "
          "share of the matches within each 3D distance of the truth (%)")  # fmt: skip
    for name, dists in found.items():
        row = summary(np.concatenate(dists) if dists else np.zeros(0))
        cells = "  ".join(f"{k} {v:5.1f}" for k, v in row.items() if k.startswith("<"))
        print(f"{name:>14}: {int(row['n']):6d} matches  {cells}  median {row['median_cm']:.1f} cm")
    return 0


if __name__ == "__main__":  # pragma: no cover
    raise SystemExit(main())
