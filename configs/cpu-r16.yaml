# Ablation of cpu-e16: the from-scratch ResNet (GroupNorm) image backbone at the same strides and FPN widths.
base: cpu-e16.yaml
name: cpu-r16
image:
  encoder: resnet
  pretrained: false
  widths: [32, 64, 96, 128]
  blocks: [1, 1, 2, 1]
