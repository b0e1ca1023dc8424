# Session 23 (issue 26's texture A/B, its control arm): one process, 16 pairs per Adam step, 90 % of each epoch
# from synth-c1g (32 new training rooms, generator seed 6, the default texture bank), validation on the held-out
# rooms of synth-c1v (test textures; commands in cpu-e16-c1-acc8-rooms6.yaml). From c15's run at step 500:
#   OMP_NUM_THREADS=1 grip train --config configs/cpu-e16-c1-acc16-rooms6.yaml --epochs 4 --bench data/synth-c1 \
#       --stage 1 --out RUN --init c15-500.safetensors --seed 12 --threads 1 --max-hours H
# The other arm, cpu-e16-c1-acc16-rooms6-tex.yaml, differs only in its new rooms' textures.
base: cpu-e16-c1-acc8-rooms6.yaml
name: cpu-e16-c1-acc16-rooms6
train:
  accumulate: 16
  mix_bench: [data/synth-c1g]
