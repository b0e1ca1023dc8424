"""The torch splat (model.splat): agreement with the NumPy kernel, gradients (gradcheck, custom op vs
plain autograd), torch.library.opcheck, hard projection and the covariance helper."""

from __future__ import annotations

import numpy as np
import pytest

torch = pytest.importorskip("torch")

from grip import splat as np_splat  # noqa: E402
from grip.splat import gaussian_splat as np_gaussian_splat  # noqa: E402
from grip.splat import random_splat_inputs  # noqa: E402
from model import splat as ms  # noqa: E402

NAMES = ("means", "covariances", "opacities", "features", "K", "T_camera_from_world")


def to_torch(inp: dict, dtype=torch.float32, requires_grad: bool = False) -> dict:
    return {k: torch.tensor(np.asarray(inp[k]), dtype=dtype).requires_grad_(requires_grad) for k in NAMES}


def rel_err(got, ref) -> float:
    got, ref = np.asarray(got, np.float64), np.asarray(ref, np.float64)
    return float(np.abs(got - ref).max() / max(np.abs(ref).max(), 1e-30))


def behind_camera(inp: dict, idx: list[int]) -> dict:
    """Move primitives ``idx`` behind the camera (masked by the op)."""
    out = {k: np.array(v, copy=True) for k, v in inp.items()}
    T = out["T_camera_from_world"]
    p = out["means"].astype(np.float64) @ T[:3, :3].T + T[:3, 3]
    p[idx, 2] = -np.abs(p[idx, 2]) - 0.5
    out["means"] = ((p - T[:3, 3]) @ T[:3, :3]).astype(np.float32)
    return out


@pytest.mark.parametrize(
    "n, c, h, w, seed", [(1, 1, 5, 6, 0), (20, 3, 8, 11, 1), (150, 16, 17, 23, 2), (300, 4, 34, 45, 3)]
)
def test_torch_op_matches_numpy(n, c, h, w, seed):
    inp = behind_camera(random_splat_inputs(n, c, h, w, seed=seed, scale=(0.02, 0.3)), [0])
    f_np, a_np = np_gaussian_splat(**inp, height=h, width=w)
    f_t, a_t = ms.gaussian_splat(**to_torch(inp), height=h, width=w)
    assert f_t.dtype == torch.float32 and f_t.shape == (c, h, w) and a_t.shape == (h, w)
    if np.abs(f_np).max() > 0:
        assert rel_err(f_t, f_np) <= 1e-5
    assert np.abs(a_t.numpy() - a_np).max() <= 1e-5
    f_p, a_p = ms.splat_function(**to_torch(inp), height=h, width=w)
    torch.testing.assert_close(f_p, f_t, rtol=0, atol=0)
    torch.testing.assert_close(a_p, a_t, rtol=0, atol=0)


@pytest.mark.parametrize(
    "case",
    ["n0", "all_behind", "opacity_extremes", "tiny", "huge", "attributes", "extreme"],
)
def test_torch_edge_cases_match_numpy(case):
    h, w = 6, 7
    inp = random_splat_inputs(12, 2, h, w, seed=4)
    kw = {}
    if case == "n0":
        inp = random_splat_inputs(0, 3, h, w, seed=4)
    elif case == "all_behind":
        inp = behind_camera(inp, list(range(12)))
    elif case == "opacity_extremes":
        inp["opacities"][:6] = 0.0
        inp["opacities"][6:] = 1.0
    elif case == "tiny":
        inp["covariances"][:] = np.eye(3, dtype=np.float32) * 1e-12
    elif case == "huge":
        inp["covariances"][:] = np.eye(3, dtype=np.float32) * 1e4
    elif case == "attributes":
        kw = {"near": 2.0, "eps2d": 0.05, "alpha_max": 0.5}
    elif case == "extreme":  # finite but absurd: masked or negligible, never NaN
        inp["T_camera_from_world"] = np.eye(4)
        inp["means"][:] = [[0.0, 0.0, 2.0]]
        inp["means"][3] = [3e38, 1.0, 1.0]
        inp["means"][5] = [0.0, 0.0, 0.010001]
        inp["covariances"][6] = np.eye(3) * 3e38
    f_np, a_np = np_gaussian_splat(**inp, height=h, width=w, **kw)
    f_t, a_t = ms.gaussian_splat(**to_torch(inp), height=h, width=w, **kw)
    assert f_t.shape == f_np.shape
    assert torch.isfinite(f_t).all() and torch.isfinite(a_t).all()
    scale = max(float(np.abs(f_np).max()), 1.0)
    assert float(np.abs(f_t.numpy() - f_np).max()) <= 1e-5 * scale
    assert float(np.abs(a_t.numpy() - a_np).max()) <= 1e-5
    if case in ("n0", "all_behind"):
        assert not f_t.any() and not a_t.any()


def small_float64_case(seed: int = 0):
    """4 primitives (one behind the camera) on a 3x4 grid; opacities away from the alpha_max kink."""
    inp = random_splat_inputs(4, 2, 3, 4, seed=seed, scale=(0.1, 0.4), spread=0.0)
    inp["opacities"] = np.random.default_rng(seed).uniform(0.2, 0.8, 4).astype(np.float32)
    return behind_camera(inp, [2])


