"""Stage 2 (GRIP refinement): primitive heads, renderer masks, shifted-window PAIT against a brute-force
loop, gradient flow, a tiny-config run whose loss falls, the ablation switches, the initial-pose path, the
trainer, and the ONNX export run through grip.runtime.onnx_split.SplitSession."""

import dataclasses
import json
import math
from pathlib import Path

import numpy as np
import pytest

torch = pytest.importorskip("torch")

from grip import geometry  # noqa: E402
from grip.data.toy import toy_pair  # noqa: E402
from grip.errors import GripInputError  # noqa: E402
from model.config import Stage2Config, config_from_dict, config_to_dict, load_config  # noqa: E402
from model.data import prepare_sample  # noqa: E402
from model.inference import torch_inputs  # noqa: E402
from model.inference_stage2 import perturbed_pose  # noqa: E402
from model.stage2 import (  # noqa: E402
    GripNet,
    Primitives,
    Stage2Net,
    coarse_intrinsics,
    render_mask,
    render_primitives,
    stage2_inputs,
    window_attention,
    window_attention_buffers,
    window_partition_index,
)
from model.train import target_tensors  # noqa: E402
from model.train_stage2 import Stage2Training, training_initial_pose  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
TINY = ROOT / "configs" / "tiny.yaml"
pytestmark = [pytest.mark.torch, pytest.mark.usefixtures("one_torch_thread")]


def _with_stage2(cfg, **changes):
    import dataclasses

    return cfg.replace(stage2=dataclasses.replace(cfg.stage2, **changes))


def _perturbed_T0(sample, cfg, seed=3):
    rng = np.random.default_rng(seed)
    T0 = perturbed_pose(sample.T_camera_from_cloud, sample.eval_points.mean(0), rng, 5.0, 0.1)
    return torch.tensor(T0, dtype=torch.float32)


def _net(cfg, seed=0):
    torch.manual_seed(seed)
    return GripNet(cfg)


# ----------------------------------------------------------------------------- config
def test_stage2_config_sections():
    tiny, small, paper = (load_config(ROOT / "configs" / f"{n}.yaml") for n in ("tiny", "cpu-small", "paper"))
    assert (tiny.stage2.window, tiny.stage2.depth) == (4, 2)
    assert (small.stage2.window, small.stage2.depth, small.image.coarse_hw) == (8, 2, (30, 40))
    assert (paper.stage2.window, paper.stage2.gaussian_dim) == (32, 128)
    for c in (tiny, small, paper):
        assert config_from_dict(config_to_dict(c)) == c
    old_card = config_to_dict(tiny)
    del old_card["stage2"]  # stage-1 checkpoints written before the section existed still load
    assert config_from_dict(old_card).stage2 == Stage2Config()
    for bad in ({"renderer": "nerf"}, {"t0_source": "gt"}, {"d_model": 30, "num_heads": 4}):
        with pytest.raises(GripInputError):
            Stage2Config(**bad)


def test_ablation_configs_inherit_cpu_small(tmp_path):
    small = load_config(ROOT / "configs" / "cpu-small.yaml")
    switches = {
        "hard": {"renderer": "hard"},
        "no-pait": {"use_pait": False},
        "no-hier": {"hierarchical_decoder": False},
    }
    for name, change in switches.items():
        c = load_config(ROOT / "configs" / f"cpu-small-{name}.yaml")
        assert c.name == f"cpu-small-{name}"  # the name is the file's, never the base's
        assert c == small.replace(name=c.name, stage2=dataclasses.replace(small.stage2, **change))
    (tmp_path / "a.yaml").write_text("base: b.yaml\n")
    (tmp_path / "b.yaml").write_text("base: a.yaml\n")
    with pytest.raises(GripInputError, match="includes itself"):
        load_config(tmp_path / "a.yaml")
    (tmp_path / "c.yaml").write_text("base: missing.yaml\n")
    with pytest.raises(GripInputError, match="not found"):
        load_config(tmp_path / "c.yaml")


