"""The per-modality encoders every model shares, at the paper's capacity.

Observations arrive frame-stacked with a leading stack axis: images (B, K, C, H, W) uint8,
vectors (B, K, D) float32. Encoders fold the stack into channels / features.
"""

from __future__ import annotations

import torch
from torch import nn


def conv_out(size: int) -> int:
    for k, s in ((4, 2), (4, 2), (3, 1)):
        size = (size - k) // s + 1
    return size


class CNNEncoder(nn.Module):
    """3 conv layers of 32 filters, kernel/stride (4,2), (4,2), (3,1), ReLU, then a linear."""

    def __init__(self, shape: tuple[int, ...], latent_dim: int = 64, scale: float = 255.0,
                 channels_last: bool = False):
        super().__init__()
        self.channels_last = channels_last
        k, c, h, w = shape
        if conv_out(min(h, w)) < 1:
            raise ValueError(f"image {h}x{w} too small for the paper's CNN (needs >= 17)")
        self.scale = scale
        self.convs = nn.Sequential(
            nn.Conv2d(k * c, 32, 4, 2), nn.ReLU(),
            nn.Conv2d(32, 32, 4, 2), nn.ReLU(),
            nn.Conv2d(32, 32, 3, 1), nn.ReLU(),
            nn.Flatten(),
        )
        self.fc = nn.Linear(32 * conv_out(h) * conv_out(w), latent_dim)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        b, k, c, h, w = x.shape
        x = x.reshape(b, k * c, h, w).float().div_(self.scale)
        if self.channels_last:  # 1.5-2x faster convolutions on CPU (MEASURED.md)
            x = x.contiguous(memory_format=torch.channels_last)
        return self.fc(self.convs(x))


class MLPEncoder(nn.Module):
    """3 x 256 ReLU MLP over the flattened stack, then a linear to the latent."""

    def __init__(self, shape: tuple[int, ...], latent_dim: int = 64, hidden: int = 256):
        super().__init__()
        n = 1
        for d in shape:
            n *= d
        self.net = nn.Sequential(
            nn.Flatten(),
            nn.Linear(n, hidden), nn.ReLU(),
            nn.Linear(hidden, hidden), nn.ReLU(),
            nn.Linear(hidden, hidden), nn.ReLU(),
            nn.Linear(hidden, latent_dim),
        )

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.net(x.float())


def make_encoder(kind: str, shape: tuple[int, ...], latent_dim: int,
                 channels_last: bool = False) -> nn.Module:
    if kind in ("rgb", "depth"):
        return CNNEncoder(shape, latent_dim, channels_last=channels_last)
    if kind == "vector":
        return MLPEncoder(shape, latent_dim)
    raise ValueError(f"no encoder for modality kind '{kind}'; known kinds: rgb, depth, vector")


def mlp(inp: int, out: int, hidden: int = 256, layers: int = 3) -> nn.Sequential:
    """``layers`` hidden ReLU layers of width ``hidden`` (the SAC networks, heads)."""
    mods: list[nn.Module] = []
    d = inp
    for _ in range(layers):
        mods += [nn.Linear(d, hidden), nn.ReLU()]
        d = hidden
    mods.append(nn.Linear(d, out))
    return nn.Sequential(*mods)
