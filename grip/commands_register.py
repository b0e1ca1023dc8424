"""``grip register --image IMG --cloud CLOUD --intrinsics fx,fy,cx,cy [--bundle DIR | --checkpoint CKPT]
[--initial-pose POSE.txt] [--solver {ransac,weighted,opencv}] [--seed K] [--threads T] [--json OUT]
[--viz OUT.png]``: register one image with one point cloud.

- ``--bundle DIR`` (default: the shipped bundle, grip.bundle.DEFAULT_BUNDLE): the torch-free engine
  (grip.engine.Registrar);
- ``--checkpoint CKPT``: the torch model of a checkpoint (model.commands_register, imported only then);
- ``--url``: a running service (not available yet).

Output: the response JSON (grip.response, the HTTP API's schema) on stdout without the per-correspondence
arrays, and whole (with ``correspondences``) in ``--json OUT``. A registration that fails exits 0 with
``"success": false`` and a ``reason``; bad inputs exit 2 with ``grip register: error: <file> [<field>]:
<problem>``.

- ``--image``: PNG / JPEG (grip.io.read_image); ``--cloud``: PLY or ``.npy`` float (N, 3);
- ``--intrinsics``: ``fx,fy,cx,cy`` of the image as given, a JSON object, or a text file with a 3x3 K or
  the four numbers (grip.io.parse_intrinsics);
- ``--initial-pose``: a text file with the 4x4 ``T_camera_from_cloud`` (16 numbers or a JSON 4x4 list):
  stage 2 refines it (stage-2 models only).
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np

from grip import io
from grip.errors import GripInputError
from grip.response import registration_json

SOLVERS = ("ransac", "weighted", "opencv")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    src = parser.add_mutually_exclusive_group()
    src.add_argument("--bundle", type=Path, default=None,
                     help="ONNX bundle folder (default: the shipped bundle under weights/)")  # fmt: skip
    src.add_argument("--checkpoint", help="stage-1 or stage-2 checkpoint (torch): .safetensors / .json "
                     "card / run folder (best, else last)")  # fmt: skip
    src.add_argument("--url", help="URL of a running GRIP service (not available yet)")
    parser.add_argument("--image", required=True, help="PNG or JPEG colour image")
    parser.add_argument("--cloud", required=True, help="point cloud: .ply or .npy float (N, 3)")
    parser.add_argument("--intrinsics", required=True, metavar="fx,fy,cx,cy",
                        help="fx,fy,cx,cy of the image, a JSON object or a file with a 3x3 K")  # fmt: skip
    parser.add_argument("--initial-pose", type=Path, default=None, metavar="POSE.txt",
                        help="4x4 T_camera_from_cloud for stage 2 to refine (stage 1 skipped)")  # fmt: skip
    parser.add_argument("--solver", choices=SOLVERS, default=None,
                        help="final PnP solver (default: the model's pnp.method)")  # fmt: skip
    parser.add_argument("--seed", type=int, default=0, help="PnP seed (bundle)")
    parser.add_argument("--json", type=Path, default=None, help="write the whole response JSON here")
    parser.add_argument("--viz", type=Path, default=None, metavar="OUT.png",
                        help="draw the projected cloud and the correspondences over the image")  # fmt: skip
    parser.add_argument("--threads", type=int, default=None, help="onnxruntime (or torch) intra-op threads")


def run(args: argparse.Namespace) -> int:
    if args.url is not None:
        raise GripInputError("--url", "the HTTP client is not available yet: register with --bundle DIR",
                             code="not_available")  # fmt: skip
    t = time.perf_counter()
    rgb = io.read_image(args.image)
    cloud = io.read_cloud(args.cloud)
    K = io.parse_intrinsics(args.intrinsics, "--intrinsics")
    initial_pose = None if args.initial_pose is None else io.read_pose(args.initial_pose, "initial pose")
    decode_ms = 1000.0 * (time.perf_counter() - t)
    if args.checkpoint is not None:
        from model.commands_register import registration_with_checkpoint  # the one reach into model/

        reg = registration_with_checkpoint(args.checkpoint, rgb, cloud, K, initial_pose=initial_pose,
                                           solver=args.solver, cloud_source=args.cloud,
                                           threads=args.threads)  # fmt: skip
    else:
        from grip.engine import Registrar

        registrar = Registrar(args.bundle, intra_op_threads=args.threads)
        if initial_pose is not None and registrar.stages != 2:
            raise GripInputError("--initial-pose", "stage 1 does not take an initial pose: it needs a "
                                 "stage-2 bundle", field="stage")  # fmt: skip
        reg = registrar.register(rgb, cloud, K, initial_pose, solver=args.solver, seed=args.seed,
                                 source=args.cloud)  # fmt: skip
    timings = {"decode": decode_ms, "total": 1000.0 * (time.perf_counter() - t)}
    response = registration_json(reg, extra_timings=timings)
    if args.json is not None:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(response, indent=1))
    if args.viz is not None:
        from grip.viz import draw_registration

        c = response["correspondences"]
        T = reg.T_camera_from_cloud
        picture = draw_registration(rgb, np.reshape(c["pixels"], (-1, 2)), np.asarray(c["inlier"], bool),
                                    cloud, K, T)  # fmt: skip
        args.viz.parent.mkdir(parents=True, exist_ok=True)
        io.write_image(args.viz, picture)
    print(json.dumps({k: v for k, v in response.items() if k != "correspondences"}, indent=1))
    return 0
