"""point.geometry: the level-0 neighbourhood shape fed to the point backbone (model.kpconv.local_geometry)."""

import dataclasses

import numpy as np
import pytest

torch = pytest.importorskip("torch")

from grip.runtime.pyramid import radius_neighbors  # noqa: E402
from model.inference import torch_inputs  # noqa: E402
from model.kpconv import GEOMETRY_DIM, local_geometry, local_geometry_reference  # noqa: E402
from model.stage1 import Stage1Net  # noqa: E402

pytestmark = [pytest.mark.torch, pytest.mark.usefixtures("one_torch_thread")]


def _with_geometry(cfg):
    return cfg.replace(point=dataclasses.replace(cfg.point, geometry=True))


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_local_geometry_matches_the_loop_oracle(seed):
    rng = np.random.default_rng(seed)
    pts = rng.uniform(-0.5, 0.5, (300, 3)).astype(np.float32)
    pts[:100, 2] = 0.0  # a plane among the scatter
    nb = radius_neighbors(pts, pts, 0.2, 12)
    assert (nb == len(pts)).any()  # some padded slots
    got = local_geometry(torch.from_numpy(pts), torch.from_numpy(nb), 0.2).numpy()
    ref = local_geometry_reference(pts, nb, 0.2)
    assert got.shape == (300, GEOMETRY_DIM)
    np.testing.assert_allclose(got, ref, atol=2e-5)


def test_local_geometry_reads_planes_and_lines():
    g = np.arange(-10, 11) * 0.01
    plane = np.stack([*np.meshgrid(g, g, indexing="ij"), np.zeros((21, 21))], -1).reshape(-1, 3)
    line = np.stack([g, np.zeros_like(g), np.zeros_like(g)], 1) + [0.0, 1.0, 0.0]
    pts = np.concatenate([plane, line]).astype(np.float32)
    nb = radius_neighbors(pts, pts, 0.035, 64)
    feats = local_geometry(torch.from_numpy(pts), torch.from_numpy(nb), 0.035).numpy()
    centre, mid_line = 220, len(plane) + 10  # the plane's centre point; the line's middle point
    np.testing.assert_allclose(feats[centre, 3:9], [0.5, 0.5, 0, 0, 0, 0], atol=1e-5)  # (I - n n^T) / 2
    np.testing.assert_allclose(feats[mid_line, 3:9], [1, 0, 0, 0, 0, 0], atol=1e-5)  # d d^T
    np.testing.assert_allclose(feats[[centre, mid_line], :3], 0.0, atol=1e-6)  # symmetric: no offset
    assert feats[0, 0] > 0.3 and feats[0, 1] > 0.3  # a corner of the plane: its neighbours lie towards +x +y
    assert feats[centre, 10] > feats[mid_line, 10]  # more neighbours on the plane than on the line


def test_geometry_starts_neutral_and_then_matters(cfg, sample):
    """Zero-initialised: a net loaded from one without point.geometry gives the same outputs; with weights
    the point features change and the image features do not."""
    torch.manual_seed(0)
    base = Stage1Net(cfg).eval()
    net = Stage1Net(_with_geometry(cfg)).eval()
    missing, unexpected = net.load_state_dict(base.state_dict(), strict=False)
    assert sorted(missing) == ["point_backbone.geometry_in.bias", "point_backbone.geometry_in.weight"]
    assert not unexpected
    inputs = torch_inputs(sample)
    with torch.no_grad():
        for a, b in zip(base(*inputs), net(*inputs)):
            torch.testing.assert_close(a, b)
        torch.nn.init.normal_(net.point_backbone.geometry_in.weight)
        out, ref = net(*inputs), base(*inputs)
    torch.testing.assert_close(out[2], ref[2])  # image fine features
    assert not torch.allclose(out[3], ref[3], atol=1e-3)  # point fine features
