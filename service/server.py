"""Run the service with uvicorn: ``run(settings)`` (``grip serve`` and ``python -m service``)."""

from __future__ import annotations

import uvicorn

from service import logs
from service.app import create_app
from service.settings import Settings


def run(settings: Settings) -> None:
    """Serve until interrupted (JSON logs at ``settings.log_level``)."""
    logs.configure(settings.log_level)
    app = create_app(settings)
    # on SIGTERM uvicorn stops accepting, lets in-flight requests finish (up to graceful_timeout_s), exits 0
    uvicorn.run(app, host=settings.host, port=settings.port, log_config=None, access_log=False,
                log_level=settings.log_level,
                timeout_graceful_shutdown=settings.graceful_timeout_s)  # fmt: skip


def main() -> None:
    run(Settings())


if __name__ == "__main__":  # pragma: no cover
    main()
