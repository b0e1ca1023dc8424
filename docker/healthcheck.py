"""The image's HEALTHCHECK: GET /healthz on the address the service binds (GRIP_HOST / GRIP_PORT); exit 0 on a
200, 1 otherwise. Standard library only (the image has no curl)."""

import os
import sys
import urllib.request

host = os.environ.get("GRIP_HOST", "127.0.0.1")
host = {"": "127.0.0.1", "0.0.0.0": "127.0.0.1", "::": "::1"}.get(host, host)
if ":" in host:
    host = f"[{host}]"
url = f"http://{host}:{os.environ.get('GRIP_PORT', '8000')}/healthz"
try:
    with urllib.request.urlopen(url, timeout=float(os.environ.get("GRIP_HEALTHCHECK_TIMEOUT_S", "3"))) as r:
        sys.exit(0 if r.status == 200 else 1)
except Exception as exc:  # any failure is "unhealthy"; say why in `docker inspect`'s health log
    print(f"{url}: {exc}", file=sys.stderr)
    sys.exit(1)
