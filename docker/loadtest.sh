#!/usr/bin/env bash
# Load-test the container (README "Performance"): build the image, run it on a free loopback port, run
# `grip loadtest` against it, remove it.
#
#   docker/loadtest.sh [-e GRIP_SETTING=VALUE ...] -- LOADTEST-ARGS...
#   e.g. docker/loadtest.sh -e GRIP_CONCURRENCY=2 -- --concurrency 1,2,4,8 --requests 24 --json out.json --plot out.png
#
# The -e settings go to the container (docs/service.md lists them); everything after -- goes to
# `grip loadtest` (docs/loadtest.md), which gets --url. The engine is the one DOCKER_HOST names if it answers,
# else the private one (docker/engine.sh), stopped again at the end by its PID if this script started it;
# the container is removed by id on every exit path.
set -euo pipefail
cd "$(dirname "$0")/.."

DOCKER=/usr/bin/docker
export DOCKER_BUILDKIT=1
PY="${PY:-.venv/bin/python}"
TAG="${GRIP_LOADTEST_TAG:-grip-serve:loadtest}"
envs=()
while [ $# -gt 0 ] && [ "$1" != "--" ]; do
  case "$1" in
    -e) envs+=(-e "$2"); shift 2 ;;
    *) echo "loadtest: unknown option '$1' (usage: docker/loadtest.sh [-e K=V ...] -- LOADTEST-ARGS...)" >&2; exit 2 ;;
  esac
done
[ "${1:-}" = "--" ] && shift
cid=""
started_engine=0

cleanup() {
  local rc=$?
  [ -n "$cid" ] && "$DOCKER" rm -f "$cid" >/dev/null 2>&1 || true
  if [ "$started_engine" -eq 1 ]; then docker/engine.sh stop || true; fi
  exit "$rc"
}
trap cleanup EXIT

if ! { [ -x "$DOCKER" ] && "$DOCKER" version >/dev/null 2>&1; }; then
  docker/engine.sh install
  if ! docker/engine.sh status; then
    docker/engine.sh start
    started_engine=1
  fi
  eval "$(docker/engine.sh env)"
fi
build_log="$(mktemp)"
docker/build.sh "$TAG" >"$build_log" 2>&1 || { cat "$build_log" >&2; rm -f "$build_log"; exit 1; }
rm -f "$build_log"
port="$("$PY" -c 'import socket; s = socket.socket(); s.bind(("127.0.0.1", 0)); print(s.getsockname()[1])')"
cid="$("$DOCKER" run -d --network=host -e GRIP_HOST=127.0.0.1 -e "GRIP_PORT=$port" "${envs[@]}" "$TAG")"
for _ in $(seq 1 120); do
  [ "$("$DOCKER" inspect -f '{{.State.Health.Status}}' "$cid")" = healthy ] && break
  [ "$("$DOCKER" inspect -f '{{.State.Running}}' "$cid")" = true ] || { echo "loadtest: the container exited" >&2; exit 1; }
  sleep 0.5
done
echo "loadtest: container ${cid:0:12} ($TAG, ${envs[*]:-default settings}) on 127.0.0.1:$port" >&2
.venv/bin/grip loadtest --url "http://127.0.0.1:$port" "$@"
