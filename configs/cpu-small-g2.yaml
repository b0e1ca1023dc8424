# Gate G2's baseline: today's cpu-small (sessions 1-5) trained on the same benchmark with cpu-e16's
# validation (48 val pairs every 500 steps), everything else unchanged.
base: cpu-small.yaml
name: cpu-small-g2
train:
  steps_per_epoch: 500
  val_pairs: 48
