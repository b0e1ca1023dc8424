# Session 9 (issue 12): cpu-e16 continued on the cluttered benchmark synth-c1 from weights/stage1-cpu-e16-c1
# (`--init`; 10,500 steps so far), a fresh cosine of 10 x 500 steps from 1.5e-4 (warm-up 200) to 5 % of it.
base: cpu-e16.yaml
name: cpu-e16-c1
train:
  lr: 0.00015
  warmup_steps: 200
  epochs: 10
