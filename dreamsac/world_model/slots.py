"""Object-centric posterior encoders: SAVi (backbone + slot attention corrector) and a flat CNN.

SAVi (Kipf et al. 2022) as the DreamSAC posterior q(Z_t | x_t, h_t) (paper Supp. C.2):
    tokens   = ResNet-18 (first two stages) feature map + sinusoidal position embedding
    slots_t  = SlotAttention(tokens_t, init = prior mean of Z_t predicted from Z_{t-1}, cond = h_t)
    q(z^i_t) = N(mean, std) from an MLP on each corrected slot
Slot i at t starts from the prediction of slot i at t-1, so slot identity is kept over time.
Shapes: tokens (B, L, D_enc) with L = 16x16 at 64x64; slots (B, N, D_slot); z (B, N, Z).
"""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F
import torch.utils.checkpoint
from torch import nn

from dreamsac.nets import ConvEncoder, mlp


class GroupNorm(nn.GroupNorm):
    """nn.GroupNorm computed in float32 and returned in the input's dtype. Under bfloat16
    autocast on CPU, PyTorch's bf16 group norm is the slowest kernel of the update (its
    forward and backward took 26% of a DreamSAC update at the `probe` preset, 4x their fp32
    time); the statistics are also more accurate in fp32. Same parameters and state dict."""

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        with torch.autocast(x.device.type, enabled=False):
            return F.group_norm(x.float(), self.num_groups, self.weight, self.bias, self.eps).to(x.dtype)


