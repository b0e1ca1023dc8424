"""The stage-1 results table from ``grip eval --json`` files: the test rooms never trained on apart from the
test sequences of the training rooms, the RR curve at 2-10 cm, FMR / RRE / RTE, and the RR of the identity
pose on the same pairs (the leak check of PROTOCOL §1; ~0 on a benchmark built with --fragment-frame world).

    grip eval --checkpoint CKPT --bench data/synth-s3 --split test --shard 0/16 --json runs/test.json
    python benchmarks/stage1_report.py --bench data/synth-s3 --eval runs/test.json \
        [--eval-real NAME=BENCH:EVAL.json ...] [--per-scene]

``--per-scene`` adds one table per group with a row per scene (the README's table of the shipped bundle is
this on the selection record ``weights/default.bundle/selection.json``, which carries the per-pair results).

A "test room" is a scene of the test split with no pair in the train split.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import Any

from grip import metrics
from grip.data import benchmark


def identity_rr(bench: str | Path, split: str, pairs: list[dict[str, Any]]) -> float:
    """RR (%) of the identity pose on the evaluated pairs (matched by image and cloud path)."""
    wanted = {(p["image"], p["cloud"]) for p in pairs}
    root = Path(bench)
    hits = n = 0
    for pair in benchmark.load_pairs(bench, split):
        key = (str(pair.image.relative_to(root)), str(pair.cloud.relative_to(root)))
        if key in wanted:
            n += 1
            hits += benchmark.identity_registered(pair.read_cloud(), pair.T_camera_from_cloud)
    return 100.0 * hits / n if n else float("nan")


def row(name: str, summary: dict[str, Any], rr_identity: float) -> str:
    m, curve = summary["mean"], summary["rr_curve"]

    def f(x: float | None, spec: str = ".1f") -> str:
        return "–" if x is None else format(x, spec)

    rr = " / ".join(f(curve[k]) for k in ("2", "5", "10"))
    return (
        f"| {name} | {m['pairs']} ({m['scenes']}) | {f(m['IR'])} | {f(m['FMR'])} | {f(m['RR'])} | {rr} | "
        f"{f(m['RRE'], '.2f')} | {f(m['RTE'], '.3f')} | {f(rr_identity)} |"
    )


HEADER = (
    "| benchmark | pairs (scenes) | IR % | FMR % | RR % | RR % at 2 / 5 / 10 cm | RRE ° | RTE m "
    "| RR % of the identity |\n"
    "|---|---:|---:|---:|---:|---:|---:|---:|---:|"
)


SCENE_HEADER = (
    "| scene | pairs | IR % | FMR % | RR % | RR % at 5 cm | RRE ° (median) | RTE m (median) |\n"
    "|---|---:|---:|---:|---:|---:|---:|---:|"
)


def scene_table(summary: dict[str, Any]) -> str:
    """Markdown rows, one per scene of ``metrics.aggregate``'s summary, then the mean over scenes."""
    pairs = [metrics.PairResult.from_json(q) for q in summary["pairs"]]
    rr5 = {
        name: 100.0 * sum(r.registered(0.05) for r in pairs if r.scene == name) / s["pairs"]
        for name, s in summary["scenes"].items()
    }

    def f(x: float | None, spec: str = ".1f") -> str:
        return "–" if x is None else format(x, spec)

    def line(name: str, m: dict[str, Any], n: int, r5: float | None) -> str:
        return (
            f"| {name} | {n} | {f(m['IR'])} | {f(m['FMR'])} | {f(m['RR'])} | {f(r5)} | "
            f"{f(m['RRE_median'], '.2f')} | {f(m['RTE_median'], '.3f')} |"
        )

    rows = [SCENE_HEADER]
    rows += [line(name, s, s["pairs"], rr5[name]) for name, s in summary["scenes"].items()]
    mean = summary["mean"]
    rows.append(line("**mean over scenes**", mean, mean["pairs"], summary["rr_curve"].get("5")))
    return "\n".join(rows)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--bench", required=True, help="the synthetic benchmark the eval JSON was made on")
    p.add_argument("--eval", required=True, help="grip eval --json of its test split")
    p.add_argument("--split", default="test")
    p.add_argument("--eval-real", action="append", default=[], metavar="NAME=BENCH:EVAL.json",
                   help="more rows: a real benchmark and its eval JSON (its split: test)")  # fmt: skip
    p.add_argument("--json", help="write the rows' numbers here")
    p.add_argument("--per-scene", action="store_true", help="also print a per-scene table of each group")
    args = p.parse_args(argv)
    pairs = json.loads(Path(args.eval).read_text())["pairs"]
    unseen = set(benchmark.unseen_rooms(args.bench))
    groups = {
        "test rooms (never trained on)": [q for q in pairs if q["scene"] in unseen],
        "test sequences of the training rooms": [q for q in pairs if q["scene"] not in unseen],
        "all test pairs": pairs,
    }
    out: dict[str, Any] = {}
    tables: list[str] = []
    print(HEADER)
    for name, group in groups.items():
        if not group:
            continue
        summary = metrics.aggregate(group)
        rr_i = identity_rr(args.bench, args.split, group)
        out[name] = {"mean": summary["mean"], "rr_curve": summary["rr_curve"], "identity_RR": rr_i}
        print(row(name, summary, rr_i))
        if args.per_scene and group is not pairs:  # "all test pairs" is the two tables above together
            tables.append(f"\n{name}:\n\n{scene_table(summary)}")
    for item in args.eval_real:
        name, _, rest = item.partition("=")
        bench, _, eval_json = rest.rpartition(":")
        group = json.loads(Path(eval_json).read_text())["pairs"]
        summary = metrics.aggregate(group)
        rr_i = identity_rr(bench, "test", group)
        out[name] = {"mean": summary["mean"], "rr_curve": summary["rr_curve"], "identity_RR": rr_i}
        print(row(name, summary, rr_i))
    for table in tables:
        print(table)
    if args.json:
        Path(args.json).write_text(json.dumps(out, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
