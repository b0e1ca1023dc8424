"""Stage-1 network parts, targets, losses, data preparation (tiny config, hand-made data)."""

import dataclasses
from pathlib import Path

import numpy as np
import pytest

torch = pytest.importorskip("torch")

from grip import geometry, metrics  # noqa: E402
from grip.data.toy import toy_pair  # noqa: E402
from grip.runtime.matching import grid_pixels  # noqa: E402
from model.config import LossConfig, config_from_dict, config_to_dict, load_config  # noqa: E402
from model.data import augment_fragment, prepare_sample  # noqa: E402
from model.inference import fine_pixels_original, torch_inputs  # noqa: E402
from model.kpconv import KPConv, gather_padded  # noqa: E402
from model.losses import coarse_circle_loss, fine_circle_loss  # noqa: E402
from model.stage1 import Stage1Net  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
pytestmark = [pytest.mark.torch, pytest.mark.usefixtures("one_torch_thread")]


def test_configs_load_and_roundtrip():
    for path in sorted((ROOT / "configs").glob("*.yaml")):  # every experiment's YAML, its base chain included
        c = load_config(path)
        assert config_from_dict(config_to_dict(c)) == c, path.name
    for name in ("tiny", "cpu-small", "paper"):
        c = load_config(ROOT / "configs" / f"{name}.yaml")
        assert c.name == name
        assert config_from_dict(config_to_dict(c)) == c
        assert c.image.input_height % c.image.coarse_stride == 0
    paper = load_config(ROOT / "configs" / "paper.yaml")
    assert paper.point.widths == (128, 256, 512) and paper.image.widths == (128, 128, 256, 512)
    assert (paper.image.input_height, paper.image.input_width) == (480, 640)
    ctx, small = (
        load_config(ROOT / "configs" / "cpu-small-ctx.yaml"),
        load_config(ROOT / "configs" / "cpu-small.yaml"),
    )
    assert ctx.transformer.fine_context and not small.transformer.fine_context
    assert ctx.replace(name=small.name, transformer=small.transformer) == small
    n20 = load_config(ROOT / "configs" / "cpu-small-n20.yaml")
    assert (n20.point.num_stages, n20.point.widths, n20.transformer) == (3, (32, 64, 128), ctx.transformer)
    for path in sorted((ROOT / "configs").glob("*.yaml")):  # every experiment's YAML loads and round-trips
        c = load_config(path)
        assert config_from_dict(config_to_dict(c)) == c, path.name


def test_network_shapes_and_normalisation(cfg, sample):
    torch.manual_seed(0)
    net = Stage1Net(cfg).eval()
    with torch.no_grad():
        img_c, pcd_c, img_f, pcd_f = net(*torch_inputs(sample))
    h_c, w_c = cfg.image.coarse_hw
    h_f, w_f = cfg.image.fine_hw
    pts = sample.pyramid.points
    assert img_c.shape == (h_c * w_c, cfg.transformer.coarse_dim)
    assert pcd_c.shape == (len(pts[-1]), cfg.transformer.coarse_dim)
    assert img_f.shape == (h_f * w_f, cfg.image.fine_dim)
    assert pcd_f.shape == (len(pts[0]), cfg.point.fine_dim)
    for t in (img_c, pcd_c, img_f, pcd_f):
        np.testing.assert_allclose(t.norm(dim=1).numpy(), 1.0, atol=1e-5)


def test_kpconv_ignores_padding():
    torch.manual_seed(0)
    conv = KPConv(4, 6, 15, radius=0.25, sigma=0.2)
    s_pts = torch.rand(30, 3)
    s_feats = torch.rand(30, 4)
    q = s_pts[:5]
    nb = torch.stack([torch.randperm(30)[:8] for _ in range(5)])
    padded = torch.cat([nb, torch.full((5, 4), 30)], dim=1)
    torch.testing.assert_close(conv(q, s_pts, s_feats, nb), conv(q, s_pts, s_feats, padded))
    g = gather_padded(s_feats, padded)
    assert g.shape == (5, 12, 4) and torch.all(g[:, 8:] == 0)


