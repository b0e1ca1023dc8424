"""The shipped bundle (grip.runtime.bundle.DEFAULT_BUNDLE = weights/default.bundle): the pipeline the rule of
tools/select_bundle.py chose, exported from a committed checkpoint. It loads and checks torch-free,
``grip register`` and ``make demo`` use it without --bundle, a fresh export of its checkpoint reproduces it,
and its selection record holds: the claimed numbers are the aggregate of its own per-pair records, the chosen
candidate is the rule's, and a room regenerated from the record's commands gives the same per-pair results
(slow)."""

from __future__ import annotations

import json
import shlex
from pathlib import Path

import numpy as np
import pytest

from grip.runtime.bundle import DEFAULT_BUNDLE, load_bundle, source_checkpoint

ROOT = Path(__file__).resolve().parents[1]
WEIGHTS = ROOT / "weights"
BUNDLE = load_bundle(DEFAULT_BUNDLE, verify=False)
SELECTION = json.loads((DEFAULT_BUNDLE / "selection.json").read_text())


CHECKPOINT = source_checkpoint(DEFAULT_BUNDLE)  # the committed checkpoint it was exported from


def test_shipped_bundle_is_a_committed_model():
    bundle = load_bundle(DEFAULT_BUNDLE)  # sha256s of every file checked
    card = json.loads(CHECKPOINT.with_suffix(".json").read_text())
    assert bundle.stages == card.get("stage", 1) == bundle.model["stage"]
    assert json.loads((DEFAULT_BUNDLE / "model_card.json").read_text()) == card
    # every output within 1e-4 of torch, except a fine point level whose nearly identical features the
    # exporter's centring check amplifies; the correspondences are compared below
    check = bundle.manifest["export_check"]
    assert all(v <= 1e-4 for stage in ("stage1", "stage2") for k, v in check.get(stage, {}).items()
               if k != "pcd_feats_f")  # fmt: skip


def test_register_without_bundle_uses_the_shipped_one(bench, capsys):
    from grip.cli import main
    from grip.data.benchmark import load_pairs

    pair = load_pairs(bench, "test")[0]
    K = pair.K
    capsys.readouterr()
    rc = main(["register", "--image", str(pair.image), "--cloud", str(pair.cloud), "--threads", "1",
               "--intrinsics", f"{K[0, 0]},{K[1, 1]},{K[0, 2]},{K[1, 2]}"])  # fmt: skip
    out = json.loads(capsys.readouterr().out)
    assert rc == 0 and out["model"] == {k: BUNDLE.model[k] for k in out["model"]}
    assert out["model"]["stage"] == BUNDLE.stages
    if BUNDLE.stages == 1:
        assert out["timings_ms"]["splat"] is None and out["timings_ms"]["stage2"] is None


def test_every_pose_of_the_smoke_registration_is_rigid():
    """The container smoke test's request (docker/smoke_client.py: the SUN3D pair, seed 0) in process: the
    response's poses, stage 1's included, are rigid with a translation under 100 m, succeeding or not (the
    shipped c19s3 once gave a stage-1 "pose" of a camera 5,000 km away: P3P on coincident pixels)."""
    from grip import io
    from grip.data.samples import sun3d_pair
    from grip.geometry import is_rotation
    from grip.runtime.engine import Registrar
    from grip.runtime.response import registration_json

    image, cloud, K, _ = sun3d_pair()
    reg = Registrar(intra_op_threads=1).register(io.read_image(image), cloud, K, seed=0)
    out = registration_json(reg, max_correspondences=200)
    poses = [out["stage1"]["pose"]["T_camera_from_cloud"]]
    if out["success"]:
        poses.append(out["pose"]["T_camera_from_cloud"])
    else:
        assert out["pose"] is None and out["reason"]
    for T in map(np.asarray, poses):
        assert T.shape == (4, 4) and np.isfinite(T).all() and is_rotation(T[:3, :3], atol=1e-6)
        assert np.array_equal(T[3], [0, 0, 0, 1]) and np.abs(T[:3, 3]).max() < 100


def test_demo_registers_with_a_bundle(bench, capsys):
    from grip.cli import demo

    capsys.readouterr()
    demo._register_first_pair(bench, DEFAULT_BUNDLE)
    out = capsys.readouterr().out
    assert BUNDLE.model["name"] in out and "correspondences" in out


