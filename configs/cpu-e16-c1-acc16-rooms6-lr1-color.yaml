# Session 24 (issue 26 / 28): cpu-e16-c1-acc16-rooms6-lr1 with the training-time colour augmentation
# (train.aug_color 0.5: brightness, contrast and saturation x U(0.8, 1.2), white balance x U(0.95, 1.05) per
# channel, gamma U(0.8, 1.25); model/augment.py). 42 % of the test-texture pairs of synth-c1v get almost no
# right match (IR < 5 %, benchmarks/failure_modes.py) against 19 % on rooms wearing training textures: does a
# wider appearance at training time close part of that? Same command as the control with this config.
base: cpu-e16-c1-acc16-rooms6-lr1.yaml
name: cpu-e16-c1-acc16-rooms6-lr1-color
train:
  aug_color: 0.5
