# cpu-small with the coarse nodes at 20 cm instead of 40 cm (3 KPConv stages: 5 / 10 / 20 cm) and the fine
# context on. The inlier radius (5 cm) is a quarter of a 20-cm node instead of an eighth of a 40-cm one, so a
# fine match inside a right (patch, node) pair lands within 5 cm of the truth four times as often by chance.
base: cpu-small.yaml
name: cpu-small-n20
point:
  num_stages: 3
  widths: [32, 64, 128]
transformer:
  fine_context: true
