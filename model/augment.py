"""Training-time image augmentation toward real sensors (issue 28): colour, vignetting, blur, noise, JPEG.

Only the image changes: the pose, the depth (the targets' ground truth) and the cloud stay as they are, so
every target remains exact. Each effect is off at strength 0 and then draws nothing from the generator, so a
config without them reproduces its samples bit for bit. Strengths (the ``train.aug_*`` config values):

- ``color`` s in [0, 1]: brightness x U(1 - 0.4 s, 1 + 0.4 s), contrast about the mean and saturation x the
  same range each, per-channel gains (white balance) x U(1 - 0.1 s, 1 + 0.1 s), then a
  gamma in U(1 / (1 + 0.5 s), 1 + 0.5 s);
- ``vignette`` v in [0, 0.9]: the corners darkened by U(0, v) with a quadratic fall-off from the centre;
- ``blur`` p in [0, 1]: with probability p a blur, half of them Gaussian (sigma U(0.5, 1.5) px), half motion
  blur (a line of U(3, 9) px in a uniform direction, the hand-held camera's shake); pixel sizes are at the
  model input's width and scaled to the image's;
- ``noise`` sigma in 8-bit units: additive Gaussian noise of std U(0, sigma);
- ``jpeg`` p in [0, 1]: with probability p a JPEG round trip at quality U(30, 90).
"""

from __future__ import annotations

import cv2
import numpy as np

EFFECTS = ("color", "vignette", "blur", "noise", "jpeg")


def motion_kernel(length: float, angle_rad: float) -> np.ndarray:
    """A normalised line kernel (k, k) float32 of ``length`` px at ``angle_rad`` (k odd, >= 3)."""
    k = max(3, int(np.ceil(length)) | 1)
    kernel = np.zeros((k, k), np.float32)
    c = (k - 1) / 2
    d = np.array([np.cos(angle_rad), np.sin(angle_rad)]) * (length - 1) / 2
    start, end = (int(round(c - d[0])), int(round(c - d[1]))), (int(round(c + d[0])), int(round(c + d[1])))
    cv2.line(kernel, start, end, 1.0, 1, cv2.LINE_AA)
    return kernel / kernel.sum()


def _color(img: np.ndarray, s: float, rng: np.random.Generator) -> np.ndarray:
    """img (H, W, 3) float32 in [0, 1] -> the colour-jittered image (module doc)."""
    lo, hi = 1 - 0.4 * s, 1 + 0.4 * s
    img = img * rng.uniform(lo, hi)
    mean = img.mean()
    img = (img - mean) * rng.uniform(lo, hi) + mean
    gray = img.mean(axis=2, keepdims=True)
    img = (img - gray) * rng.uniform(lo, hi) + gray
    img = img * rng.uniform(1 - 0.1 * s, 1 + 0.1 * s, size=3).astype(np.float32)
    gamma = rng.uniform(1 / (1 + 0.5 * s), 1 + 0.5 * s)
    return np.clip(img, 0.0, 1.0) ** gamma


def _vignette(img: np.ndarray, v: float, rng: np.random.Generator) -> np.ndarray:
    h, w = img.shape[:2]
    yy, xx = np.mgrid[0:h, 0:w].astype(np.float32)
    r2 = ((xx - (w - 1) / 2) / (w / 2)) ** 2 + ((yy - (h - 1) / 2) / (h / 2)) ** 2  # 2 at the corners
    return img * (1 - rng.uniform(0, v) * r2 / 2)[..., None]


def _blur(img: np.ndarray, p: float, scale: float, rng: np.random.Generator) -> np.ndarray:
    if rng.uniform() >= p:
        return img
    if rng.uniform() < 0.5:
        return cv2.GaussianBlur(img, (0, 0), sigmaX=rng.uniform(0.5, 1.5) * scale)
    kernel = motion_kernel(rng.uniform(3, 9) * scale, rng.uniform(0, np.pi))
    return cv2.filter2D(img, -1, kernel, borderType=cv2.BORDER_REFLECT)


def _jpeg(rgb: np.ndarray, p: float, rng: np.random.Generator) -> np.ndarray:
    if rng.uniform() >= p:
        return rgb
    quality = int(rng.uniform(30, 90))
    ok, buf = cv2.imencode(".jpg", rgb[..., ::-1], [cv2.IMWRITE_JPEG_QUALITY, quality])
    return cv2.imdecode(buf, cv2.IMREAD_COLOR)[..., ::-1] if ok else rgb


def augment_image(
    rgb: np.ndarray, rng: np.random.Generator, *, color: float = 0.0, vignette: float = 0.0,
    blur: float = 0.0, noise: float = 0.0, jpeg: float = 0.0, input_width: int | None = None,
) -> np.ndarray:  # fmt: skip
    """rgb (H, W, 3) uint8 -> the augmented image (H, W, 3) uint8 (module doc); ``input_width``: the model
    input's width, the scale of the blur sizes (None: the image's own)."""
    if not any((color, vignette, blur, noise, jpeg)):
        return rgb
    scale = rgb.shape[1] / input_width if input_width else 1.0
    img = rgb.astype(np.float32) / 255.0
    if color:
        img = _color(img, color, rng)
    if vignette:
        img = _vignette(img, vignette, rng)
    if blur:
        img = _blur(img, blur, scale, rng)
    if noise:
        img = img + rng.normal(scale=rng.uniform(0, noise) / 255.0, size=img.shape).astype(np.float32)
    out = np.clip(np.rint(img * 255.0), 0, 255).astype(np.uint8)
    if jpeg:
        out = _jpeg(np.ascontiguousarray(out), jpeg, rng)
    return np.ascontiguousarray(out)