# ----------------------------------------------------------------------------- windows
def brute_force_window_attention(q, k, v, height, width, window, shift, heads):
    """Swin's recipe written out: pad, torch.roll, an explicit loop over windows, the shifted-partition mask
    built from slices, padded keys masked, roll back, crop. q, k, v (H*W, d) -> (H*W, d)."""
    d = q.shape[1]
    dh = d // heads
    hp, wp = math.ceil(height / window) * window, math.ceil(width / window) * window

    def grid(x):
        g = torch.zeros(hp, wp, x.shape[-1], dtype=x.dtype)
        g[:height, :width] = x.view(height, width, -1)
        return torch.roll(g, (-shift, -shift), (0, 1))

    qg, kg, vg = grid(q), grid(k), grid(v)
    real = torch.zeros(hp, wp, 1, dtype=torch.bool)
    real[:height, :width] = True
    real = torch.roll(real, (-shift, -shift), (0, 1))[..., 0]
    label = torch.zeros(hp, wp, dtype=torch.long)
    if shift > 0:
        cnt = 0
        for hs in (slice(0, -window), slice(-window, -shift), slice(-shift, None)):
            for wsl in (slice(0, -window), slice(-window, -shift), slice(-shift, None)):
                label[hs, wsl] = cnt
                cnt += 1
    out = torch.zeros(hp, wp, d, dtype=q.dtype)
    for i in range(0, hp, window):
        for j in range(0, wp, window):
            sl = (slice(i, i + window), slice(j, j + window))
            qw, kw, vw = (g[sl].reshape(-1, d) for g in (qg, kg, vg))
            lab = label[sl].reshape(-1)
            allowed = (lab[:, None] == lab[None, :]) & real[sl].reshape(-1)[None, :]
            res = []
            for h in range(heads):
                hs = slice(h * dh, (h + 1) * dh)
                s = qw[:, hs] @ kw[:, hs].T / math.sqrt(dh)
                s = s.masked_fill(~allowed, float("-inf"))
                res.append(torch.softmax(s, dim=-1) @ vw[:, hs])
            out[sl] = torch.cat(res, dim=1).view(window, window, d)
    out = torch.roll(out, (shift, shift), (0, 1))
    return out[:height, :width].reshape(height * width, d)


@pytest.mark.parametrize(
    "height, width, window, shift, heads",
    [(8, 10, 4, 2, 2), (7, 9, 4, 2, 2), (6, 11, 3, 1, 1), (5, 5, 4, 0, 2), (9, 6, 4, 2, 4), (3, 4, 8, 4, 2)],
)
def test_shifted_window_attention_matches_brute_force(height, width, window, shift, heads):
    gen = torch.Generator().manual_seed(height * 100 + width)
    q, k, v = (torch.randn(height * width, 8, generator=gen, dtype=torch.float64) for _ in range(3))
    index, inverse, label = window_attention_buffers(height, width, window, shift)
    got = window_attention(q, k, v, index, inverse, label, heads)
    ref = brute_force_window_attention(q, k, v, height, width, window, shift, heads)
    torch.testing.assert_close(got, ref, rtol=1e-10, atol=1e-10)


def test_window_partition_covers_every_token_once():
    for h, w, ws, s in [(8, 10, 4, 2), (7, 9, 4, 2), (30, 40, 8, 4), (5, 5, 4, 0)]:
        index, label = window_partition_index(h, w, ws, s)
        real = index[index < h * w]
        assert sorted(real.tolist()) == list(range(h * w))
        assert index.shape == (math.ceil(h / ws) * math.ceil(w / ws), ws * ws)
        assert (label == 0).all() if s == 0 else label.max() > 0
        _, inverse, _ = window_attention_buffers(h, w, ws, s)
        torch.testing.assert_close(index.reshape(-1)[inverse], torch.arange(h * w))


# ----------------------------------------------------------------------------- renderer
def _primitives(means, c=4, seed=0):
    gen = torch.Generator().manual_seed(seed)
    n = len(means)
    cov = torch.eye(3).expand(n, 3, 3) * 0.05**2
    return Primitives(means, cov.contiguous(), torch.full((n,), 0.8), torch.randn(n, c, generator=gen),
                      torch.zeros(n, 3))  # fmt: skip