def _norm(channels: int) -> GroupNorm:
    return GroupNorm(min(32, channels // 4) or 1, channels)


class BasicBlock(nn.Module):
    """ResNet basic block; GroupNorm instead of BatchNorm (batch statistics would differ
    between B x T training batches and single-frame acting)."""

    def __init__(self, inp: int, out: int, stride: int = 1):
        super().__init__()
        self.conv1 = nn.Conv2d(inp, out, 3, stride, 1, bias=False)
        self.norm1 = _norm(out)
        self.conv2 = nn.Conv2d(out, out, 3, 1, 1, bias=False)
        self.norm2 = _norm(out)
        self.skip = (nn.Sequential(nn.Conv2d(inp, out, 1, stride, bias=False), _norm(out))
                     if stride != 1 or inp != out else nn.Identity())

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        y = F.relu(self.norm1(self.conv1(x)))
        return F.relu(self.norm2(self.conv2(y)) + self.skip(x))


class ResNetBackbone(nn.Module):
    """Truncated ResNet-18: 3x3 stem (stride 2), stage 1 (2 blocks, w), stage 2 (2 blocks, 2w, stride 2).

    (..., 64, 64, 3) uint8 -> (..., 16*16, 2w) tokens with a sinusoidal position embedding added.
    checkpoint=True recomputes each block in the backward pass instead of storing its
    activations (`dreamsac.checkpoint_backbone`): less memory for one more backbone forward.
    """

    def __init__(self, width: int = 64, size: int = 64, checkpoint: bool = False):
        super().__init__()
        self.checkpoint = checkpoint
        self.stem = nn.Sequential(nn.Conv2d(3, width, 3, 2, 1, bias=False),
                                  _norm(width), nn.ReLU())
        self.stages = nn.Sequential(BasicBlock(width, width), BasicBlock(width, width),
                                    BasicBlock(width, 2 * width, 2), BasicBlock(2 * width, 2 * width))
        self.out_dim, side = 2 * width, size // 4
        self.register_buffer("pos", sinusoidal_2d(side, side, self.out_dim), persistent=False)

    def forward(self, image: torch.Tensor) -> torch.Tensor:
        lead = image.shape[:-3]
        x = image.reshape(-1, *image.shape[-3:]).permute(0, 3, 1, 2).float() / 255.0 - 0.5
        if self.checkpoint and torch.is_grad_enabled():
            # activation checkpointing: keep only each block's input, recompute the block in
            # backward (the backbone's activations are most of DreamSAC's extra memory)
            for block in (self.stem, *self.stages):
                x = torch.utils.checkpoint.checkpoint(block, x, use_reentrant=False)
        else:
            x = self.stages(self.stem(x))                              # (M, 2w, 16, 16)
        tokens = x.flatten(2).transpose(1, 2) + self.pos.to(x.dtype)   # (M, L, 2w)
        return tokens.reshape(*lead, *tokens.shape[1:])


def sinusoidal_2d(height: int, width: int, dim: int) -> torch.Tensor:
    """(H*W, dim) fixed embedding: half the channels encode y, half x, at geometric frequencies."""
    quarter = dim // 4
    freq = torch.exp(-math.log(100.0) * torch.arange(quarter) / max(quarter, 1))  # (dim/4,)
    ys, xs = torch.meshgrid(torch.linspace(0, 1, height), torch.linspace(0, 1, width), indexing="ij")
    parts = []
    for coord in (ys, xs):
        angle = coord.reshape(-1, 1) * freq * math.pi * (height - 1)  # (L, dim/4), <= Nyquist
        parts += [angle.sin(), angle.cos()]
    emb = torch.cat(parts, -1)
    return F.pad(emb, (0, dim - emb.shape[-1]))


class SlotCorrector(nn.Module):
    """Slot Attention (Locatello et al. 2020) run from given initial slots, conditioned on h.

    Attention is a softmax over *slots* (slots compete for inputs), then a weighted mean over
    inputs; updates pass a GRU and a residual MLP. h_t enters the update as an extra input.
    """

    def __init__(self, inp: int, slot: int, deter: int, iters: int = 3, hidden: int | None = None):
        super().__init__()
        self.iters, self.scale = iters, slot ** -0.5
        self.norm_in, self.norm_slots, self.norm_mlp = nn.LayerNorm(inp), nn.LayerNorm(slot), nn.LayerNorm(slot)
        self.to_q = nn.Linear(slot, slot, bias=False)
        self.to_k = nn.Linear(inp, slot, bias=False)
        self.to_v = nn.Linear(inp, slot, bias=False)
        self.cond = nn.Linear(deter, slot)
        self.gru = nn.GRUCell(2 * slot, slot)
        hidden = hidden or 2 * slot
        self.mlp = nn.Sequential(nn.Linear(slot, hidden), nn.ReLU(), nn.Linear(hidden, slot))

    def forward(self, tokens: torch.Tensor, slots: torch.Tensor, deter: torch.Tensor) -> torch.Tensor:
        """tokens (B, L, inp), slots (B, N, slot), deter (B, D) -> corrected slots (B, N, slot)."""
        B, N, S = slots.shape
        x = self.norm_in(tokens)
        k, v = self.to_k(x), self.to_v(x)                               # (B, L, S)
        cond = self.cond(deter)[:, None].expand(B, N, S)                # (B, N, S)
        for _ in range(self.iters):
            q = self.to_q(self.norm_slots(slots)) * self.scale          # (B, N, S)
            attn = torch.softmax(torch.einsum("bns,bls->bnl", q, k), dim=1) + 1e-8
            attn = attn / attn.sum(-1, keepdim=True)                    # weighted mean over inputs
            updates = torch.einsum("bnl,bls->bns", attn, v)             # (B, N, S)
            inp = torch.cat([updates, cond], -1).reshape(B * N, 2 * S)
            slots = self.gru(inp.to(slots.dtype), slots.reshape(B * N, S)).reshape(B, N, S)
            slots = slots + self.mlp(self.norm_mlp(slots))
        return slots


class SAViEncoder(nn.Module):
    """Posterior q(Z_t | x_t, h_t): tokens from the backbone, slots from the prior mean."""

    def __init__(self, slots: int, zdim: int, slot_dim: int, deter: int, iters: int, width: int,
                 vector_dim: int = 0, min_std: float = 0.1, size: int = 64, checkpoint: bool = False):
        super().__init__()
        self.backbone = ResNetBackbone(width, size, checkpoint)
        d = self.backbone.out_dim
        self.vector = nn.Linear(vector_dim, d) if vector_dim else None  # goal vector as one token
        self.tokens = nn.Sequential(nn.LayerNorm(d), nn.Linear(d, d), nn.ReLU(), nn.Linear(d, d))
        self.from_z = nn.Linear(zdim, slot_dim)
        self.corrector = SlotCorrector(d, slot_dim, deter, iters)
        self.head = nn.Sequential(nn.LayerNorm(slot_dim), nn.Linear(slot_dim, slot_dim), nn.ELU(),
                                  nn.Linear(slot_dim, 2 * zdim))
        self.min_std = min_std

    def embed(self, image: torch.Tensor, vector: torch.Tensor | None = None) -> torch.Tensor:
        """(B, T, H, W, 3) [+ (B, T, n)] -> tokens (B, T, L, D)."""
        tokens = self.backbone(image)
        if self.vector is not None and vector is not None:
            tokens = torch.cat([tokens, self.vector(vector)[..., None, :].to(tokens.dtype)], -2)
        return self.tokens(tokens)

    def posterior(self, tokens: torch.Tensor, prior_mean: torch.Tensor, deter: torch.Tensor):
        """tokens (B, L, D), prior_mean (B, N, Z), deter (B, Dh) -> mean, std (B, N, Z)."""
        slots = self.corrector(tokens, self.from_z(prior_mean.to(tokens.dtype)), deter.to(tokens.dtype))
        mean, std = self.head(slots).float().chunk(2, -1)
        return mean, F.softplus(std) + self.min_std


class CNNSlotEncoder(nn.Module):
    """The "w/o SAVi" ablation: a flat CNN embedding and h_t -> the same (B, N, Z) slot tensor."""

    def __init__(self, slots: int, zdim: int, deter: int, depth: int, units: int,
                 vector_dim: int = 0, min_std: float = 0.1, size: int = 64):
        super().__init__()
        self.cnn = ConvEncoder(depth, size)
        self.vector = nn.Linear(vector_dim, units) if vector_dim else None
        inp = self.cnn.out_dim + (units if vector_dim else 0)
        self.head = mlp(inp + deter + slots * zdim, units, 2, 2 * slots * zdim)
        self.slots, self.zdim, self.min_std = slots, zdim, min_std

    def embed(self, image: torch.Tensor, vector: torch.Tensor | None = None) -> torch.Tensor:
        parts = [self.cnn(image)]
        if self.vector is not None and vector is not None:
            parts.append(self.vector(vector).to(parts[0].dtype))
        return torch.cat(parts, -1)                                     # (B, T, E)

    def posterior(self, embed: torch.Tensor, prior_mean: torch.Tensor, deter: torch.Tensor):
        x = torch.cat([embed, deter.to(embed.dtype), prior_mean.flatten(1).to(embed.dtype)], -1)
        mean, std = self.head(x).float().reshape(-1, self.slots, 2 * self.zdim).chunk(2, -1)
        return mean, F.softplus(std) + self.min_std
