"""Benchmark pairs -> network inputs and training targets (NumPy; converted to tensors by the trainer).

One sample = one (image, fragment) pair of ``BENCH/metadata/<split>.jsonl`` (grip.data.benchmark). The
inference part (image resize, pyramid, patches) is grip.runtime.preprocess, which the ONNX engine runs as
well; this module adds augmentation, depth and targets:

- the image is resized to the config's input size (cv2 INTER_AREA), K scaled with
  grip.geometry.resize_intrinsics; the sensor depth is sampled (nearest) at the fine-grid cell centres
  for the ground truth and kept at full resolution for the metrics;
- training: fragment augmentation (PROTOCOL §1: rotation about a random axis <= 10.4 deg around the
  fragment centroid, translation sigma 5.8 cm per axis, jitter +-2.5 mm; the ground-truth pose is
  compensated) and a random subset of ``point.train_points`` points; evaluation: all points
  (or a seeded random ``point.test_points`` subset);
- the point pyramid (grip.runtime.pyramid), the point patches and image patches (grip.runtime.matching).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from grip import geometry
from grip.data.benchmark import Pair, load_pairs
from grip.errors import GripInputError
from grip.runtime.pipeline import reference_scale
from grip.runtime.preprocess import (
    MAX_DEPTH,
    Prepared,
    depth_masks,
    image_patch_index,
    prepare_image,
    prepare_points,
    subset,
)
from grip.runtime.spec import Acceptance, InferenceSpec, PoseSettings
from model import targets as tg
from model.augment import augment_image
from model.config import ModelConfig

__all__ = [
    "MAX_DEPTH",
    "PairDataset",
    "Sample",
    "View",
    "inference_spec",
    "prepare_sample",
    "prepare_views",
    "reference_scale",
    "subset",
]


@dataclass
class Sample(Prepared):
    """Everything one training / evaluation step needs (NumPy): the inference inputs
    (:class:`grip.runtime.preprocess.Prepared`) plus the sensor depth, the ground truth and the targets."""

    scene: str = ""
    image_path: str = ""
    cloud_path: str = ""
    depth: np.ndarray | None = None  # (H_o, W_o) original sensor depth, metres
    depth_f: np.ndarray | None = None  # (H_f, W_f) depth at the fine-grid cells
    T_camera_from_cloud: np.ndarray | None = None  # (4, 4) ground truth (after augmentation)
    img_patch_mask: np.ndarray | None = None  # (M,) patch has valid depth
    targets: dict[str, np.ndarray] | None = None


def augment_fragment(
    points: np.ndarray, T_camera_from_cloud: np.ndarray, rng: np.random.Generator, max_rotation_deg: float,
    translation_sigma: float, jitter: float,
) -> tuple[np.ndarray, np.ndarray]:  # fmt: skip
    """Rigidly perturb the fragment and compensate the pose: returns (points' (N,3) float32, T' (4,4))."""
    axis = rng.normal(size=3)
    axis /= np.linalg.norm(axis) + 1e-12
    angle = np.radians(rng.uniform(-max_rotation_deg, max_rotation_deg))
    R = geometry.axis_angle_to_matrix(axis * angle)
    c = points.mean(axis=0).astype(np.float64)
    t = c - R @ c + rng.normal(scale=translation_sigma, size=3)
    T_aug = geometry.make_pose(R, t)  # new_from_old
    moved = geometry.transform_points(T_aug, points) + rng.uniform(-jitter, jitter, size=points.shape)
    return moved.astype(np.float32), T_camera_from_cloud @ geometry.invert_pose(T_aug)


@dataclass(frozen=True)
class View:
    """One image of a fragment: rgb (H, W, 3) uint8, depth (H, W) metres, K (3, 3), the ground-truth
    T_camera_from_cloud (4, 4) and the image's path (for the metrics' records)."""

    rgb: np.ndarray
    depth: np.ndarray
    K: np.ndarray
    T_camera_from_cloud: np.ndarray
    image_path: str = ""


def prepare_sample(
    rgb: np.ndarray,
    depth: np.ndarray,
    cloud: np.ndarray,
    K: np.ndarray,
    T_camera_from_cloud: np.ndarray,
    cfg: ModelConfig,
    *,
    train: bool,
    rng: np.random.Generator,
    scene: str = "",
    image_path: str = "",
    cloud_path: str = "",
    with_targets: bool | None = None,
) -> Sample:
    """Build a :class:`Sample` from raw arrays (grip.runtime.preprocess for the image, the pyramid and the
    patches; training subsets and augments the cloud first). ``with_targets`` defaults to ``train``."""
    view = View(rgb, depth, K, T_camera_from_cloud, image_path)
    return prepare_views([view], cloud, cfg, train=train, rng=rng, scene=scene, cloud_path=cloud_path,
                         with_targets=with_targets)[0]  # fmt: skip


def prepare_views(
    views: list[View], cloud: np.ndarray, cfg: ModelConfig, *, train: bool, rng: np.random.Generator,
    scene: str = "", cloud_path: str = "", with_targets: bool | None = None,
) -> list[Sample]:  # fmt: skip
    """One :class:`Sample` per view of one fragment, the cloud subset, augmented and put through the pyramid
    once (``train.images_per_step``: the point side is shared; every view's ground truth is compensated by
    the same augmentation). One view draws from ``rng`` exactly as a single :func:`prepare_sample`."""
    pc, tc = cfg.point, cfg.train
    spec = inference_spec(cfg)
    cloud = np.asarray(cloud, dtype=np.float32)
    T_first = np.asarray(views[0].T_camera_from_cloud, dtype=np.float64)
    T_new = T_first
    if train:
        cloud = subset(cloud, pc.train_points, rng)
        if tc.augment:
            cloud, T_new = augment_fragment(
                cloud, T_first, rng, tc.aug_rotation_deg, tc.aug_translation_sigma, tc.aug_jitter
            )
    else:
        cloud = subset(cloud, spec.test_points, np.random.default_rng(0))
    old_from_new = geometry.invert_pose(T_first) @ T_new  # the augmentation's inverse (identity without)
    pyr, pcd_idx, pcd_mask, node_mask = prepare_points(cloud, spec)
    samples = []
    for i, v in enumerate(views):
        rgb = v.rgb
        if train:  # the image only: pose, depth and cloud (the targets' truth) stay exact
            rgb = augment_image(rgb, rng, color=tc.aug_color, vignette=tc.aug_vignette, blur=tc.aug_blur,
                                noise=tc.aug_noise, jpeg=tc.aug_jpeg,
                                input_width=spec.input_hw[1])  # fmt: skip
        image, K_input = prepare_image(rgb, v.K, spec.input_hw)
        T = T_new if i == 0 else np.asarray(v.T_camera_from_cloud, dtype=np.float64) @ old_from_new
        depth_f, img_mask, _ = depth_masks(v.depth, spec)
        sample = Sample(
            image, pyr, cloud, np.asarray(v.K, np.float64), K_input, tuple(int(x) for x in v.rgb.shape[:2]),
            image_patch_index(spec), pcd_idx, pcd_mask, node_mask, scene, v.image_path, cloud_path, v.depth,
            depth_f, T, img_mask,
        )  # fmt: skip
        if train if with_targets is None else with_targets:
            sample.targets = compute_targets(sample, cfg, rng)
        samples.append(sample)
    return samples


def inference_spec(cfg: ModelConfig) -> InferenceSpec:
    """The :class:`grip.runtime.spec.InferenceSpec` of a model config (what a bundle's manifest carries). The
    acceptance rule comes from the config's ``extra.acceptance`` ({"min_inliers", "min_inlier_ratio"}),
    else grip.runtime.spec.Acceptance's defaults."""
    ic, pc, pn = cfg.image, cfg.point, cfg.pnp
    pose = PoseSettings(pn.method, pn.max_iterations, pn.reprojection_error, pn.reference_width,
                        pn.coarse_prior, pn.t0_hypothesis, pn.keep_t0)  # fmt: skip
    acceptance = Acceptance(**(cfg.extra.get("acceptance") or {}))
    return InferenceSpec(ic.input_height, ic.input_width, ic.coarse_stride, ic.fine_stride, pc.pyramid(),
                         cfg.matching, pose, acceptance, pc.test_points)  # fmt: skip


def _fine_grid(sample: Sample, cfg: ModelConfig) -> tuple[np.ndarray, int]:
    """(K_f (3, 3) fine-grid intrinsics, fine cells per coarse cell side) of a sample."""
    ic = cfg.image
    return geometry.scale_intrinsics(sample.K_input, ic.fine_stride), ic.coarse_stride // ic.fine_stride


def coarse_overlaps_of(
    sample: Sample, cfg: ModelConfig, owner: np.ndarray | None = None, reduce: str = "max"
) -> np.ndarray:
    """Ground-truth patch / node overlaps (M, N_c) of a sample (model.targets.coarse_overlaps, ``reduce``
    "max" for the loss, "min" for the peers' PIR); ``owner`` (N_0,): each level-0 point's nearest node,
    computed when not given."""
    K_f, ratio = _fine_grid(sample, cfg)
    pts_f, nodes = sample.pyramid.points[0], sample.pyramid.points[-1]
    if owner is None:
        owner = tg.nearest_owner(pts_f, nodes)
    return tg.coarse_overlaps(
        sample.depth_f,
        K_f,
        pts_f,
        owner,
        len(nodes),
        sample.T_camera_from_cloud,
        ratio,
        cfg.loss.gt_radius,
        reduce,
    )


def compute_targets(sample: Sample, cfg: ModelConfig, rng: np.random.Generator) -> dict[str, np.ndarray]:
    """Coarse overlaps and fine candidates (model.targets) of a sample; with the loss's aux weights also the
    fine-grid depth and normals of the depth / normal head."""
    ic, lc = cfg.image, cfg.loss
    K_f, ratio = _fine_grid(sample, cfg)
    # pixel thresholds are given in original-image pixels (or at loss.reference_width); the fine grid is
    # coarser by this factor
    w_o = sample.depth.shape[1]
    px = ic.input_width / w_o / ic.fine_stride * reference_scale(lc.reference_width, w_o)
    pts_f, nodes = sample.pyramid.points[0], sample.pyramid.points[-1]
    owner = tg.nearest_owner(pts_f, nodes)
    gt_pix, gt_pt = tg.fine_gt(
        sample.depth_f, K_f, pts_f, sample.T_camera_from_cloud, lc.gt_radius, lc.gt_pixels * px
    )
    overlaps = coarse_overlaps_of(sample, cfg, owner, reduce=lc.coarse_overlap)
    cand = tg.fine_candidates(
        gt_pix, gt_pt, sample.depth_f, K_f, pts_f, sample.T_camera_from_cloud, owner, sample.pcd_patch_index,
        ratio, lc.fine_samples, lc.neg_radius, lc.neg_pixels * px, rng,
    )  # fmt: skip
    aux: dict[str, np.ndarray] = {}
    if lc.aux:
        normals, valid = tg.depth_normals(sample.depth_f, K_f)
        aux = {"aux_depth": sample.depth_f.reshape(-1).astype(np.float32),
               "aux_normal": normals.reshape(-1, 3), "aux_normal_valid": valid.reshape(-1)}  # fmt: skip
    return {
        **aux,
        "overlaps": overlaps,
        "gt_pixel": gt_pix,
        "gt_point": gt_pt,
        "pixel": cand.pixel,
        "point": cand.point,
        "pix_cand": cand.pix_cand,
        "pix_pos": cand.pix_pos,
        "pix_neg": cand.pix_neg,
        "pt_cand": cand.pt_cand,
        "pt_pos": cand.pt_pos,
        "pt_neg": cand.pt_neg,
        "glob_pos": cand.glob_pos,
        "glob_neg": cand.glob_neg,
    }


def load_pair_arrays(pair: Pair) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(rgb (H,W,3) uint8, depth (H,W) float32 metres, cloud (N,3) float32) of a benchmark pair."""
    return pair.read_image(), pair.read_depth(max_depth=MAX_DEPTH), pair.read_cloud()


def mix_pool(bench: str | Path, splits: tuple[str, ...]) -> list[Pair]:
    """The pairs of ``splits`` of ``bench`` in the scenes its train split has: a scene without training pairs
    is a test room (for ``grip data synth``, one drawn from the test textures), which no split brings in."""
    train_scenes = {p.scene for p in load_pairs(bench, "train")}
    return [p for split in splits for p in load_pairs(bench, split) if p.scene in train_scenes]


def _pool(benches: tuple[str, ...], splits: tuple[str, ...], field: str) -> list[Pair]:
    """The :func:`mix_pool` pairs of ``benches`` in the order named; a clear error for one without pairs."""
    pairs = []
    for bench in benches:
        found = mix_pool(bench, splits)
        if not found:
            raise GripInputError(bench, f"train.{field} has no pairs in {list(splits)}", field=field)
        pairs += found
    return pairs


def pool_indices(n: int, m: int) -> list[int]:
    """m indices into n items: each item once, repeated in turn, when m >= n; else m spread evenly over
    all n (so a share smaller than the pool still draws from every benchmark and split of it)."""
    if m >= n:
        return [j % n for j in range(m)]
    return [(j * n) // m for j in range(m)]


class PairDataset:
    """Indexable dataset over a benchmark split (usable as a torch map-style Dataset). For training on the
    train split with ``train.mix_share`` s > 0, the pairs of ``train.mix_bench`` (one benchmark or several:
    the ``train.mix_splits`` of their training rooms, :func:`mix_pool`, pooled in the order named) are
    appended (repeated as needed) so that they make a share s of the whole: e.g. new rooms; likewise the
    train pairs of ``train.real_bench`` at ``train.real_share`` (real frames among synthetic ones)."""

    def __init__(self, bench: str | Path, split: str, cfg: ModelConfig, *, train: bool, seed: int = 0):
        self.pairs = load_pairs(bench, split)
        self.mixed = 0  # pairs of train.mix_bench appended (training on the train split only)
        self.real = 0  # pairs of train.real_bench appended after them
        tc = cfg.train
        if train and split == "train" and tc.mix_share + tc.real_share > 0:
            total = len(self.pairs) / (1.0 - tc.mix_share - tc.real_share)  # the epoch's pairs, all shares
            self.mixed, self.real = round(total * tc.mix_share), round(total * tc.real_share)
            for benches, splits, count, field in (
                (tc.mix_benches, tc.mix_splits, self.mixed, "mix_bench"),
                (tc.real_benches, ("train",), self.real, "real_bench"),
            ):
                if count:
                    pool = _pool(benches, splits, field)
                    self.pairs = self.pairs + [pool[j] for j in pool_indices(len(pool), count)]
        self.bench = Path(bench)
        self.cfg = cfg
        self.train = train
        self.seed = seed
        self.epoch = 0
        self.by_cloud: dict[Path, list[int]] = {}  # the pairs of each fragment (train.images_per_step)
        for i, pair in enumerate(self.pairs):
            self.by_cloud.setdefault(pair.cloud, []).append(i)

    def __len__(self) -> int:
        return len(self.pairs)

    def set_epoch(self, epoch: int) -> None:
        self.epoch = epoch

    def _rel(self, p: Path) -> str:
        try:
            return str(p.relative_to(self.bench))
        except ValueError:
            return str(p)

    def __getitem__(self, index: int) -> Sample | list[Sample]:
        """The sample of pair ``index``; in training with ``train.images_per_step`` K > 1 a list: that pair
        and up to K - 1 other pairs of its fragment (drawn without replacement, seeded by (seed, epoch,
        index)), prepared together (:func:`prepare_views`)."""
        pair = self.pairs[index]
        rng = np.random.default_rng([self.seed, self.epoch, index])
        k = self.cfg.train.images_per_step if self.train else 1
        others = [j for j in self.by_cloud[pair.cloud] if j != index]
        pick = np.random.default_rng([self.seed, self.epoch, index, 1]).permutation(others)[: k - 1]
        views = [self.view(j) for j in [index, *pick.tolist()]]
        samples = prepare_views(views, pair.read_cloud(), self.cfg, train=self.train, rng=rng,
                                scene=pair.scene, cloud_path=self._rel(pair.cloud))  # fmt: skip
        return samples if k > 1 else samples[0]

    def view(self, index: int) -> View:
        """The image side of pair ``index`` (rgb, depth, K, ground truth, image path)."""
        p = self.pairs[index]
        return View(
            p.read_image(), p.read_depth(max_depth=MAX_DEPTH), p.K, p.T_camera_from_cloud, self._rel(p.image)
        )


def to_numpy_inputs(sample: Sample) -> dict[str, Any]:
    """The network inputs of a sample as NumPy arrays (the engine feeds the same to ONNX)."""
    p = sample.pyramid
    return {
        "image": sample.image[None],
        "points": p.points,
        "neighbors": p.neighbors,
        "subsampling": p.subsampling,
        "upsampling": p.upsampling,
    }