def test_ground_truth_is_consistent_with_the_metrics(cfg, sample):
    """Ground-truth pairs mapped to original pixels are all IR inliers; overlaps have positives only for
    patches with depth, and the fine candidates mark the partner as the only positive."""
    t = sample.targets
    assert len(t["gt_pixel"]) > 50
    w_f = cfg.image.fine_hw[1]
    pix_f = np.stack([t["gt_pixel"] % w_f, t["gt_pixel"] // w_f], 1)  # integer fine-grid pixels
    K_f = geometry.scale_intrinsics(sample.K_input, cfg.image.fine_stride)
    pts = sample.pyramid.points[0][t["gt_point"]]
    assert metrics.inlier_ratio(pix_f, pts, sample.depth_f, K_f, sample.T_camera_from_cloud) == 1.0
    ov = t["overlaps"]
    assert ov.shape == (len(sample.img_patch_mask), len(sample.pyramid.points[-1]))
    assert ov.max() <= 1.0 + 1e-6 and (ov > 0.3).sum() > 10
    assert not (ov[~sample.img_patch_mask] > 0).any()
    assert t["pix_pos"].sum(1).tolist() == [1] * len(t["pixel"])
    assert not (t["pix_pos"] & t["pix_neg"]).any() and not (t["pt_pos"] & t["pt_neg"]).any()
    assert t["pt_pos"].sum(1).max() == 1


def test_augmentation_compensates_the_pose():
    rng = np.random.default_rng(0)
    pts = rng.uniform(-1, 1, (100, 3)).astype(np.float32)
    T = geometry.make_pose(geometry.axis_angle_to_matrix(np.array([0.1, 0.2, 0.3])), np.array([0.5, 0, 2]))
    moved, T2 = augment_fragment(pts, T, rng, 10.4, 0.058, 0.0)
    np.testing.assert_allclose(
        geometry.transform_points(T2, moved), geometry.transform_points(T, pts), atol=1e-5
    )
    assert np.abs(moved - pts).max() > 1e-3


def test_fine_pixels_follow_the_pixel_convention(cfg, sample):
    """A fine cell maps to the original-image pixel its centre covers (DESIGN §3)."""
    uv = fine_pixels_original(sample, cfg)
    h_o, w_o = sample.depth.shape
    s = w_o / cfg.image.input_width * cfg.image.fine_stride
    np.testing.assert_allclose(
        uv[: cfg.image.fine_hw[1], 0], (np.arange(cfg.image.fine_hw[1]) + 0.5) * s - 0.5
    )
    np.testing.assert_allclose(grid_pixels(1, 2, 1.0), [[0, 0], [1, 0]])


def _unit(x):
    return torch.nn.functional.normalize(x, dim=1)


def test_coarse_circle_loss_prefers_aligned_features():
    cfg = LossConfig()
    torch.manual_seed(0)
    base = _unit(torch.randn(6, 16))
    overlaps = torch.eye(6) * 0.8
    mask = torch.ones(6, dtype=torch.bool)
    aligned = coarse_circle_loss(base, base.clone(), overlaps, mask, mask, cfg)
    shuffled = coarse_circle_loss(base, base[[1, 2, 3, 4, 5, 0]], overlaps, mask, mask, cfg)
    assert aligned < 0.5 * shuffled
    # masked patches / nodes do not take part: corrupting them changes nothing
    img_mask = mask.clone()
    img_mask[0] = False
    corrupted = base.clone()
    corrupted[0] = -corrupted[0]
    a = coarse_circle_loss(base, base, overlaps, img_mask, mask, cfg)
    b = coarse_circle_loss(corrupted, base, overlaps, img_mask, mask, cfg)
    torch.testing.assert_close(a, b)
    # no positive anywhere -> zero loss, still differentiable
    x = base.clone().requires_grad_(True)
    z = coarse_circle_loss(x, base, torch.zeros(6, 6), mask, mask, cfg)
    z.backward()
    assert float(z) == 0.0


def test_fine_circle_loss_prefers_matching_features():
    cfg = LossConfig()
    torch.manual_seed(1)
    img = _unit(torch.randn(10, 8))
    pcd_good = img.clone()
    pcd_bad = _unit(torch.randn(10, 8))
    pixel = torch.arange(4)
    point = torch.arange(4)
    cand = torch.stack([torch.tensor([i, (i + 1) % 10, (i + 2) % 10, 10]) for i in range(4)])  # pad = 10
    pos = torch.zeros(4, 4, dtype=torch.bool)
    pos[:, 0] = True
    neg = torch.zeros(4, 4, dtype=torch.bool)
    neg[:, 1:3] = True
    args = (pixel, point, cand, pos, neg, cand, pos, neg, cfg)
    good = fine_circle_loss(img, pcd_good, *args)
    bad = fine_circle_loss(img, pcd_bad, *args)
    assert good < bad


def _with_fine_context(cfg):
    import dataclasses

    return cfg.replace(transformer=dataclasses.replace(cfg.transformer, fine_context=True))


@pytest.mark.slow
@pytest.mark.parametrize("variant", ["plain", "fine_context", "geometry", "fixes"])
def test_export_tiny_network_to_onnx_dynamic_points(cfg, sample, tmp_path, variant):
    """The dynamo exporter with dynamic point counts; onnxruntime matches torch on another cloud."""
    ort = pytest.importorskip("onnxruntime")
    torch.manual_seed(0)
    if variant == "fine_context":
        cfg = _with_fine_context(cfg)
    if variant == "geometry":
        cfg = cfg.replace(point=dataclasses.replace(cfg.point, geometry=True))
    if variant == "fixes":  # issue 26: input norm, encodings on the tokens, normalised context, idw decoder
        cfg = _with_fine_context(cfg)
        cfg = cfg.replace(
            transformer=dataclasses.replace(
                cfg.transformer, input_norm=True, pos_mode="tokens", fine_context_norm=True
            ),
            point=dataclasses.replace(cfg.point, upsampling="idw"),
        )
    net = Stage1Net(cfg).eval()
    # the context / geometry layers start at zero: make them matter
    if variant == "fine_context":
        for layer in (net.img_ctx, net.pcd_ctx):
            torch.nn.init.normal_(layer.weight)
    if variant == "geometry":
        torch.nn.init.normal_(net.point_backbone.geometry_in.weight)
    n = [torch.export.Dim(f"n{i}", min=4) for i in range(cfg.point.num_stages)]
    L = cfg.point.num_stages
    dyn = ({}, [{0: d} for d in n], [{0: d} for d in n], [{0: n[i + 1]} for i in range(L - 1)],
           [{0: n[i]} for i in range(L - 1)])  # fmt: skip
    prog = torch.onnx.export(net, torch_inputs(sample), dynamo=True, dynamic_shapes=dyn)
    path = tmp_path / "stage1.onnx"
    prog.save(str(path))
    rgb, depth, cloud, K, T = toy_pair(128, 160, seed=5)
    other = prepare_sample(rgb, depth, cloud[::2], K, T, cfg, train=False, rng=np.random.default_rng(1))
    assert len(other.pyramid.points[0]) != len(sample.pyramid.points[0])
    inputs = torch_inputs(other)
    with torch.no_grad():
        ref = [t.numpy() for t in net(*inputs)]
    sess = ort.InferenceSession(str(path), providers=["CPUExecutionProvider"])
    flat = [inputs[0]] + [t for group in inputs[1:] for t in group]
    feed = {i.name: t.numpy() for i, t in zip(sess.get_inputs(), flat)}
    outs = sess.run(None, feed)
    for a, b in zip(outs, ref):
        assert a.shape == b.shape
        assert np.abs(a - b).max() <= 1e-4 * max(1.0, np.abs(b).max())


@pytest.mark.parametrize("search", ["pyramid", "all"])
def test_fine_context_starts_neutral_and_interpolates(cfg, sample, search):
    """transformer.fine_context: zero-initialised, so a net loaded from one without it gives the same
    features; with weights, a point on a node takes that node's token, points between nodes a blend, and the
    image context is the bilinear upsampling of the patch tokens; both node searches
    (transformer.fine_context_search)."""
    torch.manual_seed(0)
    base = Stage1Net(cfg).eval()
    ctx_cfg = _with_fine_context(cfg)
    net = Stage1Net(
        ctx_cfg.replace(transformer=dataclasses.replace(ctx_cfg.transformer, fine_context_search=search))
    ).eval()
    missing, unexpected = net.load_state_dict(base.state_dict(), strict=False)
    assert sorted(missing) == ["img_ctx.bias", "img_ctx.weight", "pcd_ctx.bias", "pcd_ctx.weight"]
    assert not unexpected
    inputs = torch_inputs(sample)
    with torch.no_grad():
        for a, b in zip(base(*inputs), net(*inputs)):
            torch.testing.assert_close(a, b)
    for layer in (net.img_ctx, net.pcd_ctx):
        torch.nn.init.normal_(layer.weight)
    d = cfg.transformer.d_model
    nodes = torch.tensor([[0.0, 0, 0], [1.0, 0, 0], [0, 2.0, 0], [0, 0, 3.0]])
    points = [torch.tensor([[0.0, 0, 0], [0.5, 0, 0], [0.25, 0, 0]]), nodes]
    neighbors = [None, torch.argsort(torch.cdist(nodes, nodes), dim=1)]  # every node, nearest first
    upsampling = [torch.argmin(torch.cdist(points[0], nodes), dim=1)]
    pcd_tok, img_tok = torch.randn(4, d), torch.randn(6, d)
    with torch.no_grad():
        img, pcd = net.fine_context(img_tok, pcd_tok, (2, 3), (4, 6), points, neighbors, upsampling)
        node_ctx, img_ctx = net.pcd_ctx(pcd_tok), net.img_ctx(img_tok)
    for i, dist in enumerate([torch.tensor([0.0, 1.0, 2.0]), torch.tensor([0.5, 0.5, 4.25**0.5])]):
        w = 1.0 / (dist + 1e-3)  # the 3 nearest nodes 0, 1, 2 of points 0 and 1
        torch.testing.assert_close(pcd[i], (w[:, None] * node_ctx[:3]).sum(0) / w.sum())
    assert (pcd[0] - node_ctx[0]).norm() < 0.01 * node_ctx[0].norm()  # on a node: that node's token
    assert not torch.allclose(pcd[1], pcd[2], atol=1e-3)  # varies inside the node's region
    grid = img_ctx.T.reshape(1, -1, 2, 3)
    ref = torch.nn.functional.interpolate(grid, size=(4, 6), mode="bilinear", align_corners=False)
    torch.testing.assert_close(img, ref.flatten(2)[0].T)


def test_output_features_ignore_a_shared_component(cfg):
    """center_features: rows that share one direction (plus small differences) come out spread, not collapsed,
    and one row of huge norm cannot carry the mean (both were how training collapsed)."""
    net = Stage1Net(cfg)
    torch.manual_seed(0)
    x = torch.randn(1, 16) + 0.01 * torch.randn(200, 16)
    out = net.unit(x)
    assert out.norm(dim=1).allclose(torch.ones(200), atol=1e-5)
    assert float((out @ out.T).mean()) < 0.05  # raw rows: cosine ~1
    y = torch.randn(200, 16)
    scaled = y.clone()
    scaled[0] *= 1000.0
    torch.testing.assert_close(net.unit(y), net.unit(scaled), atol=1e-5, rtol=1e-5)


def test_fine_stats_separates_oracle_features_from_chance(cfg, sample):
    """Features that are random Fourier features of each pixel's / point's camera-frame position (cosine ~
    a 2 cm Gaussian kernel of the 3D distance) must match far above chance; their negation far below."""
    from grip import geometry
    from model.data import coarse_overlaps_of
    from tools.match_check import fine_stats

    K_f = geometry.scale_intrinsics(sample.K_input, cfg.image.fine_stride)
    h_f, w_f = sample.depth_f.shape
    v, u = np.divmod(np.arange(h_f * w_f), w_f)
    pix_cam = geometry.backproject_pixels(np.stack([u, v], 1), sample.depth_f.reshape(-1), K_f)
    pts_cam = geometry.transform_points(sample.T_camera_from_cloud, sample.pyramid.points[0])
    rng = np.random.default_rng(0)
    W, b = rng.normal(scale=1 / 0.02, size=(3, 512)), rng.uniform(0, 2 * np.pi, 512)

    def rff(x):
        f = np.cos(x @ W + b)
        return (f / np.linalg.norm(f, axis=1, keepdims=True)).astype(np.float32)

    ov = coarse_overlaps_of(sample, cfg)
    oracle = fine_stats(rff(pix_cam), rff(pts_cam), sample, cfg, ov)
    anti = fine_stats(rff(pix_cam), -rff(pts_cam), sample, cfg, ov)
    # (the tiny config's 15 cm points leave many pixels without a point within the 5 cm IR radius)
    assert oracle["fine_ir"] > 0.5 and oracle["fine_ir"] > 10 * oracle["chance"]
    assert anti["fine_ir"] < oracle["chance"] and anti["chance"] == oracle["chance"]


def test_fine_negatives_above_on_hand_made_features():
    from tools.match_check import fine_negatives_above

    img = np.eye(3, dtype=np.float32)[:1]  # one pixel anchor
    pts = np.array([[1, 0, 0], [0.6, 0.8, 0], [0, 1, 0], [0, 0, 1]], np.float32)
    t = {"pixel": np.array([0]), "pix_cand": np.array([[0, 1, 2, 3, 4]]),  # 4 = padding
         "pix_neg": np.array([[False, True, True, True, False]])}  # fmt: skip
    assert fine_negatives_above(img, pts, t) == 0.0  # the partner (point 0) beats every negative
    t["pix_cand"] = np.array([[2, 1, 0, 3, 4]])  # partner = point 2 (cosine 0): points 1 and 0 are above it
    assert abs(fine_negatives_above(img, pts, t) - 2 / 3) < 1e-6
    assert abs(fine_negatives_above(img, pts, t, np.array([True])) - 2 / 3) < 1e-6
    assert np.isnan(fine_negatives_above(img, pts, t, np.array([False])))  # no anchor selected


def test_coarse_stats_hub_and_rank_on_hand_made_features():
    from tools.match_check import coarse_stats

    eye = np.eye(4, dtype=np.float32)
    overlaps = np.eye(4, dtype=np.float32)  # patch i overlaps node i
    masks = np.ones(4, bool), np.ones(4, bool)
    perfect = coarse_stats(eye, eye, overlaps, *masks)
    assert perfect["hub"] == 0.25 and perfect["rank"] == 0.0
    hub_nodes = np.tile(np.array([[1.0, 0.0, 0.0, 0.0]], np.float32), (4, 1))
    hub_nodes[1:] = eye[1:] * 0.0 + np.array([0.0, 0.0, 0.0, 1.0])  # node 0 is everyone's nearest
    img = np.full((4, 4), 0.5, np.float32)
    img[:, 0] = 1.0
    collapsed = coarse_stats(img / np.linalg.norm(img, axis=1, keepdims=True), hub_nodes, overlaps, *masks)
    assert collapsed["hub"] == 1.0 and collapsed["rank"] > 0.0


def test_coarse_prior_from_right_coarse_matches_is_near_the_truth(cfg, sample):
    from grip.runtime.matching import Correspondences, coarse_correspondences
    from model.data import coarse_overlaps_of
    from model.inference import coarse_prior, original_pixels

    ov = coarse_overlaps_of(sample, cfg)
    img = np.nonzero(ov.max(axis=1) > 0.3)[0]
    pcd = ov[img].argmax(axis=1)
    assert len(img) >= 8
    empty = np.zeros(0, np.int64)
    m = Correspondences(empty, empty, np.zeros(0, np.float32), img, pcd, np.ones(len(img), np.float32))
    # the pairs are (patch centre in original pixels, node)
    h_c, w_c = cfg.image.coarse_hw
    centres = original_pixels(grid_pixels(h_c, w_c, cfg.image.coarse_stride), sample, cfg)
    pix, pts, sc = coarse_correspondences(m, centres, sample.pyramid.points[-1])
    np.testing.assert_allclose(pix, centres[img])
    np.testing.assert_allclose(pts, sample.pyramid.points[-1][pcd])
    T = coarse_prior(m, sample, cfg, threshold=8.0)
    assert T is not None
    rmse = metrics.registration_rmse(sample.eval_points, sample.T_camera_from_cloud, T)
    assert rmse < 0.25  # a coarse pose: within about a node size of the truth
    wrong = Correspondences(empty, empty, np.zeros(0, np.float32), img, np.roll(pcd, len(pcd) // 2), sc)
    T_wrong = coarse_prior(wrong, sample, cfg, threshold=8.0)
    assert (
        T_wrong is None
        or metrics.registration_rmse(sample.eval_points, sample.T_camera_from_cloud, T_wrong) > rmse
    )


def test_training_and_evaluation_voxelise_then_cap_the_same_way(cfg):
    from grip.data.toy import toy_pair
    from model.data import prepare_sample

    rgb, depth, cloud, K, T = toy_pair(128, 160, seed=0)
    pc = dataclasses.replace(cfg.point, train_points=None, max_points=len(cloud) // 8)
    c = cfg.replace(point=pc, train=dataclasses.replace(cfg.train, augment=False))
    rng = np.random.default_rng(0)
    tr = prepare_sample(rgb, depth, cloud, K, T, c, train=True, rng=rng, with_targets=False)
    ev = prepare_sample(rgb, depth, cloud, K, T, c, train=False, rng=rng)
    for a, b in zip(tr.pyramid.points, ev.pyramid.points):
        np.testing.assert_array_equal(a, b)
    assert len(tr.pyramid.points[0]) <= pc.max_points


def test_fine_global_circle_loss_prefers_matching_features():
    from model.losses import fine_global_circle_loss

    gen = torch.Generator().manual_seed(0)
    s, c = 12, 16
    base = torch.nn.functional.normalize(torch.randn(s, c, generator=gen), dim=1)
    img_f = torch.cat([base, torch.zeros(4, c)])
    pos, neg = torch.eye(s, dtype=torch.bool), ~torch.eye(s, dtype=torch.bool)
    idx = torch.arange(s)
    good = fine_global_circle_loss(img_f, base, idx, idx, pos, neg, LossConfig())
    shuffled = base[torch.roll(idx, 3)]
    bad = fine_global_circle_loss(img_f, shuffled, idx, idx, pos, neg, LossConfig())
    assert float(good) < float(bad)
    empty = fine_global_circle_loss(img_f, base, idx[:0], idx[:0], pos[:0, :0], neg[:0, :0], LossConfig())
    assert float(empty) == 0.0


def test_global_fine_targets_pair_every_sample(cfg, sample):
    t = sample.targets
    s = len(t["pixel"])
    assert t["glob_pos"].shape == t["glob_neg"].shape == (s, s)
    assert t["glob_pos"].diagonal().all() and not (t["glob_pos"] & t["glob_neg"]).any()
    assert t["glob_neg"].mean() > 0.5  # most sampled pairs are far apart


def test_planarity_stats_split_the_inliers_by_the_geometry_of_their_points(sample):
    """Correct matches on the "non-planar" level-0 points and wrong ones (pixels 40 px off) on the others:
    every inlier is non-planar and the planar IR is 0. (The tiny config's 15-cm points are too sparse for
    benchmarks.planarity's 12.5-cm neighbourhoods, so the flags are given: the points left of the median.)"""
    from grip import geometry
    from tools.match_check import planarity_stats

    pts = sample.pyramid.points[0].astype(np.float64)
    flag = pts[:, 0] < np.median(pts[:, 0])
    uv, z = geometry.project(geometry.transform_points(sample.T_camera_from_cloud, pts), sample.K)
    h, w = sample.depth.shape
    keep = (z > 0) & (uv[:, 0] > 45) & (uv[:, 0] < w - 45) & (uv[:, 1] > 0) & (uv[:, 1] < h - 1)
    assert flag[keep].any() and (~flag[keep]).any()
    pixels = uv[keep] + np.where(flag[keep], 0.0, 40.0)[:, None] * np.array([1.0, 0.0])
    out = planarity_stats(sample, pixels, pts[keep], flag)
    assert out["ir_planar"] == 0.0 and out["inliers_nonplanar"] == 1.0 and out["ir_nonplanar"] > 0.5
    assert out["nonplanar_matches"] == pytest.approx(flag[keep].mean())
    assert out["nonplanar_points"] == pytest.approx(flag.mean())
