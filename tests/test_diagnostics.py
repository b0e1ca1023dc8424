"""tools.grad_coherence and tools.weight_displacement: the coherence measures on constructed gradients, the
module groups, the displacement of known weights, the reproduced initialisation against the one
model.train.train_stage1 makes, and both commands end to end on the toy benchmark."""

import dataclasses
import json
from pathlib import Path

import numpy as np
import pytest

from tools.grad_coherence import coherence, coherence_ratio, gram, group_of, pairwise_cosine

TINY = Path(__file__).resolve().parents[1] / "configs" / "tiny.yaml"
GROUPS = ("image_backbone.encoder", "image_backbone.fpn", "point_backbone", "img_in", "pcd_in", "img_pos",
          "pcd_pos", "transformer", "img_out", "pcd_out", "all")  # fmt: skip


# ----------------------------------------------------------------------------- the coherence measures
def test_identical_rows_are_fully_coherent():
    G = np.tile(np.random.default_rng(0).normal(size=(1, 50)), (6, 1)).astype(np.float32)
    assert pairwise_cosine(G) == pytest.approx(1.0)
    assert coherence_ratio(G) == pytest.approx(1.0)


def test_orthogonal_rows_are_noise_whatever_their_norms():
    P = 5
    Q, _ = np.linalg.qr(np.random.default_rng(1).normal(size=(40, P)))  # orthonormal columns
    G = Q.T * np.array([1.0, 2.0, 0.5, 3.0, 1.5])[:, None]
    assert pairwise_cosine(G) == pytest.approx(0.0, abs=1e-12)
    assert coherence_ratio(G) == pytest.approx(1.0 / P)


def test_opposite_rows_cancel_and_zero_rows_are_nan():
    g = np.random.default_rng(2).normal(size=30)
    assert pairwise_cosine(np.stack([g, -g])) == pytest.approx(-1.0)
    assert coherence_ratio(np.stack([g, -g])) == pytest.approx(0.0, abs=1e-12)
    assert np.isnan(pairwise_cosine(np.stack([g, 0 * g])))
    assert np.isnan(coherence_ratio(np.zeros((3, 4))))
    assert np.isnan(pairwise_cosine(g[None]))  # one pair: no pair of pairs


def test_all_is_the_concatenation_of_the_groups():
    rng = np.random.default_rng(3)
    a, b = rng.normal(size=(4, 7)).astype(np.float32), rng.normal(size=(4, 11)).astype(np.float32)
    np.testing.assert_allclose(gram(a, chunk=3), a.astype(np.float64) @ a.T.astype(np.float64), rtol=1e-12)
    stats = coherence({"x": a, "y": b})
    assert list(stats) == ["x", "y", "all"]
    both = np.hstack([a, b])
    assert stats["all"]["params"] == 18 and stats["x"]["params"] == 7
    assert stats["all"]["cosine"] == pytest.approx(pairwise_cosine(both))
    assert stats["all"]["ratio"] == pytest.approx(coherence_ratio(both))
    assert stats["y"]["grad_norm"] == pytest.approx(np.linalg.norm(b, axis=1).mean(), rel=1e-6)


def test_group_of():
    assert group_of("image_backbone.encoder._blocks.3._depthwise_conv.weight") == "image_backbone.encoder"
    assert group_of("image_backbone.stem.0.weight") == "image_backbone.encoder"  # ResNet bottom-up path
    assert group_of("image_backbone.levels.1.0.conv1.weight") == "image_backbone.encoder"
    assert group_of("image_backbone.laterals.0.weight") == "image_backbone.fpn"
    assert group_of("image_backbone.smooths.1.0.weight") == "image_backbone.fpn"
    assert group_of("image_backbone.fine_head.bias") == "image_backbone.fpn"
    assert group_of("point_backbone.enc_first.0.conv.weights") == "point_backbone"
    assert group_of("transformer.self_img.0.attn.in_proj_weight") == "transformer"
    assert group_of("img_ctx.weight") == "img_ctx"
    assert group_of("pcd_pos.proj.bias") == "pcd_pos"


