#!/usr/bin/env bash
# Build the service image (make docker): docker/build.sh [TAG], default grip-serve:<version> and grip-serve:latest.
#
# Uses the engine DOCKER_HOST points at if one answers; otherwise starts the private one (docker/engine.sh,
# installed with docker.io if missing; left running: docker/engine.sh stop). Without a reachable registry the
# base image is bootstrapped locally (docker/bootstrap-base.sh). A TLS-intercepting proxy's CA
# (/etc/ssl/certs/ca-certificates.crt, or GRIP_PIP_CERT) goes to pip as a BuildKit secret, never into a layer.
set -euo pipefail
cd "$(dirname "$0")/.."

DOCKER=/usr/bin/docker
export DOCKER_BUILDKIT=1
version="$(sed -n 's/^version = "\(.*\)"/\1/p' pyproject.toml | head -n 1)"
tag="${1:-grip-serve:$version}"

if ! { [ -x "$DOCKER" ] && "$DOCKER" version >/dev/null 2>&1; }; then
  docker/engine.sh install
  docker/engine.sh start
  eval "$(docker/engine.sh env)"
fi

if ! "$DOCKER" image inspect debian:bookworm-slim >/dev/null 2>&1; then
  if ! timeout 60 "$DOCKER" pull debian:bookworm-slim >/dev/null 2>&1; then
    echo "build.sh: debian:bookworm-slim cannot be pulled; bootstrapping it locally" >&2
    docker/bootstrap-base.sh
  fi
fi

secret=()
cert="${GRIP_PIP_CERT:-/etc/ssl/certs/ca-certificates.crt}"
if [ -s "$cert" ]; then secret=(--secret "id=pip_cert,src=$cert"); fi

start=$(date +%s)
"$DOCKER" build --network=host -f docker/Dockerfile "${secret[@]}" -t "$tag" -t grip-serve:latest .
echo "build.sh: built $tag in $(($(date +%s) - start)) s, $("$DOCKER" image inspect -f '{{.Size}}' "$tag" | awk '{printf "%.0f MB", $1 / 1e6}')"
