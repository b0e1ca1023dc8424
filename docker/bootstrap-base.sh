#!/usr/bin/env bash
# Make `FROM debian:bookworm-slim` resolve without a registry (../shared/CONTAINERS.md): build an equivalent
# minimal Debian 12 root file system with mmdebstrap and `docker import` it under that name.
#
#   docker/bootstrap-base.sh            import the base unless the engine already has debian:bookworm-slim
#   docker/bootstrap-base.sh --force    rebuild the tarball and re-import
#
# The tarball is cached in GRIP_BASE_CACHE (default ~/.cache/grip/base, outside the repository), so a second
# run only imports it. Talks to the engine named by DOCKER_HOST (eval "$(docker/engine.sh env)").
# On a machine that can pull from Docker Hub, skip this: the official image is the same Debian release.
set -euo pipefail

IMAGE=debian:bookworm-slim
CACHE="${GRIP_BASE_CACHE:-${XDG_CACHE_HOME:-$HOME/.cache}/grip/base}"
TARBALL="$CACHE/debian-bookworm-minbase.tar"
DOCKER=/usr/bin/docker
force=0
[ "${1:-}" = "--force" ] && force=1

die() { echo "bootstrap-base.sh: $*" >&2; exit 1; }

"$DOCKER" version >/dev/null 2>&1 || die "no Docker engine answers (DOCKER_HOST=${DOCKER_HOST:-unset}); run docker/engine.sh start"

if [ "$force" -eq 0 ] && "$DOCKER" image inspect "$IMAGE" >/dev/null 2>&1; then
  exit 0
fi

if [ "$force" -eq 1 ] || [ ! -s "$TARBALL" ]; then
  if ! command -v mmdebstrap >/dev/null 2>&1; then
    [ "$(id -u)" -eq 0 ] || die "mmdebstrap is not installed and installing it needs root"
    echo "bootstrap-base.sh: installing mmdebstrap" >&2
    apt-get update -qq
    DEBIAN_FRONTEND=noninteractive apt-get install -y -qq --no-install-recommends mmdebstrap >/dev/null
  fi
  mkdir -p "$CACHE"
  echo "bootstrap-base.sh: building a Debian bookworm minbase with mmdebstrap (~30 s)" >&2
  # Written to a temporary name first so that an interrupted run never leaves a truncated cache.
  tmp="$CACHE/partial-$$.tar"
  trap 'rm -f "$tmp"' EXIT
  mmdebstrap --quiet --variant=minbase --mode=root \
    --hook-dir=/usr/share/mmdebstrap/hooks/merged-usr \
    --aptopt='APT::Install-Recommends "false"' \
    --dpkgopt='path-exclude=/usr/share/doc/*' \
    --dpkgopt='path-include=/usr/share/doc/*/copyright' \
    --dpkgopt='path-exclude=/usr/share/man/*' \
    --dpkgopt='path-exclude=/usr/share/locale/*' \
    --customize-hook='rm -rf "$1"/var/lib/apt/lists/*' \
    bookworm "$tmp" >"$CACHE/mmdebstrap.log" 2>&1 \
    || { tail -n 30 "$CACHE/mmdebstrap.log" >&2; die "mmdebstrap failed (log: $CACHE/mmdebstrap.log)"; }
  mv "$tmp" "$TARBALL"
fi

"$DOCKER" import --change 'CMD ["bash"]' "$TARBALL" "$IMAGE" >/dev/null
echo "bootstrap-base.sh: imported $IMAGE from $TARBALL" >&2