def test_render_masks_depth_invalid_and_far_outside_primitives():
    K = torch.tensor(geometry.intrinsics(10.0, 10.0, 4.5, 3.5), dtype=torch.float32)
    T = torch.eye(4)
    sc = Stage2Config(render_margin=0.5)
    inside = torch.tensor([[0.0, 0.0, 2.0], [0.3, -0.2, 1.5]])
    behind = torch.tensor([[0.0, 0.0, -1.0]])
    far = torch.tensor([[10.0, 0.0, 1.0]])  # u = 104.5 on a 10-wide grid
    near_edge = torch.tensor([[0.6, 0.0, 1.0]])  # u = 10.5: outside the grid but within the margin
    means = torch.cat([inside, behind, far, near_edge])
    mask = render_mask(means, K, T, 8, 10, sc.near, sc.render_margin)
    assert mask.tolist() == [True, True, False, False, True]
    full = _primitives(means)
    full.covariances[3] = torch.eye(3) * 3.0**2  # wide: its tail would reach the grid if it were not masked
    feats, alpha, visible = render_primitives(full, K, T, 8, 10, sc)
    assert feats.shape == (4, 8, 10) and alpha.shape == (8, 10) and visible.tolist() == mask.tolist()
    keep = torch.tensor([0, 1, 4])
    sub = Primitives(
        *(x[keep] for x in (full.means, full.covariances, full.opacities, full.features, full.offsets))
    )
    feats_k, alpha_k, _ = render_primitives(sub, K, T, 8, 10, sc)
    torch.testing.assert_close(feats, feats_k)  # masked primitives contribute nothing
    torch.testing.assert_close(alpha, alpha_k)
    assert float(alpha.max()) > 0.5
    _, alpha_unmasked, _ = render_primitives(full, K, T, 8, 10, Stage2Config(render_margin=100.0))
    assert float((alpha_unmasked - alpha).abs().max()) > 1e-3
    hard_feats, hard_alpha, _ = render_primitives(full, K, T, 8, 10, Stage2Config(renderer="hard"))
    assert set(hard_alpha.unique().tolist()) <= {0.0, 1.0} and hard_alpha.sum() == 2  # the two inside ones


