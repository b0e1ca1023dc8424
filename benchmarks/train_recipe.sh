#!/usr/bin/env bash
# The end-to-end training recipe (issue 16): regenerate the synthetic benchmark, train stage 1 and stage 2,
# export the bundle and evaluate it. Resumable: every step is skipped when its output exists, and an
# interrupted or time-limited training run continues with `grip train --resume` until it has trained its
# planned epochs. Run from the repository root (`make train` does):
#
#   benchmarks/train_recipe.sh                      # everything, outputs under data/ and runs/recipe/
#   RUNS=/work/runs/recipe S1_HOURS=3 benchmarks/train_recipe.sh
#
# Planned wall time on this 2-core CPU machine, from existing measurements (docs/stage1.md, docs/stage2.md):
#   synth   36 rooms x 3 paths x 200 frames at 320x240, --workers 2          6 min 39 s (measured)
#   prepare fragments + 9,600 candidate pairs, --workers 2                    8 min 46 s (measured)
#   stage 1 cpu-e16: 14 epochs x 500 steps = 7,000 steps x ~1.4 s (1 thread)  ~2.7 h
#           + 14 validations on 48 val pairs (~1 min each)                    ~0.2 h
#   stage 2 the same 7,000 steps (cpu-e16's stage-2 section, inherited from cpu-small), one thread, median
#           0.85 s/step in a 20-step smoke run on synth-s3 with weights/stage1-cpu-e16 frozen (a training
#           job held the other core)                                          ~1.7 h
#           + 14 validations                                                  ~0.2 h
#   export + eval of 1/16 of the test split (165 pairs, ~1 s each)            ~5 min
#   total                                                                     ~5.0 h
# The two trainings run one after the other (stage 2 freezes the finished stage 1), each on one thread; the
# other core stays free for data loading (num_workers 1). S1_HOURS / S2_HOURS cap a training process's hours
# (a capped run resumes on the next call).
set -euo pipefail

GRIP=${GRIP:-.venv/bin/grip}
PY=${PY:-.venv/bin/python}
CONFIG=${CONFIG:-configs/cpu-e16.yaml}
RAW=${RAW:-data/synth-s3-raw}
BENCH=${BENCH:-data/synth-s3}
RUNS=${RUNS:-runs/recipe}
THREADS=${THREADS:-1}
WORKERS=${WORKERS:-2}
S1_HOURS=${S1_HOURS:-3.5}
S2_HOURS=${S2_HOURS:-3.0}

log() { printf '[train_recipe %s] %s\n' "$(date -u +%H:%M:%S)" "$*"; }

# 1. the synthetic scenes (synth-s3: the bare rooms of generator 1.0.0, --clutter 0; byte-identical for the
# seed: a partial folder is rendered again); done = the last
# frame of the last room's last path is there
if [[ -f "$RAW/synth-035/seq-03/frame-000199.pose.txt" ]]; then
  log "skip synth: $RAW is complete"
else
  log "synth -> $RAW"
  "$GRIP" data synth --out "$RAW" --scenes 36 --sequences 3 --frames 200 --size 320x240 --seed 0 \
    --clutter 0 --workers "$WORKERS"
fi

# 2. the benchmark (fragments, pairs, splits); done = summary.json (written last) and the test pairs; a partial
# benchmark is replaced
if [[ -f "$BENCH/summary.json" && -f "$BENCH/metadata/test.jsonl" ]]; then
  log "skip prepare: $BENCH is complete"
else
  log "prepare -> $BENCH"
  "$GRIP" data prepare --format 7scenes --root "$RAW" --out "$BENCH" --workers "$WORKERS" --overwrite
fi

# whether a run folder has trained its planned epochs (summary.json written and epochs >= train.epochs)
run_done() {
  "$PY" - "$1" <<'EOF'
import json, sys
from pathlib import Path
run = Path(sys.argv[1])
try:
    summary = json.loads((run / "summary.json").read_text())
    planned = json.loads((run / "last.json").read_text())["config"]["train"]["epochs"]
except (OSError, KeyError, ValueError):
    sys.exit(1)
sys.exit(0 if summary.get("epochs", 0) >= planned else 1)
EOF
}

# train STAGE RUN HOURS [extra args]: fresh, or --resume from RUN/last, until its planned epochs are done
train() {
  local stage=$1 run=$2 hours=$3
  shift 3
  if run_done "$run"; then
    log "skip stage $stage: $run trained its planned epochs"
    return
  fi
  if [[ -f "$run/last.safetensors" ]]; then
    log "stage $stage: resume $run"
    "$GRIP" train --bench "$BENCH" --stage "$stage" --out "$run" --resume --threads "$THREADS" \
      --max-hours "$hours" --quiet
  else
    log "stage $stage: train -> $run"
    "$GRIP" train --config "$CONFIG" --bench "$BENCH" --stage "$stage" --out "$run" --threads "$THREADS" \
      --max-hours "$hours" --quiet "$@"
  fi
  if ! run_done "$run"; then
    log "stage $stage stopped before its planned epochs (the --max-hours cap): run this script again to resume"
    exit 3
  fi
}

# 3. stage 1, then 4. stage 2 on the frozen stage 1 (its best checkpoint; T0 from the config's t0_source)
train 1 "$RUNS/s1" "$S1_HOURS"
train 2 "$RUNS/s2" "$S2_HOURS" --init "$RUNS/s1"

# 5. the bundle and its evaluation (1/16 of the test split; RR(T0) beside stage 2's)
if [[ -f "$RUNS/bundle/manifest.json" ]]; then
  log "skip export: $RUNS/bundle exists"
else
  log "export -> $RUNS/bundle"
  "$GRIP" export --checkpoint "$RUNS/s2" --out "$RUNS/bundle"
fi
if [[ -f "$RUNS/eval-test.json" ]]; then
  log "skip eval: $RUNS/eval-test.json exists"
else
  log "eval -> $RUNS/eval-test.json"
  "$GRIP" eval --bundle "$RUNS/bundle" --bench "$BENCH" --split test --shard 0/16 --threads "$THREADS" \
    --json "$RUNS/eval-test.json"
fi
log "done: $RUNS/s1, $RUNS/s2, $RUNS/bundle, $RUNS/eval-test.json"
