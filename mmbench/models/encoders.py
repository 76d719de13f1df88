"""The per-modality encoders every model shares, at the paper's capacity.

Observations arrive frame-stacked with a leading stack axis: images (B, K, C, H, W) uint8,
vectors (B, K, D) float32, point clouds (B, K, N, 6) float (float16 from the replay).
Image and vector encoders fold the stack into channels / features; the point encoder
pools each frame's set on its own and concatenates the K pooled vectors.

``ENCODERS`` maps a modality kind to its encoder class; every model builds its encoders
through ``make_encoder``, so a kind registered here reaches all models unchanged.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn


def conv_out(size: int) -> int:
    for k, s in ((4, 2), (4, 2), (3, 1)):
        size = (size - k) // s + 1
    return size


#: the smallest image side the paper's CNN takes (its three convolutions leave >= 1 pixel)
MIN_IMAGE = next(s for s in range(1, 64) if conv_out(s) >= 1)


class CNNEncoder(nn.Module):
    """3 conv layers of 32 filters, kernel/stride (4,2), (4,2), (3,1), ReLU, then a linear."""

    def __init__(self, shape: tuple[int, ...], latent_dim: int = 64, scale: float = 255.0,
                 channels_last: bool = False):
        super().__init__()
        self.channels_last = channels_last
        k, c, h, w = shape
        if conv_out(min(h, w)) < 1:
            raise ValueError(f"image {h}x{w} too small for the paper's CNN (needs >= "
                             f"{MIN_IMAGE})")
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
        x = x.reshape(b, k * c, h, w)
        if self.channels_last:  # faster convolutions on CPU (measured by bench/update.py)
            # on the uint8 input, before the cast: a quarter of the bytes to move, the same
            # values (``bench/update.py --input-prep``: 1.1-1.5x the input step)
            x = x.contiguous(memory_format=torch.channels_last)
        return self.fc(self.convs(x.float().div_(self.scale)))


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


class MultiheadAttention(nn.Module):
    """Multi-head attention with a key mask (True = attend), on ``scaled_dot_product_attention``
    (a fused, memory-efficient kernel where the device has one)."""

    def __init__(self, width: int, heads: int):
        super().__init__()
        if width % heads:
            raise ValueError(f"width {width} is not divisible by {heads} heads")
        self.heads = heads
        self.q = nn.Linear(width, width)
        self.kv = nn.Linear(width, 2 * width)
        self.out = nn.Linear(width, width)

    def forward(self, x: torch.Tensor, y: torch.Tensor, key_mask: torch.Tensor) -> torch.Tensor:
        b, nq, w = x.shape
        nk = y.shape[1]
        h = self.heads
        q = self.q(x).view(b, nq, h, w // h).transpose(1, 2)
        k, v = self.kv(y).view(b, nk, 2, h, w // h).permute(2, 0, 3, 1, 4)
        o = F.scaled_dot_product_attention(q, k, v, attn_mask=key_mask[:, None, None, :])
        return self.out(o.transpose(1, 2).reshape(b, nq, w))


class MAB(nn.Module):
    """Set Transformer's multihead attention block: H = LN(X + MHA(X, Y)),
    out = LN(H + FF(H)), FF of width ``ff_mult`` x (LayerNorm and residuals)."""

    def __init__(self, width: int, heads: int, ff_mult: int = 2):
        super().__init__()
        self.att = MultiheadAttention(width, heads)
        self.ln1 = nn.LayerNorm(width)
        self.ff = nn.Sequential(nn.Linear(width, ff_mult * width), nn.ReLU(),
                                nn.Linear(ff_mult * width, width))
        self.ln2 = nn.LayerNorm(width)

    def forward(self, x: torch.Tensor, y: torch.Tensor, key_mask: torch.Tensor) -> torch.Tensor:
        h = self.ln1(x + self.att(x, y, key_mask))
        return self.ln2(h + self.ff(h))


class SetTransformerEncoder(nn.Module):
    """The paper's compact SetTransformer for point clouds (appendix, "Experimental Details").

    Each frame's 6-D points (xyz + rgb) are projected to ``width`` 64, go through two
    self-attention blocks (4 heads, LayerNorm + residuals, feed-forward 2x) and are pooled
    by multihead attention with one learned seed (PMA, k = 1). The K frames' pooled vectors
    are concatenated, mapped by a linear layer to the latent, then refined by a small MLP
    (latent -> 64 -> latent).

    Padding: all-zero points (``mmbench/tasks/pointcloud.py``) are masked out as keys of
    every attention, so they change nothing in the output; a frame with no real point at
    all (e.g. the ``failure`` corruption) pools to the zero vector. The output does not
    depend on the order of the points (self-attention is permutation equivariant, the
    pooling invariant).
    """

    def __init__(self, shape: tuple[int, ...], latent_dim: int = 64, width: int = 64,
                 heads: int = 4, blocks: int = 2, ff_mult: int = 2, hidden: int = 64):
        super().__init__()
        k, _, f = shape
        self.frames = k
        self.proj = nn.Linear(f, width)
        self.blocks = nn.ModuleList(MAB(width, heads, ff_mult) for _ in range(blocks))
        self.seed = nn.Parameter(torch.randn(1, 1, width) * width ** -0.5)
        self.pool = MAB(width, heads, ff_mult)
        self.fc = nn.Linear(k * width, latent_dim)
        self.head = nn.Sequential(nn.Linear(latent_dim, hidden), nn.ReLU(),
                                  nn.Linear(hidden, latent_dim))

    def pooled(self, x: torch.Tensor) -> torch.Tensor:
        """(S, N, F) sets -> (S, width) pooled summaries."""
        x = x.float()
        valid = (x != 0).any(-1)  # (S, N); all-zero rows are padding
        nonempty = valid.any(-1, keepdim=True)  # (S, 1)
        mask = valid | ~nonempty  # an empty set attends to its (zero) rows: no NaN
        h = self.proj(x)
        for block in self.blocks:
            h = block(h, h, mask)
        out = self.pool(self.seed.expand(h.shape[0], -1, -1), h, mask)[:, 0]
        return out * nonempty.to(out.dtype)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        b, k, n, f = x.shape
        z = self.pooled(x.reshape(b * k, n, f)).reshape(b, -1)
        return self.head(self.fc(z))


#: modality kind -> encoder class (constructor: ``(shape, latent_dim, **options)``)
ENCODERS: dict[str, type[nn.Module]] = {
    "rgb": CNNEncoder, "depth": CNNEncoder, "vector": MLPEncoder,
    "points": SetTransformerEncoder,
}


class Encoders(nn.ModuleDict):
    """One encoder per modality key, called on a dict of observations: every fusion model
    starts from this one call (latents keyed as the observation), so a reader of a model's
    ``step`` goes from the model's file straight into the encoders' and back."""

    def forward(self, obs: dict[str, torch.Tensor]) -> dict[str, torch.Tensor]:
        return {k: enc(obs[k]) for k, enc in self.items()}


def make_encoder(kind: str, shape: tuple[int, ...], latent_dim: int,
                 channels_last: bool = False) -> nn.Module:
    cls = ENCODERS.get(kind)
    if cls is None:
        raise ValueError(f"no encoder for modality kind '{kind}'; known kinds: "
                         f"{', '.join(ENCODERS)}")
    if cls is CNNEncoder:
        return CNNEncoder(shape, latent_dim, channels_last=channels_last)
    return cls(shape, latent_dim)


def mlp(inp: int, out: int, hidden: int = 256, layers: int = 3) -> nn.Sequential:
    """``layers`` hidden ReLU layers of width ``hidden`` (the SAC networks, heads)."""
    mods: list[nn.Module] = []
    d = inp
    for _ in range(layers):
        mods += [nn.Linear(d, hidden), nn.ReLU()]
        d = hidden
    mods.append(nn.Linear(d, out))
    return nn.Sequential(*mods)
