# Session 29 (issue 26): c19 (cpu-e16-c1-acc16-rooms7-lr1.yaml) continued as c20 on 32 rooms no model has seen,
# synth-c1i (generator seed 9, --test-every 0: every room a training room, all three splits pooled), since the
# chain memorises the rooms it trains on (docs/stage1.md: new rooms gave ~4x the val gain per pair):
#   grip data synth --out data/synth-c1i-raw --scenes 32 --sequences 3 --frames 200 --size 320x240 --seed 9 \
#       --test-every 0 --workers 2
#   grip data prepare --format 7scenes --root data/synth-c1i-raw --out data/synth-c1i --workers 2
# DDP, a new sample seed, from the published c19s3 weights (c19's float32 checkpoint and optimiser state were lost
# with session 27's machine):
#   OMP_NUM_THREADS=1 torchrun --standalone --nproc_per_node 2 -m grip.cli train \
#       --config configs/cpu-e16-c1-acc16-c1i-lr1.yaml --epochs 3 --bench data/synth-c1 --stage 1 --out RUN \
#       --init weights/stage1-cpu-e16-c1-c19s3.safetensors --seed 17 --threads 1 --max-hours H
base: cpu-e16-c1-acc16-rooms7-lr1.yaml
name: cpu-e16-c1-acc16-c1i-lr1
train:
  mix_bench: [data/synth-c1i]
