"""``grip data prepare``: build an image <-> fragment registration benchmark from RGB-D sequences.

PROTOCOL §1.

For every sequence of a split:

- fragments: runs of ``frames_per_fragment`` (25) consecutive frames (consecutive *available* frames: TUM
  keyframe sets are used as they come; a trailing incomplete run is dropped) fused by voxel averaging
  (2.5 cm) into one cloud, saved as float32 (N,3) ``BENCH/fragments/<scene>/<sequence>_<start>.npy`` in
  the *storage frame* (``fragment_frame``): ``world`` (default, **ours**, PROTOCOL §1) = the sequence's world
  frame shifted by a seeded random translation (norm 1-3 m, direction uniform; seeded by (seed, fragment
  key)), so that no pair's ``T_camera_from_cloud`` is the identity (the fragment's first camera is also one
  of the sampled images, and some datasets' world frame is their first camera); ``first-camera`` = the
  run's first camera frame (the benchmarks before session 6: about 30 % of synthetic pairs had T = I, which
  a model can score without matching anything). The summary reports the RR of the identity pose per split
  (``identity_rr``, percent; ~0 for ``world``);
- images: one frame every ``image_stride`` (= frames_per_fragment) frames from ``image_offset`` (0). An image
  may be one of a fragment's own frames (the peers' recipe does not exclude it);
- pairs: every image x every fragment of the same scene and split (any sequence of that split), kept when the
  overlap (ours: fraction of the image's valid-depth pixels whose back-projected point has a fragment point
  within 3.75 cm, fragment moved into the camera by the ground-truth pose) is >= ``min_overlap`` (0.5;
  0.3 for RGB-D V2). A sub-sampled estimate (every 8th row / column) first discards candidates more than 0.15
  below the threshold; every stored overlap is computed on all valid pixels.

Output: ``BENCH/metadata/{train,val,test}.jsonl`` (one pair per line: scene, image, depth, cloud, K,
T_camera_from_cloud, overlap, + depth_scale, sequence, image_frame, cloud_sequence, cloud_frames,
cloud_points, depth_error; paths relative to BENCH), colour images copied and depth re-encoded as 16-bit
millimetres (invalid and beyond ``max_depth`` = 0) under ``BENCH/images/<scene>/<sequence>/``, and
``BENCH/summary.json``. ``depth_error`` is a ground-truth sanity check: the median |z - depth| (metres) of
the fragment projected into the image (:func:`grip.data.fusion.projection_depth_error`); sensor noise and pose
error of the dataset set its floor.

Splits (``--split-by``): ``files`` = 7-Scenes TrainSplit.txt / TestSplit.txt (test = TestSplit sequences;
val = the last TrainSplit sequence of every scene that has at least two, unless ``--no-val``); ``scene`` =
scene lists (RGB-D V2 default: scenes 1-8 train, 9-10 val, 11-14 test); ``all`` = every sequence into
``--all-split`` (test); ``auto`` (default) = ``files`` for 7-Scenes scenes that have both split files and
``all`` otherwise, ``scene`` for RGB-D V2, ``all`` for TUM; ``time`` = every sequence cut in time order
(``--time-split``: the first share train, the next val, the rest test).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import re
import shutil
import sys
import time
import zlib
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from scipy.spatial import cKDTree

from grip.data import datasets, fusion
from grip import geometry, io
from grip.errors import GripInputError

SPLITS = ("train", "val", "test")
DEFAULT_MIN_OVERLAP = {"7scenes": 0.5, "tum": 0.5, "rgbdv2": 0.3}
RGBDV2_SCENES = {"train": "1-8", "val": "9-10", "test": "11-14"}
PREFILTER_STRIDE = 8
PREFILTER_MARGIN = 0.15
HIST_EDGES = tuple(round(0.05 * i, 2) for i in range(21))
FRAGMENT_FRAMES = ("world", "first-camera")
OFFSET_RANGE = (1.0, 3.0)  # metres: norm of the random translation of the "world" storage frame


# ----------------------------------------------------------------------------- pairs (the loader side)
@dataclass(frozen=True, eq=False)
class Pair:
    """One benchmark pair. Paths are absolute (resolved against the benchmark folder)."""

    scene: str
    image: Path
    depth: Path
    cloud: Path
    K: np.ndarray  # (3,3)
    T_camera_from_cloud: np.ndarray  # (4,4)
    overlap: float
    depth_scale: float = 1000.0
    extra: dict[str, Any] = field(default_factory=dict)

    def read_image(self) -> np.ndarray:
        """(H,W,3) uint8 RGB."""
        return io.read_image(self.image)

    def read_depth(self, max_depth: float | None = None) -> np.ndarray:
        """(H,W) float32 metres, invalid = 0."""
        return io.read_depth(self.depth, scale=self.depth_scale, max_depth=max_depth)

    def read_cloud(self) -> np.ndarray:
        """(N,3) float32 fragment points in the fragment frame."""
        return io.read_cloud(self.cloud)


@dataclass(frozen=True, eq=False)
class TurnedPair(Pair):
    """A pair whose cloud is read turned by ``R`` (p -> R p); its ground truth is given in the turned frame."""

    R: np.ndarray = field(default_factory=lambda: np.eye(3))

    def read_cloud(self) -> np.ndarray:
        return (super().read_cloud().astype(np.float64) @ self.R.T).astype(np.float32)


def turned_pairs(pairs: list[Pair], R: np.ndarray) -> list[Pair]:
    """The pairs with their clouds turned by the rotation R (3, 3) (p -> R p) and T_camera_from_cloud -> T R^T,
    so the task is the same one in another cloud frame (``grip eval --cloud-up``, ``tools.match_check
    --rotate``)."""
    out: list[Pair] = []
    for p in pairs:
        values = {f.name: getattr(p, f.name) for f in dataclasses.fields(Pair)}
        T = geometry.turned_pose(p.T_camera_from_cloud, R)
        out.append(TurnedPair(**(values | {"T_camera_from_cloud": T}), R=np.asarray(R, np.float64)))
    return out


def up_pairs(pairs: list[Pair], cloud_up: str | None, source: str = "--cloud-up") -> list[Pair]:
    """``grip eval --cloud-up``: the pairs turned (:func:`turned_pairs`) so that clouds whose frame has
    ``cloud_up`` as its up direction stand z-up; unchanged when None."""
    if cloud_up is None:
        return pairs
    if geometry.is_auto_up(cloud_up):
        raise GripInputError(source, "auto chooses the up axis per registration (grip register, the service); "
                             "an evaluation turns every pair by one given axis", field="cloud_up")  # fmt: skip
    return turned_pairs(pairs, geometry.up_rotation(geometry.parse_up(cloud_up, source)))


def _pair_from_json(d: Any, bench: Path, source: str) -> Pair:
    if not isinstance(d, dict):
        raise GripInputError(source, "each line must be a JSON object", field="values")
    missing = [
        k for k in ("scene", "image", "depth", "cloud", "K", "T_camera_from_cloud", "overlap") if k not in d
    ]
    if missing:
        raise GripInputError(source, f"missing keys {missing}", field="keys")
    try:
        K = geometry.validate_intrinsics(np.asarray(d["K"], dtype=np.float64), source=f"{source} K")
        T = geometry.validate_pose(
            np.asarray(d["T_camera_from_cloud"], dtype=np.float64), source=f"{source} T_camera_from_cloud"
        )
        overlap = float(d["overlap"])
        scale = float(d.get("depth_scale", 1000.0))
    except (TypeError, ValueError) as exc:
        if isinstance(exc, GripInputError):
            raise
        raise GripInputError(source, f"bad numeric field ({exc})", field="values") from None

    def resolve(p: Any) -> Path:
        if not isinstance(p, str) or not p:
            raise GripInputError(source, f"paths must be non-empty strings, got {p!r}", field="values")
        q = Path(p)
        return q if q.is_absolute() else bench / q

    known = {"scene", "image", "depth", "cloud", "K", "T_camera_from_cloud", "overlap", "depth_scale"}
    return Pair(
        scene=str(d["scene"]),
        image=resolve(d["image"]),
        depth=resolve(d["depth"]),
        cloud=resolve(d["cloud"]),
        K=K,
        T_camera_from_cloud=T,
        overlap=overlap,
        depth_scale=scale,
        extra={k: v for k, v in d.items() if k not in known},
    )


def unseen_rooms(bench: str | Path) -> list[str]:
    """The scenes of ``bench``'s test split that its train split never shows (sorted): the rooms a model
    trained on the benchmark has never seen."""
    train = {p.scene for p in load_pairs(bench, "train")}
    return sorted({p.scene for p in load_pairs(bench, "test")} - train)


def load_pairs(bench_dir: str | Path, split: str) -> list[Pair]:
    """Read ``BENCH/metadata/<split>.jsonl`` -> list of :class:`Pair` (file order)."""
    bench = Path(bench_dir)
    path = bench / "metadata" / f"{split}.jsonl"
    if not path.is_file():
        have = (
            sorted(p.stem for p in (bench / "metadata").glob("*.jsonl"))
            if (bench / "metadata").is_dir()
            else []
        )
        raise GripInputError(str(path), f"no such split file (available: {have or 'none'})", code="not_found")
    pairs = []
    for lineno, line in enumerate(path.read_text().splitlines(), 1):
        if not line.strip():
            continue
        src = f"{path}:{lineno}"
        try:
            d = json.loads(line)
        except json.JSONDecodeError as exc:
            raise GripInputError(src, f"invalid JSON ({exc.msg})", field="values") from None
        pairs.append(_pair_from_json(d, bench, src))
    return pairs


# ----------------------------------------------------------------------------- split assignment
def _parse_scene_list(spec: str | None) -> list[tuple[str, Any]]:
    """'1-8,kitchen,10' -> [('range', (1, 8)), ('name', 'kitchen'), ('range', (10, 10))]."""
    out: list[tuple[str, Any]] = []
    for tok in (spec or "").split(","):
        tok = tok.strip()
        if not tok:
            continue
        m = re.fullmatch(r"(\d+)\s*-\s*(\d+)", tok)
        if m:
            out.append(("range", (int(m.group(1)), int(m.group(2)))))
        elif tok.isdigit():
            out.append(("range", (int(tok), int(tok))))
        else:
            out.append(("name", tok))
    return out


def _scene_matches(name: str, items: list[tuple[str, Any]]) -> bool:
    m = re.search(r"(\d+)$", name)
    num = int(m.group(1)) if m else None
    for kind, val in items:
        if kind == "name" and val == name:
            return True
        if kind == "range" and num is not None and val[0] <= num <= val[1]:
            return True
    return False


def split_in_time(scene: datasets.Scene, shares: tuple[float, float]) -> datasets.Scene:
    """The scene with each sequence cut into three consecutive runs of frames, ``NAME-train`` (the first
    ``shares[0]`` of the frames), ``NAME-val`` (the next ``shares[1]``) and ``NAME-test`` (the rest): one
    real sequence gives its own val and test pairs from later in time (the same place, other views)."""
    cut = []
    for seq in scene.sequences:
        n = len(seq.frames)
        a, b = round(n * shares[0]), round(n * (shares[0] + shares[1]))
        for split, lo, hi in (("train", 0, a), ("val", a, b), ("test", b, n)):
            if hi > lo:
                cut.append(dataclasses.replace(seq, name=f"{seq.name}-{split}", frames=seq.frames[lo:hi]))
    return dataclasses.replace(scene, sequences=tuple(cut), train_sequences=None, test_sequences=None)


def assign_splits(
    scenes: Sequence[datasets.Scene],
    fmt: str,
    split_by: str = "auto",
    *,
    scene_lists: dict[str, str] | None = None,
    all_split: str = "test",
    val: bool = True,
) -> tuple[dict[tuple[str, str], str], list[str]]:
    """(scene, sequence) -> split, plus human-readable notes on the policy used."""
    if all_split not in SPLITS:
        raise GripInputError("all_split", f"must be one of {SPLITS}, got {all_split!r}")
    notes: list[str] = []
    out: dict[tuple[str, str], str] = {}
    if split_by == "auto":
        split_by = {"7scenes": "files", "rgbdv2": "scene", "tum": "all"}[fmt]
        auto = True
    else:
        auto = False
    if split_by not in ("files", "scene", "all", "time"):
        raise GripInputError("split_by", f"unknown split policy {split_by!r} (files, scene, all, time, auto)")
    if split_by == "time":  # the sequences were cut by split_in_time: their names end in -train / -val / -test
        notes.append("split by time: each sequence's first frames train, the next val, the last test")
        for sc in scenes:
            for seq in sc.sequences:
                out[(sc.name, seq.name)] = seq.name.rsplit("-", 1)[1]
        return out, notes
    if split_by == "scene":
        lists = dict(scene_lists or {})
        if not any(lists.get(s) for s in SPLITS):
            if fmt != "rgbdv2":
                raise GripInputError(
                    "split_by", "--split-by scene needs --train-scenes/--val-scenes/--test-scenes"
                )
            lists = dict(RGBDV2_SCENES)
        parsed = {s: _parse_scene_list(lists.get(s)) for s in SPLITS}
        notes.append("split by scene: " + "; ".join(f"{s} = {lists.get(s) or '-'}" for s in SPLITS))
        for sc in scenes:
            hits = [s for s in SPLITS if _scene_matches(sc.name, parsed[s])]
            if len(hits) > 1:
                raise GripInputError("split_by", f"scene {sc.name!r} is listed in several splits: {hits}")
            if not hits:
                notes.append(f"scene {sc.name} is in no split list: skipped")
                continue
            for seq in sc.sequences:
                out[(sc.name, seq.name)] = hits[0]
        return out, notes
    if split_by == "all":
        notes.append(f"all sequences -> {all_split}")
        for sc in scenes:
            for seq in sc.sequences:
                out[(sc.name, seq.name)] = all_split
        return out, notes
    # files
    for sc in scenes:
        if sc.train_sequences is None or sc.test_sequences is None:
            if not auto:
                miss = "TrainSplit.txt" if sc.train_sequences is None else "TestSplit.txt"
                raise GripInputError(
                    str(sc.path / miss), "split file missing (use --split-by all or scene)", code="not_found"
                )
            notes.append(f"scene {sc.name}: no TrainSplit.txt/TestSplit.txt, all sequences -> {all_split}")
            for seq in sc.sequences:
                out[(sc.name, seq.name)] = all_split
            continue
        train = sorted(sc.train_sequences, key=lambda n: int(n.split("-")[1]))
        val_seqs = [train[-1]] if val and len(train) >= 2 else []
        for name in sc.test_sequences:
            out[(sc.name, name)] = "test"
        for name in train:
            if (sc.name, name) in out:
                raise GripInputError(
                    str(sc.path / "TrainSplit.txt"), f"{name} is in both TrainSplit and TestSplit"
                )
            out[(sc.name, name)] = "val" if name in val_seqs else "train"
        unassigned = [s.name for s in sc.sequences if (sc.name, s.name) not in out]
        if unassigned:
            notes.append(f"scene {sc.name}: {unassigned} in neither split file: skipped")
    if any(sc.train_sequences is not None and sc.test_sequences is not None for sc in scenes):
        notes.append(
            "split files: test = TestSplit; val = last TrainSplit sequence of scenes with >= 2"
            if val
            else "split files: test = TestSplit; no val split"
        )
    return out, notes


# ----------------------------------------------------------------------------- building
@dataclass
class _Image:
    ref: datasets.FrameRef
    coarse_pts: np.ndarray  # (M,3) camera-frame points on the sub-sampled pixel grid
    T_camera_from_world: np.ndarray
    color_rel: str = ""
    depth_rel: str = ""


def _image_depth(ref: datasets.FrameRef) -> np.ndarray:
    """The image depth exactly as stored in BENCH (16-bit mm, then read back as float32 metres), so that the
    stored overlap and depth_error can be recomputed from the benchmark's own files bit for bit."""
    d = ref.read_depth().astype(np.float64) * 1000.0
    raw = np.where(np.isfinite(d) & (d > 0) & (d < 65535), np.rint(d), 0).astype(np.uint16)
    return raw.astype(np.float32) / np.float32(1000.0)


