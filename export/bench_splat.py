"""``grip bench splat``: time the Gaussian splatter — NumPy kernel, torch op forward and
forward+backward, and the split ONNX route (a toy graph: Linear -> GaussianSplat -> 1x1 Conv).

Every implementation runs on the same seeded inputs (``grip.splat.random_splat_inputs``: primitives
1–4 m in front of a 7-Scenes camera whose K is resized to the grid), timed round-robin (so that load
drift hits all alike), with one thread count: ``--threads`` (default: the number of threads NumPy's
OpenBLAS uses) is applied to torch (``torch.set_num_threads``), OpenBLAS (through its
``set_num_threads`` symbol), OpenCV and onnxruntime (intra-op). NumPy's own elementwise loops are
single-threaded whatever the setting.

Split route: ``split_ms`` is the median of ``SplitSession.run``; the overhead it adds over running the
parts by hand is given twice: ``split_overhead_min_ms`` = min(split) − min(part A) − min(kernel) −
min(part B), each timed bare in the same loop (robust to load spikes, still noisy at the ±1 ms level
when the kernel takes ~100 ms on a busy machine), and ``split_glue_ms`` = the time inside
``SplitSession.run`` spent outside the two ORT calls and the kernel (feed checks, dict plumbing,
dtype casts), measured directly. ``split_overhead_paired_ms`` (JSON only) is the median of the
per-iteration differences.

Memory: ``numpy_peak_mb`` is tracemalloc's peak over one ``gaussian_splat`` call (NumPy arrays; the
OpenBLAS work buffer is not traced); ``torch_saved_mb`` is the size of the tensors autograd saves when
the backward recomputes ``model.splat.splat_function`` (what the op's backward holds at its peak).
"""

from __future__ import annotations

import argparse
import ctypes
import json
import re
import statistics
import tempfile
import time
import tracemalloc
from collections.abc import Callable
from pathlib import Path

import numpy as np

from grip.splat import gaussian_splat, random_splat_inputs


# ----------------------------------------------------------------------------- threads
def _openblas() -> ctypes.CDLL | None:
    """NumPy's OpenBLAS library handle (already loaded), or None when it cannot be found."""
    try:
        maps = Path("/proc/self/maps").read_text()
    except OSError:
        return None
    for path in sorted(set(re.findall(r"(/\S*openblas\S*\.so\S*)", maps))):
        lib = ctypes.CDLL(path)
        if hasattr(lib, "scipy_openblas_set_num_threads64_"):
            return lib
    return None


def blas_threads() -> int | None:
    """Threads NumPy's OpenBLAS uses now (None if unknown)."""
    lib = _openblas()
    return int(lib.scipy_openblas_get_num_threads64_()) if lib is not None else None


def set_threads(n: int) -> dict[str, int | None]:
    """Use ``n`` threads in torch, OpenBLAS, OpenCV and (later sessions of) onnxruntime."""
    import cv2
    import torch

    torch.set_num_threads(n)
    cv2.setNumThreads(n)
    lib = _openblas()
    if lib is not None:
        lib.scipy_openblas_set_num_threads64_(ctypes.c_int(n))
    return {
        "torch": torch.get_num_threads(),
        "openblas": blas_threads(),
        "opencv": cv2.getNumThreads(),
        "ort": n,
    }


# ----------------------------------------------------------------------------- timing helpers
def _median_ms(fn: Callable[[], object], repeat: int, warmup: int) -> float:
    for _ in range(warmup):
        fn()
    times = []
    for _ in range(repeat):
        t = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t)
    return statistics.median(times) * 1e3


def _numpy_peak_mb(inp: dict[str, np.ndarray], h: int, w: int) -> float:
    tracemalloc.start()
    try:
        gaussian_splat(**inp, height=h, width=w)
        return tracemalloc.get_traced_memory()[1] / 2**20
    finally:
        tracemalloc.stop()


