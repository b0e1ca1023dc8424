# Session 26 (issue 26): c17 continued at lr 1e-4 (warm-up + cosine), DDP, 32 pairs per Adam step, with synth-c1f's
# rooms (generator seed 5, configs/cpu-e16-c1-acc8-rooms5.yaml's base) back in the pool beside both texture versions
# of synth-c1g's 32 rooms, a new sample seed, validation on synth-c1v:
#   OMP_NUM_THREADS=1 torchrun --standalone --nproc_per_node 2 -m grip.cli train \
#       --config configs/cpu-e16-c1-acc16-rooms7-lr1.yaml --epochs 10 --bench data/synth-c1 --stage 1 --out RUN \
#       --init weights/stage1-cpu-e16-c1-c17.safetensors --seed 15 --threads 1 --max-hours H
base: cpu-e16-c1-acc16-rooms6-lr1.yaml
name: cpu-e16-c1-acc16-rooms7-lr1
train:
  mix_bench: [data/synth-c1h, data/synth-c1g, data/synth-c1f]