def _fragment_rng(seed: int, key: str) -> np.random.Generator:
    return np.random.default_rng([seed, zlib.crc32(key.encode())])


def storage_from_fragment(
    T_world_from_frag: np.ndarray, fragment_frame: str, rng: np.random.Generator
) -> np.ndarray:
    """T_store_from_frag (4,4): the rigid map from the fused fragment's first-camera frame to the frame its
    points are stored in (see the module docstring). ``rng`` draws the random offset of ``world``."""
    if fragment_frame == "first-camera":
        return np.eye(4)
    if fragment_frame != "world":
        raise GripInputError("fragment_frame", f"must be one of {FRAGMENT_FRAMES}, got {fragment_frame!r}")
    direction = rng.normal(size=3)
    direction /= np.linalg.norm(direction) + 1e-12
    offset = geometry.make_pose(np.eye(3), direction * rng.uniform(*OFFSET_RANGE))
    return offset @ np.asarray(T_world_from_frag, dtype=np.float64)


def identity_registered(points: np.ndarray, T_camera_from_cloud: np.ndarray, threshold: float = 0.10) -> bool:
    """Whether the identity pose would count as registered (PROTOCOL §3: RMSE < 10 cm over the points)."""
    pts = np.asarray(points, dtype=np.float64)
    moved = geometry.transform_points(np.asarray(T_camera_from_cloud, dtype=np.float64), pts)
    return bool(np.sqrt(np.mean(np.sum((moved - pts) ** 2, axis=1))) < threshold)


