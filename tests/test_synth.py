"""Synthetic RGB-D generator: layout, formats, determinism, geometric consistency, trajectories, textures,
sensor model and the CLI commands (grip data synth / preview, grip bench synth)."""

from __future__ import annotations

import json
import math
import subprocess
import sys
from pathlib import Path

import cv2
import numpy as np
import pytest

from grip.data.synth import camera_matrix, generate, sensor, sequence_poses, split_sequences
from grip.data.synth import textures as tx
from grip.data.synth.generate import build_scene
from grip.data.synth.parts import CAMERA_CLEARANCE
from grip.data.synth.scene import clearance
from grip.data.synth.trajectory import STEP_R, STEP_T, step_sizes
from grip.errors import GripInputError
from grip.geometry import backproject_depth, invert_pose, is_rotation, project, transform_points
from grip.io import read_depth, read_image, read_matrix

ROOT = Path(__file__).resolve().parents[1]
ARGS = dict(scenes=2, sequences=2, frames=3, size=(160, 120), seed=7, test_every=2, progress=False)
REAL = Path("/work/shared/data/real/sun3d-studyroom")


@pytest.fixture(scope="module")
def dataset(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("synth")
    generate(out, **ARGS)
    return out


def _files(root: Path) -> dict[str, bytes]:
    return {str(p.relative_to(root)): p.read_bytes() for p in sorted(root.rglob("*")) if p.is_file()}


def test_layout_and_file_formats(dataset: Path):
    scenes = sorted(p.name for p in dataset.iterdir())
    assert scenes == ["synth-000", "synth-001"]
    for name in scenes:
        sd = dataset / name
        K = read_matrix(sd / "camera-intrinsics.txt", (3, 3))
        np.testing.assert_allclose(K, camera_matrix((160, 120)), atol=1e-6)
        assert K[0, 0] == pytest.approx(585.0 / 4) and K[1, 1] == pytest.approx(585.0 / 4)
        for seq in ("seq-01", "seq-02"):
            stems = sorted(p.name for p in (sd / seq).iterdir())
            assert stems == [
                f"frame-{k:06d}.{ext}" for k in range(3) for ext in ("color.png", "depth.png", "pose.txt")
            ]
            for k in range(3):
                stem = sd / seq / f"frame-{k:06d}"
                rgb = read_image(f"{stem}.color.png")
                assert rgb.shape == (120, 160, 3) and rgb.dtype == np.uint8
                assert 20 < rgb.mean() < 235 and rgb.std() > 10  # not black, not blank
                raw = cv2.imread(f"{stem}.depth.png", cv2.IMREAD_UNCHANGED)
                assert raw.dtype == np.uint16 and raw.shape == (120, 160)
                valid = raw[raw > 0]
                assert 0.6 < valid.size / raw.size < 1.0  # holes exist, most pixels valid
                assert valid.min() >= 350 and valid.max() <= 6000  # millimetres within the sensor range
                T = read_matrix(f"{stem}.pose.txt", (4, 4))
                assert is_rotation(T[:3, :3], atol=1e-6) and np.allclose(T[3], [0, 0, 0, 1])
        meta = json.loads((sd / "scene.json").read_text())
        assert meta["seed"] == 7 and meta["version"] and meta["textures"]
        role = "test" if name == "synth-001" else "train"
        assert meta["role"] == role
        train, test = split_sequences(2, role)
        assert (sd / "TrainSplit.txt").read_text() == "".join(f"sequence{s}\n" for s in train)
        assert (sd / "TestSplit.txt").read_text() == "".join(f"sequence{s}\n" for s in test)
    assert (dataset / "synth-000" / "TrainSplit.txt").read_text() == "sequence1\n"
    assert (dataset / "synth-000" / "TestSplit.txt").read_text() == "sequence2\n"
    assert (dataset / "synth-001" / "TrainSplit.txt").read_text() == ""
    assert (dataset / "synth-001" / "TestSplit.txt").read_text() == "sequence1\nsequence2\n"


def test_split_rules():
    assert split_sequences(1, "train") == ([1], [])
    assert split_sequences(3, "train") == ([1, 2], [3])
    assert split_sequences(6, "train") == ([1, 2, 3, 4], [5, 6])
    assert split_sequences(3, "test") == ([], [1, 2, 3])


def test_deterministic_byte_identical(dataset: Path, tmp_path: Path):
    generate(tmp_path, **ARGS)
    a, b = _files(dataset), _files(tmp_path)
    assert a.keys() == b.keys()
    assert [k for k in a if a[k] != b[k]] == []
    # a different seed gives different data
    other = tmp_path / "other"
    generate(other, **{**ARGS, "scenes": 1, "sequences": 1, "seed": 8})
    assert (other / "synth-000/seq-01/frame-000000.color.png").read_bytes() != a[
        "synth-000/seq-01/frame-000000.color.png"
    ]


def test_parallel_workers_write_the_same_files(tmp_path: Path):
    args = dict(scenes=1, sequences=2, frames=2, size=(64, 48), seed=4, progress=False)
    generate(tmp_path / "a", **args)
    generate(tmp_path / "b", workers=2, **args)
    assert _files(tmp_path / "a") == _files(tmp_path / "b")


def test_only_renders_the_named_rooms_with_the_full_runs_files(dataset: Path, tmp_path: Path):
    from grip.cli import main

    assert generate(tmp_path, only=[1], **ARGS) == [tmp_path / "synth-001"]
    full, one = _files(dataset), _files(tmp_path)
    assert one and all(k.startswith("synth-001/") for k in one)
    assert one == {k: v for k, v in full.items() if k.startswith("synth-001/")}
    with pytest.raises(GripInputError, match="--only"):
        generate(tmp_path / "bad", only=[ARGS["scenes"]], **ARGS)
    assert main(["data", "synth", "--out", str(tmp_path / "cli"), "--only", "x"]) == 2


def test_depth_consistent_with_poses(dataset: Path):
    """Back-project frame i with its pose, project into frame i+1: the depth there agrees."""
    errors = []
    for scene in ("synth-000", "synth-001"):
        sd = dataset / scene
        K = read_matrix(sd / "camera-intrinsics.txt", (3, 3))
        for i in range(2):
            d0 = read_depth(sd / "seq-01" / f"frame-{i:06d}.depth.png")
            d1 = read_depth(sd / "seq-01" / f"frame-{i + 1:06d}.depth.png")
            T0 = read_matrix(sd / "seq-01" / f"frame-{i:06d}.pose.txt", (4, 4))
            T1 = read_matrix(sd / "seq-01" / f"frame-{i + 1:06d}.pose.txt", (4, 4))
            pts, _ = backproject_depth(d0, K)
            p1 = transform_points(invert_pose(T1) @ T0, pts)
            uv, z = project(p1, K)
            u, v = np.rint(uv[:, 0]), np.rint(uv[:, 1])
            ok = (z > 0) & (u >= 0) & (u < d1.shape[1]) & (v >= 0) & (v < d1.shape[0])
            zz = d1[v[ok].astype(int), u[ok].astype(int)]
            m = zz > 0
            assert m.sum() > 0.5 * len(pts)
            errors.append(np.median(np.abs(zz[m] - z[ok][m])))
    assert max(errors) < 0.02, errors


def test_depth_inconsistent_with_wrong_pose(dataset: Path):
    sd = dataset / "synth-000" / "seq-01"
    K = read_matrix(dataset / "synth-000" / "camera-intrinsics.txt", (3, 3))
    d0 = read_depth(sd / "frame-000000.depth.png")
    d2 = read_depth(sd / "frame-000002.depth.png")
    T0 = read_matrix(sd / "frame-000000.pose.txt", (4, 4))
    T2 = read_matrix(sd / "frame-000002.pose.txt", (4, 4))
    shift = np.eye(4)
    shift[:3, 3] = [0.15, 0.0, 0.0]  # a 15 cm error in the pose
    pts, _ = backproject_depth(d0, K)

    def median_error(T1):
        uv, z = project(transform_points(invert_pose(T1) @ T0, pts), K)
        u, v = np.rint(uv[:, 0]), np.rint(uv[:, 1])
        ok = (z > 0) & (u >= 0) & (u < d2.shape[1]) & (v >= 0) & (v < d2.shape[0])
        zz = d2[v[ok].astype(int), u[ok].astype(int)]
        return np.median(np.abs(zz[zz > 0] - z[ok][zz > 0]))

    assert median_error(T2) < 0.02 < median_error(T2 @ shift)


def test_trajectory_steps_and_clearance():
    for index, seq in ((0, 1), (1, 2), (3, 1)):
        scene = build_scene(11, index)
        poses = sequence_poses(scene, 11, index, seq, 80)
        dt, dr = step_sizes(poses)
        assert STEP_T[0] <= dt.min() and dt.max() <= STEP_T[1], (dt.min(), dt.max())
        assert STEP_R[0] <= dr.min() and dr.max() <= STEP_R[1], (dr.min(), dr.max())
        Lx, Ly, H = scene.size
        c = poses[:, :3, 3]
        assert np.all((c[:, 0] > 0.5) & (c[:, 0] < Lx - 0.5) & (c[:, 1] > 0.5) & (c[:, 1] < Ly - 0.5))
        assert np.all((c[:, 2] > 1.0) & (c[:, 2] < H - 0.3))
        assert clearance(scene, c[:, :2]).min() >= CAMERA_CLEARANCE
        # the camera looks somewhat downwards into the room, never at the ceiling
        fwd = poses[:, :3, 2]
        assert np.all(fwd[:, 2] < 0.25)
    # the written poses follow the same rules
    assert 1.0 <= 100 * dt.mean() <= 3.0


def test_written_poses_have_handheld_steps(dataset: Path):
    for scene in ("synth-000", "synth-001"):
        sd = dataset / scene / "seq-02"
        poses = np.stack([read_matrix(sd / f"frame-{k:06d}.pose.txt", (4, 4)) for k in range(3)])
        dt, dr = step_sizes(poses)
        assert np.all((dt >= STEP_T[0]) & (dt <= STEP_T[1])) and np.all((dr >= STEP_R[0]) & (dr <= STEP_R[1]))


def test_extra_textures_widen_only_the_training_rooms_bank():
    """--extra-textures N: N more procedural variants per kind for training rooms, never a test texture;
    test rooms and N = 0 build the rooms they built before."""
    test = {s.name for s in tx.texture_specs() if s.split == "test"}
    base, more = set(tx.textures_for("train", "wall")), set(tx.textures_for("train", "wall", 20))
    assert base < more and not more & test
    assert {tx.texture_split(n) for n in more - base} == {"train"}
    assert tx.get_texture("wood-30").shape == (tx.TEX_SIZE, tx.TEX_SIZE)
    names = {n for i in range(4) for n in build_scene(5, i, test_every=5, extra_textures=40).texture_names()}
    variants = {int(n.rsplit("-", 1)[1]) for n in names if n not in tx.PHOTOS}
    assert max(variants) >= tx.EXTRA_VARIANT_START and not names & test
    test_room = build_scene(5, 4, extra_textures=40)
    assert test_room.role == "test" and test_room.texture_names() == build_scene(5, 4).texture_names()
    assert build_scene(5, 0, extra_textures=0).summary() == build_scene(5, 0).summary()
    with pytest.raises(GripInputError, match="extra-textures"):
        tx.train_variants(-1)


def test_texture_splits_are_disjoint_and_test_scenes_use_test_textures(dataset: Path):
    specs = tx.texture_specs()
    train = {s.name for s in specs if s.split == "train"}
    test = {s.name for s in specs if s.split == "test"}
    assert train and test and not train & test
    files = {n: tx.PHOTOS[n][0] for n in tx.PHOTOS}
    assert not {files[n] for n in train if n in files} & {files[n] for n in test if n in files}
    for role in (
        "wall",
        "floor",
        "ceiling",
        "furniture",
        "object",
        "poster",
        "shelf",
        "window",
        "fabric",
        "book",
    ):
        assert tx.textures_for("train", role) and tx.textures_for("test", role), role
    for index in range(10):
        scene = build_scene(5, index, test_every=5)
        allowed = test if scene.role == "test" else train
        assert set(scene.texture_names()) <= allowed, index
        assert any(n in tx.PHOTOS for n in scene.texture_names())  # real photographs are used
    assert [build_scene(5, i).role for i in range(10)].count("test") == 2
    for name, role in (("synth-000", "train"), ("synth-001", "test")):
        meta = json.loads((dataset / name / "scene.json").read_text())
        assert set(meta["textures"]) <= (test if role == "test" else train)


def test_photos_load_without_network_or_skimage_import():
    code = (
        "import sys\n"
        "from grip.data.synth import textures as tx\n"
        "for n in tx.PHOTOS: t = tx.get_texture(n); assert t.levels[0].ndim == 3\n"
        "bad = [m for m in sys.modules if m.split('.')[0] in ('skimage', 'pooch')]\n"
        "assert not bad, bad\n"
    )
    res = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True)
    assert res.returncode == 0, res.stderr


