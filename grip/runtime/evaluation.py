"""The evaluation protocol both ``grip eval`` paths share (the bundle's in grip.cli.evaluate, the
checkpoint's in model.commands_eval): pair shards, the ``--prior-window`` / ``--initial-pose-noise`` values,
T0's per-pair record and summary (the T0 keys of the eval JSON, grip.cli.evaluate's doc), the report."""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

import numpy as np

from grip.errors import GripInputError

SOLVERS = {"ransac": "score_ransac", "weighted": "weighted", "opencv": "opencv"}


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


def parse_scenes(text: str | None) -> list[str] | None:
    """``--scenes A,B,...`` -> the names (None: every scene)."""
    if text is None:
        return None
    names = [s.strip() for s in text.split(",") if s.strip()]
    if not names:
        raise GripInputError("--scenes", f"expected comma-separated scene names, got {text!r}")
    return names


def select_pairs(
    pair_scenes: list[str], scenes: list[str] | None, limit: int | None, shard: str | None
) -> list[int]:
    """Indices into a split's pairs (their scene names ``pair_scenes``, in file order) that ``grip eval``
    evaluates: the pairs of ``scenes`` (all when None), the first ``limit`` of those, then ``shard`` over
    them. Both eval paths select with this, so a bundle and a checkpoint see the same pairs."""
    chosen = list(range(len(pair_scenes)))
    if scenes is not None:
        known = set(pair_scenes)
        unknown = [s for s in scenes if s not in known]
        if unknown:
            raise GripInputError("--scenes", f"no pairs of {unknown} in this split (scenes: "
                                 f"{', '.join(sorted(known)) or 'none'})")  # fmt: skip
        wanted = set(scenes)
        chosen = [i for i in chosen if pair_scenes[i] in wanted]
    if limit is not None:
        chosen = chosen[:limit]
    return [chosen[j] for j in pair_indices(len(chosen), shard)]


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
