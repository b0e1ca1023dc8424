"""The depth / normal head (issue 12 item 7): the normals of a depth map against their loop oracle and a
plane's true normal, the losses, and that the head trains the image branch without entering forward."""

import dataclasses

import numpy as np
import pytest

from model.targets import depth_normals, depth_normals_reference

K = np.array([[60.0, 0.0, 39.5], [0.0, 58.0, 29.5], [0.0, 0.0, 1.0]])


def plane_depth(normal: np.ndarray, offset: float, h: int = 60, w: int = 80) -> np.ndarray:
    """Depth (h, w) of the plane normal . X = offset seen by K (pixels at integer coordinates)."""
    v, u = np.mgrid[0:h, 0:w].astype(np.float64)
    rays = np.stack([(u - K[0, 2]) / K[0, 0], (v - K[1, 2]) / K[1, 1], np.ones_like(u)], -1)
    return offset / (rays @ normal)


def test_depth_normals_match_the_loop_oracle_on_seeded_random_depth():
    rng = np.random.default_rng(3)
    depth = 2.0 + 0.05 * rng.standard_normal((24, 32))
    depth[rng.random(depth.shape) < 0.1] = 0.0  # holes
    depth[:, 20:] += 1.0  # an occlusion edge
    fast, ok = depth_normals(depth, K)
    ref, ok_ref = depth_normals_reference(depth, K)
    assert np.array_equal(ok, ok_ref) and 0.3 < ok.mean() < 0.9
    np.testing.assert_allclose(fast, ref, atol=1e-6)
    assert not ok[:, 19:21].any()  # the edge's pixels have no normal
    assert not ok[0].any() and not ok[:, -1].any()  # nor the border


def test_depth_normals_of_a_tilted_plane_are_its_normal_facing_the_camera():
    n = np.array([0.3, -0.4, -1.0])
    n /= np.linalg.norm(n)
    normals, ok = depth_normals(plane_depth(n, -2.0), K)  # n . X = -2: the plane faces the camera
    assert ok[1:-1, 1:-1].all()
    np.testing.assert_allclose(normals[ok], np.broadcast_to(n, (ok.sum(), 3)), atol=1e-6)
    flipped, _ = depth_normals(plane_depth(-n, 2.0), K)  # the same plane, normal given the other way
    np.testing.assert_allclose(flipped[ok], normals[ok], atol=1e-6)


@pytest.fixture(scope="module")
def aux_cfg(cfg):
    return cfg.replace(
        image=dataclasses.replace(cfg.image, aux_head=True),
        loss=dataclasses.replace(cfg.loss, aux_depth_weight=0.5, aux_normal_weight=0.25),
    )


def test_aux_weights_and_the_head_go_together(cfg):
    from grip.errors import GripInputError

    with pytest.raises(GripInputError, match="image.aux_head"):
        cfg.replace(loss=dataclasses.replace(cfg.loss, aux_depth_weight=0.1))
    with pytest.raises(GripInputError, match="image.aux_head"):  # nor the head without them
        cfg.replace(image=dataclasses.replace(cfg.image, aux_head=True))


@pytest.mark.torch
def test_aux_losses_are_zero_for_the_truth_and_ignore_pixels_without_depth():
    import torch

    from model.config import LossConfig
    from model.losses import aux_losses

    depth = torch.tensor([2.0, 0.0, 3.0])
    normal = torch.nn.functional.normalize(torch.tensor([[0.0, 0, -1], [1, 0, 0], [0, 1, -1]]), dim=1)
    t = {"aux_depth": depth, "aux_normal": normal, "aux_normal_valid": torch.tensor([True, False, True])}
    lc = LossConfig(aux_depth_weight=0.5, aux_normal_weight=2.0)
    log_pred = torch.log(torch.tensor([2.0, 99.0, 3.0]))
    wrong_normal = torch.stack([normal[0], -normal[1], normal[2]])  # wrong only where it is not valid
    total, d, n = aux_losses(log_pred, wrong_normal, t, lc)
    assert float(total) == pytest.approx(0.0, abs=1e-6)
    total, d, n = aux_losses(log_pred + 0.1, -normal, t, lc)
    assert float(d) == pytest.approx(0.1, abs=1e-6) and float(n) == pytest.approx(2.0, abs=1e-6)
    assert float(total) == pytest.approx(0.5 * 0.1 + 2.0 * 2.0, abs=1e-5)


