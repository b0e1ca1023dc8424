#!/usr/bin/env bash
# Stage-1 training step time under each memory allocator (session 23, issue 26's throughput lever): one process x
# one thread, STEPS steps of configs/cpu-e16-c1-throughput.yaml (the chain's recipe, one pair per step, data loading
# included) from the shipped stage 1, ROUNDS rounds of the settings interleaved so the machine's drift hits all alike:
#   default   glibc's malloc as it comes (GRIP_MALLOC=default)
#   tuned     grip.allocator.tune_malloc (what grip train does): trim threshold ~2 GiB, top pad 1 GiB
#   nommap    tuned, and no mmap'd chunks at all (MALLOC_MMAP_MAX_=0): big tensors come from the heap too
#   tcmalloc  LD_PRELOAD of gperftools' tcmalloc, when /usr/lib/x86_64-linux-gnu/libtcmalloc_minimal.so.4 exists
# Prints per setting the median step (s), the median minor page faults and system CPU share per run (the faults and
# CPU of the process /usr/bin/time watches: with WORLD=2, torchrun and its ranks).
#   benchmarks/allocator.sh data/synth-c1 [STEPS=30] [ROUNDS=2]   (on an otherwise idle machine)
#   WORLD=2 benchmarks/allocator.sh data/synth-c1 ...               (2 DDP ranks x 1 thread, torchrun)
#   SETTINGS="default tuned" benchmarks/allocator.sh ...             (a subset, in this order)
set -euo pipefail
BENCH=${1:?usage: benchmarks/allocator.sh BENCH [STEPS] [ROUNDS]}
STEPS=${2:-30}
ROUNDS=${3:-2}
WORLD=${WORLD:-1}
ROOT=$(cd "$(dirname "$0")/.." && pwd)
PY="$ROOT/.venv/bin/python"
INIT=$(ls "$ROOT"/weights/stage1-*.safetensors | tail -1)
TCMALLOC=/usr/lib/x86_64-linux-gnu/libtcmalloc_minimal.so.4
OUT=$(mktemp -d)
trap 'rm -rf "$OUT"' EXIT
if [ -n "${SETTINGS:-}" ]; then read -r -a SETTINGS <<<"$SETTINGS"; else  # e.g. SETTINGS="default tuned"
  SETTINGS=(default tuned nommap)
  [ -e "$TCMALLOC" ] && SETTINGS+=(tcmalloc)
fi
for round in $(seq "$ROUNDS"); do
  for s in "${SETTINGS[@]}"; do
    case $s in
      default) ENV=(GRIP_MALLOC=default) ;;
      tuned) ENV=() ;;
      nommap) ENV=(MALLOC_MMAP_MAX_=0) ;;
      tcmalloc) ENV=(GRIP_MALLOC=default LD_PRELOAD="$TCMALLOC") ;;
    esac
    run="$OUT/$s-$round"
    LAUNCH=("$PY")
    [ "$WORLD" -gt 1 ] && LAUNCH=("$ROOT/.venv/bin/torchrun" --standalone --nproc_per_node "$WORLD")
    env "${ENV[@]}" OMP_NUM_THREADS=1 /usr/bin/time -o "$run.time" -f "%e %S %U %R %M" \
      "${LAUNCH[@]}" -m grip.cli train --config "$ROOT/configs/cpu-e16-c1-throughput.yaml" --bench "$BENCH" --stage 1 \
      --init "$INIT" --max-steps "$STEPS" --threads 1 --quiet --out "$run" >/dev/null 2>&1
  done
done
"$PY" - "$OUT" "${SETTINGS[@]}" <<'PY'
import csv, sys
from pathlib import Path
import numpy as np
out, settings = Path(sys.argv[1]), sys.argv[2:]
print(f"{'allocator':<10} {'median step s':>14} {'minor faults':>13} {'system CPU %':>13} {'max RSS MiB':>12}  runs")
base = None
for s in settings:
    steps, faults, sys_share, rss = [], [], [], []
    for run in sorted(out.glob(f"{s}-*")):
        if run.suffix:
            continue
        rows = list(csv.DictReader(open(run / "log.csv")))[5:]  # the first steps warm up
        steps += [float(r["step_s"]) + float(r["data_s"]) for r in rows]
        wall, system, user, minflt, maxrss = map(float, (run.with_suffix(".time")).read_text().split()[-5:])
        faults.append(minflt)
        sys_share.append(100 * system / (system + user))
        rss.append(maxrss / 1024)
    t = float(np.median(steps))
    base = base or t
    print(f"{s:<10} {t:>14.3f} {np.median(faults):>13,.0f} {np.median(sys_share):>13.1f} {np.median(rss):>12,.0f}"
          f"  {len(faults)}  ({t / base:.2f}x default)")
PY
