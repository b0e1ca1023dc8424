# Session 17 (issue 26): cpu-e16-c1-acc16-c1b for two DDP ranks: 8 pairs accumulated per rank = the same 16 pairs
# per Adam step (lr 4e-4), half of each epoch from synth-c1b (the commands in cpu-e16-c1-acc16-c1b.yaml). The
# chain's continuation from stage1-cpu-e16-c1-c9 (its best so far: stage1-cpu-e16-c1-c10):
#   OMP_NUM_THREADS=1 torchrun --standalone --nproc_per_node 2 -m grip.cli train --config configs/cpu-e16-c1-acc8-c1b.yaml \
#       --epochs 30 --bench data/synth-c1 --stage 1 --out RUN --init weights/stage1-cpu-e16-c1-c9.safetensors --seed 5 \
#       --threads 1 --max-hours 2.5
base: cpu-e16-c1-acc16-c1b.yaml
name: cpu-e16-c1-acc8-c1b
train:
  accumulate: 8
