"""The shipped bundle (grip.runtime.bundle.DEFAULT_BUNDLE, exported from
weights/stage2-cpu-small.safetensors): it loads and checks torch-free, ``grip register`` uses it without
--bundle, ``make demo`` registers with it, and a fresh export of the committed checkpoint reproduces it (the
same file sha256s when the exporting packages are the same, else the same outputs)."""

from __future__ import annotations

import json

import numpy as np
import pytest

from grip.runtime.bundle import DEFAULT_BUNDLE, load_bundle

CHECKPOINT = DEFAULT_BUNDLE.parent / "stage2-cpu-small.safetensors"


def test_shipped_bundle_is_the_committed_stage2_model():
    bundle = load_bundle(DEFAULT_BUNDLE)  # sha256s of every file checked
    card = json.loads(CHECKPOINT.with_suffix(".json").read_text())
    assert bundle.stages == 2 and bundle.model["name"] == "cpu-small"
    assert bundle.model["sha256"] == card["sha256"]
    assert json.loads((DEFAULT_BUNDLE / "model_card.json").read_text()) == card
    assert bundle.manifest["export_check"]["max"] <= 1e-4


def test_register_without_bundle_uses_the_shipped_one(bench, capsys):
    from grip.cli import main
    from grip.data.benchmark import load_pairs

    pair = load_pairs(bench, "test")[0]
    K = pair.K
    capsys.readouterr()
    rc = main(["register", "--image", str(pair.image), "--cloud", str(pair.cloud), "--threads", "1",
               "--intrinsics", f"{K[0, 0]},{K[1, 1]},{K[0, 2]},{K[1, 2]}"])  # fmt: skip
    out = json.loads(capsys.readouterr().out)
    assert rc == 0 and out["model"]["name"] == "cpu-small" and out["model"]["stage"] == 2
    assert out["timings_ms"]["splat"] is not None or out["stage1"]["pose"] is None


def test_demo_registers_with_a_bundle(bench, capsys):
    from grip.cli import demo

    capsys.readouterr()
    demo._register_first_pair(bench, DEFAULT_BUNDLE)
    out = capsys.readouterr().out
    assert "cpu-small" in out and "correspondences" in out


@pytest.mark.slow
def test_fresh_export_of_the_committed_checkpoint_matches_the_shipped_bundle(tmp_path):
    torch = pytest.importorskip("torch")
    pytest.importorskip("onnxscript")
    from export.bundle import _packages, example_pair, export_bundle, parity
    from grip.data.toy import toy_pair
    from model.inference_stage2 import load_any_checkpoint

    torch.set_num_threads(1)
    shipped = json.loads((DEFAULT_BUNDLE / "manifest.json").read_text())
    fresh = export_bundle(CHECKPOINT, tmp_path / "fresh")
    assert fresh["model"] == shipped["model"] and fresh["inference"] == shipped["inference"]
    same = ("torch", "onnx", "onnxscript")
    if all(_packages()[k] == shipped["packages"][k] for k in same):
        for name, entry in shipped["stages"].items():
            assert fresh["stages"][name]["sha256"] == entry["sha256"], name
    # the shipped graphs against the torch checkpoint on a cloud other than the traced one
    net, cfg, _ = load_any_checkpoint(CHECKPOINT)
    from model.inference import sample_from_arrays

    rgb, _, cloud, K, T = toy_pair(240, 320, seed=4)
    sample = sample_from_arrays(rgb, cloud[::3], K, cfg)
    assert len(sample.pyramid.points[0]) != len(example_pair(cfg)[0].pyramid.points[0])
    check = parity(net, DEFAULT_BUNDLE, sample, T, 2)
    assert check["max"] <= 1e-4, check
    assert np.isfinite(check["max"])


@pytest.mark.slow
@pytest.mark.parametrize("initial_pose", [False, True])
def test_committed_model_torch_vs_shipped_bundle(initial_pose):
    """The committed checkpoint in torch and the shipped bundle on one toy pair at the model's input size:
    >= 95 % identical correspondences, the same pose within 1 mm / 0.1 deg."""
    torch = pytest.importorskip("torch")
    from grip.data.toy import toy_pair
    from grip.runtime.engine import Registrar
    from model.commands_register import registration_with_checkpoint

    torch.set_num_threads(1)
    rgb, _, cloud, K, T = toy_pair(240, 320, seed=6)
    T0 = T if initial_pose else None
    ref = registration_with_checkpoint(CHECKPOINT, rgb, cloud, K, initial_pose=T0)
    got = Registrar(intra_op_threads=1).register(rgb, cloud, K, T0)
    key = lambda r: set(zip(r.final.matches.pixel_index.tolist(), r.final.matches.point_index.tolist()))  # noqa: E731
    a, b = key(got), key(ref)
    assert len(a & b) / max(len(a | b), 1) >= 0.95 and len(a) > 0
    assert got.refined == ref.refined and got.success == ref.success
    Ta, Tb = got.final.T_camera_from_cloud, ref.final.T_camera_from_cloud
    assert (Ta is None) == (Tb is None)
    if Ta is not None:
        assert np.linalg.norm(Ta[:3, 3] - Tb[:3, 3]) < 1e-3
        chord = np.linalg.norm(Ta[:3, :3] - Tb[:3, :3]) / np.sqrt(8.0)
        assert np.degrees(2.0 * np.arcsin(min(chord, 1.0))) < 0.1


@pytest.mark.slow
def test_committed_stage1_exports_a_stage1_bundle_with_the_same_matches(tmp_path):
    """weights/stage1-cpu-small -> a stage-1 bundle; its correspondences equal torch's on a toy pair although
    its collapsed coarse image features differ by ~1e-3 relative (docs/engine.md)."""
    torch = pytest.importorskip("torch")
    pytest.importorskip("onnxscript")
    from export.bundle import export_bundle
    from grip.data.toy import toy_pair
    from grip.runtime.engine import Registrar
    from model.commands_register import registration_with_checkpoint

    torch.set_num_threads(1)
    checkpoint = DEFAULT_BUNDLE.parent / "stage1-cpu-small.safetensors"
    manifest = export_bundle(checkpoint, tmp_path / "s1")
    assert manifest["model"]["stage"] == 1 and sorted(manifest["stages"]) == ["stage1"]
    assert manifest["export_check"]["stage1"]["img_feats_f"] <= 1e-4
    assert manifest["export_check"]["max"] <= 5e-3
    rgb, _, cloud, K, _ = toy_pair(240, 320, seed=6)
    ref = registration_with_checkpoint(checkpoint, rgb, cloud, K)
    got = Registrar(tmp_path / "s1", intra_op_threads=1).register(rgb, cloud, K)
    key = lambda r: set(zip(r.final.matches.pixel_index.tolist(), r.final.matches.point_index.tolist()))  # noqa: E731
    a, b = key(got), key(ref)
    assert len(a) > 0 and len(a & b) / len(a | b) >= 0.95
    assert got.num_inliers == ref.num_inliers and got.reason == ref.reason


def test_shipped_graphs_carry_no_source_paths():
    # the exporter's per-node stack traces name source files by absolute path: stripped, so an export is the
    # same from any checkout (the fresh-export test above compares sha256s)
    for name in ("stage1.onnx", "stage2.onnx"):
        data = (DEFAULT_BUNDLE / name).read_bytes()
        assert b"pkg.torch.onnx.stack_trace" not in data and b'.py", line' not in data
