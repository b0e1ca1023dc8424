# cpu-small with the transformer's coarse tokens carried to the fine features (ours, docs/stage1.md):
# bilinear over the patch grid, inverse-distance over the 3 nearest nodes of each point.
base: cpu-small.yaml
name: cpu-small-ctx
transformer:
  fine_context: true
