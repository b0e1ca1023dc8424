"""``grip loadtest --url URL [--concurrency 1,2,4,8] [--requests N] [--duration S] [--json OUT]
[--plot OUT.png] [--soak SECONDS]``: load-test a running GRIP service on this machine (docs/loadtest.md).

For each concurrency level C, C asyncio workers send ``POST /register`` with real registration payloads (a few
different pairs, each encoded once, requests rotating through them) until N requests were launched or S
seconds passed, whichever comes first; requests in flight then finish or are cut by ``--timeout``. Per level:
throughput (completed 200s and all answers per second), p50 / p90 / p99 of the client-side round trip, errors
by HTTP status and by exception type, the share of 200s with ``"success": true``, and the server's mean time
per stage over that level (``/metrics`` scraped before and after, the stage histograms' ``_sum`` / ``_count``
differenced). ``--soak SECONDS`` runs one concurrency for that long and samples the server's resident memory
(``process_resident_memory_bytes``) instead.

Only loopback targets: a URL whose host does not resolve to 127.0.0.0/8 or ::1 is refused before any request.

This module holds the command; ``grip.loadtest.stats`` the shared types and the pure functions (percentiles,
Prometheus text parsing, the per-level and soak reports, the table); ``grip.loadtest.runner`` the asyncio
runner and the payloads (httpx, the ``serve`` extra); ``grip.loadtest.plot`` the PNGs (matplotlib, the
``dev`` extra; skipped with a note when absent). Imports go one way: stats <- runner, plot <- command.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from grip.errors import GripError, GripInputError
from grip.loadtest.stats import (
    PAIR_SOURCES,
    SERVE_EXTRA_PACKAGES,
    check_loopback,
    format_soak,
    format_table,
    parse_concurrency,
    rounded,
)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--url",
        required=True,
        help="the service's base URL on this machine, e.g. http://127.0.0.1:8000 (loopback hosts only)",
    )
    parser.add_argument(
        "--concurrency",
        default=None,
        metavar="C1,C2,...",
        help="concurrency levels (default 1,2,4,8; with --soak one level, default 2)",
    )
    parser.add_argument(
        "--requests", type=int, default=20, metavar="N", help="most requests launched per level (default 20)"
    )
    parser.add_argument(
        "--duration",
        type=float,
        default=120.0,
        metavar="S",
        help="most seconds of launching per level (default 120)",
    )
    parser.add_argument(
        "--timeout",
        type=float,
        default=120.0,
        metavar="S",
        help="per-request limit in seconds; a request cut counts as TimeoutError (default 120)",
    )
    parser.add_argument(
        "--pairs",
        default="sun3d,synth",
        metavar="SOURCES",
        help="payload sources, comma-separated: sun3d (3 real SUN3D pairs from tests/fixtures/real), "
        "synth (2 rendered 320x240 pairs) (default: both)",
    )
    parser.add_argument(
        "--bench",
        action="append",
        default=[],
        metavar="BENCH[:SPLIT[:N]]",
        help="also send the first N (default 4) pairs of a benchmark split (default test)",
    )
    parser.add_argument(
        "--no-correspondences",
        action="store_true",
        help="ask for answers without the correspondence arrays (return_correspondences false)",
    )
    parser.add_argument(
        "--api-key",
        default=os.environ.get("GRIP_API_KEY"),
        help="the service's API key (default $GRIP_API_KEY)",
    )
    parser.add_argument(
        "--soak",
        type=float,
        default=None,
        metavar="SECONDS",
        help="soak mode: run one concurrency for SECONDS and sample the server's RSS",
    )
    parser.add_argument(
        "--sample-interval",
        type=float,
        default=None,
        metavar="S",
        help="seconds between RSS samples in a soak (default: soak / 60, within [0.5, 10])",
    )
    parser.add_argument(
        "--warmup-fraction",
        type=float,
        default=0.1,
        help="share of the soak before the RSS growth is measured from (default 0.1)",
    )
    parser.add_argument(
        "--wait-ready",
        type=float,
        default=60.0,
        metavar="S",
        help="seconds to wait for /readyz before giving up (default 60)",
    )
    parser.add_argument("--json", type=Path, default=None, metavar="OUT", help="write the report JSON here")
    parser.add_argument(
        "--plot",
        type=Path,
        default=None,
        metavar="OUT.png",
        help="latency percentiles and throughput against concurrency (soak: RSS over time); "
        "needs matplotlib (the dev extra)",
    )
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")


def _check_args(args: argparse.Namespace) -> list[int]:
    if args.requests < 1:
        raise GripInputError("--requests", f"must be >= 1, got {args.requests}")
    for name in ("duration", "timeout", "wait_ready"):
        value = getattr(args, name)
        if not (math.isfinite(value) and value > 0):
            raise GripInputError(f"--{name.replace('_', '-')}", f"must be a positive number, got {value}")
    if args.soak is not None and not (math.isfinite(args.soak) and args.soak > 0):
        raise GripInputError("--soak", f"must be a positive number of seconds, got {args.soak}")
    if args.sample_interval is not None and not (
        math.isfinite(args.sample_interval) and args.sample_interval > 0
    ):
        raise GripInputError("--sample-interval", f"must be a positive number, got {args.sample_interval}")
    if not 0.0 <= args.warmup_fraction < 1.0:
        raise GripInputError("--warmup-fraction", f"must be in [0, 1), got {args.warmup_fraction}")
    default = "2" if args.soak is not None else "1,2,4,8"
    levels = parse_concurrency(args.concurrency or default)
    if args.soak is not None and len(levels) != 1:
        raise GripInputError("--concurrency", f"a soak runs at one concurrency, got {args.concurrency!r}")
    sources = [s.strip() for s in args.pairs.split(",") if s.strip()]
    unknown = [s for s in sources if s not in PAIR_SOURCES]
    if unknown or (not sources and not args.bench):
        raise GripInputError("--pairs", f"choose from {', '.join(PAIR_SOURCES)} (got {args.pairs!r})")
    args.pair_sources = sources
    return levels


def _write_json(path: Path, report: Mapping[str, Any]) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(rounded(report), indent=2) + "\n")


def run(args: argparse.Namespace) -> int:
    levels = _check_args(args)
    base_url = check_loopback(args.url)
    try:
        from grip.loadtest import runner
    except ModuleNotFoundError as exc:
        if (exc.name or "").partition(".")[0] in SERVE_EXTRA_PACKAGES:
            raise GripError(
                f"needs the serve extra (missing package {exc.name!r}: pip install -e '.[serve]')"
            ) from None
        raise
    report = runner.load_test(base_url, levels, args)
    print(format_table(report["levels"]) if "levels" in report else format_soak(report["soak"]))
    if args.json is not None:
        _write_json(args.json, report)
        print(f"report -> {args.json}")
    if args.plot is not None:
        from grip.loadtest import plot as loadtest_plot

        try:
            drawn = loadtest_plot.plot_report(report, args.plot)
        except ModuleNotFoundError as exc:
            print(
                f"grip loadtest: no plot: needs matplotlib (the dev extra; missing {exc.name!r})",
                file=sys.stderr,
            )
        else:
            print(f"plot -> {drawn}")
    answered = report["levels"] if "levels" in report else [report["soak"]["level"]]
    if not any(lv["ok"] for lv in answered):
        print("grip loadtest: no request got a 200 (see the errors column)", file=sys.stderr)
        return 1
    return 0
