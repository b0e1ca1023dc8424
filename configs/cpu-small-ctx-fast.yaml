# cpu-small-ctx-continue with the fine-context layers at 10x the lr (3e-4): continuing at 3e-5 left them
# small (mean |weight| 0.002 after 2,400 steps against 0.087 for the fine heads; docs/stage1.md).
base: cpu-small-ctx-continue.yaml
name: cpu-small-ctx
train:
  context_lr_scale: 10.0
