# Ablation of cpu-e16: the same EfficientNet-Lite0 architecture, randomly initialised.
base: cpu-e16.yaml
name: cpu-e16-scratch
image:
  pretrained: false
