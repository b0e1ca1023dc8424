# Session 29 (issue 26): c19 (cpu-e16-c1-acc16-rooms7-lr1.yaml) continued as c20 on the part of its pool that this
# machine still holds: synth-c1g's 32 rooms (generator seed 6, the default texture bank; commands in
# cpu-e16-c1-acc8-rooms6.yaml). synth-c1h and synth-c1f were lost with session 27's machine. DDP, a new sample seed,
# from the published c19s3 weights (c19's float32 checkpoint and optimiser state were lost too):
#   OMP_NUM_THREADS=1 torchrun --standalone --nproc_per_node 2 -m grip.cli train \
#       --config configs/cpu-e16-c1-acc16-c1g-lr1.yaml --epochs 4 --bench data/synth-c1 --stage 1 --out RUN \
#       --init weights/stage1-cpu-e16-c1-c19s3.safetensors --seed 17 --threads 1 --max-hours H
base: cpu-e16-c1-acc16-rooms7-lr1.yaml
name: cpu-e16-c1-acc16-c1g-lr1
train:
  mix_bench: [data/synth-c1g]
