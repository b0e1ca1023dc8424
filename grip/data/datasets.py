"""Readers for RGB-D sequence datasets: 7-Scenes (and its 3DMatch / SUN3D variant), TUM RGB-D,
RGB-D Scenes V2.

Every reader returns a list of :class:`Scene`; a scene holds :class:`RGBDSequence` objects whose frames are
:class:`FrameRef` records (paths, intrinsics and the camera-to-world pose, all cheap). Images are read only
when a frame is loaded (``sequence[i]`` or ``ref.load()`` -> :class:`Frame`), so opening a dataset never reads
its images. Poses are read and validated when the dataset is opened, so a bad pose file fails early.

Conventions (DESIGN §3): colour (H,W,3) uint8 RGB; depth (H,W) float32 metres with 0 = invalid (raw 0, 65535
and anything beyond ``max_depth`` = 6 m by default); ``K`` 3x3 float64; ``T_world_from_camera`` 4x4 float64
(dataset poses are camera-to-world). All problems raise :class:`grip.errors.GripInputError` naming the file.

Layouts:

- 7-Scenes: ``<root>/<scene>/seq-XX/frame-XXXXXX.{color.png|color.jpg, depth.png, pose.txt}``; optional
  ``camera-intrinsics.txt`` (3DMatch / SUN3D variant) in the sequence, scene or root folder, else
  :data:`grip.geometry.K_7SCENES`; ``TrainSplit.txt`` / ``TestSplit.txt`` in the scene folder with lines
  ``sequenceN`` -> ``seq-0N``. ``root`` may also be one scene folder (it then holds the ``seq-XX`` folders).
- TUM RGB-D: ``<sequence>/{rgb.txt, depth.txt, groundtruth.txt}`` (``#`` starts a comment line),
  ``groundtruth.txt`` rows ``timestamp tx ty tz qx qy qz qw`` (camera-to-world), depth factor 5000, every
  rgb frame associated with the nearest depth and ground-truth timestamps within 20 ms (frames without both
  are dropped); intrinsics of fr1 / fr2 / fr3 from the folder name (``freiburgN`` or ``frN``) unless given.
  ``root`` is one sequence folder or a folder of sequence folders; each sequence is its own scene.
- RGB-D Scenes V2 (implemented from the dataset's documentation, tested on a fixture built from it, not on
  the real download): ``<root>/imgs/scene_XX/NNNNN-color.png``, ``NNNNN-depth.png`` (16-bit mm) and
  ``<root>/pc/XX.pose`` with one line per frame ``a b c d x y z``: the rotation as a quaternion (a, b, c, d)
  with ``a`` the real part, then the translation; camera-to-world. K = :data:`grip.geometry.K_RGBDV2`.
"""

from __future__ import annotations

import re
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from grip import geometry, io
from grip.errors import GripInputError

DEFAULT_MAX_DEPTH = 6.0
FORMATS = ("7scenes", "tum", "rgbdv2")

# TUM RGB-D factory calibration of the three Freiburg sensors (fx, fy, cx, cy); distortion is ignored.
TUM_INTRINSICS: dict[str, tuple[float, float, float, float]] = {
    "fr1": (517.3, 516.5, 318.6, 255.3),
    "fr2": (520.9, 521.0, 325.1, 249.7),
    "fr3": (535.4, 539.2, 320.1, 247.6),
}
TUM_DEPTH_SCALE = 5000.0
TUM_MAX_DT = 0.02


# ----------------------------------------------------------------------------- records
@dataclass(frozen=True, eq=False)
class Frame:
    """One loaded RGB-D frame. ``index``: position in its sequence; ``name``: the dataset's frame name."""

    color: np.ndarray  # (H,W,3) uint8 RGB
    depth: np.ndarray  # (H,W) float32 metres, 0 = invalid
    K: np.ndarray  # (3,3) float64
    T_world_from_camera: np.ndarray  # (4,4) float64
    name: str
    index: int
    scene: str
    sequence: str
    color_path: Path
    depth_path: Path