def test_gradcheck_float64_all_inputs():
    t = to_torch(small_float64_case(), dtype=torch.float64, requires_grad=True)
    fn = lambda *xs: ms.gaussian_splat(*xs, 3, 4)  # noqa: E731
    assert torch.autograd.gradcheck(fn, tuple(t[k] for k in NAMES), eps=1e-6, atol=1e-5, rtol=1e-4)
    f, a = fn(*(t[k] for k in NAMES))
    assert a.max() > 0.01  # the primitives are actually visible, so the check is not vacuous


@pytest.mark.parametrize("dtype", [torch.float64, torch.float32])
def test_op_gradients_equal_plain_autograd(dtype):
    inp = random_splat_inputs(30, 3, 7, 9, seed=5, scale=(0.05, 0.3))
    inp = behind_camera(inp, [1, 7])
    a, b = to_torch(inp, dtype, True), to_torch(inp, dtype, True)
    gen = torch.Generator().manual_seed(0)
    gf = torch.randn(3, 7, 9, generator=gen, dtype=dtype)
    ga = torch.randn(7, 9, generator=gen, dtype=dtype)
    f1, a1 = ms.gaussian_splat(**a, height=7, width=9)
    ((f1 * gf).sum() + (a1 * ga).sum()).backward()
    f2, a2 = ms.splat_function(**b, height=7, width=9)
    ((f2 * gf).sum() + (a2 * ga).sum()).backward()
    for k in NAMES:
        assert a[k].grad is not None and torch.isfinite(a[k].grad).all(), k
        torch.testing.assert_close(a[k].grad, b[k].grad, rtol=1e-6, atol=1e-9)
    assert a["means"].grad.abs().sum() > 0 and a["features"].grad.abs().sum() > 0
    assert not a["means"].grad[[1, 7]].any()  # masked primitives get no gradient
    assert not a["features"].grad[[1, 7]].any()


def test_backward_with_partial_requirements_and_unused_output():
    inp = to_torch(random_splat_inputs(10, 2, 5, 6, seed=6))
    inp["features"].requires_grad_(True)
    feat, _alpha = ms.gaussian_splat(**inp, height=5, width=6)
    feat.sum().backward()  # alpha unused: its gradient arrives as None
    ref = to_torch(random_splat_inputs(10, 2, 5, 6, seed=6))
    ref["features"].requires_grad_(True)
    ms.splat_function(**ref, height=5, width=6)[0].sum().backward()
    torch.testing.assert_close(inp["features"].grad, ref["features"].grad)
    assert inp["means"].grad is None


def test_opcheck_with_masked_primitives():
    t = to_torch(small_float64_case(1), dtype=torch.float64, requires_grad=True)
    args = (*(t[k] for k in NAMES), 3, 4, 0.01, 0.3, 0.99)
    result = torch.library.opcheck(torch.ops.grip.gaussian_splat.default, args)
    assert all(v == "SUCCESS" for v in result.values()), result


def test_fake_tensor_shapes():
    from torch._subclasses.fake_tensor import FakeTensorMode

    with FakeTensorMode():
        t = {k: torch.empty(s) for k, s in zip(NAMES, [(7, 3), (7, 3, 3), (7,), (7, 5), (3, 3), (4, 4)])}
        f, a = torch.ops.grip.gaussian_splat(**t, height=6, width=8)
        assert f.shape == (5, 6, 8) and a.shape == (6, 8)


def test_hard_projection_matches_numpy_and_passes_feature_gradients():
    inp = random_splat_inputs(200, 3, 6, 8, seed=8, spread=0.3)
    inp = behind_camera(inp, [0, 5])
    f_np, a_np = np_splat.hard_projection(**inp, height=6, width=8)
    t = to_torch(inp)
    t["features"].requires_grad_(True)
    f_t, a_t = ms.hard_projection(**t, height=6, width=8)
    np.testing.assert_array_equal(f_t.detach().numpy(), f_np)
    np.testing.assert_array_equal(a_t.numpy(), a_np)
    f_t.sum().backward()
    winners = (t["features"].grad != 0).any(dim=1).sum()
    assert int(winners) == int(a_np.sum())  # each written pixel has exactly one contributing primitive
    f0, a0 = ms.hard_projection(**to_torch(random_splat_inputs(0, 3, 4, 4)), height=4, width=4)
    assert f0.shape == (3, 4, 4) and not a0.any()


def test_covariance_helper_matches_numpy():
    rng = np.random.default_rng(9)
    r6, s = rng.normal(size=(40, 6)), rng.normal(size=(40, 3)) * 3
    q_t = ms.rotation_from_6d(torch.tensor(r6))
    np.testing.assert_allclose(q_t.numpy(), np_splat.rotation_from_6d(r6), atol=1e-12)
    cov_t = ms.covariance_from_6d(torch.tensor(r6), torch.tensor(s))
    np.testing.assert_allclose(cov_t.numpy(), np_splat.covariance_from_6d(r6, s), rtol=1e-9, atol=1e-12)
    cov32 = ms.covariance_from_6d(torch.tensor(r6, dtype=torch.float32), torch.tensor(s, dtype=torch.float32))
    np.testing.assert_allclose(cov32.numpy(), np_splat.covariance_from_6d(r6, s), rtol=1e-5, atol=1e-6)
    r6_t = torch.tensor(r6, requires_grad=True)
    ms.covariance_from_6d(r6_t, torch.tensor(s)).sum().backward()
    assert torch.isfinite(r6_t.grad).all()
