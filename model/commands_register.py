"""``grip register --checkpoint CKPT --image IMG --cloud CLOUD --intrinsics fx,fy,cx,cy [--initial-pose POSE]
[--solver {ransac,weighted,opencv}] [--json OUT] [--viz OUT.png]``: register one image with one point cloud.

The torch model of a checkpoint runs stage 1 and, for a stage-2 checkpoint, stage 2 at stage 1's pose (or at
``--initial-pose``: stage 1's matching and PnP are skipped). Output: the response JSON of the HTTP API
(DESIGN §5: ``success``, ``pose``, ``num_correspondences``, ``num_inliers``, ``correspondences``, ``stage1``,
``timings_ms``, ``model``; ``reason`` when it failed) on stdout without the per-correspondence arrays, and
whole (with ``correspondences``: ``pixels``, ``points``, ``scores``, ``inlier``) in ``--json OUT``. A
registration that fails still exits 0 with ``"success": false``; bad inputs exit 2 with
``grip register: error: <file> [<field>]: <problem>``.

- ``--image``: PNG / JPEG (grip.io.read_image); ``--cloud``: PLY or ``.npy`` float (N, 3)
  (grip.io.read_cloud);
- ``--intrinsics``: ``fx,fy,cx,cy`` of the image as given, ``{"fx": .., "fy": .., "cx": .., "cy": ..}``, or
  a text file with a 3x3 K (camera-intrinsics.txt) or the four numbers (grip.io.parse_intrinsics);
- ``--initial-pose``: a text file with the 4x4 ``T_camera_from_cloud`` (16 numbers, or a JSON 4x4 list);
  stage-2 checkpoints only;
- ``--bundle`` / ``--url`` (the ONNX engine, the HTTP service) are accepted but not available yet.

Nothing here imports torch until a checkpoint is run (``--bundle`` errors need no train extra).
"""

from __future__ import annotations

import argparse
import hashlib
import json
import time
from pathlib import Path
from typing import Any

import numpy as np

from grip import geometry, io
from grip.errors import GripInputError

SOLVERS = {"ransac": "score_ransac", "weighted": "weighted", "opencv": "opencv"}


def add_arguments(parser: argparse.ArgumentParser) -> None:
    src = parser.add_mutually_exclusive_group()
    src.add_argument("--checkpoint", help="stage-1 or stage-2 checkpoint: .safetensors / .json card / run "
                     "folder (best, else last)")  # fmt: skip
    src.add_argument("--bundle", help="ONNX bundle folder (not available yet)")
    src.add_argument("--url", help="URL of a running GRIP service (not available yet)")
    parser.add_argument("--image", required=True, help="PNG or JPEG colour image")
    parser.add_argument("--cloud", required=True, help="point cloud: .ply or .npy float (N, 3)")
    parser.add_argument("--intrinsics", required=True, metavar="fx,fy,cx,cy",
                        help="fx,fy,cx,cy of the image, a JSON object or a file with a 3x3 K")  # fmt: skip
    parser.add_argument("--initial-pose", type=Path, default=None, metavar="POSE.txt",
                        help="4x4 T_camera_from_cloud for stage 2 to refine (stage 1 skipped)")  # fmt: skip
    parser.add_argument("--solver", choices=sorted(SOLVERS), default=None,
                        help="final PnP solver (default: the checkpoint config's pnp.method)")  # fmt: skip
    parser.add_argument("--json", type=Path, default=None, help="write the whole response JSON here")
    parser.add_argument("--viz", type=Path, default=None, metavar="OUT.png",
                        help="draw the projected cloud and the correspondences over the image")  # fmt: skip
    parser.add_argument("--threads", type=int, default=None, help="torch intra-op threads")


# ----------------------------------------------------------------------------- the response
def pose_json(T: np.ndarray | None) -> dict[str, Any] | None:
    """The HTTP API's pose object of a 4x4 ``T_camera_from_cloud`` (None -> None)."""
    if T is None:
        return None
    T = np.asarray(T, np.float64)
    return {
        "T_camera_from_cloud": T.tolist(),
        "rotation": T[:3, :3].tolist(),
        "translation": T[:3, 3].tolist(),
        "quaternion_wxyz": geometry.matrix_to_quaternion(T[:3, :3]).tolist(),
    }


def model_json(card: dict[str, Any], weights: Path | None, name: str) -> dict[str, Any]:
    """{"name", "version", "sha256", "stage"} of a checkpoint (sha256: a published card's, else computed)."""
    sha = card.get("sha256")
    if sha is None and weights is not None and weights.is_file():
        sha = hashlib.sha256(weights.read_bytes()).hexdigest()
    stage = int(card.get("stage", 1))
    version = card.get("version") or f"stage{stage}-step{card.get('step')}"
    return {"name": name, "version": str(version), "sha256": sha, "stage": stage}


def _summary(reg: Any) -> dict[str, Any]:
    return {
        "pose": pose_json(reg.T_camera_from_cloud),
        "num_correspondences": int(len(reg.scores)),
        "num_inliers": int(reg.num_inliers),
    }


