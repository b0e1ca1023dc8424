# Session 16 (issue 28): the chain's recipe (cpu-e16-c1-ft2k) with the training-time image augmentation toward
# real sensors (model.augment): colour / white balance / gamma jitter, corner darkening, Gaussian or motion blur
# on 30 % of the images, sensor noise, a JPEG round trip on 30 % (docs/images/augment.jpg shows each). Measure
# against cpu-e16-c1-ft2k from the same --init and --seed at equal pairs on the zero-shot real pairs (SUN3D,
# TUM cabinet) with synth-c1 val beside them. Not run yet.
base: cpu-e16-c1-ft2k.yaml
name: cpu-e16-c1-real
train:
  aug_color: 0.5
  aug_vignette: 0.3
  aug_blur: 0.3
  aug_noise: 3.0
  aug_jpeg: 0.3
