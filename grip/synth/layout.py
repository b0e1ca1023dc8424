"""A minimal reader for the 7-Scenes folder layout (used by ``grip data preview``).

``ROOT/<scene>/seq-XX/frame-XXXXXX.{color.png,depth.png,pose.txt}`` with an optional
``ROOT/<scene>/camera-intrinsics.txt`` (3x3 K; the 7-Scenes K when missing). ``ROOT`` may also be a single
scene folder (one that holds ``seq-*`` folders directly). Poses are camera-to-world (T_world_from_camera).
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from grip.errors import GripInputError
from grip.geometry import K_7SCENES
from grip.io import read_matrix


@dataclass
class Sequence:
    name: str  # "seq-01"
    frames: list[Path]  # frame stems: .../frame-000000 (append .color.png / .depth.png / .pose.txt)

    def color(self, i: int) -> Path:
        return Path(f"{self.frames[i]}.color.png")

    def depth(self, i: int) -> Path:
        return Path(f"{self.frames[i]}.depth.png")

    def pose(self, i: int) -> np.ndarray:
        """T_world_from_camera (4,4); NaN-filled when the file holds non-finite values (7-Scenes 'inf')."""
        path = Path(f"{self.frames[i]}.pose.txt")
        try:
            return read_matrix(path, (4, 4), "pose")
        except GripInputError as exc:
            if exc.field == "values":
                return np.full((4, 4), np.nan)
            raise


@dataclass
class SceneDir:
    name: str
    path: Path
    K: np.ndarray
    sequences: list[Sequence] = field(default_factory=list)
    meta: dict | None = None  # scene.json of synthetic scenes


def _sequences(scene_dir: Path) -> list[Sequence]:
    out = []
    for sd in sorted(p for p in scene_dir.glob("seq-*") if p.is_dir()):
        stems = sorted(Path(str(p)[: -len(".color.png")]) for p in sd.glob("frame-*.color.png"))
        if stems:
            out.append(Sequence(sd.name, stems))
    return out


def read_scene(scene_dir: Path) -> SceneDir:
    scene_dir = Path(scene_dir)
    kfile = scene_dir / "camera-intrinsics.txt"
    K = read_matrix(kfile, (3, 3), "intrinsics") if kfile.is_file() else K_7SCENES.copy()
    meta = None
    mfile = scene_dir / "scene.json"
    if mfile.is_file():
        try:
            meta = json.loads(mfile.read_text())
        except (OSError, ValueError):
            meta = None
    return SceneDir(scene_dir.name, scene_dir, K, _sequences(scene_dir), meta)


def read_root(root: str | Path) -> list[SceneDir]:
    """All scenes under ``root`` (or ``root`` itself when it is a scene folder), sorted by name."""
    root = Path(root)
    if not root.is_dir():
        raise GripInputError(str(root), "dataset folder does not exist", code="not_found")
    if any(p.is_dir() for p in root.glob("seq-*")):
        scenes = [read_scene(root)]
    else:
        scenes = [read_scene(p) for p in sorted(root.iterdir()) if p.is_dir() and any(p.glob("seq-*"))]
    scenes = [s for s in scenes if s.sequences]
    if not scenes:
        raise GripInputError(str(root), "no 7-Scenes style sequences (seq-*/frame-*.color.png) found")
    return scenes
