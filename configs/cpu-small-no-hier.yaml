# Stage-2 ablation (PROTOCOL §5): cpu-small with no hierarchical decoder (refined coarse features; the fine features stay stage 1's).
base: cpu-small.yaml
stage2:
  hierarchical_decoder: false