# ----------------------------------------------------------------------------- the selection record
def test_the_claim_is_the_aggregate_of_its_own_pairs():
    from grip import metrics

    again = metrics.aggregate(SELECTION["pairs"])
    for key, value in SELECTION["mean"].items():
        assert again["mean"][key] == pytest.approx(value, abs=1e-9, nan_ok=True), key
    assert again["rr_curve"] == pytest.approx(SELECTION["rr_curve"])
    scenes = {p["scene"] for p in SELECTION["pairs"]}
    assert scenes <= set(SELECTION["bench"]["scenes"])
    assert SELECTION["mean"]["pairs"] == len(SELECTION["pairs"])


def test_the_shipped_model_is_the_rules_choice():
    from tools.select_bundle import choose

    candidates = SELECTION["candidates"]
    assert len(candidates) >= 2, "the record lists the candidates the bundle was chosen from"
    chosen = choose(candidates)
    assert chosen["name"] == SELECTION["chosen"] and chosen["model"] == BUNDLE.model
    assert chosen["mean"] == SELECTION["mean"]
    assert (SELECTION["stage2"] == "runs") == (BUNDLE.stages == 2)


def test_the_record_names_the_command_of_its_claim():
    args = shlex.split(SELECTION["command"])
    assert args[:2] == ["grip", "eval"]
    opts = dict(zip(args[2::2], args[3::2]))
    bench = SELECTION["bench"]
    assert Path(opts["--bundle"]) == Path("weights/default.bundle")
    assert opts["--scenes"].split(",") == bench["scenes"] and opts.get("--shard") == bench["shard"]
    assert opts["--bench"] == bench["path"] and opts["--split"] == "test"


def test_readme_quotes_the_claim():
    from tools.select_bundle import claim_line

    line = claim_line(SELECTION)
    assert f"stage {BUNDLE.stages})" in line
    assert line in (ROOT / "README.md").read_text(), line


@pytest.mark.slow
def test_the_claim_reproduces_on_a_regenerated_room(tmp_path):
    """Regenerate the claimed room with the fewest pairs (grip data synth --only, then grip data prepare, with
    the record's commands) and score the record's pairs of it again with the shipped bundle."""
    from grip.cli import main
    from grip.cli.evaluate import bundle_pair
    from grip.data.benchmark import load_pairs
    from grip.runtime.engine import Registrar

    claimed: dict[str, list[dict]] = {}
    for p in SELECTION["pairs"]:
        claimed.setdefault(p["scene"], []).append(p)
    room = min(claimed, key=lambda s: (len(claimed[s]), s))
    raw, bench = tmp_path / "raw", tmp_path / "bench"

    def command(text: str, **replace: str) -> list[str]:
        args = shlex.split(text)[1:]  # without "grip"
        for flag, value in replace.items():
            args[args.index(flag) + 1] = value
        return args

    synth = command(SELECTION["bench"]["synth"], **{"--out": str(raw)})
    assert main([*synth, "--only", str(int(room.rsplit("-", 1)[1])), "--quiet"]) == 0
    assert main(command(SELECTION["bench"]["prepare"], **{"--root": str(raw), "--out": str(bench)})) == 0
    pairs = {(p.scene, str(p.image.relative_to(bench)), str(p.cloud.relative_to(bench))): p
             for p in load_pairs(bench, "test")}  # fmt: skip
    registrar = Registrar(DEFAULT_BUNDLE, intra_op_threads=1)
    for record in claimed[room]:
        pair = pairs[(record["scene"], record["image"], record["cloud"])]
        got = bundle_pair(registrar, pair, bench, stage=BUNDLE.stages)[0].to_json()
        assert got["num_correspondences"] == record["num_correspondences"], record["image"]
        assert got["registered"] == record["registered"], record["image"]
        assert got["IR"] == pytest.approx(record["IR"], abs=1e-6, nan_ok=True), record["image"]


# ----------------------------------------------------------------------------- export parity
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
    if BUNDLE.stages == 2:  # the shipped graphs against torch on a cloud other than the traced one
        net, cfg, _ = load_any_checkpoint(CHECKPOINT)
        from model.inference import sample_from_arrays

        rgb, _, cloud, K, T = toy_pair(240, 320, seed=4)
        sample = sample_from_arrays(rgb, cloud[::3], K, cfg)
        assert len(sample.pyramid.points[0]) != len(example_pair(cfg)[0].pyramid.points[0])
        check = parity(net, DEFAULT_BUNDLE, sample, T, 2)
        assert check["max"] <= 1e-4, check
        assert np.isfinite(check["max"])


