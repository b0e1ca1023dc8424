# Session 9 (issue 12): cpu-e16-c1 with a 2.7x higher peak lr (4e-4; the rest equal), to see whether a model
# past the early hub collapse (which 5e-4 caused from scratch, docs/stage1.md) learns faster at a larger step.
base: cpu-e16-c1.yaml
name: cpu-e16-c1-lr4
train:
  lr: 0.0004
