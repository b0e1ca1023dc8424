#!/usr/bin/env bash
# A private Docker engine for building and testing the image (../shared/CONTAINERS.md): its own socket,
# data root, exec root and PID file under one folder; no firewall rules, no bridge (build and run with
# --network=host). Stopped by the PID it wrote, never by process name.
#
#   docker/engine.sh install   install docker.io (Debian) if /usr/bin/docker or dockerd is missing (root)
#   docker/engine.sh start     start the engine unless it already answers; prints nothing else on success
#   docker/engine.sh stop      stop the engine started by `start` (by its PID), unmount its netns
#   docker/engine.sh status    exit 0 when the engine answers, 1 otherwise
#   docker/engine.sh env       print the exports that point /usr/bin/docker at it:  eval "$(docker/engine.sh env)"
#
# GRIP_DOCKER_DIR (default ~/.cache/grip/docker) holds everything; its data root keeps images and the build
# cache between runs, so a second build is warm. Use Debian's client /usr/bin/docker with DOCKER_BUILDKIT=1.
set -euo pipefail

DIR="${GRIP_DOCKER_DIR:-${XDG_CACHE_HOME:-$HOME/.cache}/grip/docker}"
SOCK="$DIR/docker.sock"
PIDFILE="$DIR/dockerd.pid"
LOG="$DIR/dockerd.log"
DOCKER=/usr/bin/docker

die() { echo "engine.sh: $*" >&2; exit 1; }

answers() { DOCKER_HOST="unix://$SOCK" "$DOCKER" version >/dev/null 2>&1; }

cmd_install() {
  if [ -x "$DOCKER" ] && command -v dockerd >/dev/null 2>&1; then return 0; fi
  [ "$(id -u)" -eq 0 ] || die "docker.io is not installed and installing it needs root (apt-get install docker.io)"
  command -v apt-get >/dev/null 2>&1 || die "docker.io is not installed and there is no apt-get to install it"
  echo "engine.sh: installing docker.io" >&2
  apt-get update -qq
  DEBIAN_FRONTEND=noninteractive apt-get install -y -qq --no-install-recommends docker.io >/dev/null
  [ -x "$DOCKER" ] || die "apt-get install docker.io gave no $DOCKER"
}

cmd_start() {
  if answers; then return 0; fi
  command -v dockerd >/dev/null 2>&1 || die "no dockerd (run: docker/engine.sh install)"
  [ "$(id -u)" -eq 0 ] || die "dockerd needs root"
  mkdir -p "$DIR/data" "$DIR/exec"
  if [ -f "$PIDFILE" ] && kill -0 "$(cat "$PIDFILE")" 2>/dev/null; then
    die "a dockerd (PID $(cat "$PIDFILE")) owns $DIR but does not answer on $SOCK; see $LOG, or: docker/engine.sh stop"
  fi
  rm -f "$PIDFILE"
  # setsid: the engine outlives the shell that started it and gets no terminal signals.
  setsid dockerd --iptables=false --ip-forward=false --ip-masq=false --bridge=none \
    --data-root "$DIR/data" --exec-root "$DIR/exec" --pidfile "$PIDFILE" \
    -H "unix://$SOCK" >"$LOG" 2>&1 </dev/null &
  local i
  for i in $(seq 1 60); do
    if answers; then return 0; fi
    sleep 0.5
  done
  echo "engine.sh: dockerd did not answer on $SOCK within 30 s; last lines of $LOG:" >&2
  tail -n 20 "$LOG" >&2 || true
  cmd_stop || true
  exit 1
}

cmd_stop() {
  if [ -f "$PIDFILE" ]; then
    local pid i
    pid="$(cat "$PIDFILE")"
    if kill -0 "$pid" 2>/dev/null; then
      kill "$pid"
      for i in $(seq 1 40); do
        kill -0 "$pid" 2>/dev/null || break
        sleep 0.5
      done
      kill -0 "$pid" 2>/dev/null && die "dockerd (PID $pid) did not stop within 20 s"
    fi
    rm -f "$PIDFILE"
  fi
  if mountpoint -q "$DIR/exec/netns/default" 2>/dev/null; then umount "$DIR/exec/netns/default"; fi
  return 0
}

case "${1:-}" in
  install) cmd_install ;;
  start) cmd_start ;;
  stop) cmd_stop ;;
  status) answers ;;
  env) printf 'export DOCKER_HOST=%q DOCKER_BUILDKIT=1\n' "unix://$SOCK" ;;
  *) echo "usage: docker/engine.sh install|start|stop|status|env" >&2; exit 2 ;;
esac
