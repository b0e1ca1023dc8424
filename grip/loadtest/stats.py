"""The load test's shared types and pure functions (no I/O, no httpx): the outcome of one request,
concurrency and loopback checks, percentiles, Prometheus text parsing, per-level and soak reports, the
printed tables. grip.loadtest.runner and grip.loadtest.command build on it; it imports neither."""

from __future__ import annotations

import ipaddress
import math
import re
import socket
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any
from urllib.parse import urlsplit

from grip.errors import GripInputError

PERCENTILES = (50, 90, 99)
STAGE_METRIC = "grip_stage_duration_seconds"
RSS_METRIC = "process_resident_memory_bytes"
PAIR_SOURCES = ("sun3d", "synth")
SERVE_EXTRA_PACKAGES = ("httpx", "httpcore", "anyio", "h11")

Labels = tuple[tuple[str, str], ...]
Samples = dict[tuple[str, Labels], float]


@dataclass(frozen=True)
class Outcome:
    """One request: ``start_s`` (seconds since the level began), ``latency_s`` (client round trip),
    ``status`` (HTTP status, None when no answer came), ``error`` (exception type name when no answer came),
    ``success`` (the 200's ``"success"``, else None), ``server_ms`` (the 200's ``timings_ms.total``)."""

    start_s: float
    latency_s: float
    status: int | None
    error: str | None = None
    success: bool | None = None
    server_ms: float | None = None


# ----------------------------------------------------------------------------- arguments and the guard
def parse_concurrency(text: str) -> list[int]:
    """``"1,2,4,8"`` -> ``[1, 2, 4, 8]`` (positive integers, order kept, duplicates refused)."""
    parts = [p.strip() for p in str(text).split(",")]
    try:
        levels = [int(p) for p in parts]
    except ValueError:
        raise GripInputError(
            "--concurrency", f"expected comma-separated positive integers, got {text!r}"
        ) from None
    if not levels or any(c < 1 for c in levels):
        raise GripInputError("--concurrency", f"every level must be >= 1, got {text!r}")
    if any(c > 256 for c in levels):
        raise GripInputError("--concurrency", f"at most 256 workers per level, got {text!r}")
    if len(set(levels)) != len(levels):
        raise GripInputError("--concurrency", f"a level appears twice in {text!r}")
    return levels


def _is_loopback(address: str) -> bool:
    ip = ipaddress.ip_address(address.split("%")[0])
    if isinstance(ip, ipaddress.IPv6Address) and ip.ipv4_mapped is not None:
        ip = ip.ipv4_mapped
    return ip.is_loopback


def check_loopback(url: str, resolve: Callable[..., list] | None = None) -> str:
    """Refuse a URL whose host does not resolve only to loopback addresses (127.0.0.0/8, ::1); return the
    base URL pinned to the first resolved address (``http://localhost:8000`` -> ``http://127.0.0.1:8000``) so
    that the requests go to the address that was checked. Only name resolution happens here (``resolve`` is
    ``socket.getaddrinfo`` unless given, with its signature). Raises GripInputError with one line."""
    parts = urlsplit(str(url))
    if parts.scheme not in ("http", "https") or not parts.hostname:
        raise GripInputError("--url", f"expected http://HOST:PORT, got {url!r}")
    if parts.path.strip("/") or parts.query or parts.fragment:
        raise GripInputError("--url", f"give the service's base URL without a path, got {url!r}")
    try:
        port = parts.port or (443 if parts.scheme == "https" else 80)
    except ValueError:
        raise GripInputError("--url", f"bad port in {url!r}") from None
    host = parts.hostname
    try:
        infos = (resolve or socket.getaddrinfo)(host, port, type=socket.SOCK_STREAM)
    except (socket.gaierror, UnicodeError, OSError) as exc:
        raise GripInputError(
            "--url", f"cannot resolve {host!r} ({exc}); only loopback targets are allowed"
        ) from None
    addresses = list(dict.fromkeys(info[4][0] for info in infos))
    if not addresses:
        raise GripInputError("--url", f"{host!r} resolves to no address")
    outside = [a for a in addresses if not _is_loopback(a)]
    if outside:
        raise GripInputError(
            "--url",
            f"{host!r} resolves to {', '.join(outside)}, not a loopback address: grip loadtest only targets "
            "this machine (127.0.0.0/8 or ::1)",
        )
    first = addresses[0].split("%")[0]
    netloc = f"[{first}]:{port}" if ":" in first else f"{first}:{port}"
    return f"{parts.scheme}://{netloc}"


