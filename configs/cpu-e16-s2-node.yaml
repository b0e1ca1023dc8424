# The ablation of cpu-e16-s2 (issue 16): the fine points see T0 only through their node, as before.
base: cpu-e16-s2.yaml
name: cpu-e16-s2-node
stage2:
  point_t0_features: false
