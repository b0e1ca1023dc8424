"""``grip serve [--bundle DIR] [--host 127.0.0.1] [--port 8000]``: run the HTTP registration service
(service/, needs the ``serve`` extra). Every other setting comes from ``GRIP_*`` environment variables
(docs/service.md); these options override ``GRIP_BUNDLE`` / ``GRIP_HOST`` / ``GRIP_PORT``. A bad setting or a
folder that is not a bundle stops it at once (exit 2); the bundle's graphs load after the port is open
(``/healthz`` answers at once, ``/readyz`` once the model is loaded and warmed up)."""

from __future__ import annotations

import argparse
from pathlib import Path

from grip.errors import GripInputError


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
    from pydantic import ValidationError

    from grip.runtime.bundle import load_bundle
    from service.server import run as serve  # the one reach into service/
    from service.settings import Settings

    overrides = {
        k: v for k, v in (("bundle", args.bundle), ("host", args.host), ("port", args.port)) if v is not None
    }
    try:
        settings = Settings(**overrides)
    except ValidationError as exc:
        problems = "; ".join(f"GRIP_{'_'.join(map(str, e['loc'])).upper()}: {e['msg']}" for e in exc.errors())
        raise GripInputError("settings", problems) from None
    load_bundle(settings.bundle, verify=False)  # fail fast on a wrong folder; sha256s are checked at load
    serve(settings)
    return 0