# ----------------------------------------------------------------------------- statistics
def percentile(values: Sequence[float], q: float) -> float | None:
    """The ``q``-th percentile (0-100) of ``values`` by linear interpolation between the closest ranks
    (NumPy's default method): rank ``q / 100 * (n - 1)`` of the sorted values. None for no values."""
    if not 0.0 <= q <= 100.0:
        raise ValueError(f"percentile must be in [0, 100], got {q}")
    xs = sorted(float(v) for v in values)
    if not xs:
        return None
    rank = q / 100.0 * (len(xs) - 1)
    lo = math.floor(rank)
    hi = min(lo + 1, len(xs) - 1)
    return xs[lo] + (xs[hi] - xs[lo]) * (rank - lo)


def latency_summary(latencies_s: Sequence[float]) -> dict[str, float | None]:
    """Seconds (n,) -> ``{"p50", "p90", "p99", "mean", "max"}`` in milliseconds (None for each when n = 0)."""
    ms = [1000.0 * float(x) for x in latencies_s]
    out: dict[str, float | None] = {f"p{q}": percentile(ms, q) for q in PERCENTILES}
    out["mean"] = sum(ms) / len(ms) if ms else None
    out["max"] = max(ms) if ms else None
    return out


def least_squares_slope(xs: Sequence[float], ys: Sequence[float]) -> float | None:
    """Slope of the least-squares line through (x, y) (units of y per unit of x); None for fewer than two
    distinct x."""
    n = len(xs)
    if n != len(ys):
        raise ValueError(f"{n} x values and {len(ys)} y values")
    if n < 2:
        return None
    mx, my = sum(xs) / n, sum(ys) / n
    sxx = sum((x - mx) ** 2 for x in xs)
    if sxx == 0.0:
        return None
    return sum((x - mx) * (y - my) for x, y in zip(xs, ys)) / sxx


# ----------------------------------------------------------------------------- Prometheus text format
_SAMPLE = re.compile(r"^([a-zA-Z_:][a-zA-Z0-9_:]*)(\{(.*)\})?\s+(\S+)(\s+\S+)?\s*$")
_LABEL = re.compile(r'\s*([a-zA-Z_][a-zA-Z0-9_]*)\s*=\s*"((?:[^"\\]|\\.)*)"\s*(,|$)')
_UNESCAPE = {"\\\\": "\\", '\\"': '"', "\\n": "\n"}


def _labels(text: str) -> Labels:
    out, pos = [], 0
    while pos < len(text):
        m = _LABEL.match(text, pos)
        if not m:
            raise ValueError(f"bad label set {{{text}}}")
        value = re.sub(r"\\[\\\"n]", lambda e: _UNESCAPE[e.group(0)], m.group(2))
        out.append((m.group(1), value))
        pos = m.end()
    return tuple(sorted(out))


def parse_prometheus(text: str) -> Samples:
    """Prometheus text exposition (``/metrics``) -> ``{(name, sorted ((label, value), ...)): value}``, one
    entry per sample line (comments and blank lines skipped; timestamps ignored; ``+Inf`` / ``NaN`` as
    floats). A malformed line raises ValueError naming it."""
    out: Samples = {}
    for lineno, line in enumerate(text.splitlines(), 1):
        line = line.strip()
        if not line or line.startswith("#"):
            continue
        m = _SAMPLE.match(line)
        if not m:
            raise ValueError(f"line {lineno}: not a Prometheus sample: {line[:120]!r}")
        try:
            labels = _labels(m.group(3) or "")
            value = float(m.group(4))
        except ValueError as exc:
            raise ValueError(f"line {lineno}: {exc}: {line[:120]!r}") from None
        out[(m.group(1), labels)] = value
    return out


def metric_value(samples: Mapping[tuple[str, Labels], float], name: str, **labels: str) -> float | None:
    """The value of sample ``name`` with exactly ``labels`` (None when absent)."""
    return samples.get((name, tuple(sorted(labels.items()))))


