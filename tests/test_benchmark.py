"""`grip data prepare` (benchmark builder), fusion and overlap, on ray-cast synthetic rooms and real data."""

from __future__ import annotations

import json
import os
from pathlib import Path

import cv2
import numpy as np
import pytest

from grip import geometry, io
from grip.cli import main as cli_main
from grip.data import benchmark, datasets, fusion
from grip.errors import GripInputError

FIXTURES = Path(__file__).parent / "fixtures" / "real"
REQUIRED = ("scene", "image", "depth", "cloud", "K", "T_camera_from_cloud", "overlap")

# small camera for fast synthetic scenes: 160x120
K_SMALL = geometry.intrinsics(120.0, 120.0, 79.5, 59.5)
H, W = 120, 160
ROOM = np.array([[-2.0, 2.0], [-1.3, 1.3], [-2.5, 2.5]])  # x, y (down), z extents of the room, metres
BOX = np.array([[0.2, 0.9], [0.4, 1.3], [0.8, 1.6]])  # a crate standing on the floor (y = 1.3)


def real_data_root() -> Path | None:
    env = os.environ.get("GRIP_REAL_DATA")
    for cand in ([Path(env)] if env else []) + [
        Path(__file__).resolve().parents[2] / "shared" / "data" / "real"
    ]:
        if cand.is_dir():
            return cand
    return None


# ----------------------------------------------------------------------------- analytic renderer
def render_room(T_world_from_camera: np.ndarray, K: np.ndarray = K_SMALL, hw: tuple[int, int] = (H, W)):
    """Ray-cast a closed box room with a crate inside: -> (rgb (H,W,3) uint8, depth (H,W) metres)."""
    h, w = hw
    v, u = np.mgrid[0:h, 0:w].astype(np.float64)
    rays = np.stack([(u - K[0, 2]) / K[0, 0], (v - K[1, 2]) / K[1, 1], np.ones_like(u)], -1).reshape(-1, 3)
    R, o = T_world_from_camera[:3, :3], T_world_from_camera[:3, 3]
    d = rays @ R.T  # world directions with camera-z component 1, so the hit distance t is the depth
    with np.errstate(divide="ignore", invalid="ignore"):
        t_room = np.where(d > 0, (ROOM[:, 1] - o) / d, np.where(d < 0, (ROOM[:, 0] - o) / d, np.inf)).min(1)
        t1, t2 = (BOX[:, 0] - o) / d, (BOX[:, 1] - o) / d
    t_near = np.nanmax(np.minimum(t1, t2), axis=1)
    t_far = np.nanmin(np.maximum(t1, t2), axis=1)
    hit_box = (t_near <= t_far) & (t_near > 0) & (t_near < t_room)
    t = np.where(hit_box, t_near, t_room)
    P = o + t[:, None] * d
    checker = (np.floor(P / 0.2).astype(np.int64).sum(1) % 2).astype(np.float64)
    base = np.where(hit_box[:, None], [200.0, 80.0, 40.0], [90.0, 140.0, 210.0])
    rgb = np.clip(base * (0.55 + 0.45 * checker[:, None]) + 20 * np.sin(P * 7.0), 0, 255).astype(np.uint8)
    return rgb.reshape(h, w, 3), t.reshape(h, w)


def trajectory_pose(i: int, yaw0: float, start: tuple[float, float, float]) -> np.ndarray:
    R = geometry.axis_angle_to_matrix([0.0, yaw0 + 0.008 * i, 0.0]) @ geometry.axis_angle_to_matrix(
        [0.1, 0, 0]
    )
    t = np.array(start) + np.array([0.006 * i, 0.02 * np.sin(i / 8.0), 0.004 * i])
    return geometry.make_pose(R, t)


def write_sequence(seq_dir: Path, n_frames: int, yaw0: float, start: tuple[float, float, float]) -> None:
    seq_dir.mkdir(parents=True, exist_ok=True)
    for i in range(n_frames):
        T = trajectory_pose(i, yaw0, start)
        rgb, depth = render_room(T)
        io.write_image(seq_dir / f"frame-{i:06d}.color.png", rgb)
        io.write_depth(seq_dir / f"frame-{i:06d}.depth.png", depth)
        np.savetxt(seq_dir / f"frame-{i:06d}.pose.txt", T)


