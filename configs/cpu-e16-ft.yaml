# Fine-tuning cpu-e16 from its published step-9,000 weights (`--init weights/stage1-cpu-e16.safetensors`) for
# the old-vs-new-rooms ablation of issue 12: the same 1,500 steps (3 x 500, warm-up 100, cosine from 1e-4 to
# 5e-6) on synth-s3 (bare rooms, --clutter 0) and on synth-c1 (64 rooms with clutter, --clutter 1).
base: cpu-e16.yaml
name: cpu-e16-ft
train:
  lr: 0.0001
  warmup_steps: 100
  epochs: 3
