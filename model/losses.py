"""Circle losses (GeoTransformer / 2D3D-MATR form) on L2-normalised features."""

from __future__ import annotations

import torch
from torch import Tensor
from torch.nn import functional as F

from model.config import LossConfig

_BIG = 1e5


def _feature_distance(a: Tensor, b: Tensor) -> Tensor:
    """Euclidean distance of unit vectors: sqrt(2 - 2 a.b). Broadcasts over leading dims."""
    return torch.sqrt(torch.clamp(2.0 - 2.0 * (a * b).sum(-1), min=1e-8))


def circle_terms(
    dist: Tensor,
    pos: Tensor,
    neg: Tensor,
    pos_scales: Tensor | None,
    cfg: LossConfig,
    log_scale: float,
    dim: int,
) -> tuple[Tensor, Tensor]:
    """Per-anchor circle loss along ``dim`` of dist (A, B) with bool pos / neg masks.
    Returns (loss per anchor, bool mask of anchors having >= 1 positive and >= 1 negative)."""
    pos_f, neg_f = pos.to(dist.dtype), neg.to(dist.dtype)
    pos_w = torch.clamp(dist - _BIG * (1 - pos_f) - cfg.pos_optimal, min=0.0)
    if pos_scales is not None:
        pos_w = pos_w * pos_scales
    neg_w = torch.clamp(cfg.neg_optimal - (dist + _BIG * (1 - neg_f)), min=0.0)
    pos_w, neg_w = pos_w.detach(), neg_w.detach()
    # as in GeoTransformer / 2D3D-MATR, entries outside the masks stay in the log-sum-exp with weight 0
    # (each adds exp(0)): this damps the pull on positives while the negatives are still at the optimum,
    # which otherwise collapses all features onto one vector in the first steps
    lp = torch.logsumexp(log_scale * (dist - cfg.pos_margin) * pos_w, dim=dim)
    ln = torch.logsumexp(log_scale * (cfg.neg_margin - dist) * neg_w, dim=dim)
    loss = F.softplus(lp + ln) / log_scale
    valid = (pos.sum(dim) > 0) & (neg.sum(dim) > 0)
    return loss, valid


def coarse_circle_loss(
    img_feats_c: Tensor,
    pcd_feats_c: Tensor,
    overlaps: Tensor,
    img_mask: Tensor,
    pcd_mask: Tensor,
    cfg: LossConfig,
) -> Tensor:
    """Overlap-weighted circle loss over patches (M, C) x nodes (N, C) with overlaps (M, N).
    Positives: overlap > cfg.coarse_pos_overlap (weighted by sqrt(overlap)); negatives: < coarse_neg_overlap.
    Only valid patches / nodes take part. Returns a scalar (0 when no anchor qualifies)."""
    img = img_feats_c[img_mask]
    pcd = pcd_feats_c[pcd_mask]
    ov = overlaps[img_mask][:, pcd_mask]
    dist = torch.sqrt(torch.clamp(2.0 - 2.0 * img @ pcd.T, min=1e-8))
    pos = ov > cfg.coarse_pos_overlap
    neg = ov < cfg.coarse_neg_overlap
    scales = torch.sqrt(torch.where(pos, ov, torch.zeros_like(ov)))
    row, row_ok = circle_terms(dist, pos, neg, scales, cfg, cfg.coarse_log_scale, dim=1)
    col, col_ok = circle_terms(dist, pos, neg, scales, cfg, cfg.coarse_log_scale, dim=0)
    terms = []
    if row_ok.any():
        terms.append(row[row_ok].mean())
    if col_ok.any():
        terms.append(col[col_ok].mean())
    if not terms:
        return dist.sum() * 0.0
    return sum(terms) / len(terms)


def fine_circle_loss(
    img_feats_f: Tensor,
    pcd_feats_f: Tensor,
    pixel: Tensor,
    point: Tensor,
    pix_cand: Tensor,
    pix_pos: Tensor,
    pix_neg: Tensor,
    pt_cand: Tensor,
    pt_pos: Tensor,
    pt_neg: Tensor,
    cfg: LossConfig,
) -> Tensor:
    """Circle loss of sampled ground-truth pairs against local candidates (see model.targets.FineCandidates).
    img_feats_f (H_f*W_f, C), pcd_feats_f (N_0, C); anchors (S,); candidates (S, A) / (S, B), padded."""
    if pixel.numel() == 0:
        return img_feats_f.sum() * 0.0
    pcd_pad = torch.cat([pcd_feats_f, torch.zeros_like(pcd_feats_f[:1])], 0)
    img_pad = torch.cat([img_feats_f, torch.zeros_like(img_feats_f[:1])], 0)
    a_pix = img_feats_f[pixel]  # (S, C)
    a_pt = pcd_feats_f[point]
    d_pix = _feature_distance(a_pix.unsqueeze(1), pcd_pad[pix_cand])  # (S, A)
    d_pt = _feature_distance(a_pt.unsqueeze(1), img_pad[pt_cand])  # (S, B)
    l1, ok1 = circle_terms(d_pix, pix_pos, pix_neg, None, cfg, cfg.fine_log_scale, dim=1)
    l2, ok2 = circle_terms(d_pt, pt_pos, pt_neg, None, cfg, cfg.fine_log_scale, dim=1)
    terms = []
    if ok1.any():
        terms.append(l1[ok1].mean())
    if ok2.any():
        terms.append(l2[ok2].mean())
    if not terms:
        return d_pix.sum() * 0.0
    return sum(terms) / len(terms)


