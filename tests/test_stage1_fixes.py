"""Issue 26: the departures from 2D3D-MATR as config values (transformer.input_norm, transformer.pos_mode,
transformer.fine_context_norm, loss.coarse_overlap), ``--seed`` and the trainer's device / bf16 path."""

import dataclasses
import json
from pathlib import Path

import numpy as np
import pytest

torch = pytest.importorskip("torch")

from grip.cli import main  # noqa: E402
from grip.data.toy import toy_pair  # noqa: E402
from grip.errors import GripInputError  # noqa: E402
from model.config import load_config  # noqa: E402
from model.data import coarse_overlaps_of, prepare_sample  # noqa: E402
from model.inference import torch_inputs  # noqa: E402
from model.stage1 import Stage1Net  # noqa: E402
from model.train import Stage1Training, target_tensors, views_inputs  # noqa: E402

pytestmark = [pytest.mark.torch, pytest.mark.usefixtures("one_torch_thread")]


def _transformer(cfg, **changes):
    return cfg.replace(transformer=dataclasses.replace(cfg.transformer, **changes))


def _coarse_inputs(cfg, seed=0):
    """Random backbone maps for Stage1Net.coarse_tokens: (1, C_img, 3, 4), (5, C_pcd), nodes (5, 3)."""
    g = torch.Generator().manual_seed(seed)
    img = torch.randn(1, cfg.image.widths[-1], 3, 4, generator=g)
    pcd = torch.randn(5, cfg.point.widths[-1], generator=g)
    return img, pcd, torch.randn(5, 3, generator=g)


def test_config_values_are_checked(tmp_path):
    for text, field in (("transformer:\n  pos_mode: keys\n", "pos_mode"),
                        ("loss:\n  coarse_overlap: mean\n", "coarse_overlap")):  # fmt: skip
        path = tmp_path / f"{field}.yaml"
        path.write_text(text)
        with pytest.raises(GripInputError) as err:
            load_config(path)
        assert err.value.field == field
    # the fixed design, and the published weights' design that stays the default
    for name, want in (("cpu-e16-fix", (True, "tokens", True, "min", "idw")),
                       ("cpu-e16", (False, "qk", False, "max", "nearest"))):  # fmt: skip
        c = load_config(f"configs/{name}.yaml")
        t, got = c.transformer, (c.loss.coarse_overlap, c.point.upsampling)
        assert (t.input_norm, t.pos_mode, t.fine_context_norm, *got) == want


def test_input_norm_makes_the_tokens_scale_free(cfg):
    """With input_norm the coarse tokens do not change when a backbone's features are scaled (the raw
    laterals grew to norm ~90 during training); without it they do."""
    img, pcd, nodes = _coarse_inputs(cfg)
    for norm in (True, False):
        torch.manual_seed(0)
        net = Stage1Net(_transformer(cfg, input_norm=norm)).eval()
        with torch.no_grad():
            a = net.coarse_tokens(img, pcd, nodes)
            b = net.coarse_tokens(30.0 * img, 3.0 * pcd, nodes)
        same = all(torch.allclose(x, y, atol=1e-4) for x, y in zip(a, b))
        assert same == norm


@pytest.mark.parametrize("mode", ["qk", "tokens", "both"])
def test_positional_encodings_reach_the_tokens_by_pos_mode(cfg, mode):
    """Constant features everywhere: only the positional encodings can tell the cells / nodes apart. On the
    tokens ("tokens", "both") the outputs differ per cell; on queries and keys only ("qk") every value is
    the same, so every cell gets the same output."""
    torch.manual_seed(0)
    net = Stage1Net(_transformer(cfg, pos_mode=mode)).eval()
    img, pcd, nodes = _coarse_inputs(cfg)
    img, pcd = torch.ones_like(img), torch.ones_like(pcd)
    with torch.no_grad():
        img_tok, pcd_tok = net.coarse_tokens(img, pcd, nodes)
    spread = min(img_tok.std(dim=0).max(), pcd_tok.std(dim=0).max())
    assert (spread > 1e-3) == (mode != "qk")


