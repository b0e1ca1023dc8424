"""Where the engine's time goes and what the candidate speed-ups buy (issue 27 part 4), in one run so the
ratios share the machine's load.

    python benchmarks/engine_options.py [--bundle NAME=DIR ...] [--pair data/sun3d-bench:0] [--runs 15]
        [--search NAME=STARTS:SCREEN ...] [--profile] [--json OUT]

On one benchmark pair (default: SUN3D pair 0, 640x480, 154k points), interleaving the variants run by run:

- the stage-1 graph of each bundle in onnxruntime: 1 and 2 intra-op threads, graph optimisation BASIC
  instead of the default ALL, and dynamic int8 quantisation of its MatMul / Gemm weights
  (``onnxruntime.quantization.quantize_dynamic``), with the largest output difference against the default
  session (an int8 graph must keep its accuracy: paired IR through ``grip eval --bundle`` before it ships);
- the preprocessing (``grip.runtime.preprocess.prepare``) with the KD-tree queries on 1 thread and on all
  cores (``workers=-1``; the same pyramid);
- one whole registration (``Registrar.register``) per bundle at 1 and 2 threads (onnxruntime and KD-trees),
  and at 2 threads with onnxruntime's pool threads spin-waiting (its default; the engine turns it off); each
  ``--search`` adds the first bundle with its guided starts / screen depth replaced (``GRIP_GUIDED_STARTS`` /
  ``GRIP_GUIDED_SCREEN``).

Prints the median ms of each and its ratio to the first row of its group. ``--profile`` adds onnxruntime's
per-operator time of each bundle's stage-1 graph (one thread), the top operator types and nodes.
"""

from __future__ import annotations

import argparse
import collections
import functools
import json
import tempfile
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import onnxruntime as ort

from export.bench_splat import interleaved_medians
from grip.data.benchmark import load_pairs
from grip.runtime import engine, preprocess
from grip.runtime.engine import Registrar, session_options


def session(path: Path, threads: int, level: str = "all", profile: str | None = None) -> ort.InferenceSession:
    """The engine's session options (grip.runtime.engine.session_options) at ``threads``, with the graph
    optimisation ``level`` ("all", onnxruntime's default, or "basic") and optional profiling."""
    opts = session_options(threads)
    opts.graph_optimization_level = {
        "basic": ort.GraphOptimizationLevel.ORT_ENABLE_BASIC,
        "all": ort.GraphOptimizationLevel.ORT_ENABLE_ALL,
    }[level]
    if profile:
        opts.enable_profiling = True
        opts.profile_file_prefix = profile
    return ort.InferenceSession(str(path), opts, providers=["CPUExecutionProvider"])


def spin_waiting_registrar(bundle: str | Path, threads: int) -> Registrar:
    """A Registrar whose onnxruntime pool threads spin-wait after each run (onnxruntime's default, the
    engine's until session 28; grip.runtime.engine.session_options turns it off)."""
    real = engine.session_options
    engine.session_options = functools.partial(real, spin_wait=True)
    try:
        return Registrar(bundle, intra_op_threads=threads)
    finally:
        engine.session_options = real