def _torch_saved_mb(tin: dict, h: int, w: int) -> float:
    import torch

    from model.splat import splat_function

    seen: dict[tuple[int, int], int] = {}

    def pack(t: torch.Tensor) -> torch.Tensor:
        if t.device.type == "cpu" and t.numel():
            seen[(t.untyped_storage().data_ptr(), t.storage_offset())] = t.numel() * t.element_size()
        return t

    leaves = {k: v.detach().requires_grad_(k in _GRAD_INPUTS) for k, v in tin.items()}
    with torch.autograd.graph.saved_tensors_hooks(pack, lambda t: t):
        splat_function(**leaves, height=h, width=w)
    return sum(seen.values()) / 2**20


_GRAD_INPUTS = ("means", "covariances", "opacities", "features")


# ----------------------------------------------------------------------------- split ONNX route
def _toy_graph(c: int, h: int, w: int, d: int, folder: Path) -> Path:
    """Export Linear(d -> C) -> GaussianSplat -> Conv1x1(C -> 16) with a dynamic N; returns the path."""
    import torch
    from torch import nn

    from export.splat_op import export_with_splat
    from model.splat import gaussian_splat as splat_op

    class ToySplatNet(nn.Module):
        def __init__(self) -> None:
            super().__init__()
            self.lin = nn.Linear(d, c)
            self.conv = nn.Conv2d(c, 16, 1)

        def forward(self, emb, means, covariances, opacities, K, T_camera_from_world):  # noqa: N803
            feat, alpha = splat_op(means, covariances, opacities, self.lin(emb), K, T_camera_from_world, h, w)
            return self.conv(feat[None])[0], alpha

    torch.manual_seed(0)
    net = ToySplatNet().eval()
    n = 300
    args = (
        torch.randn(n, d),
        torch.randn(n, 3) + torch.tensor([0.0, 0.0, 3.0]),
        torch.eye(3).expand(n, 3, 3).contiguous() * 0.01,
        torch.rand(n),
        torch.tensor([[50.0, 0, w / 2], [0, 50.0, h / 2], [0, 0, 1]]),
        torch.eye(4),
    )
    dim = torch.export.Dim("N", min=1)
    path = folder / f"toy_splat_c{c}_{h}x{w}.onnx"
    export_with_splat(
        net, args, path, dynamic_shapes=({0: dim}, {0: dim}, {0: dim}, {0: dim}, None, None),
        input_names=["emb", "means", "covariances", "opacities", "K", "T_camera_from_world"],
    )  # fmt: skip
    return path


def _split_times(path: Path, inp: dict[str, np.ndarray], d: int, h: int, w: int, repeat: int, warmup: int,
                 threads: int) -> dict[str, float]:  # fmt: skip
    from grip.runtime.onnx_split import SplitSession

    sess = SplitSession(path, intra_op_num_threads=threads)
    rng = np.random.default_rng(1)
    feeds = {
        "emb": rng.normal(size=(len(inp["means"]), d)).astype(np.float32),
        "means": inp["means"],
        "covariances": inp["covariances"],
        "opacities": inp["opacities"],
        "K": inp["K"].astype(np.float32),
        "T_camera_from_world": inp["T_camera_from_world"].astype(np.float32),
    }
    a_feeds = {k: feeds[k] for k in sess._a_inputs}
    feat = sess._sess_a.run(sess._a_outputs, a_feeds)[0]
    kin = {k: feeds[k] for k in ("means", "covariances", "opacities", "K", "T_camera_from_world")}
    splat_out = gaussian_splat(features=feat, height=h, width=w, **kin)
    b_feeds = dict(zip(sess._b_inputs, splat_out))
    for _ in range(warmup):
        sess.run(feeds)
    total, glue, paired, a_ms, b_ms, k_ms = [], [], [], [], [], []
    for _ in range(repeat):  # interleaved, so drift cancels in the paired difference
        t0 = time.perf_counter()
        sess.run(feeds)
        t1 = time.perf_counter()
        sess._sess_a.run(sess._a_outputs, a_feeds)
        t2 = time.perf_counter()
        gaussian_splat(features=feat, height=h, width=w, **kin)
        t3 = time.perf_counter()
        sess._sess_b.run(sess._b_outputs, b_feeds)
        t4 = time.perf_counter()
        tm = sess.timings
        total.append((t1 - t0) * 1e3)
        glue.append(tm["overhead"])
        a_ms.append((t2 - t1) * 1e3)
        k_ms.append((t3 - t2) * 1e3)
        b_ms.append((t4 - t3) * 1e3)
        paired.append(((t1 - t0) - (t4 - t1)) * 1e3)
    med = statistics.median
    return {
        "split_ms": med(total),
        "part_a_ms": med(a_ms),
        "part_b_ms": med(b_ms),
        "kernel_in_split_loop_ms": med(k_ms),
        "split_overhead_paired_ms": med(paired),
        "split_overhead_min_ms": min(total) - min(a_ms) - min(k_ms) - min(b_ms),
        "split_glue_ms": med(glue),
    }