def register_with_checkpoint(
    checkpoint: str | Path,
    rgb: np.ndarray,
    cloud: np.ndarray,
    K: np.ndarray,
    *,
    initial_pose: np.ndarray | None = None,
    solver: str | None = None,
    cloud_source: str = "cloud",
) -> dict[str, Any]:
    """Load ``checkpoint`` (stage 1 or 2) and register ``rgb`` (H,W,3) uint8 with ``cloud`` (N,3) given
    ``K`` (3,3) -> the response dict of the HTTP API (with ``correspondences``; ``timings_ms`` without
    ``decode`` / ``total``, which the caller owns). ``solver``: ransac / weighted / opencv (None: the
    config's)."""
    from model.inference import checkpoint_paths, checkpoint_stage, register_sample, sample_from_arrays
    from model.inference_stage2 import load_any_checkpoint, register_sample_stage2

    net, cfg, card = load_any_checkpoint(checkpoint)
    stage = checkpoint_stage(card)
    if initial_pose is not None and stage != 2:
        raise GripInputError("--initial-pose", "stage 1 does not take an initial pose: it needs a stage-2 "
                             "checkpoint", field="stage")  # fmt: skip
    method = None if solver is None else SOLVERS[solver]
    t = time.perf_counter()
    sample = sample_from_arrays(rgb, cloud, K, cfg, source=cloud_source)
    preprocess_ms = 1000.0 * (time.perf_counter() - t)
    stage1 = None
    if stage == 2:
        reg2 = register_sample_stage2(net, sample, cfg, initial_pose=initial_pose, method=method,
                                      use_depth_mask=False)  # fmt: skip
        final, timings = reg2.final, dict(reg2.timings_ms)
        if reg2.stage1 is not None:
            stage1 = _summary(reg2.stage1)
        reason = final.reason if reg2.refined else f"stage 1 found no initial pose: {final.reason}"
    else:
        t = time.perf_counter()
        final = register_sample(net, sample, cfg, method=method, use_depth_mask=False)
        stage1_ms = 1000.0 * (time.perf_counter() - t) - final.pose_ms
        timings = {"stage1": stage1_ms, "stage2": None, "pose": final.pose_ms}
        stage1, reason = _summary(final), final.reason
    inliers = final.inliers if final.inliers is not None else np.zeros(len(final.scores), bool)
    timings_ms = {"decode": None, "preprocess": preprocess_ms, "stage1": timings["stage1"], "splat": None,
                  "stage2": timings["stage2"], "pose": timings["pose"], "total": None}  # fmt: skip
    response: dict[str, Any] = {
        "success": final.T_camera_from_cloud is not None,
        **_summary(final),
        "correspondences": {
            "pixels": np.asarray(final.pixels, np.float64).tolist(),
            "points": np.asarray(final.points, np.float64).tolist(),
            "scores": np.asarray(final.scores, np.float64).tolist(),
            "inlier": np.asarray(inliers, bool).tolist(),
        },
        "stage1": stage1,
        "timings_ms": {k: None if v is None else round(float(v), 3) for k, v in timings_ms.items()},
        "model": model_json(card, checkpoint_paths(checkpoint)[0], cfg.name),
    }
    if not response["success"]:
        response["reason"] = reason
    return response


# ----------------------------------------------------------------------------- the command
def run(args: argparse.Namespace) -> int:
    for option, value in (("--bundle", args.bundle), ("--url", args.url)):
        if value is not None:
            raise GripInputError(option, "the ONNX engine and the HTTP client are not available yet: "
                                 "register with --checkpoint CKPT", code="not_available")  # fmt: skip
    if args.checkpoint is None:
        raise GripInputError("--checkpoint", "no model given (no ONNX bundle is shipped yet): pass "
                             "--checkpoint CKPT", code="not_available")  # fmt: skip
    t = time.perf_counter()
    rgb = io.read_image(args.image)
    cloud = io.read_cloud(args.cloud)
    K = io.parse_intrinsics(args.intrinsics, "--intrinsics")
    initial_pose = None if args.initial_pose is None else io.read_pose(args.initial_pose, "initial pose")
    decode_ms = 1000.0 * (time.perf_counter() - t)
    import torch

    if args.threads:
        torch.set_num_threads(args.threads)
    response = register_with_checkpoint(
        args.checkpoint, rgb, cloud, K, initial_pose=initial_pose, solver=args.solver, cloud_source=args.cloud
    )
    timings = response["timings_ms"]
    timings["decode"] = round(decode_ms, 3)
    timings["total"] = round(1000.0 * (time.perf_counter() - t), 3)
    if args.json is not None:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(response, indent=1))
    if args.viz is not None:
        from grip.viz import draw_registration

        c = response["correspondences"]
        T = response["pose"]["T_camera_from_cloud"] if response["success"] else None
        picture = draw_registration(rgb, np.reshape(c["pixels"], (-1, 2)), np.asarray(c["inlier"], bool),
                                    cloud, K, None if T is None else np.asarray(T))  # fmt: skip
        args.viz.parent.mkdir(parents=True, exist_ok=True)
        io.write_image(args.viz, picture)
    print(json.dumps({k: v for k, v in response.items() if k != "correspondences"}, indent=1))
    return 0
