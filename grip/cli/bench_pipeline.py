"""``grip bench pipeline --bench BENCH[:I] ... [--bundle DIR] [--checkpoint CKPT | --no-torch] [--runs 20]
[--warmup 2] [--threads 1] [--t0 stage1|gt] [--json OUT] [--markdown]``: the latency of one registration per
step, the ONNX bundle against the same model in torch eager, in the same run.

Each ``BENCH[:I]`` is pair I (default 0) of ``BENCH/metadata/test.jsonl``; every run reads its image and
cloud files (``decode``), then registers them with the bundle (grip.runtime.engine.Registrar) and with the
torch checkpoint (model.commands_register.registration_with_checkpoint; default: the bundle's checkpoint
beside it under weights/, grip.runtime.bundle.source_checkpoint; the one upward reach of this command,
skipped with ``--no-torch``), the two alternating run by run so both see the same machine load. ``--t0 gt``
gives stage 2 the ground truth as initial pose (stage 1's matching and PnP skipped), so an untrained stage 1
cannot stop the pipeline before stage 2.

Reported per pair and engine: median and p90 (ms) of every step of grip.runtime.pipeline.TIMING_KEYS that ran,
and torch / bundle of the total median. Set the threads with ``--threads`` (onnxruntime intra-op and torch).
"""

from __future__ import annotations

import argparse
import json
import os
import time
from pathlib import Path
from typing import Any

import numpy as np

from grip.errors import GripInputError
from grip.runtime.pipeline import TIMING_KEYS


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--bench", nargs="+", required=True, metavar="BENCH[:I]", help="benchmark pair(s)")
    parser.add_argument("--bundle", type=Path, default=None, help="ONNX bundle (default: the shipped one)")
    parser.add_argument("--checkpoint", default=None,
                        help="torch checkpoint of the same model (default: the bundle's)")  # fmt: skip
    parser.add_argument("--no-torch", action="store_true", help="time the bundle only")
    parser.add_argument("--runs", type=int, default=20)
    parser.add_argument("--warmup", type=int, default=2)
    parser.add_argument("--threads", type=int, default=1, help="onnxruntime intra-op and torch threads")
    parser.add_argument("--t0", choices=("stage1", "gt"), default="stage1",
                        help="stage 2's T0: stage 1's pose, or the ground truth (stage 1's PnP "
                             "skipped)")  # fmt: skip
    parser.add_argument("--json", type=Path, default=None)
    parser.add_argument("--markdown", action="store_true", help="print a markdown table")


def parse_pair(text: str) -> tuple[Path, int]:
    bench, _, index = text.partition(":")
    try:
        return Path(bench), int(index or 0)
    except ValueError:
        raise GripInputError("--bench", f"expected BENCH[:I], got {text!r}") from None


def stats(values: list[float]) -> dict[str, float]:
    a = np.asarray(values, np.float64)
    return {"median": float(np.median(a)), "p90": float(np.percentile(a, 90)), "n": int(len(a))}


def summarise(runs: list[dict[str, float | None]]) -> dict[str, dict[str, float]]:
    """Per timing key that ran in every run: {"median", "p90", "n"}."""
    out = {}
    for key in TIMING_KEYS:
        values = [r[key] for r in runs if r.get(key) is not None]
        if values and len(values) == len(runs):
            out[key] = stats([float(v) for v in values])  # type: ignore[arg-type]
    return out


def run(args: argparse.Namespace) -> int:
    from grip import io
    from grip.data.benchmark import load_pairs
    from grip.runtime.bundle import DEFAULT_BUNDLE, source_checkpoint
    from grip.runtime.engine import Registrar

    bundle_dir = DEFAULT_BUNDLE if args.bundle is None else args.bundle
    registrar = Registrar(bundle_dir, intra_op_threads=args.threads)
    torch_model, checkpoint = None, None
    if not args.no_torch:
        from model.commands_register import registration_with_checkpoint
        from model.inference_stage2 import load_any_checkpoint

        checkpoint = args.checkpoint or source_checkpoint(bundle_dir)
        torch_model = load_any_checkpoint(checkpoint)
    report: dict[str, Any] = {"bundle": str(bundle_dir), "model": registrar.model, "threads": args.threads,
                              "runs": args.runs, "t0": args.t0, "load_average": list(os.getloadavg()),
                              "pairs": []}  # fmt: skip
    for text in args.bench:
        bench, index = parse_pair(text)
        pair = load_pairs(bench, "test")[index]
        T0 = pair.T_camera_from_cloud if args.t0 == "gt" else None
        times: dict[str, list[dict[str, float | None]]] = {"bundle": [], "torch": []}
        for i in range(args.warmup + args.runs):
            for engine in ("bundle", "torch") if torch_model is not None else ("bundle",):
                t = time.perf_counter()
                rgb, cloud = io.read_image(pair.image), io.read_cloud(pair.cloud)
                decode = 1000.0 * (time.perf_counter() - t)
                if engine == "bundle":
                    reg = registrar.register(rgb, cloud, pair.K, T0)
                else:
                    reg = registration_with_checkpoint(
                        checkpoint,
                        rgb,
                        cloud,
                        pair.K,
                        initial_pose=T0,
                        loaded=torch_model,
                        threads=args.threads,
                    )
                timings = dict(reg.timings_ms, decode=decode, total=1000.0 * (time.perf_counter() - t))
                if i >= args.warmup:
                    times[engine].append(timings)
        entry = {"pair": f"{bench}:{index}", "image": str(pair.image), "points": int(len(cloud)),
                 "image_hw": list(rgb.shape[:2]), "bundle": summarise(times["bundle"])}  # fmt: skip
        if times["torch"]:
            entry["torch"] = summarise(times["torch"])
            entry["torch_over_bundle"] = (
                entry["torch"]["total"]["median"] / entry["bundle"]["total"]["median"]
            )
        report["pairs"].append(entry)
    print(markdown(report) if args.markdown else json.dumps(report, indent=1))
    if args.json is not None:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(report, indent=1))
    return 0


def markdown(report: dict[str, Any]) -> str:
    """One table per pair: step | bundle median / p90 | torch median / p90."""
    m = report["model"]
    lines = [f"model {m['name']} {m['version']}, {report['threads']} thread(s), {report['runs']} runs, "
             f"T0 {report['t0']}, load average {report['load_average'][0]:.2f}"]  # fmt: skip
    for entry in report["pairs"]:
        h, w = entry["image_hw"]
        lines += ["", f"{entry['pair']} ({w}x{h}, {entry['points']} points)", "",
                  "| step | bundle median ms | bundle p90 ms | torch median ms | torch p90 ms |",
                  "|---|---:|---:|---:|---:|"]  # fmt: skip
        torch_stats = entry.get("torch", {})
        for key in TIMING_KEYS:
            b, t = entry["bundle"].get(key), torch_stats.get(key)
            if b is None and t is None:
                continue

            def cell(s: dict | None, k: str) -> str:
                return "–" if s is None else f"{s[k]:.1f}"

            lines.append(f"| {key} | {cell(b, 'median')} | {cell(b, 'p90')} | {cell(t, 'median')} | "
                         f"{cell(t, 'p90')} |")  # fmt: skip
        if "torch_over_bundle" in entry:
            lines.append(f"\ntorch / bundle (total median): {entry['torch_over_bundle']:.2f}")
    return "\n".join(lines)
