# Session 17 (issue 28): cpu-e16-c1-acc16 (16 pairs per Adam step on one process, lr 4e-4) with the training-time
# image augmentation of cpu-e16-c1-real (colour / white balance / gamma jitter 0.5, corner darkening 0.3,
# Gaussian or motion blur on 30 % of the images, sensor noise 3, JPEG on 30 %). Measured against
# cpu-e16-c1-acc16 from the same --init and --seed at equal pairs: docs/stage1.md.
base: cpu-e16-c1-acc16.yaml
name: cpu-e16-c1-acc16-real
train:
  aug_color: 0.5
  aug_vignette: 0.3
  aug_blur: 0.3
  aug_noise: 3.0
  aug_jpeg: 0.3
