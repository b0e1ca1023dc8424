"""Coarse cross-modal transformer: [self, cross] blocks over image patches and point nodes, with a
Fourier positional embedding of normalised pixel and centred 3D coordinates. Reused by stage 2."""

from __future__ import annotations

import math

import torch
from torch import Tensor, nn


def fourier_features(x: Tensor, num_frequencies: int) -> Tensor:
    """x (N, D) -> (N, D * (2 * F + 1)): [x, sin(2^k pi x), cos(2^k pi x)] for k < F."""
    freqs = (2.0 ** torch.arange(num_frequencies, dtype=x.dtype, device=x.device)) * math.pi
    angles = x.unsqueeze(-1) * freqs  # (N, D, F)
    out = torch.cat([x.unsqueeze(-1), torch.sin(angles), torch.cos(angles)], dim=-1)
    return out.flatten(1)


class FourierEmbedding(nn.Module):
    """Fourier features of D-dim coordinates -> Linear -> (N, d_model)."""

    def __init__(self, dim: int, d_model: int, num_frequencies: int = 10):
        super().__init__()
        self.num_frequencies = num_frequencies
        self.proj = nn.Linear(dim * (2 * num_frequencies + 1), d_model)

    def forward(self, coords: Tensor) -> Tensor:
        return self.proj(fourier_features(coords, self.num_frequencies))


class AttentionLayer(nn.Module):
    """Multi-head attention + residual + LayerNorm, then FFN + residual + LayerNorm (post-norm)."""

    def __init__(self, d_model: int, num_heads: int):
        super().__init__()
        self.num_heads = num_heads
        self.q = nn.Linear(d_model, d_model)
        self.k = nn.Linear(d_model, d_model)
        self.v = nn.Linear(d_model, d_model)
        self.out = nn.Linear(d_model, d_model)
        self.norm1 = nn.LayerNorm(d_model)
        self.ffn = nn.Sequential(nn.Linear(d_model, 2 * d_model), nn.GELU(), nn.Linear(2 * d_model, d_model))
        self.norm2 = nn.LayerNorm(d_model)

    def forward(
        self, x: Tensor, memory: Tensor, x_pos: Tensor | None = None, m_pos: Tensor | None = None
    ) -> Tensor:
        """x (N, d) attends to memory (M, d); positional embeddings are added to queries / keys."""
        n, d = x.shape
        h = self.num_heads
        q_in = x if x_pos is None else x + x_pos
        k_in = memory if m_pos is None else memory + m_pos
        q = self.q(q_in).view(n, h, d // h).transpose(0, 1).unsqueeze(0)  # (1, h, N, d/h)
        k = self.k(k_in).view(-1, h, d // h).transpose(0, 1).unsqueeze(0)
        v = self.v(memory).view(-1, h, d // h).transpose(0, 1).unsqueeze(0)
        # explicit softmax attention: on CPU this is several times faster than SDPA's flash kernel at these
        # sizes (head dim 32-64, ~1-3k tokens), and it exports to plain MatMul / Softmax
        logits = torch.matmul(q, k.transpose(-1, -2)) * (1.0 / math.sqrt(d // h))
        att = torch.matmul(torch.softmax(logits, dim=-1), v).squeeze(0).transpose(0, 1).reshape(n, d)
        x = self.norm1(x + self.out(att))
        return self.norm2(x + self.ffn(x))


class CoarseTransformer(nn.Module):
    """forward(img (M, d), pcd (N, d), img_pos (M, d), pcd_pos (N, d)) -> (img (M, d), pcd (N, d)).
    Each block: self-attention in each modality, then cross-attention both ways (from the same inputs)."""

    def __init__(self, d_model: int, num_heads: int, num_blocks: int):
        super().__init__()
        self.self_img = nn.ModuleList(AttentionLayer(d_model, num_heads) for _ in range(num_blocks))
        self.self_pcd = nn.ModuleList(AttentionLayer(d_model, num_heads) for _ in range(num_blocks))
        self.cross_img = nn.ModuleList(AttentionLayer(d_model, num_heads) for _ in range(num_blocks))
        self.cross_pcd = nn.ModuleList(AttentionLayer(d_model, num_heads) for _ in range(num_blocks))

    def forward(
        self, img: Tensor, pcd: Tensor, img_pos: Tensor | None, pcd_pos: Tensor | None
    ) -> tuple[Tensor, Tensor]:
        """The positional encodings (or None: none) go to every layer's queries and keys."""
        for si, sp, ci, cp in zip(self.self_img, self.self_pcd, self.cross_img, self.cross_pcd):
            img = si(img, img, img_pos, img_pos)
            pcd = sp(pcd, pcd, pcd_pos, pcd_pos)
            img, pcd = ci(img, pcd, img_pos, pcd_pos), cp(pcd, img, pcd_pos, img_pos)
        return img, pcd


def grid_coordinates(height: int, width: int, device: torch.device | None = None) -> Tensor:
    """Normalised cell-centre coordinates of an (height, width) grid in [-1, 1], (H*W, 2) as (u, v)."""
    v = (torch.arange(height, dtype=torch.float32, device=device) + 0.5) / height * 2 - 1
    u = (torch.arange(width, dtype=torch.float32, device=device) + 0.5) / width * 2 - 1
    vv, uu = torch.meshgrid(v, u, indexing="ij")
    return torch.stack([uu.reshape(-1), vv.reshape(-1)], dim=1)