# ----------------------------------------------------------------------------- weight displacement
@pytest.mark.torch
@pytest.mark.usefixtures("one_torch_thread")
def test_displacement_of_itself_and_of_a_scaled_copy(cfg):
    import torch

    from model.stage1 import Stage1Net
    from tools.weight_displacement import displacement, parameters, unmatched

    torch.manual_seed(0)
    w0 = parameters(Stage1Net(cfg))
    same = displacement(w0, w0)
    assert set(same) == set(GROUPS)
    assert all(s["relative"] == 0.0 and s["rms"] == 0.0 for s in same.values())
    assert same["all"]["params"] == sum(v.numel() for v in w0.values())
    scaled = displacement({k: 1.5 * v for k, v in w0.items()}, w0)
    for s in scaled.values():
        assert s["relative"] == pytest.approx(0.5)
        assert s["rms"] == pytest.approx(0.5 * s["norm_init"] / np.sqrt(s["params"]))
    w = {**w0, "img_in.weight": torch.zeros(3, 3), "extra.weight": torch.ones(2)}
    assert unmatched(w, {k: v for k, v in w0.items() if k != "img_out.bias"}) == (
        ["img_in.weight", "img_out.bias", "extra.weight"], []
    )  # fmt: skip
    assert unmatched(w0, w) == (["img_in.weight"], ["extra.weight"])
    assert displacement(w, w0)["img_in"]["params"] == w0["img_in.bias"].numel()  # the misfit left out
    zero = {"b": torch.zeros(3)}
    assert displacement(zero, zero)["b"]["relative"] == 0.0
    assert displacement({"b": torch.ones(3)}, zero)["b"]["relative"] == float("inf")


@pytest.fixture(scope="module")
def lr0_run(bench, tmp_path_factory):
    """A train_stage1 run of one optimiser step at lr 0 (its weights are its initialisation) with the
    neighbour limits left to the calibration on the toy train split."""
    from model.config import load_config
    from model.train import train_stage1

    cfg = load_config(TINY)
    train = dataclasses.replace(cfg.train, lr=0.0, epochs=1, steps_per_epoch=1, seed=3)
    cfg = cfg.replace(point=dataclasses.replace(cfg.point, neighbor_limits=None), train=train)
    out = tmp_path_factory.mktemp("lr0")
    summary = train_stage1(cfg, bench, out, max_steps=1, quiet=True)
    assert summary["steps"] == 1
    return out


@pytest.mark.torch
@pytest.mark.usefixtures("one_torch_thread")
def test_initial_net_is_the_one_train_stage1_makes(lr0_run):
    import torch

    from model.inference import load_checkpoint
    from tools.weight_displacement import initial_net, parameters

    trained, cfg, card = load_checkpoint(lr0_run / "last.safetensors")
    assert card["step"] == 1 and cfg.point.neighbor_limits is not None and cfg.train.seed == 3
    w, w0 = parameters(trained), parameters(initial_net(cfg))
    assert list(w) == list(w0)
    assert all(torch.equal(w[k], w0[k]) for k in w)
    other = parameters(initial_net(cfg.replace(train=dataclasses.replace(cfg.train, seed=4))))
    assert not torch.equal(other["img_in.weight"], w0["img_in.weight"])  # the seed matters: not vacuous


@pytest.mark.torch
@pytest.mark.usefixtures("one_torch_thread")
def test_weight_displacement_command(lr0_run, tmp_path, capsys):
    import torch

    from model.inference import load_checkpoint
    from model.train import save_checkpoint
    from tools.weight_displacement import main

    out = tmp_path / "d.json"
    assert main([str(lr0_run / "last.safetensors"), "--json", str(out)]) == 0
    text = capsys.readouterr().out
    assert "reproduced initialisation (train.seed 3)" in text
    assert all(g in text for g in GROUPS)
    result = json.loads(out.read_text())
    assert set(result["groups"]) == set(GROUPS) and result["step"] == 1
    assert all(s["relative"] == 0.0 and s["rms"] == 0.0 for s in result["groups"].values())
    assert result["only_in_checkpoint"] == [] and result["only_in_init"] == []
    # a checkpoint with every weight doubled, against the run (--from): relative displacement 1
    net, cfg, _ = load_checkpoint(lr0_run / "last.safetensors")
    with torch.no_grad():
        for p in net.parameters():
            p.mul_(2.0)
    doubled = tmp_path / "doubled.safetensors"
    save_checkpoint(doubled, net, cfg, {"stage": 1, "step": 7}, None)
    assert main([str(doubled), "--from", str(lr0_run / "last.safetensors"), "--json", str(out)]) == 0
    assert "step 7" in capsys.readouterr().out
    groups = json.loads(out.read_text())["groups"]
    assert all(s["relative"] == pytest.approx(1.0) for s in groups.values())
    assert main([str(tmp_path / "missing.safetensors")]) == 2
    assert "checkpoint weights not found" in capsys.readouterr().out


