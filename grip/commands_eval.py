"""``grip eval (--checkpoint CKPT | --bundle DIR) --bench BENCH [--split test] [--stage {1,2}]
[--solver {ransac,weighted,opencv}] [--initial-pose-noise DEG,CM] [--json OUT]``: per-scene IR / FMR / RR /
RRE / RTE (PROTOCOL §3) and the eval JSON of DESIGN §5.

``--bundle`` runs the torch-free engine (grip.engine.Registrar) on every pair with the benchmark protocol's
depth masks (grip.preprocess.depth_masks); ``--checkpoint`` runs the torch model (model.commands_eval,
imported only then). Both read the pairs, preprocess, match and solve with the same grip code, so the two
agree up to the graphs' float error. A stage-2 model's default ``--stage 2`` reports the refined results
(T0 from its stage 1), ``--stage 1`` stage 1's own. ``--initial-pose-noise DEG,CM`` starts stage 2 from
the ground truth moved by a rotation of exactly DEG degrees (random axis through the cloud centre) and a
translation of exactly CM cm (random direction), seeded per pair by (``--noise-seed``, pair index), instead
of stage 1's T0 (the robustness curve).

Stage 2 also reports its T0 beside its own result (:func:`add_t0`): per pair ``"T0": {"rmse", "registered",
"RRE", "RTE", "num_inliers"}`` (T0's PnP inliers on stage 2's correspondences) and ``"kept_initial_pose"``,
and a top-level ``"T0": {"mean": {"RR", "RRE", "RTE", "RRE_median", "RTE_median", "pairs", "kept"},
"scenes": {name: {"RR", "pairs"}}, "rr_curve": {"2": rr, ...}}`` with a T0 row in the printed table (the
DESIGN §5 keys are unchanged). T0 is the pose stage 2 starts from: stage 1's PnP pose (None when it
failed: not registered), or the ``--initial-pose-noise`` pose.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

from grip.errors import GripInputError
from grip.pipeline import check_hypotheses

SOLVERS = {"ransac": "score_ransac", "weighted": "weighted", "opencv": "opencv"}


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
    parser.add_argument("--hypotheses", type=int, default=1, metavar="K",
                        help="stage 2 at up to K (1..8) distinct stage-1 poses, the best-supported one "
                             "reported (default 1)")  # fmt: skip
    parser.add_argument("--threads", type=int, default=None, help="onnxruntime (or torch) intra-op threads")


def parse_prior_window(text: str | None) -> dict[str, float | None] | None:
    """``--prior-window C,F`` -> {"prior_radius_c": C, "prior_radius_f": F} ('none': None), None if absent."""
    if text is None:
        return None
    parts = [p.strip().lower() for p in text.split(",")]
    try:
        if len(parts) != 2:
            raise ValueError
        radii = [None if p == "none" else float(p) for p in parts]
    except ValueError:
        raise GripInputError("--prior-window", f"expected C,F (pixels or 'none'), got {text!r}") from None
    if any(r is not None and not r > 0 for r in radii):
        raise GripInputError("--prior-window", f"radii must be > 0, got {text!r}")
    return {"prior_radius_c": radii[0], "prior_radius_f": radii[1]}


def prior_window_config(matching: Any) -> list[float | None] | None:
    """[C, F] of the eval's T0 window for its JSON config (None: global matching)."""
    radii = [matching.prior_radius_c, matching.prior_radius_f]
    return None if radii == [None, None] else radii


def parse_noise(text: str | None) -> tuple[float, float] | None:
    """``"DEG,CM"`` -> (degrees, metres), both finite and >= 0; None -> None."""
    if text is None:
        return None
    try:
        deg, cm = (float(x) for x in text.split(","))
    except ValueError:
        raise GripInputError("--initial-pose-noise", f"expected DEG,CM (e.g. 10,20), got {text!r}",
                             field="values") from None  # fmt: skip
    if not (0.0 <= deg < float("inf") and 0.0 <= cm < float("inf")):
        raise GripInputError("--initial-pose-noise", f"DEG and CM must be finite and >= 0, got {text!r}",
                             field="values")  # fmt: skip
    return deg, cm / 100.0


def pair_indices(n: int, shard: str | None) -> list[int]:
    """range(n), or the pairs i with i % N == I of ``shard`` "I/N"."""
    indices = list(range(n))
    if shard:
        try:
            i, count = (int(x) for x in shard.split("/"))
        except ValueError:
            raise GripInputError("--shard", f"expected I/N, got {shard!r}") from None
        indices = indices[i::count]
    return indices


