# cpu-e16 at lr 5e-4 (the four-pair fit's rate; cpu-e16 uses 2e-4 because lr 5e-4 collapsed the old
# from-scratch cpu-small).
base: cpu-e16.yaml
name: cpu-e16-lr5
train:
  lr: 0.0005