def _safe(name: str) -> str:
    return re.sub(r"[^A-Za-z0-9._-]+", "_", name)


def _copy_image(img: _Image, bench: Path) -> None:
    """Copy the colour file and write depth as 16-bit mm into BENCH/images (once per image)."""
    if img.color_rel:
        return
    ref = img.ref
    rel_dir = Path("images") / _safe(ref.scene) / _safe(ref.sequence)
    (bench / rel_dir).mkdir(parents=True, exist_ok=True)
    ext = ref.color_path.suffix.lower()
    color_rel = rel_dir / f"{_safe(ref.name)}.color{ext}"
    depth_rel = rel_dir / f"{_safe(ref.name)}.depth.png"
    io.read_image(ref.color_path)  # validate before copying
    shutil.copyfile(ref.color_path, bench / color_rel)
    io.write_depth(bench / depth_rel, _image_depth(ref), scale=1000.0)
    img.color_rel = color_rel.as_posix()
    img.depth_rel = depth_rel.as_posix()


def _histogram(values: Sequence[float]) -> list[int]:
    counts, _ = np.histogram(
        np.clip(np.asarray(values, dtype=np.float64), 0.0, 1.0), bins=np.array(HIST_EDGES)
    )
    return [int(c) for c in counts]


@dataclass(frozen=True, eq=False)
class PrepareSettings:
    """The settings of one :func:`prepare_benchmark` run, validated on construction (GripInputError names a
    bad one); ``image_stride`` (None: ``frames_per_fragment``) and ``min_overlap`` (None: the format's
    default) are resolved to the values used."""

    fmt: str
    frames_per_fragment: int = 25
    image_stride: int | None = None
    image_offset: int = 0
    min_overlap: float | None = None
    split_by: str = "auto"  # as given ("auto" stays "auto": the summary records the request)
    scene_lists: dict[str, str] | None = None
    all_split: str = "test"
    val: bool = True
    voxel: float = fusion.DEFAULT_VOXEL
    max_points: int | None = None
    seed: int = 0
    fragment_frame: str = "world"
    K: np.ndarray | None = None
    max_depth: float = datasets.DEFAULT_MAX_DEPTH
    overlap_radius: float = fusion.OVERLAP_RADIUS
    prefilter: bool = True
    workers: int = 1
    time_split: tuple[float, float] = (0.7, 0.15)  # --split-by time: train, val shares of each sequence

    def __post_init__(self) -> None:
        fmt = self.fmt
        train_share, val_share = (float(x) for x in self.time_split)
        if not (0.0 < train_share and 0.0 <= val_share and train_share + val_share < 1.0):
            raise GripInputError("time_split", f"need train > 0, val >= 0 and train + val < 1 (the rest is "
                                 f"test), got {self.time_split}")  # fmt: skip
        if fmt not in datasets.FORMATS:
            raise GripInputError(
                "format", f"unknown format {fmt!r}; choose one of {', '.join(datasets.FORMATS)}"
            )
        if self.frames_per_fragment < 1:
            raise GripInputError("frames_per_fragment", f"must be >= 1, got {self.frames_per_fragment}")
        stride = self.frames_per_fragment if self.image_stride is None else int(self.image_stride)
        if stride < 1 or self.image_offset < 0:
            raise GripInputError(
                "image_stride",
                f"need image_stride >= 1 and image_offset >= 0, got {stride}, {self.image_offset}",
            )
        thr = DEFAULT_MIN_OVERLAP[fmt] if self.min_overlap is None else float(self.min_overlap)
        if not 0.0 <= thr <= 1.0:
            raise GripInputError("min_overlap", f"must lie in [0, 1], got {thr}")
        if self.max_points is not None and self.max_points < 1:
            raise GripInputError("max_points", f"must be >= 1, got {self.max_points}")
        if self.fragment_frame not in FRAGMENT_FRAMES:
            raise GripInputError(
                "fragment_frame", f"must be one of {FRAGMENT_FRAMES}, got {self.fragment_frame!r}"
            )
        object.__setattr__(self, "image_stride", stride)  # frozen: resolve in place once
        object.__setattr__(self, "min_overlap", thr)

    def summary(self) -> dict[str, Any]:
        """The ``settings`` entry of summary.json."""
        return {
            "frames_per_fragment": self.frames_per_fragment,
            "image_stride": self.image_stride,
            "image_offset": self.image_offset,
            "min_overlap": self.min_overlap,
            "voxel": self.voxel,
            "max_points": self.max_points,
            "seed": self.seed,
            "fragment_frame": self.fragment_frame,
            "max_depth": self.max_depth,
            "overlap_radius": self.overlap_radius,
            "split_by": self.split_by,
            "prefilter": self.prefilter,
            **({"time_split": list(self.time_split)} if self.split_by == "time" else {}),
        }


