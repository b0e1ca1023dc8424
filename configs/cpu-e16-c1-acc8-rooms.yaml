# Session 18 (issue 26, the data lever widened): cpu-e16-c1-acc8-c1b with two benchmarks of new rooms pooled, all
# three splits of each in its 52 training rooms (those rooms are never validated or tested on, so their val and
# test pairs are just more training pairs; the 12 test rooms of each, drawn from the test textures, stay out:
# model.data.mix_pool): 11,795 pairs against synth-c1's 1,964 memorised training pairs, which keep the share they
# have in the pool of all (~14 %). Validation stays on synth-c1. Build them:
#   grip data synth --out data/synth-c1c-raw --scenes 64 --sequences 3 --frames 200 --size 320x240 --seed 2 --workers 2
#   grip data prepare --format 7scenes --root data/synth-c1c-raw --out data/synth-c1c --workers 2
# (synth-c1b: the commands in cpu-e16-c1-acc16-c1b.yaml). The chain's continuation from stage1-cpu-e16-c1-c10:
#   (c10: git show 5ef232b:weights/stage1-cpu-e16-c1-c10.safetensors)
#   OMP_NUM_THREADS=1 torchrun --standalone --nproc_per_node 2 -m grip.cli train --config configs/cpu-e16-c1-acc8-rooms.yaml \
#       --epochs 22 --bench data/synth-c1 --stage 1 --out RUN --init weights/stage1-cpu-e16-c1-c10.safetensors --seed 6 \
#       --threads 1 --max-hours 1.4
base: cpu-e16-c1-acc8-c1b.yaml
name: cpu-e16-c1-acc8-rooms
train:
  mix_bench: [data/synth-c1b, data/synth-c1c]
  mix_splits: [train, val, test]
  mix_share: 0.857
