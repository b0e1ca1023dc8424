# Session 20 (issue 26): cpu-e16-c1-acc8-rooms3 with the pool moved on to newer rooms: synth-c1d (drawn ~0.7
# times by c12) and a new benchmark of 64 rooms, synth-c1e (generator seed 4; its raw renders may be deleted
# once prepared):
#   grip data synth --out data/synth-c1e-raw --scenes 64 --sequences 3 --frames 200 --size 320x240 --seed 4 --workers 2
#   grip data prepare --format 7scenes --root data/synth-c1e-raw --out data/synth-c1e --workers 2
# synth-c1b and synth-c1c (each drawn ~1.4 times by c11 and c12) leave the pool. With train.epoch_sampling:
# sweep (the default since session 20) a run draws every pooled pair once before any repeats. In DDP:
#   OMP_NUM_THREADS=1 torchrun --standalone --nproc_per_node 2 -m grip.cli train --config configs/cpu-e16-c1-acc8-rooms4.yaml \
#       --epochs 30 --bench data/synth-c1 --stage 1 --out RUN --init weights/stage1-cpu-e16-c1-c12.safetensors --seed 8 \
#       --threads 1 --max-hours 1.5
base: cpu-e16-c1-acc8-rooms3.yaml
name: cpu-e16-c1-acc8-rooms4
train:
  mix_bench: [data/synth-c1d, data/synth-c1e]