# ----------------------------------------------------------------------------- gradient coherence
@pytest.mark.torch
@pytest.mark.usefixtures("one_torch_thread")
def test_grad_coherence_command(bench, checkpoints, tmp_path, capsys):
    from model.stage1 import Stage1Net, count_parameters
    from tools.grad_coherence import main

    runs = {"config": ["--config", str(TINY)], "checkpoint": ["--checkpoint", str(checkpoints["stage1"])],
            "both": ["--config", str(TINY), "--checkpoint", str(checkpoints["stage1"])]}  # fmt: skip
    results = {}
    for name, args in runs.items():
        out = tmp_path / f"{name}.json"
        assert main([*args, "--bench", str(bench), "--pairs", "2", "--json", str(out)]) == 0
        text = capsys.readouterr().out
        assert "over 2 train pairs [0, 1]" in text and "noise level 1/P = 0.5000" in text
        assert all(g in text for g in GROUPS)
        results[name] = json.loads(out.read_text())
    r = results["config"]
    assert r["P"] == 2 and r["pairs"] == [0, 1] and r["noise"] == 0.5 and len(r["losses"]) == 2
    assert list(r["groups"]) == list(GROUPS)
    from model.config import load_config

    assert r["groups"]["all"]["params"] == count_parameters(Stage1Net(load_config(TINY)))
    for s in r["groups"].values():
        assert -1.0 <= s["cosine"] <= 1.0 and 0.0 <= s["ratio"] <= 1.0 and s["grad_norm"] > 0
    # the fixture's checkpoint is the tiny config's seed-0 initialisation: all three see the same network
    for name in ("checkpoint", "both"):
        for g, s in results[name]["groups"].items():
            assert s == pytest.approx(r["groups"][g], rel=1e-5), (name, g)


@pytest.mark.torch
@pytest.mark.usefixtures("one_torch_thread")
def test_grad_coherence_bad_input(bench, checkpoints, tmp_path, capsys):
    from grip.errors import GripInputError
    from tools.grad_coherence import build_net, main

    wide = tmp_path / "wide.yaml"
    wide.write_text(f"base: {TINY}\nname: tiny-wide\ntransformer:\n  d_model: 48\n")
    with pytest.raises(GripInputError, match="do not fit the config"):
        build_net(str(wide), str(checkpoints["stage1"]), str(bench), None)
    base = ["--bench", str(bench)]
    assert main(base) == 2
    assert "give --config, --checkpoint or both" in capsys.readouterr().out
    assert main([*base, "--checkpoint", str(tmp_path / "none.safetensors")]) == 2
    assert "not found" in capsys.readouterr().out
    assert main([*base, "--config", str(TINY), "--pairs", "1"]) == 2
    assert "at least 2 pairs" in capsys.readouterr().out


# ----------------------------------------------------------------------------- match errors
def test_inlier_distances_are_what_ir_thresholds():
    from conftest import load_benchmark_script

    from grip import geometry, metrics

    mod = load_benchmark_script("match_errors")
    rng = np.random.default_rng(3)
    K = np.array([[100.0, 0, 40], [0, 100.0, 30], [0, 0, 1]])
    depth = rng.uniform(1.0, 3.0, (60, 80))
    depth[10:20, 10:20] = 0.0  # a hole
    pixels = rng.uniform(0, 79, (200, 2)).clip(max=[79, 59])
    T = np.eye(4)
    T[:3, 3] = [0.1, -0.2, 0.3]
    uv = np.rint(pixels)
    cam = geometry.backproject_pixels(uv, geometry.sample_depth_nearest(depth, uv), K)
    points = geometry.transform_points(np.linalg.inv(T), cam + rng.normal(0, 0.04, cam.shape))
    dist = metrics.inlier_distances(pixels, points, depth, K, T)
    hole = geometry.sample_depth_nearest(depth, np.rint(pixels)) <= 0
    assert hole.any() and np.isinf(dist[hole]).all() and np.isfinite(dist[~hole]).all()
    np.testing.assert_array_equal(dist < metrics.IR_RADIUS, metrics.inlier_mask(pixels, points, depth, K, T))
    row = mod.summary(dist)
    assert row["n"] == 200 and row["<5cm"] == pytest.approx(100 * np.mean(dist < 0.05))
    assert row["<2.5cm"] <= row["<5cm"] <= row["<20cm"] <= 100.0 - 100.0 * hole.mean() + 1e-9


@pytest.mark.torch
@pytest.mark.usefixtures("one_torch_thread")
def test_match_errors_command(bench, checkpoints, capsys):
    from conftest import load_benchmark_script

    mod = load_benchmark_script("match_errors")
    args = [str(checkpoints["stage1"]), "--bench", str(bench), "--split", "test", "--pairs", "2"]
    assert mod.main(args) == 0
    text = capsys.readouterr().out
    assert all(f"{name}:" in text for name in ("pipeline", "true patches", "nearest point"))
