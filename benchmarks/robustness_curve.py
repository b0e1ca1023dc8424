"""Robustness of stage 2 to the error of its initial pose: RR as a function of the T0 error.

For each noise level (DEG, CM) this runs

    grip eval --checkpoint CKPT --bench BENCH --split SPLIT --shard I/N --initial-pose-noise DEG,CM --json ...

(stage 2 started from the ground truth rotated by exactly DEG degrees about the cloud centre and moved by
exactly CM cm, seeded per pair), once with T0 scored as a RANSAC hypothesis (the default) and once
without (``--no-t0-hypothesis``, the paper's PnP), then plots stage 2's RR at 10 cm and 5 cm against the
level, beside the share of initial poses that were already registered (RMSE < 10 cm) before stage 2, and
prints a markdown table.

    python benchmarks/robustness_curve.py --checkpoint weights/stage2-cpu-small.safetensors \
        --bench data/synth-s2 --shard 0/32 --out runs/robustness --png docs/images/robustness.png
"""

from __future__ import annotations

import argparse
import json
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

from evalrun import grip_eval

DEFAULT_LEVELS = "0,0 2,5 5,10 10,20 15,30 20,40"


def run_level(args: argparse.Namespace, deg: float, cm: float, hypothesis: bool) -> dict:
    name = f"noise_{deg:g}deg_{cm:g}cm{'' if hypothesis else '_plain'}.json"
    flags = ["--initial-pose-noise", f"{deg:g},{cm:g}"] + ([] if hypothesis else ["--no-t0-hypothesis"])
    if args.shard:
        flags += ["--shard", args.shard]
    return grip_eval(args.checkpoint, args.bench, args.split, args.out / name, *flags, force=args.force)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--checkpoint", required=True)
    p.add_argument("--bench", type=Path, required=True)
    p.add_argument("--split", default="test")
    p.add_argument("--shard", default="0/32", help="I/N: every N-th pair (spread over the scenes)")
    p.add_argument("--levels", default=DEFAULT_LEVELS, help="space-separated DEG,CM pairs")
    p.add_argument("--jobs", type=int, default=2, help="levels evaluated in parallel (one thread each)")
    p.add_argument("--out", type=Path, default=Path("runs/robustness"))
    p.add_argument("--png", type=Path, default=None)
    p.add_argument("--force", action="store_true", help="re-run levels whose JSON exists")
    args = p.parse_args(argv)
    args.out.mkdir(parents=True, exist_ok=True)
    levels = [tuple(float(x) for x in item.split(",")) for item in args.levels.split()]
    jobs = [(lv, hyp) for lv in levels for hyp in (True, False)]
    with ThreadPoolExecutor(max_workers=max(1, args.jobs)) as pool:
        results = list(pool.map(lambda job: run_level(args, *job[0], job[1]), jobs))

    rows = []
    for i, (deg, cm) in enumerate(levels):
        res, plain = results[2 * i], results[2 * i + 1]
        init = res["config"]["initial_pose"]
        rows.append({
            "deg": deg, "cm": cm, "pairs": res["config"]["pairs_evaluated"], "IR": res["mean"]["IR"],
            "RR": res["mean"]["RR"], "RR5": res["rr_curve"]["5"], "RR_plain": plain["mean"]["RR"],
            "RR5_plain": plain["rr_curve"]["5"], "T0_registered": init["registered_percent"],
            "T0_rmse": init["median_rmse_m"],
        })  # fmt: skip
    print(
        "| T0 error | pairs | T0 median RMSE (m) | T0 already registered % | stage 2 IR % | stage 2 RR % "
        "| stage 2 RR@5cm % | RR % without the T0 hypothesis | RR@5cm % without |"
    )
    print("|---|---:|---:|---:|---:|---:|---:|---:|---:|")
    for r in rows:
        print(f"| {r['deg']:g}° / {r['cm']:g} cm | {r['pairs']} | {r['T0_rmse']:.3f} "
              f"| {r['T0_registered']:.1f} | {r['IR']:.1f} | {r['RR']:.1f} | {r['RR5']:.1f} "
              f"| {r['RR_plain']:.1f} | {r['RR5_plain']:.1f} |")  # fmt: skip
    (args.out / "summary.json").write_text(json.dumps(rows, indent=1))

    if args.png is not None:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt

        x = range(len(rows))
        fig, ax = plt.subplots(figsize=(7, 4))
        ax.plot(x, [r["RR"] for r in rows], "o-", label="stage 2 RR (RMSE < 10 cm)")
        ax.plot(x, [r["RR5"] for r in rows], "s-", label="stage 2 RR (RMSE < 5 cm)")
        ax.plot(x, [r["RR_plain"] for r in rows], "o:", color="C0", alpha=0.6,
                label="stage 2 RR < 10 cm, without the T0 hypothesis")  # fmt: skip
        ax.plot(x, [r["T0_registered"] for r in rows], "k--", label="T0 already < 10 cm (pairs)")
        ax.set_xticks(list(x), [f"{r['deg']:g}°\n{r['cm']:g} cm" for r in rows])
        ax.set_xlabel("error of the initial pose T0 (rotation / translation of the cloud centre)")
        ax.set_ylabel("%")
        ax.set_ylim(-2, 102)
        ax.grid(alpha=0.3)
        ax.legend(loc="center right", fontsize=8)
        ax.set_title(
            f"{Path(str(args.checkpoint)).name} on {args.bench.name}/{args.split} ({rows[0]['pairs']} pairs)"
        )
        fig.tight_layout()
        args.png.parent.mkdir(parents=True, exist_ok=True)
        fig.savefig(args.png, dpi=110)
        print(f"wrote {args.png}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
