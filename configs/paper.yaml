# PROTOCOL.md §6: 2D3D-MATR / GRIP stage-1 settings (480x640 input, KPConv {128, 256, 512},
# image FPN {128, 128, 256, 512}, coarse transformer [self, cross] x 3, d = 256, 4 heads).
name: paper
image:
  input_height: 480
  input_width: 640
  grayscale: false
  strides: [1, 2, 4, 8]
  widths: [128, 128, 256, 512]
  blocks: [1, 2, 2, 2]
  fine_stride: 1
  fine_dim: 128
point:
  num_stages: 3
  base_voxel: 0.025
  radius_factor: 2.5
  sigma_factor: 2.0
  kernel_size: 15
  widths: [128, 256, 512]
  fine_dim: 128
  neighbor_limits: null   # calibrated on the training data (80th percentile) at the start of training
  train_points: 30000
  test_points: null
transformer:
  d_model: 256
  num_heads: 4
  num_blocks: 3
  num_frequencies: 10
  coarse_dim: 512
matching:
  coarse_k: 3
  coarse_max_distance: 0.75
  coarse_min_pairs: 96
  fine_k: 1
  fine_min_similarity: 0.75
  max_correspondences: 2048
  patch_max_points: 128
  patch_min_points: 5
loss:
  coarse_pos_overlap: 0.3
  coarse_neg_overlap: 0.2
  pos_margin: 0.1
  neg_margin: 1.4
  coarse_log_scale: 40
  fine_log_scale: 24
  fine_samples: 256
train:
  epochs: 20
  lr: 0.0001
  weight_decay: 0.000001
  lr_decay: 0.95
  grad_clip: 10.0
pnp:
  method: score_ransac
  max_iterations: 500
  reprojection_error: 8.0
# PROTOCOL §6: C_Gs = 128, PAIT window 32 (the paper's grid is 34x45; ours is 60x80 at 480x640 -> 2x3
# windows after padding to 64x96). PROTOCOL gives no PAIT depth: 2 = one plain + one shifted layer.
stage2:
  gaussian_dim: 128
  d_model: 256
  num_heads: 4
  depth: 2
  window: 32
  num_frequencies: 10
  fusion_dim: 256
  renderer: splat
  use_pait: true
  hierarchical_decoder: true
  t0_source: cached   # PROTOCOL §6: stage 2 trains with stage 1 frozen and T0 from stage 1