def stage_means(
    before: Mapping | None, after: Mapping | None, metric: str = STAGE_METRIC
) -> dict[str, dict] | None:
    """Server time per stage between two scrapes: ``{stage: {"count": n, "mean_ms": ms}}`` from the
    differences of the histogram's ``<metric>_sum`` (seconds) and ``<metric>_count`` per ``stage`` label;
    stages with no new observation are left out, the slowest first. None when either scrape is missing."""
    if before is None or after is None:
        return None
    out: dict[str, dict] = {}
    for (name, labels), count in after.items():
        if name != f"{metric}_count":
            continue
        d_count = count - before.get((name, labels), 0.0)
        if d_count <= 0:
            continue
        d_sum = after.get((f"{metric}_sum", labels), 0.0) - before.get((f"{metric}_sum", labels), 0.0)
        stage = dict(labels).get("stage", "")
        out[stage] = {"count": int(round(d_count)), "mean_ms": 1000.0 * d_sum / d_count}
    return dict(sorted(out.items(), key=lambda kv: -kv[1]["mean_ms"]))


# ----------------------------------------------------------------------------- reports
def error_counts(outcomes: Iterable[Outcome]) -> dict[str, int]:
    """Everything that was not a 200, counted by HTTP status (``"401"``) or, when no answer came, by exception
    type name (``"ConnectError"``, ``"TimeoutError"``)."""
    out: dict[str, int] = {}
    for o in outcomes:
        if o.status == 200:
            continue
        key = str(o.status) if o.status is not None else (o.error or "unknown")
        out[key] = out.get(key, 0) + 1
    return dict(sorted(out.items()))


def level_report(
    concurrency: int, outcomes: Sequence[Outcome], wall_s: float, stop: str, stages: dict | None
) -> dict[str, Any]:
    """One level's numbers (docs/loadtest.md): ``requests`` (answered or failed), ``ok`` (200s), ``wall_s``
    (first launch to last completion), ``throughput_rps`` {``ok``, ``all``}, ``latency_ms`` of the 200s and
    ``latency_all_ms`` of every request ({p50, p90, p99, mean, max}), ``server_total_ms_p50`` (median of the
    200s' ``timings_ms.total``), ``errors`` (error_counts), ``success`` / ``success_share`` (200s with
    ``"success": true``, their share of the 200s), ``stop`` (``"requests"`` or ``"duration"``: what ended the
    launching) and ``stages_ms`` (stage_means)."""
    ok = [o for o in outcomes if o.status == 200]
    successes = sum(1 for o in ok if o.success)
    wall = max(float(wall_s), 1e-9)
    server = [o.server_ms for o in ok if o.server_ms is not None]
    return {
        "concurrency": int(concurrency),
        "requests": len(outcomes),
        "ok": len(ok),
        "wall_s": float(wall_s),
        "throughput_rps": {"ok": len(ok) / wall, "all": len(outcomes) / wall},
        "latency_ms": latency_summary([o.latency_s for o in ok]),
        "latency_all_ms": latency_summary([o.latency_s for o in outcomes]),
        "server_total_ms_p50": percentile(server, 50),
        "errors": error_counts(outcomes),
        "success": successes,
        "success_share": successes / len(ok) if ok else None,
        "stop": stop,
        "stages_ms": stages,
    }


def latency_windows(
    outcomes: Sequence[Outcome], duration_s: float, windows: int = 10
) -> list[dict[str, Any]]:
    """The run cut into ``windows`` equal spans of launch time: per span ``t0_s``, ``t1_s``, ``requests``,
    ``ok`` and ``p50_ms`` of the 200s launched in it (a drift over a soak shows here)."""
    span = max(float(duration_s), 1e-9) / windows
    out = []
    for k in range(windows):
        t0, t1 = k * span, (k + 1) * span
        inside = [o for o in outcomes if t0 <= o.start_s < t1 or (k == windows - 1 and o.start_s >= t1)]
        ok = [1000.0 * o.latency_s for o in inside if o.status == 200]
        out.append(
            {"t0_s": t0, "t1_s": t1, "requests": len(inside), "ok": len(ok), "p50_ms": percentile(ok, 50)}
        )
    return out


