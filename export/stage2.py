"""Stage 2 -> ONNX: primitive heads -> exactly one ``grip::GaussianSplat`` node -> PAIT -> fusion ->
decoders, dynamic point counts (the dynamo exporter with export.splat_op's translation). The engine runs
it with grip.runtime.onnx_split.SplitSession (onnxruntime on both sides of the node, the NumPy kernel at it).

Inputs: stage 1's outputs ``img_feats_c``, ``pcd_feats_c``, ``img_feats_f``, ``pcd_feats_f``, ``img_skip_i``,
``pcd_skip_l`` (export.stage1 with skips), ``nodes`` (N_c, 3) = the coarsest pyramid level,
``upsampling_l`` (N_l,) int64 for l < L - 1, ``K_c`` (3, 3) float32 coarse-grid intrinsics (DESIGN §3) and
``T_camera_from_cloud`` (4, 4) float32 = T0 and ``points_0`` (N_0, 3) the fine points (read only with
``stage2.point_t0_features``; bundles exported before it lack the input). Outputs: ``refined_img_feats_c``,
``refined_pcd_feats_c``, ``refined_img_feats_f``, ``refined_pcd_feats_f`` (as stage 1's, refined) and
``alpha`` (H_c, W_c). Inputs the exported graph does not read (e.g. fine features with the hierarchical
decoder) may stay in the graph or be pruned by the exporter: the engine feeds what the session lists.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import torch

from export.splat_op import export_with_splat
from model.stage2 import Stage2Net

OUTPUTS = [
    "refined_img_feats_c",
    "refined_pcd_feats_c",
    "refined_img_feats_f",
    "refined_pcd_feats_f",
    "alpha",
]
OPSET = 18


def input_names(num_img_skips: int, num_levels: int) -> list[str]:
    names = ["img_feats_c", "pcd_feats_c", "img_feats_f", "pcd_feats_f"]
    names += [f"img_skip_{i}" for i in range(num_img_skips)] + [
        f"pcd_skip_{i}" for i in range(num_levels - 1)
    ]
    names += ["nodes"] + [f"upsampling_{i}" for i in range(num_levels - 1)] + ["K_c", "T_camera_from_cloud"]
    return names + ["points_0"]


def dynamic_shapes(num_img_skips: int, num_levels: int) -> tuple[Any, ...]:
    """The point counts N_l symbolic (in the order of Stage2Net.forward's arguments)."""
    n = [torch.export.Dim(f"n{i}", min=4) for i in range(num_levels)]
    last = num_levels - 1
    return (
        {}, {0: n[last]}, {}, {0: n[0]}, [{} for _ in range(num_img_skips)],
        [{0: n[i]} for i in range(last)], {0: n[last]}, [{0: n[i]} for i in range(last)], {}, {}, {0: n[0]},
    )  # fmt: skip


def export_stage2(net: Stage2Net, example: tuple, path: str | Path) -> dict[str, Any]:
    """Export ``net`` (eval mode) traced on ``example`` (model.stage2.stage2_inputs of a sample) to ``path``
    -> {"inputs": [...] as exported, "outputs": [...], "opset", "splat": the node's attributes}."""
    import onnx

    levels = net.config.point.num_stages
    num_img_skips = len(example[4])
    names = input_names(num_img_skips, levels)
    with torch.no_grad():
        dyn = dynamic_shapes(num_img_skips, levels)
        model = export_with_splat(
            net.eval(), example, path, dynamic_shapes=dyn, opset_version=OPSET, input_names=names,
            output_names=OUTPUTS,
        )  # fmt: skip
    splats = [n for n in model.graph.node if n.op_type == "GaussianSplat" and n.domain == "grip"]
    if len(splats) != 1:
        raise RuntimeError(
            f"stage-2 export has {len(splats)} grip::GaussianSplat nodes, expected exactly one"
        )
    attrs = {a.name: onnx.helper.get_attribute_value(a) for a in splats[0].attribute}
    inits = {t.name for t in model.graph.initializer}
    return {
        "inputs": [i.name for i in model.graph.input if i.name not in inits],
        "outputs": [o.name for o in model.graph.output],
        "opset": OPSET,
        "splat": {k: (int(v) if k in ("height", "width") else float(v)) for k, v in attrs.items()},
    }
