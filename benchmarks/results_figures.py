"""The results figures of issue 16: RR against the threshold (stage 1 vs GRIP) and matches drawn on pairs.

    # RR (RMSE < t cm, t = 2..10) of every curve in the eval JSONs of `grip eval --json`: a stage-2 eval gives
    # two curves, GRIP's ("rr_curve") and its T0's ("T0.rr_curve", stage 1's pose when T0 came from stage 1)
    python benchmarks/results_figures.py curve --eval "GRIP=runs/grip-test.json" --png docs/images/rr.png

    # matches of a few pairs drawn on the image, stage 1 beside GRIP (a stage-2 checkpoint) or stage 1 alone
    python benchmarks/results_figures.py matches --checkpoint CKPT --bench data/synth-c1 --split test \
        --pairs 3 [--initial-pose-noise DEG,CM] [--prior-window C,F] --out docs/images/matches.jpg

In the match figure every correspondence is a segment from its pixel to where the ground truth projects its
3D point: green when it is an inlier (PROTOCOL §3: back-projected pixel within 5 cm of the point), red
otherwise, so the length of a red segment is its error in the image. At most ``--draw`` segments per panel
(the best-scored), the counts in the panel title are over all of them.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
from pathlib import Path
from typing import Any

import numpy as np


def curves_of(name: str, result: dict[str, Any]) -> list[tuple[str, dict[str, float]]]:
    """[(label, {threshold cm: RR %})] of one eval JSON: its own curve and, for stage 2, its T0's."""
    out = [(name, result["rr_curve"])]
    t0 = result.get("T0")
    if t0 and t0.get("rr_curve"):
        source = result.get("config", {}).get("initial_pose")
        if isinstance(source, dict):  # --initial-pose-noise: the same T0 for every model
            label = f"T0 = ground truth + {source['rotation_deg']:g}° / {source['translation_cm']:g} cm"
        else:
            label = f"{name}: stage 1, its T0"
        out.append((label, t0["rr_curve"]))
    return out


def plot_curves(curves: list[tuple[str, dict[str, float]]], title: str, png: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7, 4.2))
    for i, (label, curve) in enumerate(curves):
        t = sorted(curve, key=float)
        ax.plot([float(k) for k in t], [curve[k] for k in t], "o-" if i % 2 == 0 else "s--", label=label)
    ax.set_xlabel("RMSE threshold (cm)")
    ax.set_ylabel("registration recall (%)")
    ax.set_ylim(-2, 102)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    ax.set_title(title, fontsize=9)
    fig.tight_layout()
    png.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(png, dpi=110)
    plt.close(fig)


def draw_matches(
    rgb: np.ndarray, pixels: np.ndarray, points: np.ndarray, scores: np.ndarray, inliers: np.ndarray,
    K: np.ndarray, T_camera_from_cloud: np.ndarray, limit: int,
) -> np.ndarray:  # fmt: skip
    """rgb (H, W, 3) uint8 with a segment from each of the ``limit`` best-scored pixels (M, 2) to the ground
    truth's projection of its point (M, 3): green for inliers (M,) bool, red otherwise -> (H, W, 3) uint8."""
    import cv2

    from grip import geometry

    out = (0.6 * rgb).astype(np.uint8)  # dimmed, so the segments stand out
    order = np.argsort(-np.asarray(scores))[:limit]
    proj, z = geometry.project(geometry.transform_points(T_camera_from_cloud, points[order]), K)
    for j, (p, q) in enumerate(zip(pixels[order], proj)):
        colour = (40, 220, 40) if inliers[order[j]] else (230, 40, 40)
        if not (z[j] > 0 and np.all(np.isfinite(q))):
            continue
        a, b = tuple(int(round(v)) for v in p), tuple(int(round(v)) for v in np.clip(q, -1e4, 1e4))
        cv2.line(out, a, b, colour, 1, cv2.LINE_AA)
        cv2.circle(out, a, 2, colour, -1, cv2.LINE_AA)
    return out


def panel_title(name: str, inliers: np.ndarray, rmse: float) -> str:
    n = len(inliers)
    ir = 100.0 * inliers.mean() if n else 0.0
    reg = f"RMSE {rmse:.2f} m" if np.isfinite(rmse) else "no pose"
    return f"{name}: {int(inliers.sum())} / {n} inliers (IR {ir:.1f} %), {reg}"