def make_synthetic_7scenes(root: Path) -> Path:
    """Scene 'alpha': 3 sequences x 50 frames (train 1, 2; test 3); scene 'beta': 2 x 25 (train 1; test 2)."""
    for name, seqs, n, train, test in (
        ("alpha", 3, 50, "sequence1\nsequence2\n", "sequence3\n"),
        ("beta", 2, 25, "sequence1\n", "sequence2\n"),
    ):
        scene = root / name
        for s in range(1, seqs + 1):
            write_sequence(scene / f"seq-{s:02d}", n, yaw0=0.15 * s, start=(-0.4 + 0.1 * s, 0.0, -0.6))
        (scene / "TrainSplit.txt").write_text(train)
        (scene / "TestSplit.txt").write_text(test)
        np.savetxt(scene / "camera-intrinsics.txt", K_SMALL)
    return root


@pytest.fixture(scope="module")
def synth_root(tmp_path_factory) -> Path:
    return make_synthetic_7scenes(tmp_path_factory.mktemp("synth7"))


@pytest.fixture(scope="module")
def synth_bench(synth_root: Path, tmp_path_factory) -> tuple[Path, dict]:
    out = tmp_path_factory.mktemp("bench") / "b"
    summary = benchmark.prepare_benchmark("7scenes", synth_root, out, progress=False)
    return out, summary


def all_pairs(bench: Path) -> dict[str, list[benchmark.Pair]]:
    return {s: benchmark.load_pairs(bench, s) for s in benchmark.SPLITS}


def perturb(T: np.ndarray, deg: float, metres: float) -> np.ndarray:
    axis = np.array([0.6, 0.8, 0.0])
    return geometry.make_pose(geometry.axis_angle_to_matrix(np.radians(deg) * axis), [metres, 0.0, 0.0]) @ T


# ----------------------------------------------------------------------------- fusion
def test_voxel_average_by_hand():
    pts = np.array([[0.01, 0.01, 0.01], [0.02, 0.0, 0.0], [0.03, 0.0, 0.0], [-0.01, 0.0, 0.0]])
    out = fusion.voxel_average(pts, 0.025)
    # voxels: x index -1 -> (-0.01, 0, 0); x index 0 -> mean of the first two; x index 1 -> (0.03, 0, 0)
    np.testing.assert_allclose(out, [[-0.01, 0, 0], [0.015, 0.005, 0.005], [0.03, 0, 0]])


def test_voxel_average_is_order_independent_and_batching_equals_global():
    rng = np.random.default_rng(0)
    pts = rng.uniform(-1, 1, size=(5000, 3))
    ref = fusion.voxel_average(pts, 0.1)
    np.testing.assert_allclose(fusion.voxel_average(pts[rng.permutation(len(pts))], 0.1), ref, atol=1e-12)
    acc = fusion.VoxelAccumulator(0.1)
    for chunk in np.array_split(pts, 7):
        acc.add(chunk)
    np.testing.assert_allclose(acc.points(), ref, atol=1e-12)
    keys = fusion.voxel_keys(ref, 0.1)
    assert np.all(np.diff(keys) > 0)  # one point per voxel, sorted by key
    with pytest.raises(GripInputError):
        fusion.voxel_keys(np.array([[1e6, 0.0, 0.0]]), 0.01)


def test_fuse_frames_is_in_first_camera_frame():
    T0 = trajectory_pose(0, 0.3, (0.0, 0.0, 0.0))
    T1 = trajectory_pose(10, 0.3, (0.0, 0.0, 0.0))

    class Ref:
        def __init__(self, T):
            self.T_world_from_camera, self.K = T, K_SMALL
            self._d = render_room(T)[1].astype(np.float32)

        def read_depth(self):
            return self._d

    pts, T_w = fusion.fuse_frames([Ref(T0), Ref(T1)], 0.025)
    np.testing.assert_array_equal(T_w, T0)
    assert pts.dtype == np.float32 and pts.shape[1] == 3
    err, bias, n = fusion.projection_depth_error(pts, np.eye(4), K_SMALL, Ref(T0).read_depth())
    assert n > 1000 and err < 0.01 and abs(bias) < 0.005


