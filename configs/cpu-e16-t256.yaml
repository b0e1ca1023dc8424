# Session 10 (issue 12): cpu-e16 with the peers' transformer width and depth (d 256, 3 blocks of self- and
# cross-attention, coarse features 256 wide) instead of cpu-small's 128 x 2. On 300 patches x ~300 nodes the
# transformer is a small part of a step (the KPConv encoder and the image encoder dominate).
base: cpu-e16.yaml
name: cpu-e16-t256
transformer:
  d_model: 256
  num_heads: 8
  num_blocks: 3
  coarse_dim: 256