@dataclass(frozen=True, eq=False)
class FrameRef:
    """A frame that has not been read yet: paths, intrinsics, pose and how to decode its depth."""

    scene: str
    sequence: str
    index: int
    name: str
    color_path: Path
    depth_path: Path
    K: np.ndarray  # (3,3)
    T_world_from_camera: np.ndarray  # (4,4)
    depth_scale: float = 1000.0
    max_depth: float | None = DEFAULT_MAX_DEPTH
    timestamp: float | None = None

    def read_depth(self) -> np.ndarray:
        """(H,W) float32 metres, invalid = 0."""
        return io.read_depth(self.depth_path, scale=self.depth_scale, max_depth=self.max_depth)

    def read_color(self) -> np.ndarray:
        """(H,W,3) uint8 RGB."""
        return io.read_image(self.color_path)

    def load(self) -> Frame:
        color = self.read_color()
        depth = self.read_depth()
        if color.shape[:2] != depth.shape:
            raise GripInputError(
                str(self.depth_path),
                f"depth is {depth.shape[1]}x{depth.shape[0]} but the colour "
                f"image {self.color_path.name} is {color.shape[1]}x{color.shape[0]}",
                field="shape",
            )
        return Frame(
            color=color,
            depth=depth,
            K=self.K,
            T_world_from_camera=self.T_world_from_camera,
            name=self.name,
            index=self.index,
            scene=self.scene,
            sequence=self.sequence,
            color_path=self.color_path,
            depth_path=self.depth_path,
        )


@dataclass(frozen=True, eq=False)
class RGBDSequence:
    """An ordered run of frames. Indexing / iterating loads images lazily, one frame at a time."""

    scene: str
    name: str
    path: Path
    frames: tuple[FrameRef, ...]
    dropped: int = 0  # frames skipped while reading (TUM: no depth / ground truth within the time window)

    def __len__(self) -> int:
        return len(self.frames)

    def __getitem__(self, i: int) -> Frame:
        return self.frames[i].load()

    def __iter__(self) -> Iterator[Frame]:
        for ref in self.frames:
            yield ref.load()


@dataclass(frozen=True, eq=False)
class Scene:
    """A scene: its sequences and, for 7-Scenes, the official split (sequence folder names) when present."""

    name: str
    path: Path
    sequences: tuple[RGBDSequence, ...]
    train_sequences: tuple[str, ...] | None = None
    test_sequences: tuple[str, ...] | None = None
    notes: tuple[str, ...] = field(default_factory=tuple)

    def sequence(self, name: str) -> RGBDSequence:
        for seq in self.sequences:
            if seq.name == name:
                return seq
        raise KeyError(name)


# ----------------------------------------------------------------------------- shared helpers
def _check_root(root: Path) -> Path:
    root = Path(root)
    if not root.is_dir():
        raise GripInputError(str(root), "dataset root is not a directory", code="not_found")
    return root


def _read_K_file(path: Path) -> np.ndarray:
    return geometry.validate_intrinsics(io.read_matrix(path, (3, 3), "camera intrinsics"), source=str(path))


def _number(text: str) -> int:
    m = re.search(r"(\d+)$", text)
    return int(m.group(1)) if m else -1


def parse_split_file(path: Path) -> tuple[str, ...]:
    """``TrainSplit.txt`` / ``TestSplit.txt``: lines ``sequenceN`` -> folder names ``seq-0N`` (file order)."""
    try:
        text = path.read_text()
    except OSError as exc:
        raise GripInputError(
            str(path), f"cannot read split file: {exc.strerror or exc}", code="not_found"
        ) from None
    out: list[str] = []
    for lineno, line in enumerate(text.splitlines(), 1):
        s = line.strip()
        if not s or s.startswith("#"):
            continue
        m = re.fullmatch(r"sequence\s*0*(\d+)", s, flags=re.IGNORECASE)
        if m is None:
            raise GripInputError(str(path), f"line {lineno}: expected 'sequenceN', got {s!r}", field="values")
        name = f"seq-{int(m.group(1)):02d}"
        if name not in out:
            out.append(name)
    return tuple(out)