def test_overlap_ratio_by_hand():
    depth = np.zeros((4, 4), dtype=np.float32)
    depth[0, 0] = depth[0, 1] = depth[1, 0] = depth[1, 1] = 2.0
    K = geometry.intrinsics(2.0, 2.0, 0.0, 0.0)
    pix_pts, _ = geometry.backproject_depth(depth, K)
    cloud = pix_pts[:3] + np.array([0.0, 0.0, 0.03])  # 3 of 4 pixels within 3.75 cm
    cloud[2, 2] += 0.02  # now 5 cm away: outside
    assert fusion.overlap_ratio(depth, K, np.eye(4), cloud) == pytest.approx(0.5)
    T = geometry.make_pose(geometry.axis_angle_to_matrix([0, 0.3, 0]), [1.0, 0.0, 0.0])
    moved = geometry.transform_points(geometry.invert_pose(T), cloud)  # same geometry, other cloud frame
    assert fusion.overlap_ratio(depth, K, T, moved) == pytest.approx(0.5)
    assert fusion.overlap_ratio(np.zeros((4, 4), np.float32), K, np.eye(4), cloud) == 0.0


# ----------------------------------------------------------------------------- the builder on synthetic rooms
def test_layout_and_jsonl_fields(synth_bench):
    bench, summary = synth_bench
    for split in benchmark.SPLITS:
        rows = [json.loads(x) for x in (bench / "metadata" / f"{split}.jsonl").read_text().splitlines()]
        assert rows, split
        for r in rows:
            assert all(k in r for k in REQUIRED)
            for key in ("image", "depth", "cloud"):
                assert not Path(r[key]).is_absolute() and (bench / r[key]).is_file()
            assert np.asarray(r["K"]).shape == (3, 3) and np.asarray(r["T_camera_from_cloud"]).shape == (4, 4)
            assert r["cloud"].startswith(f"fragments/{r['scene']}/{r['cloud_sequence']}_")
        assert summary["splits"][split]["pairs"] == len(rows)
    frag = np.load(bench / "fragments" / "alpha" / "seq-01_000025.npy", allow_pickle=False)
    assert frag.dtype == np.float32 and frag.ndim == 2 and frag.shape[1] == 3 and len(frag) > 1000
    assert json.loads((bench / "summary.json").read_text()) == summary


def test_splits_follow_split_files(synth_bench):
    bench, summary = synth_bench
    pairs = all_pairs(bench)
    expect = {
        "train": {("alpha", "seq-01"), ("beta", "seq-01")},
        "val": {("alpha", "seq-02")},
        "test": {("alpha", "seq-03"), ("beta", "seq-02")},
    }
    for split, allowed in expect.items():
        seen = {(p.scene, p.extra["sequence"]) for p in pairs[split]}
        seen |= {(p.scene, p.extra["cloud_sequence"]) for p in pairs[split]}
        assert seen <= allowed and {s for s, _ in seen} == {s for s, _ in allowed}, split
    # 50-frame sequences give 2 fragments and 2 images each; 25-frame ones 1 and 1
    assert summary["splits"]["train"]["fragments"] == 3 and summary["splits"]["val"]["fragments"] == 2


def test_every_pair_lands_on_its_image_depth(synth_bench):
    bench, _ = synth_bench
    for split, pairs in all_pairs(bench).items():
        for p in pairs:
            cloud, depth = p.read_cloud(), p.read_depth()
            err, bias, n = fusion.projection_depth_error(cloud, p.T_camera_from_cloud, p.K, depth)
            assert n > 500 and err < 0.01 and abs(bias) < 0.005, (split, p.image.name, p.cloud.name, err)
            assert p.extra["depth_error"] == pytest.approx(err, abs=1e-5)
            wrong, _, _ = fusion.projection_depth_error(
                cloud, perturb(p.T_camera_from_cloud, 2.0, 0.03), p.K, depth
            )
            assert wrong > 2 * err + 0.01


