"""Write synthetic RGB-D sequences in the 7-Scenes layout (see docs/synth.md).

``DIR/<scene>/seq-XX/frame-XXXXXX.{color.png,depth.png,pose.txt}`` (colour RGB PNG, depth uint16 mm with
0 = invalid, pose = T_world_from_camera 4x4 text), ``DIR/<scene>/camera-intrinsics.txt`` (3x3 K),
``TrainSplit.txt`` / ``TestSplit.txt`` (lines ``sequenceN``) and ``scene.json``.

Everything is a pure function of (seed, scene index, sequence index, frame count, image size): scenes and
trajectories do not depend on how many scenes or sequences are generated, and trajectories do not depend on
the image size. Files are byte-identical for the same arguments.
"""

from __future__ import annotations

import json
import math
import os
from collections.abc import Iterable, Sequence
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np

from grip.data.synth import sensor
from grip.data.synth import textures as tx
from grip.data.synth.clutter import LEVELS
from grip.data.synth.render import Renderer, cast
from grip.data.synth.parts import Scene
from grip.data.synth.scene import make_scene
from grip.data.synth.trajectory import make_trajectory
from grip.errors import GripInputError
from grip import geometry
from grip.geometry import K_7SCENES, resize_intrinsics
from grip.io import write_depth, write_image

GENERATOR_VERSION = "1.1.0"  # 1.1.0: clutter levels (grip.data.synth.clutter); level 0 = the rooms of 1.0.0
DEFAULT_CLUTTER = 1
DEFAULT_SIZE = (640, 480)
CHECK_SIZE = (64, 48)  # low-resolution view check used while building trajectories


def camera_matrix(size: tuple[int, int] = DEFAULT_SIZE) -> np.ndarray:
    """K for an image of ``size`` = (W, H): the 7-Scenes K (fx = fy = 585, cx = 320, cy = 240 at 640x480)
    resized pixel-centre aligned (grip.geometry.resize_intrinsics)."""
    W, H = size
    return resize_intrinsics(K_7SCENES, (480, 640), (H, W))


def scene_name(index: int) -> str:
    return f"synth-{index:03d}"


def scene_role(index: int, test_every: int) -> str:
    """Role of scene ``index``: "test" for every ``test_every``-th scene (index + 1 divisible by it), else
    "train"; ``test_every`` <= 0 gives no test scenes."""
    return "test" if test_every > 0 and (index + 1) % test_every == 0 else "train"


