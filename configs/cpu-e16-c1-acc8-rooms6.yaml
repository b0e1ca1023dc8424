# Session 23 (issue 26): cpu-e16-c1-acc8-rooms5 with a fourth benchmark of new rooms in the pool and the periodic
# validation on rooms no run trains on.
# New training rooms, synth-c1g (generator seed 6, every room a training room), pooled with synth-c1f (seed 5,
# drawn ~2x by c15's run):
#   grip data synth --out data/synth-c1g-raw --scenes 32 --sequences 3 --frames 200 --size 320x240 --seed 6 \
#       --test-every 0 --workers 2
#   grip data prepare --format 7scenes --root data/synth-c1g-raw --out data/synth-c1g --workers 2
# Held-out rooms for validation, synth-c1v (seed 7, --test-every 1: all 12 are test rooms with the test textures,
# like synth-c1's test rooms; 1,267 test pairs):
#   grip data synth --out data/synth-c1v-raw --scenes 12 --sequences 2 --frames 200 --size 320x240 --seed 7 \
#       --test-every 1 --workers 2
#   grip data prepare --format 7scenes --root data/synth-c1v-raw --out data/synth-c1v --workers 2
# From c15's run folder (its step-500 checkpoint, or git show a1e572c:weights/stage1-cpu-e16-c1-c15.safetensors),
# DDP:
#   OMP_NUM_THREADS=1 torchrun --standalone --nproc_per_node 2 -m grip.cli train --config configs/cpu-e16-c1-acc8-rooms6.yaml \
#       --epochs 8 --bench data/synth-c1 --stage 1 --out RUN --init c15.safetensors --seed 12 --threads 1 --max-hours H
base: cpu-e16-c1-acc8-rooms5.yaml
name: cpu-e16-c1-acc8-rooms6
train:
  mix_bench: [data/synth-c1g, data/synth-c1f]
  val_bench: data/synth-c1v
  val_split: test
