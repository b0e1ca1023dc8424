"""Two models on the same pairs: mean IR with its standard error, RR, and the paired IR difference.

    grip eval --checkpoint A --bench data/synth-c1 --split val --shard 1/20 --json runs/val1-a.json
    #   (and --shard 2/20, 3/20)
    grip eval --checkpoint B ... --json runs/val1-b.json
    python benchmarks/compare_evals.py --a new=runs/val1-a.json,runs/val2-a.json,runs/val3-a.json \
        --b committed=runs/val1-b.json,runs/val2-b.json,runs/val3-b.json [--json OUT.json]

Each side is NAME=EVAL.json[,EVAL.json...] (``grip eval --json`` files, e.g. the shards of one split; a pair
may appear once per side). Pairs are matched by (scene, image, cloud); only pairs both sides evaluated count.
The paired difference is A - B in IR points per pair, its mean and standard error (s.e. = std / sqrt(n)):
on the same pairs it is far tighter than the two means' own errors, since most of the spread is between pairs.
"""

from __future__ import annotations

import argparse
import json
import math
from pathlib import Path
from typing import Any

Key = tuple[str, str, str]


def load_side(spec: str) -> tuple[str, dict[Key, dict[str, Any]]]:
    """'NAME=a.json,b.json' -> (NAME, {(scene, image, cloud): pair entry}); a pair twice is an error."""
    name, sep, files = spec.partition("=")
    if not sep or not name or not files:
        raise SystemExit(f"compare_evals: {spec!r}: expected NAME=EVAL.json[,EVAL.json...]")
    pairs: dict[Key, dict[str, Any]] = {}
    for f in files.split(","):
        try:
            entries = json.loads(Path(f).read_text())["pairs"]
        except (OSError, ValueError, KeyError, TypeError) as e:
            raise SystemExit(f"compare_evals: {f}: not a grip eval JSON with 'pairs' ({e})") from None
        for e in entries:
            key = (str(e["scene"]), str(e.get("image", "")), str(e.get("cloud", "")))
            if key in pairs:
                raise SystemExit(f"compare_evals: {f}: pair {key} already read for {name}")
            pairs[key] = e
    return name, pairs


def mean_se(x: list[float]) -> tuple[float, float]:
    """(mean, standard error of the mean); s.e. is nan for fewer than 2 values."""
    n = len(x)
    m = sum(x) / n
    if n < 2:
        return m, math.nan
    var = sum((v - m) ** 2 for v in x) / (n - 1)
    return m, math.sqrt(var / n)


def compare(a: dict[Key, dict[str, Any]], b: dict[Key, dict[str, Any]]) -> dict[str, Any]:
    """The numbers of the comparison over the pairs in both (see the module docstring)."""
    common = sorted(a.keys() & b.keys())
    if not common:
        raise SystemExit("compare_evals: the two sides share no pair (same benchmark, split and shards?)")
    out: dict[str, Any] = {"pairs": len(common), "only_a": len(a.keys() - b.keys()),
                           "only_b": len(b.keys() - a.keys())}  # fmt: skip
    for side, d in (("a", a), ("b", b)):
        ir = [float(d[k]["IR"]) for k in common]
        m, se = mean_se(ir)
        reg = sum(bool(d[k]["registered"]) for k in common)
        out[side] = {"IR": m, "IR_se": se, "RR": 100.0 * reg / len(common), "registered": reg}
    diff = [float(a[k]["IR"]) - float(b[k]["IR"]) for k in common]
    out["IR_diff"], out["IR_diff_se"] = mean_se(diff)
    out["registered_only_a"] = sum(bool(a[k]["registered"]) and not b[k]["registered"] for k in common)
    out["registered_only_b"] = sum(bool(b[k]["registered"]) and not a[k]["registered"] for k in common)
    return out


def report(name_a: str, name_b: str, r: dict[str, Any]) -> str:
    lines = [
        "| model | pairs | IR % (s.e.) | RR % (registered) |",
        "|---|---:|---:|---:|",
    ]
    for side, name in (("a", name_a), ("b", name_b)):
        s = r[side]
        ir = f"{s['IR']:.2f} ({s['IR_se']:.2f})"
        lines.append(f"| {name} | {r['pairs']} | {ir} | {s['RR']:.1f} ({s['registered']}) |")
    lines.append(
        f"\n{name_a} - {name_b}: IR {r['IR_diff']:+.2f} ± {r['IR_diff_se']:.2f} points (paired, s.e.); "
        f"registered by {name_a} only: {r['registered_only_a']}, by {name_b} only: {r['registered_only_b']}"
    )
    if r["only_a"] or r["only_b"]:
        lines.append(f"(left out: {r['only_a']} pairs only in {name_a}, {r['only_b']} only in {name_b})")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--a", required=True, metavar="NAME=EVAL.json[,...]")
    p.add_argument("--b", required=True, metavar="NAME=EVAL.json[,...]")
    p.add_argument("--json", help="write the numbers here")
    args = p.parse_args(argv)
    (name_a, a), (name_b, b) = load_side(args.a), load_side(args.b)
    r = compare(a, b)
    print(report(name_a, name_b, r))
    if args.json:
        Path(args.json).write_text(json.dumps({"a": name_a, "b": name_b, **r}, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
