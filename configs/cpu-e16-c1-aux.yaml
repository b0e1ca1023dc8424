# Session 11 (issue 12 item 7): cpu-e16-c1-ft2k (the control: the same weights, steps and schedule) with the
# depth / normal head of cpu-e16-aux.yaml; the head starts fresh (`--init` leaves it at its initialisation).
base: cpu-e16-c1-ft2k.yaml
name: cpu-e16-c1-aux
image:
  aux_head: true
loss:
  aux_depth_weight: 0.5
  aux_normal_weight: 0.5
