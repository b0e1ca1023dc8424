# Issue 12 item 7: cpu-e16 with the depth / normal head (Stage1Net.aux_head) on the image backbone's fine map,
# dense auxiliary supervision from the sensor depth (L1 of log depth, 1 - cos of the normals) beside the
# circle losses; the head is training only (not in forward, not exported).
base: cpu-e16.yaml
name: cpu-e16-aux
image:
  aux_head: true
loss:
  aux_depth_weight: 0.5
  aux_normal_weight: 0.5
