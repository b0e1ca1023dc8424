# Session 21 (issue 28's depth-hole A/B, its holes arm): cpu-e16-c1-acc16-rooms4 with synth-c1e replaced by
# the same 64 rooms rendered with dark-surface depth holes (generator seed 4, --dark-holes 0.6; the colour
# frames and poses are synth-c1e's, only the depth and so the fragments differ; docs/synth.md):
#   grip data synth --out data/synth-c1e-holes-raw --scenes 64 --sequences 3 --frames 200 --size 320x240 \
#       --seed 4 --dark-holes 0.6 --workers 2
#   grip data prepare --format 7scenes --root data/synth-c1e-holes-raw --out data/synth-c1e-holes --workers 2
# The control is cpu-e16-c1-acc16-rooms4 from the same --init and --seed (session 21: the real-frame A/B's
# control arm, from stage1-cpu-e16-c1-c13 with --seed 10; c13: git show 60c08ce:weights/stage1-cpu-e16-c1-c13.safetensors):
#   OMP_NUM_THREADS=1 grip train --config configs/cpu-e16-c1-acc16-rooms4-holes.yaml --epochs 8 --bench data/synth-c1 \
#       --stage 1 --out RUN --init c13.safetensors --seed 10 --threads 1 --max-hours 1.6
# Not run yet (started in session 21, stopped for the CPU the real-frame A/B needed). The fused fragments of
# synth-c1e-holes hold 0.7 % fewer points than synth-c1e's (docs/synth.md), so expect a small effect.
base: cpu-e16-c1-acc16-rooms4.yaml
name: cpu-e16-c1-acc16-rooms4-holes
train:
  mix_bench: [data/synth-c1d, data/synth-c1e-holes]