def fine_global_circle_loss(
    img_feats_f: Tensor, pcd_feats_f: Tensor, pixel: Tensor, point: Tensor, pos: Tensor, neg: Tensor,
    cfg: LossConfig,
) -> Tensor:  # fmt: skip
    """2D3D-MATR's fine loss: circle loss over the (S, S) distances between the sampled ground-truth pixels
    ``img_feats_f[pixel]`` and points ``pcd_feats_f[point]``, rows and columns, with bool masks pos / neg."""
    if pixel.numel() == 0:
        return img_feats_f.sum() * 0.0
    a, b = img_feats_f[pixel], pcd_feats_f[point]
    dist = torch.sqrt(torch.clamp(2.0 - 2.0 * a @ b.T, min=1e-8))
    row, row_ok = circle_terms(dist, pos, neg, None, cfg, cfg.fine_log_scale, dim=1)
    col, col_ok = circle_terms(dist, pos, neg, None, cfg, cfg.fine_log_scale, dim=0)
    terms = [x[ok].mean() for x, ok in ((row, row_ok), (col, col_ok)) if ok.any()]
    return sum(terms) / len(terms) if terms else dist.sum() * 0.0


def circle_losses(
    img_feats_c: Tensor,
    pcd_feats_c: Tensor,
    img_feats_f: Tensor,
    pcd_feats_f: Tensor,
    t: dict[str, Tensor],
    cfg: LossConfig,
) -> tuple[Tensor, Tensor, Tensor]:
    """The coarse + fine circle losses of one sample -> (weighted total, coarse, fine). ``t``: the targets
    of model.train.target_tensors (``overlaps``, the patch / node masks, the fine anchors and candidates).
    Stage 1 applies it to its own features, stage 2 to the refined ones."""
    coarse = coarse_circle_loss(
        img_feats_c, pcd_feats_c, t["overlaps"], t["img_patch_mask"], t["pcd_node_mask"], cfg
    )
    fines = []
    if cfg.fine_mode in ("local", "both"):
        fines.append(fine_circle_loss(
            img_feats_f, pcd_feats_f, t["pixel"], t["point"], t["pix_cand"], t["pix_pos"], t["pix_neg"],
            t["pt_cand"], t["pt_pos"], t["pt_neg"], cfg,
        ))  # fmt: skip
    if cfg.fine_mode in ("global", "both"):
        fines.append(fine_global_circle_loss(
            img_feats_f, pcd_feats_f, t["pixel"], t["point"], t["glob_pos"], t["glob_neg"], cfg
        ))  # fmt: skip
    fine = sum(fines) / len(fines)
    return cfg.coarse_weight * coarse + cfg.fine_weight * fine, coarse, fine


def aux_losses(
    log_depth: Tensor, normals: Tensor, t: dict[str, Tensor], cfg: LossConfig
) -> tuple[Tensor, Tensor, Tensor]:
    """The depth / normal head's losses (issue 12 item 7) -> (weighted total, depth, normal): mean L1 of
    log depth over the fine pixels with sensor depth (``t["aux_depth"]`` (H_f*W_f,), 0 = none) and mean
    1 - cos of the normals over those with a valid normal (``t["aux_normal"]`` (H_f*W_f, 3),
    ``t["aux_normal_valid"]``). log_depth (H_f*W_f,), normals (H_f*W_f, 3) unit."""
    has_depth = t["aux_depth"] > 0
    target = torch.log(torch.where(has_depth, t["aux_depth"], torch.ones_like(t["aux_depth"])))
    depth = ((log_depth - target).abs() * has_depth).sum() / has_depth.sum().clamp(min=1)
    valid = t["aux_normal_valid"]
    normal = ((1.0 - (normals * t["aux_normal"]).sum(-1)) * valid).sum() / valid.sum().clamp(min=1)
    return cfg.aux_depth_weight * depth + cfg.aux_normal_weight * normal, depth, normal