def test_textured_surfaces_carry_texture(dataset: Path):
    """Matchable texture: strong local gradients and many ORB corners in every frame."""
    orb = cv2.ORB_create(nfeatures=500, edgeThreshold=8, patchSize=15)
    for p in sorted(dataset.rglob("frame-*.color.png")):
        gray = cv2.cvtColor(read_image(p), cv2.COLOR_RGB2GRAY)
        assert len(orb.detect(gray, None)) >= 40, p
        lap = cv2.Laplacian(gray, cv2.CV_32F)
        assert lap.std() > 4.0, p


def test_depth_sensor_model():
    rng = np.random.default_rng(0)
    H, W = 120, 160
    bank = sensor.NoiseBank.make(rng, H, W)
    no = np.zeros((H, W), bool)
    for z in (1.0, 3.0):
        d = sensor.simulate_depth(np.full((H, W), z, np.float32), np.ones((H, W), np.float32), no, bank, rng)
        v = d[d > 0]
        assert v.size > 0.95 * d.size
        assert np.std(v - z) == pytest.approx(sensor.depth_sigma(z), rel=0.15)
    far = sensor.simulate_depth(np.full((H, W), 6.5, np.float32), np.ones((H, W), np.float32), no, bank, rng)
    assert np.all(far == 0)
    graze = sensor.simulate_depth(
        np.full((H, W), 2.0, np.float32), np.full((H, W), 0.05, np.float32), no, bank, rng
    )
    assert np.all(graze == 0)
    step = np.full((H, W), 2.0, np.float32)
    step[:, W // 2 :] = 1.0
    d = sensor.simulate_depth(step, np.ones((H, W), np.float32), no, bank, rng)
    assert np.all(d[:, W // 2 - 1 : W // 2 + 1] == 0)  # holes at the depth edge


def test_cli_synth_preview_and_bench(tmp_path: Path):
    from grip.cli import main

    out = tmp_path / "data"
    assert (
        main(
            [
                "data",
                "synth",
                "--out",
                str(out),
                "--scenes",
                "1",
                "--sequences",
                "1",
                "--frames",
                "2",
                "--size",
                "64x48",
                "--seed",
                "3",
                "--quiet",
            ]
        )
        == 0
    )
    assert (out / "synth-000" / "seq-01" / "frame-000001.depth.png").is_file()
    sheet = tmp_path / "sheet.png"
    assert main(["data", "preview", str(out), "--out", str(sheet), "--thumb", "96"]) == 0
    img = read_image(sheet)
    assert img.shape[0] > 48 and img.shape[1] > 4 * 96
    assert (
        main(
            [
                "bench",
                "synth",
                "--frames",
                "2",
                "--size",
                "64x48",
                "--all-cores",
                "--json",
                str(tmp_path / "b.json"),
            ]
        )
        == 0
    )
    res = json.loads((tmp_path / "b.json").read_text())
    assert res["fps_cpu"] > 0 and "raycast" in res["split_cpu_ms_per_frame"]
    assert main(["data", "synth", "--out", str(out), "--size", "64"]) == 2  # bad --size is a clean error


@pytest.mark.skipif(not REAL.is_dir(), reason="real sample data not available")
def test_preview_reads_real_7scenes_layout(tmp_path: Path):
    from grip.data.synth.preview import contact_sheet

    sheet = contact_sheet(REAL, frames=2, thumb=80)
    assert sheet.ndim == 3 and sheet.shape[0] > 2 * 60


def test_motion_blur_integrates_the_exposure_along_the_path(tmp_path: Path):
    from grip.data.synth.generate import MOTION_SUBFRAMES, shutter_poses
    from grip.geometry import rotation_angle_deg

    args = dict(scenes=1, sequences=1, frames=3, size=(96, 72), seed=7, test_every=2, progress=False)
    generate(tmp_path / "sharp", **args)
    generate(tmp_path / "blur", motion_blur=0.8, **args)
    sharp, blur = _files(tmp_path / "sharp"), _files(tmp_path / "blur")
    colour = "synth-000/seq-01/frame-000001.color.png"
    assert sharp[colour] != blur[colour]
    for name in sharp:  # depth and poses are the frame pose's: unchanged
        if name.endswith((".depth.png", ".pose.txt")):
            assert sharp[name] == blur[name], name
    meta = json.loads((tmp_path / "blur" / "synth-000" / "scene.json").read_text())
    assert meta["motion_blur"] == {"shutter": 0.8, "subframes": MOTION_SUBFRAMES}
    assert "motion_blur" not in json.loads((tmp_path / "sharp" / "synth-000" / "scene.json").read_text())
    # the exposure ends at the frame pose and spans the shutter's share of the motion from the previous frame
    poses = sequence_poses(build_scene(7, 0, 2), 7, 0, 1, 3)
    path = shutter_poses(poses, 2, 0.5)
    np.testing.assert_allclose(path[-1], poses[2])
    full = rotation_angle_deg(poses[1][:3, :3].T @ poses[2][:3, :3])
    assert rotation_angle_deg(path[0][:3, :3].T @ poses[2][:3, :3]) == pytest.approx(
        full / 2, rel=1e-6, abs=1e-9
    )
    with pytest.raises(GripInputError, match="--motion-blur"):
        generate(tmp_path / "bad", motion_blur=1.5, **args)


def test_std_normal_cdf_matches_math_erf():
    """sensor.std_normal_cdf (float32 Abramowitz-Stegun) against the float64 math.erf oracle."""
    x = np.linspace(-6, 6, 241).astype(np.float32)
    ref = np.array([0.5 * (1 + math.erf(v / math.sqrt(2))) for v in x.astype(np.float64)])
    assert np.abs(sensor.std_normal_cdf(x) - ref).max() < 1e-6


def test_dark_surface_holes_follow_the_albedo_and_form_blotches():
    """sensor.dark_surface_holes: the hole share is strength x (1 - albedo / DARK_ALBEDO), none on bright
    surfaces, and the holes are spatially coherent (their neighbours are holes far more often than chance)."""
    H, W = 240, 320
    rng = np.random.default_rng(0)
    bank = sensor.NoiseBank.make(rng, H, W)
    albedo = np.full((H, W), 0.5, np.float32)
    albedo[:, : W // 2] = 0.0  # black left half
    albedo[: H // 2, : W // 2] = sensor.DARK_ALBEDO / 2  # dark grey top-left quarter
    shares = {"black": [], "grey": [], "bright": []}
    for _ in range(8):
        holes = sensor.dark_surface_holes(albedo, 0.6, bank, rng)
        shares["black"].append(holes[H // 2 :, : W // 2].mean())
        shares["grey"].append(holes[: H // 2, : W // 2].mean())
        shares["bright"].append(holes[:, W // 2 :].mean())
    assert np.mean(shares["black"]) == pytest.approx(0.6, abs=0.06)
    assert np.mean(shares["grey"]) == pytest.approx(0.3, abs=0.06)
    assert max(shares["bright"]) == 0.0
    black = holes[H // 2 :, : W // 2]
    p = black.mean()
    p_right = (black[:, 1:] & black[:, :-1]).mean() / max(black[:, :-1].mean(), 1e-9)
    assert p_right > p + 0.5 * (1 - p)  # a hole's right neighbour is a hole much more often than chance


def test_dark_holes_option_only_removes_depth_on_dark_surfaces(tmp_path: Path):
    """grip data synth --dark-holes: colour and poses unchanged, depth only lost (never moved), on surfaces
    darker than DARK_ALBEDO, recorded in scene.json; off, the files are those of a run without it."""
    from grip.data.synth.generate import camera_matrix as K_of
    from grip.data.synth.render import Renderer

    args = dict(scenes=1, sequences=1, frames=2, size=(96, 72), seed=7, test_every=2, progress=False)
    generate(tmp_path / "plain", **args)
    generate(tmp_path / "dark", dark_holes=1.0, **args)
    plain, dark = _files(tmp_path / "plain"), _files(tmp_path / "dark")
    for name in plain:
        if not name.endswith(".depth.png") and not name.endswith("scene.json"):
            assert plain[name] == dark[name], name
    meta = json.loads((tmp_path / "dark" / "synth-000" / "scene.json").read_text())
    assert meta["dark_holes"] == {"strength": 1.0, "albedo_below": sensor.DARK_ALBEDO}
    assert "dark_holes" not in json.loads((tmp_path / "plain" / "synth-000" / "scene.json").read_text())
    scene = build_scene(7, 0, 2)
    poses = sequence_poses(scene, 7, 0, 1, 2)
    fr = Renderer(scene, K_of((96, 72)), 96, 72).render(poses[0])
    a = read_depth(tmp_path / "plain" / "synth-000" / "seq-01" / "frame-000000.depth.png")
    b = read_depth(tmp_path / "dark" / "synth-000" / "seq-01" / "frame-000000.depth.png")
    lost = (a > 0) & (b == 0)
    assert ((b > 0) <= (a > 0)).all() and np.array_equal(a[b > 0], b[b > 0])  # only removed
    assert lost.any() and (fr.albedo[lost] < sensor.DARK_ALBEDO).all()
    with pytest.raises(GripInputError, match="--dark-holes"):
        generate(tmp_path / "bad", dark_holes=1.5, **args)


def test_an_out_folder_that_cannot_be_made_is_a_clear_cli_error(tmp_path: Path, capsys):
    from grip.cli import main

    link = tmp_path / "data"
    link.symlink_to(tmp_path / "gone")  # a dangling link, as a checkout's data/ link on a new machine
    rc = main(["data", "synth", "--out", str(link / "raw"), "--scenes", "1", "--quiet"])
    err = capsys.readouterr().err
    assert rc == 2 and "Traceback" not in err
    gone = tmp_path / "gone"
    assert f"grip data synth: error: {link}: File exists (a link to {gone}, which does not exist)" in err
    blocked = tmp_path / "file"
    blocked.write_text("")
    assert main(["data", "synth", "--out", str(blocked / "raw"), "--scenes", "1", "--quiet"]) == 2
    assert f"error: {blocked / 'raw'}: Not a directory" in capsys.readouterr().err
