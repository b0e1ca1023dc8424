"""Stage 1 vs stage 2 and the stage-2 ablations, as one markdown table per benchmark.

For every ``NAME=CHECKPOINT`` (stage-2 checkpoints sharing one frozen stage 1) and every ``--bench``, this
runs ``grip eval`` (via benchmarks/evalrun.py, results cached as JSON under ``--out``):

- T0 from stage 1 (the full pipeline): IR, FMR, RR at 10 / 5 / 2 cm, RRE / RTE (median, registered pairs);
  the frozen stage 1's own row comes from the first checkpoint with ``--stage 1``;
- T0 = the ground truth rotated by 2° and moved by 5 cm (``--initial-pose-noise 2,5``): stage 2's IR and RR,
  with and without T0 scored as a RANSAC hypothesis (``--no-t0-hypothesis``).

    python benchmarks/ablations.py --variants full=runs/abl-full hard=runs/abl-hard \
        no-pait=runs/abl-no-pait no-hier=runs/abl-no-hier --bench data/synth-s2:0/16 data/sun3d-bench \
        --out runs/ablations
"""

from __future__ import annotations

import argparse
import json
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

from evalrun import grip_eval

NOISE = "2,5"


def _fmt(x: float | None, digits: int = 1) -> str:
    return "–" if x is None else f"{x:.{digits}f}"


def _jobs(variants: dict[str, str], shard: str | None) -> list[tuple[str, str, list[str]]]:
    """(key, checkpoint, flags) of every evaluation one benchmark needs."""
    sh = ["--shard", shard] if shard else []
    first = next(iter(variants.values()))
    jobs = [("stage1", first, ["--stage", "1", *sh])]
    for name, ckpt in variants.items():
        jobs += [
            (f"{name}", ckpt, sh),
            (f"{name}_noise", ckpt, ["--initial-pose-noise", NOISE, *sh]),
            (f"{name}_noise_plain", ckpt, ["--initial-pose-noise", NOISE, "--no-t0-hypothesis", *sh]),
        ]
    return jobs


def table(variants: dict[str, str], res: dict[str, dict], title: str) -> list[str]:
    """Markdown lines of one benchmark's results."""

    def row(label: str, r: dict, noise: dict | None, plain: dict | None) -> str:  # fmt: skip
        m, c = r["mean"], r["rr_curve"]
        cells = [label, str(r["config"]["pairs_evaluated"]), _fmt(m["IR"]), _fmt(m["FMR"]), _fmt(m["RR"]),
                 _fmt(c["5"]), _fmt(c["2"]), _fmt(m["RRE_median"], 2), _fmt(m["RTE_median"], 3)]  # fmt: skip
        if noise is None or plain is None:
            cells += ["", "", ""]
        else:
            cells += [_fmt(noise["mean"]["IR"]), _fmt(noise["mean"]["RR"]), _fmt(plain["mean"]["RR"])]
        return "| " + " | ".join(cells) + " |"

    lines = [
        f"**{title}**", "",
        "| model | pairs | IR % | FMR % | RR % | RR@5cm % | RR@2cm % | RRE° | RTE m "
        f"| IR % (T0 = GT + {NOISE.replace(',', '°/')} cm) | RR % (same T0) "
        "| RR % (same, no T0 hypothesis) |",
        "|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|",
        row("stage 1 (frozen)", res["stage1"], None, None),
    ]  # fmt: skip
    for name in variants:
        lines.append(row(f"stage 2 {name}", res[name], res[f"{name}_noise"], res[f"{name}_noise_plain"]))
    return lines


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--variants", nargs="+", required=True, metavar="NAME=CHECKPOINT")
    p.add_argument("--bench", nargs="+", required=True, metavar="BENCH[:I/N]",
                   help="benchmark folders, each optionally with a shard of its test split")  # fmt: skip
    p.add_argument("--split", default="test")
    p.add_argument("--jobs", type=int, default=2, help="evaluations in parallel (one thread each)")
    p.add_argument("--out", type=Path, default=Path("runs/ablations"))
    p.add_argument("--force", action="store_true", help="re-run evaluations whose JSON exists")
    args = p.parse_args(argv)
    variants = dict(v.split("=", 1) for v in args.variants)
    lines: list[str] = []
    summary: dict[str, dict] = {}
    for spec in args.bench:
        bench, _, shard = spec.partition(":")
        bench_path = Path(bench)
        folder = args.out / bench_path.name
        jobs = _jobs(variants, shard or None)
        with ThreadPoolExecutor(max_workers=max(1, args.jobs)) as pool:
            futures = [pool.submit(grip_eval, ckpt, bench_path, args.split, folder / f"{key}.json", *flags,
                                   force=args.force) for key, ckpt, flags in jobs]  # fmt: skip
            outs = [f.result() for f in futures]
        res = {j[0]: o for j, o in zip(jobs, outs)}
        summary[spec] = {k: {"mean": v["mean"], "rr_curve": v["rr_curve"]} for k, v in res.items()}
        title = f"{bench_path.name} / {args.split}" + (f" (shard {shard})" if shard else "")
        lines += table(variants, res, title) + [""]
    print("\n".join(lines))
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "summary.json").write_text(json.dumps(summary, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
