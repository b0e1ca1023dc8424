# Issue 12 (session 12): cpu-e16 with the level-0 neighbourhood shape as extra point input (point.geometry,
# model.kpconv.local_geometry); for the four-pair fit beside cpu-e16. The full-set arm: cpu-e16-c1-geo.yaml.
base: cpu-e16.yaml
name: cpu-e16-geo
point:
  geometry: true
