# cpu-small with the coarse nodes at 20 cm instead of 40 cm (3 KPConv stages: 5 / 10 / 20 cm) and the fine
# context on. The inlier radius (5 cm) is a quarter of a 20-cm node instead of an eighth of a 40-cm one, so a
# random fine match inside a right (patch, node) pair is an inlier ~3x as often (15-18 % vs 5-6 %, docs/stage1.md).
base: cpu-small.yaml
name: cpu-small-n20
point:
  num_stages: 3
  widths: [32, 64, 128]
transformer:
  fine_context: true
