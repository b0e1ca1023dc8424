"""``grip register --checkpoint`` end to end on a toy pair with tiny random checkpoints: stage 1, stage 2
(from stage 1's T0 and from --initial-pose), the response JSON (DESIGN §5, HTTP schema), --json / --viz, one
bad input per kind (exit 2, ``grip register: error: <file> [<field>]: <problem>``)."""

import json

import numpy as np
import pytest

torch = pytest.importorskip("torch")

from grip import geometry, io  # noqa: E402
from grip.cli import main  # noqa: E402

pytestmark = [pytest.mark.torch, pytest.mark.usefixtures("one_torch_thread")]

RESPONSE_KEYS = {"success", "pose", "num_correspondences", "num_inliers", "inlier_ratio", "stage1",
                 "timings_ms", "model"}  # fmt: skip
# DESIGN §5's timing keys, plus stage 1's matching and PnP and the final matching apart
TIMING_KEYS = {"decode", "preprocess", "stage1", "splat", "stage2", "pose", "total", "stage1_matching",
               "stage1_pose", "matching"}  # fmt: skip


def _fx(K):
    return f"{K[0, 0]},{K[1, 1]},{K[0, 2]},{K[1, 2]}"


def _register(capsys, *args):
    capsys.readouterr()
    rc = main(["register", *map(str, args)])
    out, err = capsys.readouterr()
    return rc, (json.loads(out) if rc == 0 else None), err


def _check_response(printed, full, stage):
    assert set(printed) >= RESPONSE_KEYS and "correspondences" not in printed  # stdout: no per-match arrays
    assert {k: v for k, v in full.items() if k != "correspondences"} == {
        **printed,
        "timings_ms": full["timings_ms"],
    }
    assert set(full["timings_ms"]) == TIMING_KEYS and full["timings_ms"]["total"] > 0
    assert full["model"]["stage"] == stage and full["model"]["name"] == "tiny"
    assert len(full["model"]["sha256"]) == 64
    c = full["correspondences"]
    n = full["num_correspondences"]
    assert np.shape(c["pixels"]) == (n, 2) and np.shape(c["points"]) == (n, 3) and len(c["scores"]) == n
    assert sum(c["inlier"]) == full["num_inliers"] and np.all(np.diff(c["scores"]) <= 0)
    assert full["inlier_ratio"] == pytest.approx(full["num_inliers"] / max(n, 1), abs=1e-6)
    if full["success"]:
        p = full["pose"]
        T = np.asarray(p["T_camera_from_cloud"])
        assert T.shape == (4, 4) and geometry.is_rotation(np.asarray(p["rotation"]))
        q = np.asarray(p["quaternion_wxyz"])
        np.testing.assert_allclose(geometry.quaternion_to_matrix(q), T[:3, :3], atol=1e-5)
        np.testing.assert_allclose(p["translation"], T[:3, 3])
    else:
        assert full["pose"] is None and full["reason"]


def test_register_stage1_checkpoint(checkpoints, pair, cfg, tmp_path, capsys):
    from model.inference import load_checkpoint, register_arrays

    out, viz = tmp_path / "reg.json", tmp_path / "reg.png"
    base = ["--image", pair.image, "--cloud", pair.cloud, "--intrinsics", _fx(pair.K)]
    base += ["--json", out, "--viz", viz]
    rc, printed, err = _register(capsys, "--checkpoint", checkpoints["stage1"], *base)
    assert rc == 0, err
    full = json.loads(out.read_text())
    _check_response(printed, full, stage=1)
    assert full["stage1"] == {k: full[k] for k in ("pose", "num_correspondences", "num_inliers")}
    assert full["timings_ms"]["stage2"] is None
    # the API's registration of the same arrays (the command adds file reading and the JSON)
    net, cfg1, _ = load_checkpoint(checkpoints["stage1"])
    reg = register_arrays(net, cfg1, pair.read_image(), pair.read_cloud(), pair.K)
    np.testing.assert_allclose(full["correspondences"]["pixels"], reg.pixels.reshape(-1, 2))
    np.testing.assert_allclose(full["correspondences"]["scores"], reg.scores, rtol=1e-6)
    assert io.read_image(viz).shape == pair.read_image().shape


