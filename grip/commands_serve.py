"""``grip serve [--bundle DIR] [--host 127.0.0.1] [--port 8000]``: run the HTTP registration service
(service/, needs the ``serve`` extra). Every other setting comes from ``GRIP_*`` environment variables
(docs/service.md); these options override ``GRIP_BUNDLE`` / ``GRIP_HOST`` / ``GRIP_PORT``."""

from __future__ import annotations

import argparse
from pathlib import Path


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--bundle",
        type=Path,
        default=None,
        help="bundle folder (default: $GRIP_BUNDLE, else the shipped one)",
    )
    parser.add_argument("--host", default=None, help="address to bind (default: $GRIP_HOST, else 127.0.0.1)")
    parser.add_argument("--port", type=int, default=None, help="port (default: $GRIP_PORT, else 8000)")


def run(args: argparse.Namespace) -> int:
    from service.server import run as serve  # the one reach into service/
    from service.settings import Settings

    overrides = {
        k: v for k, v in (("bundle", args.bundle), ("host", args.host), ("port", args.port)) if v is not None
    }
    serve(Settings(**overrides))
    return 0
