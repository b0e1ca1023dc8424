# Session 24 (issue 26): the texture A/B's two arms, which warmed up to lr 4e-4 from c15's step 500, both ended
# ~1 IR point below their start; this continues c15 from the end of its cosine (step 558) at a quarter of that
# lr, on both texture versions of the 32 new rooms (synth-c1g and synth-c1h, commands in their configs), one
# core, validation on synth-c1v:
#   OMP_NUM_THREADS=1 grip train --config configs/cpu-e16-c1-acc16-rooms6-lr1.yaml --epochs 2 --bench data/synth-c1 \
#       --stage 1 --out RUN --init c15-558.safetensors --seed 13 --threads 1 --max-hours H
# Its A/B arm cpu-e16-c1-acc16-rooms6-lr1-color.yaml adds the colour augmentation.
base: cpu-e16-c1-acc16-rooms6.yaml
name: cpu-e16-c1-acc16-rooms6-lr1
train:
  lr: 0.0001
  mix_bench: [data/synth-c1h, data/synth-c1g]
