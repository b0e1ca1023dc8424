"""grip::GaussianSplat in ONNX: schema registration, export of a toy model, and grip.runtime.onnx_split
running the split graph (part A in onnxruntime, the NumPy kernel, part B) against torch."""

from __future__ import annotations

import numpy as np
import onnx
import pytest
from onnx import TensorProto, helper, numpy_helper

from grip.errors import GripInputError
from grip.runtime.onnx_split import SplitSession
from grip.splat import gaussian_splat, random_splat_inputs

SPLAT_INPUTS = ["means", "covariances", "opacities", "features", "K", "T_camera_from_world"]


def rel_err(got, ref) -> float:
    got, ref = np.asarray(got, np.float64), np.asarray(ref, np.float64)
    return float(np.abs(got - ref).max() / max(np.abs(ref).max(), 1e-30))


# ----------------------------------------------------------------------------- hand-built graphs (no torch)
def _hand_graph(n_splat: int = 1, K: np.ndarray | None = None) -> onnx.ModelProto:
    """means/covariances/opacities/features/T as graph inputs, K as an initializer; outputs
    Relu(features) and the raw alpha. ``n_splat`` copies of the node (to test the checks)."""
    f32 = TensorProto.FLOAT
    inputs = [
        helper.make_tensor_value_info("means", f32, ["N", 3]),
        helper.make_tensor_value_info("covariances", f32, ["N", 3, 3]),
        helper.make_tensor_value_info("opacities", f32, ["N"]),
        helper.make_tensor_value_info("features", f32, ["N", 4]),
        helper.make_tensor_value_info("T_camera_from_world", f32, [4, 4]),
    ]
    inits = [numpy_helper.from_array(np.asarray(K, np.float32), "K")]
    nodes, outputs = [], []
    for i in range(n_splat):
        nodes.append(
            helper.make_node(
                "GaussianSplat",
                SPLAT_INPUTS,
                [f"feat{i}", f"alpha{i}"],
                domain="grip",
                height=5,
                width=7,
                near=0.01,
                eps2d=0.3,
                alpha_max=0.99,
            )  # fmt: skip
        )
        nodes.append(helper.make_node("Relu", [f"feat{i}"], [f"relu{i}"]))
        outputs += [helper.make_tensor_value_info(x, f32, None) for x in (f"relu{i}", f"alpha{i}")]
    graph = helper.make_graph(nodes, "hand", inputs, outputs, initializer=inits)
    model = helper.make_model(
        graph, opset_imports=[helper.make_opsetid("", 18), helper.make_opsetid("grip", 1)]
    )
    model.ir_version = 9
    return model


def _feeds(inp: dict) -> dict:
    return {k: np.asarray(inp[k], np.float32) for k in SPLAT_INPUTS if k != "K"}


def test_split_session_on_a_hand_built_graph_without_part_a():
    inp = random_splat_inputs(25, 4, 5, 7, seed=0, scale=(0.05, 0.3))
    sess = SplitSession(_hand_graph(K=inp["K"]))
    assert sess.part_a is None and sess.part_b is not None
    feeds = _feeds(inp)
    relu, alpha = sess.run(feeds)
    assert (sess.height, sess.width) == (5, 7)
    attrs = {"near": sess.near, "eps2d": sess.eps2d, "alpha_max": sess.alpha_max}  # float32-rounded in ONNX
    assert attrs == pytest.approx({"near": 0.01, "eps2d": 0.3, "alpha_max": 0.99})
    feat_ref, alpha_ref = gaussian_splat(**feeds, K=inp["K"].astype(np.float32), height=5, width=7, **attrs)
    np.testing.assert_array_equal(alpha, alpha_ref)
    np.testing.assert_array_equal(relu, np.maximum(feat_ref, 0))
    assert set(sess.timings) >= {"part_a", "splat", "part_b", "total", "overhead"}


def test_split_session_requires_exactly_one_node():
    K = random_splat_inputs(1, 1, 5, 7)["K"]
    model = _hand_graph(K=K)
    for n in (0, 2):
        bad = _hand_graph(n_splat=max(n, 1), K=K) if n else model
        if n == 0:
            bad = onnx.ModelProto()
            bad.CopyFrom(model)
            bad.graph.node[0].op_type = "Relu"
        with pytest.raises(GripInputError, match="exactly one"):
            SplitSession(bad)


def test_split_session_reports_missing_feeds():
    inp = random_splat_inputs(3, 4, 5, 7, seed=1)
    sess = SplitSession(_hand_graph(K=inp["K"]))
    feeds = _feeds(inp)
    del feeds["opacities"]
    with pytest.raises(GripInputError, match="opacities"):
        sess.run(feeds)


# ----------------------------------------------------------------------------- exported graphs (torch)
torch = pytest.importorskip("torch")
pytest.importorskip("onnxscript")

from torch import nn  # noqa: E402

from export.splat_op import DOMAIN, OP_TYPE, export_with_splat, register_schema  # noqa: E402
from model.splat import gaussian_splat as splat_op  # noqa: E402

