"""The stage-1 results table from ``grip eval --json`` files: the test rooms never trained on apart from the
test sequences of the training rooms, the RR curve at 2-10 cm, FMR / RRE / RTE, and the RR of the identity
pose on the same pairs (the leak check of PROTOCOL §1; ~0 on a benchmark built with --fragment-frame world).

    grip eval --checkpoint CKPT --bench data/synth-s3 --split test --shard 0/16 --json runs/test.json
    python benchmarks/stage1_report.py --bench data/synth-s3 --eval runs/test.json \
        [--eval-real NAME=BENCH:EVAL.json ...]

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


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--bench", required=True, help="the synthetic benchmark the eval JSON was made on")
    p.add_argument("--eval", required=True, help="grip eval --json of its test split")
    p.add_argument("--split", default="test")
    p.add_argument("--eval-real", action="append", default=[], metavar="NAME=BENCH:EVAL.json",
                   help="more rows: a real benchmark and its eval JSON (its split: test)")  # fmt: skip
    p.add_argument("--json", help="write the rows' numbers here")
    args = p.parse_args(argv)
    pairs = json.loads(Path(args.eval).read_text())["pairs"]
    unseen = set(benchmark.unseen_rooms(args.bench))
    groups = {
        "test rooms (never trained on)": [q for q in pairs if q["scene"] in unseen],
        "test sequences of the training rooms": [q for q in pairs if q["scene"] not in unseen],
        "all test pairs": pairs,
    }
    out: dict[str, Any] = {}
    print(HEADER)
    for name, group in groups.items():
        if not group:
            continue
        summary = metrics.aggregate(group)
        rr_i = identity_rr(args.bench, args.split, group)
        out[name] = {"mean": summary["mean"], "rr_curve": summary["rr_curve"], "identity_RR": rr_i}
        print(row(name, summary, rr_i))
    for item in args.eval_real:
        name, _, rest = item.partition("=")
        bench, _, eval_json = rest.rpartition(":")
        group = json.loads(Path(eval_json).read_text())["pairs"]
        summary = metrics.aggregate(group)
        rr_i = identity_rr(bench, "test", group)
        out[name] = {"mean": summary["mean"], "rr_curve": summary["rr_curve"], "identity_RR": rr_i}
        print(row(name, summary, rr_i))
    if args.json:
        Path(args.json).write_text(json.dumps(out, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
