"""Sensor models: a Kinect-like depth camera and a simple colour camera (exposure, tone curve, noise).

Depth (metres, 0 = invalid):
- axial noise with sigma(z) = DEPTH_SIGMA0 + DEPTH_SIGMA2 * (z - DEPTH_Z0)^2 (Gaussian, per pixel): the
  Kinect v1 axial noise model of Nguyen, Izadi and Lovell (3DIMPVT 2012), 0.6 cm at 2 m, 1.4 cm at 3 m,
  4.1 cm at 5 m;
- holes where the surface is seen at a grazing angle (|cos| below GRAZING_COS, random below 2x that),
  at depth discontinuities (both sides of an edge, plus a projector-shadow band on the far side), on glass,
  as sparse random dropouts, below MIN_RANGE and beyond MAX_RANGE;
- optionally (``grip data synth --dark-holes P``, :func:`dark_surface_holes`) blotches of missing depth on
  dark surfaces, whose weak return of the projected infrared pattern real structured-light sensors lose;
- millimetre quantisation happens when the map is written as a uint16 PNG.

Colour: linear RGB x exposure x vignetting -> filmic tone curve -> gamma 2 -> slight optical blur ->
additive noise that grows with brightness -> uint8.

Random numbers come from per-sequence noise banks (crops at random offsets per frame), which is much
cheaper than drawing fresh normals for every pixel and still deterministic for a seed.
"""

from __future__ import annotations

from dataclasses import dataclass

import math

import cv2
import numpy as np

DEPTH_SIGMA0 = 1.2e-3  # m
DEPTH_SIGMA2 = 1.9e-3  # 1/m
DEPTH_Z0 = 0.4  # m
MIN_RANGE = 0.35  # m
MAX_RANGE = 6.0  # m
GRAZING_COS = 0.12
DROPOUT = 0.002
EDGE_ABS = 0.03  # m
EDGE_REL = 0.03  # fraction of z
DARK_ALBEDO = 0.08  # linear albedo luminance below which a surface starts to lose depth (--dark-holes)
DARK_BLOTCH = 2.5  # px at 640 wide: the smoothing of the noise that shapes the holes into blotches


@dataclass
class NoiseBank:
    """Pre-drawn noise (2H, 2W) for one sequence; ``crop`` returns an (H, W) window chosen by ``rng``."""

    normal: np.ndarray  # (2H, 2W) float32 N(0, 1)
    uniform: np.ndarray  # (2H, 2W) float32 U(0, 1)
    color: np.ndarray  # (2H, 2W, 3) float32 N(0, 1)

    @staticmethod
    def make(rng: np.random.Generator, height: int, width: int) -> NoiseBank:
        shape = (2 * height, 2 * width)
        return NoiseBank(
            rng.standard_normal(shape, dtype=np.float32),
            rng.random(shape, dtype=np.float32),
            rng.standard_normal((*shape, 3), dtype=np.float32),
        )

    def crop(self, rng: np.random.Generator, arr: np.ndarray, height: int, width: int) -> np.ndarray:
        y = int(rng.integers(0, arr.shape[0] - height + 1))
        x = int(rng.integers(0, arr.shape[1] - width + 1))
        return arr[y : y + height, x : x + width]


def depth_sigma(z: np.ndarray) -> np.ndarray:
    """Axial noise standard deviation (m) at depth z (m)."""
    return DEPTH_SIGMA0 + DEPTH_SIGMA2 * (z - DEPTH_Z0) ** 2


def simulate_depth(
    z: np.ndarray, cos: np.ndarray, no_depth: np.ndarray, bank: NoiseBank, rng: np.random.Generator
) -> np.ndarray:
    """Ideal depth z (H,W) (inf = no surface), |cos| of incidence (H,W), glass mask (H,W)
    -> sensor depth (H,W) float32 metres, 0 = invalid."""
    H, W = z.shape
    zf = np.where(np.isfinite(z), z, np.float32(0.0)).astype(np.float32)
    noise = bank.crop(rng, bank.normal, H, W)
    u = bank.crop(rng, bank.uniform, H, W)
    out = zf + depth_sigma(zf) * noise
    bad = (zf < MIN_RANGE) | (zf > MAX_RANGE) | (out < MIN_RANGE) | (out > MAX_RANGE) | no_depth
    # grazing angles: always invalid below GRAZING_COS, increasingly likely up to twice that
    bad |= cos < GRAZING_COS * (1.0 + u)
    # depth discontinuities: local 3x3 range large compared with the depth
    big = np.where(zf > 0, zf, np.float32(MAX_RANGE * 2))
    k3 = np.ones((3, 3), np.uint8)
    zmax = cv2.dilate(big, k3)
    zmin = cv2.erode(big, k3)
    bad |= (zmax - zmin) > (EDGE_ABS + EDGE_REL * zmin)
    # projector shadow: a band on the far side of an edge (projector to the camera's right, like a Kinect)
    band = max(1, round(3 * W / 640))
    kern = np.ones((1, 2 * band + 1), np.uint8)
    kern[0, : band + 1] = 0  # only look to the right
    nearer_right = cv2.erode(big, kern, borderType=cv2.BORDER_REPLICATE)
    bad |= nearer_right < big - (EDGE_ABS + EDGE_REL * big)
    bad |= u > 1.0 - DROPOUT
    out[bad] = 0.0
    return out


