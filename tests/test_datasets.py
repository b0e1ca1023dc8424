"""Dataset readers (7-Scenes / 3DMatch / SUN3D, TUM RGB-D, RGB-D Scenes V2) on synthetic and real data."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import pytest
from scipy.spatial import cKDTree

from grip import geometry, io
from grip.data import datasets
from grip.errors import GripInputError

FIXTURES = Path(__file__).parent / "fixtures" / "real"


def real_data_root() -> Path | None:
    env = os.environ.get("GRIP_REAL_DATA")
    for cand in ([Path(env)] if env else []) + [
        Path(__file__).resolve().parents[2] / "shared" / "data" / "real"
    ]:
        if cand.is_dir():
            return cand
    return None


def need_real_data() -> Path:
    root = real_data_root()
    if root is None:
        pytest.skip("shared real data not found (set GRIP_REAL_DATA or place it at ../shared/data/real)")
    return root


def world_points(frame: datasets.FrameRef, step: int = 3) -> np.ndarray:
    pts, _ = geometry.backproject_depth(
        frame.read_depth()[::step, ::step], geometry.scale_intrinsics(frame.K, step)
    )
    return geometry.transform_points(frame.T_world_from_camera, pts)


def median_nn_distance(a: datasets.FrameRef, b: datasets.FrameRef) -> float:
    """Median distance from b's world points to a's (both back-projected with their own pose)."""
    d, _ = cKDTree(world_points(a)).query(world_points(b))
    return float(np.median(d))


# ----------------------------------------------------------------------------- synthetic 7-Scenes folders
def _rgb(h: int = 6, w: int = 8, seed: int = 0) -> np.ndarray:
    return np.random.default_rng(seed).integers(0, 255, size=(h, w, 3), dtype=np.uint8)


def write_7scenes_frame(
    seq_dir: Path, n: int, T: np.ndarray, raw_depth: np.ndarray, jpg: bool = False
) -> None:
    seq_dir.mkdir(parents=True, exist_ok=True)
    stem = seq_dir / f"frame-{n:06d}"
    h, w = raw_depth.shape
    io.write_image(f"{stem}.color.{'jpg' if jpg else 'png'}", _rgb(h, w, n))
    import cv2

    cv2.imwrite(f"{stem}.depth.png", raw_depth.astype(np.uint16))
    np.savetxt(f"{stem}.pose.txt", T)


def pose(yaw: float, t: tuple[float, float, float]) -> np.ndarray:
    return geometry.make_pose(geometry.axis_angle_to_matrix([0.0, yaw, 0.0]), t)


@pytest.fixture
def scenes7(tmp_path: Path) -> Path:
    root = tmp_path / "7s"
    raw = np.full((6, 8), 1234, dtype=np.uint16)
    raw[0, 0], raw[0, 1], raw[0, 2] = 0, 65535, 7000  # invalid, invalid, beyond 6 m
    for s in (1, 2, 3):
        for n in range(4):
            write_7scenes_frame(
                root / "chess" / f"seq-{s:02d}", n, pose(0.1 * n, (0.0, 0.0, 0.05 * n)), raw, jpg=(s == 2)
            )
    (root / "chess" / "TrainSplit.txt").write_text("sequence1\n\nSequence3\n")
    (root / "chess" / "TestSplit.txt").write_text("sequence2\n")
    write_7scenes_frame(root / "office" / "seq-01", 0, np.eye(4), raw)
    np.savetxt(root / "office" / "camera-intrinsics.txt", geometry.intrinsics(500.0, 501.0, 3.5, 2.5))
    return root


def test_7scenes_layout_split_files_and_default_K(scenes7: Path):
    scenes = datasets.read_7scenes(scenes7)
    assert [s.name for s in scenes] == ["chess", "office"]
    chess, office = scenes
    assert [q.name for q in chess.sequences] == ["seq-01", "seq-02", "seq-03"]
    assert chess.train_sequences == ("seq-01", "seq-03")
    assert chess.test_sequences == ("seq-02",)
    assert office.train_sequences is None and office.test_sequences is None
    np.testing.assert_array_equal(chess.sequences[0].frames[0].K, geometry.K_7SCENES)
    np.testing.assert_allclose(office.sequences[0].frames[0].K, geometry.intrinsics(500.0, 501.0, 3.5, 2.5))
    seq2 = chess.sequence("seq-02")
    assert seq2.frames[0].color_path.name == "frame-000000.color.jpg"
    assert [f.name for f in seq2.frames] == [f"frame-{n:06d}" for n in range(4)]
    assert [f.index for f in seq2.frames] == [0, 1, 2, 3]


def test_7scenes_depth_invalid_values_and_frame_contents(scenes7: Path):
    seq = datasets.read_7scenes(scenes7)[0].sequences[0]
    frame = seq[2]
    assert frame.color.shape == (6, 8, 3) and frame.color.dtype == np.uint8
    np.testing.assert_array_equal(frame.color, _rgb(6, 8, 2))
    assert frame.depth.dtype == np.float32
    assert frame.depth[0, 0] == 0 and frame.depth[0, 1] == 0 and frame.depth[0, 2] == 0
    assert frame.depth[1, 1] == pytest.approx(1.234)
    np.testing.assert_allclose(frame.T_world_from_camera, pose(0.2, (0.0, 0.0, 0.1)), atol=1e-12)
    assert len(list(seq)) == 4


def test_single_scene_folder_as_root(scenes7: Path):
    scenes = datasets.read_7scenes(scenes7 / "office")
    assert [s.name for s in scenes] == ["office"]
    assert scenes[0].sequences[0].frames[0].K[0, 0] == 500.0


def test_7scenes_slightly_non_orthonormal_pose_is_fixed(tmp_path: Path):
    T = pose(0.3, (1.0, 2.0, 3.0))
    T[:3, :3] += 2e-4 * np.random.default_rng(0).normal(size=(3, 3))
    write_7scenes_frame(tmp_path / "s" / "seq-01", 0, T, np.full((6, 8), 1000, dtype=np.uint16))
    ref = datasets.read_7scenes(tmp_path)[0].sequences[0].frames[0]
    R = ref.T_world_from_camera[:3, :3]
    np.testing.assert_allclose(R.T @ R, np.eye(3), atol=1e-12)
    np.testing.assert_allclose(R, T[:3, :3], atol=2e-3)


def test_7scenes_errors_name_the_file(tmp_path: Path):
    raw = np.full((6, 8), 1000, dtype=np.uint16)
    write_7scenes_frame(tmp_path / "s" / "seq-01", 0, np.eye(4), raw)
    (tmp_path / "s" / "seq-01" / "frame-000000.color.png").unlink()
    with pytest.raises(GripInputError, match=r"frame-000000\.color\.png"):
        datasets.read_7scenes(tmp_path)

    write_7scenes_frame(tmp_path / "t" / "seq-01", 0, np.eye(4), raw)
    (tmp_path / "t" / "seq-01" / "frame-000000.pose.txt").write_text("1 0 0\n0 1 0\n0 0 1\n")
    with pytest.raises(GripInputError, match=r"frame-000000\.pose\.txt"):
        datasets.read_7scenes(tmp_path / "t")

    bad = np.eye(4)
    bad[0, 0] = 2.0  # not a rotation
    write_7scenes_frame(tmp_path / "u" / "seq-01", 0, bad, raw)
    with pytest.raises(GripInputError, match=r"frame-000000\.pose\.txt.*orthonormal"):
        datasets.read_7scenes(tmp_path / "u")

    write_7scenes_frame(tmp_path / "v" / "seq-01", 0, np.eye(4), raw)
    (tmp_path / "v" / "TrainSplit.txt").write_text("seq1\n")
    with pytest.raises(GripInputError, match=r"TrainSplit\.txt.*line 1"):
        datasets.read_7scenes(tmp_path / "v")
    (tmp_path / "v" / "TrainSplit.txt").write_text("sequence4\n")
    with pytest.raises(GripInputError, match=r"TrainSplit\.txt.*seq-04"):
        datasets.read_7scenes(tmp_path / "v")

    with pytest.raises(GripInputError, match="no 7-Scenes scene"):
        datasets.read_7scenes(tmp_path / "v" / "seq-01")
    with pytest.raises(GripInputError, match="not a directory"):
        datasets.read_7scenes(tmp_path / "missing")


def test_images_are_read_lazily(tmp_path: Path):
    raw = np.full((6, 8), 1000, dtype=np.uint16)
    for n in range(2):
        write_7scenes_frame(tmp_path / "s" / "seq-01", n, np.eye(4), raw)
    corrupt = tmp_path / "s" / "seq-01" / "frame-000001.color.png"
    corrupt.write_bytes(b"\x89PNG\r\n\x1a\n" + b"garbage")
    seq = datasets.read_7scenes(tmp_path)[0].sequences[0]  # opening does not decode images
    assert seq[0].color.shape == (6, 8, 3)
    with pytest.raises(GripInputError, match=r"frame-000001\.color\.png"):
        seq[1]


def test_frame_with_mismatched_depth_size_is_rejected(tmp_path: Path):
    write_7scenes_frame(tmp_path / "s" / "seq-01", 0, np.eye(4), np.full((6, 8), 1000, dtype=np.uint16))
    io.write_image(tmp_path / "s" / "seq-01" / "frame-000000.color.png", _rgb(5, 8))
    seq = datasets.read_7scenes(tmp_path)[0].sequences[0]
    with pytest.raises(GripInputError, match=r"frame-000000\.depth\.png"):
        seq[0]


def test_parse_split_file_variants(tmp_path: Path):
    p = tmp_path / "TestSplit.txt"
    p.write_text("# comment\nsequence1\n  sequence02  \nsequence1\n")
    assert datasets.parse_split_file(p) == ("seq-01", "seq-02")


# ----------------------------------------------------------------------------- TUM
def quat_xyzw(R: np.ndarray) -> list[float]:
    w, x, y, z = geometry.matrix_to_quaternion(R)
    return [x, y, z, w]


def write_tum(
    seq_dir: Path,
    stamps: list[float],
    *,
    depth_dt: float = 0.010,
    drop_depth_of: int | None = None,
    raw_depth: int = 5000,
) -> list[np.ndarray]:
    """TUM folder: rgb at ``stamps``; depth ``depth_dt`` later; ground truth at 100 Hz around each frame."""
    import cv2

    (seq_dir / "rgb").mkdir(parents=True)
    (seq_dir / "depth").mkdir()
    rgb_lines = ["# color images", "# timestamp filename"]
    dep_lines = ["# depth maps", "# timestamp filename"]
    gt_lines = ["# ground truth trajectory", "# timestamp tx ty tz qx qy qz qw"]
    poses = []
    for i, t in enumerate(stamps):
        io.write_image(seq_dir / "rgb" / f"{t:.6f}.png", _rgb(6, 8, i))
        rgb_lines.append(f"{t:.6f} rgb/{t:.6f}.png")
        if i != drop_depth_of:
            td = t + depth_dt
            cv2.imwrite(str(seq_dir / "depth" / f"{td:.6f}.png"), np.full((6, 8), raw_depth, dtype=np.uint16))
            dep_lines.append(f"{td:.6f} depth/{td:.6f}.png")
        T = pose(0.2 * i, (0.1 * i, 0.0, 0.0))
        poses.append(T)
        for k, dt in enumerate((-0.013, 0.003, 0.013)):  # the 3 ms one is the nearest
            Tk = T if k == 1 else pose(0.2 * i + 0.5, (9.0, 9.0, 9.0))
            q = quat_xyzw(Tk[:3, :3])
            gt_lines.append(f"{t + dt:.6f} " + " ".join(f"{v:.9f}" for v in list(Tk[:3, 3]) + q))
    (seq_dir / "rgb.txt").write_text("\n".join(rgb_lines) + "\n")
    (seq_dir / "depth.txt").write_text("\n".join(dep_lines) + "\n")
    (seq_dir / "groundtruth.txt").write_text("\n".join(gt_lines) + "\n")
    return poses


def test_tum_association_factor_and_intrinsics(tmp_path: Path):
    seq_dir = tmp_path / "rgbd_dataset_freiburg2_desk"
    poses = write_tum(seq_dir, [100.0, 100.5, 101.0, 101.5], drop_depth_of=2)
    (scene,) = datasets.read_tum(seq_dir)
    seq = scene.sequences[0]
    assert len(seq) == 3 and seq.dropped == 1 and scene.notes
    assert [f.timestamp for f in seq.frames] == [100.0, 100.5, 101.5]
    for ref, T in zip(seq.frames, [poses[0], poses[1], poses[3]]):
        np.testing.assert_allclose(ref.T_world_from_camera, T, atol=1e-8)
    np.testing.assert_allclose(seq.frames[0].K, geometry.intrinsics(520.9, 521.0, 325.1, 249.7))
    assert seq.frames[2].depth_path.name == "101.510000.png"
    frame = seq[0]
    assert frame.depth[3, 3] == pytest.approx(1.0)
    assert frame.name == "100.000000"


def test_tum_depth_outside_window_is_dropped(tmp_path: Path):
    seq_dir = tmp_path / "fr1_room"
    write_tum(seq_dir, [10.0, 11.0], depth_dt=0.025)
    with pytest.raises(GripInputError, match="within 20 ms"):
        datasets.read_tum(seq_dir)


def test_tum_quaternion_order_is_xyzw(tmp_path: Path):
    seq_dir = tmp_path / "fr3_x"
    write_tum(seq_dir, [5.0])
    # rotation of 90 degrees about z written by hand: qx qy qz qw = 0 0 sin45 cos45
    s = np.sqrt(0.5)
    (seq_dir / "groundtruth.txt").write_text(f"# c\n5.000000 1 2 3 0 0 {s} {s}\n")
    T = datasets.read_tum(seq_dir)[0].sequences[0].frames[0].T_world_from_camera
    np.testing.assert_allclose(T[:3, :3], [[0, -1, 0], [1, 0, 0], [0, 0, 1]], atol=1e-9)
    np.testing.assert_allclose(T[:3, 3], [1, 2, 3])


def test_tum_intrinsics_by_name_and_override(tmp_path: Path):
    assert datasets.tum_intrinsics_from_name("rgbd_dataset_freiburg1_xyz")[0, 0] == 517.3
    assert datasets.tum_intrinsics_from_name("tum-fr3-cabinet")[1, 1] == 539.2
    assert datasets.tum_intrinsics_from_name("FR2-pioneer")[0, 2] == 325.1
    assert datasets.tum_intrinsics_from_name("frame-study") is None
    seq_dir = tmp_path / "my_sequence"
    write_tum(seq_dir, [1.0])
    with pytest.raises(GripInputError, match="fr1/fr2/fr3"):
        datasets.read_tum(seq_dir)
    K = geometry.intrinsics(100.0, 100.0, 3.5, 2.5)
    assert datasets.read_tum(tmp_path, K=K)[0].sequences[0].frames[0].K[0, 0] == 100.0


def test_tum_bad_groundtruth_names_the_file(tmp_path: Path):
    seq_dir = tmp_path / "fr3_bad"
    write_tum(seq_dir, [1.0])
    (seq_dir / "groundtruth.txt").write_text("1.0 0 0 0 0 0 1\n")
    with pytest.raises(GripInputError, match=r"groundtruth\.txt.*line 1"):
        datasets.read_tum(seq_dir)


def test_associate_timestamps():
    ref = np.array([3.0, 1.0, 2.0, 10.0])
    got = datasets.associate_timestamps(np.array([0.99, 2.015, 2.5, 9.99, 5.0]), ref, 0.02)
    assert got.tolist() == [1, 2, -1, 3, -1]


# ----------------------------------------------------------------------------- RGB-D Scenes V2
def write_rgbdv2(root: Path, scene_numbers: list[int], n_frames: int = 3) -> dict[int, list[np.ndarray]]:
    """The documented layout from synthetic arrays: imgs/scene_XX/NNNNN-{color,depth}.png, pc/XX.pose."""
    import cv2

    out = {}
    (root / "pc").mkdir(parents=True)
    for s in scene_numbers:
        d = root / "imgs" / f"scene_{s:02d}"
        d.mkdir(parents=True)
        lines, poses = [], []
        for n in range(n_frames):
            io.write_image(d / f"{n:05d}-color.png", _rgb(6, 8, n))
            cv2.imwrite(str(d / f"{n:05d}-depth.png"), np.full((6, 8), 1500 + n, dtype=np.uint16))
            T = pose(0.1 * n + s, (n, 2.0 * n, -1.0))
            poses.append(T)
            a, b, c, e = geometry.matrix_to_quaternion(T[:3, :3])
            lines.append(" ".join(f"{v:.10f}" for v in (a, b, c, e, *T[:3, 3])))
        (root / "pc" / f"{s:02d}.pose").write_text("\n".join(lines) + "\n")
        out[s] = poses
    return out


def test_rgbdv2_layout_from_documentation(tmp_path: Path):
    poses = write_rgbdv2(tmp_path, [1, 11])
    scenes = datasets.read_rgbdv2(tmp_path)
    assert [s.name for s in scenes] == ["scene_01", "scene_11"]
    seq = scenes[1].sequences[0]
    assert [f.name for f in seq.frames] == ["00000", "00001", "00002"]
    for ref, T in zip(seq.frames, poses[11]):
        np.testing.assert_allclose(ref.T_world_from_camera, T, atol=1e-9)
    np.testing.assert_array_equal(seq.frames[0].K, geometry.K_RGBDV2)
    assert seq[2].depth[0, 0] == pytest.approx(1.502)


def test_rgbdv2_quaternion_real_part_first(tmp_path: Path):
    write_rgbdv2(tmp_path, [2], n_frames=1)
    s = np.sqrt(0.5)
    (tmp_path / "pc" / "02.pose").write_text(f"{s} {s} 0 0 0.5 0.25 2\n")  # 90 degrees about x
    T = datasets.read_rgbdv2(tmp_path)[0].sequences[0].frames[0].T_world_from_camera
    np.testing.assert_allclose(T[:3, :3], [[1, 0, 0], [0, 0, -1], [0, 1, 0]], atol=1e-9)
    np.testing.assert_allclose(T[:3, 3], [0.5, 0.25, 2.0])


def test_rgbdv2_errors(tmp_path: Path):
    write_rgbdv2(tmp_path, [3], n_frames=3)
    (tmp_path / "pc" / "03.pose").write_text("1 0 0 0 0 0 0\n")
    with pytest.raises(GripInputError, match=r"03\.pose.*1 poses"):
        datasets.read_rgbdv2(tmp_path)
    (tmp_path / "pc" / "03.pose").write_text("1 0 0 0 0 0\n")
    with pytest.raises(GripInputError, match=r"03\.pose.*line 1"):
        datasets.read_rgbdv2(tmp_path)
    (tmp_path / "pc" / "03.pose").unlink()
    with pytest.raises(GripInputError, match=r"03\.pose"):
        datasets.read_rgbdv2(tmp_path)
    with pytest.raises(GripInputError, match="imgs"):
        datasets.read_rgbdv2(tmp_path / "pc")


def test_open_dataset_dispatch(tmp_path: Path):
    with pytest.raises(GripInputError, match="unknown dataset format"):
        datasets.open_dataset("kitti", tmp_path)


# ----------------------------------------------------------------------------- real data
def test_real_fixture_sun3d():
    (scene,) = datasets.read_7scenes(FIXTURES / "sun3d-studyroom")
    seq = scene.sequences[0]
    assert scene.name == "sun3d-studyroom" and len(seq) == 3
    np.testing.assert_allclose(seq.frames[0].K, geometry.intrinsics(570.342205, 570.342205, 320.0, 240.0))
    frame = seq[0]
    assert frame.color.shape == (480, 640, 3) and frame.depth.shape == (480, 640)
    valid = frame.depth[frame.depth > 0]
    assert 0.5 < np.median(valid) < 6.0 and valid.max() <= 6.0
    # poses are camera-to-world: consecutive frames land on each other in world coordinates
    assert median_nn_distance(seq.frames[0], seq.frames[2]) < 0.03


def test_real_fixture_tum():
    (scene,) = datasets.read_tum(FIXTURES / "tum-fr3-cabinet")
    seq = scene.sequences[0]
    assert len(seq) == 2 and seq.dropped == 0
    np.testing.assert_allclose(seq.frames[0].K, geometry.intrinsics(*datasets.TUM_INTRINSICS["fr3"]))
    frame = seq[1]
    assert frame.color.shape == (480, 640, 3)
    assert 0.3 < np.median(frame.depth[frame.depth > 0]) < 4.0
    assert median_nn_distance(seq.frames[0], seq.frames[1]) < 0.03
    # the inverse convention would not line up
    wrong = datasets.FrameRef(
        **{
            **seq.frames[1].__dict__,
            "T_world_from_camera": geometry.invert_pose(seq.frames[1].T_world_from_camera),
        }
    )
    assert median_nn_distance(seq.frames[0], wrong) > 0.2


def test_real_shared_data_sun3d():
    root = need_real_data() / "sun3d-studyroom"
    (scene,) = datasets.read_7scenes(root)
    assert [s.name for s in scene.sequences] == ["seq-01", "seq-02"]
    assert [len(s) for s in scene.sequences] == [50, 50]
    assert scene.sequences[1].frames[0].name == "frame-003160"
    seq = scene.sequences[0]
    for a, b in ((0, 5), (20, 30)):
        assert median_nn_distance(seq.frames[a], seq.frames[b]) < 0.03


def test_real_shared_data_tum():
    root = need_real_data() / "tum-fr3-cabinet-keyframes"
    (scene,) = datasets.read_tum(root)
    seq = scene.sequences[0]
    assert len(seq) == 58 and seq.dropped == 0
    assert seq.frames[0].K[0, 0] == 535.4
    assert np.all(np.diff([f.timestamp for f in seq.frames]) > 0)
    assert median_nn_distance(seq.frames[32], seq.frames[33]) < 0.03
