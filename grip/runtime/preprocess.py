"""Inference inputs without ground truth (torch-free), shared by the engine and the training data.

- the image is resized to the model input size (cv2 INTER_AREA) and K scaled with
  grip.geometry.resize_intrinsics; the network takes (1, 3, H_in, W_in) float32 in [0, 1];
- the cloud is validated ((N, 3), finite), optionally reduced to a seeded random subset of ``test_points``,
  voxelised, capped and turned into the neighbour pyramid (grip.runtime.pyramid);
- point patches (each level-0 point joins its nearest node) and image patches (fine pixels of each coarse
  cell) for grip.runtime.matching.

``model.data.prepare_sample`` builds on :func:`prepare_image` / :func:`prepare_points` and adds
augmentation, depth and targets; :func:`depth_masks` gives the benchmark protocol's depth masks.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from grip import geometry, io
from grip.errors import GripInputError
from grip.runtime.matching import grid_pixels, image_patches, point_patches
from grip.runtime.pyramid import Pyramid, build_pyramid
from grip.runtime.spec import InferenceSpec

MAX_DEPTH = 6.0  # sensor depth beyond this (metres) counts as invalid in the benchmark protocol
MIN_NODES = 2  # coarse nodes a cloud must keep after voxel subsampling


@dataclass
class Prepared:
    """One (image, cloud) pair ready for the networks and the matching."""

    image: np.ndarray  # (3, H_in, W_in) float32 in [0, 1]
    pyramid: Pyramid
    eval_points: np.ndarray  # (N, 3) float32 the cloud points fed to the network (cloud frame)
    K: np.ndarray  # (3, 3) original-image intrinsics
    K_input: np.ndarray  # (3, 3) model-input intrinsics
    image_hw: tuple[int, int]  # original image (height, width)
    img_patch_index: np.ndarray  # (M, r*r) fine pixels of each coarse patch
    pcd_patch_index: np.ndarray  # (N_c, S) level-0 points of each node, padded with N_0
    pcd_patch_mask: np.ndarray  # (N_c, S) bool
    pcd_node_mask: np.ndarray  # (N_c,) bool: the node has enough points


def prepare_image(rgb: np.ndarray, K: np.ndarray, input_hw: tuple[int, int]) -> tuple[np.ndarray, np.ndarray]:
    """rgb (H, W, 3) uint8 -> (image (3, H_in, W_in) float32 in [0, 1], K_input (3, 3))."""
    rgb = np.asarray(rgb)
    if rgb.ndim != 3 or rgb.shape[2] != 3 or rgb.dtype != np.uint8:
        raise GripInputError(
            "image", f"expected (H, W, 3) uint8 RGB, got {rgb.shape} {rgb.dtype}", field="shape"
        )
    h_in, w_in = input_hw
    K_input = geometry.resize_intrinsics(K, (rgb.shape[0], rgb.shape[1]), (h_in, w_in))
    if rgb.shape[:2] != (h_in, w_in):
        rgb = cv2.resize(rgb, (w_in, h_in), interpolation=cv2.INTER_AREA)
    image = np.ascontiguousarray(rgb.astype(np.float32).transpose(2, 0, 1) / 255.0)
    return image, K_input


def validate_intrinsics(K: np.ndarray, source: str = "intrinsics") -> np.ndarray:
    """K (3, 3) finite with positive focal lengths -> float64 copy."""
    K = np.asarray(K, np.float64)
    if K.shape != (3, 3):
        raise GripInputError(source, f"K must be 3x3, got {K.shape}", field="shape")
    if not np.isfinite(K).all():
        raise GripInputError(source, "NaN or inf in the intrinsics", field="values")
    if K[0, 0] <= 0 or K[1, 1] <= 0:
        raise GripInputError(source, "focal lengths must be positive", field="values")
    return K


def subset(points: np.ndarray, count: int | None, rng: np.random.Generator) -> np.ndarray:
    """A random subset of ``count`` rows in their original order (all rows when count is None or more)."""
    if count is None or len(points) <= count:
        return points
    return points[np.sort(rng.choice(len(points), count, replace=False))]


def prepare_points(
    cloud: np.ndarray, spec: InferenceSpec, *, workers: int = 1
) -> tuple[Pyramid, np.ndarray, np.ndarray, np.ndarray]:
    """cloud (N, 3) float32 (already subset / augmented) -> (pyramid, pcd_patch_index (N_c, S),
    pcd_patch_mask (N_c, S), pcd_node_mask (N_c,)). ``workers``: the pyramid's KD-tree query threads."""
    pyr = build_pyramid(cloud, spec.pyramid, workers=workers)
    m = spec.matching
    index, mask, node_mask = point_patches(
        pyr.points[0], pyr.points[-1], m.patch_max_points, m.patch_min_points
    )
    return pyr, index, mask, node_mask


