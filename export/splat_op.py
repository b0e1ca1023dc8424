"""ONNX side of the splat op: the ``grip::GaussianSplat`` (version 1) schema and the dynamo exporter's
translation of ``torch.ops.grip.gaussian_splat``.

The node: inputs means (N,3), covariances (N,3,3), opacities (N,), features (N,C), K (3,3),
T_camera_from_world (4,4), all of one float type; outputs features (C,H,W), alpha (H,W); attributes
height, width (required ints), near (0.01), eps2d (0.3), alpha_max (0.99). onnxruntime has no kernel
for it: the engine splits the graph at the node and runs ``grip.splat.gaussian_splat`` there
(``grip.runtime.onnx_split.SplitSession``).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import onnx
from onnx import defs, helper

DOMAIN = "grip"
OP_TYPE = "GaussianSplat"
VERSION = 1

_INPUTS = [
    ("means", "(N,3) world-frame centres"),
    ("covariances", "(N,3,3) world-frame covariances"),
    ("opacities", "(N,) opacities in [0, 1]"),
    ("features", "(N,C) features"),
    ("K", "(3,3) pinhole intrinsics of the output grid"),
    ("T_camera_from_world", "(4,4) pose: p_cam = R p + t"),
]
_OUTPUTS = [("features_out", "(C,H,W) composited features"), ("alpha", "(H,W) accumulated opacity")]


def _schema() -> defs.OpSchema:
    A = defs.OpSchema.Attribute
    attrs = [
        A("height", defs.OpSchema.AttrType.INT, "output rows", required=True),
        A("width", defs.OpSchema.AttrType.INT, "output columns", required=True),
        A("near", helper.make_attribute("near", 0.01), "primitives with z <= near are masked"),
        A("eps2d", helper.make_attribute("eps2d", 0.3), "added to the 2D covariance diagonal"),
        A("alpha_max", helper.make_attribute("alpha_max", 0.99), "clamp of each g_i"),
    ]
    return defs.OpSchema(
        OP_TYPE,
        DOMAIN,
        VERSION,
        doc="Front-to-back alpha compositing of projected 3D Gaussians (GRIP DESIGN §4).",
        inputs=[defs.OpSchema.FormalParameter(n, "T", d) for n, d in _INPUTS],
        outputs=[defs.OpSchema.FormalParameter(n, "T", d) for n, d in _OUTPUTS],
        type_constraints=[("T", ["tensor(float)", "tensor(double)", "tensor(float16)"], "float tensors")],
        attributes=attrs,
    )


def register_schema() -> None:
    """Register grip::GaussianSplat v1 with onnx (needed by the dynamo exporter). Idempotent."""
    if defs.has(OP_TYPE, VERSION, DOMAIN):
        return
    defs.register_schema(_schema())


def gaussian_splat_onnx(
    means: Any,
    covariances: Any,
    opacities: Any,
    features: Any,
    K: Any,
    T_camera_from_world: Any,
    height: int,
    width: int,
    near: float = 0.01,
    eps2d: float = 0.3,
    alpha_max: float = 0.99,
) -> Any:
    """Translation of torch.ops.grip.gaussian_splat.default for torch.onnx.export(dynamo=True)."""
    from onnxscript import values

    op = values.Opset(DOMAIN, VERSION)
    return op.GaussianSplat(
        means, covariances, opacities, features, K, T_camera_from_world,
        height=height, width=width, near=near, eps2d=eps2d, alpha_max=alpha_max, _num_outputs=2,
    )  # fmt: skip


def custom_translation_table() -> dict:
    """{torch.ops.grip.gaussian_splat.default: gaussian_splat_onnx}, for torch.onnx.export."""
    import torch

    import model.splat  # noqa: F401  (registers torch.ops.grip.gaussian_splat)

    return {torch.ops.grip.gaussian_splat.default: gaussian_splat_onnx}


def export_with_splat(
    model: Any,
    args: tuple,
    path: str | Path,
    *,
    dynamic_shapes: Any = None,
    opset_version: int = 18,
    input_names: list[str] | None = None,
    output_names: list[str] | None = None,
    external_data: bool = False,
) -> onnx.ModelProto:
    """Export ``model(*args)`` with the dynamo exporter, emitting grip::GaussianSplat nodes; writes
    ``path`` (weights inline unless ``external_data``) and returns the saved ModelProto."""
    import torch

    register_schema()
    program = torch.onnx.export(
        model,
        args,
        dynamo=True,
        custom_translation_table=custom_translation_table(),
        dynamic_shapes=dynamic_shapes,
        opset_version=opset_version,
        input_names=input_names,
        output_names=output_names,
        external_data=external_data,
        verbose=False,
    )
    program.save(str(path), external_data=external_data)
    return onnx.load(str(path))
