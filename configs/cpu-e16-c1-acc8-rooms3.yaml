# Session 18 (issue 26): cpu-e16-c1-acc8-rooms with a third benchmark of new rooms, synth-c1d (generator seed 3;
# the same two commands as synth-c1c's in cpu-e16-c1-acc8-rooms.yaml with --seed 3 and data/synth-c1d(-raw)),
# 17,773 pooled pairs of 156 rooms (17,676 of them drawn at a share of 90 %), and the matching / pose settings
# that stage1-cpu-e16-c1-c11 ships (tuned on val 4/10, docs/stage1.md), so that the in-run validation and the
# best checkpoint follow the shipped pipeline. The chain's continuation from c11:
#   OMP_NUM_THREADS=1 torchrun --standalone --nproc_per_node 2 -m grip.cli train --config configs/cpu-e16-c1-acc8-rooms3.yaml \
#       --epochs 40 --bench data/synth-c1 --stage 1 --out RUN --init weights/stage1-cpu-e16-c1-c11.safetensors --seed 7 \
#       --threads 1 --max-hours 2.5
base: cpu-e16-c1-acc8-rooms.yaml
name: cpu-e16-c1-acc8-rooms3
train:
  mix_bench: [data/synth-c1b, data/synth-c1c, data/synth-c1d]
  mix_share: 0.9
matching:
  coarse_k: 1
pnp:
  reprojection_error: 16.0