# ----------------------------------------------------------------------------- 7-Scenes
_FRAME_RE = re.compile(r"frame-(\d+)\.depth\.png$")


def _is_7scenes_scene(path: Path) -> bool:
    return any(p.is_dir() and re.fullmatch(r"seq-\d+", p.name) for p in path.iterdir())


def _read_7scenes_sequence(scene: str, seq_dir: Path, K: np.ndarray, max_depth: float | None) -> RGBDSequence:
    found = []
    for p in seq_dir.iterdir():
        m = _FRAME_RE.match(p.name)
        if m:
            found.append((int(m.group(1)), m.group(1)))
    found.sort()
    refs = []
    for index, (_, num) in enumerate(found):
        stem = f"frame-{num}"
        color = seq_dir / f"{stem}.color.png"
        if not color.is_file():
            jpg = seq_dir / f"{stem}.color.jpg"
            if not jpg.is_file():
                raise GripInputError(
                    str(color),
                    "colour image missing (looked for .color.png and .color.jpg)",
                    code="not_found",
                )
            color = jpg
        pose_path = seq_dir / f"{stem}.pose.txt"
        T = geometry.validate_pose(io.read_matrix(pose_path, (4, 4), "pose"), source=str(pose_path))
        refs.append(
            FrameRef(
                scene=scene,
                sequence=seq_dir.name,
                index=index,
                name=stem,
                color_path=color,
                depth_path=seq_dir / f"{stem}.depth.png",
                K=K,
                T_world_from_camera=T,
                depth_scale=1000.0,
                max_depth=max_depth,
            )
        )
    return RGBDSequence(scene=scene, name=seq_dir.name, path=seq_dir, frames=tuple(refs))


def read_7scenes(
    root: str | Path, *, K: np.ndarray | None = None, max_depth: float | None = DEFAULT_MAX_DEPTH
) -> list[Scene]:
    """Open a 7-Scenes-layout dataset (or one scene folder). ``K`` overrides every intrinsics file."""
    root = _check_root(Path(root))
    scene_dirs = (
        [root]
        if _is_7scenes_scene(root)
        else sorted(p for p in root.iterdir() if p.is_dir() and _is_7scenes_scene(p))
    )
    if not scene_dirs:
        raise GripInputError(
            str(root),
            "no 7-Scenes scene found (expected <scene>/seq-XX/frame-XXXXXX.depth.png)",
            code="not_found",
        )
    K_given = None if K is None else geometry.validate_intrinsics(K, "K")
    scenes = []
    for scene_dir in scene_dirs:
        name = scene_dir.name
        seq_dirs = sorted(
            (p for p in scene_dir.iterdir() if p.is_dir() and re.fullmatch(r"seq-\d+", p.name)),
            key=lambda p: _number(p.name),
        )
        seqs = []
        for seq_dir in seq_dirs:
            K_seq = K_given
            if K_seq is None:
                for cand in (seq_dir, scene_dir, root):
                    if (cand / "camera-intrinsics.txt").is_file():
                        K_seq = _read_K_file(cand / "camera-intrinsics.txt")
                        break
            if K_seq is None:
                K_seq = geometry.K_7SCENES.copy()
            seq = _read_7scenes_sequence(name, seq_dir, K_seq, max_depth)
            if len(seq):
                seqs.append(seq)
        if not seqs:
            raise GripInputError(
                str(scene_dir),
                "scene has no frames (expected seq-XX/frame-XXXXXX.depth.png)",
                code="not_found",
            )
        names = {s.name for s in seqs}
        splits: dict[str, tuple[str, ...] | None] = {}
        for key, fname in (("train", "TrainSplit.txt"), ("test", "TestSplit.txt")):
            path = scene_dir / fname
            if path.is_file():
                listed = parse_split_file(path)
                missing = [s for s in listed if s not in names]
                if missing:
                    raise GripInputError(
                        str(path), f"lists {missing} but the scene has only {sorted(names)}", field="values"
                    )
                splits[key] = listed
            else:
                splits[key] = None
        scenes.append(
            Scene(
                name=name,
                path=scene_dir,
                sequences=tuple(seqs),
                train_sequences=splits["train"],
                test_sequences=splits["test"],
            )
        )
    return scenes


