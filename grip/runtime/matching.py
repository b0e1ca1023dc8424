"""Coarse-to-fine correspondence selection in NumPy (the data-dependent part kept out of the networks).

Inputs are L2-normalised features from the stage-1/2 networks:

- coarse: image patches ``img_feats_c`` (M, C) on the stride-8 grid (row-major), point nodes
  ``pcd_feats_c`` (N_c, C) (the last pyramid level);
- fine: image pixels ``img_feats_f`` (H_f*W_f, C_f) on the fine grid (row-major), points
  ``pcd_feats_f`` (N_f, C_f) (pyramid level 0).

Coarse matching is a mutual top-k on feature distance over valid patches x valid nodes; each
matched (patch, node) pair is refined by a mutual top-k between the patch's fine pixels and the
node's point patch (each fine point belongs to its nearest node, at most 128 per node, nodes with
<= 5 points dropped). The best ``max_correspondences`` by fine similarity are kept for PnP.

``guided`` (ours) lists stage 1's guided passes: after its PnP the same features are matched again, only near
where the pose projects the nodes and points (the T0 window of stage 2), once per (C, F) pair of radii
(grip.runtime.pipeline.guided_passes). Text form (``grip eval --guided``, ``tools.publish --matching``):
``"C:F/C:F"``, ``none`` for an unwindowed level, ``off`` for no pass (:func:`parse_guided`).
``guided_starts`` k (ours) runs the passes from up to k poses: stage 1's own, then the sequential-RANSAC modes
of its unguided matches; the pose with the most support on the unguided matches is reported
(grip.runtime.pipeline.guided_search). ``guided_screen`` d (ours) picks that start after its first d passes
and runs the rest of the passes from it alone (0: every start runs every pass).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from scipy.spatial import cKDTree

from grip.errors import GripInputError

Radii = tuple[float | None, float | None]
MAX_GUIDED_STARTS = 8


def parse_guided(value: Any, source: str = "matching.guided") -> tuple[Radii, ...]:
    """Guided passes from their text form ``"C:F/C:F"`` (``none``: that level unwindowed; ``""`` / ``off``: no
    pass) or a sequence of (C, F) pairs (JSON / YAML lists) -> ((C, F), ...) with radii > 0 or None (pixels
    at the pose's reference width); GripInputError naming ``source`` otherwise."""
    if isinstance(value, str):
        text = value.strip().lower()
        passes: Sequence[Any] = [] if text in ("", "off") else [p.split(":") for p in text.split("/")]
    elif isinstance(value, Sequence):
        passes = value
    else:
        raise GripInputError(source, f"expected 'C:F/C:F' or a list of [C, F] pairs, got {value!r}",
                             field="guided")  # fmt: skip
    out = []
    for radii in passes:
        try:
            if isinstance(radii, str) or len(radii) != 2:
                raise ValueError
            pair = tuple(None if r is None or str(r).strip().lower() == "none" else float(r) for r in radii)
        except (TypeError, ValueError):
            raise GripInputError(source, f"each pass needs two radii C, F (pixels or none), got {radii!r}",
                                 field="guided") from None  # fmt: skip
        if any(r is not None and not 0 < r < float("inf") for r in pair) or pair == (None, None):
            raise GripInputError(source, f"radii must be > 0 and finite, at least one of the two set, got "
                                 f"{radii!r}", field="guided")  # fmt: skip
        out.append(pair)
    return tuple(out)


def format_guided(passes: Sequence[Radii]) -> str:
    """The text form of guided passes (the inverse of :func:`parse_guided`)."""

    def one(r: float | None) -> str:
        return "none" if r is None else f"{r:g}"

    return "/".join(f"{one(c)}:{one(f)}" for c, f in passes) or "off"


@dataclass(frozen=True)
class MatchingConfig:
    coarse_k: int = 3
    coarse_max_distance: float = 0.75
    coarse_min_pairs: int = 96
    fine_k: int = 1
    fine_min_similarity: float = 0.75
    max_correspondences: int = 2048
    patch_max_points: int = 128
    patch_min_points: int = 5
    # stage 2 with a T0 (ours; issue 16): match only near T0's projection. A patch / node pair is a
    # candidate when the node projects within prior_radius_c of the patch centre, a fine pixel / point
    # pair when the point projects within prior_radius_f of the pixel; pixels at the pose's reference
    # width (pnp.reference_width), None: no window (the paper's global matching)
    prior_radius_c: float | None = None
    prior_radius_f: float | None = None
    # stage 1's guided passes (ours, see the module doc): ((C, F), ...) radii as prior_radius_*; () = none
    guided: tuple[Radii, ...] = ()
    # the guided passes' starting poses (ours): stage 1's own, then up to k - 1 sequential-RANSAC modes
    guided_starts: int = 1
    # with several starts (ours): the passes each start runs before the one with the most unguided support is
    # picked and runs the rest alone; 0 (or >= the number of passes): every start runs every pass
    guided_screen: int = 0

    def __post_init__(self) -> None:
        object.__setattr__(self, "guided", parse_guided(self.guided))
        k = self.guided_starts
        if isinstance(k, bool) or not isinstance(k, int) or not 1 <= k <= MAX_GUIDED_STARTS:
            message = f"must be an integer 1..{MAX_GUIDED_STARTS}, got {k!r}"
            raise GripInputError("matching.guided_starts", message, field="guided_starts")
        check_guided_screen(self.guided_screen)


def check_guided_screen(depth: Any, source: str = "matching.guided_screen") -> int:
    """matching.guided_screen (or the flag ``source`` that sets it): an int >= 0; GripInputError otherwise."""
    if isinstance(depth, bool) or not isinstance(depth, int) or depth < 0:
        raise GripInputError(source, f"must be an integer >= 0 (0: every pass), got {depth!r}",
                             field="guided_screen")  # fmt: skip
    return depth


@dataclass(frozen=True)
class PriorWindow:
    """Where T0 puts things, for windowed matching: original-image (u, v) of the patch centres (M, 2), the
    nodes' T0 projections (N_c, 2), the fine pixel centres (H_f*W_f, 2) and the fine points' T0
    projections (N_f, 2) (NaN behind the camera: never a candidate), and the two radii in original-image
    pixels (None: that level unwindowed)."""

    patch_uv: np.ndarray
    node_uv: np.ndarray
    pixel_uv: np.ndarray
    point_uv: np.ndarray
    radius_c: float | None
    radius_f: float | None


def within(a: np.ndarray, b: np.ndarray, radius: float) -> np.ndarray:
    """|a_i - b_j| <= radius for (..., A, 2) x (..., B, 2) -> (..., A, B) bool (NaN: False)."""
    return within_sq(a, b) <= radius * radius


def within_fast(a: np.ndarray, b: np.ndarray, radius: float) -> np.ndarray:
    """:func:`within` (float64 (..., A, 2) x (..., B, 2) -> (..., A, B) bool, the same mask) in a third of its
    time: the squared distances in float32, then the entries that float32 cannot decide, |d^2 - r^2| under a
    bound on its rounding (2^-19 (r S + r^2) with S = max |a| + r; the error is below 2^-24 (12 r S + 3 r^2)
    there), decided again in float64 by :func:`within`'s own arithmetic. A ``b`` with a coordinate beyond S
    is farther than r from every ``a`` and is never within, nor is a NaN / inf one. Keep the small side in
    ``a`` (pixels; the projections, which can be huge, in ``b``): S and so the entries to decide again grow
    with max |a|."""
    a, b = np.asarray(a, np.float64), np.asarray(b, np.float64)
    finite_a = np.abs(a[np.isfinite(a)])
    scale = (float(finite_a.max()) if finite_a.size else 0.0) + float(radius)
    b = np.where((np.abs(b) <= scale).all(axis=-1, keepdims=True), b, np.nan)  # too far or NaN: never within
    d2 = within_sq(a.astype(np.float32), b.astype(np.float32))
    r2 = float(radius) * float(radius)
    out = d2 <= r2
    near = np.flatnonzero(np.abs(d2 - np.float32(r2)) <= 2.0**-19 * (float(radius) * scale + r2))
    if near.size:
        *batch, i, j = np.unravel_index(near, d2.shape)
        pairs_a, pairs_b = a[(*batch, i)][:, None], b[(*batch, j)][:, None]  # (n, 1, 2) each
        out.flat[near] = within(pairs_a, pairs_b, radius).reshape(-1)
    return out


def within_sq(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Squared distances |a_i - b_j|^2 for (..., A, 2) x (..., B, 2) -> (..., A, B), in the inputs' dtype."""
    du = a[..., :, None, 0] - b[..., None, :, 0]  # per coordinate: no (..., A, B, 2) temporary to reduce
    dv = a[..., :, None, 1] - b[..., None, :, 1]
    du *= du
    dv *= dv
    du += dv
    return du


@dataclass
class Correspondences:
    """Selected 2D-3D matches: fine-pixel and fine-point indices, their similarity, and the coarse pairs."""

    pixel_index: np.ndarray  # (K,) int64 into the fine pixel grid (row-major)
    point_index: np.ndarray  # (K,) int64 into the fine points
    scores: np.ndarray  # (K,) float32, fine cosine similarity
    coarse_img: np.ndarray  # (P,) int64 matched image patches
    coarse_pcd: np.ndarray  # (P,) int64 matched point nodes
    coarse_scores: np.ndarray  # (P,) float32


def point_patches(
    points_f: np.ndarray, nodes: np.ndarray, max_points: int = 128, min_points: int = 5
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Partition fine points into node patches: each point joins its nearest node; a node keeps its
    ``max_points`` nearest members. Returns ``index`` (N_c, max_points) int64 padded with N_f,
    ``mask`` (N_c, max_points) bool, ``node_mask`` (N_c,) bool (False for nodes with <= min_points)."""
    n_f, n_c = len(points_f), len(nodes)
    index = np.full((n_c, max_points), n_f, dtype=np.int64)
    if n_f == 0 or n_c == 0:
        return index, np.zeros((n_c, max_points), bool), np.zeros(n_c, bool)
    dist, owner = cKDTree(nodes).query(points_f, k=1)
    owner = np.asarray(owner, dtype=np.int64)
    order = np.lexsort((np.arange(n_f), dist, owner))  # by owner, then distance, then index
    owner_sorted = owner[order]
    starts = np.searchsorted(owner_sorted, np.arange(n_c), side="left")
    rank = np.arange(n_f) - starts[owner_sorted]
    keep = rank < max_points
    index[owner_sorted[keep], rank[keep]] = order[keep]
    mask = index < n_f
    node_mask = mask.sum(axis=1) > min_points
    return index, mask, node_mask


def image_patches(height_f: int, width_f: int, ratio: int) -> np.ndarray:
    """Fine-pixel indices of each coarse patch: (H_c*W_c, ratio*ratio) int64, both grids row-major,
    with H_c = height_f // ratio, W_c = width_f // ratio."""
    h_c, w_c = height_f // ratio, width_f // ratio
    rows = np.arange(h_c)[:, None, None, None] * ratio + np.arange(ratio)[None, None, :, None]
    cols = np.arange(w_c)[None, :, None, None] * ratio + np.arange(ratio)[None, None, None, :]
    return (rows * width_f + cols).reshape(h_c * w_c, ratio * ratio).astype(np.int64)


def grid_pixels(height: int, width: int, stride: float) -> np.ndarray:
    """Input-image pixel coordinates (u, v) of the cell centres of a stride-``stride`` grid (DESIGN §3):
    u = (j + 0.5) * stride - 0.5. Returns (height*width, 2) float64, row-major."""
    v, u = np.meshgrid(np.arange(height), np.arange(width), indexing="ij")
    uv = np.stack([u.reshape(-1), v.reshape(-1)], axis=1).astype(np.float64)
    return (uv + 0.5) * stride - 0.5


def _kth_largest(sim: np.ndarray, k: int, axis: int) -> np.ndarray:
    """The k-th largest entry of ``sim`` along ``axis`` (k capped at that axis's length), kept as a length-1
    axis. k = 1 is the largest (NaN ignored, as np.partition ranks it), without the partition's cost."""
    k = min(k, sim.shape[axis])
    if k == 1:
        return np.fmax.reduce(sim, axis=axis, keepdims=True)
    return -np.take(np.partition(-sim, k - 1, axis=axis), [k - 1], axis=axis)


def no_matches() -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Empty (int64, int64, float32) index / index / score arrays."""
    e = np.zeros(0, np.int64)
    return e, e, np.zeros(0, np.float32)


def coarse_similarity(img_feats_c: np.ndarray, pcd_feats_c: np.ndarray) -> np.ndarray:
    """Cosine similarity of every patch / node pair: (M, C) x (N_c, C) -> (M, N_c) float32."""
    return np.asarray(img_feats_c, np.float32) @ np.asarray(pcd_feats_c, np.float32).T


def coarse_matching(
    img_feats_c: np.ndarray,
    pcd_feats_c: np.ndarray,
    img_mask: np.ndarray | None = None,
    pcd_mask: np.ndarray | None = None,
    *,
    k: int = 3,
    max_distance: float = 0.75,
    min_pairs: int = 96,
    allowed: np.ndarray | None = None,
    similarity: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Mutual top-k patch/node pairs. Pairs are kept if their feature distance
    sqrt(2 - 2 cos) <= ``max_distance``; when fewer pass, the ``min_pairs`` best mutual pairs are kept,
    and when there are fewer mutual pairs than that, the best one-sided top-k pairs fill up to ``min_pairs``.
    ``allowed`` (M, N_c) bool: the only candidate pairs (a T0 window; None: all). ``similarity``: their
    :func:`coarse_similarity`, when already computed (it is read, not changed).
    Returns ``img_idx`` (P,), ``pcd_idx`` (P,) int64 and ``scores`` (P,) = cosine, best first."""
    sim = coarse_similarity(img_feats_c, pcd_feats_c) if similarity is None else similarity  # (M, N_c)
    if allowed is not None:  # a new array: the one given is read, not written
        sim = np.where(np.asarray(allowed, bool), np.asarray(sim, np.float32), np.float32(-np.inf))
    elif similarity is not None:
        sim = np.array(similarity, np.float32)  # a copy: the masks below write into it
    if img_mask is not None:
        sim[~np.asarray(img_mask, bool)] = -np.inf
    if pcd_mask is not None:
        sim[:, ~np.asarray(pcd_mask, bool)] = -np.inf
    if sim.size == 0 or not np.isfinite(sim).any():
        return no_matches()
    in_row, in_col = sim >= _kth_largest(sim, k, -1), sim >= _kth_largest(sim, k, -2)
    finite = np.isfinite(sim)
    mutual = in_row & in_col & finite
    one_sided = lambda: (in_row ^ in_col) & finite  # noqa: E731 - in one top-k but not both, made if asked
    return select_coarse_pairs(sim, mutual, one_sided, max_distance, min_pairs)


def select_coarse_pairs(
    sim: np.ndarray,
    mutual: np.ndarray,
    one_sided: Callable[[], np.ndarray],
    max_distance: float,
    min_pairs: int,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """:func:`coarse_matching`'s choice from the masked similarity ``sim`` (M, N_c) and its ``mutual`` top-k
    mask (M, N_c) bool: the mutual pairs by cosine, best first, those within ``max_distance`` (at least the
    ``min_pairs`` best), then, while fewer than ``min_pairs``, the best of ``one_sided()`` (the pairs in one
    top-k only; asked for only then)."""
    img_idx, pcd_idx = np.nonzero(mutual)
    scores = sim[img_idx, pcd_idx]
    order = np.argsort(-scores, kind="stable")
    img_idx, pcd_idx, scores = img_idx[order], pcd_idx[order], scores[order]
    dist = np.sqrt(np.maximum(2.0 - 2.0 * scores, 0.0))
    keep = dist <= max_distance
    if keep.sum() < min_pairs:
        keep = np.arange(len(scores)) < min_pairs
    img_idx, pcd_idx, scores = img_idx[keep], pcd_idx[keep], scores[keep]
    if len(scores) < min_pairs:  # too few mutual pairs: add the best one-sided top-k pairs
        ei, ep = np.nonzero(one_sided())
        es = sim[ei, ep]
        take = np.argsort(-es, kind="stable")[: min_pairs - len(scores)]
        img_idx = np.concatenate([img_idx, ei[take]])
        pcd_idx = np.concatenate([pcd_idx, ep[take]])
        scores = np.concatenate([scores, es[take]])
    return img_idx.astype(np.int64), pcd_idx.astype(np.int64), scores.astype(np.float32)


def fine_matching(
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
    """Mutual top-k between the fine pixels of each matched patch and the points of its node.
    img_feats_f (H_f*W_f, C), pcd_feats_f (N_f, C), img_patch_index (M, r*r), pcd_patch_index /
    pcd_patch_mask (N_c, S), coarse_img / coarse_pcd (P,); ``window`` (pixel_uv (H_f*W_f, 2), point_uv
    (N_f, 2), radius): only pixel / point pairs within radius are candidates. Returns pixel (K,), point (K,)
    indices and cosine scores (K,), unsorted."""
    pcd = np.asarray(pcd_feats_f, np.float32)
    pts_mask = np.asarray(pcd_patch_mask, bool)[coarse_pcd]  # (P, S)
    used = np.flatnonzero(pts_mask.any(axis=0))
    if len(coarse_img) == 0 or len(pcd) == 0 or used.size == 0:
        return no_matches()
    # the columns after the last member of any matched node are padding in every row (a node holds ~12-18
    # points of its 128 slots): left out, they change no maximum and no match
    width = int(used[-1]) + 1
    pts_mask = pts_mask[:, :width]
    pix = img_patch_index[coarse_img]  # (P, R)
    pts = pcd_patch_index[coarse_pcd][:, :width]  # (P, S'), padded with N_f
    pts_in = np.minimum(pts, len(pcd) - 1)  # the padding reads a real point and is masked below
    img_f = np.asarray(img_feats_f, np.float32)[pix]  # (P, R, C)
    sim = np.matmul(img_f, pcd[pts_in].transpose(0, 2, 1))  # (P, R, S'): BLAS, not einsum's loop
    ok = pts_mask[:, None, :]  # (P, 1, S')
    if img_pixel_mask is not None:
        ok = ok & np.asarray(img_pixel_mask, bool)[pix][:, :, None]
    if window is not None:
        pixel_uv, point_uv, radius = window
        point_at = np.asarray(point_uv, np.float64)[pts_in]  # (P, S', 2)
        point_at[pts >= len(point_uv)] = np.nan
        ok = ok & within_fast(np.asarray(pixel_uv, np.float64)[pix], point_at, radius)
    sim[~np.broadcast_to(ok, sim.shape)] = -np.inf
    best = (sim >= _kth_largest(sim, k, -1)) & (sim >= _kth_largest(sim, k, -2)) & (sim > min_similarity)
    p, r, s = np.unravel_index(np.flatnonzero(best), sim.shape)  # one flat scan, not a 3-D nonzero
    return pix[p, r].astype(np.int64), pts[p, s].astype(np.int64), sim[p, r, s].astype(np.float32)


def top_correspondences(
    pixel_index: np.ndarray, point_index: np.ndarray, scores: np.ndarray, limit: int
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The ``limit`` highest-scoring unique (pixel, point) matches, best first."""
    if len(scores) == 0:
        return pixel_index, point_index, scores
    key = pixel_index.astype(np.int64) * (int(point_index.max()) + 1) + point_index
    order = np.lexsort((np.arange(len(scores)), -scores))
    _, first = np.unique(key[order], return_index=True)
    order = order[np.sort(first)][:limit]
    return pixel_index[order], point_index[order], scores[order]


def match(
    img_feats_c: np.ndarray,
    pcd_feats_c: np.ndarray,
    img_feats_f: np.ndarray,
    pcd_feats_f: np.ndarray,
    img_patch_index: np.ndarray,
    pcd_patch_index: np.ndarray,
    pcd_patch_mask: np.ndarray,
    pcd_node_mask: np.ndarray,
    config: MatchingConfig,
    *,
    img_patch_mask: np.ndarray | None = None,
    img_pixel_mask: np.ndarray | None = None,
    prior: PriorWindow | None = None,
    coarse_sim: np.ndarray | None = None,
) -> Correspondences:
    """Coarse mutual top-k -> fine mutual top-k -> best ``config.max_correspondences`` (see module doc).
    ``img_patch_mask`` (M,) / ``img_pixel_mask`` (H_f*W_f,) mask patches/pixels without valid depth when
    depth is known (never at inference without depth); ``prior``: match only near T0's projections;
    ``coarse_sim``: :func:`coarse_similarity` of the coarse features, when already computed."""
    allowed = window = None
    if prior is not None and prior.radius_c is not None:
        allowed = within_fast(prior.patch_uv, prior.node_uv, prior.radius_c)
    if prior is not None and prior.radius_f is not None:
        window = (prior.pixel_uv, prior.point_uv, prior.radius_f)
    ci, cp, cs = coarse_matching(
        img_feats_c,
        pcd_feats_c,
        img_patch_mask,
        pcd_node_mask,
        k=config.coarse_k,
        max_distance=config.coarse_max_distance,
        min_pairs=config.coarse_min_pairs,
        allowed=allowed,
        similarity=coarse_sim,
    )
    pi, qi, sc = fine_matching(
        img_feats_f,
        pcd_feats_f,
        img_patch_index,
        pcd_patch_index,
        pcd_patch_mask,
        ci,
        cp,
        img_pixel_mask=img_pixel_mask,
        k=config.fine_k,
        min_similarity=config.fine_min_similarity,
        window=window,
    )
    pi, qi, sc = top_correspondences(pi, qi, sc, config.max_correspondences)
    return Correspondences(pi, qi, sc, ci, cp, cs)


def coarse_correspondences(
    m: Correspondences, patch_pixels: np.ndarray, nodes: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The coarse matches as 2D-3D pairs for a coarse pose: (pixels (P, 2) = the matched patches' centres
    ``patch_pixels[coarse_img]``, points (P, 3) = the matched nodes, scores (P,) = their coarse similarity).
    ``patch_pixels`` (M, 2): patch centres in the pixel frame the pose is solved in."""
    return (
        np.asarray(patch_pixels, np.float64)[m.coarse_img],
        np.asarray(nodes, np.float64)[m.coarse_pcd],
        np.asarray(m.coarse_scores, np.float64),
    )