@pytest.mark.torch
@pytest.mark.usefixtures("one_torch_thread")
def test_the_head_trains_the_image_branch_and_stays_out_of_forward(aux_cfg, cfg):
    import torch

    from grip.data.toy import toy_pair
    from model.data import prepare_sample
    from model.inference import torch_inputs
    from model.stage1 import Stage1Net
    from model.train import Stage1Training, target_tensors

    torch.manual_seed(0)
    rgb, depth, cloud, K_toy, T = toy_pair(128, 160, seed=0)
    sample = prepare_sample(rgb, depth, cloud, K_toy, T, aux_cfg, train=True, rng=np.random.default_rng(0))
    assert sample.targets["aux_normal_valid"].mean() > 0.5
    net = Stage1Net(aux_cfg)
    wrapper = Stage1Training(net)
    inputs, targets = torch_inputs(sample), target_tensors(sample)
    out = wrapper(inputs, targets)
    circle = aux_cfg.loss.coarse_weight * out["coarse"] + aux_cfg.loss.fine_weight * out["fine"]
    expected = circle + 0.5 * out["aux_depth"] + 0.25 * out["aux_normal"]
    assert float(out["loss"].detach()) == pytest.approx(float(expected.detach()), rel=1e-5)
    # the aux terms alone reach the head and, through the fine map, the image backbone, not the points
    (0.5 * out["aux_depth"] + 0.25 * out["aux_normal"]).backward()
    grads = {k: p.grad for k, p in net.named_parameters()}
    assert all(grads[k] is not None and grads[k].abs().sum() > 0 for k in grads if k.startswith("aux_head."))
    assert any(
        g is not None and g.abs().sum() > 0 for k, g in grads.items() if k.startswith("image_backbone.")
    )
    assert all(g is None for k, g in grads.items() if k.startswith("point_backbone."))
    # the aux loss falls when it is trained
    opt = torch.optim.Adam(net.parameters(), lr=1e-3)
    first = None
    for _ in range(15):
        out = wrapper(inputs, targets)
        aux = float((out["aux_depth"] + out["aux_normal"]).detach())
        first = aux if first is None else first
        opt.zero_grad()
        out["loss"].backward()
        opt.step()
    assert aux < 0.7 * first
    # forward (what is exported) is the network without the head: the same outputs from the same weights
    plain = Stage1Net(cfg)
    plain.load_state_dict({k: v for k, v in net.state_dict().items() if not k.startswith("aux_head.")})
    net.eval(), plain.eval()
    with torch.no_grad():
        for a, b in zip(net(*inputs), plain(*inputs)):
            torch.testing.assert_close(a, b)


@pytest.mark.torch
@pytest.mark.usefixtures("one_torch_thread")
def test_grip_train_logs_the_aux_losses(bench, tmp_path):
    from pathlib import Path

    from grip.cli import main

    tiny = Path(__file__).resolve().parents[1] / "configs" / "tiny.yaml"
    cfg = tmp_path / "aux.yaml"
    cfg.write_text(f"base: {tiny}\nname: tiny-aux\nimage:\n  aux_head: true\n"
                   "loss:\n  aux_depth_weight: 0.5\n  aux_normal_weight: 0.5\n")  # fmt: skip
    run = tmp_path / "run"
    args = f"train --config {cfg} --bench {bench} --stage 1 --out {run} --quiet".split()
    assert main([*args, "--max-steps", "2"]) == 0
    header, *rows = (run / "log.csv").read_text().splitlines()
    assert header.split(",")[-2:] == ["aux_depth", "aux_normal"] and len(rows) == 2
    assert all(float(r.split(",")[-1]) > 0 for r in rows)
    assert main([*args, "--resume", "--max-steps", "3"]) == 0  # resumes with the head and its Adam state
    assert len((run / "log.csv").read_text().splitlines()) == 4