# ----------------------------------------------------------------------------- command
def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--n", type=int, nargs="+", default=[256, 512, 1024], help="numbers of primitives")
    parser.add_argument("--grids", nargs="+", default=["34x45", "60x80"], help="grids HxW")
    parser.add_argument("--channels", type=int, nargs="+", default=[64, 128], help="feature channels C")
    parser.add_argument("--repeat", type=int, default=10, help="timed runs per measurement (median)")
    parser.add_argument("--warmup", type=int, default=2)
    parser.add_argument(
        "--threads",
        type=int,
        default=None,
        help="threads for torch/OpenBLAS/OpenCV/ORT (default: OpenBLAS's)",
    )
    parser.add_argument("--no-onnx", action="store_true", help="skip the split ONNX route (no export)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--json", type=Path, default=None, help="write the rows and settings as JSON")
    parser.add_argument("--markdown", type=Path, default=None, help="write the table as Markdown")


def _grid(text: str) -> tuple[int, int]:
    h, w = text.lower().split("x")
    return int(h), int(w)


def interleaved_medians(fns: dict[str, Callable[[], object]], repeat: int, warmup: int) -> dict[str, float]:
    """Median ms of each function, timed round-robin so that machine load drifts hit all alike."""
    for _ in range(warmup):
        for fn in fns.values():
            fn()
    times: dict[str, list[float]] = {k: [] for k in fns}
    for _ in range(repeat):
        for k, fn in fns.items():
            t = time.perf_counter()
            fn()
            times[k].append(time.perf_counter() - t)
    return {k: statistics.median(v) * 1e3 for k, v in times.items()}


def bench_config(n: int, c: int, h: int, w: int, args: argparse.Namespace) -> dict:
    """Timings and memory of NumPy / torch fwd / torch fwd+bwd for one (N, C, H, W)."""
    import torch

    from model.splat import gaussian_splat as splat_op

    inp = random_splat_inputs(n, c, h, w, seed=args.seed)
    tin = {k: torch.from_numpy(np.ascontiguousarray(v, dtype=np.float32)) for k, v in inp.items()}
    leaves = {k: v.clone().requires_grad_(k in _GRAD_INPUTS) for k, v in tin.items()}
    gen = torch.Generator().manual_seed(0)
    gf, ga = torch.randn(c, h, w, generator=gen), torch.randn(h, w, generator=gen)

    def numpy_fwd() -> None:
        gaussian_splat(**inp, height=h, width=w)

    def torch_fwd() -> None:
        with torch.no_grad():
            splat_op(**tin, height=h, width=w)

    def torch_fwd_bwd() -> None:
        f, a = splat_op(**leaves, height=h, width=w)
        ((f * gf).sum() + (a * ga).sum()).backward()

    med = interleaved_medians(
        {"numpy_ms": numpy_fwd, "torch_fwd_ms": torch_fwd, "torch_fwd_bwd_ms": torch_fwd_bwd},
        args.repeat,
        args.warmup,
    )
    row: dict = {"N": n, "grid": f"{h}x{w}", "C": c, **med}
    row["numpy_over_torch_fwd"] = row["numpy_ms"] / row["torch_fwd_ms"]
    with torch.no_grad():
        ref = splat_op(**tin, height=h, width=w)[0].numpy()
    got = gaussian_splat(**inp, height=h, width=w)[0]
    row["max_rel_diff_numpy_torch"] = float(np.abs(got - ref).max() / np.abs(ref).max())
    row["numpy_peak_mb"] = _numpy_peak_mb(inp, h, w)
    row["torch_saved_mb"] = _torch_saved_mb(tin, h, w)
    return row