# ----------------------------------------------------------------------------- TUM RGB-D
def tum_intrinsics_from_name(name: str) -> np.ndarray | None:
    """K of the Freiburg sensor named in a folder name (``freiburg3`` / ``fr3``), or None."""
    m = re.search(r"(?:freiburg|fr)[_-]?([123])(?!\d)", name.lower())
    if m is None:
        return None
    return geometry.intrinsics(*TUM_INTRINSICS[f"fr{m.group(1)}"])


def _read_tum_list(path: Path, ncols: int) -> tuple[np.ndarray, list[list[str]]]:
    """Rows of a TUM text file without comments -> timestamps (N,) and the remaining tokens per row."""
    try:
        text = path.read_text()
    except OSError as exc:
        raise GripInputError(str(path), f"cannot read: {exc.strerror or exc}", code="not_found") from None
    stamps: list[float] = []
    rows: list[list[str]] = []
    for lineno, line in enumerate(text.splitlines(), 1):
        s = line.strip()
        if not s or s.startswith("#"):
            continue
        tok = s.split()
        if len(tok) < ncols:
            raise GripInputError(
                str(path), f"line {lineno}: expected {ncols} columns, got {len(tok)}", field="values"
            )
        try:
            stamps.append(float(tok[0]))
        except ValueError:
            raise GripInputError(
                str(path), f"line {lineno}: bad timestamp {tok[0]!r}", field="values"
            ) from None
        rows.append(tok[1:])
    return np.asarray(stamps, dtype=np.float64), rows


def associate_timestamps(query: np.ndarray, ref: np.ndarray, max_dt: float) -> np.ndarray:
    """Index of the nearest ``ref`` timestamp for each ``query`` timestamp (N,); -1 where none is within
    ``max_dt``.

    ``ref`` need not be sorted; ties go to the earlier timestamp.
    """
    query = np.asarray(query, dtype=np.float64)
    ref = np.asarray(ref, dtype=np.float64)
    out = np.full(len(query), -1, dtype=np.int64)
    if len(ref) == 0 or len(query) == 0:
        return out
    order = np.argsort(ref, kind="stable")
    srt = ref[order]
    pos = np.searchsorted(srt, query)
    lo = np.clip(pos - 1, 0, len(srt) - 1)
    hi = np.clip(pos, 0, len(srt) - 1)
    d_lo = np.abs(query - srt[lo])
    d_hi = np.abs(srt[hi] - query)
    best = np.where(d_hi < d_lo, hi, lo)
    dist = np.minimum(d_lo, d_hi)
    ok = dist <= max_dt + 1e-9
    out[ok] = order[best[ok]]
    return out


