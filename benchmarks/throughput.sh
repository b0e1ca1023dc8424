#!/usr/bin/env bash
# Stage-1 training throughput on this machine (issue 12 item 5): 1 process x 1 thread, 1 x 2 threads and
# 2 DDP processes (torchrun, gloo) x 1 thread, each for STEPS steps of cpu-e16 from the latest published stage 1;
# prints the median step time (data loading included) and pairs per hour (DDP: 2 pairs per step).
#   benchmarks/throughput.sh data/synth-c1 [STEPS=60]   (run it on an otherwise idle machine)
set -euo pipefail
BENCH=${1:?usage: benchmarks/throughput.sh BENCH [STEPS]}
STEPS=${2:-60}
ROOT=$(cd "$(dirname "$0")/.." && pwd)
PY="$ROOT/.venv/bin/python"
INIT=$(ls "$ROOT"/weights/stage1-*.safetensors | tail -1)  # weights/ keeps the latest of each stage
OUT=$(mktemp -d)
trap 'rm -rf "$OUT"' EXIT
ARGS=(train --config "$ROOT/configs/cpu-e16-throughput.yaml" --bench "$BENCH" --stage 1
      --init "$INIT" --max-steps "$STEPS" --quiet)
report() {  # $1 = label, $2 = run folder, $3 = pairs per step
  "$PY" - "$1" "$2/log.csv" "$3" <<'PY'
import csv, sys
import numpy as np
label, path, world = sys.argv[1], sys.argv[2], int(sys.argv[3])
rows = list(csv.DictReader(open(path)))[5:]  # the first steps warm up
t = np.median([float(r["step_s"]) + float(r["data_s"]) for r in rows])
print(f"{label:<28} median step {t:.3f} s ({len(rows)} steps)  {3600 / t:7.0f} steps/h  {3600 * world / t:7.0f} pairs/h")
PY
}
OMP_NUM_THREADS=1 "$PY" -m grip.cli "${ARGS[@]}" --out "$OUT/1x1" --threads 1 >/dev/null 2>&1
report "1 process x 1 thread" "$OUT/1x1" 1
OMP_NUM_THREADS=2 "$PY" -m grip.cli "${ARGS[@]}" --out "$OUT/1x2" --threads 2 >/dev/null 2>&1
report "1 process x 2 threads" "$OUT/1x2" 1
OMP_NUM_THREADS=1 "$ROOT/.venv/bin/torchrun" --standalone --nproc_per_node 2 -m grip.cli "${ARGS[@]}" \
  --out "$OUT/2x1" --threads 1 >/dev/null 2>&1
report "2 DDP processes x 1 thread" "$OUT/2x1" 2