def split_sequences(num_sequences: int, role: str) -> tuple[list[int], list[int]]:
    """(train, test) sequence numbers (1-based). Test scenes: all sequences in TestSplit. Training scenes:
    the last max(1, S // 3) sequences in TestSplit (none if S == 1), the others in TrainSplit."""
    seqs = list(range(1, num_sequences + 1))
    if role == "test":
        return [], seqs
    n_test = 0 if num_sequences < 2 else max(1, num_sequences // 3)
    return seqs[: num_sequences - n_test], seqs[num_sequences - n_test :]


def _seed_of(*keys: int) -> np.random.SeedSequence:
    return np.random.SeedSequence([int(k) for k in keys])


def build_scene(
    seed: int, index: int, test_every: int = 5, clutter: int = DEFAULT_CLUTTER, extra_textures: int = 0
) -> Scene:
    role = scene_role(index, test_every)
    scene_seed = int(_seed_of(seed, index).generate_state(1)[0])
    return make_scene(scene_seed, scene_name(index), role, clutter, extra_textures)


def _view_check(check: Renderer):
    """A low-resolution test that a pose looks at content: few very near pixels, a moderate median depth,
    little beyond the sensor range, not only bare walls / floor / ceiling."""

    def ok(T: np.ndarray) -> bool:
        T = np.asarray(T)
        z, pid = cast(check.scene, check.prims, T[:3, :3], T[:3, 3], check.rays)
        z = np.where(np.isfinite(z), z, 99.0)
        return bool(
            np.mean(z < 0.5) <= 0.02
            and 0.8 <= float(np.median(z)) <= 4.0
            and np.mean(z > sensor.MAX_RANGE) <= 0.3
            and np.mean(pid == 0) <= 0.85
        )

    return ok


def sequence_poses(scene: Scene, seed: int, index: int, seq: int, frames: int) -> np.ndarray:
    """Camera poses T_world_from_camera (frames,4,4) of sequence ``seq`` (1-based) of scene ``index``."""
    rng = np.random.default_rng(_seed_of(seed, index, seq, 0x7A))
    check = Renderer(scene, camera_matrix(CHECK_SIZE), *CHECK_SIZE, shadows=False)
    return make_trajectory(scene, rng, frames, view_check=_view_check(check))


def _format_matrix(M: np.ndarray) -> str:
    return "".join("\t".join(f"{v: .9e}" for v in row) + "\n" for row in np.asarray(M, dtype=np.float64))


MOTION_SUBFRAMES = 4  # renders averaged per frame with motion blur


def shutter_poses(poses: np.ndarray, k: int, shutter: float, n: int = MOTION_SUBFRAMES) -> list[np.ndarray]:
    """The ``n`` camera poses (T_world_from_camera) during frame k's exposure: the last ``shutter`` fraction of
    the motion from frame k - 1 to frame k (frame 0 continues frame 1's motion backwards), ending at frame k."""
    T_k = poses[k]
    if len(poses) < 2:
        return [T_k]
    T_prev = poses[k - 1] if k > 0 else poses[0] @ geometry.invert_pose(poses[1]) @ poses[0]
    return [geometry.interpolate_pose(T_prev, T_k, 1.0 - shutter * (n - 1 - i) / max(n - 1, 1))
            for i in range(n)]  # fmt: skip


def render_sequence(
    scene: Scene,
    poses: np.ndarray,
    size: tuple[int, int],
    rng: np.random.Generator,
    renderer: Renderer | None = None,
    motion_blur: float = 0.0,
    dark_holes: float = 0.0,
) -> Iterable[tuple[np.ndarray, np.ndarray]]:
    """Yield (colour (H,W,3) uint8, depth (H,W) float32 metres) for every pose. ``motion_blur`` (the shutter
    as a fraction of the frame interval, 0 = off): the colour integrates :data:`MOTION_SUBFRAMES` renders along
    the camera path of the exposure (linear radiance, before the tone curve); the depth is the frame pose's.
    ``dark_holes`` (0 = off): the chance that a black surface's pixel loses its depth
    (grip.data.synth.sensor.dark_surface_holes)."""
    W, H = size
    renderer = renderer or Renderer(scene, camera_matrix(size), W, H)
    bank = sensor.NoiseBank.make(rng, H, W)
    params = sensor.ColorParams(vignette=float(rng.uniform(0.1, 0.35)))
    vig = sensor.vignette_map(H, W, params.vignette)
    bias = float(2.0 ** rng.uniform(-0.35, 0.25))
    # the holes draw from a child stream (spawning leaves rng's own stream, so the colour, untouched)
    hole_rng = rng.spawn(1)[0] if dark_holes > 0 else None
    log_e = None
    for k, T in enumerate(poses):
        fr = renderer.render(T)
        if motion_blur > 0:
            path = shutter_poses(poses, k, motion_blur)[:-1]  # the last one is T, rendered above
            fr.color = (sum(renderer.render(P).color for P in path) + fr.color) / (len(path) + 1)
        ae = math.log(sensor.auto_exposure(fr.color))
        log_e = ae if log_e is None else 0.85 * log_e + 0.15 * ae
        color = sensor.expose(fr.color, math.exp(log_e) * bias, vig, bank, rng, params)
        depth = sensor.simulate_depth(fr.depth, fr.cos, fr.no_depth, bank, rng)
        if hole_rng is not None:  # only when on: the files of a run without it stay those of generator 1.x
            depth[sensor.dark_surface_holes(fr.albedo, dark_holes, bank, hole_rng)] = 0.0
        yield color, depth


def _write_sequence(job: tuple) -> int:
    out_dir, seed, index, seq, frames, size, test_every, clutter, extra, realism, progress_queue = job
    scene = build_scene(seed, index, test_every, clutter, extra)
    poses = sequence_poses(scene, seed, index, seq, frames)
    seq_dir = Path(out_dir) / scene.name / f"seq-{seq:02d}"
    seq_dir.mkdir(parents=True, exist_ok=True)
    rng = np.random.default_rng(_seed_of(seed, index, seq, 0xC0))
    for k, (color, depth) in enumerate(render_sequence(scene, poses, size, rng, **realism)):
        stem = seq_dir / f"frame-{k:06d}"
        write_image(f"{stem}.color.png", color)
        write_depth(f"{stem}.depth.png", depth)
        Path(f"{stem}.pose.txt").write_text(_format_matrix(poses[k]))
        if progress_queue is not None:
            progress_queue(1)
    return frames


def _write_scene_files(
    out_dir: Path,
    scene: Scene,
    seed: int,
    index: int,
    sequences: int,
    frames: int,
    size: tuple[int, int],
    clutter: int,
    realism: dict[str, float] | None = None,
    extra_textures: int = 0,
) -> None:
    """The room's intrinsics, splits and scene.json; ``realism``: the sensor options that are on
    (render_sequence's motion_blur / dark_holes) and ``extra_textures`` when > 0, recorded in scene.json."""
    realism = realism or {}
    sdir = out_dir / scene.name
    sdir.mkdir(parents=True, exist_ok=True)
    K = camera_matrix(size)
    (sdir / "camera-intrinsics.txt").write_text(_format_matrix(K))
    train, test = split_sequences(sequences, scene.role)
    (sdir / "TrainSplit.txt").write_text("".join(f"sequence{s}\n" for s in train))
    (sdir / "TestSplit.txt").write_text("".join(f"sequence{s}\n" for s in test))
    meta = {
        "generator": "grip.synth",  # the format name of scene.json (kept when the module moved)
        "version": GENERATOR_VERSION,
        "seed": int(seed),
        "index": int(index),
        "scene_seed": int(scene.seed),
        "clutter": int(clutter),
        "role": scene.role,
        "texture_split": "test" if scene.role == "test" else "train",
        "textures": scene.texture_names(),
        "splits": {"train": [f"sequence{s}" for s in train], "test": [f"sequence{s}" for s in test]},
        "frames_per_sequence": int(frames),
        "image_size": [int(size[0]), int(size[1])],
        "K": [[round(float(v), 6) for v in row] for row in K],
        "depth": {
            "unit": "mm",
            "invalid": 0,
            "max_range_m": sensor.MAX_RANGE,
            "sigma_m": f"{sensor.DEPTH_SIGMA0} + {sensor.DEPTH_SIGMA2} * (z - {sensor.DEPTH_Z0})^2",
        },
        "pose": "T_world_from_camera (camera-to-world), world z up, metres",
        **scene.summary(),
    }
    # only when on: the files of a run without them stay those of generator 1.x
    if realism.get("motion_blur"):
        meta["motion_blur"] = {"shutter": float(realism["motion_blur"]), "subframes": MOTION_SUBFRAMES}
    if realism.get("dark_holes"):
        meta["dark_holes"] = {"strength": float(realism["dark_holes"]), "albedo_below": sensor.DARK_ALBEDO}
    if extra_textures and scene.role != "test":
        meta["extra_textures"] = int(extra_textures)
    body = ",\n".join(f" {json.dumps(k)}: {json.dumps(meta[k])}" for k in sorted(meta))
    (sdir / "scene.json").write_text("{\n" + body + "\n}\n")


def parse_size(text: str) -> tuple[int, int]:
    """'640x480' -> (640, 480)."""
    try:
        w, h = (int(v) for v in text.lower().split("x"))
    except ValueError:
        raise GripInputError("--size", f"expected WxH (e.g. 640x480), got {text!r}") from None
    if w < 8 or h < 8 or w > 4096 or h > 4096:
        raise GripInputError("--size", f"image size must be between 8 and 4096 pixels a side, got {w}x{h}")
    return w, h


def generate(
    out_dir: str | os.PathLike,
    scenes: int = 10,
    sequences: int = 4,
    frames: int = 300,
    size: tuple[int, int] = DEFAULT_SIZE,
    seed: int = 0,
    *,
    test_every: int = 5,
    workers: int = 1,
    clutter: int = DEFAULT_CLUTTER,
    progress: bool = True,
    only: Sequence[int] | None = None,
    motion_blur: float = 0.0,
    dark_holes: float = 0.0,
    extra_textures: int = 0,
) -> list[Path]:
    """Render ``scenes`` x ``sequences`` x ``frames`` frames under ``out_dir``; returns the scene folders.

    Scene i is a test scene (test textures only, all sequences in TestSplit) when (i + 1) % test_every == 0.
    ``workers`` > 1 renders sequences in parallel processes (the output is the same). ``clutter`` picks the
    clutter level (grip.data.synth.clutter.LEVELS; 0 = the bare rooms of generator 1.0.0). ``only``: render
    just these scene indices (< ``scenes``), each file identical to the full run's (a room depends on the
    seed and its index only): one room of a benchmark regenerated without the rest. ``motion_blur`` /
    ``dark_holes``: sensor realism (render_sequence), off at 0. ``extra_textures`` N > 0: the training rooms
    draw from N more procedural variants of every texture kind (textures.py; the test rooms do not).
    """
    if scenes < 1 or sequences < 1 or frames < 1:
        raise GripInputError("generate", "scenes, sequences and frames must all be >= 1")
    if not 0.0 <= motion_blur <= 1.0:
        raise GripInputError("--motion-blur", f"the shutter must lie in [0, 1] of the frame interval, got {motion_blur}")
    if not 0.0 <= dark_holes <= 1.0:
        raise GripInputError("--dark-holes", f"the hole probability must lie in [0, 1], got {dark_holes}")
    realism = {k: float(v) for k, v in (("motion_blur", motion_blur), ("dark_holes", dark_holes)) if v}
    tx.train_variants(extra_textures)  # the range check
    indices = list(range(scenes)) if only is None else sorted({int(i) for i in only})
    if not indices or indices[0] < 0 or indices[-1] >= scenes:
        raise GripInputError("--only", f"scene indices must lie in 0..{scenes - 1}, got {list(only or [])}")
    if clutter not in LEVELS:
        raise GripInputError("--clutter", f"clutter level must be one of {list(LEVELS)}, got {clutter}")
    if sequences > 99:
        raise GripInputError("generate", "at most 99 sequences per scene (seq-XX)")
    size = (int(size[0]), int(size[1]))
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    dirs = []
    for i in indices:
        scene = build_scene(seed, i, test_every, clutter, extra_textures)
        _write_scene_files(out, scene, seed, i, sequences, frames, size, clutter, realism, extra_textures)
        dirs.append(out / scene.name)
    jobs = [
        (str(out), seed, i, s, frames, size, test_every, clutter, extra_textures, realism)
        for i in indices
        for s in range(1, sequences + 1)
    ]
    from tqdm import tqdm

    with tqdm(total=len(jobs) * frames, unit="frame", disable=not progress, desc="grip data synth") as bar:
        if workers <= 1:
            for job in jobs:
                _write_sequence((*job, bar.update))
        else:
            with ProcessPoolExecutor(max_workers=workers) as pool:
                for n in pool.map(_write_sequence, [(*job, None) for job in jobs]):
                    bar.update(n)
    return dirs
