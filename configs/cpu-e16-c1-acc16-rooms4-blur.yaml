# Session 20 (issue 28's blur A/B, its blur arm): cpu-e16-c1-acc16-rooms4 with a blur on half of the training
# images (train.aug_blur 0.5: half Gaussian, sigma U(0.5, 1.5) px; half a motion line of U(3, 9) px;
# model.augment). The lever chosen by the sensitivity check: c12 loses most of its matches under blur and none
# under noise, colour, JPEG or vignetting (`python -m tools.match_check ... --image-aug blur=1`, docs/stage1.md).
# Same command as the control with this config.
base: cpu-e16-c1-acc16-rooms4.yaml
name: cpu-e16-c1-acc16-rooms4-blur
train:
  aug_blur: 0.5