def initial_pose_config(noise: tuple[float, float] | None, seed: int, init_rmse: list[float]) -> Any:
    """The eval JSON's ``config.initial_pose`` of stage 2: "stage1", or the ground-truth noise and how many of
    those T0 were already registered."""
    from grip import metrics

    if noise is None:
        return "stage1"
    return {
        "source": "ground_truth_noise", "rotation_deg": noise[0], "translation_cm": 100.0 * noise[1],
        "seed": seed,
        # share of pairs whose initial pose is already registered (RMSE < RR threshold), over pairs
        "registered_percent": 100.0 * float(np.mean(np.asarray(init_rmse) < metrics.RR_THRESHOLD)),
        "median_rmse_m": float(np.median(init_rmse)),
    }  # fmt: skip


def t0_pair(
    scene: str, T_gt: np.ndarray, T0: np.ndarray | None, eval_points: np.ndarray,
    num_inliers: int | None = None, kept: bool = False, hypotheses: tuple[int, int] = (1, 0),
) -> dict[str, Any]:  # fmt: skip
    """The per-pair ``T0`` entry of a stage-2 eval: T0 (4, 4) or None against the ground truth (4, 4) on the
    RMSE points (N, 3) -> {"rmse" (null: no T0), "registered", "RRE", "RTE", "num_inliers"}; the scene and
    ``kept`` / ``hypotheses`` ((refined, chosen) T0 hypotheses of stage 2; 0 refined: stage 2 did not run)
    ride along for :func:`add_t0`."""
    from grip import metrics

    n = None if num_inliers is None else int(num_inliers)
    out: dict[str, Any] = {"scene": scene, "rmse": None, "registered": False, "RRE": None, "RTE": None,
                           "num_inliers": n, "kept": bool(kept),
                           "hypotheses": [int(h) for h in hypotheses]}  # fmt: skip
    if T0 is not None and np.all(np.isfinite(T0)):
        T0, T_gt = np.asarray(T0, np.float64), np.asarray(T_gt, np.float64)
        rmse = metrics.registration_rmse(eval_points, T_gt, T0)
        out.update(rmse=float(rmse), registered=bool(rmse < metrics.RR_THRESHOLD),
                   RRE=metrics.rotation_error_deg(T_gt[:3, :3], T0[:3, :3]),
                   RTE=metrics.translation_error(T_gt[:3, 3], T0[:3, 3]))  # fmt: skip
    return out


def primary_t0_inliers(reg: Any) -> int | None:
    """The inliers of stage 2's first T0 (stage 1's pose / the initial pose) on the correspondences stage 2
    found from it; None when stage 2 did not run."""
    if not reg.refined:
        return None
    runs = getattr(reg, "runs", None) or [reg.final]
    return runs[0].initial_pose_inliers


def hypotheses_used(reg: Any) -> tuple[int, int]:
    """(T0 hypotheses stage 2 refined, the index of the reported one) of a registration."""
    runs = getattr(reg, "runs", None) or []
    return len(runs), int(getattr(reg, "chosen_hypothesis", 0))


def t0_summary(entries: list[dict[str, Any]]) -> dict[str, Any]:
    """{"mean", "scenes", "rr_curve"} of T0 from :func:`t0_pair` entries (the stage-2 metrics' protocol: RR
    per scene, then the mean over scenes; RRE / RTE over the registered T0)."""
    from grip import metrics

    results = [metrics.PairResult(e["scene"], "", "", 0, 0.0, math.inf if e["rmse"] is None else e["rmse"],
                                  e["RRE"], e["RTE"]) for e in entries]  # fmt: skip
    scenes = {}
    for r in results:
        scenes.setdefault(r.scene, []).append(r)
    per_scene = {name: metrics.scene_metrics(rs) for name, rs in scenes.items()}
    keys = ("RR", "RRE", "RTE", "RRE_median", "RTE_median")
    mean: dict[str, Any] = {}
    for k in keys:
        vals = [s[k] for s in per_scene.values() if s[k] is not None]
        mean[k] = float(np.mean(vals)) if vals else None
    mean.update(pairs=len(entries), kept=int(sum(bool(e.get("kept")) for e in entries)))
    return {"mean": mean, "scenes": {n: {"RR": s["RR"], "pairs": s["pairs"]} for n, s in per_scene.items()},
            "rr_curve": metrics.rr_curve(results)}  # fmt: skip


def add_t0(summary: dict[str, Any], entries: list[dict[str, Any]]) -> dict[str, Any]:
    """Attach the T0 block (module doc) to an eval summary whose ``pairs`` are in the order of ``entries``."""
    summary["T0"] = t0_summary(entries)
    for pair, e in zip(summary["pairs"], entries):
        pair["kept_initial_pose"] = bool(e["kept"])
        pair["hypotheses"], pair["chosen_hypothesis"] = e.get("hypotheses", (1, 0))
        pair["T0"] = {k: e[k] for k in ("rmse", "registered", "RRE", "RTE", "num_inliers")}
    return summary