def _clear_output(bench: Path, overwrite: bool) -> None:
    """Refuse (or, with ``overwrite``, remove) a benchmark already in ``bench``."""
    if not ((bench / "metadata").exists() or (bench / "summary.json").exists()):
        return
    if not overwrite:
        raise GripInputError(
            str(bench),
            "already holds a benchmark (metadata/ or summary.json); pass --overwrite to rebuild it",
        )
    for sub in ("fragments", "images", "metadata"):
        if (bench / sub).is_dir():
            shutil.rmtree(bench / sub)
    (bench / "summary.json").unlink(missing_ok=True)


@dataclass(frozen=True, eq=False)
class _Group:
    """The sequences of one scene in one split: its images pair with its fragments."""

    scene: datasets.Scene
    split: str
    sequences: list[datasets.RGBDSequence]


def _fragment_starts(seq: datasets.RGBDSequence, frames_per_fragment: int) -> range:
    return range(0, len(seq) - frames_per_fragment + 1, frames_per_fragment)


def _group_sequences(
    scenes: Sequence[datasets.Scene], assignment: dict[tuple[str, str], str], frames_per_fragment: int
) -> tuple[list[_Group], int, list[str]]:
    """The work list: (scene, split) groups in scene then split order, the number of fragments they will
    give, and a note naming the sequences too short for one fragment (if any)."""
    groups: list[_Group] = []
    for sc in scenes:
        for split in SPLITS:
            seqs = [s for s in sc.sequences if assignment.get((sc.name, s.name)) == split]
            if seqs:
                groups.append(_Group(sc, split, seqs))
    n_fragments = sum(len(_fragment_starts(s, frames_per_fragment)) for g in groups for s in g.sequences)
    short = [
        f"{g.scene.name}/{s.name} ({len(s)} frames)"
        for g in groups
        for s in g.sequences
        if len(s) < frames_per_fragment
    ]
    notes = []
    if short:
        notes.append(
            f"sequences shorter than {frames_per_fragment} frames give no fragment: {', '.join(short)}"
        )
    return groups, n_fragments, notes


