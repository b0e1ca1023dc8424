"""The plain forms of grip.runtime.matching's coarse and fine matching: np.partition for every top-k, an
einsum for the fine similarities, float64 windows (the choice among the coarse candidates,
grip.runtime.matching.select_coarse_pairs, is shared). The fast forms must select the same matches
(tests/test_matching_parity.py, seeded random inputs); benchmarks/matching_speed.py times the two.
"""

from __future__ import annotations

import numpy as np

from grip.runtime.matching import no_matches, select_coarse_pairs, within


def _in_topk(sim: np.ndarray, k: int) -> tuple[np.ndarray, np.ndarray]:
    """Masks of the entries in their row's and in their column's top-k: sim (..., A, B) -> two bool arrays of
    its shape (-inf entries may be in them; the callers drop them)."""
    a, b = sim.shape[-2], sim.shape[-1]
    kr, kc = min(k, b), min(k, a)
    row_thr = -np.partition(-sim, kr - 1, axis=-1)[..., kr - 1 : kr]
    col_thr = -np.partition(-sim, kc - 1, axis=-2)[..., kc - 1 : kc, :]
    return sim >= row_thr, sim >= col_thr


def _mutual_topk(sim: np.ndarray, k: int) -> np.ndarray:
    """Mask of the finite entries in both their row's and their column's top-k. sim (..., A, B)."""
    in_row, in_col = _in_topk(sim, k)
    return in_row & in_col & np.isfinite(sim)


def _topk_either(sim: np.ndarray, k: int) -> np.ndarray:
    """Mask of the finite entries in their row's or their column's top-k. sim (..., A, B)."""
    in_row, in_col = _in_topk(sim, k)
    return (in_row | in_col) & np.isfinite(sim)


def coarse_matching_reference(
    img_feats_c: np.ndarray,
    pcd_feats_c: np.ndarray,
    img_mask: np.ndarray | None = None,
    pcd_mask: np.ndarray | None = None,
    *,
    k: int = 3,
    max_distance: float = 0.75,
    min_pairs: int = 96,
    allowed: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Reference of grip.runtime.matching.coarse_matching: its arguments (but ``similarity``) and results."""
    sim = np.asarray(img_feats_c, np.float32) @ np.asarray(pcd_feats_c, np.float32).T  # (M, N_c)
    if allowed is not None:
        sim[~np.asarray(allowed, bool)] = -np.inf
    if img_mask is not None:
        sim[~np.asarray(img_mask, bool)] = -np.inf
    if pcd_mask is not None:
        sim[:, ~np.asarray(pcd_mask, bool)] = -np.inf
    if sim.size == 0 or not np.isfinite(sim).any():
        return no_matches()
    mutual = _mutual_topk(sim, k)
    return select_coarse_pairs(sim, mutual, lambda: _topk_either(sim, k) & ~mutual, max_distance, min_pairs)


def fine_matching_reference(
    img_feats_f: np.ndarray,
    pcd_feats_f: np.ndarray,
    img_patch_index: np.ndarray,
    pcd_patch_index: np.ndarray,
    pcd_patch_mask: np.ndarray,
    coarse_img: np.ndarray,
    coarse_pcd: np.ndarray,
    *,
    img_pixel_mask: np.ndarray | None = None,
    k: int = 1,
    min_similarity: float = 0.75,
    window: tuple[np.ndarray, np.ndarray, float] | None = None,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Reference of grip.runtime.matching.fine_matching: the same arguments and results."""
    if len(coarse_img) == 0:
        return no_matches()
    pix = img_patch_index[coarse_img]  # (P, R)
    pts = pcd_patch_index[coarse_pcd]  # (P, S)
    pts_mask = pcd_patch_mask[coarse_pcd]  # (P, S)
    img_f = np.asarray(img_feats_f, np.float32)[pix]  # (P, R, C)
    pcd_pad = np.concatenate(
        [np.asarray(pcd_feats_f, np.float32), np.zeros((1, pcd_feats_f.shape[1]), np.float32)]
    )
    pcd_f = pcd_pad[np.minimum(pts, len(pcd_feats_f))]  # (P, S, C)
    sim = np.einsum("prc,psc->prs", img_f, pcd_f)
    sim[~np.broadcast_to(pts_mask[:, None, :], sim.shape)] = -np.inf
    if img_pixel_mask is not None:
        pm = np.asarray(img_pixel_mask, bool)[pix]  # (P, R)
        sim[~np.broadcast_to(pm[:, :, None], sim.shape)] = -np.inf
    if window is not None:
        pixel_uv, point_uv, radius = window
        point_pad = np.concatenate([np.asarray(point_uv, np.float64), np.full((1, 2), np.nan)])
        sim[~within(np.asarray(pixel_uv, np.float64)[pix], point_pad[np.minimum(pts, len(point_uv))],
                    radius)] = -np.inf  # fmt: skip
    mutual = _mutual_topk(sim, k) & (sim > min_similarity)
    p, r, s = np.nonzero(mutual)
    return pix[p, r].astype(np.int64), pts[p, s].astype(np.int64), sim[p, r, s].astype(np.float32)
