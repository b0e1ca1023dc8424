# Issue 26 lr sweep: the fixed design (cpu-e16-fix) at lr 1e-3 (warm-up 200, cosine to 5 %); the fixes are meant
# to make a larger lr stable where cpu-e16 collapsed into a hub node at 5e-4 (docs/stage1.md).
base: cpu-e16-fix.yaml
name: cpu-e16-fix-lr10
train:
  lr: 0.001