def test_stored_overlap_is_the_protocol_overlap(synth_bench):
    bench, summary = synth_bench
    thr = summary["settings"]["min_overlap"]
    assert thr == 0.5
    for pairs in all_pairs(bench).values():
        for p in pairs:
            ov = fusion.overlap_ratio(p.read_depth(), p.K, p.T_camera_from_cloud, p.read_cloud())
            assert p.overlap == pytest.approx(ov, abs=1e-6)
            assert p.overlap >= thr


def _fragment_start_pair(bench: Path) -> benchmark.Pair:
    """The pair whose image is the first frame of its own fragment (T = I in a first-camera benchmark)."""
    return next(
        q
        for q in benchmark.load_pairs(bench, "train")
        if q.extra["image_frame"] == "frame-000025"
        and q.cloud.name == "seq-01_000025.npy"
        and q.extra["sequence"] == "seq-01"
        and q.scene == "alpha"
    )


def test_fragments_are_stored_in_the_world_frame_with_a_random_offset(synth_bench, synth_root):
    bench, summary = synth_bench
    p = _fragment_start_pair(bench)
    assert p.extra["cloud_frames"] == ["frame-000025", "frame-000049"]
    # the pose does not leak: not the identity, and the stored points are the world points shifted by 1-3 m
    T_world_from_cam = io.read_pose(synth_root / "alpha" / "seq-01" / "frame-000025.pose.txt")
    T_world_from_cloud = T_world_from_cam @ p.T_camera_from_cloud
    np.testing.assert_allclose(T_world_from_cloud[:3, :3], np.eye(3), atol=1e-9)
    assert 1.0 - 1e-9 <= np.linalg.norm(T_world_from_cloud[:3, 3]) <= 3.0 + 1e-9
    assert summary["settings"]["fragment_frame"] == "world"
    for split in benchmark.SPLITS:
        assert summary["splits"][split]["identity_rr"] == 0.0
    # the copied image is the source image; depth re-encoded in mm equals the source depth
    src = synth_root / "alpha" / "seq-01"
    np.testing.assert_array_equal(p.read_image(), io.read_image(src / "frame-000025.color.png"))
    np.testing.assert_array_equal(p.read_depth(), io.read_depth(src / "frame-000025.depth.png"))


def test_first_camera_frame_leaks_the_identity_and_the_summary_says_so(synth_root, synth_bench, tmp_path):
    bench, _ = synth_bench
    out = tmp_path / "fc"
    summary = benchmark.prepare_benchmark(
        "7scenes", synth_root, out, fragment_frame="first-camera", progress=False
    )
    np.testing.assert_allclose(_fragment_start_pair(out).T_camera_from_cloud, np.eye(4), atol=1e-9)
    assert summary["splits"]["train"]["identity_rr"] > 0.0
    # the same pairs and overlaps as the world-frame benchmark: only the frame differs
    for split in benchmark.SPLITS:
        a = [(q.image.name, q.cloud.name, q.overlap) for q in benchmark.load_pairs(bench, split)]
        b = [(q.image.name, q.cloud.name, q.overlap) for q in benchmark.load_pairs(out, split)]
        assert a == b
    with pytest.raises(GripInputError, match="fragment_frame"):
        benchmark.prepare_benchmark("7scenes", synth_root, tmp_path / "x", fragment_frame="camera")


def test_prefilter_keeps_the_same_pairs(synth_root, synth_bench, tmp_path):
    bench, _ = synth_bench
    benchmark.prepare_benchmark("7scenes", synth_root, tmp_path / "b", prefilter=False, progress=False)
    for split in benchmark.SPLITS:
        a = [(p.image.name, p.cloud.name, p.overlap) for p in benchmark.load_pairs(bench, split)]
        b = [(p.image.name, p.cloud.name, p.overlap) for p in benchmark.load_pairs(tmp_path / "b", split)]
        assert a == b
    # deterministic: the fragments are byte-identical
    for f in (bench / "fragments").rglob("*.npy"):
        assert f.read_bytes() == (tmp_path / "b" / f.relative_to(bench)).read_bytes()


