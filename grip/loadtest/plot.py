"""The PNGs of ``grip loadtest --plot`` (matplotlib, the ``dev`` extra, imported here only: a missing
matplotlib raises ModuleNotFoundError, which the command reports and skips). Figures are drawn with the object
API and the Agg canvas, so no pyplot state or display is touched."""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path
from typing import Any


def _figure(width: float, height: float):
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(width, height), dpi=110)
    FigureCanvasAgg(fig)
    return fig


def plot_levels(levels: list[Mapping[str, Any]], path: Path, title: str = "") -> Path:
    """Two panels against concurrency: p50 / p90 / p99 round trip of the 200s (ms) and throughput (200s and
    all answers per second). Writes ``path`` (PNG)."""
    fig = _figure(10.0, 4.0)
    lat, thr = fig.subplots(1, 2)
    cs = [lv["concurrency"] for lv in levels]
    for q, style in (("p50", "o-"), ("p90", "s--"), ("p99", "^:")):
        ys = [lv["latency_ms"][q] for lv in levels]
        lat.plot(
            [c for c, y in zip(cs, ys) if y is not None], [y for y in ys if y is not None], style, label=q
        )
    lat.set(xlabel="concurrency", ylabel="round trip of the 200s (ms)", title="latency")
    thr.plot(cs, [lv["throughput_rps"]["ok"] for lv in levels], "o-", label="200s")
    thr.plot(cs, [lv["throughput_rps"]["all"] for lv in levels], "x--", label="all answers")
    thr.set(xlabel="concurrency", ylabel="requests / s", title="throughput")
    for ax in (lat, thr):
        ax.set_xscale("log", base=2)
        ax.set_xticks(cs, [str(c) for c in cs])
        ax.set_ylim(bottom=0)
        ax.grid(alpha=0.3)
        ax.legend()
    if title:
        fig.suptitle(title)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path)
    return path


def plot_rss(soak: Mapping[str, Any], path: Path, title: str = "") -> Path:
    """The server's resident memory (MB) over the soak, the warm-up boundary and the least-squares line after
    it. Writes ``path`` (PNG)."""
    fig = _figure(8.0, 4.0)
    ax = fig.subplots()
    ts = [t for t, _ in soak["rss_samples"]]
    mb = [v / 1e6 for _, v in soak["rss_samples"]]
    ax.plot(ts, mb, ".-", label="RSS")
    rss = soak["rss"]
    ax.axvline(ts[0] + rss["warmup_s"], color="grey", ls="--", label="end of warm-up")
    if rss["slope_mb_per_min"] is not None:
        t0 = ts[0] + rss["warmup_s"]
        after = [(t, m) for t, m in zip(ts, mb) if t >= t0]
        mt = sum(t for t, _ in after) / len(after)
        mm = sum(m for _, m in after) / len(after)
        slope_s = rss["slope_mb_per_min"] / 60.0
        ends = [after[0][0], after[-1][0]]
        ax.plot(ends, [mm + slope_s * (t - mt) for t in ends], "r-",
                label=f"fit {rss['slope_mb_per_min']:+.3f} MB/min")  # fmt: skip
    ax.set(xlabel="seconds", ylabel="server RSS (MB)",
           title=title or f"soak at concurrency {soak['level']['concurrency']}: growth after warm-up "
           f"{rss['growth_after_warmup_mb']:+.1f} MB")  # fmt: skip
    ax.grid(alpha=0.3)
    ax.legend()
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path)
    return path


def plot_report(report: Mapping[str, Any], path: Path) -> Path:
    """The plot of a grip loadtest report: levels -> plot_levels, a soak -> plot_rss."""
    path = Path(path)
    if "soak" in report:
        return plot_rss(report["soak"], path)
    return plot_levels(report["levels"], path, title=f"grip loadtest {report['url']}")