# ----------------------------------------------------------------------------- the network
def test_stage2_shapes_and_initialisation(cfg, sample):
    net = _net(cfg).eval()
    inputs = torch_inputs(sample)
    f = net.stage1_features(inputs)
    K_c = coarse_intrinsics(sample.K_input, cfg.image.coarse_stride)
    with torch.no_grad():
        out = net.stage2.refine_features(f, inputs[1], inputs[4], K_c, _perturbed_T0(sample, cfg))
    h_c, w_c = cfg.image.coarse_hw
    h_f, w_f = cfg.image.fine_hw
    n_c, n_0 = len(sample.pyramid.points[-1]), len(sample.pyramid.points[0])
    assert out.img_feats_c.shape == (h_c * w_c, cfg.transformer.coarse_dim)
    assert out.pcd_feats_c.shape == (n_c, cfg.transformer.coarse_dim)
    assert out.img_feats_f.shape == (h_f * w_f, cfg.image.fine_dim)
    assert out.pcd_feats_f.shape == (n_0, cfg.point.fine_dim)
    for t in (out.img_feats_c, out.pcd_feats_c, out.img_feats_f, out.pcd_feats_f):
        np.testing.assert_allclose(t.norm(dim=1).numpy(), 1.0, atol=1e-5)
    assert out.rendered.shape == (cfg.stage2.gaussian_dim, h_c, w_c) and out.alpha.shape == (h_c, w_c)
    assert 0.0 <= float(out.alpha.min()) and float(out.alpha.max()) <= 1.0 and out.alpha.mean() > 0.1
    assert out.visible.dtype == torch.bool and out.visible.shape == (n_c,) and out.visible.any()
    p = out.primitives
    assert torch.all(p.offsets == 0) and torch.equal(p.means, sample_nodes(sample))  # Δp head starts at zero
    heads = net.stage2.heads
    torch.testing.assert_close(torch.sigmoid(heads.opacity.bias), torch.tensor([cfg.stage2.init_opacity]))
    torch.testing.assert_close(
        torch.nn.functional.softplus(heads.scale.bias), torch.full((3,), cfg.stage2.init_scale)
    )
    assert 0 < float(p.opacities.min()) and float(p.opacities.max()) < 1
    assert p.features.shape == (n_c, cfg.stage2.gaussian_dim) and p.covariances.shape == (n_c, 3, 3)
    eig = torch.linalg.eigvalsh(p.covariances.double())
    assert float(eig.min()) > 0  # covariances are SPD
    # shifted windows on the odd PAIT layer only
    assert [layer.shift for layer in net.stage2.pait.img_layers] == [0, cfg.stage2.window // 2]


def test_point_t0_features_start_as_the_node_model_and_give_each_point_its_own_projection(cfg, sample):
    """stage2.point_t0_features: zero-initialised, so a fresh model equals the one without it; once its layer
    is non-zero, a fine point's feature follows its own T0 projection (the node model never reads the fine
    points)."""
    plain, per_point = _net(cfg).eval(), _net(_with_stage2(cfg, point_t0_features=True)).eval()
    extra = set(per_point.state_dict()) - set(plain.state_dict())
    assert extra == {"stage2.pcd_fine_t0.weight", "stage2.pcd_fine_t0.bias"}
    per_point.load_state_dict(plain.state_dict(), strict=False)
    inputs = torch_inputs(sample)
    f = plain.stage1_features(inputs)
    K_c = coarse_intrinsics(sample.K_input, cfg.image.coarse_stride)
    T0 = _perturbed_T0(sample, cfg)

    def fine(net, T):
        with torch.no_grad():
            return net.stage2.refine_features(f, inputs[1], inputs[4], K_c, T).pcd_feats_f

    torch.testing.assert_close(fine(per_point, T0), fine(plain, T0))  # zero-initialised: the same model
    torch.manual_seed(1)
    torch.nn.init.normal_(per_point.stage2.pcd_fine_t0.weight, std=0.5)
    got, base = fine(per_point, T0), fine(plain, T0)
    assert torch.isfinite(got).all() and not torch.allclose(got, base, atol=1e-3)
    np.testing.assert_allclose(got.norm(dim=1).numpy(), 1.0, atol=1e-5)
    # each fine point samples the map at its own projection: move one point's input coordinates only (the
    # pyramid stays) and only its row changes (the others by the centring's 1/N share at most)
    args = list(stage2_inputs(f, inputs[1], inputs[4], K_c, T0))
    i = int(np.argmax(sample.pyramid.points[0][:, 2]))
    shifted = args[-1].clone()
    shifted[i] += torch.tensor([0.3, 0.2, 0.0])

    def refine(net, points_f):
        with torch.no_grad():
            return net.stage2.refine(*args[:-1], points_f).pcd_feats_f

    # the node model never reads them
    torch.testing.assert_close(refine(plain, shifted), base, rtol=0, atol=0)
    delta = (refine(per_point, shifted) - got).norm(dim=1)
    others = np.delete(delta.numpy(), i)
    assert float(delta[i]) > 1e-2 and float(others.max()) < 0.1 * float(delta[i])


def sample_nodes(sample):
    return torch.from_numpy(sample.pyramid.points[-1])


def _train_step(net, sample, cfg, T0=None):
    wrapper = Stage2Training(net)
    K_c = coarse_intrinsics(sample.K_input, cfg.image.coarse_stride)
    T0 = _perturbed_T0(sample, cfg) if T0 is None else T0
    return wrapper(torch_inputs(sample), K_c, T0, target_tensors(sample))


def test_gradients_reach_every_primitive_head_and_pait(cfg, sample):
    net = _net(cfg).train()
    out = _train_step(net, sample, cfg)
    out["loss"].backward()
    named = dict(net.stage2.named_parameters())
    heads = ["offset.weight", "rotation.weight", "scale.weight", "opacity.weight", "feature.weight"]
    wanted = [f"heads.{h}" for h in heads] + [
        n for n in named if n.startswith("pait.") and n.split(".")[-2] in ("q", "k", "v", "out")
    ]
    assert len(wanted) > len(heads) + 8
    for name in wanted:
        g = named[name].grad
        assert g is not None and torch.isfinite(g).all() and float(g.abs().max()) > 0, name
    assert all(p.grad is None for p in net.stage1.parameters())  # stage 1 is frozen
    assert not net.stage1.training and net.stage2.training


def test_tiny_stage2_loss_falls(cfg, sample, assert_overfits):
    net = _net(cfg).train()
    opt = torch.optim.Adam(net.stage2.parameters(), lr=2e-3)
    T0 = _perturbed_T0(sample, cfg)
    assert_overfits(lambda: _train_step(net, sample, cfg, T0), opt, 30)


def test_residual_stage2_starts_as_stage1_and_learns_a_correction(cfg, sample):
    """stage2.residual: a fresh stage 2 returns stage 1's four feature sets exactly, whatever T0, so its
    training loss is stage 1's on the same targets; the zero heads get gradients, and one Adam step moves the
    refined features away from stage 1's."""
    from model.losses import circle_losses

    c = _with_stage2(cfg, residual=True)
    net = _net(c).train()
    inputs = torch_inputs(sample)
    f = net.stage1_features(inputs)
    K_c = coarse_intrinsics(sample.K_input, c.image.coarse_stride)
    names = ("img_feats_c", "pcd_feats_c", "img_feats_f", "pcd_feats_f")

    def refined(T):
        with torch.no_grad():
            return net.stage2.refine_features(f, inputs[1], inputs[4], K_c, T)

    for seed in (3, 4):
        o = refined(_perturbed_T0(sample, c, seed))
        for name in names:
            torch.testing.assert_close(getattr(o, name), getattr(f, name), rtol=0, atol=1e-6)
    t = target_tensors(sample)
    stage1_loss = circle_losses(*(getattr(f, n) for n in names), t, c.loss)[0]
    out = _train_step(net, sample, c)
    torch.testing.assert_close(out["loss"].detach(), stage1_loss, rtol=1e-5, atol=1e-6)
    out["loss"].backward()
    s2 = net.stage2
    for head in (s2.img_coarse, s2.pcd_coarse, s2.img_decoder.fine_head, s2.pcd_decoder.fine_head):
        assert float(head.weight.grad.abs().max()) > 0
    torch.optim.Adam(s2.parameters(), lr=1e-2).step()
    o = refined(_perturbed_T0(sample, c))
    for name in names:
        moved = float((getattr(o, name) - getattr(f, name)).abs().max())
        assert moved > 1e-3, name
        np.testing.assert_allclose(getattr(o, name).norm(dim=1).numpy(), 1.0, atol=1e-5)


@pytest.mark.parametrize("switch", ["hard", "no_pait", "no_decoder"])
def test_ablation_switches_run(cfg, sample, switch):
    changes = {"hard": {"renderer": "hard"}, "no_pait": {"use_pait": False},
               "no_decoder": {"hierarchical_decoder": False}}[switch]  # fmt: skip
    c = _with_stage2(cfg, **changes)
    net = _net(c).train()
    out = _train_step(net, sample, c)
    assert torch.isfinite(out["loss"]) and float(out["loss"].detach()) > 0
    out["loss"].backward()
    s2 = net.stage2
    assert any(p.grad is not None and float(p.grad.abs().max()) > 0 for p in s2.heads.feature.parameters())
    inputs = torch_inputs(sample)
    f = net.stage1_features(inputs)
    K_c = coarse_intrinsics(sample.K_input, c.image.coarse_stride)
    with torch.no_grad():
        o = s2.refine_features(f, inputs[1], inputs[4], K_c, _perturbed_T0(sample, c))
    if switch == "hard":
        assert set(o.alpha.unique().tolist()) <= {0.0, 1.0}
    if switch == "no_pait":
        assert len(s2.pait.img_layers) == 0 and len(s2.pait.ren_layers) == 0
    if switch == "no_decoder":
        assert s2.img_decoder is None and s2.pcd_decoder is None
        torch.testing.assert_close(o.img_feats_f, f.img_feats_f)
        torch.testing.assert_close(o.pcd_feats_f, f.pcd_feats_f)


def test_initial_pose_path_skips_stage1(cfg, sample, monkeypatch):
    from model import inference_stage2 as inf2

    net = _net(cfg).eval()
    T_prior = _perturbed_T0(sample, cfg).double().numpy()
    calls = []
    real = inf2.match_and_solve
    monkeypatch.setattr(inf2, "match_and_solve", lambda *a, **k: calls.append(1) or real(*a, **k))
    reg = inf2.register_sample_stage2(net, sample, cfg, initial_pose=T_prior)
    assert reg.stage1 is None and reg.refined and np.array_equal(reg.T_init, T_prior)
    assert len(calls) == 1  # only stage 2's matching + PnP ran
    m = reg.final
    assert m.pixels.shape == (len(m.scores), 2) and len(m.scores) <= cfg.matching.max_correspondences
    with pytest.raises(GripInputError):
        inf2.register_sample_stage2(net, sample, cfg, initial_pose=np.eye(3))
    weighted = inf2.register_sample_stage2(net, sample, cfg, initial_pose=T_prior, method="weighted")
    np.testing.assert_array_equal(weighted.final.scores, m.scores)  # same matches, another solver
    reg_t0 = inf2.register_sample_stage2(net, sample, cfg)  # T0 from stage 1 (random weights: any outcome)
    assert reg_t0.stage1 is not None and (reg_t0.refined == (reg_t0.stage1.T_camera_from_cloud is not None))


def test_stage2_scores_t0_as_a_ransac_hypothesis(cfg, sample, monkeypatch):
    from grip.runtime import pipeline
    from model import inference_stage2 as inf2

    net = _net(cfg).eval()
    T_prior = _perturbed_T0(sample, cfg).double().numpy()
    priors = []
    real = pipeline.solve_pose
    monkeypatch.setattr(pipeline, "solve_pose", lambda *a, **k: priors.append(a[6]) or real(*a, **k))
    inf2.register_sample_stage2(net, sample, cfg, initial_pose=T_prior)
    plain = cfg.replace(pnp=dataclasses.replace(cfg.pnp, t0_hypothesis=False))
    inf2.register_sample_stage2(net, sample, plain, initial_pose=T_prior)
    assert np.array_equal(priors[0], T_prior) and priors[1] is None


def test_initial_poses_for_training(cfg, sample):
    T = sample.T_camera_from_cloud
    centre = sample.eval_points.mean(0)
    a = perturbed_pose(T, centre, np.random.default_rng(1), 10.0, 0.2)
    b = perturbed_pose(T, centre, np.random.default_rng(1), 10.0, 0.2)
    c = perturbed_pose(T, centre, np.random.default_rng(2), 10.0, 0.2)
    assert np.array_equal(a, b) and not np.allclose(a, c)
    for seed in range(20):
        T0 = perturbed_pose(T, centre, np.random.default_rng(seed), 10.0, 0.2)
        dR = T0[:3, :3] @ T[:3, :3].T
        assert np.degrees(np.arccos(np.clip((np.trace(dR) - 1) / 2, -1, 1))) <= 10.0 + 1e-6
        c_cam = geometry.transform_points(T, centre[None])[0]  # the centre moves by the translation only
        assert np.linalg.norm(geometry.transform_points(T0, centre[None])[0] - c_cam) <= 0.2 + 1e-6
    # exact: the robustness curve's T0 (rotation error and centre shift exactly as asked)
    T0 = perturbed_pose(T, centre, np.random.default_rng(0), 7.0, 0.15, exact=True)
    assert abs(geometry.rotation_angle_deg(T0[:3, :3] @ T[:3, :3].T) - 7.0) < 1e-6
    c_cam = geometry.transform_points(T, centre[None])[0]
    assert abs(np.linalg.norm(geometry.transform_points(T0, centre[None])[0] - c_cam) - 0.15) < 1e-9
    # a cached stage-1 pose follows the training augmentation's frame change (same camera-frame error)
    T_pair = geometry.make_pose(
        geometry.axis_angle_to_matrix(np.array([0.0, 0.3, 0.0])), np.array([0.1, 0, 1])
    )
    err = geometry.make_pose(geometry.axis_angle_to_matrix(np.array([0.02, 0, 0])), np.array([0.03, 0, 0]))
    key = f"{sample.image_path}\t{sample.cloud_path}"
    T0, source = training_initial_pose(sample, T_pair, Stage2Config(t0_source="cached"),
                                       np.random.default_rng(0), {key: err @ T_pair})  # fmt: skip
    assert source == "cached"
    np.testing.assert_allclose(T0 @ geometry.invert_pose(T), err, atol=1e-9)
    _, source = training_initial_pose(sample, T_pair, Stage2Config(t0_source="cached"),
                                      np.random.default_rng(0), {key: None})  # fmt: skip
    assert source == "perturbed"


# ----------------------------------------------------------------------------- trainer
def test_train_stage2_command_resume_and_checkpoint(cfg, bench, checkpoints, tmp_path):
    from grip.cli import main
    from model.inference import load_checkpoint
    from model.inference_stage2 import load_stage2_checkpoint, register_arrays_stage2

    s1, _, _ = load_checkpoint(checkpoints["stage1"])
    cfg_path = tmp_path / "cfg.yaml"
    cfg_path.write_text(TINY.read_text().replace("t0_source: perturbed", "t0_source: cached"))
    run = tmp_path / "run2"
    args = ["train", "--config", str(cfg_path), "--bench", str(bench), "--stage", "2", "--out", str(run),
            "--init", str(checkpoints["stage1"]), "--quiet"]  # fmt: skip
    assert main([*args, "--max-steps", "2"]) == 0
    card = json.loads((run / "last.json").read_text())
    assert card["stage"] == 2 and card["step"] == 2 and card["config"]["stage2"]["t0_source"] == "cached"
    cache = [json.loads(x) for x in (run / "t0_cache.jsonl").read_text().splitlines()]
    assert len(cache) == 2 and all("T_camera_from_cloud_init" in x for x in cache)
    rows = (run / "log.csv").read_text().splitlines()
    assert rows[0].startswith("step,epoch,loss,coarse,fine,alpha") and len(rows) == 3
    assert main([*args, "--resume", "--max-steps", "3"]) == 0
    assert json.loads((run / "last.json").read_text())["step"] == 3
    net, cfg2, card = load_stage2_checkpoint(run / "last.safetensors")
    for name, p in s1.state_dict().items():  # stage 1 stayed frozen
        torch.testing.assert_close(net.stage1.state_dict()[name], p)
    assert (run / "best.safetensors").is_file() and (run / "val.jsonl").is_file()
    rgb, depth, cloud, K, T = toy_pair(128, 160, seed=7)
    reg = register_arrays_stage2(net, cfg2, rgb, cloud, K, initial_pose=T)
    assert reg.refined and reg.final.points.shape == (len(reg.final.scores), 3)
    with pytest.raises(GripInputError, match="stage-2"):
        load_stage2_checkpoint(checkpoints["stage1"])


# ----------------------------------------------------------------------------- grip eval
def test_eval_stage2_checkpoint_stages_and_noise(bench, checkpoints, tmp_path, capsys, monkeypatch):
    """``grip eval`` on a stage-2 checkpoint: --stage 2 (default), --stage 1 = the frozen stage 1 inside it
    (same pairs as its stage-1 checkpoint), --initial-pose-noise (T0 = ground truth moved by exactly DEG /
    CM, seeded per pair), the DESIGN §5 JSON, and the option errors."""
    from grip.cli import main
    from model import inference_stage2

    def ev(ckpt, *extra):
        out = tmp_path / f"eval{len(list(tmp_path.glob('*.json')))}.json"
        rc = main(["eval", "--checkpoint", str(ckpt), "--bench", str(bench), "--json", str(out), *extra])
        return rc, json.loads(out.read_text()) if rc == 0 else None

    rc, r2 = ev(checkpoints["stage2"])
    assert rc == 0 and set(r2) >= {"mean", "scenes", "rr_curve", "pairs", "config"}
    assert set(r2["mean"]) >= {"IR", "FMR", "RR", "RRE", "RTE"} and set(r2["scenes"]) == {"toy-a", "toy-b"}
    c = r2["config"]
    assert (c["stage"], c["checkpoint_stage"], c["initial_pose"]) == (2, 2, "stage1")
    assert len(r2["pairs"]) == 2 and list(r2["rr_curve"]) == [str(t) for t in range(2, 11)]
    rc, r1 = ev(checkpoints["stage2"], "--stage", "1")
    _, r1_direct = ev(checkpoints["stage1"])
    assert rc == 0 and r1["config"]["stage"] == 1 and r1_direct["config"]["stage"] == 1
    assert r1["pairs"] == r1_direct["pairs"]  # the frozen stage 1 inside the stage-2 model

    seen = []
    real = inference_stage2.register_sample_stage2

    def spy(net, sample, cfg, **kw):
        seen.append((kw["initial_pose"], sample.T_camera_from_cloud, sample.eval_points.mean(0)))
        return real(net, sample, cfg, **kw)

    monkeypatch.setattr(inference_stage2, "register_sample_stage2", spy)
    rc, rn = ev(checkpoints["stage2"], "--initial-pose-noise", "5,10")
    assert rc == 0 and len(rn["pairs"]) == 2
    init = rn["config"]["initial_pose"]
    assert {k: init[k] for k in ("source", "rotation_deg", "translation_cm", "seed")} == {
        "source": "ground_truth_noise", "rotation_deg": 5.0, "translation_cm": 10.0, "seed": 0}  # fmt: skip
    assert 0.0 <= init["registered_percent"] <= 100.0 and init["median_rmse_m"] > 0.05  # 10 cm at the centre
    for T0, T, centre in seen:
        assert abs(geometry.rotation_angle_deg(T0[:3, :3] @ T[:3, :3].T) - 5.0) < 1e-6
        moved = geometry.transform_points(T0, centre[None]) - geometry.transform_points(T, centre[None])
        assert abs(np.linalg.norm(moved) - 0.10) < 1e-6
    first = [T0 for T0, _, _ in seen]
    assert not np.allclose(first[0] @ np.linalg.inv(seen[0][1]), first[1] @ np.linalg.inv(seen[1][1]))
    seen.clear()
    _, again = ev(checkpoints["stage2"], "--initial-pose-noise", "5,10", "--limit", "1")
    assert again["pairs"] == rn["pairs"][:1]
    assert np.array_equal(seen[0][0], first[0])  # seeded per pair
    capsys.readouterr()
    for ckpt, extra, message in [
        ("stage1", ["--stage", "2"], "--stage 2 asked of a stage-1 checkpoint"),
        ("stage1", ["--initial-pose-noise", "5,10"], "--initial-pose-noise"),
        ("stage2", ["--stage", "1", "--initial-pose-noise", "5,10"], "--initial-pose-noise"),
        ("stage2", ["--initial-pose-noise", "5"], "--initial-pose-noise [values]: expected DEG,CM"),
        ("stage2", ["--initial-pose-noise", "5,-1"], "--initial-pose-noise [values]"),
    ]:
        assert ev(checkpoints[ckpt], *extra)[0] == 2
        assert "grip eval: error: " in (err := capsys.readouterr().err) and message in err, err


# ----------------------------------------------------------------------------- export
def _flatten(args):
    out = []
    for x in args:
        out.extend(x if isinstance(x, list) else [x])
    return out


def _input_names(args):
    names = ["img_feats_c", "pcd_feats_c", "img_feats_f", "pcd_feats_f"]
    names += [f"img_skip{i}" for i in range(len(args[4]))] + [f"pcd_skip{i}" for i in range(len(args[5]))]
    names += ["nodes"] + [f"upsampling{i}" for i in range(len(args[7]))] + ["K_c", "T_camera_from_cloud"]
    return names + ["points_0"]


@pytest.mark.parametrize("point_t0", [False, True])
def test_export_stage2_onnx_and_split_session_matches_torch(cfg, sample, tmp_path, point_t0):
    """The dynamo exporter (dynamic point counts) gives exactly one grip::GaussianSplat node; SplitSession
    (onnxruntime + the NumPy kernel) matches torch on another cloud, with and without per-point T0 features
    (which read the fine points, ``points_0``)."""
    pytest.importorskip("onnxscript")
    import onnx

    from export.splat_op import export_with_splat
    from grip.runtime.onnx_split import SplitSession

    cfg = _with_stage2(cfg, point_t0_features=point_t0)
    net = _net(cfg).eval()
    if point_t0:
        torch.manual_seed(1)
        torch.nn.init.normal_(net.stage2.pcd_fine_t0.weight, std=0.5)  # not the zero start

    def args_of(s):
        inputs = torch_inputs(s)
        f = net.stage1_features(inputs)
        K_c = coarse_intrinsics(s.K_input, cfg.image.coarse_stride)
        return stage2_inputs(f, inputs[1], inputs[4], K_c, _perturbed_T0(s, cfg))

    args = args_of(sample)
    L = cfg.point.num_stages
    n = [torch.export.Dim(f"n{i}", min=4) for i in range(L)]
    dyn = ({}, {0: n[-1]}, {}, {0: n[0]}, [{} for _ in args[4]], [{0: n[i]} for i in range(L - 1)],
           {0: n[-1]}, [{0: n[i]} for i in range(L - 1)], {}, {}, {0: n[0]})  # fmt: skip
    names = _input_names(args)
    path = tmp_path / "stage2.onnx"
    model = export_with_splat(net.stage2, args, path, dynamic_shapes=dyn, input_names=names)
    splats = [x for x in model.graph.node if x.op_type == "GaussianSplat"]
    assert len(splats) == 1 and splats[0].domain == "grip"
    attrs = {a.name: onnx.helper.get_attribute_value(a) for a in splats[0].attribute}
    assert (attrs["height"], attrs["width"]) == cfg.image.coarse_hw
    rgb, depth, cloud, K, T = toy_pair(128, 160, seed=5)
    other = prepare_sample(rgb, depth, cloud[::2], K, T, cfg, train=False, rng=np.random.default_rng(1))
    assert len(other.pyramid.points[-1]) != len(sample.pyramid.points[-1])
    args2 = args_of(other)
    got = SplitSession(path, intra_op_num_threads=1).run(
        {k: v.detach().numpy() for k, v in zip(names, _flatten(args2))}
    )
    with torch.no_grad():
        ref = net.stage2(*args2)
    assert len(got) == len(ref) == 5
    for g, r in zip(got, ref):
        assert g.shape == tuple(r.shape)
        assert np.abs(g - r.numpy()).max() <= 1e-4


def test_stage2_builds_for_cpu_small_and_paper():
    """cpu-small and paper build (window 8 on 30x40, window 32 on 60x80)."""
    for name in ("cpu-small", "paper"):
        c = load_config(ROOT / "configs" / f"{name}.yaml")
        net = Stage2Net(c)
        layers = net.pait.img_layers
        assert len(layers) == c.stage2.depth and layers[1].shift == c.stage2.window // 2