def profile_ops(
    path: Path, feeds: dict[str, np.ndarray], folder: Path, runs: int = 5, warmup: int = 2
) -> dict[str, Any]:
    """onnxruntime's per-node kernel time of one graph, one thread, the ``warmup`` first runs left out ->
    {"total", "op_types", "nodes"} in ms per run (the 10 largest of each)."""
    sess = session(path, 1, profile=str(folder / "profile"))
    names = [i.name for i in sess.get_inputs()]
    for _ in range(runs + warmup):
        sess.run(None, {k: feeds[k] for k in names})
    events = json.loads(Path(sess.end_profiling()).read_text())
    starts = sorted(e["ts"] for e in events if e.get("cat") == "Session" and e["name"] == "model_run")
    by_op: collections.Counter[str] = collections.Counter()
    by_node: collections.Counter[str] = collections.Counter()
    for e in events:
        if e.get("cat") == "Node" and e["name"].endswith("_kernel_time") and e["ts"] >= starts[warmup]:
            by_op[e["args"]["op_name"]] += e["dur"] / 1000.0 / runs
            by_node[e["name"].removesuffix("_kernel_time")] += e["dur"] / 1000.0 / runs
    return {"total": sum(by_op.values()), "op_types": dict(by_op.most_common(10)),
            "nodes": dict(by_node.most_common(10))}  # fmt: skip


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--bundle", action="append", metavar="NAME=DIR",
                    help="bundle(s) to time (default: shipped=weights/default.bundle)")  # fmt: skip
    ap.add_argument("--pair", default="data/sun3d-bench:0", metavar="BENCH[:I]")
    ap.add_argument("--runs", type=int, default=15)
    ap.add_argument("--search", action="append", default=[], metavar="NAME=STARTS:SCREEN",
                    help="registration rows of the first bundle with matching.guided_starts / guided_screen "
                    "replaced, e.g. one=1:0, screen1=3:1")  # fmt: skip
    ap.add_argument("--profile", action="store_true")
    ap.add_argument("--json", type=Path, default=None)
    args = ap.parse_args()
    from onnxruntime.quantization import QuantType, quantize_dynamic

    bundles = dict(b.split("=", 1) for b in (args.bundle or ["shipped=weights/default.bundle"]))
    bench, _, index = args.pair.partition(":")
    pair = load_pairs(Path(bench), "test")[int(index or 0)]
    rgb, cloud = pair.read_image(), pair.read_cloud()
    regs = {name: {t: Registrar(d, intra_op_threads=t) for t in (1, 2)} for name, d in bundles.items()}
    spinning = {name: spin_waiting_registrar(d, 2) for name, d in bundles.items()}
    for item in args.search:
        name, _, value = item.partition("=")
        starts, _, screen = value.partition(":")
        try:
            settings = {"guided_starts": int(starts), "guided_screen": int(screen or 0)}
        except ValueError:
            ap.error(f"--search {item!r}: expected NAME=STARTS:SCREEN, e.g. one=1:0")
        regs[name] = {t: Registrar(next(iter(bundles.values())), intra_op_threads=t) for t in (1, 2)}
        for r in regs[name].values():
            r.replace_matching_settings(**settings)
    first = regs[next(iter(regs))][1]
    prep = preprocess.prepare(rgb, cloud, pair.K, first.spec)
    feeds = preprocess.network_feeds(prep.image, prep.pyramid)
    result: dict[str, Any] = {"pair": args.pair, "points": int(len(cloud)), "runs": args.runs,
                              "level0_points": int(len(prep.pyramid.points[0])), "groups": {}}  # fmt: skip
    with tempfile.TemporaryDirectory() as tmp:
        sessions, bundle_of = {}, {}
        for name, d in bundles.items():
            graph = Path(d) / "stage1.onnx"
            int8 = Path(tmp) / f"{name}-int8.onnx"
            quantize_dynamic(
                graph, int8, op_types_to_quantize=["MatMul", "Gemm"], weight_type=QuantType.QInt8
            )
            sessions.update({f"{name} 1 thread": session(graph, 1), f"{name} 2 threads": session(graph, 2),
                             f"{name} BASIC": session(graph, 1, "basic"),
                             f"{name} int8 MatMul": session(int8, 1)})  # fmt: skip
            bundle_of.update({k: name for k in sessions if k not in bundle_of})

        def runner(sess: ort.InferenceSession) -> Callable[[], Any]:
            f = {i.name: feeds[i.name] for i in sess.get_inputs()}
            return lambda: sess.run(None, f)

        stage1 = interleaved_medians({k: runner(s) for k, s in sessions.items()}, args.runs, 2)
        outputs = {k: runner(s)() for k, s in sessions.items()}
        errors = {  # against the bundle's default session (1 thread, level ALL)
            k: max(float(np.abs(a - b).max()) for a, b in zip(out, outputs[f"{bundle_of[k]} 1 thread"]))
            for k, out in outputs.items()
        }
        result["groups"]["stage-1 graph"] = {k: {"ms": v, "max_diff": errors[k]} for k, v in stage1.items()}
        pre = interleaved_medians({
            "KD-trees 1 thread": lambda: preprocess.prepare(rgb, cloud, pair.K, first.spec, workers=1),
            "KD-trees all cores": lambda: preprocess.prepare(rgb, cloud, pair.K, first.spec, workers=-1),
        }, args.runs, 2)  # fmt: skip
        result["groups"]["preprocess"] = {k: {"ms": v} for k, v in pre.items()}
        whole = interleaved_medians({
            f"{name} {t} thread{'s' if t > 1 else ''}": (lambda r=r: r.register(rgb, cloud, pair.K))
            for name, by_t in regs.items() for t, r in by_t.items()
        } | {
            f"{name} 2 threads, spin-waiting (until session 28)": (lambda r=r: r.register(rgb, cloud, pair.K))
            for name, r in spinning.items()
        }, args.runs, 2)  # fmt: skip
        result["groups"]["registration"] = {k: {"ms": v} for k, v in whole.items()}
        if args.profile:
            result["profile"] = {name: profile_ops(Path(d) / "stage1.onnx", feeds, Path(tmp))
                                 for name, d in bundles.items()}  # fmt: skip
    print(
        f"{args.pair}: {result['points']} points, {result['level0_points']} at level 0; median of {args.runs}"
    )
    for group, rows in result["groups"].items():
        print(f"\n| {group} | ms | x first row | max output diff |\n|---|---:|---:|---:|")
        base = next(iter(rows.values()))["ms"]
        for k, row in rows.items():
            diff = f"{row['max_diff']:.2g}" if "max_diff" in row else ""
            print(f"| {k} | {row['ms']:.1f} | {row['ms'] / base:.2f} | {diff} |")
    for name, p in result.get("profile", {}).items():
        print(f"\n{name}: stage-1 graph, 1 thread, ms per operator type (of {p['total']:.1f} ms in kernels):")
        print(", ".join(f"{k} {v:.1f}" for k, v in p["op_types"].items()))
        print("largest nodes: " + ", ".join(f"{k} {v:.1f}" for k, v in p["nodes"].items()))
    if args.json:
        args.json.write_text(json.dumps(result, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
