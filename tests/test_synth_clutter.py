"""Clutter of the synthetic rooms (grip.data.synth.clutter, ``grip data synth --clutter``) and the planarity
measure of benchmarks/planarity.py."""

from __future__ import annotations

import json
import math
import sys
from pathlib import Path

import numpy as np
import pytest

from grip.data.synth import camera_matrix, generate, sequence_poses
from grip.data.synth.clutter import Space, rect, rects_overlap
from grip.data.synth.generate import build_scene
from grip.data.synth.parts import Box, Builder
from grip.data.synth.render import Renderer, cast
from grip.errors import GripInputError

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))
import planarity  # noqa: E402


def _prims(scene) -> int:
    return len(scene.boxes) + len(scene.cylinders)


@pytest.mark.parametrize("index", [0, 1, 4])
def test_clutter_keeps_the_base_room_and_adds_parts(index: int):
    bare, full = build_scene(3, index, clutter=0), build_scene(3, index, clutter=1)
    # the clutter draws from its own stream: the base room is the same, part for part
    assert (
        full.size == bare.size and full.room_materials == bare.room_materials and full.ambient == bare.ambient
    )
    assert [(li.kind, li.color, li.intensity) for li in full.lights] == [
        (li.kind, li.color, li.intensity) for li in bare.lights
    ]
    assert full.materials[: len(bare.materials)] == bare.materials
    for a, b in zip(bare.boxes, full.boxes[: len(bare.boxes)]):
        assert np.array_equal(a.center, b.center) and np.array_equal(a.half, b.half) and a.kind == b.kind
    assert len(full.cylinders) >= len(bare.cylinders)
    assert _prims(full) >= _prims(bare) + 40
    kinds = {b.kind for b in full.boxes[len(bare.boxes) :]}
    assert kinds & {"shelf-book", "shelf-box"} and kinds & {"skirting", "panel", "pilaster", "wall-shelf"}
    # every new part lies inside the room
    Lx, Ly, H = full.size
    for b in full.boxes[len(bare.boxes) :]:
        c = rect(b.center, b.half[0], b.half[1], b.yaw)
        assert c.min() > -1e-6 and c[:, 0].max() < Lx + 1e-6 and c[:, 1].max() < Ly + 1e-6
        assert b.center[2] - b.half[2] > -1e-6 and b.center[2] + b.half[2] < H + 1e-6
    assert build_scene(3, index, clutter=1).summary() == full.summary()  # deterministic


def test_clutter_covers_part_of_the_bare_room_in_view():
    """Along the same camera path, the bare room box (walls, floor, ceiling) fills fewer pixels."""
    K = camera_matrix((64, 48))
    share = {0: [], 1: []}
    for index in (0, 2):
        poses = sequence_poses(build_scene(5, index, clutter=1), 5, index, 1, 40)[::8]  # fits both rooms
        for level in share:
            r = Renderer(build_scene(5, index, clutter=level), K, 64, 48, shadows=False)
            for T in poses:
                share[level].append(np.mean(cast(r.scene, r.prims, T[:3, :3], T[:3, 3], r.rays)[1] == 0))
    assert np.mean(share[1]) < np.mean(share[0]) - 0.03, (np.mean(share[0]), np.mean(share[1]))


def test_rects_overlap_and_space():
    a = rect(np.array([0.0, 0.0]), 0.5, 0.2, 0.0)
    assert rects_overlap(a, rect(np.array([0.9, 0.0]), 0.5, 0.2, 0.0))
    assert not rects_overlap(a, rect(np.array([1.1, 0.0]), 0.5, 0.2, 0.0))
    # a rotated rectangle that an axis-aligned bounding-box test would call overlapping
    assert not rects_overlap(
        rect(np.array([0.0, 0.0]), 0.5, 0.05, math.pi / 4), rect(np.array([0.45, -0.45]), 0.1, 0.1, 0.0)
    )
    b = Builder(np.random.default_rng(0), "train")
    b.box([1.0, 1.0, 0.5], [0.3, 0.3, 0.5], 0.0, 0)
    space = Space(b, (3.0, 3.0, 2.5))
    assert not space.free(np.array([1.2, 1.0]), 0.2, 0.2, 0.0, 0.0, 0.4)  # inside the box
    assert space.free(np.array([1.2, 1.0]), 0.2, 0.2, 0.0, 1.1, 1.4)  # above it
    assert not space.free(np.array([0.1, 1.0]), 0.2, 0.2, 0.0, 0.0, 0.4)  # through the wall
    b.boxes.append(Box(np.array([2.5, 2.5, 0.2]), np.array([0.2, 0.2, 0.2]), 0.0, (0,) * 6))
    assert space.free(np.array([2.5, 2.5]), 0.1, 0.1, 0.0, 0.0, 0.3)
    space.sync()  # parts added to the builder are tracked after sync
    assert not space.free(np.array([2.5, 2.5]), 0.1, 0.1, 0.0, 0.0, 0.3)


def test_clutter_level_is_checked_and_recorded(tmp_path: Path):
    with pytest.raises(GripInputError, match="clutter"):
        generate(tmp_path / "x", scenes=1, sequences=1, frames=1, size=(32, 24), clutter=7, progress=False)
    for level in (0, 1):
        out = generate(
            tmp_path / str(level),
            scenes=1,
            sequences=1,
            frames=1,
            size=(32, 24),
            clutter=level,
            progress=False,
        )
        meta = json.loads((out[0] / "scene.json").read_text())
        assert meta["clutter"] == level
    from grip.cli import main

    with pytest.raises(SystemExit) as exc:  # argparse names the flag and the allowed levels
        main(["data", "synth", "--out", str(tmp_path / "c"), "--clutter", "3", "--quiet"])
    assert exc.value.code == 2


def test_planarity_of_a_plane_a_step_and_a_noisy_plane():
    g = np.arange(0.0, 1.5, 0.025)
    x, y = np.meshgrid(g, g)
    plane = np.stack([x.ravel(), y.ravel(), np.zeros(x.size)], axis=1)
    assert planarity.nonplanar_mask(planarity.voxel_subsample(plane, 0.05)).mean() == 0.0
    rng = np.random.default_rng(0)
    noisy = plane + np.array([0, 0, 1.0]) * rng.normal(0, 0.01, size=(len(plane), 1))
    assert planarity.nonplanar_mask(planarity.voxel_subsample(noisy, 0.05)).mean() < 0.05
    step = plane.copy()
    step[step[:, 0] > 0.75, 2] += 0.3  # a 30-cm step with a vertical face
    face = np.stack([np.full(13, 0.75), np.zeros(13), np.linspace(0, 0.3, 13)], axis=1)
    wall = np.concatenate([face + np.array([0, yy, 0]) for yy in g])
    level0 = planarity.voxel_subsample(np.concatenate([step, wall]), 0.05)
    mask = planarity.nonplanar_mask(level0)
    near = np.abs(level0[:, 0] - 0.75) < 0.08
    assert mask[near].mean() > 0.9 and mask[np.abs(level0[:, 0] - 0.75) > 0.3].mean() == 0.0