def _read_tum_sequence(seq_dir: Path, K: np.ndarray | None, max_depth: float | None, max_dt: float) -> Scene:
    name = seq_dir.name
    if K is None:
        K = tum_intrinsics_from_name(name)
        if K is None:
            raise GripInputError(
                str(seq_dir),
                "cannot tell the TUM sensor (fr1/fr2/fr3) from the folder name; "
                "pass the intrinsics explicitly",
                field="intrinsics",
            )
    rgb_t, rgb_rows = _read_tum_list(seq_dir / "rgb.txt", 2)
    dep_t, dep_rows = _read_tum_list(seq_dir / "depth.txt", 2)
    gt_path = seq_dir / "groundtruth.txt"
    gt_t, gt_rows = _read_tum_list(gt_path, 8)
    try:
        gt = np.array([r[:7] for r in gt_rows], dtype=np.float64).reshape(-1, 7)
    except ValueError:
        raise GripInputError(
            str(gt_path), "ground-truth rows must be 'timestamp tx ty tz qx qy qz qw' numbers", field="values"
        ) from None
    if not np.all(np.isfinite(gt)):
        raise GripInputError(str(gt_path), "ground truth contains NaN or inf", field="values")
    i_dep = associate_timestamps(rgb_t, dep_t, max_dt)
    i_gt = associate_timestamps(rgb_t, gt_t, max_dt)
    order = np.argsort(rgb_t, kind="stable")
    refs = []
    dropped = 0
    for j in order:
        if i_dep[j] < 0 or i_gt[j] < 0:
            dropped += 1
            continue
        row = gt[i_gt[j]]
        q_wxyz = np.array([row[6], row[3], row[4], row[5]])
        if abs(np.linalg.norm(q_wxyz) - 1.0) > 1e-2:
            raise GripInputError(
                str(gt_path),
                f"quaternion at t={gt_t[i_gt[j]]:.6f} is not unit length (norm {np.linalg.norm(q_wxyz):.4f})",
                field="values",
            )
        T = geometry.make_pose(geometry.quaternion_to_matrix(q_wxyz), row[:3])
        color = seq_dir / rgb_rows[j][0]
        depth = seq_dir / dep_rows[i_dep[j]][0]
        for p in (color, depth):
            if not p.is_file():
                raise GripInputError(
                    str(p), "file listed in rgb.txt / depth.txt does not exist", code="not_found"
                )
        stamp_text = Path(rgb_rows[j][0]).stem
        refs.append(
            FrameRef(
                scene=name,
                sequence=name,
                index=len(refs),
                name=stamp_text,
                color_path=color,
                depth_path=depth,
                K=K,
                T_world_from_camera=T,
                depth_scale=TUM_DEPTH_SCALE,
                max_depth=max_depth,
                timestamp=float(rgb_t[j]),
            )
        )
    if not refs:
        raise GripInputError(
            str(seq_dir),
            f"no rgb frame has depth and ground truth within {max_dt * 1000:.0f} ms",
            code="not_found",
        )
    seq = RGBDSequence(scene=name, name=name, path=seq_dir, frames=tuple(refs), dropped=dropped)
    notes = (
        (f"{dropped} rgb frames without depth/ground truth within {max_dt * 1000:.0f} ms dropped",)
        if dropped
        else ()
    )
    return Scene(name=name, path=seq_dir, sequences=(seq,), notes=notes)


def read_tum(
    root: str | Path,
    *,
    K: np.ndarray | None = None,
    max_depth: float | None = DEFAULT_MAX_DEPTH,
    max_dt: float = TUM_MAX_DT,
) -> list[Scene]:
    """Open a TUM RGB-D sequence folder (or a folder of them). ``K`` overrides the per-sensor defaults."""
    root = _check_root(Path(root))
    K = None if K is None else geometry.validate_intrinsics(K, "K")
    if (root / "rgb.txt").is_file():
        dirs = [root]
    else:
        dirs = sorted(p for p in root.iterdir() if p.is_dir() and (p / "rgb.txt").is_file())
    if not dirs:
        raise GripInputError(
            str(root),
            "no TUM sequence found (expected rgb.txt, depth.txt, groundtruth.txt)",
            code="not_found",
        )
    return [_read_tum_sequence(d, K, max_depth, max_dt) for d in dirs]


# ----------------------------------------------------------------------------- RGB-D Scenes V2
_V2_FRAME_RE = re.compile(r"(\d+)-color\.png$")


