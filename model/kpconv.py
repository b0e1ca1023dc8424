"""KPConv-FPN point backbone (rigid kernels), GeoTransformer / 2D3D-MATR style, export-friendly.

All modules are tensor-in / tensor-out with static ranks. Neighbour indices come from
``grip.runtime.pyramid`` and are padded with the support size N (a zero feature row / far point is appended
before gathering, so the padded slots contribute nothing).
"""

from __future__ import annotations

import math

import numpy as np
import torch
from torch import Tensor, nn
from torch.nn import functional as F


def kernel_points(radius: float, count: int = 15) -> np.ndarray:
    """Rigid kernel disposition (count = 15): the centre, 6 points at 0.5 r on the axes and 8 at the cube
    corners at 0.85 r. Other counts: centre + a Fibonacci sphere at 0.7 r. Returns (count, 3) float32."""
    if count == 15:
        axes = np.concatenate([np.eye(3), -np.eye(3)]) * 0.5
        corners = np.array([[x, y, z] for x in (-1, 1) for y in (-1, 1) for z in (-1, 1)], float)
        corners = corners / np.sqrt(3.0) * 0.85
        pts = np.concatenate([np.zeros((1, 3)), axes, corners])
    else:
        n = count - 1
        i = np.arange(n) + 0.5
        phi = np.arccos(1 - 2 * i / n)
        theta = math.pi * (1 + 5**0.5) * i
        sphere = np.stack([np.cos(theta) * np.sin(phi), np.sin(theta) * np.sin(phi), np.cos(phi)], 1)
        pts = np.concatenate([np.zeros((1, 3)), 0.7 * sphere])
    return (pts * radius).astype(np.float32)


def kernel_influence(
    q_points: Tensor, s_points: Tensor, neighbors: Tensor, kernel: Tensor, sigma: float
) -> Tensor:
    """Linear kernel correlation (1 - |p - k| / sigma)+ of every neighbour p (relative to its query) with
    every kernel point k. q_points (M,3), s_points (N,3), neighbors (M,H) pad N, kernel (K,3) -> (M, K, H).
    Depends on geometry only, so one call serves every KPConv sharing (queries, neighbours, radius)."""
    far = torch.full_like(s_points[:1], 1e6)
    pts = torch.cat([s_points, far], dim=0)[neighbors] - q_points.unsqueeze(1)  # (M, H, 3)
    # |p - k|^2 = |p|^2 - 2 p.k + |k|^2 as one matmul of augmented vectors (no (M, H, K, 3) tensor)
    p_aug = torch.cat(
        [pts, (pts * pts).sum(-1, keepdim=True), torch.ones_like(pts[..., :1])], dim=-1
    )  # (M,H,5)
    k_aug = torch.cat([-2.0 * kernel.T, torch.ones_like(kernel[:, :1]).T, (kernel * kernel).sum(-1)[None]], 0)
    device = q_points.device.type
    if torch.is_autocast_enabled(device):  # bf16 training: |p|^2 - 2 p.k + |k|^2 cancels, keep it in float32
        with torch.autocast(device, enabled=False):
            sq = torch.matmul(p_aug.float(), k_aug.float())
    else:
        sq = torch.matmul(p_aug, k_aug)  # (M, H, K)
    w = torch.relu(1.0 - torch.sqrt(torch.clamp(sq, min=1e-12)) * (1.0 / sigma))
    return w.transpose(1, 2)


def gather_padded(feats: Tensor, index: Tensor) -> Tensor:
    """feats (N, C), index (M, H) with pad value N -> (M, H, C); padded slots read a zero row."""
    padded = torch.cat([feats, torch.zeros_like(feats[:1])], dim=0)
    return padded[index]


