# How weights/stage1-cpu-small was continued with the fine context: cpu-small-ctx from the 9,600-step
# cpu-small weights (grip train --init), at the lr those weights had decayed to (1e-4 x 0.95^24 = 2.9e-5);
# a restart at 1e-4 set val PIR back from 12.8 to 9.8 % in 400 steps (runs/s1ctx-lr1e-4, docs/stage1.md).
base: cpu-small-ctx.yaml
name: cpu-small-ctx
train:
  lr: 0.00003
