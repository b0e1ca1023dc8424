# Session 10 (issue 12): the transformer ablation on synth-c1. cpu-e16-t256 (d 256, 3 blocks) from the
# backbones of weights/stage1-cpu-e16-c1-long (`--init ... --init-partial`: the coarse path, i.e. the input
# projections, positional encodings, transformer and output heads, starts afresh), against its control
# cpu-e16-c1 from the same weights with the same modules reset (`--init-skip`); the recipe of cpu-e16-c1.
base: cpu-e16-t256.yaml
name: cpu-e16-t256-c1
train:
  lr: 0.00015
  warmup_steps: 200
  epochs: 10