def read_rgbdv2_poses(path: Path) -> np.ndarray:
    """``pc/XX.pose`` -> (N,4,4) camera-to-world poses; lines ``a b c d x y z`` (quaternion a-real, t)."""
    try:
        text = path.read_text()
    except OSError as exc:
        raise GripInputError(
            str(path), f"cannot read pose file: {exc.strerror or exc}", code="not_found"
        ) from None
    poses = []
    for lineno, line in enumerate(text.splitlines(), 1):
        s = line.strip()
        if not s:
            continue
        try:
            vals = np.array(s.split(), dtype=np.float64)
        except ValueError:
            raise GripInputError(str(path), f"line {lineno}: non-numeric pose", field="values") from None
        if vals.size != 7 or not np.all(np.isfinite(vals)):
            raise GripInputError(
                str(path),
                f"line {lineno}: expected 7 finite numbers 'a b c d x y z', got {s!r}",
                field="values",
            )
        if abs(np.linalg.norm(vals[:4]) - 1.0) > 1e-2:
            raise GripInputError(str(path), f"line {lineno}: quaternion is not unit length", field="values")
        poses.append(geometry.make_pose(geometry.quaternion_to_matrix(vals[:4]), vals[4:]))
    return np.asarray(poses).reshape(-1, 4, 4)


def read_rgbdv2(
    root: str | Path, *, K: np.ndarray | None = None, max_depth: float | None = DEFAULT_MAX_DEPTH
) -> list[Scene]:
    """Open the RGB-D Scenes V2 layout (``imgs/scene_XX``, ``pc/XX.pose``); one sequence per scene.

    Implemented from the dataset's documentation and tested on a fixture built from it (see docs/data.md).
    """
    root = _check_root(Path(root))
    imgs = root / "imgs"
    if not imgs.is_dir():
        raise GripInputError(str(imgs), "RGB-D Scenes V2 root must contain imgs/ and pc/", code="not_found")
    K = geometry.K_RGBDV2.copy() if K is None else geometry.validate_intrinsics(K, "K")
    scene_dirs = sorted(
        (p for p in imgs.iterdir() if p.is_dir() and re.fullmatch(r"scene_\d+", p.name)),
        key=lambda p: _number(p.name),
    )
    if not scene_dirs:
        raise GripInputError(str(imgs), "no scene_XX folder found", code="not_found")
    scenes = []
    for scene_dir in scene_dirs:
        name = scene_dir.name
        num = name.split("_", 1)[1]
        pose_path = root / "pc" / f"{num}.pose"
        poses = read_rgbdv2_poses(pose_path)
        frames = sorted(
            (int(m.group(1)), m.group(1)) for p in scene_dir.iterdir() if (m := _V2_FRAME_RE.match(p.name))
        )
        refs = []
        for index, (n, text) in enumerate(frames):
            if n >= len(poses):
                raise GripInputError(
                    str(pose_path),
                    f"has {len(poses)} poses but frame {text} exists in {scene_dir}",
                    field="shape",
                )
            depth = scene_dir / f"{text}-depth.png"
            if not depth.is_file():
                raise GripInputError(str(depth), "depth image missing", code="not_found")
            refs.append(
                FrameRef(
                    scene=name,
                    sequence=name,
                    index=index,
                    name=text,
                    color_path=scene_dir / f"{text}-color.png",
                    depth_path=depth,
                    K=K,
                    T_world_from_camera=poses[n],
                    depth_scale=1000.0,
                    max_depth=max_depth,
                )
            )
        if not refs:
            raise GripInputError(str(scene_dir), "scene has no NNNNN-color.png frames", code="not_found")
        seq = RGBDSequence(scene=name, name=name, path=scene_dir, frames=tuple(refs))
        scenes.append(Scene(name=name, path=scene_dir, sequences=(seq,)))
    return scenes


# ----------------------------------------------------------------------------- dispatch
def open_dataset(
    fmt: str, root: str | Path, *, K: np.ndarray | None = None, max_depth: float | None = DEFAULT_MAX_DEPTH
) -> list[Scene]:
    """``fmt`` in {'7scenes', 'tum', 'rgbdv2'} -> the scenes under ``root``."""
    if fmt == "7scenes":
        return read_7scenes(root, K=K, max_depth=max_depth)
    if fmt == "tum":
        return read_tum(root, K=K, max_depth=max_depth)
    if fmt == "rgbdv2":
        return read_rgbdv2(root, K=K, max_depth=max_depth)
    raise GripInputError("format", f"unknown dataset format {fmt!r}; choose one of {', '.join(FORMATS)}")