def run_bench(args: argparse.Namespace) -> dict:
    import torch

    threads = args.threads if args.threads is not None else (blas_threads() or torch.get_num_threads())
    settings = set_threads(threads)
    d = 32
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for h, w in map(_grid, args.grids):
            for c in args.channels:
                graph = None if args.no_onnx else _toy_graph(c, h, w, d, Path(tmp))
                for n in args.n:
                    row = bench_config(n, c, h, w, args)
                    if graph is not None:
                        inp = random_splat_inputs(n, c, h, w, seed=args.seed)
                        row.update(_split_times(graph, inp, d, h, w, args.repeat, args.warmup, threads))
                    rows.append(row)
                    print(_format_row(row), flush=True)
    load = Path("/proc/loadavg").read_text().split()[:3] if Path("/proc/loadavg").exists() else None
    settings = {"threads": settings, "repeat": args.repeat, "seed": args.seed, "loadavg_at_end": load}
    return {"settings": settings, "rows": rows}


_COLUMNS = [
    ("N", "N", "{}"),
    ("grid", "grid", "{}"),
    ("C", "C", "{}"),
    ("numpy_ms", "NumPy ms", "{:.1f}"),
    ("torch_fwd_ms", "torch fwd ms", "{:.1f}"),
    ("numpy_over_torch_fwd", "NumPy / torch fwd", "{:.2f}"),
    ("torch_fwd_bwd_ms", "torch fwd+bwd ms", "{:.1f}"),
    ("split_ms", "split ONNX ms", "{:.1f}"),
    ("split_overhead_min_ms", "split − parts ms (min)", "{:.2f}"),
    ("split_glue_ms", "split glue ms", "{:.3f}"),
    ("numpy_peak_mb", "NumPy peak MB", "{:.1f}"),
    ("torch_saved_mb", "torch saved MB", "{:.1f}"),
]


def _format_row(row: dict) -> str:
    return "  ".join(f"{label}={fmt.format(row[k])}" for k, label, fmt in _COLUMNS if k in row)


def to_markdown(result: dict) -> str:
    cols = [c for c in _COLUMNS if any(c[0] in r for r in result["rows"])]
    lines = ["| " + " | ".join(label for _, label, _ in cols) + " |", "|" + "---|" * len(cols)]
    for r in result["rows"]:
        lines.append("| " + " | ".join(fmt.format(r[k]) if k in r else "" for k, _, fmt in cols) + " |")
    t = result["settings"]["threads"]
    lines.append("")
    lines.append(
        f"threads: torch {t['torch']}, OpenBLAS {t['openblas']}, OpenCV {t['opencv']}, ORT {t['ort']}; "
        f"median of {result['settings']['repeat']} runs; load average {result['settings']['loadavg_at_end']}"
    )
    return "\n".join(lines) + "\n"


def run(args: argparse.Namespace) -> int:
    result = run_bench(args)
    md = to_markdown(result)
    print()
    print(md)
    if args.json:
        args.json.write_text(json.dumps(result, indent=2))
    if args.markdown:
        args.markdown.write_text(md)
    return 0
