"""The stage-2 network (GRIP refinement, DESIGN §1): pose-conditioned Gaussian rendering of the point
features, the Pixel-Aligned Interaction Transformer (PAIT), fusion and hierarchical decoders.

Given the frozen stage 1's features and an initial pose ``T_camera_from_cloud`` (T0), ``Stage2Net``

1. predicts one 3D Gaussian per coarse node from its feature F̂ᴾ (:class:`PrimitiveHeads`): centre
   offset Δp (zero at init, no regulariser), 6D rotation → Q, softplus scales, sigmoid opacity and the
   feature f = LN(F̂ᴾ) W with C_Gs channels;
2. renders them into the coarse grid with T0 and the coarse-grid intrinsics K̂ (DESIGN §3) with the
   ``grip::gaussian_splat`` op (or the hard projection, an ablation); primitives behind the camera or
   projected far outside the grid are masked (opacity 0, shapes static);
3. fuses image and rendered tokens with PAIT: bidirectional cross-attention in local windows, Swin-style
   shifted windows on odd layers, a Fourier embedding of the normalised grid coordinate added to queries
   and keys;
4. concatenates the PAIT outputs (through the fusion FFNs φ_I / φ_P) with the stage-1 coarse features:
   the image side per cell, the point side after bilinear sampling of the refined rendered map at each
   node's T0 projection; linear heads give the refined coarse features, an FPN decoder and a KPConv
   decoder (fed with the frozen stage 1's skips) the refined fine features;
5. with ``stage2.point_t0_features`` (ours) every fine point also samples the refined rendered map at its
   own T0 projection, added to its fine feature through a zero-initialised linear layer.

``Stage2Net.forward`` is tensor-in / tensor-out with static ranks (the ONNX export has exactly one
``grip::GaussianSplat`` node); ground truth never enters it, T0 is an input. Matching and PnP stay in
``grip.runtime.matching`` / ``grip.pnp`` (see model.inference_stage2).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import torch
from torch import Tensor, nn
from torch.nn import functional as F

from grip import geometry
from model import splat as msplat  # importing registers torch.ops.grip.gaussian_splat
from model.config import ModelConfig, Stage2Config
from model.kpconv import KPConvFPN, Unary
from model.resnet_fpn import ResNetFPN, _gn
from model.stage1 import Stage1Features, Stage1Net
from model.transformer import AttentionLayer, FourierEmbedding, grid_coordinates

_MASKED_LOGIT = -1e9  # additive attention bias of a masked key (finite: all-masked rows stay finite)


def inverse_softplus(y: float) -> float:
    """x with softplus(x) = y (> 0)."""
    return y + math.log(-math.expm1(-y))


# ----------------------------------------------------------------------------- primitives
@dataclass
class Primitives:
    """One 3D Gaussian per coarse node, cloud frame."""

    means: Tensor  # (N_c, 3) node + Δp
    covariances: Tensor  # (N_c, 3, 3)
    opacities: Tensor  # (N_c,) in (0, 1)
    features: Tensor  # (N_c, C_Gs)
    offsets: Tensor  # (N_c, 3) Δp


class PrimitiveHeads(nn.Module):
    """Linear heads on LayerNorm(F̂ᴾ): Δp = voxel · offset(x) (zero-initialised), Q from a 6D rotation
    (identity at init), scales voxel · softplus(.) (``init_scale`` voxels at init), opacity sigmoid(.)
    (``init_opacity`` at init), feature W (no bias). ``voxel`` is the coarse node voxel size (metres)."""

    def __init__(self, in_dim: int, gaussian_dim: int, voxel: float, init_scale: float, init_opacity: float):
        super().__init__()
        self.voxel = float(voxel)
        self.norm = nn.LayerNorm(in_dim)
        self.offset = nn.Linear(in_dim, 3)
        self.rotation = nn.Linear(in_dim, 6)
        self.scale = nn.Linear(in_dim, 3)
        self.opacity = nn.Linear(in_dim, 1)
        self.feature = nn.Linear(in_dim, gaussian_dim, bias=False)
        with torch.no_grad():
            self.offset.weight.zero_()
            self.offset.bias.zero_()
            self.rotation.weight.mul_(0.1)
            self.rotation.bias.copy_(torch.tensor([1.0, 0.0, 0.0, 0.0, 1.0, 0.0]))
            self.scale.bias.fill_(inverse_softplus(init_scale))
            self.opacity.bias.fill_(math.log(init_opacity / (1.0 - init_opacity)))

    def forward(self, pcd_feats_c: Tensor, nodes: Tensor) -> Primitives:
        """pcd_feats_c (N_c, C), nodes (N_c, 3) -> :class:`Primitives`."""
        x = self.norm(pcd_feats_c)
        offsets = self.voxel * self.offset(x)
        covariances = (self.voxel**2) * msplat.covariance_from_6d(self.rotation(x), self.scale(x))
        opacities = torch.sigmoid(self.opacity(x)).squeeze(-1)
        return Primitives(nodes + offsets, covariances, opacities, self.feature(x), offsets)


# ----------------------------------------------------------------------------- rendering
def project_points(
    points: Tensor, K: Tensor, T_camera_from_cloud: Tensor, near: float
) -> tuple[Tensor, Tensor]:
    """points (N, 3) -> (uv (N, 2) pixels of K's grid, z (N,) camera depth). Points with z <= near get
    finite placeholder pixels (divided by 1 instead of z): mask them with ``z > near``."""
    cam = points @ T_camera_from_cloud[:3, :3].T + T_camera_from_cloud[:3, 3]
    z = cam[:, 2]
    zs = torch.where(z > near, z, torch.ones_like(z))
    uv = (cam[:, :2] / zs[:, None]) @ K[:2, :2].T + K[:2, 2]
    return uv, z


def render_mask(
    means: Tensor, K: Tensor, T_camera_from_cloud: Tensor, height: int, width: int, near: float, margin: float
) -> Tensor:
    """(N,) bool: in front of the camera (z > near) and centre within ``margin`` x the grid size of the
    (height, width) grid."""
    uv, z = project_points(means, K, T_camera_from_cloud, near)
    mu, mv = margin * width, margin * height
    inside_u = (uv[:, 0] >= -mu) & (uv[:, 0] <= width - 1 + mu)
    inside_v = (uv[:, 1] >= -mv) & (uv[:, 1] <= height - 1 + mv)
    return (z > near) & inside_u & inside_v


def render_primitives(
    prims: Primitives, K: Tensor, T_camera_from_cloud: Tensor, height: int, width: int, cfg: Stage2Config
) -> tuple[Tensor, Tensor, Tensor]:
    """Render at T0 -> (features (C_Gs, H, W), alpha (H, W), visible (N,) bool). Masked primitives get
    opacity 0 (the splat op masks z <= near itself as well). ``cfg.renderer == "hard"``: the hard
    projection ablation (each primitive writes its feature to the pixel its centre rounds to)."""
    visible = render_mask(
        prims.means.detach(), K, T_camera_from_cloud, height, width, cfg.near, cfg.render_margin
    )
    if cfg.renderer == "hard":
        feats, alpha = msplat.hard_projection(
            prims.means, prims.covariances, prims.opacities, prims.features, K, T_camera_from_cloud,
            height, width, cfg.near,
        )  # fmt: skip
        return feats, alpha, visible
    opacities = prims.opacities * visible.to(prims.opacities.dtype)
    feats, alpha = msplat.gaussian_splat(
        prims.means, prims.covariances, opacities, prims.features, K, T_camera_from_cloud, height, width,
        cfg.near, cfg.eps2d, cfg.alpha_max,
    )  # fmt: skip
    return feats, alpha, visible


def sample_map(feature_map: Tensor, uv: Tensor, valid: Tensor) -> Tensor:
    """Bilinear sample of feature_map (C, H, W) at pixels uv (N, 2) (pixel centres at integers, DESIGN §3)
    -> (N, C); zero outside the grid and where ``valid`` (N,) is False."""
    _, h, w = feature_map.shape
    gx = (uv[:, 0] + 0.5) * (2.0 / w) - 1.0
    gy = (uv[:, 1] + 0.5) * (2.0 / h) - 1.0
    grid = torch.stack([gx, gy], dim=-1).clamp(-2.0, 2.0).view(1, 1, -1, 2)
    out = F.grid_sample(feature_map[None], grid, mode="bilinear", padding_mode="zeros", align_corners=False)
    return out[0, :, 0].T * valid.to(out.dtype)[:, None]


# ----------------------------------------------------------------------------- windows
def window_partition_index(height: int, width: int, window: int, shift: int) -> tuple[Tensor, Tensor]:
    """Swin-style (shifted) window partition of a row-major (height, width) grid.

    The grid is zero-padded at the bottom / right to multiples of ``window`` and cyclically shifted by
    ``shift`` cells up and left (torch.roll by -shift); windows are ``window`` x ``window`` blocks of the
    shifted grid, in row-major order. Returns ``index`` (num_windows, window²) int64: the grid token in each
    window slot, ``height * width`` for padding; ``label`` (num_windows, window²) int64: Swin's region label
    of the slot (tokens attend only within the same label; all 0 when shift = 0)."""
    ws = int(window)
    hp, wp = math.ceil(height / ws) * ws, math.ceil(width / ws) * ws
    rows, cols = torch.arange(hp), torch.arange(wp)
    r, c = (rows + shift) % hp, (cols + shift) % wp  # original padded cell of each shifted cell
    inside = (r < height)[:, None] & (c < width)[None, :]
    index = torch.where(inside, r[:, None] * width + c[None, :], torch.full((hp, wp), height * width))
    if shift > 0:
        row_label = (rows >= hp - ws).long() + (rows >= hp - shift).long()
        col_label = (cols >= wp - ws).long() + (cols >= wp - shift).long()
    else:
        row_label, col_label = torch.zeros(hp, dtype=torch.long), torch.zeros(wp, dtype=torch.long)
    label = row_label[:, None] * 3 + col_label[None, :]

    def blocks(x: Tensor) -> Tensor:
        return x.reshape(hp // ws, ws, wp // ws, ws).permute(0, 2, 1, 3).reshape(-1, ws * ws)

    return blocks(index), blocks(label)


def window_attention_buffers(
    height: int, width: int, window: int, shift: int
) -> tuple[Tensor, Tensor, Tensor]:
    """(index (W, T) int64 pad = H*W, inverse (H*W,) int64 position of each token in index.flatten(),
    label (W, T) int64: the slot's region label, -1 for padding) for :func:`window_attention`."""
    index, label = window_partition_index(height, width, window, shift)
    m = height * width
    flat = index.reshape(-1)
    real = flat < m
    inverse = torch.empty(m, dtype=torch.long)
    inverse[flat[real]] = torch.nonzero(real).squeeze(1)
    return index, inverse, torch.where(index < m, label, torch.full_like(label, -1))


def window_attention(
    q: Tensor, k: Tensor, v: Tensor, index: Tensor, inverse: Tensor, label: Tensor, num_heads: int
) -> Tensor:
    """Multi-head softmax attention inside windows. q, k, v (M, d): projected tokens of one grid, row-major;
    index / inverse / label from :func:`window_attention_buffers` -> (M, d). A query attends to the keys of
    its window with its own region label (Swin's shifted-partition mask); padding keys are masked."""
    m, d = q.shape
    nw, t = index.shape
    dh = d // num_heads

    def windows(x: Tensor) -> Tensor:  # (M, d) -> (W, heads, T, dh); padding slots read a zero row
        padded = torch.cat([x, x.new_zeros(1, d)], dim=0)[index]
        return padded.view(nw, t, num_heads, dh).transpose(1, 2)

    allowed = (label[:, :, None] == label[:, None, :]) & (label >= 0)[:, None, :]  # (W, T, T)
    bias = torch.where(allowed, 0.0, _MASKED_LOGIT).to(q.dtype)[:, None]  # (W, 1, T, T)
    logits = torch.matmul(windows(q), windows(k).transpose(-1, -2)) * (1.0 / math.sqrt(dh)) + bias
    att = torch.matmul(torch.softmax(logits, dim=-1), windows(v))  # (W, heads, T, dh)
    return att.transpose(1, 2).reshape(nw * t, d)[inverse]


class WindowCrossLayer(AttentionLayer):
    """:class:`model.transformer.AttentionLayer` (same parameters: q, k, v, out, norm1, ffn, norm2) with the
    attention restricted to the (shifted) windows of a fixed (height, width) grid."""

    def __init__(self, d_model: int, num_heads: int, height: int, width: int, window: int, shift: int):
        super().__init__(d_model, num_heads)
        self.shift = int(shift)
        index, inverse, label = window_attention_buffers(height, width, window, shift)
        self.register_buffer("index", index, persistent=False)
        self.register_buffer("inverse", inverse, persistent=False)
        self.register_buffer("label", label, persistent=False)

    def forward(
        self, x: Tensor, memory: Tensor, x_pos: Tensor | None = None, m_pos: Tensor | None = None
    ) -> Tensor:
        """x (M, d) attends to memory (M, d) of the same grid, window by window; positional embeddings are
        added to queries / keys; residual + LayerNorm, FFN + residual + LayerNorm."""
        q = self.q(x if x_pos is None else x + x_pos)
        k = self.k(memory if m_pos is None else memory + m_pos)
        att = window_attention(q, k, self.v(memory), self.index, self.inverse, self.label, self.num_heads)
        x = self.norm1(x + self.out(att))
        return self.norm2(x + self.ffn(x))


class PAIT(nn.Module):
    """Pixel-Aligned Interaction Transformer on the coarse grid.

    forward(img (M, C_img), ren (M, C_ren)) -> (Ẑᴵ (M, d), Ẑᴾ (M, d)), M = height * width row-major:
    modality-specific linear projections to d, then ``depth`` layers of bidirectional window
    cross-attention (image ← rendered and rendered ← image, both from the layer's inputs); layer l uses the
    partition shifted by window // 2 when l is odd (and the grid is larger than one window). With
    depth 0 (the "no PAIT" ablation) only the projections remain."""

    def __init__(self, img_dim: int, ren_dim: int, cfg: Stage2Config, height: int, width: int, depth: int):
        super().__init__()
        d, ws = cfg.d_model, cfg.window
        self.img_in = nn.Linear(img_dim, d)
        self.ren_in = nn.Linear(ren_dim, d)
        self.pos = FourierEmbedding(2, d, cfg.num_frequencies)
        self.register_buffer("coords", grid_coordinates(height, width), persistent=False)
        shifts = [ws // 2 if (layer % 2 == 1 and max(height, width) > ws) else 0 for layer in range(depth)]
        self.img_layers = nn.ModuleList(
            WindowCrossLayer(d, cfg.num_heads, height, width, ws, s) for s in shifts
        )
        self.ren_layers = nn.ModuleList(
            WindowCrossLayer(d, cfg.num_heads, height, width, ws, s) for s in shifts
        )

    def forward(self, img: Tensor, ren: Tensor) -> tuple[Tensor, Tensor]:
        img, ren = self.img_in(img), self.ren_in(ren)
        if len(self.img_layers) == 0:
            return img, ren
        pos = self.pos(self.coords.to(img.dtype))
        for to_img, to_ren in zip(self.img_layers, self.ren_layers):
            img, ren = to_img(img, ren, pos, pos), to_ren(ren, img, pos, pos)
        return img, ren


# ----------------------------------------------------------------------------- fusion and decoders
def fusion_ffn(in_dim: int, out_dim: int) -> nn.Sequential:
    """φ: LayerNorm -> Linear -> GELU -> Linear, (N, in_dim) -> (N, out_dim)."""
    return nn.Sequential(
        nn.LayerNorm(in_dim), nn.Linear(in_dim, out_dim), nn.GELU(), nn.Linear(out_dim, out_dim)
    )


class ImageDecoder(nn.Module):
    """FPN top-down path (``ResNetFPN.decode``, borrowed) from a coarse map of ``in_dim`` channels:
    decode([skip_0, ..., skip_{L-2}, coarse (1, in_dim, H_c, W_c)]) -> (1, fine_dim, H_f, W_f)."""

    decode = ResNetFPN.decode

    def __init__(
        self, in_dim: int, strides: tuple[int, ...], widths: tuple[int, ...], fine_stride: int, fine_dim: int
    ):
        super().__init__()
        self.fine_level = tuple(strides).index(fine_stride)
        self.reduces = nn.ModuleList()
        self.smooths = nn.ModuleList()
        top = in_dim
        for i in range(len(widths) - 2, self.fine_level - 1, -1):
            self.reduces.append(nn.Conv2d(top, widths[i], 1, bias=False))
            self.smooths.append(
                nn.Sequential(
                    nn.Conv2d(widths[i], widths[i], 3, 1, 1, bias=False), _gn(widths[i]), nn.LeakyReLU(0.2)
                )
            )
            top = widths[i]
        self.fine_head = nn.Conv2d(top, fine_dim, 1)


class PointDecoder(nn.Module):
    """KPConv-FPN decoder (``KPConvFPN.decode``, borrowed) from coarse node features of ``in_dim``
    channels: decode([skip_0, ..., skip_{L-2}, coarse (N_c, in_dim)], upsampling) -> (N_0, fine_dim)."""

    decode = KPConvFPN.decode
    idw = False  # KPConvFPN.decode's nearest upsampling (point.upsampling "nearest")

    def __init__(self, in_dim: int, widths: tuple[int, ...], fine_dim: int, groups: int = 32):
        super().__init__()
        self.num_stages = len(widths)
        self.decoders = nn.ModuleList()
        top = in_dim
        for level in range(self.num_stages - 2, -1, -1):
            self.decoders.append(Unary(top + widths[level], widths[level], groups))
            top = widths[level]
        self.fine_head = nn.Linear(top, fine_dim)


# ----------------------------------------------------------------------------- the network
@dataclass
class Stage2Output:
    img_feats_c: Tensor  # (M, C_c) refined, normalised
    pcd_feats_c: Tensor  # (N_c, C_c)
    img_feats_f: Tensor  # (H_f*W_f, C_f) refined (stage 1's without the hierarchical decoder)
    pcd_feats_f: Tensor  # (N_0, C_f)
    rendered: Tensor  # (C_Gs, H_c, W_c) splatted primitive features at T0
    alpha: Tensor  # (H_c, W_c)
    visible: Tensor  # (N_c,) bool, primitives not masked by the renderer
    primitives: Primitives


class Stage2Net(nn.Module):
    """GRIP refinement network (module doc). Inputs are the frozen stage 1's outputs (see
    :func:`stage2_inputs`), the coarse-grid intrinsics K̂ and T0."""

    unit = Stage1Net.unit  # the same output normalisation as stage 1 (centred, L2)

    def __init__(self, config: ModelConfig):
        super().__init__()
        ic, pc, tc, sc = config.image, config.point, config.transformer, config.stage2
        self.config = config
        self.stage2_config = sc
        self.height, self.width = ic.coarse_hw
        self.center_features = bool(tc.center_features)
        c_hat, d = tc.coarse_dim, sc.d_model
        voxel_c = pc.base_voxel * 2.0 ** (pc.num_stages - 1)
        self.heads = PrimitiveHeads(c_hat, sc.gaussian_dim, voxel_c, sc.init_scale, sc.init_opacity)
        depth = sc.depth if sc.use_pait else 0
        self.pait = PAIT(c_hat, sc.gaussian_dim + 1, sc, self.height, self.width, depth)
        self.img_fuse = fusion_ffn(d, sc.fusion_dim)
        self.pcd_fuse = fusion_ffn(d, sc.fusion_dim)
        cat = c_hat + sc.fusion_dim
        self.img_coarse = nn.Linear(cat, tc.coarse_dim)
        self.pcd_coarse = nn.Linear(cat, tc.coarse_dim)
        self.img_decoder: ImageDecoder | None = None
        self.pcd_decoder: PointDecoder | None = None
        if sc.hierarchical_decoder:
            self.img_decoder = ImageDecoder(cat, ic.strides, ic.widths, ic.fine_stride, ic.fine_dim)
            self.pcd_decoder = PointDecoder(cat, pc.widths, pc.fine_dim)
        self.residual = bool(sc.residual)
        if self.residual:  # the corrections start at zero: stage 2 begins as stage 1
            heads = [self.img_coarse, self.pcd_coarse]
            if self.img_decoder is not None and self.pcd_decoder is not None:
                heads += [self.img_decoder.fine_head, self.pcd_decoder.fine_head]
            for head in heads:
                nn.init.zeros_(head.weight)
                nn.init.zeros_(head.bias)
        self.pcd_fine_t0: nn.Linear | None = None
        if sc.point_t0_features:
            self.pcd_fine_t0 = nn.Linear(d, pc.fine_dim)
            nn.init.zeros_(self.pcd_fine_t0.weight)  # starts as the model without it
            nn.init.zeros_(self.pcd_fine_t0.bias)

    def refine(
        self,
        img_feats_c: Tensor,
        pcd_feats_c: Tensor,
        img_feats_f: Tensor,
        pcd_feats_f: Tensor,
        img_skips: list[Tensor],
        pcd_skips: list[Tensor],
        nodes: Tensor,
        upsampling: list[Tensor],
        K_c: Tensor,
        T_camera_from_cloud: Tensor,
        points_f: Tensor,
    ) -> Stage2Output:
        """Stage-1 features + K̂ (3, 3) + T0 (4, 4) -> :class:`Stage2Output`. Shapes: img_feats_c (M, Ĉ),
        pcd_feats_c (N_c, Ĉ), img_feats_f (H_f*W_f, C_f), pcd_feats_f (N_0, C_f) (the fine output without
        the hierarchical decoder, its base with ``stage2.residual``), img_skips [(1, C_l, H_l, W_l)] for the
        image levels below the coarse one, pcd_skips [(N_l, C_l)] for the point levels below the coarse one,
        nodes (N_c, 3), upsampling as in grip.runtime.pyramid, points_f (N_0, 3) the fine points (read with
        ``stage2.point_t0_features`` only)."""
        sc, h, w = self.stage2_config, self.height, self.width
        prims = self.heads(pcd_feats_c, nodes)
        rendered, alpha, visible = render_primitives(prims, K_c, T_camera_from_cloud, h, w, sc)
        ren_tokens = torch.cat([rendered.flatten(1).T, alpha.reshape(-1, 1)], dim=1)  # (M, C_Gs + 1)
        img_z, ren_z = self.pait(img_feats_c, ren_tokens)  # (M, d) each
        ren_map = ren_z.T.reshape(-1, h, w)  # (d, H_c, W_c) the refined rendered map
        uv, z = project_points(nodes, K_c, T_camera_from_cloud, sc.near)
        pcd_z = sample_map(ren_map, uv, z > sc.near)  # (N_c, d)
        img_cat = torch.cat([img_feats_c, self.img_fuse(img_z)], dim=1)  # (M, Ĉ + fusion_dim)
        pcd_cat = torch.cat([pcd_feats_c, self.pcd_fuse(pcd_z)], dim=1)  # (N_c, Ĉ + fusion_dim)
        out = self._output
        img_c = out(img_feats_c, self.img_coarse(img_cat))
        pcd_c = out(pcd_feats_c, self.pcd_coarse(pcd_cat))
        if self.img_decoder is not None and self.pcd_decoder is not None:
            img_map = img_cat.T.reshape(1, -1, h, w)
            img_f = self.img_decoder.decode([*img_skips, img_map])  # (1, C_f, H_f, W_f)
            img_f = out(img_feats_f, img_f.flatten(2).squeeze(0).T)
            pcd_f = self.pcd_decoder.decode([*pcd_skips, pcd_cat], upsampling)
            if self.residual:
                pcd_f = pcd_feats_f + pcd_f
        else:
            img_f, pcd_f = img_feats_f, pcd_feats_f
        if self.pcd_fine_t0 is not None:
            uv_f, z_f = project_points(points_f, K_c, T_camera_from_cloud, sc.near)
            pcd_f = pcd_f + self.pcd_fine_t0(sample_map(ren_map, uv_f, z_f > sc.near))  # (N_0, C_f)
        if self.residual:
            pcd_f = F.normalize(pcd_f, dim=1)
        elif self.pcd_decoder is not None or self.pcd_fine_t0 is not None:
            pcd_f = self.unit(pcd_f)
        return Stage2Output(img_c, pcd_c, img_f, pcd_f, rendered, alpha, visible, prims)

    def _output(self, base: Tensor, x: Tensor) -> Tensor:
        """(N, C) stage 1's unit features and the head's output -> the refined unit features: with
        ``stage2.residual`` base + x normalised (base exactly while x is zero), else x alone (stage 1's
        normalisation)."""
        return F.normalize(base + x, dim=1) if self.residual else self.unit(x)

    def refine_features(
        self, f: Stage1Features, points: list[Tensor], upsampling: list[Tensor], K_c: Tensor, T: Tensor
    ) -> Stage2Output:
        """:meth:`refine` from a :class:`Stage1Features` and the pyramid's points / upsampling lists."""
        return self.refine(*stage2_inputs(f, points, upsampling, K_c, T))

    def forward(
        self,
        img_feats_c: Tensor,
        pcd_feats_c: Tensor,
        img_feats_f: Tensor,
        pcd_feats_f: Tensor,
        img_skips: list[Tensor],
        pcd_skips: list[Tensor],
        nodes: Tensor,
        upsampling: list[Tensor],
        K_c: Tensor,
        T_camera_from_cloud: Tensor,
        points_f: Tensor,
    ) -> tuple[Tensor, Tensor, Tensor, Tensor, Tensor]:
        """Tensor-in / tensor-out :meth:`refine` -> (img_feats_c, pcd_feats_c, img_feats_f, pcd_feats_f,
        alpha (H_c, W_c))."""
        o = self.refine(
            img_feats_c, pcd_feats_c, img_feats_f, pcd_feats_f, img_skips, pcd_skips, nodes, upsampling,
            K_c, T_camera_from_cloud, points_f,
        )  # fmt: skip
        return o.img_feats_c, o.pcd_feats_c, o.img_feats_f, o.pcd_feats_f, o.alpha


def stage2_inputs(
    f: Stage1Features, points: list[Tensor], upsampling: list[Tensor], K_c: Tensor, T: Tensor
) -> tuple:
    """The positional arguments of :meth:`Stage2Net.forward` from stage 1's features."""
    return (
        f.img_feats_c, f.pcd_feats_c, f.img_feats_f, f.pcd_feats_f, list(f.img_skips[:-1]),
        list(f.pcd_skips[:-1]), points[-1], list(upsampling), K_c, T, points[0],
    )  # fmt: skip


class GripNet(nn.Module):
    """Stage 1 (frozen) + stage 2: the module a stage-2 checkpoint stores (``stage1.*``, ``stage2.*``)."""

    def __init__(self, config: ModelConfig, stage1: Stage1Net | None = None):
        super().__init__()
        self.config = config
        self.stage1 = stage1 if stage1 is not None else Stage1Net(config)
        self.stage2 = Stage2Net(config)
        self.stage1.requires_grad_(False)

    def train(self, mode: bool = True) -> GripNet:
        super().train(mode)
        self.stage1.eval()  # frozen: always in inference mode
        return self

    def stage1_features(self, inputs: tuple) -> Stage1Features:
        """Stage 1's features without autograd. inputs = model.inference.torch_inputs(sample)."""
        with torch.no_grad():
            return self.stage1.features(*inputs)


def coarse_intrinsics(K_input: np.ndarray, stride: int) -> Tensor:
    """K̂ (3, 3) float32 of the coarse grid from the model-input intrinsics (DESIGN §3)."""
    return torch.tensor(geometry.scale_intrinsics(K_input, stride), dtype=torch.float32)
