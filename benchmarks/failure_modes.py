"""Where registrations fail: a model's pairs binned by their IR, with the registration recall of each bin.

    grip eval --bundle B --bench data/synth-c1v --split test --shard 0/8 --json runs/c1v.json
    python benchmarks/failure_modes.py c15=runs/c1v.json [other=...] [--edges 0,5,10,20,30,50,100] \
        [--json OUT]

Each model is NAME=EVAL.json[,EVAL.json...] (``grip eval --json`` files, read as benchmarks/compare_evals.py
reads them). Per IR bin [lo, hi) in %: the pairs, the share registered (RMSE < 10 cm), the median PnP
inlier count and the median cloud RMSE under the estimated pose. Two failure modes show apart: pairs whose
matches are nearly all wrong (IR of a few %: the coarse level chose wrong patch pairs, no pose step can save
them) and pairs with enough right matches whose pose still misses 10 cm (a precision problem of the fine
matches or the PnP).
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parent))
from compare_evals import load_side  # noqa: E402

EDGES = (0.0, 5.0, 10.0, 20.0, 30.0, 50.0, 100.0)


def bins(pairs: list[dict[str, Any]], edges: tuple[float, ...] = EDGES) -> list[dict[str, Any]]:
    """Per bin [edges[i], edges[i+1]) of IR % (the last bin closed at its top): pairs, RR %, median inliers
    and median RMSE (m; None where no pair has one)."""
    out = []
    for i, (lo, hi) in enumerate(zip(edges[:-1], edges[1:])):
        last = i == len(edges) - 2
        sel = [p for p in pairs if lo <= float(p["IR"]) < hi or (last and float(p["IR"]) == hi)]
        rmse = [float(p["rmse"]) for p in sel if p.get("rmse") is not None]
        inl = [int(p["num_inliers"]) for p in sel if p.get("num_inliers") is not None]
        out.append({
            "lo": lo, "hi": hi, "pairs": len(sel),
            "RR": 100.0 * sum(bool(p["registered"]) for p in sel) / len(sel) if sel else None,
            "inliers_median": statistics.median(inl) if inl else None,
            "rmse_median": statistics.median(rmse) if rmse else None,
        })  # fmt: skip
    return out


def report(name: str, rows: list[dict[str, Any]], total: int) -> str:
    def cell(v: Any, fmt: str) -> str:
        return "–" if v is None else format(v, fmt)

    lines = [f"{name}: {total} pairs", "| IR % | pairs | share | RR % | median inliers | median RMSE m |",
             "|---|---:|---:|---:|---:|---:|"]  # fmt: skip
    for r in rows:
        share = f"{100.0 * r['pairs'] / total:.0f} %"
        lines.append(f"| {r['lo']:g}–{r['hi']:g} | {r['pairs']} | {share} | {cell(r['RR'], '.0f')} | "
                     f"{cell(r['inliers_median'], 'g')} | {cell(r['rmse_median'], '.3f')} |")  # fmt: skip
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("models", nargs="+", metavar="NAME=EVAL.json[,...]")
    p.add_argument("--edges", default=",".join(f"{e:g}" for e in EDGES), help="IR % bin edges, ascending")
    p.add_argument("--json", help="write the bins here")
    args = p.parse_args(argv)
    try:
        edges = tuple(float(e) for e in args.edges.split(","))
    except ValueError:
        raise SystemExit(f"failure_modes: --edges {args.edges!r}: expected comma-separated numbers") from None
    if len(edges) < 2 or any(b <= a for a, b in zip(edges[:-1], edges[1:])):
        raise SystemExit(f"failure_modes: --edges {args.edges!r}: needs two or more ascending values")
    out = {}
    for spec in args.models:
        name, pairs = load_side(spec)
        rows = bins(list(pairs.values()), edges)
        out[name] = rows
        print(report(name, rows, len(pairs)) + "\n")
    if args.json:
        Path(args.json).write_text(json.dumps(out, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