def _sample_images(group: _Group, settings: PrepareSettings) -> list[_Image]:
    """Every ``image_stride``-th frame of the group's sequences from ``image_offset``, with the (sub-sampled
    when prefiltering) back-projection of its depth."""
    images: list[_Image] = []
    for seq in group.sequences:
        for ref in seq.frames[settings.image_offset :: settings.image_stride]:
            depth = _image_depth(ref)
            pts = fusion.strided_backprojection(depth, ref.K, PREFILTER_STRIDE if settings.prefilter else 1)
            images.append(_Image(ref, pts, geometry.invert_pose(ref.T_world_from_camera)))
    return images


@dataclass(frozen=True, eq=False)
class _Fragment:
    """A fused fragment as stored in BENCH: its points in the storage frame and where they lie."""

    key: str  # scene/sequence/start
    sequence: str
    frames: list[datasets.FrameRef]
    points: np.ndarray  # (N,3) float32, storage frame
    T_world_from_cloud: np.ndarray  # (4,4) storage frame -> the sequence's world frame
    rel: Path  # fragments/<scene>/<sequence>_<start>.npy
    tree: cKDTree


def _build_fragment(
    scene: str, seq: datasets.RGBDSequence, start: int, settings: PrepareSettings, bench: Path
) -> _Fragment | None:
    """Fuse ``frames_per_fragment`` frames of ``seq`` from ``start``, draw the ``max_points`` subset, move the
    points into the storage frame and write the .npy; None when no frame has valid depth."""
    frames = seq.frames[start : start + settings.frames_per_fragment]
    pts, T_world_from_frag = fusion.fuse_frames(frames, settings.voxel)
    key = f"{scene}/{seq.name}/{start}"
    if len(pts) == 0:
        return None
    rng = _fragment_rng(settings.seed, key)  # the subset first, then the storage offset
    if settings.max_points is not None and len(pts) > settings.max_points:
        pts = pts[np.sort(rng.choice(len(pts), size=settings.max_points, replace=False))]
    T_store_from_frag = storage_from_fragment(T_world_from_frag, settings.fragment_frame, rng)
    pts = geometry.transform_points(T_store_from_frag, pts).astype(np.float32)
    T_world_from_store = T_world_from_frag @ geometry.invert_pose(T_store_from_frag)
    rel = Path("fragments") / _safe(scene) / f"{_safe(seq.name)}_{start:06d}.npy"
    (bench / rel).parent.mkdir(parents=True, exist_ok=True)
    np.save(bench / rel, np.ascontiguousarray(pts, dtype=np.float32), allow_pickle=False)
    return _Fragment(key, seq.name, frames, pts, T_world_from_store, rel, cKDTree(pts.astype(np.float64)))