def test_min_overlap_and_max_points(synth_root, synth_bench, tmp_path):
    bench, _ = synth_bench
    benchmark.prepare_benchmark(
        "7scenes",
        synth_root / "alpha",
        tmp_path / "b",
        min_overlap=0.8,
        max_points=300,
        seed=3,
        progress=False,
    )
    strict = benchmark.load_pairs(tmp_path / "b", "train")
    loose = [p for p in benchmark.load_pairs(bench, "train") if p.scene == "alpha"]
    assert {p.image.name + p.cloud.name for p in strict} < {p.image.name + p.cloud.name for p in loose}
    assert all(p.overlap >= 0.8 for p in strict)
    frag = np.load(tmp_path / "b" / "fragments" / "alpha" / "seq-01_000000.npy")
    full = np.load(bench / "fragments" / "alpha" / "seq-01_000000.npy")
    assert frag.shape == (300, 3)
    # a subset of the full fragment (the two seeds store it under other random offsets: compare both in the
    # fragment's first-camera frame)
    for name, kw in (("b-fc", {"max_points": 300, "seed": 3}), ("full-fc", {})):
        benchmark.prepare_benchmark(
            "7scenes",
            synth_root / "alpha",
            tmp_path / name,
            fragment_frame="first-camera",
            progress=False,
            **kw,
        )
    frag = np.load(tmp_path / "b-fc" / "fragments" / "alpha" / "seq-01_000000.npy")
    full = np.load(tmp_path / "full-fc" / "fragments" / "alpha" / "seq-01_000000.npy")
    assert (full[:, None, :] == frag[None, :, :]).all(-1).any(0).all()
    benchmark.prepare_benchmark(
        "7scenes",
        synth_root / "alpha",
        tmp_path / "c",
        min_overlap=0.8,
        max_points=300,
        seed=3,
        progress=False,
    )
    # deterministic for a seed (subset and offset)
    np.testing.assert_array_equal(
        np.load(tmp_path / "c" / "fragments" / "alpha" / "seq-01_000000.npy"),
        np.load(tmp_path / "b" / "fragments" / "alpha" / "seq-01_000000.npy"),
    )


def test_cli_prints_summary_and_refuses_to_overwrite(synth_root, tmp_path, capsys):
    argv = [
        "data",
        "prepare",
        "--format",
        "7scenes",
        "--root",
        str(synth_root / "beta"),
        "--out",
        str(tmp_path / "b"),
        "--no-progress",
        "--workers",
        "1",
        "--no-val",
    ]
    assert cli_main(argv) == 0
    out = capsys.readouterr().out
    summary = json.loads((tmp_path / "b" / "summary.json").read_text())
    n_test = summary["splits"]["test"]["pairs"]
    assert (
        n_test > 0 and "test   (all)" in out and "beta" in out and "overlap histogram" in out and "#" in out
    )
    assert len((tmp_path / "b" / "metadata" / "test.jsonl").read_text().splitlines()) == n_test
    assert cli_main(argv) == 2
    assert "--overwrite" in capsys.readouterr().err
    assert cli_main(argv + ["--overwrite"]) == 0


def test_split_by_all_and_short_sequences(synth_root, tmp_path):
    summary = benchmark.prepare_benchmark(
        "7scenes",
        synth_root / "beta",
        tmp_path / "b",
        split_by="all",
        all_split="train",
        frames_per_fragment=30,
        progress=False,
    )
    assert summary["splits"]["train"]["pairs"] == 0 and summary["splits"]["train"]["fragments"] == 0
    assert any("shorter than 30" in n for n in summary["notes"])
    write_sequence(tmp_path / "gamma" / "seq-01", 2, 0.0, (0.0, 0.0, 0.0))  # a scene without split files
    with pytest.raises(GripInputError, match=r"gamma.*TrainSplit\.txt"):
        benchmark.prepare_benchmark(
            "7scenes", tmp_path / "gamma", tmp_path / "c", split_by="files", progress=False
        )
    auto = benchmark.prepare_benchmark(
        "7scenes", tmp_path / "gamma", tmp_path / "d", frames_per_fragment=1, progress=False
    )
    assert any("no TrainSplit.txt/TestSplit.txt" in n for n in auto["notes"])
    assert auto["splits"]["test"]["pairs"] > 0 and auto["splits"]["train"]["pairs"] == 0