def image_patch_index(spec: InferenceSpec) -> np.ndarray:
    """Fine-pixel indices of every coarse patch: (H_c*W_c, r*r), r = coarse_stride // fine_stride."""
    h_f, w_f = spec.fine_hw
    return image_patches(h_f, w_f, spec.coarse_stride // spec.fine_stride)


def prepare(
    rgb: np.ndarray, cloud: np.ndarray, K: np.ndarray, spec: InferenceSpec, *, source: str = "cloud",
    workers: int = 1,
) -> Prepared:  # fmt: skip
    """Inference inputs of an image (H, W, 3) uint8, a cloud (N, 3) and K (3, 3), no ground truth. The
    cloud is validated (GripInputError naming ``source``), reduced to the seeded subset of
    ``spec.test_points`` and must keep >= 2 coarse nodes after voxel subsampling. ``workers``: the
    pyramid's KD-tree query threads (-1: all cores; the result does not depend on it)."""
    K = validate_intrinsics(K)
    cloud = io.validate_points(cloud, source)
    image, K_input = prepare_image(rgb, K, spec.input_hw)
    cloud = subset(cloud, spec.test_points, np.random.default_rng(0))
    try:
        pyr, pcd_idx, pcd_mask, node_mask = prepare_points(cloud, spec, workers=workers)
    except GripInputError as exc:
        raise GripInputError(source, str(exc).split(": ", 1)[-1], field="count") from None
    nodes = len(pyr.points[-1])
    if nodes < MIN_NODES:
        raise GripInputError(source, f"too few points: {len(cloud)} points give {nodes} coarse node(s) after "
                             f"voxel subsampling (need >= {MIN_NODES})", field="count")  # fmt: skip
    return Prepared(
        image, pyr, cloud, K, K_input, (int(rgb.shape[0]), int(rgb.shape[1])), image_patch_index(spec),
        pcd_idx, pcd_mask, node_mask,
    )  # fmt: skip


def input_to_original(
    uv_input: np.ndarray, image_hw: tuple[int, int], input_hw: tuple[int, int]
) -> np.ndarray:
    """Model-input pixel coordinates (N, 2) -> original-image pixels (pixel-centre aligned, DESIGN §3)."""
    (h_o, w_o), (h_in, w_in) = image_hw, input_hw
    return np.stack([(uv_input[:, 0] + 0.5) * w_o / w_in - 0.5, (uv_input[:, 1] + 0.5) * h_o / h_in - 0.5], 1)


def fine_pixels(spec: InferenceSpec, image_hw: tuple[int, int]) -> np.ndarray:
    """Original-image (u, v) of every fine-grid cell centre: (H_f*W_f, 2) row-major."""
    h_f, w_f = spec.fine_hw
    return input_to_original(grid_pixels(h_f, w_f, spec.fine_stride), image_hw, spec.input_hw)


def coarse_pixels(spec: InferenceSpec, image_hw: tuple[int, int]) -> np.ndarray:
    """Original-image (u, v) of every coarse patch centre: (H_c*W_c, 2) row-major."""
    h_c, w_c = spec.coarse_hw
    return input_to_original(grid_pixels(h_c, w_c, spec.coarse_stride), image_hw, spec.input_hw)


def depth_masks(depth: np.ndarray, spec: InferenceSpec) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Sensor depth (H_o, W_o) metres -> (depth_f (H_f, W_f) sampled (nearest) at the fine-cell centres,
    img_patch_mask (M,) patches with any valid depth, img_pixel_mask (H_f*W_f,) fine cells with valid
    depth): the benchmark protocol's masks (the engine, which has no depth, uses none)."""
    h_f, w_f = spec.fine_hw
    depth_f = geometry.sample_depth_nearest(depth, fine_pixels(spec, depth.shape[:2]))
    depth_f = depth_f.reshape(h_f, w_f).astype(np.float32)
    valid = depth_f.reshape(-1) > 0
    return depth_f, valid[image_patch_index(spec)].any(axis=1), valid


def network_feeds(image: np.ndarray, pyramid: Pyramid) -> dict[str, np.ndarray]:
    """The stage-1 graph inputs by name: image (1, 3, H, W), points_l, neighbors_l, subsampling_l,
    upsampling_l (the names ``export.stage1`` gives them)."""
    feeds = {"image": np.ascontiguousarray(image[None], np.float32)}
    for name in ("points", "neighbors", "subsampling", "upsampling"):
        for level, array in enumerate(getattr(pyramid, name)):
            feeds[f"{name}_{level}"] = np.ascontiguousarray(array)
    return feeds
