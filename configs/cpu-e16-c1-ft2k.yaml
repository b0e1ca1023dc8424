# Session 11 (issue 12): the control of the depth / normal head ablation (cpu-e16-c1-aux.yaml): the c1long
# run's final weights (`--init`, 15,500 steps since cpu-e16 from scratch) fine-tuned 2,000 more steps on
# synth-c1 with a fresh Adam and a cosine of 4 x 500 steps from 1e-4 (warm-up 200) to 5 % of it.
base: cpu-e16-c1.yaml
name: cpu-e16-c1-ft2k
train:
  lr: 0.0001
  warmup_steps: 200
  epochs: 4