def rss_summary(samples: Sequence[tuple[float, float]], warmup_fraction: float = 0.1) -> dict[str, Any]:
    """Resident memory over a soak: ``samples`` ((t seconds since the start, RSS bytes), ...) in time order ->
    ``start_mb`` / ``end_mb`` / ``max_mb`` (MB = 1e6 bytes), ``after_warmup_mb`` (the first sample at or after
    ``warmup_fraction`` of the sampled time), ``growth_after_warmup_mb`` (end minus after-warm-up),
    ``slope_mb_per_min`` (least squares over the samples from the warm-up on), ``samples`` (n) and
    ``warmup_s``. Raises ValueError without samples."""
    if not samples:
        raise ValueError("no RSS samples")
    if not 0.0 <= warmup_fraction < 1.0:
        raise ValueError(f"warm-up fraction must be in [0, 1), got {warmup_fraction}")
    ts = [float(t) for t, _ in samples]
    mb = [float(r) / 1e6 for _, r in samples]
    warmup_s = ts[0] + warmup_fraction * (ts[-1] - ts[0])
    k = next(i for i, t in enumerate(ts) if t >= warmup_s)
    slope = least_squares_slope([t / 60.0 for t in ts[k:]], mb[k:])
    return {
        "samples": len(samples),
        "duration_s": ts[-1] - ts[0],
        "warmup_s": warmup_s - ts[0],
        "start_mb": mb[0],
        "end_mb": mb[-1],
        "max_mb": max(mb),
        "after_warmup_mb": mb[k],
        "growth_mb": mb[-1] - mb[0],
        "growth_after_warmup_mb": mb[-1] - mb[k],
        "slope_mb_per_min": slope,
    }


def _fmt(value: float | None, digits: int = 0) -> str:
    return "-" if value is None else f"{value:,.{digits}f}"


def format_table(levels: Sequence[Mapping[str, Any]], top_stages: int = 4) -> str:
    """The per-level report as a fixed-width text table (one row per level; latencies of the 200s in ms, the
    server's slowest stages by mean ms)."""
    head = ("conc", "requests", "200", "ok/s", "all/s", "p50 ms", "p90 ms", "p99 ms", "success", "errors")
    rows = []
    for lv in levels:
        lat = lv["latency_ms"]
        share = lv["success_share"]
        errors = ", ".join(f"{k}: {v}" for k, v in lv["errors"].items()) or "-"
        thr = lv["throughput_rps"]
        rows.append((str(lv["concurrency"]), str(lv["requests"]), str(lv["ok"]), _fmt(thr["ok"], 2),
                     _fmt(thr["all"], 2), _fmt(lat["p50"]), _fmt(lat["p90"]), _fmt(lat["p99"]),
                     "-" if share is None else f"{100 * share:.0f} %", errors))  # fmt: skip
    widths = [max(len(h), *(len(r[i]) for r in rows)) if rows else len(h) for i, h in enumerate(head)]
    line = lambda cells: "  ".join(c.rjust(w) if i < 9 else c for i, (c, w) in enumerate(zip(cells, widths)))  # noqa: E731
    out = [line(head), line(tuple("-" * w for w in widths))] + [line(r) for r in rows]
    for lv in levels:
        stages = lv.get("stages_ms")
        if stages:
            shown = [(k, v) for k, v in stages.items() if k != "total"][:top_stages]
            total = stages.get("total", {}).get("mean_ms")
            parts = ", ".join(f"{k} {v['mean_ms']:.0f}" for k, v in shown)
            out.append(f"  server, concurrency {lv['concurrency']}: total {_fmt(total)} ms mean ({parts})")
    return "\n".join(out)


def format_soak(soak: Mapping[str, Any]) -> str:
    """The soak's memory summary in a few lines."""
    rss = soak["rss"]
    slope = rss["slope_mb_per_min"]
    return "\n".join(
        [
            f"soak: {soak['level']['requests']} requests at concurrency {soak['level']['concurrency']} in "
            f"{soak['level']['wall_s']:.0f} s, {rss['samples']} RSS samples",
            f"  RSS start {rss['start_mb']:.1f} MB, after warm-up ({rss['warmup_s']:.0f} s) "
            f"{rss['after_warmup_mb']:.1f} MB, "
            f"end {rss['end_mb']:.1f} MB, max {rss['max_mb']:.1f} MB",
            f"  growth after warm-up {rss['growth_after_warmup_mb']:+.1f} MB, slope "
            + ("-" if slope is None else f"{slope:+.3f} MB/min"),
        ]
    )


# ----------------------------------------------------------------------------- the command
def rounded(value: Any, digits: int = 3) -> Any:
    """``value`` (nested dicts / lists / tuples of numbers and strings) with every float rounded to ``digits``
    decimals (the JSON report; microseconds do not mean anything here)."""
    if isinstance(value, float):
        return round(value, digits)
    if isinstance(value, Mapping):
        return {k: rounded(v, digits) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [rounded(v, digits) for v in value]
    return value
