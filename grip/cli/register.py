"""``grip register --image IMG --cloud CLOUD --intrinsics fx,fy,cx,cy [--bundle DIR | --checkpoint CKPT]
[--initial-pose POSE.txt] [--solver {ransac,weighted,opencv}] [--seed K] [--hypotheses K] [--threads T]
[--cloud-up AXIS] [--json OUT] [--viz OUT.png]``: register one image with one point cloud.

- ``--bundle DIR`` (default: the shipped bundle, grip.runtime.bundle.DEFAULT_BUNDLE): the torch-free engine
  (grip.runtime.engine.Registrar);
- ``--checkpoint CKPT``: the torch model of a checkpoint (model.commands_register, imported only then);
- ``--url URL``: a running service (``grip serve``; grip.client, the ``serve`` extra): the files are sent as
  they are, ``--api-key`` (default ``$GRIP_API_KEY``) when the service wants one.

Output: the response JSON (grip.runtime.response, the HTTP API's schema) on stdout without the
per-correspondence arrays, and whole (with ``correspondences``) in ``--json OUT``. A registration that fails
exits 0 with ``"success": false`` and a ``reason``; bad inputs exit 2 with ``grip register: error: <file>
[<field>]: <problem>``.

- ``--image``: PNG / JPEG (grip.io.read_image); ``--cloud``: PLY or ``.npy`` float (N, 3);
- ``--intrinsics``: ``fx,fy,cx,cy`` of the image as given, a JSON object, or a text file with a 3x3 K or
  the four numbers (grip.io.parse_intrinsics);
- ``--initial-pose``: a text file with the 4x4 ``T_camera_from_cloud`` (16 numbers or a JSON 4x4 list):
  stage 2 refines it (stage-2 models only).
"""

from __future__ import annotations

import argparse
import json
import os
import time
from pathlib import Path

import numpy as np

from grip import geometry, io
from grip.errors import GripInputError
from grip.runtime.pipeline import Registration, check_hypotheses
from grip.runtime.response import registration_json

SOLVERS = ("ransac", "weighted", "opencv")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    src = parser.add_mutually_exclusive_group()
    src.add_argument("--bundle", type=Path, default=None,
                     help="ONNX bundle folder (default: the shipped bundle under weights/)")  # fmt: skip
    src.add_argument("--checkpoint", help="stage-1 or stage-2 checkpoint (torch): .safetensors / .json "
                     "card / run folder (best, else last)")  # fmt: skip
    src.add_argument("--url", help="URL of a running GRIP service (grip serve), e.g. http://127.0.0.1:8000")
    parser.add_argument("--image", required=True, help="PNG or JPEG colour image")
    parser.add_argument("--cloud", required=True, help="point cloud: .ply or .npy float (N, 3)")
    parser.add_argument("--intrinsics", required=True, metavar="fx,fy,cx,cy",
                        help="fx,fy,cx,cy of the image, a JSON object or a file with a 3x3 K")  # fmt: skip
    parser.add_argument("--initial-pose", type=Path, default=None, metavar="POSE.txt",
                        help="4x4 T_camera_from_cloud for stage 2 to refine (stage 1 skipped)")  # fmt: skip
    parser.add_argument("--solver", choices=SOLVERS, default=None,
                        help="final PnP solver (default: the model's pnp.method)")  # fmt: skip
    parser.add_argument("--seed", type=int, default=0, help="PnP seed (bundle)")
    parser.add_argument("--hypotheses", type=int, default=1, metavar="K",
                        help="stage 2 at up to K (1..8) distinct stage-1 poses, the best-supported one "
                             "reported (default 1)")  # fmt: skip
    parser.add_argument("--cloud-up", default=None, metavar="AXIS",
                        help="the up direction of the cloud's frame when it is not +z (an axis such as -y, "
                             "or a,b,c): the models were trained on z-up clouds; auto: try the six axes, "
                             "keep the best supported (six times the cost)")  # fmt: skip
    parser.add_argument("--json", type=Path, default=None, help="write the whole response JSON here")
    parser.add_argument("--viz", type=Path, default=None, metavar="OUT.png",
                        help="draw the projected cloud and the correspondences over the image")  # fmt: skip
    parser.add_argument("--threads", type=int, default=None, help="onnxruntime (or torch) intra-op threads")
    parser.add_argument(
        "--api-key", default=None, help="--url: the service's API key (default: $GRIP_API_KEY)"
    )
    parser.add_argument("--timeout", type=float, default=120.0, help="--url: seconds to wait for the answer")