def test_load_pairs_errors(synth_bench, tmp_path):
    bench, _ = synth_bench
    with pytest.raises(GripInputError, match="available"):
        benchmark.load_pairs(bench, "validation")
    (tmp_path / "metadata").mkdir()
    line = (bench / "metadata" / "train.jsonl").read_text().splitlines()[0]
    (tmp_path / "metadata" / "train.jsonl").write_text(line + "\n{not json\n")
    with pytest.raises(GripInputError, match=r"train\.jsonl:2"):
        benchmark.load_pairs(tmp_path, "train")
    bad = json.loads(line)
    del bad["K"]
    (tmp_path / "metadata" / "train.jsonl").write_text(json.dumps(bad) + "\n")
    with pytest.raises(GripInputError, match="missing keys"):
        benchmark.load_pairs(tmp_path, "train")
    bad = json.loads(line)
    bad["image"] = str(bench / bad["image"])  # absolute paths are kept as they are
    (tmp_path / "metadata" / "train.jsonl").write_text(json.dumps(bad) + "\n")
    assert benchmark.load_pairs(tmp_path, "train")[0].image == bench / json.loads(line)["image"]


# ----------------------------------------------------------------------------- other layouts
def write_rgbdv2_scene(root: Path, number: int, n_frames: int) -> None:
    d = root / "imgs" / f"scene_{number:02d}"
    d.mkdir(parents=True)
    (root / "pc").mkdir(exist_ok=True)
    lines = []
    for i in range(n_frames):
        T = trajectory_pose(i, 0.1 * number, (0.0, 0.0, -0.5))
        rgb, depth = render_room(T)
        io.write_image(d / f"{i:05d}-color.png", rgb)
        io.write_depth(d / f"{i:05d}-depth.png", depth)
        w, x, y, z = geometry.matrix_to_quaternion(T[:3, :3])
        lines.append(" ".join(f"{v:.12f}" for v in (w, x, y, z, *T[:3, 3])))
    (root / "pc" / f"{number:02d}.pose").write_text("\n".join(lines) + "\n")


def test_rgbdv2_benchmark_split_by_scene(tmp_path):
    for n in (1, 9, 12, 15):
        write_rgbdv2_scene(tmp_path / "v2", n, 10)
    summary = benchmark.prepare_benchmark(
        "rgbdv2", tmp_path / "v2", tmp_path / "b", frames_per_fragment=5, K=K_SMALL, progress=False
    )
    assert summary["settings"]["min_overlap"] == 0.3
    assert summary["splits"]["train"]["scenes"].keys() == {"scene_01"}
    assert summary["splits"]["val"]["scenes"].keys() == {"scene_09"}
    assert summary["splits"]["test"]["scenes"].keys() == {"scene_12"}
    assert any("scene_15" in n and "skipped" in n for n in summary["notes"])
    for split, pairs in all_pairs(tmp_path / "b").items():
        for p in pairs:
            err, _, _ = fusion.projection_depth_error(
                p.read_cloud(), p.T_camera_from_cloud, p.K, p.read_depth()
            )
            assert err < 0.01, (split, p.image.name)
    custom = benchmark.prepare_benchmark(
        "rgbdv2",
        tmp_path / "v2",
        tmp_path / "c",
        frames_per_fragment=5,
        K=K_SMALL,
        scene_lists={"train": "1,9", "test": "scene_15"},
        progress=False,
    )
    assert set(custom["splits"]["train"]["scenes"]) == {"scene_01", "scene_09"}
    assert set(custom["splits"]["test"]["scenes"]) == {"scene_15"}