def _pair_record(
    scene: str, img: _Image, frag: _Fragment, settings: PrepareSettings, bench: Path
) -> dict[str, Any] | None:
    """The metadata row of (image, fragment), or None when their overlap is below ``min_overlap`` (or 0).
    A kept pair's image is copied into BENCH (once)."""
    T_cam_from_frag = img.T_camera_from_world @ frag.T_world_from_cloud
    T_frag_from_cam = geometry.invert_pose(T_cam_from_frag)
    thr, radius, workers = settings.min_overlap, settings.overlap_radius, settings.workers
    if settings.prefilter:
        est = fusion.overlap_from_points(img.coarse_pts, frag.tree, T_frag_from_cam, radius, workers)
        if est < thr - PREFILTER_MARGIN:
            return None
        depth = _image_depth(img.ref)
        full = fusion.strided_backprojection(depth, img.ref.K, 1)
    else:
        depth = None
        full = img.coarse_pts
    ov = fusion.overlap_from_points(full, frag.tree, T_frag_from_cam, radius, workers)
    if ov < thr or ov == 0.0:
        return None
    _copy_image(img, bench)
    if depth is None:
        depth = _image_depth(img.ref)
    err, _, _ = fusion.projection_depth_error(frag.points, T_cam_from_frag, img.ref.K, depth)
    return {
        "scene": scene,
        "sequence": img.ref.sequence,
        "image": img.color_rel,
        "depth": img.depth_rel,
        "depth_scale": 1000.0,
        "cloud": frag.rel.as_posix(),
        "K": np.asarray(img.ref.K, dtype=np.float64).tolist(),
        "T_camera_from_cloud": T_cam_from_frag.tolist(),
        "overlap": round(ov, 6),
        "image_frame": img.ref.name,
        "cloud_sequence": frag.sequence,
        "cloud_frames": [frag.frames[0].name, frag.frames[-1].name],
        "cloud_points": int(len(frag.points)),
        "depth_error": round(err, 5) if math.isfinite(err) else None,
    }


@dataclass
class _Tally:
    """What the pairing loop collects, per split."""

    notes: list[str]
    pairs: dict[str, list[dict[str, Any]]] = field(default_factory=lambda: {s: [] for s in SPLITS})
    fragments: dict[str, int] = field(default_factory=lambda: {s: 0 for s in SPLITS})
    identity_hits: dict[str, int] = field(default_factory=lambda: {s: 0 for s in SPLITS})
    images: dict[str, set[str]] = field(default_factory=lambda: {s: set() for s in SPLITS})
    candidates: int = 0


def _pair_group(group: _Group, settings: PrepareSettings, bench: Path, tally: _Tally, bar: Any) -> None:
    """Every fragment of the group against every sampled image of the group."""
    scene, split = group.scene.name, group.split
    images = _sample_images(group, settings)
    for seq in group.sequences:
        for start in _fragment_starts(seq, settings.frames_per_fragment):
            frag = _build_fragment(scene, seq, start, settings, bench)
            if frag is None:
                tally.notes.append(f"fragment {scene}/{seq.name}/{start} has no valid depth: skipped")
                bar.update(1)
                continue
            tally.fragments[split] += 1
            for img in images:
                tally.candidates += 1
                row = _pair_record(scene, img, frag, settings, bench)
                if row is None:
                    continue
                tally.images[split].add(img.color_rel)
                tally.pairs[split].append(row)
                tally.identity_hits[split] += identity_registered(
                    frag.points, np.asarray(row["T_camera_from_cloud"])
                )
            bar.update(1)


def _write_metadata(bench: Path, pairs: dict[str, list[dict[str, Any]]]) -> dict[str, list[dict[str, Any]]]:
    """BENCH/metadata/<split>.jsonl, rows sorted by (scene, sequence, image, cloud); returns those rows."""
    out = {}
    for split in SPLITS:
        rows = sorted(pairs[split], key=lambda r: (r["scene"], r["sequence"], r["image"], r["cloud"]))
        with open(bench / "metadata" / f"{split}.jsonl", "w") as fh:
            for r in rows:
                fh.write(json.dumps(r) + "\n")
        out[split] = rows
    return out