def test_normalised_fine_context_cannot_drown_the_features(cfg):
    """fine_context_norm: unit(f) + w unit(ctx) stays within asin(w) of f whatever the context's norm; the raw
    sum follows a large context."""
    g = torch.Generator().manual_seed(0)
    feats, ctx = torch.randn(64, 8, generator=g), 100.0 * torch.randn(64, 8, generator=g)
    ctx_cfg = _transformer(cfg, fine_context=True, fine_context_norm=True, fine_context_weight=0.5)
    normed = Stage1Net(ctx_cfg).add_context(feats, ctx)
    cos = torch.nn.functional.cosine_similarity(normed, feats, dim=1)
    assert cos.min() >= np.sqrt(1 - 0.5**2) - 1e-5
    assert (normed.norm(dim=1) >= 0.5 - 1e-5).all() and (normed.norm(dim=1) <= 1.5 + 1e-5).all()
    raw = Stage1Net(_transformer(cfg, fine_context=True)).add_context(feats, ctx)
    torch.testing.assert_close(raw, feats + ctx)
    assert torch.nn.functional.cosine_similarity(raw, feats, dim=1).min() < 0.5
    # a normalised context starts at PyTorch's initialisation (a zero context has no usable gradient)
    assert Stage1Net(ctx_cfg).img_ctx.weight.abs().sum() > 0


def test_min_overlap_targets_are_the_peers_rule(cfg):
    """loss.coarse_overlap: min gives the loss the smaller of the two overlaps (the peers' positives), max
    the larger; on a real sample they differ, min <= max everywhere."""
    rgb, depth, cloud, K, T = toy_pair(128, 160, seed=0)
    out = {}
    for rule in ("min", "max"):
        c = cfg.replace(loss=dataclasses.replace(cfg.loss, coarse_overlap=rule))
        s = prepare_sample(rgb, depth, cloud, K, T, c, train=True, rng=np.random.default_rng(0))
        np.testing.assert_array_equal(s.targets["overlaps"], coarse_overlaps_of(s, c, reduce=rule))
        out[rule] = s.targets["overlaps"]
    assert (out["min"] <= out["max"] + 1e-7).all()
    assert ((out["max"] > 0.3) & (out["min"] <= 0.3)).any()


def test_bf16_autocast_step_gives_float32_losses_and_gradients(cfg, sample):
    """The trainer's bf16 path on the CPU (the same code path as on CUDA): finite float32 losses close to
    the float32 ones and gradients on every trained parameter."""
    torch.manual_seed(0)
    net = Stage1Net(cfg)
    inputs, targets = torch_inputs(sample, "cpu"), target_tensors(sample, "cpu")
    ref = Stage1Training(net)(inputs, targets)
    out = Stage1Training(net, bf16=True)(inputs, targets)
    assert out["loss"].dtype == torch.float32 and torch.isfinite(out["loss"])
    assert abs(float(out["loss"]) - float(ref["loss"])) < 0.05 * abs(float(ref["loss"])) + 1e-3
    out["loss"].backward()
    assert all(p.grad is not None for p in net.parameters() if p.requires_grad)


def test_seed_flag_changes_the_samples_and_warns_on_replay(bench, tmp_path, capsys):
    """--seed overrides train.seed (saved with the run); --init from a run of the same seed warns that the
    samples replay, a new seed does not; --device cuda without CUDA is a clear error."""
    base = ["train", "--config", "configs/tiny.yaml", "--bench", str(bench), "--stage", "1", "--quiet"]
    assert main([*base, "--out", str(tmp_path / "a"), "--max-steps", "1"]) == 0
    capsys.readouterr()
    assert main([*base, "--out", str(tmp_path / "b"), "--init", str(tmp_path / "a"), "--max-steps", "1"]) == 0
    assert "replays its pair order" in capsys.readouterr().err
    args = [
        *base,
        "--out",
        str(tmp_path / "c"),
        "--init",
        str(tmp_path / "a"),
        "--seed",
        "7",
        "--max-steps",
        "1",
    ]
    assert main(args) == 0
    assert "replays" not in capsys.readouterr().err
    assert json.loads((tmp_path / "c" / "last.json").read_text())["config"]["train"]["seed"] == 7
    if not torch.cuda.is_available():
        assert main([*base, "--out", str(tmp_path / "d"), "--device", "cuda"]) == 2
        assert "no CUDA device" in capsys.readouterr().err