def knn_among_neighbors(
    q_points: Tensor, s_points: Tensor, nearest: Tensor, s_neighbors: Tensor, k: int
) -> tuple[Tensor, Tensor]:
    """Each query's ``k`` nearest support points, searched among the support neighbours s_neighbors
    (N_s, H) (pad N_s, nearest first) of its nearest support point ``nearest`` (N_q,) (the pyramid's
    upsampling index): q_points (N_q, 3), s_points (N_s, 3) -> (squared distances (N_q, k'), indices
    (N_q, k'); a padded slot has index N_s and a squared distance >= 1e12), k' = min(k, H). Exact
    wherever a query's k nearest lie within that neighbour radius (2.5 voxels of the support level)."""
    cand = s_neighbors[nearest]  # (N_q, H)
    far = torch.full_like(s_points[:1], 1e6)
    sq = ((torch.cat([s_points, far], dim=0)[cand] - q_points.unsqueeze(1)) ** 2).sum(-1)  # (N_q, H)
    sq_k, j = torch.topk(sq, min(k, cand.shape[1]), dim=1, largest=False)
    return sq_k, torch.gather(cand, 1, j)


def idw_upsample(
    feats: Tensor, q_points: Tensor, s_points: Tensor, nearest: Tensor, s_neighbors: Tensor, k: int = 3
) -> Tensor:
    """Support features feats (N_s, C) carried to the queries q_points (N_q, 3): inverse squared-distance
    weights over each query's ``k`` nearest support points s_points (N_s, 3) (2D3D-MATR's knn_interpolate,
    k = 3), searched by :func:`knn_among_neighbors` -> (N_q, C)."""
    n = s_points.shape[0]
    sq_k, idx = knn_among_neighbors(q_points, s_points, nearest, s_neighbors, k)
    # clamp, not + eps: the ONNX optimiser drops an added 1e-8 (a point on a support point then reads 0 / 0)
    w = torch.where(idx < n, 1.0 / torch.clamp(sq_k, min=1e-8), torch.zeros_like(sq_k))
    w = w / w.sum(dim=1, keepdim=True)
    return (gather_padded(feats, idx) * w.unsqueeze(-1)).sum(dim=1)


def idw_upsample_reference(
    feats: np.ndarray, q_points: np.ndarray, s_points: np.ndarray, k: int = 3
) -> np.ndarray:
    """float64 oracle of :func:`idw_upsample`: each query's exact k nearest support points by brute force,
    weights 1 / max(d^2, 1e-8) normalised. (N_s, C), (N_q, 3), (N_s, 3) -> (N_q, C)."""
    feats, q_points, s_points = (np.asarray(a, np.float64) for a in (feats, q_points, s_points))
    out = np.zeros((len(q_points), feats.shape[1]))
    for i, q in enumerate(q_points):
        sq = ((s_points - q) ** 2).sum(1)
        near = np.argsort(sq, kind="stable")[:k]
        w = 1.0 / np.maximum(sq[near], 1e-8)
        out[i] = (w[:, None] * feats[near]).sum(0) / w.sum()
    return out


GEOMETRY_DIM = 11


def local_geometry(points: Tensor, neighbors: Tensor, radius: float) -> Tensor:
    """Second-order shape of every point's neighbourhood: points (N,3), neighbors (N,H) pad N -> (N, 11):
    the neighbours' mean offset from the point / radius (3), their covariance / its trace (6: xx yy zz xy xz
    yz; (I - n n^T) / 2 on a plane of normal n, d d^T on a line of direction d), the trace / radius^2 (1),
    the share of the H slots filled (1). Sign-free (no normal orientation), export-friendly (no eigh)."""
    valid = (neighbors < points.shape[0]).to(points.dtype).unsqueeze(-1)  # (N, H, 1)
    rel = (gather_padded(points, neighbors) - points.unsqueeze(1)) * valid  # (N, H, 3)
    filled = valid.sum(dim=1)  # (N, 1)
    count = filled.clamp(min=1.0)
    mean = rel.sum(dim=1) / count
    cen = (rel - mean.unsqueeze(1)) * valid
    cov = torch.matmul(cen.transpose(1, 2), cen) / count.unsqueeze(-1)  # (N, 3, 3)
    trace = cov[:, 0, 0] + cov[:, 1, 1] + cov[:, 2, 2]
    six = torch.stack(
        [cov[:, 0, 0], cov[:, 1, 1], cov[:, 2, 2], cov[:, 0, 1], cov[:, 0, 2], cov[:, 1, 2]], dim=1
    ) / (trace.unsqueeze(1) + 1e-12)
    share = filled * (1.0 / neighbors.shape[1])
    return torch.cat([mean * (1.0 / radius), six, trace.unsqueeze(1) * (1.0 / radius**2), share], dim=1)


