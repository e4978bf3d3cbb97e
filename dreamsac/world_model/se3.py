"""SE(3) geometry of the slot latents: layout, group action, canonical frames, relative poses.

Layout (docs/hamiltonian.md, docs/decisions.md). Each slot i carries q^i, p^i in R^D, D = 64, read as

    q^i = [ x^i (3) | k vectors (k x 3) | scalars (D - 3 - 3k) ]
    p^i = [ pi^i (3) | k vectors (k x 3) | scalars (D - 3 - 3k) ]

with k = 4 by default: 3 + 12 = 15 geometric numbers and 49 scalars per 64. A group element
g = (R, t) in SE(3) acts as x -> R x + t on the position x^i, v -> R v on every other vector
(the momentum pi^i included) and leaves scalars unchanged.

Shapes: B batch, N slots, D slot size (64), k vectors per slot.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
import torch.nn.functional as F

SLOT_DIM = 64
NUM_VECTORS = 4
POINT = slice(0, 3)
VECTORS = slice(3, 3 + 3 * NUM_VECTORS)
SCALARS = slice(3 + 3 * NUM_VECTORS, SLOT_DIM)

FRAME_EPS = 1e-2  # epsilon of the smooth Gram-Schmidt normalisation (canonical_frame)


# ----------------------------------------------------------------------------- layout
@dataclass(frozen=True)
class SlotLayout:
    """Split a slot vector (..., D) into (point (..., 3), vectors (..., k, 3), scalars (..., S)).

    For q the point is the position x^i, for p it is the momentum pi^i. S = D - 3 - 3k.
    """

    dim: int = SLOT_DIM
    num_vectors: int = NUM_VECTORS

    def __post_init__(self):
        if self.num_vectors < 2:
            raise ValueError("the canonical frame needs at least 2 vector channels")
        if self.num_scalars < 0:
            raise ValueError(f"dim={self.dim} cannot hold 3 + 3 * {self.num_vectors} geometric numbers")

    @property
    def geometric(self) -> int:
        return 3 + 3 * self.num_vectors

    @property
    def num_scalars(self) -> int:
        return self.dim - self.geometric

    def split(self, z: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """(..., D) -> (..., 3), (..., k, 3), (..., S)."""
        point = z[..., :3]
        vectors = z[..., 3 : self.geometric].unflatten(-1, (self.num_vectors, 3))
        scalars = z[..., self.geometric :]
        return point, vectors, scalars

    def join(self, point: torch.Tensor, vectors: torch.Tensor, scalars: torch.Tensor) -> torch.Tensor:
        """Inverse of split: (..., 3), (..., k, 3), (..., S) -> (..., D)."""
        return torch.cat((point, vectors.flatten(-2), scalars), dim=-1)


DEFAULT_LAYOUT = SlotLayout()


# ----------------------------------------------------------------------------- group action
def apply_se3(
    q: torch.Tensor,
    p: torch.Tensor,
    rotation: torch.Tensor,
    translation: torch.Tensor,
    *,
    layout: SlotLayout | None = None,
) -> tuple[torch.Tensor, torch.Tensor]:
    """The action g . Z of g = (R, t) on slot latents (the g of paper Eq. 2).

    q, p: (B, N, D); rotation (B, 3, 3) or (3, 3); translation (B, 3) or (3,).
    x^i -> R x^i + t; every other vector of q^i and p^i (pi^i included) -> R v; scalars fixed.
    """
    layout = layout or SlotLayout(q.shape[-1])
    rot = rotation[..., None, :, :]  # (B, 1, 3, 3): broadcast over slots
    trans = translation[..., None, :]  # (B, 1, 3)

    def rotate(v: torch.Tensor, r: torch.Tensor) -> torch.Tensor:
        return (r @ v.unsqueeze(-1)).squeeze(-1)

    x, qv, qs = layout.split(q)  # (B, N, 3), (B, N, k, 3), (B, N, S)
    pi, pv, ps = layout.split(p)
    vec_rot = rot[..., None, :, :]  # (B, 1, 1, 3, 3): broadcast over slots and vectors
    q_out = layout.join(rotate(x, rot) + trans, rotate(qv, vec_rot), qs)
    p_out = layout.join(rotate(pi, rot), rotate(pv, vec_rot), ps)
    return q_out, p_out


def random_se3(
    batch: int,
    generator: torch.Generator | None = None,
    dtype: torch.dtype = torch.float64,
    device: torch.device | str | None = None,
    translation_scale: float = 1.0,
) -> tuple[torch.Tensor, torch.Tensor]:
    """Haar-uniform rotations (B, 3, 3), det = +1, and Gaussian translations (B, 3).

    A unit quaternion drawn uniformly on S^3 (normalised 4D Gaussian) maps to a uniform rotation.
    """
    quat = torch.randn(batch, 4, generator=generator, dtype=dtype, device=device)
    w, x, y, z = F.normalize(quat, dim=-1).unbind(-1)
    rotation = torch.stack(
        (
            1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w),
            2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w),
            2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y),
        ),
        dim=-1,
    ).unflatten(-1, (3, 3))  # (B, 3, 3)
    translation = translation_scale * torch.randn(batch, 3, generator=generator, dtype=dtype, device=device)
    return rotation, translation


# ----------------------------------------------------------------------------- lift
def _safe_unit(v: torch.Tensor, eps: float) -> torch.Tensor:
    """v / sqrt(|v|^2 + eps^2): smooth everywhere, equivariant, ~unit for |v| >> eps."""
    return v * torch.rsqrt((v * v).sum(-1, keepdim=True) + eps**2)


def canonical_frame(v1: torch.Tensor, v2: torch.Tensor, eps: float = FRAME_EPS) -> torch.Tensor:
    """Right-handed frame R = [e1 e2 e3] (columns) by smooth Gram-Schmidt on (v1, v2).

    (..., 3), (..., 3) -> (..., 3, 3). Equivariant: R(Q v1, Q v2) = Q R(v1, v2) for Q in SO(3),
    exactly up to rounding (norms are rotation invariant, e3 = e1 x e2 commutes with det-1 Q).
    Degenerate inputs (v1 ~ 0, v2 parallel to v1) give a shrunken, non-orthogonal but finite
    and smooth frame instead of a division by zero.
    """
    e1 = _safe_unit(v1, eps)
    u2 = v2 - (v1 * v2).sum(-1, keepdim=True) / ((v1 * v1).sum(-1, keepdim=True) + eps**2) * v1
    e2 = _safe_unit(u2, eps)
    e3 = torch.linalg.cross(e1, e2, dim=-1)
    return torch.stack((e1, e2, e3), dim=-1)  # (..., 3, 3)


def lift(q: torch.Tensor, layout: SlotLayout = DEFAULT_LAYOUT, eps: float = FRAME_EPS):
    """Slot coordinates -> group elements u_i = (R_i, x^i): frames (B, N, 3, 3), points (B, N, 3).

    R_i is the canonical frame of q^i's first two vector channels (docs/decisions.md): deterministic, so
    H is one function of (q, p), unlike LieConv's sampled lift.
    """
    x, vectors, _ = layout.split(q)
    return canonical_frame(vectors[..., 0, :], vectors[..., 1, :], eps), x


def relative(frames: torch.Tensor, points: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """u_i^{-1} u_j = (R_i^T R_j, R_i^T (x^j - x^i)) for every pair: (B, N, N, 3, 3), (B, N, N, 3)."""
    rot = torch.einsum("...ika,...jkb->...ijab", frames, frames)  # (B, N, N, 3, 3)
    diff = points.unsqueeze(-3) - points.unsqueeze(-2)  # (B, N, N, 3): [i, j] = x^j - x^i
    trans = torch.einsum("...ika,...ijk->...ija", frames, diff)  # (B, N, N, 3)
    return rot, trans