def test_register_stage2_checkpoint(checkpoints, pair, cfg, tmp_path, capsys):
    from model.inference_stage2 import load_stage2_checkpoint, register_arrays_stage2

    cloud = pair.read_cloud()
    ply, k_txt, pose_txt = tmp_path / "cloud.ply", tmp_path / "K.txt", tmp_path / "pose.txt"
    io.write_ply(ply, cloud)
    np.savetxt(k_txt, pair.K)
    np.savetxt(pose_txt, pair.T_camera_from_cloud)
    out = tmp_path / "reg.json"
    base = ["--checkpoint", checkpoints["stage2"], "--image", pair.image, "--cloud", ply]
    base += ["--intrinsics", k_txt, "--json", out]
    rc, printed, err = _register(capsys, *base, "--initial-pose", pose_txt, "--solver", "weighted")
    assert rc == 0, err
    full = json.loads(out.read_text())
    _check_response(printed, full, stage=2)
    assert full["stage1"] is None and full["timings_ms"]["stage2"] is not None  # stage 1 skipped
    assert full["num_correspondences"] <= cfg.matching.max_correspondences
    net, cfg2, _ = load_stage2_checkpoint(checkpoints["stage2"])
    reg = register_arrays_stage2(net, cfg2, pair.read_image(), cloud, pair.K,
                                 initial_pose=pair.T_camera_from_cloud, method="weighted")  # fmt: skip
    assert reg.refined
    np.testing.assert_allclose(full["correspondences"]["scores"], reg.final.scores, rtol=1e-6)
    # T0 from stage 1 (random weights: stage 1 may fail, then the reason says so)
    rc, printed, err = _register(capsys, *base)
    assert rc == 0, err
    full = json.loads(out.read_text())
    _check_response(printed, full, stage=2)
    assert set(full["stage1"]) == {"pose", "num_correspondences", "num_inliers"}
    if full["stage1"]["pose"] is None:
        assert full["reason"].startswith("stage 1 found no initial pose")


def test_register_bad_inputs(checkpoints, pair, tmp_path, capsys):
    nan_k = tmp_path / "nan_K.txt"
    nan_k.write_text("500 0 80\n0 nan 64\n0 0 1\n")
    pose_3x3 = tmp_path / "pose.txt"
    np.savetxt(pose_3x3, np.eye(3))
    few = tmp_path / "few.npy"
    np.save(few, pair.read_cloud()[:3])
    not_npy = tmp_path / "cloud.npy"
    not_npy.write_text("hello")
    s1, s2 = checkpoints["stage1"], checkpoints["stage2"]
    fx = _fx(pair.K)
    cases = [  # (checkpoint, image, cloud, intrinsics, extra, expected start of the message)
        (s1, tmp_path / "missing.png", pair.cloud, fx, [], f"{tmp_path / 'missing.png'}: cannot read file"),
        (s1, pair.image, tmp_path / "missing.npy", fx, [], f"{tmp_path / 'missing.npy'}: cannot read file"),
        (s1, pair.image, not_npy, fx, [], f"{not_npy}: not a PLY or .npy point cloud"),
        (s1, pair.image, few, fx, [], f"{few} [count]: too few points"),
        (s1, pair.image, pair.cloud, "500,500,80", [], "--intrinsics [shape]: intrinsics need fx,fy,cx,cy"),
        (s1, pair.image, pair.cloud, "0,500,80,64", [], "--intrinsics: focal lengths must be positive"),
        (s1, pair.image, pair.cloud, nan_k, [], f"{nan_k} [values]: NaN or inf in the intrinsics"),
        (s2, pair.image, pair.cloud, fx, ["--initial-pose", pose_3x3], f"{pose_3x3} [shape]: initial pose"),
        (tmp_path / "no.safetensors", pair.image, pair.cloud, fx, [], f"{tmp_path / 'no.safetensors'}: "),
    ]  # fmt: skip
    for ckpt, image, cloud, intrinsics, extra, message in cases:
        args = ["--checkpoint", ckpt, "--image", image, "--cloud", cloud, "--intrinsics", intrinsics]
        rc, _, err = _register(capsys, *args, *extra)
        assert rc == 2 and err.startswith(f"grip register: error: {message}"), (message, err)
    good_pose = tmp_path / "gt.txt"
    np.savetxt(good_pose, pair.T_camera_from_cloud)
    base = ["--image", pair.image, "--cloud", pair.cloud, "--intrinsics", fx]
    rc, _, err = _register(capsys, "--checkpoint", s1, *base, "--initial-pose", good_pose)
    assert rc == 2 and err.startswith("grip register: error: --initial-pose [stage]: stage 1 does not"), err
    rc, _, err = _register(capsys, "--bundle", tmp_path, *base)
    assert rc == 2 and err.startswith(f"grip register: error: {tmp_path / 'manifest.json'}: bundle has no"), (
        err
    )
    rc, _, err = _register(capsys, "--url", "http://127.0.0.1:1", *base)  # nothing listens there
    assert rc == 2 and err.startswith("grip register: error: unreachable: "), err