H, W, C, D = 6, 9, 8, 5


class ToySplatNet(nn.Module):
    """Linear -> splat -> 1x1 conv, the toy graph of the issue."""

    def __init__(self) -> None:
        super().__init__()
        self.lin = nn.Linear(D, C)
        self.conv = nn.Conv2d(C, 3, 1)

    def forward(self, emb, means, covariances, opacities, K, T_camera_from_world):  # noqa: N803
        feat, alpha = splat_op(means, covariances, opacities, self.lin(emb), K, T_camera_from_world, H, W)
        return self.conv(feat[None])[0], alpha


class TangledNet(nn.Module):
    """Part B needs a graph input (bias) and a part-A intermediate (stats); one graph output comes from
    part A, one straight from the splat node, one from graph inputs only."""

    def __init__(self) -> None:
        super().__init__()
        self.lin = nn.Linear(D, C)
        self.lin2 = nn.Linear(C, 3)
        self.conv = nn.Conv2d(C, 3, 1)

    def forward(self, emb, means, covariances, opacities, K, T_camera_from_world, bias):  # noqa: N803
        f = torch.tanh(self.lin(emb))
        stats = self.lin2(f).mean(0)  # (3,) computed before the splat, used after it
        feat, alpha = splat_op(
            means, covariances, opacities, f, K, T_camera_from_world, H, W, 0.05, 0.2, 0.95
        )
        y = (self.conv(feat[None])[0] + bias + stats[:, None, None]) * alpha
        return y, alpha, stats, torch.relu(bias) * 2.0


def _inputs(n: int, seed: int) -> tuple:
    inp = random_splat_inputs(n, 1, H, W, seed=seed, scale=(0.05, 0.3))
    gen = torch.Generator().manual_seed(seed)
    emb = torch.randn(n, D, generator=gen)
    t = [torch.tensor(np.asarray(inp[k]), dtype=torch.float32) for k in SPLAT_INPUTS if k != "features"]
    return (emb, *t)


NAMES = ["emb", "means", "covariances", "opacities", "K", "T_camera_from_world"]


@pytest.fixture(scope="module")
def toy(tmp_path_factory):
    torch.manual_seed(0)
    net = ToySplatNet().eval()
    dim = torch.export.Dim("N", min=1)
    path = tmp_path_factory.mktemp("onnx") / "toy.onnx"
    export_with_splat(
        net, _inputs(20, 0), path, dynamic_shapes=({0: dim},) * 4 + (None, None), input_names=NAMES
    )
    return net, path


def test_register_schema_is_idempotent():
    register_schema()
    register_schema()
    assert onnx.defs.has(OP_TYPE, 1, DOMAIN)
    schema = onnx.defs.get_schema(OP_TYPE, 1, DOMAIN)
    assert [i.name for i in schema.inputs] == SPLAT_INPUTS
    assert set(schema.attributes) == {"height", "width", "near", "eps2d", "alpha_max"}


def test_toy_export_has_exactly_one_splat_node(toy):
    _, path = toy
    model = onnx.load(str(path))
    splats = [n for n in model.graph.node if n.op_type == "GaussianSplat"]
    assert len(splats) == 1 and splats[0].domain == "grip"
    attrs = {a.name: helper.get_attribute_value(a) for a in splats[0].attribute}
    assert attrs["height"] == H and attrs["width"] == W
    assert attrs["alpha_max"] == pytest.approx(0.99) and attrs["near"] == pytest.approx(0.01)
    assert any(o.domain == "grip" and o.version == 1 for o in model.opset_import)


@pytest.mark.parametrize("n, seed", [(20, 1), (7, 2), (64, 3)])
def test_toy_split_session_matches_torch(toy, n, seed):
    net, path = toy
    args = _inputs(n, seed)
    sess = SplitSession(path)
    got = sess.run({k: v.numpy() for k, v in zip(NAMES, args)})
    with torch.no_grad():
        ref = net(*args)
    assert len(got) == 2
    for g, r in zip(got, ref):
        assert g.shape == tuple(r.shape)
        assert rel_err(g, r.numpy()) <= 1e-5


def test_split_with_cross_part_dependencies_matches_torch(tmp_path):
    torch.manual_seed(1)
    net = TangledNet().eval()
    args = (*_inputs(30, 4), torch.randn(3, H, W))
    path = tmp_path / "tangled.onnx"
    export_with_splat(net, args, path, input_names=[*NAMES, "bias"])
    sess = SplitSession(path)
    assert "bias" in sess._b_inputs  # part B reads a graph input ...
    assert any(x in sess._a_outputs for x in sess._b_inputs)  # ... and a part-A intermediate
    got = sess.run({k: v.numpy() for k, v in zip([*NAMES, "bias"], args)})
    with torch.no_grad():
        ref = net(*args)
    assert len(got) == len(ref) == 4
    for g, r in zip(got, ref):
        assert g.shape == tuple(r.shape)
        assert rel_err(g, r.numpy()) <= 1e-5
