# cpu-e16 with 2D3D-MATR's fine loss (sampled ground-truth pixels against sampled points, global negatives)
# averaged with the local one.
base: cpu-e16.yaml
name: cpu-e16-global
loss:
  fine_mode: both