def local_geometry_reference(points: np.ndarray, neighbors: np.ndarray, radius: float) -> np.ndarray:
    """Float64 per-point loop oracle of :func:`local_geometry` -> (N, 11)."""
    pts = np.asarray(points, np.float64)
    n, h = neighbors.shape
    out = np.zeros((n, GEOMETRY_DIM))
    for i in range(n):
        idx = neighbors[i][neighbors[i] < n]
        rel = pts[idx] - pts[i]  # (len(idx), 3)
        mean = rel.mean(0) if len(idx) else np.zeros(3)
        cov = (rel - mean).T @ (rel - mean) / max(len(idx), 1)
        tr = np.trace(cov)
        six = np.array([cov[0, 0], cov[1, 1], cov[2, 2], cov[0, 1], cov[0, 2], cov[1, 2]]) / (tr + 1e-12)
        out[i] = np.concatenate([mean / radius, six, [tr / radius**2, len(idx) / h]])
    return out


class GroupNorm1d(nn.Module):
    """GroupNorm over points: (N, C) -> (N, C), statistics over all points of a channel group."""

    def __init__(self, groups: int, channels: int):
        super().__init__()
        self.norm = nn.GroupNorm(math.gcd(groups, channels), channels)

    def forward(self, x: Tensor) -> Tensor:
        return self.norm(x.transpose(0, 1).unsqueeze(0)).squeeze(0).transpose(0, 1)


class KPConv(nn.Module):
    """Rigid kernel-point convolution, linear correlation (1 - d / sigma)+, normalised by neighbour count."""

    def __init__(self, in_dim: int, out_dim: int, kernel_size: int, radius: float, sigma: float):
        super().__init__()
        self.sigma = float(sigma)
        self.register_buffer("kernel", torch.from_numpy(kernel_points(radius, kernel_size)), persistent=False)
        self.weights = nn.Parameter(torch.empty(kernel_size, in_dim, out_dim))
        nn.init.kaiming_uniform_(self.weights.view(kernel_size * in_dim, out_dim).T, a=math.sqrt(5))
        self.bias = nn.Parameter(torch.zeros(out_dim))

    def influence(self, q_points: Tensor, s_points: Tensor, neighbors: Tensor) -> Tensor:
        return kernel_influence(q_points, s_points, neighbors, self.kernel, self.sigma)

    def forward(
        self,
        q_points: Tensor,
        s_points: Tensor,
        s_feats: Tensor,
        neighbors: Tensor,
        influence: Tensor | None = None,
    ) -> Tensor:
        """q_points (M,3), s_points (N,3), s_feats (N,C_in), neighbors (M,H) pad N -> (M, C_out).
        ``influence`` (M, K, H): a precomputed :func:`kernel_influence` for the same geometry."""
        if influence is None:
            influence = self.influence(q_points, s_points, neighbors)
        nb_feats = gather_padded(s_feats, neighbors)  # (M, H, C)
        weighted = torch.matmul(influence, nb_feats)  # (M, K, C)
        out = torch.einsum("mkc,kco->mo", weighted, self.weights)
        count = (neighbors < s_points.shape[0]).sum(dim=1, keepdim=True).clamp(min=1).to(out.dtype)
        return out / count + self.bias


