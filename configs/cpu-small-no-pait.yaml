# Stage-2 ablation (PROTOCOL §5): cpu-small with no PAIT (the rendered map and the image patches reach the fusion FFNs without cross-attention).
base: cpu-small.yaml
stage2:
  use_pait: false
