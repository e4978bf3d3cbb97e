"""Viewpoint robustness: augmented views and the InfoNCE loss L_vr (paper §3.2, Supp. B.3).

    ViewAugment   per-sample random resized crop -> perspective -> colour jitter -> blur
    info_nce      NT-Xent over 2K views: each view's positive is the other view of its frame,
                  the other 2(K-1) views of the batch are its negatives; no memory bank
    SlotProjection  slot-order-independent embedding of Z_t: mean over slots of a per-slot MLP,
                  then a SimCLR-style projection MLP with batch normalisation
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn


def blur_kernel(size: int) -> int:
    """Odd kernel side nearest to 10% of the image side (the paper's 23 at 224): 7 at 64x64."""
    k = max(3, round(0.1 * size))
    return k if k % 2 else k + 1


class ViewAugment(nn.Module):
    """(B, 3, H, W) float in [0, 1] -> same shape and range, parameters drawn per sample.

    In this order (docs/decisions.md): RandomResizedCrop (scale [0.8, 1], ratio [0.75, 1.33]);
    RandomPerspective (distortion 0.5, p 0.5); ColorJitter (brightness, contrast, saturation
    0.4, hue 0.1, p 0.8); GaussianBlur (sigma [0.1, 2], p 0.5, kernel `blur_kernel(H)`).
    kornia draws the random parameters of every sample separately, on the input's device.
    `generator`: a torch.Generator; when given, each call draws its seed from it, so a seeded
    generator reproduces the same sequence of augmentations (the global RNG is left untouched).
    """

    def __init__(self, size: int = 64, generator: torch.Generator | None = None):
        super().__init__()
        import kornia.augmentation as K  # lazy: +0.35 s at import, needed only with L_vr

        self.generator = generator
        self.pipeline = nn.Sequential(
            K.RandomResizedCrop((size, size), scale=(0.8, 1.0), ratio=(0.75, 1.33), p=1.0),
            K.RandomPerspective(distortion_scale=0.5, p=0.5),
            K.ColorJitter(0.4, 0.4, 0.4, 0.1, p=0.8),
            K.RandomGaussianBlur((blur_kernel(size),) * 2, (0.1, 2.0), p=0.5),
        )

    @torch.no_grad()
    def forward(self, images: torch.Tensor) -> torch.Tensor:
        if self.generator is None:
            out = self.pipeline(images)
        else:
            seed = int(torch.randint(0, 2**62, (), generator=self.generator))
            devices = [images.device] if images.device.type == "cuda" else []
            with torch.random.fork_rng(devices=devices):
                torch.manual_seed(seed)
                out = self.pipeline(images)
        return out.clamp(0.0, 1.0).to(images.dtype)


def info_nce(za: torch.Tensor, zb: torch.Tensor, temperature: float = 0.07) -> torch.Tensor:
    """NT-Xent (SimCLR) with cosine similarity. za, zb (K, D): row k of each is a view of frame k.

    For each of the 2K anchors: -log exp(s(i, pos)/tau) / sum_{j != i} exp(s(i, j)/tau), averaged.
    """
    K = za.shape[0]
    z = F.normalize(torch.cat([za, zb]).float(), dim=-1)              # (2K, D)
    sim = z @ z.T / temperature                                       # (2K, 2K)
    sim = sim.masked_fill(torch.eye(2 * K, dtype=torch.bool, device=z.device), float("-inf"))
    positive = torch.cat([torch.arange(K, 2 * K), torch.arange(K)]).to(z.device)
    return F.cross_entropy(sim, positive)


class SlotProjection(nn.Module):
    """(K, N, Z) slots -> (K, D): mean over slots of MLP(z^i) (so slot order cannot matter), then
    SimCLR's projection MLP, whose BatchNorm centres and scales the 2K embeddings over the batch.

    Without it the cosine is dominated by what all frames share: a freshly initialised encoder's
    slots differ between images by ~2% of their size, every pair of views scores cos ~ 0.9999,
    and L_vr sits at chance with no usable gradient (measured; docs/dreamsac.md). Batch
    statistics carry no information about which two views belong together.
    """

    def __init__(self, zdim: int, dim: int = 128):
        super().__init__()
        self.per_slot = nn.Sequential(nn.Linear(zdim, dim), nn.ELU(), nn.Linear(dim, dim))
        # batch statistics always (no running averages): the head only ever sees 2K-view batches,
        # and a frozen encoder (adaptation) then stays bit-identical
        self.head = nn.Sequential(nn.BatchNorm1d(dim, track_running_stats=False), nn.ELU(), nn.Linear(dim, dim),
                                  nn.BatchNorm1d(dim, track_running_stats=False), nn.ELU(), nn.Linear(dim, dim))

    def forward(self, slots: torch.Tensor) -> torch.Tensor:
        return self.head(self.per_slot(slots).mean(-2))