def test_gpu_train_script_runs_end_to_end_on_the_cpu(bench, tmp_path):
    """benchmarks/gpu_train.sh with DEVICE=cpu on a ready benchmark: it trains, then leaves the weights
    without the optimiser (an --init checkpoint), best and the logs in OUT_DIR."""
    import os
    import subprocess
    import sys

    env = {**os.environ, "OUT_DIR": str(tmp_path / "out"), "DEVICE": "cpu", "BENCH": str(bench),
           "RUN": str(tmp_path / "run"), "RAW": str(tmp_path / "raw"), "CONFIG": "configs/tiny.yaml",
           "PY": sys.executable, "EXTRA": "--max-steps 2", "WORKERS": "1",
           "OMP_NUM_THREADS": "1"}  # fmt: skip
    proc = subprocess.run(["benchmarks/gpu_train.sh"], env=env, capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr[-2000:]
    out = tmp_path / "out"
    assert {"model.safetensors", "model.json", "best.safetensors", "log.csv", "val.jsonl"} <= {
        p.name for p in out.iterdir()
    }
    from safetensors.torch import load_file

    weights = load_file(str(out / "model.safetensors"))
    assert weights and all(k.startswith("model.") for k in weights)
    assert json.loads((out / "model.json").read_text())["step"] == 2
    init = ["train", "--config", "configs/tiny.yaml", "--bench", str(bench), "--stage", "1", "--quiet"]
    assert main([*init, "--out", str(tmp_path / "next"), "--init", str(out / "model.safetensors"),
                 "--seed", "1", "--max-steps", "1"]) == 0  # fmt: skip


def test_idw_upsampling_matches_its_float64_oracle_on_a_pyramid():
    """point.upsampling idw: model.kpconv.idw_upsample on a real pyramid (seeded cloud) against the
    brute-force float64 oracle; the search among the nearest node's neighbours finds the exact 3 nearest for
    almost every point, and the nearest-feature decoder differs from both."""
    from grip.runtime.pyramid import PyramidConfig, build_pyramid
    from model.kpconv import idw_upsample, idw_upsample_reference

    rng = np.random.default_rng(0)
    floor = rng.uniform([0, 0, 0], [2, 2, 0.02], (6000, 3))
    box = rng.uniform([0.5, 0.5, 0], [1.0, 1.0, 0.5], (3000, 3))
    cloud = np.concatenate([floor, box]).astype(np.float32)
    pyr = build_pyramid(cloud, PyramidConfig(3, 0.05, 2.5, (40, 40, 40), 100_000))
    feats = rng.normal(size=(len(pyr.points[1]), 4)).astype(np.float32)
    t = [
        torch.from_numpy(x)
        for x in (feats, pyr.points[0], pyr.points[1], pyr.upsampling[0], pyr.neighbors[1])
    ]
    fast = idw_upsample(*t).numpy()
    ref = idw_upsample_reference(feats, pyr.points[0], pyr.points[1])
    exact = np.abs(fast - ref).max(axis=1) < 1e-4
    assert exact.mean() > 0.99
    assert np.abs(fast - ref).mean() < 1e-3
    assert np.abs(fast - feats[pyr.upsampling[0]]).max() > 0.1  # it blends; nearest does not


def test_fine_context_pyramid_search_finds_the_brute_force_nodes(cfg):
    """transformer.fine_context_search: "pyramid" (the radius neighbours of the upsampling chain's node)
    against "all" (the full distance matrix, the reference) on a 3-level pyramid of a seeded room-like cloud:
    the same k nodes for almost every point, so the same context. Against a float64 brute force the
    pyramid's direct differences are exact to float32; "all" (torch.cdist's |a|^2 - 2ab + |b|^2) is off by up
    to ~1e-3 m near a node."""
    from grip.runtime.pyramid import PyramidConfig, build_pyramid

    rng = np.random.default_rng(1)
    floor = rng.uniform([0, 0, 0], [2, 2, 0.02], (6000, 3))
    wall = rng.uniform([0, 0, 0], [2, 0.02, 1.5], (3000, 3))
    box = rng.uniform([0.5, 0.5, 0], [1.0, 1.0, 0.5], (3000, 3))
    cloud = np.concatenate([floor, wall, box]).astype(np.float32)
    pyr = build_pyramid(cloud, PyramidConfig(3, 0.05, 2.5, (40, 40, 40), 100_000))
    points = [torch.from_numpy(x) for x in pyr.points]
    neighbors = [torch.from_numpy(x) for x in pyr.neighbors]
    upsampling = [torch.from_numpy(x) for x in pyr.upsampling]
    cfg = _transformer(cfg, fine_context=True)
    found = {}
    for search in ("pyramid", "all"):
        net = Stage1Net(_transformer(cfg, fine_context_search=search)).eval()
        found[search] = [x.numpy() for x in net.context_nodes(points, neighbors, upsampling)]
    (d_p, i_p), (d_a, i_a) = found["pyramid"], found["all"]
    same = (np.sort(i_p, axis=1) == np.sort(i_a, axis=1)).all(axis=1)
    assert same.mean() > 0.999
    d64 = np.linalg.norm(pyr.points[0][:, None].astype(np.float64) - pyr.points[-1][None], axis=-1)
    brute = np.sort(d64, axis=1)[:, :3]
    assert np.abs(np.sort(d_p, axis=1) - brute)[same].max() < 1e-5
    assert np.abs(np.sort(d_a, axis=1) - brute).max() < 2e-3
    with torch.no_grad():  # the context itself: equal where the nodes are
        tok = torch.randn(
            len(pyr.points[-1]), cfg.transformer.d_model, generator=torch.Generator().manual_seed(0)
        )
        img_tok = torch.zeros(12, cfg.transformer.d_model)
        ctx = {}
        for search in ("pyramid", "all"):
            net = Stage1Net(_transformer(cfg, fine_context_search=search)).eval()
            torch.nn.init.normal_(net.pcd_ctx.weight, generator=torch.Generator().manual_seed(1))
            ctx[search] = net.fine_context(img_tok, tok, (3, 4), (6, 8), points, neighbors, upsampling)[
                1
            ].numpy()
    scale = np.abs(ctx["all"]).max()
    assert np.abs(ctx["pyramid"] - ctx["all"])[same].max() < 0.01 * scale
    assert np.abs(ctx["pyramid"] - ctx["all"])[same].mean() < 1e-4 * scale


def test_idw_config_builds_a_decoder_that_uses_it(cfg, sample):
    """The network with point.upsampling idw runs, and its fine point features differ from the nearest
    decoder's with the same weights (the coarse outputs are the same: the encoder is shared)."""
    torch.manual_seed(0)
    near = Stage1Net(cfg).eval()
    idw = Stage1Net(cfg.replace(point=dataclasses.replace(cfg.point, upsampling="idw"))).eval()
    idw.load_state_dict(near.state_dict())
    with torch.no_grad():
        a, b = near(*torch_inputs(sample)), idw(*torch_inputs(sample))
    torch.testing.assert_close(a[1], b[1])
    assert (a[3] - b[3]).abs().max() > 1e-3


def _two_views_of_one_fragment(height=128, width=160):
    """Two cameras looking at one toy fragment: ([View, View], cloud (N, 3) in the fragment frame)."""
    from grip import geometry
    from grip.data.toy import look_pose, render
    from model.data import View

    K = geometry.intrinsics(0.9 * width, 0.9 * width, (width - 1) / 2, (height - 1) / 2)
    T_w_frag = look_pose(0.0, 0.0, np.array([0.0, 0.0, 0.2]))
    _, depth_b = render(T_w_frag, K, height, width)
    cloud = geometry.backproject_depth(depth_b, K)[0].astype(np.float32)
    views = []
    for yaw, x in ((-6.0, -0.1), (7.0, 0.15)):
        T_w_cam = look_pose(yaw, 2.0, np.array([x, 0.05, 0.3]))
        rgb, depth = render(T_w_cam, K, height, width)
        views.append(View(rgb, depth, K, geometry.invert_pose(T_w_cam) @ T_w_frag, f"cam{x}"))
    return views, cloud


def test_views_of_one_fragment_share_the_pyramid_and_the_augmentation(cfg):
    """train.images_per_step: prepare_views augments the fragment once and compensates every view's pose, so
    each view's camera sees the moved points where it saw the original ones (up to the jitter); one view is
    exactly prepare_sample."""
    from grip import geometry
    from model.data import prepare_views

    views, cloud = _two_views_of_one_fragment()
    c = cfg.replace(point=dataclasses.replace(cfg.point, train_points=None))
    samples = prepare_views(views, cloud, c, train=True, rng=np.random.default_rng(3))
    assert samples[0].pyramid is samples[1].pyramid and samples[0].targets and samples[1].targets
    assert not np.allclose(samples[0].eval_points, cloud, atol=0.01)  # augmented
    for s, v in zip(samples, views):
        seen = geometry.transform_points(s.T_camera_from_cloud, s.eval_points)
        truth = geometry.transform_points(v.T_camera_from_cloud, cloud)
        assert np.linalg.norm(seen - truth, axis=1).max() <= c.train.aug_jitter * np.sqrt(3) + 1e-5
    v = views[0]
    one = prepare_sample(v.rgb, v.depth, cloud, v.K, v.T_camera_from_cloud, c, train=True,
                         rng=np.random.default_rng(3))  # fmt: skip
    np.testing.assert_array_equal(one.T_camera_from_cloud, samples[0].T_camera_from_cloud)
    np.testing.assert_array_equal(one.targets["overlaps"], samples[0].targets["overlaps"])


def test_a_multi_image_step_is_the_mean_of_its_single_image_steps(cfg):
    """Stage1Training with K images of one fragment: the point side runs once, and the losses equal the mean
    of the K single-image losses."""
    from model.data import prepare_views

    views, cloud = _two_views_of_one_fragment()
    samples = prepare_views(views, cloud, cfg, train=True, rng=np.random.default_rng(0))
    torch.manual_seed(0)
    wrapper = Stage1Training(Stage1Net(cfg)).eval()
    singles = [wrapper(torch_inputs(s), target_tensors(s)) for s in samples]
    both = wrapper(*views_inputs(samples))
    for key in ("loss", "coarse", "fine"):
        torch.testing.assert_close(both[key], (singles[0][key] + singles[1][key]) / 2)
    assert abs(float(singles[0]["loss"]) - float(singles[1]["loss"])) > 1e-4  # the two views differ


def test_training_with_images_per_step_draws_pairs_of_the_same_fragment(bench, tmp_path):
    """train.images_per_step 2 on a benchmark whose two train pairs share a fragment: every step trains on
    both images (log.csv 'images'); the dataset returns the pair asked for first."""
    import shutil

    from model.data import PairDataset

    own = tmp_path / "bench"
    shutil.copytree(bench, own)
    rows = [json.loads(x) for x in (own / "metadata" / "train.jsonl").read_text().splitlines()]
    rows[1]["cloud"] = rows[0]["cloud"]  # the second image now faces the first fragment (pose not its own)
    (own / "metadata" / "train.jsonl").write_text("\n".join(json.dumps(r) for r in rows) + "\n")
    config = tmp_path / "k2.yaml"
    cfg = load_config("configs/tiny.yaml")
    cfg = cfg.replace(train=dataclasses.replace(cfg.train, images_per_step=2))
    data = PairDataset(own, "train", cfg, train=True)
    pair = data[1]
    assert isinstance(pair, list) and len(pair) == 2 and pair[0].image_path == rows[1]["image"]
    config.write_text(f"base: {Path('configs/tiny.yaml').resolve()}\ntrain:\n  images_per_step: 2\n")
    args = ["train", "--config", str(config), "--bench", str(own), "--stage", "1", "--quiet"]
    assert main([*args, "--out", str(tmp_path / "run"), "--max-steps", "2"]) == 0
    log = (tmp_path / "run" / "log.csv").read_text().splitlines()
    header, row = log[0].split(","), log[1].split(",")
    assert row[header.index("images")] == "2"


def test_kernel_influence_stays_float32_under_bf16_autocast():
    """The KPConv geometry (|p|^2 - 2 p.k + |k|^2, which cancels) is computed in float32 inside a bf16
    autocast region: the same influences as without autocast."""
    from model.kpconv import kernel_influence

    g = torch.Generator().manual_seed(0)
    q, s = torch.rand(50, 3, generator=g), torch.rand(80, 3, generator=g)
    nb, kernel = torch.randint(0, 81, (50, 10), generator=g), 0.1 * torch.rand(15, 3, generator=g)
    ref = kernel_influence(q, s, nb, kernel, 0.1)
    with torch.autocast("cpu", dtype=torch.bfloat16):
        got = kernel_influence(q, s, nb, kernel, 0.1)
    assert got.dtype == torch.float32
    torch.testing.assert_close(got, ref)