def t0_entries_from_pairs(pairs: list[dict[str, Any]]) -> list[dict[str, Any]] | None:
    """The :func:`t0_pair` entries back from an eval JSON's pairs (merging shards), None if they have none."""
    if not pairs or any("T0" not in p for p in pairs):
        return None
    return [{**p["T0"], "scene": p["scene"], "kept": p.get("kept_initial_pose", False),
             "hypotheses": (p.get("hypotheses", 1), p.get("chosen_hypothesis", 0))}
            for p in pairs]  # fmt: skip


def format_t0(t0: dict[str, Any]) -> str:
    """The T0 rows of the printed table."""
    m = t0["mean"]

    def f(x: float | None, spec: str) -> str:
        return "-" if x is None else format(x, spec)

    curve = "  ".join(f"{k}:{f(v, '.1f')}" for k, v in t0["rr_curve"].items())
    return (f"T0 (stage 2's initial pose): RR {f(m['RR'], '.1f')} %  RRE {f(m['RRE'], '.2f')}  "
            f"RTE {f(m['RTE'], '.3f')}  (stage 2 kept T0 on {m['kept']} of {m['pairs']} pairs)\n"
            f"T0 RR curve (RMSE < t cm): {curve}")  # fmt: skip


def report(summary: dict[str, Any], out: Path | None) -> None:
    from grip import metrics

    print(metrics.format_table(summary))
    if summary.get("T0"):
        print(format_t0(summary["T0"]))
    if out is not None:
        out.parent.mkdir(parents=True, exist_ok=True)
        out.write_text(json.dumps(summary, indent=1))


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


def run_bundle(args: argparse.Namespace) -> int:
    """``grip eval --bundle``: the engine on every pair of the split (module doc)."""
    from tqdm import tqdm

    from grip import metrics, preprocess
    from grip.benchmark import load_pairs
    from grip.engine import Registrar
    from grip.pipeline import perturbed_pose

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
    spec = registrar.spec
    stage = registrar.stages if args.stage is None else args.stage
    if stage > registrar.stages:
        raise GripInputError(str(args.bundle), f"--stage {stage} asked of a stage-{registrar.stages} bundle",
                             field="stage")  # fmt: skip
    if noise is not None and stage != 2:
        raise GripInputError("--initial-pose-noise", "perturbs stage 2's initial pose: it needs a stage-2 "
                             "bundle and --stage 2")  # fmt: skip
    pairs = load_pairs(args.bench, args.split)
    n = len(pairs) if args.limit is None else min(args.limit, len(pairs))
    indices = pair_indices(n, args.shard)
    depth_mask = not args.no_depth_mask
    results, init_rmse, t0_entries = [], [], []
    t0 = time.time()
    bench = Path(args.bench)
    for i in tqdm(indices, desc=f"eval {args.split}", file=sys.stderr, disable=None, mininterval=5.0):
        pair = pairs[i]
        rgb, depth, cloud = (
            pair.read_image(),
            pair.read_depth(max_depth=preprocess.MAX_DEPTH),
            pair.read_cloud(),
        )
        prep = preprocess.prepare(rgb, cloud, pair.K, spec, source=str(pair.cloud))
        masks = {}
        if depth_mask:
            _, patch_mask, pixel_mask = preprocess.depth_masks(depth, spec)
            masks = {"img_patch_mask": patch_mask, "img_pixel_mask": pixel_mask}
        T_init = None
        if noise is not None:
            pts = prep.eval_points
            centre = pts.mean(axis=0) if len(pts) else np.zeros(3)
            rng = np.random.default_rng([args.noise_seed, i])
            T_init = perturbed_pose(pair.T_camera_from_cloud, centre, rng, *noise, exact=True)
            init_rmse.append(metrics.registration_rmse(pts, pair.T_camera_from_cloud, T_init))
        reg = registrar.register_prepared(prep, T_init, solver=args.solver, stage=stage,
                                          hypotheses=args.hypotheses, **masks)  # fmt: skip
        final = reg.final
        names = (pair.scene, _relative(pair.image, bench), _relative(pair.cloud, bench))
        results.append(metrics.evaluate_pair(
            *names, final.pixels, final.points, depth, pair.K, pair.T_camera_from_cloud,
            final.T_camera_from_cloud, prep.eval_points,
        ))  # fmt: skip
        if stage == 2:
            T0 = T_init if T_init is not None else reg.stage1.T_camera_from_cloud
            t0_entries.append(t0_pair(pair.scene, pair.T_camera_from_cloud, T0, prep.eval_points,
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
        "seconds": round(time.time() - t0, 2), "shard": args.shard,
    })  # fmt: skip
    if stage == 2:
        add_t0(summary, t0_entries)
    report(summary, args.json)
    return 0
