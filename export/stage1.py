"""Stage 1 -> ONNX: image backbone, point backbone, coarse transformer and heads in one graph with dynamic
point counts per pyramid level (the dynamo exporter).

Inputs (grip.runtime.preprocess.network_feeds): ``image`` (1, 3, H, W) float32 in [0, 1]; per level l < L
``points_l`` (N_l, 3) float32, ``neighbors_l`` (N_l, H_l) int64; per l < L - 1 ``subsampling_l``
(N_{l+1}, H_l) int64, ``upsampling_l`` (N_l,) int64. Outputs: ``img_feats_c`` (H_c*W_c, C_c),
``pcd_feats_c`` (N_c, C_c), ``img_feats_f`` (H_f*W_f, C_f), ``pcd_feats_f`` (N_0, C_f); with ``skips`` (what
stage 2 builds on) also ``img_skip_i`` (1, C_i, H/s_i, W/s_i) for the image levels below the coarse one and
``pcd_skip_l`` (N_l, C_l) for l < L - 1.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import torch
from torch import Tensor, nn

from model.stage1 import Stage1Net

FEATURES = ["img_feats_c", "pcd_feats_c", "img_feats_f", "pcd_feats_f"]
OPSET = 18


class Stage1Graph(nn.Module):
    """Stage1Net.features as a flat tuple (the exported outputs, module doc)."""

    def __init__(self, net: Stage1Net, skips: bool):
        super().__init__()
        self.net = net
        self.skips = bool(skips)

    def forward(
        self,
        image: Tensor,
        points: list[Tensor],
        neighbors: list[Tensor],
        subsampling: list[Tensor],
        upsampling: list[Tensor],
    ) -> tuple[Tensor, ...]:
        f = self.net.features(image, points, neighbors, subsampling, upsampling)
        out = (f.img_feats_c, f.pcd_feats_c, f.img_feats_f, f.pcd_feats_f)
        if self.skips:
            out = out + tuple(f.img_skips[:-1]) + tuple(f.pcd_skips[:-1])
        return out


def input_names(num_levels: int) -> list[str]:
    names = (
        ["image"] + [f"points_{i}" for i in range(num_levels)] + [f"neighbors_{i}" for i in range(num_levels)]
    )
    names += [f"subsampling_{i}" for i in range(num_levels - 1)] + [
        f"upsampling_{i}" for i in range(num_levels - 1)
    ]
    return names


def output_names(num_image_levels: int, num_levels: int, skips: bool) -> list[str]:
    names = list(FEATURES)
    if skips:
        names += [f"img_skip_{i}" for i in range(num_image_levels - 1)]
        names += [f"pcd_skip_{i}" for i in range(num_levels - 1)]
    return names


def dynamic_shapes(num_levels: int) -> tuple[Any, ...]:
    """One symbolic point count per level: points / neighbors / upsampling of level l have N_l rows,
    subsampling_l has N_{l+1}."""
    n = [torch.export.Dim(f"n{i}", min=4) for i in range(num_levels)]
    return (
        {},
        [{0: d} for d in n],
        [{0: d} for d in n],
        [{0: n[i + 1]} for i in range(num_levels - 1)],
        [{0: n[i]} for i in range(num_levels - 1)],
    )


def export_stage1(net: Stage1Net, example: tuple, path: str | Path, *, skips: bool) -> dict[str, Any]:
    """Export ``net`` (eval mode) traced on ``example`` (model.inference.torch_inputs of a sample) to
    ``path`` -> {"inputs": [...], "outputs": [...], "opset"}."""
    cfg = net.config
    levels, image_levels = cfg.point.num_stages, len(cfg.image.strides)
    graph = Stage1Graph(net.eval(), skips).eval()
    ins, outs = input_names(levels), output_names(image_levels, levels, skips)
    with torch.no_grad():
        program = torch.onnx.export(
            graph, example, dynamo=True, dynamic_shapes=dynamic_shapes(levels), opset_version=OPSET,
            input_names=ins, output_names=outs, external_data=False, verbose=False,
        )  # fmt: skip
    program.save(str(path), external_data=False)
    return {"inputs": ins, "outputs": outs, "opset": OPSET}
