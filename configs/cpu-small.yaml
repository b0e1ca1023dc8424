# Reduced stage 1 that trains to a useful level in about an hour on 2 CPU cores.
# 240x320 input (coarse grid 30x40, fine features at stride 2 = 120x160), fine point level at a 5 cm
# voxel (4 KPConv stages: 5 / 10 / 20 / 40 cm), small widths, coarse transformer d = 128 x 2 blocks.
name: cpu-small
image:
  input_height: 240
  input_width: 320
  grayscale: false
  strides: [2, 4, 8]
  widths: [32, 64, 128]
  blocks: [1, 1, 2]
  fine_stride: 2
  fine_dim: 64
point:
  num_stages: 4           # 5 / 10 / 20 / 40 cm: coarse nodes ~6x an 8-px patch, the peers' ratio
  base_voxel: 0.05
  widths: [32, 64, 128, 256]
  fine_dim: 64
  neighbor_limits: null
  train_points: 30000
  test_points: null
transformer:
  d_model: 128
  num_heads: 4
  num_blocks: 2
  num_frequencies: 10
  coarse_dim: 128
matching:
  coarse_k: 3
  coarse_max_distance: 0.75
  coarse_min_pairs: 96
  fine_k: 1
  fine_min_similarity: 0.5   # lower than the peers' 0.75: a one-hour model has less peaked fine features
  max_correspondences: 2048
loss:
  fine_samples: 256
train:
  epochs: 20
  lr: 0.0001               # the peers' value; 5e-4 collapsed the coarse features into one hub node (docs/stage1.md)
  lr_decay: 0.95
  weight_decay: 0.000001
  grad_clip: 10.0
  steps_per_epoch: 400    # validate every 400 pairs (lr x lr_decay each time)
  val_pairs: 24
  max_hours: 1.0
  log_every: 10
  save_every: 100
  num_workers: 1
stage2:
  gaussian_dim: 64
  d_model: 128
  num_heads: 4
  depth: 2            # one plain + one shifted-window layer
  window: 8           # 30x40 coarse grid -> padded to 32x40, 4x5 windows
  num_frequencies: 10
  fusion_dim: 128
  t0_source: perturbed  # ground truth x random motion (cached = stage 1's T0; not useful until stage 1 registers)
  t0_rotation_deg: 5.0     # T0 error of a stage 1 that mostly registers (10 deg / 20 cm left 12 % of val T0 < 10 cm)
  t0_translation: 0.1