def _build_summary(
    settings: PrepareSettings,
    root: str | Path,
    assignment: dict[tuple[str, str], str],
    rows: dict[str, list[dict[str, Any]]],
    tally: _Tally,
    seconds: float,
) -> dict[str, Any]:
    """summary.json: settings, notes, per-split counts, depth error, the identity pose's RR, histogram."""
    summary: dict[str, Any] = {
        "format": settings.fmt,
        "root": str(Path(root).resolve()),
        "settings": settings.summary(),
        "notes": tally.notes,
        "splits": {},
        "overlap_histogram": {"edges": list(HIST_EDGES)},
        "candidates": tally.candidates,
        "seconds": round(seconds, 2),
    }
    for split in SPLITS:
        split_rows = rows[split]
        per_scene: dict[str, int] = {}
        for r in split_rows:
            per_scene[r["scene"]] = per_scene.get(r["scene"], 0) + 1
        seqs = sorted(f"{a}/{b}" for (a, b), s in assignment.items() if s == split)
        errs = [r["depth_error"] for r in split_rows if r["depth_error"] is not None]
        hits = tally.identity_hits[split]
        summary["splits"][split] = {
            "pairs": len(split_rows),
            "scenes": per_scene,
            "fragments": tally.fragments[split],
            "images": len(tally.images[split]),
            "sequences": seqs,
            "depth_error_median": float(np.median(errs)) if errs else None,
            "identity_rr": round(100.0 * hits / len(split_rows), 2) if split_rows else None,
        }
        summary["overlap_histogram"][split] = _histogram([r["overlap"] for r in split_rows])
    return summary


def prepare_benchmark(
    fmt: str,
    root: str | Path,
    out: str | Path,
    *,
    overwrite: bool = False,
    progress: bool = True,
    **options: Any,
) -> dict[str, Any]:
    """Build the benchmark under ``out`` (see the module docstring); returns the summary (= summary.json).
    ``options``: the :class:`PrepareSettings` fields (frames_per_fragment, image_stride, min_overlap, ...).

    The steps: validate the settings; clear ``out``; open the dataset and :func:`assign_splits`;
    ``_group_sequences``; per group, ``_build_fragment`` and ``_pair_record`` against the sampled
    images; ``_write_metadata``; ``_build_summary`` -> summary.json."""
    t_start = time.perf_counter()
    try:
        settings = PrepareSettings(fmt, **options)
    except TypeError as exc:  # an unknown keyword
        raise GripInputError("prepare_benchmark", str(exc)) from None
    bench = Path(out)
    _clear_output(bench, overwrite)

    scenes = datasets.open_dataset(fmt, root, K=settings.K, max_depth=settings.max_depth)
    if settings.split_by == "time":
        scenes = [split_in_time(sc, settings.time_split) for sc in scenes]
    assignment, notes = assign_splits(
        scenes, fmt, settings.split_by, scene_lists=settings.scene_lists, all_split=settings.all_split,
        val=settings.val,
    )  # fmt: skip
    for sc in scenes:
        notes.extend(f"scene {sc.name}: {n}" for n in sc.notes)
    if not assignment:
        raise GripInputError(str(root), "no sequence was assigned to any split")
    groups, n_fragments, short_notes = _group_sequences(scenes, assignment, settings.frames_per_fragment)
    tally = _Tally(notes + short_notes)

    from tqdm import tqdm

    (bench / "metadata").mkdir(parents=True, exist_ok=True)
    with tqdm(total=n_fragments, desc="fragments", unit="frag", disable=not progress, file=sys.stderr) as bar:
        for group in groups:
            _pair_group(group, settings, bench, tally, bar)

    rows = _write_metadata(bench, tally.pairs)
    summary = _build_summary(settings, root, assignment, rows, tally, time.perf_counter() - t_start)
    (bench / "summary.json").write_text(json.dumps(summary, indent=2) + "\n")
    return summary


# ----------------------------------------------------------------------------- printing
def format_summary(summary: dict[str, Any], width: int = 40) -> str:
    """Pairs per split and scene and an overlap histogram drawn with text bars."""
    lines = [
        f"benchmark from {summary['root']} ({summary['format']}), {summary['candidates']} candidate pairs "
        f"checked in {summary['seconds']:.1f} s"
    ]
    lines += [f"  note: {n}" for n in summary.get("notes", [])]
    lines.append(
        f"{'split':<6} {'scene':<28} {'pairs':>6} {'images':>7} {'fragments':>10} {'depth err':>10} "
        f"{'RR(I) %':>8}"
    )
    for split in SPLITS:
        s = summary["splits"][split]
        err = "-" if s.get("depth_error_median") is None else f"{100 * s['depth_error_median']:.2f} cm"
        rr_i = "-" if s.get("identity_rr") is None else f"{s['identity_rr']:.1f}"
        lines.append(
            f"{split:<6} {'(all)':<28} {s['pairs']:>6d} {s['images']:>7d} {s['fragments']:>10d} {err:>10} "
            f"{rr_i:>8}"
        )
        for scene, n in s["scenes"].items():
            lines.append(f"{'':<6} {scene[:28]:<28} {n:>6d}")
    edges = summary["overlap_histogram"]["edges"]
    total = np.sum([summary["overlap_histogram"][s] for s in SPLITS], axis=0)
    thr = summary["settings"]["min_overlap"]
    first = max(0, int(math.floor(thr * 20 + 1e-9)) if total.sum() else 0)
    peak = max(1, int(total.max()) if total.size else 1)
    lines.append("overlap histogram (all splits):")
    for i in range(first, len(edges) - 1):
        bar = "#" * int(round(width * total[i] / peak))
        lines.append(f"  {edges[i]:.2f}-{edges[i + 1]:.2f} |{bar:<{width}} {int(total[i])}")
    return "\n".join(lines)


