# Session 9 (issue 16): stage 2 on the cpu-e16 stage 1 (frozen; `--init weights/stage1-cpu-e16-c1.safetensors`)
# with per-point T0 features: every fine point samples the refined rendered map at its own T0 projection.
# T0 = the ground truth x a seeded random motion of <= 5 deg / 10 cm (the stage 1 does not register yet).
# Stage 2's matching searches a window around each point's T0 projection (set after the session-9 runs, which
# trained without it; validation and inference use it, the losses do not). The 15x20 coarse grid takes the
# inherited 8-cell PAIT window padded to 16x24 (2x3 windows).
base: cpu-e16.yaml
name: cpu-e16-s2
stage2:
  point_t0_features: true
matching:
  prior_radius_c: 32   # T0 window (px at 640): measured best of none / 128,64 / 64,32 / 32,16 / 16,8 (docs/stage2.md)
  prior_radius_f: 16
train:
  lr: 0.0002
  warmup_steps: 100
  epochs: 4
  steps_per_epoch: 250
  val_pairs: 24
