# Tiny config for tests: runs in seconds on one CPU core.
name: tiny
image:
  input_height: 64
  input_width: 80
  strides: [2, 4, 8]
  widths: [16, 24, 32]
  blocks: [1, 1, 1]
  fine_stride: 2
  fine_dim: 16
point:
  num_stages: 2
  base_voxel: 0.15
  widths: [16, 32]
  fine_dim: 16
  neighbor_limits: [24, 24]
  train_points: 4000
transformer:
  d_model: 32
  num_heads: 2
  num_blocks: 1
  num_frequencies: 4
  coarse_dim: 32
matching:
  coarse_k: 3
  coarse_max_distance: 1.0
  coarse_min_pairs: 16
  fine_k: 1
  fine_min_similarity: 0.0
  max_correspondences: 512
loss:
  fine_samples: 64
train:
  epochs: 2
  lr: 0.001
  steps_per_epoch: 4
  val_pairs: 2
  log_every: 1
  save_every: 0
  calibration_clouds: 2
stage2:
  gaussian_dim: 16
  d_model: 32
  num_heads: 2
  depth: 2            # one plain + one shifted-window layer
  window: 4           # 8x10 coarse grid -> padded to 8x12, 2x3 windows
  num_frequencies: 4
  fusion_dim: 32
  t0_source: perturbed
  t0_rotation_deg: 10.0
  t0_translation: 0.2