def _write_tum(seq: Path, indices: list[int]) -> None:
    """A TUM-layout sequence of the rendered room at trajectory steps ``indices`` (timestamps 1000 + 0.1 i;
    depth 4 ms later, ground truth jittered by 2 ms: nearest-timestamp association)."""
    (seq / "rgb").mkdir(parents=True)
    (seq / "depth").mkdir()
    rgb, dep, gt = ["# rgb"], ["# depth"], ["# timestamp tx ty tz qx qy qz qw"]
    for k, i in enumerate(indices):
        T = trajectory_pose(i, 0.2, (0.0, 0.0, -0.5))
        img, depth = render_room(T)
        t = 1000.0 + 0.1 * i
        io.write_image(seq / "rgb" / f"{t:.6f}.png", img)
        cv2.imwrite(str(seq / "depth" / f"{t + 0.004:.6f}.png"), np.rint(depth * 5000).astype(np.uint16))
        rgb.append(f"{t:.6f} rgb/{t:.6f}.png")
        dep.append(f"{t + 0.004:.6f} depth/{t + 0.004:.6f}.png")
        w, x, y, z = geometry.matrix_to_quaternion(T[:3, :3])
        gt.append(f"{t - 0.002 * (k % 2):.6f} " + " ".join(f"{v:.10f}" for v in (*T[:3, 3], x, y, z, w)))
    for name, lines in (("rgb", rgb), ("depth", dep), ("groundtruth", gt)):
        (seq / f"{name}.txt").write_text("\n".join(lines) + "\n")


def test_time_split_cuts_each_sequence_in_time_order(tmp_path):
    """--split-by time: one sequence gives train pairs from its first 60 % of frames, val from the next 20 %,
    test from the rest; no pair mixes the parts."""
    seq = tmp_path / "fr1_synthetic"
    _write_tum(seq, list(range(20)))
    summary = benchmark.prepare_benchmark("tum", seq, tmp_path / "b", frames_per_fragment=2, K=K_SMALL,
                                          split_by="time", time_split=(0.6, 0.2), image_stride=1,
                                          progress=False)  # fmt: skip
    assert summary["settings"]["time_split"] == [0.6, 0.2]
    bounds = {"train": (0, 12), "val": (12, 16), "test": (16, 20)}
    stamps = sorted(p.name for p in (seq / "rgb").iterdir())
    for split, (lo, hi) in bounds.items():
        pairs = benchmark.load_pairs(tmp_path / "b", split)
        assert pairs, split
        for p in pairs:
            frames = [p.extra["image_frame"], *p.extra["cloud_frames"]]
            assert all(lo <= stamps.index(f + ".png") < hi for f in frames), (split, frames)
    with pytest.raises(GripInputError, match="time_split"):
        benchmark.prepare_benchmark("tum", seq, tmp_path / "c", split_by="time", time_split=(0.9, 0.2))


def test_tum_keyframes_with_gaps(tmp_path):
    seq = tmp_path / "fr3_synthetic"
    _write_tum(seq, [0, 3, 4, 9, 12, 13, 20, 22])  # non-consecutive keyframes of one trajectory
    summary = benchmark.prepare_benchmark(
        "tum", seq, tmp_path / "b", frames_per_fragment=3, K=K_SMALL, progress=False
    )
    assert summary["splits"]["test"]["fragments"] == 2  # 8 keyframes -> 2 runs of 3 (the last 2 dropped)
    pairs = benchmark.load_pairs(tmp_path / "b", "test")
    assert len(pairs) >= 3
    for p in pairs:
        cloud, depth = p.read_cloud(), p.read_depth()
        err, _, _ = fusion.projection_depth_error(cloud, p.T_camera_from_cloud, p.K, depth)
        assert err < 0.01
        # the stored depth is in mm (TUM's 1/5000 m rounded); overlap recomputes exactly from BENCH's files
        assert p.overlap == pytest.approx(
            fusion.overlap_ratio(depth, p.K, p.T_camera_from_cloud, cloud), abs=1e-6
        )
        assert p.extra["depth_error"] == pytest.approx(err, abs=1e-5)


