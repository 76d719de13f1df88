"""Contrastive losses shared by the baselines.

``info_nce`` is the InfoNCE of van den Oord et al. (2018) over a (B, B) score matrix
whose diagonal holds the positives and whose rows hold the in-batch negatives (CURL,
CORAL). ``nt_xent`` is SimCLR's normalised-temperature cross entropy over the 2B samples
of a pair of views, the form GMC uses between each modality and the joint embedding.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F


def info_nce(logits: torch.Tensor) -> torch.Tensor:
    """Cross entropy of each row of (B, B) ``logits`` against its diagonal entry.

    The row max is subtracted first (CURL's logits trick); the loss is unchanged by it but
    the exponentials stay bounded at low temperatures."""
    logits = logits.float()
    logits = logits - logits.max(dim=1, keepdim=True).values.detach()
    labels = torch.arange(logits.shape[0], device=logits.device)
    return F.cross_entropy(logits, labels)


def bilinear_logits(q: torch.Tensor, k: torch.Tensor, w: torch.Tensor,
                    temperature: float) -> torch.Tensor:
    """CURL's similarity ``q W k^T / tau`` between queries (B, D) and keys (B, D)."""
    return q @ w @ k.t() / temperature


def dot_logits(a: torch.Tensor, b: torch.Tensor, temperature: float) -> torch.Tensor:
    """Plain dot-product scores ``a b^T / tau`` (CORAL's score)."""
    return a @ b.t() / temperature


def nt_xent(a: torch.Tensor, b: torch.Tensor, temperature: float) -> torch.Tensor:
    """NT-Xent between paired unit vectors a (B, D) and b (B, D).

    Each of the 2B samples has its partner as the positive and the other 2B - 2 samples
    of both views as negatives (its own similarity is masked out), as in GMC's loss."""
    n = a.shape[0]
    x = torch.cat([a, b]).float()
    sim = x @ x.t() / temperature
    sim = sim.masked_fill(torch.eye(2 * n, dtype=torch.bool, device=x.device), float("-inf"))
    partner = torch.cat([torch.arange(n, 2 * n), torch.arange(0, n)]).to(x.device)
    return F.cross_entropy(sim, partner)
