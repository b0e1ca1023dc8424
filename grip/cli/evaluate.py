"""``grip eval (--checkpoint CKPT | --bundle DIR) --bench BENCH [--split test] [--stage {1,2}]
[--solver {ransac,weighted,opencv}] [--initial-pose-noise DEG,CM] [--json OUT]``: per-scene IR / FMR / RR /
RRE / RTE (PROTOCOL §3) and the eval JSON of DESIGN §5.

``--bundle`` runs the torch-free engine (grip.runtime.engine.Registrar) on every pair with the benchmark
protocol's depth masks (grip.runtime.preprocess.depth_masks); ``--checkpoint`` runs the torch model
(model.commands_eval, imported only then). Both read the pairs, preprocess, match and solve with the same grip
code, so the two agree up to the graphs' float error. A stage-2 model's default ``--stage 2`` reports the
refined results (T0 from its stage 1), ``--stage 1`` stage 1's own. ``--initial-pose-noise DEG,CM`` starts
stage 2 from the ground truth moved by a rotation of exactly DEG degrees (random axis through the cloud
centre) and a translation of exactly CM cm (random direction), seeded per pair by (``--noise-seed``, pair
index), instead of stage 1's T0 (the robustness curve).

Stage 2 also reports its T0 beside its own result (:func:`add_t0`): per pair ``"T0": {"rmse", "registered",
"RRE", "RTE", "num_inliers"}`` (T0's PnP inliers on stage 2's correspondences) and ``"kept_initial_pose"``,
and a top-level ``"T0": {"mean": {"RR", "RRE", "RTE", "RRE_median", "RTE_median", "pairs", "kept"},
"scenes": {name: {"RR", "pairs"}}, "rr_curve": {"2": rr, ...}}`` with a T0 row in the printed table (the
DESIGN §5 keys are unchanged). T0 is the pose stage 2 starts from: stage 1's PnP pose (None when it
failed: not registered), or the ``--initial-pose-noise`` pose.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

from grip.errors import GripInputError
from grip.runtime.evaluation import (
    SOLVERS,
    add_t0,
    hypotheses_used,
    initial_pose_config,
    parse_noise,
    parse_prior_window,
    parse_scenes,
    primary_t0_inliers,
    prior_window_config,
    report,
    select_pairs,
    t0_pair,
)
from grip.runtime.matching import check_guided_screen, format_guided, parse_guided
from grip.runtime.pipeline import check_hypotheses


def add_arguments(parser: argparse.ArgumentParser) -> None:
    src = parser.add_mutually_exclusive_group(required=True)
    src.add_argument("--checkpoint", help="stage-1 or stage-2 checkpoint (torch): .safetensors / .json "
                     "card / run folder (best, else last)")  # fmt: skip
    src.add_argument("--bundle", type=Path, help="ONNX bundle folder (the torch-free engine)")
    parser.add_argument("--bench", type=Path, required=True)
    parser.add_argument("--split", default="test")
    parser.add_argument("--stage", type=int, choices=(1, 2), default=None,
                        help="which stage's results (default: the model's; 1 on a stage-2 model: its "
                             "stage 1)")  # fmt: skip
    parser.add_argument("--solver", choices=sorted(SOLVERS), default="ransac")
    parser.add_argument("--initial-pose-noise", default=None, metavar="DEG,CM",
                        help="stage 2 only: start from the ground truth rotated by DEG degrees and moved by "
                             "CM cm instead of stage 1's T0")  # fmt: skip
    parser.add_argument("--noise-seed", type=int, default=0,
                        help="seed of --initial-pose-noise (pair i draws from (seed, i))")  # fmt: skip
    parser.add_argument("--json", type=Path, default=None, help="write the eval JSON here")
    parser.add_argument("--scenes", default=None, metavar="A,B,...",
                        help="only the pairs of these scenes (applied before --limit / --shard)")  # fmt: skip
    parser.add_argument("--limit", type=int, default=None, help="evaluate only the first N pairs")
    parser.add_argument("--shard", default=None, metavar="I/N",
                        help="evaluate pairs i with i %% N == I (merge the JSONs with "
                             "`python -m model.commands_eval OUT.json IN.json...`)")  # fmt: skip
    parser.add_argument("--no-depth-mask", action="store_true",
                        help="do not mask image patches without sensor depth at matching (default: masked, "
                             "as the peers evaluate)")  # fmt: skip
    parser.add_argument("--no-t0-hypothesis", action="store_true",
                        help="stage 2: do not score T0 as a RANSAC hypothesis (the paper's PnP)")  # fmt: skip
    parser.add_argument("--no-keep-t0", action="store_true",
                        help="stage 2: report the refined pose even when T0 has more inlier support "
                             "(pose.keep_t0 false)")  # fmt: skip
    parser.add_argument("--prior-window", default=None, metavar="C,F",
                        help="stage 2: match only near T0's projections: patch / node pairs within C px and "
                             "pixel / point pairs within F px (pixels at the pose's reference width; "
                             "'none': that level unwindowed; default: matching.prior_radius_*)")  # fmt: skip
    parser.add_argument("--guided", default=None, metavar="C:F/C:F",
                        help="stage 1's guided passes: match again near where its pose projects the cloud, "
                             "patch / node pairs within C px and pixel / point pairs within F px, once per "
                             "pass ('none': that level unwindowed; 'off': no pass; default: "
                             "matching.guided)")  # fmt: skip
    parser.add_argument("--guided-starts", type=int, default=None, metavar="K",
                        help="run the guided passes from up to K (1..8) stage-1 poses, the one with the "
                             "most unguided support reported (default: matching.guided_starts)")  # fmt: skip
    parser.add_argument("--guided-screen", type=int, default=None, metavar="D",
                        help="with several starts: each runs the first D guided passes, the best-supported "
                             "one the rest (0: all; default: matching.guided_screen)")  # fmt: skip
    parser.add_argument("--hypotheses", type=int, default=1, metavar="K",
                        help="stage 2 at up to K (1..8) distinct stage-1 poses, the best-supported one "
                             "reported (default 1)")  # fmt: skip
    parser.add_argument("--cloud-up", default=None, metavar="AXIS",
                        help="the up direction of the benchmark's cloud frames when it is not +z (an "
                             "axis such as -y, or a,b,c): every cloud and its ground truth turned to stand "
                             "z-up, as the engine's cloud_up option does")  # fmt: skip
    parser.add_argument("--threads", type=int, default=None, help="onnxruntime (or torch) intra-op threads")


def run(args: argparse.Namespace) -> int:
    if args.checkpoint is not None:
        from model.commands_eval import run_checkpoint  # the one reach into model/

        return int(run_checkpoint(args) or 0)
    return run_bundle(args)


def _relative(path: Path, root: Path) -> str:
    try:
        return str(Path(path).relative_to(root))
    except ValueError:
        return str(path)


def bundle_pair(
    registrar: Any, pair: Any, bench: Path, *, stage: int, solver: str = "ransac", depth_mask: bool = True,
    noise: tuple[float, float] | None = None, noise_seed: tuple[int, int] = (0, 0), hypotheses: int = 1,
) -> tuple[Any, Any, Any, np.ndarray | None]:  # fmt: skip
    """One benchmark pair through the engine as ``grip eval --bundle`` scores it -> (its PairResult
    (grip.metrics.evaluate_pair), the Registration, the Prepared inputs, the initial pose). ``noise``
    (deg, cm): stage 2 starts from the ground truth moved by exactly that about the centre of the evaluation
    points, drawn from ``noise_seed`` (the noise seed, the pair's index)."""
    from grip import metrics
    from grip.runtime import preprocess
    from grip.runtime.pipeline import perturbed_pose

    rgb, depth, cloud = pair.read_image(), pair.read_depth(max_depth=preprocess.MAX_DEPTH), pair.read_cloud()
    prep = preprocess.prepare(
        rgb, cloud, pair.K, registrar.spec, source=str(pair.cloud), workers=registrar.workers
    )
    masks = {}
    if depth_mask:
        _, patch_mask, pixel_mask = preprocess.depth_masks(depth, registrar.spec)
        masks = {"img_patch_mask": patch_mask, "img_pixel_mask": pixel_mask}
    T_init = None
    if noise is not None:
        pts = prep.eval_points
        centre = pts.mean(axis=0) if len(pts) else np.zeros(3)
        rng = np.random.default_rng(list(noise_seed))
        T_init = perturbed_pose(pair.T_camera_from_cloud, centre, rng, *noise, exact=True)
    reg = registrar.register_prepared(prep, T_init, solver=solver, stage=stage, hypotheses=hypotheses,
                                      **masks)  # fmt: skip
    final = reg.final
    names = (pair.scene, _relative(pair.image, bench), _relative(pair.cloud, bench))
    result = metrics.evaluate_pair(*names, final.pixels, final.points, depth, pair.K,
                                   pair.T_camera_from_cloud, final.T_camera_from_cloud,
                                   prep.eval_points)  # fmt: skip
    return result, reg, prep, T_init


def run_bundle(args: argparse.Namespace) -> int:
    """``grip eval --bundle``: the engine on every pair of the split (module doc)."""
    from tqdm import tqdm

    from grip import metrics
    from grip.data.benchmark import load_pairs, up_pairs
    from grip.runtime.engine import Registrar

    noise = parse_noise(args.initial_pose_noise)
    check_hypotheses(args.hypotheses, "--hypotheses")
    registrar = Registrar(args.bundle, intra_op_threads=args.threads)
    spec = registrar.spec
    if args.no_t0_hypothesis:
        registrar.replace_pose_settings(t0_hypothesis=False)
    if args.no_keep_t0:
        registrar.replace_pose_settings(keep_t0=False)
    window = parse_prior_window(args.prior_window)
    if window is not None:
        registrar.replace_matching_settings(**window)
    if args.guided is not None:
        registrar.replace_matching_settings(guided=parse_guided(args.guided, "--guided"))
    if args.guided_starts is not None:
        check_hypotheses(args.guided_starts, "--guided-starts")  # the same range, 1..8
        registrar.replace_matching_settings(guided_starts=args.guided_starts)
    if args.guided_screen is not None:
        registrar.replace_matching_settings(
            guided_screen=check_guided_screen(args.guided_screen, "--guided-screen")
        )
    spec = registrar.spec
    stage = registrar.stages if args.stage is None else args.stage
    if stage > registrar.stages:
        raise GripInputError(str(args.bundle), f"--stage {stage} asked of a stage-{registrar.stages} bundle",
                             field="stage")  # fmt: skip
    if noise is not None and stage != 2:
        raise GripInputError("--initial-pose-noise", "perturbs stage 2's initial pose: it needs a stage-2 "
                             "bundle and --stage 2")  # fmt: skip
    pairs = up_pairs(load_pairs(args.bench, args.split), args.cloud_up)
    scenes = parse_scenes(args.scenes)
    indices = select_pairs([p.scene for p in pairs], scenes, args.limit, args.shard)
    depth_mask = not args.no_depth_mask
    results, init_rmse, t0_entries = [], [], []
    t0 = time.time()
    for i in tqdm(indices, desc=f"eval {args.split}", file=sys.stderr, disable=None, mininterval=5.0):
        result, reg, prep, T_init = bundle_pair(
            registrar, pairs[i], Path(args.bench), stage=stage, solver=args.solver, depth_mask=depth_mask,
            noise=noise, noise_seed=(args.noise_seed, i), hypotheses=args.hypotheses,
        )  # fmt: skip
        results.append(result)
        if T_init is not None:
            init_rmse.append(
                metrics.registration_rmse(prep.eval_points, pairs[i].T_camera_from_cloud, T_init)
            )
        if stage == 2:
            T0 = T_init if T_init is not None else reg.stage1.T_camera_from_cloud
            t0_entries.append(t0_pair(pairs[i].scene, pairs[i].T_camera_from_cloud, T0, prep.eval_points,
                                      primary_t0_inliers(reg), reg.kept_initial_pose,
                                      hypotheses_used(reg)))  # fmt: skip
    model = registrar.model
    summary = metrics.aggregate(results, config={
        "bundle": str(args.bundle), "model": model["name"], "model_version": model["version"], "stage": stage,
        "checkpoint_stage": registrar.stages,
        "initial_pose": initial_pose_config(noise, args.noise_seed, init_rmse) if stage == 2 else None,
        "split": args.split, "bench": str(args.bench), "solver": args.solver, "depth_mask": depth_mask,
        "t0_hypothesis": stage == 2 and spec.pose.t0_hypothesis, "keep_t0": stage == 2 and spec.pose.keep_t0,
        "hypotheses": args.hypotheses if stage == 2 else None, "pairs_evaluated": len(indices),
        "prior_window": prior_window_config(spec.matching) if stage == 2 else None,
        "guided": format_guided(spec.matching.guided), "guided_starts": spec.matching.guided_starts,
        "guided_screen": spec.matching.guided_screen, "cloud_up": args.cloud_up,
        "seconds": round(time.time() - t0, 2), "shard": args.shard, "scenes": scenes, "limit": args.limit,
    })  # fmt: skip
    if stage == 2:
        add_t0(summary, t0_entries)
    report(summary, args.json)
    return 0
