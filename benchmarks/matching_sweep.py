"""Tune the matching settings of a stage-1 checkpoint on val: the network runs once per pair, then every
combination of the given ``grip.runtime.matching.MatchingConfig`` values is matched and solved (score-guided
PnP-RANSAC, as ``grip eval``) and scored with ``grip.metrics`` (IR, FMR, RR at 10 cm, mean over pairs).

    python benchmarks/matching_sweep.py CKPT --bench data/synth-s2 --split val --pairs 24 \\
        --grid coarse_k=1,3 fine_min_similarity=0.3,0.5,0.7 max_correspondences=256,1024,2048

``guided`` takes stage 1's guided passes in their text form (grip.runtime.matching.parse_guided), e.g.
``--grid guided=off,none:32,64:32/32:16``.

``--shard I/N`` keeps the pairs grip eval's ``--shard`` keeps (e.g. val 4/20, to tune apart from the 303 val
pairs of shards 1-3 that docs/stage1.md compares checkpoints on). Select on val, then run the chosen setting
once on test (a grid of single values) and publish it with ``python -m tools.publish ... --matching
KEY=VALUE``. ``--json`` writes every row.
"""

from __future__ import annotations

import argparse
import dataclasses
import itertools
import json
from pathlib import Path

import numpy as np

from grip.runtime.matching import MatchingConfig

FIELDS = {f.name: f.type for f in dataclasses.fields(MatchingConfig)}
# pose settings are swept too, as "pnp.NAME" (e.g. pnp.coarse_prior=0,1 pnp.reprojection_error=4,8
# pnp.method=score_ransac,weighted: the solver of every PnP, grip.pnp's method names)
PNP_FIELDS = {
    "pnp.coarse_prior": "bool",
    "pnp.reprojection_error": "float",
    "pnp.max_iterations": "int",
    "pnp.method": "method",
}


def parse_grid(items: list[str]) -> dict[str, list[float | int | str]]:
    """["coarse_k=1,3", ...] -> {"coarse_k": [1, 3], ...}; names must be MatchingConfig fields or
    PNP_FIELDS."""
    grid: dict[str, list[float | int | str]] = {}
    names = {**FIELDS, **PNP_FIELDS}
    for item in items:
        name, sep, values = item.partition("=")
        if not sep or name not in names or not values:
            raise SystemExit(f"--grid {item!r}: expected NAME=V1,V2,... with NAME one of {sorted(names)}")
        if name == "guided":  # pass sequences in their text form, checked by the parser
            from grip.errors import GripInputError
            from grip.runtime.matching import format_guided, parse_guided

            try:
                grid[name] = [format_guided(parse_guided(v, f"--grid {item}")) for v in values.split(",")]
            except GripInputError as exc:
                raise SystemExit(str(exc)) from None
            continue
        if name == "pnp.method":
            from grip.pnp.solve import METHODS

            grid[name] = values.split(",")
            if bad := [v for v in grid[name] if v not in METHODS]:
                raise SystemExit(f"--grid {item!r}: unknown method(s) {bad}; choose from {list(METHODS)}")
            continue
        cast = int if names[name] in (int, "int", "bool") else float
        try:
            grid[name] = [cast(v) for v in values.split(",")]
        except ValueError:
            raise SystemExit(f"--grid {item!r}: the values must be {cast.__name__}s") from None
    return grid


def with_setting(cfg, setting: dict[str, float | int]):
    """``cfg`` with the matching and pnp.* values of one grid row."""
    from model.inference import replace_matching

    pnp = {k[4:]: (bool(v) if PNP_FIELDS[k] == "bool" else v) for k, v in setting.items() if k in PNP_FIELDS}
    cfg = replace_matching(cfg, **{k: v for k, v in setting.items() if k not in PNP_FIELDS})
    return cfg.replace(pnp=dataclasses.replace(cfg.pnp, **pnp)) if pnp else cfg


def add_pair_arguments(p: argparse.ArgumentParser) -> None:
    """CHECKPOINT, --bench, --split, --pairs, --shard: the tuning pairs of a sweep (:func:`tuning_pairs`)."""
    p.add_argument("checkpoint")
    p.add_argument("--bench", required=True)
    p.add_argument("--split", default="val")
    p.add_argument("--pairs", type=int, default=24, help="pairs spread over the split (0: all)")
    p.add_argument("--shard", default=None, metavar="I/N",
                   help="only the pairs i %% N == I, as grip eval (then --pairs spreads over those), e.g. to "
                        "tune on val pairs apart from the ones a comparison reports")  # fmt: skip


def tuning_pairs(n: int, args: argparse.Namespace) -> list[int]:
    """Indices of the pairs a sweep scores among a split's ``n``: ``--shard``'s, then ``--pairs`` spread over
    them (0: all)."""
    from grip.runtime.evaluation import pair_indices
    from model.train import spread_indices

    shard = pair_indices(n, args.shard)
    return list(shard) if args.pairs <= 0 else [shard[int(k)] for k in spread_indices(len(shard), args.pairs)]


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    add_pair_arguments(p)
    p.add_argument("--grid", nargs="+", default=[], metavar="NAME=V1,V2")
    p.add_argument("--json", help="write every row here")
    args = p.parse_args(argv)
    grid = parse_grid(args.grid)

    import torch
    from tqdm import tqdm

    torch.set_num_threads(1)
    from grip import metrics
    from model.data import PairDataset
    from model.inference import features_numpy, load_checkpoint, match_and_solve, pair_result

    net, cfg, card = load_checkpoint(args.checkpoint)
    ds = PairDataset(args.bench, args.split, cfg, train=False)
    index = tuning_pairs(len(ds), args)
    settings = [dict(zip(grid, combo)) for combo in itertools.product(*grid.values())] or [{}]
    results: list[list[metrics.PairResult]] = [[] for _ in settings]
    for i in tqdm(list(index), desc="pairs", unit="pair"):
        s = ds[int(i)]
        feats = features_numpy(net, s)
        for j, setting in enumerate(settings):
            results[j].append(pair_result(s, match_and_solve(feats, s, with_setting(cfg, setting))))
    rows = []
    for setting, res in zip(settings, results):
        ir = np.array([r.inlier_ratio for r in res])
        rr = np.array([r.registered() for r in res])
        rows.append({**setting, "IR": 100 * ir.mean(), "FMR": 100 * (ir >= 0.1).mean(), "RR": 100 * rr.mean(),
                     "pairs": len(res)})  # fmt: skip
    default = {k: getattr(cfg.pnp, k[4:]) if k in PNP_FIELDS else getattr(cfg.matching, k) for k in grid}
    if "guided" in default:
        from grip.runtime.matching import format_guided

        default["guided"] = format_guided(default["guided"])
    print(
        f"{args.checkpoint} (step {card.get('step')}), {args.split}{' ' + args.shard if args.shard else ''}, "
        f"{len(index)} pairs; * = the checkpoint's"
    )
    print("  ".join([f"{k:>20}" for k in grid] + [f"{k:>6}" for k in ("IR %", "FMR %", "RR %")]))
    for row in sorted(rows, key=lambda r: (-r["RR"], -r["IR"])):
        mark = " *" if all(row[k] == v for k, v in default.items()) else ""
        print(
            "  ".join([f"{row[k]:>20}" for k in grid] + [f"{row[k]:6.2f}" for k in ("IR", "FMR", "RR")])
            + mark
        )
    if args.json:
        Path(args.json).write_text(json.dumps({"checkpoint": str(args.checkpoint), "split": args.split,
                                               "shard": args.shard, "rows": rows}, indent=1))  # fmt: skip
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