def _remote(args: argparse.Namespace, K: np.ndarray, initial_pose: np.ndarray | None) -> dict:
    """The response of the service at ``args.url`` (grip.client; the files' bytes sent as they are)."""
    from grip.client import Client

    if args.solver == "opencv":
        raise GripInputError("--solver", "the service offers ransac and weighted", field="solver")
    options = {"seed": args.seed, **({"solver": args.solver} if args.solver else {})}
    if args.hypotheses != 1:  # only when asked: a service older than the option refuses unknown options
        options["hypotheses"] = args.hypotheses
    if args.cloud_up is not None:
        options["cloud_up"] = args.cloud_up
    key = args.api_key if args.api_key is not None else os.environ.get("GRIP_API_KEY")
    with Client(args.url, api_key=key, timeout=args.timeout) as client:
        return client.register(Path(args.image), Path(args.cloud), K, initial_pose, **options)


def run(args: argparse.Namespace) -> int:
    t = time.perf_counter()
    check_hypotheses(args.hypotheses, "--hypotheses")
    if args.cloud_up is not None:
        geometry.up_candidates(args.cloud_up, "--cloud-up")
    K = io.parse_intrinsics(args.intrinsics, "--intrinsics")
    initial_pose = None if args.initial_pose is None else io.read_pose(args.initial_pose, "initial pose")
    rgb = cloud = None
    if args.url is not None:
        response = _remote(args, K, initial_pose)
    else:
        rgb = io.read_image(args.image)
        cloud = io.read_cloud(args.cloud)
        decode_ms = 1000.0 * (time.perf_counter() - t)
        reg = _local(args, rgb, cloud, K, initial_pose)
        timings = {"decode": decode_ms, "total": 1000.0 * (time.perf_counter() - t)}
        response = registration_json(reg, extra_timings=timings)
    if args.json is not None:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(response, indent=1))
    if args.viz is not None:
        from grip.viz import draw_response

        rgb = io.read_image(args.image) if rgb is None else rgb
        cloud = io.read_cloud(args.cloud) if cloud is None else cloud
        args.viz.parent.mkdir(parents=True, exist_ok=True)
        io.write_image(args.viz, draw_response(rgb, response, cloud, K))
    print(json.dumps({k: v for k, v in response.items() if k != "correspondences"}, indent=1))
    return 0


def _local(args: argparse.Namespace, rgb: np.ndarray, cloud: np.ndarray, K: np.ndarray,
           initial_pose: np.ndarray | None) -> Registration:  # fmt: skip
    """The registration with ``--checkpoint`` (torch) or ``--bundle`` (the engine)."""
    if args.checkpoint is not None:
        from model.commands_register import registration_with_checkpoint  # the one reach into model/

        return registration_with_checkpoint(args.checkpoint, rgb, cloud, K, initial_pose=initial_pose,
                                            solver=args.solver, cloud_source=args.cloud,
                                            threads=args.threads, hypotheses=args.hypotheses,
                                            cloud_up=args.cloud_up)  # fmt: skip
    from grip.runtime.engine import Registrar

    registrar = Registrar(args.bundle, intra_op_threads=args.threads)
    if initial_pose is not None and registrar.stages != 2:
        raise GripInputError("--initial-pose", "stage 1 does not take an initial pose: it needs a "
                             "stage-2 bundle", field="stage")  # fmt: skip
    return registrar.register(rgb, cloud, K, initial_pose, solver=args.solver, seed=args.seed,
                              source=args.cloud, hypotheses=args.hypotheses,
                              cloud_up=args.cloud_up)  # fmt: skip
