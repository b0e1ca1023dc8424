"""The stage-1 network (2D3D-MATR style): image FPN (ResNet or pretrained EfficientNet-Lite0) + KPConv-FPN +
coarse transformer.

``Stage1Net.forward`` is tensor-in / tensor-out with static ranks (exportable):

    image (1, 3, H, W) float in [0, 1], points / neighbors / subsampling / upsampling (lists from
    grip.runtime.pyramid, as int64 / float32 tensors)
    -> img_feats_c (H_c*W_c, C_c), pcd_feats_c (N_c, C_c), img_feats_f (H_f*W_f, C_f), pcd_feats_f (N_0, C_f)

all L2-normalised along the channel axis, grids row-major. Ground truth never enters it; the
data-dependent selection (mutual top-k, patches, RANSAC) lives in grip.runtime.matching / grip.pnp.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import Tensor, nn
from torch.nn import functional as F

from model import efficientnet
from model.config import ModelConfig
from model.efficientnet import EfficientNetFPN
from model.kpconv import KPConvFPN, gather_padded, knn_among_neighbors
from model.resnet_fpn import ResNetFPN
from model.transformer import CoarseTransformer, FourierEmbedding, grid_coordinates


@dataclass
class Stage1Features:
    """Everything stage 2 may want: normalised outputs plus the raw transformer outputs and backbone maps."""

    img_feats_c: Tensor  # (M, C_c) normalised
    pcd_feats_c: Tensor  # (N_c, C_c) normalised
    img_feats_f: Tensor  # (H_f*W_f, C_f) normalised
    pcd_feats_f: Tensor  # (N_0, C_f) normalised
    img_tokens_c: Tensor  # (M, d) transformer output (before the output projection)
    pcd_tokens_c: Tensor  # (N_c, d)
    img_map_c: Tensor  # (1, C_img, H_c, W_c) backbone coarse map
    img_map_f: Tensor  # (1, C_f, H_f, W_f) backbone fine map (not normalised)
    pcd_backbone_c: Tensor  # (N_c, C_pcd) backbone coarse features
    pcd_backbone_f: Tensor  # (N_0, C_f) backbone fine features (not normalised)
    img_skips: list[Tensor]  # ResNet maps per level [(1, C_l, H/s_l, W/s_l)]
    pcd_skips: list[Tensor]  # KPConv encoder features per level [(N_l, C_l)]


class Stage1Net(nn.Module):
    CONTEXT_LAYERS = ("img_ctx", "pcd_ctx")  # the modules of transformer.fine_context

    def __init__(self, config: ModelConfig):
        super().__init__()
        ic, pc, tc = config.image, config.point, config.transformer
        self.config = config
        self.grayscale = ic.grayscale
        self.encoder = ic.encoder
        self.image_backbone: ResNetFPN | EfficientNetFPN
        if ic.encoder == "efficientnet_lite0":
            self.image_backbone = EfficientNetFPN(ic.strides, ic.widths, ic.fine_stride, ic.fine_dim)
        else:
            self.image_backbone = ResNetFPN(
                1 if ic.grayscale else 3, ic.strides, ic.widths, ic.blocks, ic.fine_stride, ic.fine_dim
            )
        self.point_backbone = KPConvFPN(pc.widths, pc.fine_dim, pc.base_voxel, pc.radius_factor,
                                        pc.sigma_factor, pc.kernel_size, geometry=pc.geometry,
                                        upsampling=pc.upsampling)  # fmt: skip
        d = tc.d_model
        self.img_in = nn.Linear(ic.widths[-1], d)
        self.pcd_in = nn.Linear(pc.widths[-1], d)
        self.img_pos = FourierEmbedding(2, d, tc.num_frequencies)
        self.pcd_pos = FourierEmbedding(3, d, tc.num_frequencies)
        self.transformer = CoarseTransformer(d, tc.num_heads, tc.num_blocks)
        self.img_out = nn.Linear(d, tc.coarse_dim)
        self.pcd_out = nn.Linear(d, tc.coarse_dim)
        self.pos_scale_3d = float(tc.pos_scale_3d)
        self.center_features = bool(tc.center_features)
        self.input_norm = bool(tc.input_norm)
        self.pos_mode = tc.pos_mode
        self.fine_context_k = int(tc.fine_context_k) if tc.fine_context else 0
        self.fine_context_search = tc.fine_context_search
        self.fine_context_weight = float(tc.fine_context_weight) if tc.fine_context_norm else None
        if self.fine_context_k:
            if ic.fine_dim != pc.fine_dim:
                raise ValueError("transformer.fine_context needs image.fine_dim == point.fine_dim")
            self.img_ctx = nn.Linear(d, ic.fine_dim)
            self.pcd_ctx = nn.Linear(d, pc.fine_dim)
            if self.fine_context_weight is None:
                # the raw sum, zero-initialised: a network without the context (e.g. a published checkpoint)
                # is the start (a normalised context cannot start at zero: its gradient there is unbounded)
                for layer in (self.img_ctx, self.pcd_ctx):
                    nn.init.zeros_(layer.weight)
                    nn.init.zeros_(layer.bias)
        if ic.aux_head:
            # dense auxiliary supervision (issue 12 item 7): log depth + normal of the fine map; training only
            self.aux_head = nn.Sequential(
                nn.Conv2d(ic.fine_dim, ic.fine_dim, 3, padding=1), nn.ReLU(inplace=True),
                nn.Conv2d(ic.fine_dim, 4, 1),
            )  # fmt: skip
            with torch.no_grad():  # log depth 1 (e = 2.7 m), normal channels 0 at the start
                self.aux_head[-1].bias.copy_(torch.tensor([1.0, 0.0, 0.0, 0.0]))
        self.register_buffer("mean", torch.tensor([0.485, 0.456, 0.406]).view(1, 3, 1, 1), persistent=False)
        self.register_buffer("std", torch.tensor([0.229, 0.224, 0.225]).view(1, 3, 1, 1), persistent=False)

    def normalize_image(self, image: Tensor) -> Tensor:
        """(1, 3, H, W) in [0, 1] -> network input (mean-subtracted grayscale, standardised RGB, or the
        EfficientNet scaling)."""
        if self.encoder == "efficientnet_lite0":
            return efficientnet.normalize(image)
        if self.grayscale:
            gray = (image * torch.tensor([0.299, 0.587, 0.114], device=image.device).view(1, 3, 1, 1)).sum(
                1, True
            )
            return gray - gray.mean()
        return (image - self.mean) / self.std

    def unit(self, x: Tensor) -> Tensor:
        """(N, C) -> L2-normalised rows; with ``center_features`` the mean of the normalised rows is
        subtracted before the final normalisation, so a component shared by all patches / points (the easy
        way to pull positives together before the negatives push back, which collapsed training) cannot
        carry the match."""
        if self.center_features:
            # normalise first so that no single row can carry the mean (a few rows of large norm did,
            # letting all the others collapse), then centre and normalise again
            x = F.normalize(x, dim=1)
            x = x - x.mean(dim=0, keepdim=True)
        return F.normalize(x, dim=1)

    def features(
        self,
        image: Tensor,
        points: list[Tensor],
        neighbors: list[Tensor],
        subsampling: list[Tensor],
        upsampling: list[Tensor],
    ) -> Stage1Features:
        pcd = self.point_features(points, neighbors, subsampling, upsampling)
        return self.image_features(image, points, pcd, neighbors, upsampling)

    def point_features(
        self,
        points: list[Tensor],
        neighbors: list[Tensor],
        subsampling: list[Tensor],
        upsampling: list[Tensor],
    ) -> list[Tensor]:
        """The point backbone alone -> [*encoder skips (N_l, C_l), fine features (N_0, C_f)]: what
        :meth:`image_features` takes, so several images of one fragment can share one pass."""
        pcd_skips = self.point_backbone.encode(points, neighbors, subsampling)
        return [*pcd_skips, self.point_backbone.decode(pcd_skips, upsampling, points, neighbors)]

    def image_features(
        self, image: Tensor, points: list[Tensor], pcd: list[Tensor], neighbors: list[Tensor],
        upsampling: list[Tensor],
    ) -> Stage1Features:  # fmt: skip
        """The image backbone, the coarse transformer and the heads for one image (1, 3, H, W) against the
        point backbone's output ``pcd`` (:meth:`point_features`) of the cloud ``points`` (its pyramid's
        ``neighbors`` and ``upsampling`` find the fine context's nodes)."""
        img_skips = self.image_backbone.encode(self.normalize_image(image))
        img_map_c, img_map_f = img_skips[-1], self.image_backbone.decode(img_skips)
        pcd_skips, pcd_f = pcd[:-1], pcd[-1]
        pcd_c = pcd_skips[-1]
        _, _, h_c, w_c = img_map_c.shape
        img_tok, pcd_tok = self.coarse_tokens(img_map_c, pcd_c, points[-1])
        img_feats_f = img_map_f.flatten(2).squeeze(0).transpose(0, 1)  # (H_f*W_f, C_f)
        pcd_feats_f = pcd_f
        if self.fine_context_k:
            img_ctx, pcd_ctx = self.fine_context(img_tok, pcd_tok, (h_c, w_c), img_map_f.shape[-2:], points,
                                                 neighbors, upsampling)  # fmt: skip
            img_feats_f, pcd_feats_f = (
                self.add_context(img_feats_f, img_ctx),
                self.add_context(pcd_feats_f, pcd_ctx),
            )
        return Stage1Features(
            img_feats_c=self.unit(self.img_out(img_tok)),
            pcd_feats_c=self.unit(self.pcd_out(pcd_tok)),
            img_feats_f=self.unit(img_feats_f),
            pcd_feats_f=self.unit(pcd_feats_f),
            img_tokens_c=img_tok,
            pcd_tokens_c=pcd_tok,
            img_map_c=img_map_c,
            img_map_f=img_map_f,
            pcd_backbone_c=pcd_c,
            pcd_backbone_f=pcd_f,
            img_skips=img_skips,
            pcd_skips=pcd_skips,
        )

    def coarse_tokens(self, img_map_c: Tensor, pcd_c: Tensor, nodes: Tensor) -> tuple[Tensor, Tensor]:
        """The coarse transformer on the backbones' coarse maps: img_map_c (1, C_img, H_c, W_c), pcd_c
        (N_c, C_pcd), nodes (N_c, 3) -> tokens (H_c*W_c, d), (N_c, d). With ``transformer.input_norm`` each
        modality's features are layer-normalised (no affine) before the in-projection; the positional
        encodings go to the tokens and / or the queries and keys by ``transformer.pos_mode``."""
        _, _, h_c, w_c = img_map_c.shape
        img_x = img_map_c.flatten(2).squeeze(0).transpose(0, 1)  # (M, C_img)
        pcd_x = pcd_c
        if self.input_norm:
            img_x = F.layer_norm(img_x, img_x.shape[-1:])
            pcd_x = F.layer_norm(pcd_x, pcd_x.shape[-1:])
        img_tok, pcd_tok = self.img_in(img_x), self.pcd_in(pcd_x)  # (M, d), (N_c, d)
        centred = (nodes - nodes.mean(dim=0, keepdim=True)) / self.pos_scale_3d
        img_pos = self.img_pos(grid_coordinates(h_c, w_c, img_map_c.device).to(img_tok.dtype))
        pcd_pos = self.pcd_pos(centred)
        if self.pos_mode in ("tokens", "both"):
            img_tok, pcd_tok = img_tok + img_pos, pcd_tok + pcd_pos
        if self.pos_mode == "tokens":
            return self.transformer(img_tok, pcd_tok, None, None)
        return self.transformer(img_tok, pcd_tok, img_pos, pcd_pos)

    def add_context(self, feats: Tensor, ctx: Tensor) -> Tensor:
        """Fine features (N, C) + their fine context (N, C): the raw sum, or with
        ``transformer.fine_context_norm`` unit(feats) + fine_context_weight x unit(ctx), so the context can
        turn a feature by at most asin(weight) (30 degrees at 0.5) whatever its norm."""
        if self.fine_context_weight is None:
            return feats + ctx
        return F.normalize(feats, dim=1) + self.fine_context_weight * F.normalize(ctx, dim=1)

    def aux_predictions(self, img_map_f: Tensor) -> tuple[Tensor, Tensor]:
        """The depth / normal head (``image.aux_head``) on the backbone's fine map (1, C_f, H_f, W_f) ->
        (log depth (H_f*W_f,), camera-frame unit normals (H_f*W_f, 3)), grid row-major. Training only: the
        losses (model.losses.aux_losses) are its only use."""
        out = self.aux_head(img_map_f).flatten(2).squeeze(0).transpose(0, 1)  # (H_f*W_f, 4)
        return out[:, 0], F.normalize(out[:, 1:], dim=1)

    def fine_context(
        self,
        img_tok: Tensor,
        pcd_tok: Tensor,
        hw_c: tuple[int, int],
        hw_f: tuple[int, int],
        points: list[Tensor],
        neighbors: list[Tensor],
        upsampling: list[Tensor],
    ) -> tuple[Tensor, Tensor]:
        """The transformer tokens img_tok (H_c*W_c, d) / pcd_tok (N_c, d) carried to the fine level ->
        (H_f*W_f, C_f) bilinear over the patch grid, (N_0, C_f) inverse-distance weighted over the
        ``fine_context_k`` nearest nodes of each level-0 point (:meth:`context_nodes`). Both vary inside a
        patch / node, so they give the fine matching (which runs inside matched patch pairs) a cross-modal
        sense of position."""
        h_c, w_c = hw_c
        img = self.img_ctx(img_tok).transpose(0, 1).reshape(1, -1, h_c, w_c)
        img = F.interpolate(img, size=tuple(hw_f), mode="bilinear", align_corners=False)
        img = img.flatten(2).squeeze(0).transpose(0, 1)
        dist, idx = self.context_nodes(points, neighbors, upsampling)
        n_c = points[-1].shape[0]
        w = torch.where(idx < n_c, 1.0 / (dist + 1e-3), torch.zeros_like(dist))
        w = w / w.sum(dim=1, keepdim=True)
        pcd = (gather_padded(self.pcd_ctx(pcd_tok), idx) * w.unsqueeze(-1)).sum(dim=1)
        return img, pcd

    def context_nodes(
        self, points: list[Tensor], neighbors: list[Tensor], upsampling: list[Tensor]
    ) -> tuple[Tensor, Tensor]:
        """The ``fine_context_k`` nearest nodes of each level-0 point -> (distances (N_0, k), node indices
        (N_0, k), pad N_c). ``transformer.fine_context_search``: "pyramid" searches the radius neighbours
        (``neighbors[-1]``) of the node that the upsampling chain gives the point; "all" every node."""
        pts, nodes, k = points[0], points[-1], self.fine_context_k
        if self.fine_context_search == "pyramid":
            nearest = upsampling[0]
            for up in upsampling[1:]:
                nearest = up[nearest]  # level 0 -> its nearest point of each coarser level -> a node
            sq, idx = knn_among_neighbors(pts, nodes, nearest, neighbors[-1], k)
            if idx.shape[1] < k:  # fewer neighbour slots than k: pad (weight 0)
                pad = k - idx.shape[1]
                sq = torch.cat([sq, torch.full_like(sq[:, :1], 1e12).expand(-1, pad)], dim=1)
                idx = torch.cat([idx, torch.full_like(idx[:, :1], nodes.shape[0]).expand(-1, pad)], dim=1)
            return torch.sqrt(sq), idx
        # k - 1 far dummy nodes keep topk's k static for any node count (exportable); their weight is 0
        far = torch.full((k - 1, 3), 1e4, dtype=nodes.dtype, device=nodes.device)
        dist, idx = torch.topk(torch.cdist(pts, torch.cat([nodes, far])), k, dim=1, largest=False)
        return dist, torch.where(idx < nodes.shape[0], idx, torch.full_like(idx, nodes.shape[0]))

    def forward(
        self,
        image: Tensor,
        points: list[Tensor],
        neighbors: list[Tensor],
        subsampling: list[Tensor],
        upsampling: list[Tensor],
    ) -> tuple[Tensor, Tensor, Tensor, Tensor]:
        f = self.features(image, points, neighbors, subsampling, upsampling)
        return f.img_feats_c, f.pcd_feats_c, f.img_feats_f, f.pcd_feats_f


def count_parameters(module: nn.Module) -> int:
    return sum(p.numel() for p in module.parameters())