# ----------------------------------------------------------------------------- real data
def test_real_fixture_sun3d_held_out_frame(tmp_path):
    """Fragment of frames 935-936, image 937 (not in the fragment): the projection lands on its depth."""
    benchmark.prepare_benchmark(
        "7scenes",
        FIXTURES / "sun3d-studyroom",
        tmp_path / "b",
        frames_per_fragment=2,
        image_stride=1,
        progress=False,
    )
    pairs = benchmark.load_pairs(tmp_path / "b", "test")
    assert {p.extra["image_frame"] for p in pairs} == {"frame-000935", "frame-000936", "frame-000937"}
    held_out = next(p for p in pairs if p.extra["image_frame"] == "frame-000937")
    assert held_out.overlap > 0.9
    cloud, depth = held_out.read_cloud(), held_out.read_depth()
    err, bias, _ = fusion.projection_depth_error(cloud, held_out.T_camera_from_cloud, held_out.K, depth)
    assert err < 0.03 and abs(bias) < 0.01
    wrong, _, _ = fusion.projection_depth_error(
        cloud, perturb(held_out.T_camera_from_cloud, 2, 0.03), held_out.K, depth
    )
    assert wrong > err + 0.02


def test_real_fixture_tum_pair(tmp_path):
    benchmark.prepare_benchmark(
        "tum", FIXTURES / "tum-fr3-cabinet", tmp_path / "b", frames_per_fragment=1, progress=False
    )
    pairs = benchmark.load_pairs(tmp_path / "b", "test")
    cross = [p for p in pairs if p.extra["cloud_frames"][0] != p.extra["image_frame"]]
    assert len(cross) == 2
    for p in cross:
        cloud, depth = p.read_cloud(), p.read_depth()
        err, bias, _ = fusion.projection_depth_error(cloud, p.T_camera_from_cloud, p.K, depth)
        assert err < 0.03 and abs(bias) < 0.01
        wrong, _, _ = fusion.projection_depth_error(
            cloud, perturb(p.T_camera_from_cloud, 2, 0.03), p.K, depth
        )
        assert wrong > err + 0.02


@pytest.mark.slow
@pytest.mark.parametrize(
    "name, fmt, fpf", [("sun3d-studyroom", "7scenes", 25), ("tum-fr3-cabinet-keyframes", "tum", 10)]
)
def test_real_shared_data_benchmark(tmp_path, name, fmt, fpf):
    root = real_data_root()
    if root is None:
        pytest.skip("shared real data not found (set GRIP_REAL_DATA or place it at ../shared/data/real)")
    summary = benchmark.prepare_benchmark(
        fmt, root / name, tmp_path / "b", frames_per_fragment=fpf, progress=False
    )
    pairs = benchmark.load_pairs(tmp_path / "b", "test")
    assert len(pairs) == summary["splits"]["test"]["pairs"] >= 10
    errs = []
    for p in pairs:
        cloud, depth = p.read_cloud(), p.read_depth()
        err, _, _ = fusion.projection_depth_error(cloud, p.T_camera_from_cloud, p.K, depth)
        errs.append(err)
        if (
            p.overlap >= 0.9
        ):  # well-overlapping pairs: the ground-truth pose beats a 2 deg / 3 cm perturbation
            wrong, _, _ = fusion.projection_depth_error(
                cloud, perturb(p.T_camera_from_cloud, 2, 0.03), p.K, depth
            )
            assert wrong > err, p.image.name
    # real sensor noise at 2-4 m and the datasets' own pose error set the floor (docs/data.md)
    assert np.median(errs) < 0.05


def test_open_dataset_reports_unknown_format(tmp_path):
    with pytest.raises(GripInputError):
        benchmark.prepare_benchmark("kitti", tmp_path, tmp_path / "b", progress=False)
    assert datasets.FORMATS == ("7scenes", "tum", "rgbdv2")