def dark_surface_holes(
    albedo: np.ndarray, strength: float, bank: NoiseBank, rng: np.random.Generator
) -> np.ndarray:
    """Where a dark surface loses its depth: linear albedo luminance (H,W) -> hole mask (H,W) bool.
    A pixel is a hole with probability ``strength`` x clip(1 - albedo / DARK_ALBEDO, 0, 1) (black: strength,
    albedo >= DARK_ALBEDO: never); the draws come from spatially smoothed noise with uniform marginals, so the
    holes are blotches a few pixels wide, as on real sensors, not salt noise."""
    H, W = albedo.shape
    sigma = DARK_BLOTCH * W / 640.0
    n = cv2.GaussianBlur(bank.crop(rng, bank.normal, H, W), (0, 0), sigma)
    n = n / max(float(n.std()), 1e-6)
    u = std_normal_cdf(n)
    p = np.float32(strength) * np.clip(1.0 - albedo / np.float32(DARK_ALBEDO), 0.0, 1.0)
    return u < p


def std_normal_cdf(x: np.ndarray) -> np.ndarray:
    """Phi(x) elementwise, float32 (Abramowitz-Stegun 7.1.26 erf, |error| < 1.5e-7)."""
    z = np.abs(x).astype(np.float32) / np.float32(math.sqrt(2.0))
    t = 1.0 / (1.0 + 0.3275911 * z)
    poly = t * (0.254829592 + t * (-0.284496736 + t * (1.421413741 + t * (-1.453152027 + t * 1.061405429))))
    erf = 1.0 - poly * np.exp(-z * z)
    return (0.5 * (1.0 + np.sign(x) * erf)).astype(np.float32)


@dataclass
class ColorParams:
    vignette: float = 0.25  # brightness loss at the image corners
    blur_sigma: float = 0.6  # px at 640x480
    read_noise: float = 0.006
    shot_noise: float = 0.014
    white: float = 2.5  # linear value mapped to white by the tone curve


def vignette_map(height: int, width: int, strength: float) -> np.ndarray:
    yy, xx = np.mgrid[0:height, 0:width].astype(np.float32)
    r2 = ((xx - (width - 1) / 2) / (width / 2)) ** 2 + ((yy - (height - 1) / 2) / (height / 2)) ** 2
    return (1.0 - strength * r2 / 2.0).astype(np.float32)


def auto_exposure(color_lin: np.ndarray, target: float = 0.16) -> float:
    """Exposure that brings the mean linear luminance (robust, trimmed) to ``target``."""
    lum = color_lin[::4, ::4] @ np.array([0.2126, 0.7152, 0.0722], dtype=np.float32)
    m = float(np.mean(np.clip(lum, 0, np.percentile(lum, 98))))
    return target / max(m, 1e-4)


def expose(
    color_lin: np.ndarray,
    exposure: float,
    vignette: np.ndarray,
    bank: NoiseBank,
    rng: np.random.Generator,
    params: ColorParams,
) -> np.ndarray:
    """Linear RGB (H,W,3) -> camera image (H,W,3) uint8."""
    H, W = color_lin.shape[:2]
    x = color_lin * (np.float32(exposure) * vignette)[..., None]
    w2 = np.float32(params.white**2)
    y = x * (1.0 + x / w2) / (1.0 + x)  # extended Reinhard
    srgb = np.sqrt(np.clip(y, 0.0, 1.0))
    sigma = params.blur_sigma * W / 640.0
    if sigma > 0.3:
        srgb = cv2.GaussianBlur(srgb, (0, 0), sigma)
    n = bank.crop(rng, bank.color, H, W)
    srgb = srgb + n * (np.float32(params.read_noise) + np.float32(params.shot_noise) * np.sqrt(srgb))
    return np.clip(srgb * 255.0 + 0.5, 0, 255).astype(np.uint8)
