# Session 12 (issue 12): cpu-e16-c1-ft2k with the level-0 neighbourhood shape (point.geometry:
# model.kpconv.local_geometry, 11 numbers per point) added to the point backbone's first block by a
# zero-initialised layer, so `--init` from a run without it starts from the same function. Its control:
# cpu-e16-c1-ft2k.yaml from the same weights.
base: cpu-e16-c1-ft2k.yaml
name: cpu-e16-c1-geo
point:
  geometry: true