class Unary(nn.Module):
    """Linear -> GroupNorm -> LeakyReLU(0.1) (activation optional)."""

    def __init__(self, in_dim: int, out_dim: int, groups: int = 32, act: bool = True):
        super().__init__()
        self.linear = nn.Linear(in_dim, out_dim, bias=False)
        self.norm = GroupNorm1d(groups, out_dim)
        self.act = act

    def forward(self, x: Tensor) -> Tensor:
        x = self.norm(self.linear(x))
        return F.leaky_relu(x, 0.1) if self.act else x


class ConvBlock(nn.Module):
    """KPConv -> GroupNorm -> LeakyReLU."""

    def __init__(self, in_dim: int, out_dim: int, kernel_size: int, radius: float, sigma: float, groups: int):
        super().__init__()
        self.conv = KPConv(in_dim, out_dim, kernel_size, radius, sigma)
        self.norm = GroupNorm1d(groups, out_dim)

    def forward(
        self,
        q_points: Tensor,
        s_points: Tensor,
        s_feats: Tensor,
        neighbors: Tensor,
        influence: Tensor | None = None,
    ) -> Tensor:
        return F.leaky_relu(self.norm(self.conv(q_points, s_points, s_feats, neighbors, influence)), 0.1)


class ResidualBlock(nn.Module):
    """Bottleneck KPConv residual block; ``strided`` max-pools the shortcut over the subsampling support."""

    def __init__(
        self,
        in_dim: int,
        out_dim: int,
        kernel_size: int,
        radius: float,
        sigma: float,
        groups: int,
        strided: bool = False,
    ):
        super().__init__()
        mid = max(out_dim // 4, 8)
        self.strided = strided
        self.unary1 = Unary(in_dim, mid, groups) if in_dim != mid else nn.Identity()
        self.conv = KPConv(mid, mid, kernel_size, radius, sigma)
        self.norm = GroupNorm1d(groups, mid)
        self.unary2 = Unary(mid, out_dim, groups, act=False)
        self.shortcut = Unary(in_dim, out_dim, groups, act=False) if in_dim != out_dim else nn.Identity()

    def forward(
        self,
        q_points: Tensor,
        s_points: Tensor,
        s_feats: Tensor,
        neighbors: Tensor,
        influence: Tensor | None = None,
    ) -> Tensor:
        x = self.unary1(s_feats)
        x = F.leaky_relu(self.norm(self.conv(q_points, s_points, x, neighbors, influence)), 0.1)
        x = self.unary2(x)
        if self.strided:
            short = gather_padded(s_feats, neighbors).max(dim=1).values
        else:
            short = s_feats
        return F.leaky_relu(x + self.shortcut(short), 0.1)


class KPConvFPN(nn.Module):
    """Encoder over ``num_stages`` pyramid levels and a nearest-upsampling decoder to level 0.

    forward(points, neighbors, subsampling, upsampling) with lists of length L, L, L-1, L-1 (see
    grip.runtime.pyramid) -> (feats_c (N_{L-1}, widths[-1]), feats_f (N_0, fine_dim)).
    """

    def __init__(
        self,
        widths: tuple[int, ...],
        fine_dim: int,
        base_voxel: float,
        radius_factor: float = 2.5,
        sigma_factor: float = 2.0,
        kernel_size: int = 15,
        groups: int = 32,
        geometry: bool = False,
        upsampling: str = "nearest",
    ):
        super().__init__()
        self.num_stages = len(widths)
        self.idw = upsampling == "idw"  # else the nearest coarser point's feature (the pyramid's index)
        self.radius0 = radius_factor * base_voxel
        # point.geometry: the level-0 neighbourhood shape (local_geometry) added to the first block's
        # output by a zero-initialised linear layer, so a net loaded from one without it starts the same
        self.geometry_in = nn.Linear(GEOMETRY_DIM, widths[0] // 2) if geometry else None
        if self.geometry_in is not None:
            nn.init.zeros_(self.geometry_in.weight)
            nn.init.zeros_(self.geometry_in.bias)
        self.enc_first = nn.ModuleList()
        self.enc_rest = nn.ModuleList()
        self.strided = nn.ModuleList()
        for level, width in enumerate(widths):
            radius = radius_factor * base_voxel * 2.0**level
            sigma = sigma_factor * base_voxel * 2.0**level
            if level == 0:
                self.enc_first.append(ConvBlock(1, width // 2, kernel_size, radius, sigma, groups))
                self.enc_rest.append(ResidualBlock(width // 2, width, kernel_size, radius, sigma, groups))
            else:
                prev = widths[level - 1]
                prev_radius = radius_factor * base_voxel * 2.0 ** (level - 1)
                prev_sigma = sigma_factor * base_voxel * 2.0 ** (level - 1)
                self.strided.append(
                    ResidualBlock(prev, prev, kernel_size, prev_radius, prev_sigma, groups, strided=True)
                )
                self.enc_first.append(ResidualBlock(prev, width, kernel_size, radius, sigma, groups))
                self.enc_rest.append(ResidualBlock(width, width, kernel_size, radius, sigma, groups))
        self.decoders = nn.ModuleList()
        for level in range(self.num_stages - 2, -1, -1):
            self.decoders.append(Unary(widths[level + 1] + widths[level], widths[level], groups))
        self.fine_head = nn.Linear(widths[0], fine_dim)

    def encode(
        self, points: list[Tensor], neighbors: list[Tensor], subsampling: list[Tensor]
    ) -> list[Tensor]:
        """Encoder features of every level: [(N_l, widths[l])]."""
        feats = torch.ones_like(points[0][:, :1])
        skips = []
        for level in range(self.num_stages):
            p, nb = points[level], neighbors[level]
            if level > 0:
                sub = subsampling[level - 1]
                strided = self.strided[level - 1]
                infl_sub = strided.conv.influence(p, points[level - 1], sub)
                feats = strided(p, points[level - 1], feats, sub, infl_sub)
            first, rest = self.enc_first[level], self.enc_rest[level]
            infl = first.conv.influence(p, p, nb)  # geometry only: shared by both blocks of the level
            feats = first(p, p, feats, nb, infl)
            if level == 0 and self.geometry_in is not None:
                feats = feats + self.geometry_in(local_geometry(p, nb, self.radius0))
            feats = rest(p, p, feats, nb, infl)
            skips.append(feats)
        return skips

    def decode(
        self,
        skips: list[Tensor],
        upsampling: list[Tensor],
        points: list[Tensor] | None = None,
        neighbors: list[Tensor] | None = None,
    ) -> Tensor:
        """Decoder from the coarsest level to level 0 -> (N_0, fine_dim): each level takes the coarser one's
        features at its nearest coarser point, or (``upsampling="idw"``, which needs ``points`` and
        ``neighbors``) inverse-distance weighted over its 3 nearest (:func:`idw_upsample`)."""
        if self.idw and (points is None or neighbors is None):
            raise ValueError("KPConvFPN(upsampling='idw').decode needs points and neighbors")
        x = skips[-1]
        for i, level in enumerate(range(self.num_stages - 2, -1, -1)):
            if self.idw:
                up = idw_upsample(
                    x, points[level], points[level + 1], upsampling[level], neighbors[level + 1]
                )
            else:
                up = x[upsampling[level]]  # (N_level, C)
            x = self.decoders[i](torch.cat([up, skips[level]], dim=1))
        return self.fine_head(x)

    def forward(
        self,
        points: list[Tensor],
        neighbors: list[Tensor],
        subsampling: list[Tensor],
        upsampling: list[Tensor],
    ) -> tuple[Tensor, Tensor]:
        skips = self.encode(points, neighbors, subsampling)
        return skips[-1], self.decode(skips, upsampling, points, neighbors)
