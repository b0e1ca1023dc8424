# Stage-2 ablation (PROTOCOL §5): cpu-small with hard projection instead of Gaussian splatting.
base: cpu-small.yaml
stage2:
  renderer: hard
