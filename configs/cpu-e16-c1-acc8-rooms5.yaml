# Session 22 (issue 26): cpu-e16-c1-acc8-rooms4 with the pool moved on to 32 rooms never trained on, synth-c1f
# (generator seed 5, --test-every 0: every room a training room, so none is rendered only to be left out of the
# pool; its raw renders may be deleted once prepared):
#   grip data synth --out data/synth-c1f-raw --scenes 32 --sequences 3 --frames 200 --size 320x240 --seed 5 \
#       --test-every 0 --workers 2
#   grip data prepare --format 7scenes --root data/synth-c1f-raw --out data/synth-c1f --workers 2
# Epochs of 1,000 pairs (62 DDP steps; the 48-pair validation after each cost ~1 min of a 31-step epoch's ~5).
# From c13 (git show 60c08ce:weights/stage1-cpu-e16-c1-c13.safetensors; the c14 run folder was lost), DDP:
#   OMP_NUM_THREADS=1 torchrun --standalone --nproc_per_node 2 -m grip.cli train --config configs/cpu-e16-c1-acc8-rooms5.yaml \
#       --epochs 9 --bench data/synth-c1 --stage 1 --out RUN --init c13.safetensors --seed 11 \
#       --threads 1 --max-hours H
base: cpu-e16-c1-acc8-rooms4.yaml
name: cpu-e16-c1-acc8-rooms5
train:
  mix_bench: [data/synth-c1f]
  steps_per_epoch: 1000
