# Session 25 (issue 27, part 2): stage 2 on the shipped stage 1 (stage1-cpu-e16-c1-c16, frozen), residual:
# the refined features are c16's plus a correction that starts at zero (stage2.residual), so training starts
# from stage 1's matches. T0 = the ground truth x a random motion of <= 5 deg / 10 cm (the near misses of
# docs/stage1.md, "Where registrations fail": median RMSE 7.5-9 cm); stage 2 matches in the 32 / 16 px T0
# window; stage 1 keeps its guided passes (its pose is stage 2's T0 at inference). One core:
#   OMP_NUM_THREADS=1 grip train --config configs/cpu-e16-c1-s2r.yaml --bench data/synth-c1 --stage 2 \
#       --init c16.safetensors --out RUN --threads 1 --max-hours H
# (c16: git show 4693763:weights/stage1-cpu-e16-c1-c16.safetensors, shipped in session 24)
base: cpu-e16-c1-acc16-rooms6-lr1.yaml
name: cpu-e16-c1-s2r
stage2:
  residual: true
  t0_rotation_deg: 5.0
  t0_translation: 0.1
matching:
  prior_radius_c: 32   # the T0 window the run trained with (px at 640); evaluate with --prior-window 64,32:
  prior_radius_f: 16   # F = the RANSAC threshold freezes the pose (docs/stage2.md, session 25)
  guided: [[128, 64], [64, 32], [32, 16]]   # stage 1's shipped passes (its T0 for stage 2)
train:
  lr: 0.0002
  warmup_steps: 50
  accumulate: 4
  epochs: 8
  val_pairs: 24