def run_matches(args: argparse.Namespace) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import torch

    from grip import metrics
    from model.data import PairDataset
    from model.inference import match_and_solve, tensors_numpy, torch_inputs
    from model.inference_stage2 import (
        load_any_checkpoint,
        perturbed_sample_pose,
        register_sample_stage2,
    )
    from model.stage2 import GripNet

    torch.set_num_threads(args.threads)
    net, cfg, _ = load_any_checkpoint(args.checkpoint)
    net.eval()
    if args.prior_window:
        c, f = (float(x) for x in args.prior_window.split(","))
        cfg = cfg.replace(matching=dataclasses.replace(cfg.matching, prior_radius_c=c, prior_radius_f=f))
    ds = PairDataset(args.bench, args.split, cfg, train=False)
    picks = np.linspace(0, len(ds) - 1, args.pairs).round().astype(int)
    stage2 = isinstance(net, GripNet)
    fig, axes = plt.subplots(len(picks), 2 if stage2 else 1, figsize=(12 if stage2 else 6, 3.9 * len(picks)),
                             squeeze=False)  # fmt: skip
    for row, i in enumerate(picks):
        s = ds[int(i)]
        rgb = ds.pairs[int(i)].read_image()
        with torch.no_grad():
            feats = tensors_numpy(*(net.stage1 if stage2 else net)(*torch_inputs(s)))
        panels = [("stage 1", match_and_solve(feats, s, cfg))]
        if stage2:
            T_init = None
            if args.initial_pose_noise:
                deg, cm = (float(x) for x in args.initial_pose_noise.split(","))
                rng = np.random.default_rng([0, int(i)])
                T_init = perturbed_sample_pose(s, rng, deg, cm / 100.0, exact=True)
            reg = register_sample_stage2(net, s, cfg, initial_pose=T_init)
            grip_name = "GRIP" if T_init is None else f"GRIP from T0 {args.initial_pose_noise}"
            panels.append((grip_name, reg.final))
        for col, (name, r) in enumerate(panels):
            inl = metrics.inlier_mask(r.pixels, r.points, s.depth, s.K, s.T_camera_from_cloud)
            T = r.T_camera_from_cloud
            rmse = (
                float("inf")
                if T is None
                else metrics.registration_rmse(s.eval_points, s.T_camera_from_cloud, T)
            )
            ax = axes[row, col]
            ax.imshow(
                draw_matches(rgb, r.pixels, r.points, r.scores, inl, s.K, s.T_camera_from_cloud, args.draw)
            )
            ax.set_title(f"{s.scene} #{int(i)}  " + panel_title(name, inl, rmse), fontsize=8)
            ax.axis("off")
    ckpt = Path(str(args.checkpoint))
    ckpt_name = f"{ckpt.parent.name}/{ckpt.name}" if ckpt.stem in ("best", "last") else ckpt.name
    name = f"{ckpt_name} on {Path(args.bench).name}/{args.split}"
    fig.suptitle(
        f"{name}: segment = pixel to the ground-truth projection of its point, green = inlier (5 cm)",
        fontsize=9,
    )
    fig.tight_layout()
    args.out.parent.mkdir(parents=True, exist_ok=True)
    jpeg = args.out.suffix.lower() in (".jpg", ".jpeg")  # photographs: a JPEG is a tenth of the PNG
    fig.savefig(args.out, dpi=100, **({"pil_kwargs": {"quality": 85}} if jpeg else {}))
    print(f"wrote {args.out}")


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    sub = p.add_subparsers(dest="command", required=True)
    c = sub.add_parser("curve", help="RR against the RMSE threshold from eval JSONs")
    c.add_argument("--eval", action="append", required=True, metavar="NAME=JSON")
    c.add_argument("--title", default="registration recall against the threshold")
    c.add_argument("--png", type=Path, required=True)
    m = sub.add_parser("matches", help="matches drawn on a few pairs, stage 1 beside GRIP")
    m.add_argument("--checkpoint", required=True)
    m.add_argument("--bench", required=True)
    m.add_argument("--split", default="test")
    m.add_argument("--pairs", type=int, default=3)
    m.add_argument("--draw", type=int, default=250, help="segments drawn per panel (the best-scored)")
    m.add_argument(
        "--initial-pose-noise",
        default=None,
        metavar="DEG,CM",
        help="stage 2 from the ground truth moved by exactly DEG degrees / CM cm (default: stage 1's T0)",
    )
    m.add_argument(
        "--prior-window",
        default=None,
        metavar="C,F",
        help="stage 2's T0 window (px at 640, as grip eval --prior-window)",
    )
    m.add_argument("--threads", type=int, default=1)
    m.add_argument("--out", type=Path, required=True, help=".png, or .jpg (smaller for photographs)")
    args = p.parse_args(argv)
    if args.command == "curve":
        curves: list[tuple[str, dict[str, float]]] = []
        for item in args.eval:
            name, _, path = item.partition("=")
            for label, curve in curves_of(name, json.loads(Path(path).read_text())):
                if (label, curve) in curves:
                    continue  # the same T0 under another model: drawn once
                curves.append((label, curve))
        plot_curves(curves, args.title, args.png)
        for label, curve in curves:
            print(f"{label}: " + "  ".join(f"{k}:{v:.1f}" for k, v in curve.items()))
        print(f"wrote {args.png}")
    else:
        run_matches(args)
    return 0


if __name__ == "__main__":  # pragma: no cover
    raise SystemExit(main())
