"""ResNet-FPN image backbone (GroupNorm, LeakyReLU 0.2), 2D3D-MATR style.

One ResNet level per entry of ``strides`` (each twice the previous); the last level is the coarse
grid. The FPN top-down path goes back to ``fine_stride`` (upsample x2, 1x1 conv to the level's width,
add the lateral map, 3x3 conv + GroupNorm + LeakyReLU), then a 1x1 head to ``fine_dim``.
forward(image (1, C_in, H, W)) -> (coarse (1, widths[-1], H/s_c, W/s_c), fine (1, fine_dim, H/s_f, W/s_f)).
H and W must be multiples of the coarse stride.
"""

from __future__ import annotations

import math

from torch import Tensor, nn
from torch.nn import functional as F


def _gn(channels: int, groups: int = 32) -> nn.GroupNorm:
    return nn.GroupNorm(math.gcd(groups, channels), channels)


class BasicBlock(nn.Module):
    def __init__(self, in_dim: int, out_dim: int, stride: int = 1):
        super().__init__()
        self.conv1 = nn.Conv2d(in_dim, out_dim, 3, stride, 1, bias=False)
        self.norm1 = _gn(out_dim)
        self.conv2 = nn.Conv2d(out_dim, out_dim, 3, 1, 1, bias=False)
        self.norm2 = _gn(out_dim)
        self.shortcut: nn.Module = nn.Identity()
        if stride != 1 or in_dim != out_dim:
            self.shortcut = nn.Sequential(nn.Conv2d(in_dim, out_dim, 1, stride, bias=False), _gn(out_dim))

    def forward(self, x: Tensor) -> Tensor:
        y = F.leaky_relu(self.norm1(self.conv1(x)), 0.2)
        y = self.norm2(self.conv2(y))
        return F.leaky_relu(y + self.shortcut(x), 0.2)


class FPNTopDown(nn.Module):
    """The FPN top-down path shared by the image backbones: from the coarse map (widths[-1]) back to
    ``fine_stride`` (upsample x2, 1x1 to the level width, add the lateral map, 3x3 conv + GN + LeakyReLU),
    then a 1x1 head to ``fine_dim``. Subclasses build their encoder, then call :meth:`build_top_down`, and
    define ``encode(image) -> [(1, widths[l], H/s_l, W/s_l)]``."""

    def __init__(self, strides: tuple[int, ...], widths: tuple[int, ...], fine_stride: int, fine_dim: int):
        super().__init__()
        if len(strides) != len(widths):
            raise ValueError("image strides and widths must have the same length")
        for a, b in zip(strides[:-1], strides[1:]):
            if b != 2 * a:
                raise ValueError(f"image strides must double per level, got {strides}")
        if fine_stride not in strides:
            raise ValueError(f"fine_stride {fine_stride} is not one of the strides {strides}")
        self.strides = tuple(strides)
        self.fine_level = self.strides.index(fine_stride)

    def build_top_down(self, widths: tuple[int, ...], fine_dim: int) -> None:
        """Create the top-down layers (called last by subclasses, so the encoder's parameters come first)."""
        self.reduces = nn.ModuleList()
        self.smooths = nn.ModuleList()
        for i in range(len(widths) - 2, self.fine_level - 1, -1):
            self.reduces.append(nn.Conv2d(widths[i + 1], widths[i], 1, bias=False))
            self.smooths.append(
                nn.Sequential(
                    nn.Conv2d(widths[i], widths[i], 3, 1, 1, bias=False), _gn(widths[i]), nn.LeakyReLU(0.2)
                )
            )
        self.fine_head = nn.Conv2d(widths[self.fine_level], fine_dim, 1)

    def encode(self, image: Tensor) -> list[Tensor]:
        raise NotImplementedError

    def decode(self, feats: list[Tensor]) -> Tensor:
        """FPN top-down path from the coarse map to the fine stride -> (1, fine_dim, H/s_f, W/s_f)."""
        y = feats[-1]
        for k, i in enumerate(range(len(feats) - 2, self.fine_level - 1, -1)):
            y = F.interpolate(y, scale_factor=2.0, mode="bilinear", align_corners=False)
            y = self.smooths[k](self.reduces[k](y) + feats[i])
        return self.fine_head(y)

    def forward(self, image: Tensor) -> tuple[Tensor, Tensor]:
        feats = self.encode(image)
        return feats[-1], self.decode(feats)


class ResNetFPN(FPNTopDown):
    def __init__(
        self,
        in_channels: int,
        strides: tuple[int, ...],
        widths: tuple[int, ...],
        blocks: tuple[int, ...],
        fine_stride: int,
        fine_dim: int,
    ):
        if len(blocks) != len(widths):
            raise ValueError("image strides, widths and blocks must have the same length")
        super().__init__(strides, widths, fine_stride, fine_dim)
        self.stem = nn.Sequential(
            nn.Conv2d(in_channels, widths[0], 7, strides[0], 3, bias=False), _gn(widths[0]), nn.LeakyReLU(0.2)
        )
        self.levels = nn.ModuleList()
        prev = widths[0]
        for i, (width, count) in enumerate(zip(widths, blocks)):
            if count < 1:
                raise ValueError("every image level needs at least one block")
            layers = []
            for j in range(count):
                layers.append(BasicBlock(prev, width, 2 if (i > 0 and j == 0) else 1))
                prev = width
            self.levels.append(nn.Sequential(*layers))
        self.build_top_down(widths, fine_dim)

    def encode(self, image: Tensor) -> list[Tensor]:
        """ResNet maps of every level: [(1, widths[l], H/strides[l], W/strides[l])]."""
        x = self.stem(image)
        feats = []
        for level in self.levels:
            x = level(x)
            feats.append(x)
        return feats