def _same_correspondences(got, ref) -> float:
    key = lambda r: set(zip(r.final.matches.pixel_index.tolist(), r.final.matches.point_index.tolist()))  # noqa: E731
    a, b = key(got), key(ref)
    assert len(a) > 0
    return len(a & b) / len(a | b)


@pytest.mark.slow
@pytest.mark.parametrize("initial_pose", [False, True])
def test_committed_model_torch_vs_shipped_bundle(initial_pose):
    """The committed checkpoint in torch and the shipped bundle on a toy pair and the real SUN3D pair:
    >= 95 % identical correspondences, the same pose within 1 mm / 0.1 deg."""
    torch = pytest.importorskip("torch")
    from grip.data.samples import sun3d_pair
    from grip.data.toy import toy_pair
    from grip.io import read_image
    from grip.runtime.engine import Registrar
    from model.commands_register import registration_with_checkpoint

    if initial_pose and BUNDLE.stages == 1:
        pytest.skip("a stage-1 bundle has no stage 2 to start from an initial pose")
    torch.set_num_threads(1)
    toy_rgb, _, toy_cloud, toy_K, toy_T = toy_pair(240, 320, seed=6)
    image, real_cloud, real_K, real_T = sun3d_pair()
    registrar = Registrar(intra_op_threads=1)
    for rgb, cloud, K, T in (
        (toy_rgb, toy_cloud, toy_K, toy_T),
        (read_image(image), real_cloud, real_K, real_T),
    ):
        T0 = T if initial_pose else None
        ref = registration_with_checkpoint(CHECKPOINT, rgb, cloud, K, initial_pose=T0)
        got = registrar.register(rgb, cloud, K, T0)
        assert _same_correspondences(got, ref) >= 0.95
        assert got.refined == ref.refined and got.success == ref.success
        Ta, Tb = got.final.T_camera_from_cloud, ref.final.T_camera_from_cloud
        assert (Ta is None) == (Tb is None)
        if Ta is not None:
            assert np.linalg.norm(Ta[:3, 3] - Tb[:3, 3]) < 1e-3
            chord = np.linalg.norm(Ta[:3, :3] - Tb[:3, :3]) / np.sqrt(8.0)
            assert np.degrees(2.0 * np.arcsin(min(chord, 1.0))) < 0.1


@pytest.mark.slow
def test_latest_stage1_exports_a_stage1_bundle_with_the_same_matches(tmp_path):
    """The latest committed stage-1 checkpoint -> a stage-1 bundle; its correspondences equal torch's on a toy
    pair although a nearly collapsed level differs by more than 1e-4 relative (docs/engine.md)."""
    torch = pytest.importorskip("torch")
    pytest.importorskip("onnxscript")
    from export.bundle import export_bundle
    from grip.data.toy import toy_pair
    from grip.runtime.engine import Registrar
    from model.commands_register import registration_with_checkpoint

    torch.set_num_threads(1)
    (checkpoint,) = sorted(WEIGHTS.glob("stage1-*.safetensors"))  # weights/ keeps the latest of each stage
    manifest = export_bundle(checkpoint, tmp_path / "s1")
    assert manifest["model"]["stage"] == 1 and sorted(manifest["stages"]) == ["stage1"]
    assert manifest["export_check"]["stage1"]["img_feats_f"] <= 1e-4
    rgb, _, cloud, K, _ = toy_pair(240, 320, seed=6)
    ref = registration_with_checkpoint(checkpoint, rgb, cloud, K)
    got = Registrar(tmp_path / "s1", intra_op_threads=1).register(rgb, cloud, K)
    assert _same_correspondences(got, ref) >= 0.95
    assert got.num_inliers == ref.num_inliers and got.reason == ref.reason


def test_shipped_graphs_carry_no_source_paths():
    # the exporter's per-node stack traces name source files by absolute path: stripped, so an export is the
    # same from any checkout (the fresh-export test above compares sha256s)
    for path in BUNDLE.graphs.values():
        data = path.read_bytes()
        assert b"pkg.torch.onnx.stack_trace" not in data and b'.py", line' not in data