# ----------------------------------------------------------------------------- CLI
def _parse_K(text: str | None) -> np.ndarray | None:
    if text is None:
        return None
    try:
        vals = [float(x) for x in text.split(",")]
    except ValueError:
        raise GripInputError("--intrinsics", f"expected fx,fy,cx,cy numbers, got {text!r}") from None
    if len(vals) != 4:
        raise GripInputError("--intrinsics", f"expected 4 numbers fx,fy,cx,cy, got {len(vals)}")
    return geometry.intrinsics(*vals)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    p = parser
    p.add_argument("--format", required=True, choices=datasets.FORMATS, help="dataset layout of --root")
    p.add_argument(
        "--root", required=True, type=Path, help="dataset folder (or one scene / TUM sequence folder)"
    )
    p.add_argument("--out", required=True, type=Path, help="benchmark folder to write")
    p.add_argument(
        "--frames-per-fragment", type=int, default=25, help="consecutive frames fused per fragment"
    )
    p.add_argument(
        "--image-stride",
        type=int,
        default=None,
        help="sample one image every N frames (default: --frames-per-fragment)",
    )
    p.add_argument("--image-offset", type=int, default=0, help="index of the first sampled image frame")
    p.add_argument(
        "--min-overlap",
        type=float,
        default=None,
        help="keep pairs with overlap >= this (default 0.5; 0.3 for rgbdv2)",
    )
    p.add_argument(
        "--split-by",
        choices=("auto", "files", "scene", "all", "time"),
        default="auto",
        help="files: TrainSplit/TestSplit.txt; scene: scene lists; all: everything into --all-split; "
        "time: each sequence cut in time order by --time-split",
    )
    p.add_argument(
        "--train-scenes", default=None, help="scene names or number ranges, e.g. '1-8' (split by scene)"
    )
    p.add_argument("--val-scenes", default=None, help="e.g. '9-10'")
    p.add_argument("--test-scenes", default=None, help="e.g. '11-14'")
    p.add_argument("--all-split", choices=SPLITS, default="test", help="split used by --split-by all")
    p.add_argument("--time-split", default="0.7,0.15", metavar="TRAIN,VAL",
                   help="--split-by time: the shares of each sequence's frames for train and val, in time "
                        "order; the rest is test (default 0.7,0.15)")  # fmt: skip
    p.add_argument(
        "--no-val", action="store_true", help="with split files: keep every train sequence in train"
    )
    p.add_argument("--voxel", type=float, default=fusion.DEFAULT_VOXEL, help="fusion voxel size in metres")
    p.add_argument(
        "--max-points", type=int, default=None, help="random subset of at most N points per fragment"
    )
    p.add_argument(
        "--seed", type=int, default=0, help="seed of the --max-points subsets and the frame offsets"
    )
    p.add_argument(
        "--fragment-frame",
        choices=FRAGMENT_FRAMES,
        default="world",
        help="frame the fragments are stored in: world = the sequence's world frame moved by a seeded random "
        "offset (no pair has T = identity); first-camera = the fragment's first camera (leaks the pose)",
    )
    p.add_argument("--intrinsics", default=None, help="fx,fy,cx,cy overriding the dataset's intrinsics")
    p.add_argument(
        "--max-depth", type=float, default=datasets.DEFAULT_MAX_DEPTH, help="depth beyond is invalid"
    )
    p.add_argument("--workers", type=int, default=-1, help="KD-tree query threads (-1: all cores)")
    p.add_argument("--overwrite", action="store_true", help="replace a benchmark already in --out")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")


def _parse_time_split(text: str) -> tuple[float, float]:
    try:
        train, val = (float(x) for x in text.split(","))
    except ValueError:
        raise GripInputError("--time-split", f"expected TRAIN,VAL shares, e.g. 0.7,0.15, got {text!r}") from None
    return train, val


def run(args: argparse.Namespace) -> int:
    summary = prepare_benchmark(
        args.format,
        args.root,
        args.out,
        frames_per_fragment=args.frames_per_fragment,
        image_stride=args.image_stride,
        image_offset=args.image_offset,
        min_overlap=args.min_overlap,
        split_by=args.split_by,
        scene_lists={"train": args.train_scenes, "val": args.val_scenes, "test": args.test_scenes},
        all_split=args.all_split,
        val=not args.no_val,
        time_split=_parse_time_split(args.time_split),
        voxel=args.voxel,
        max_points=args.max_points,
        seed=args.seed,
        fragment_frame=args.fragment_frame,
        K=_parse_K(args.intrinsics),
        max_depth=args.max_depth,
        workers=args.workers,
        overwrite=args.overwrite,
        progress=not args.no_progress,
    )
    print(format_summary(summary))
    print(f"wrote {args.out / 'metadata'}/{{train,val,test}}.jsonl and {args.out / 'summary.json'}")
    return 0
