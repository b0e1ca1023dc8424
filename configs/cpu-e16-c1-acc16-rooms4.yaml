# Session 20 (issue 28's blur A/B, its control arm): cpu-e16-c1-acc8-rooms4 for ONE process (16 pairs per
# Adam step by accumulation alone; the pool of synth-c1d and the new synth-c1e). The two arms run
# one core each from the same --init and --seed, so they see the same pairs in the same order:
#   OMP_NUM_THREADS=1 grip train --config configs/cpu-e16-c1-acc16-rooms4.yaml --epochs 8 --bench data/synth-c1 \
#       --stage 1 --out RUN --init weights/stage1-cpu-e16-c1-c12.safetensors --seed 8 --threads 1 --max-hours 1.5
base: cpu-e16-c1-acc8-rooms4.yaml
name: cpu-e16-c1-acc16-rooms4
train:
  accumulate: 16
