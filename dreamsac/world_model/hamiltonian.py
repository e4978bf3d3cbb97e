"""Hamiltonian H_phi(Z) and input matrix g_phi(q) of the Hamiltonian world model (§3.2, Supp. C.2).

InvariantHamiltonian: an SE(3)- and permutation-invariant Lie Transformer (paper Eq. 2),
    H(g . Z) = H(Z) for every g in SE(3) exactly up to rounding, by a deterministic lift
    u_i = (R_i, x^i) (se3.lift), pair features u_i^{-1} u_j (its 12 matrix entries) and
    frame-relative content.
MLPHamiltonian: the unconstrained H of the "w/o H_phi" ablation.
InputMatrix: g_phi(q^i) in R^{D x A}, shared across slots (Supp. C.2).

Shapes: B batch, N slots, D slot size (64), A action size, W width (128), h heads, d = W / h.
Every activation inside H is smooth (SiLU): the dynamics need dH/dq, dH/dp and training
differentiates through them again (create_graph=True), so H must be twice differentiable.
It is nets.SecondOrderSiLU, whose derivative is one autograd node, not six.
"""

from __future__ import annotations

import torch
from torch import nn

from dreamsac.nets import SecondOrderSiLU, mlp
from dreamsac.world_model.se3 import FRAME_EPS, SlotLayout, lift, relative

PAIR_DIM = 12  # u_i^{-1} u_j = (R_i^T R_j, R_i^T (x^j - x^i)): 9 rotation entries + 3 translation


def exists(x) -> bool:
    return x is not None


# ----------------------------------------------------------------------------- features
def pair_features(frames: torch.Tensor, points: torch.Tensor) -> torch.Tensor:
    """The relative pose u_i^{-1} u_j of every pair as its entries (LieTransformer's location
    input): [vec(R_i^T R_j) (9), R_i^T (x^j - x^i) (3)] -> (B, N, N, 12).

    Exactly invariant under g in SE(3): u_i -> g u_i gives (g u_i)^{-1} g u_j = u_i^{-1} u_j.
    Injective and polynomial (so smooth) in the frames and points: unlike a log map, it does
    not fold rotations near 180 deg onto smaller ones, nor pi onto the identity
    (docs/hamiltonian.md). Diagonal pairs get the identity's constant entries (I, 0) rather
    than the computed ones (the identity only up to the Gram-Schmidt epsilon).
    """
    rot, trans = relative(frames, points)  # (B, N, N, 3, 3), (B, N, N, 3)
    feats = torch.cat((rot.flatten(-2), trans), dim=-1)  # (B, N, N, 12)
    n = frames.shape[-3]
    eye = torch.eye(n, dtype=feats.dtype, device=feats.device)[..., None]  # (N, N, 1)
    identity = torch.cat((torch.eye(3, dtype=feats.dtype, device=feats.device).flatten(),
                          feats.new_zeros(3)))  # (12,)
    return feats * (1.0 - eye) + identity * eye


def in_frame(frames: torch.Tensor, vectors: torch.Tensor) -> torch.Tensor:
    """R_i^T v for each of slot i's vectors: (B, N, 3, 3), (B, N, m, 3) -> (B, N, m * 3)."""
    return torch.einsum("bnka,bnmk->bnma", frames, vectors).flatten(-2)


def content_features(
    q: torch.Tensor, p: torch.Tensor | None, frames: torch.Tensor, layout: SlotLayout
) -> torch.Tensor:
    """Invariant per-slot content: all vector channels in the slot's own frame, plus scalars.

    q vectors (k) and, with p, the momentum pi^i and p's k vectors, each as R_i^T v; then q's and
    p's scalars. Positions are left out: they enter through the pair features only.
    (B, N, D) x2 -> (B, N, 3k + S) without p, (B, N, 6k + 3 + 2S) with p (125 at D=64, k=4).
    """
    _, qv, qs = layout.split(q)
    if not exists(p):
        return torch.cat((in_frame(frames, qv), qs), dim=-1)
    _, _, ps = layout.split(p)
    return torch.cat((in_frame(frames, qv), momentum_in_frame(p, frames, layout), qs, ps), dim=-1)


def momentum_in_frame(p: torch.Tensor, frames: torch.Tensor, layout: SlotLayout) -> torch.Tensor:
    """R_i^T on the momentum pi^i and p's k vectors: (B, N, D), (B, N, 3, 3) -> (B, N, 3 (k + 1))."""
    pi, pv, _ = layout.split(p)
    return in_frame(frames, torch.cat((pi.unsqueeze(-2), pv), dim=-2))  # of (B, N, k + 1, 3)


def content_dim(layout: SlotLayout, with_p: bool) -> int:
    k, s = layout.num_vectors, layout.num_scalars
    return 3 * k + s + (3 * (k + 1) + s if with_p else 0)


# ----------------------------------------------------------------------------- layers
class LieSelfAttention(nn.Module):
    """Lie self-attention (Hutchinson et al. 2021): logits = content dot product + MLP(location).

    logit_ij^h = <W_q f_i, W_k f_j>_h / sqrt(d) + MLP(u_i^{-1} u_j)_h, softmax over j,
    output sum_j alpha_ij^h W_v f_j, heads merged by W_o. Invariant features in, invariant out.
    """

    def __init__(self, width: int, heads: int, pair_hidden: int = 64):
        super().__init__()
        assert width % heads == 0, "width must be divisible by heads"
        self.heads = heads
        self.scale = (width // heads) ** -0.5
        self.to_qkv = nn.Linear(width, 3 * width, bias=False)
        self.to_out = nn.Linear(width, width)
        self.pair_bias = mlp(PAIR_DIM, pair_hidden, 1, heads, norm=False, act=SecondOrderSiLU)

    def forward(self, x: torch.Tensor, pair: torch.Tensor) -> torch.Tensor:
        """(B, N, W), (B, N, N, 12) -> (B, N, W)."""
        q, k, v = self.to_qkv(x).unflatten(-1, (3, self.heads, -1)).unbind(-3)  # (B, N, h, d) each
        logits = torch.einsum("bihd,bjhd->bhij", q, k) * self.scale  # (B, h, N, N)
        logits = logits + self.pair_bias(pair).permute(0, 3, 1, 2)  # (B, h, N, N)
        attn = logits.softmax(dim=-1)
        out = torch.einsum("bhij,bjhd->bihd", attn, v).flatten(-2)  # (B, N, W)
        return self.to_out(out)


class FeedForward(nn.Module):
    def __init__(self, width: int, mult: int = 4):
        super().__init__()
        self.net = nn.Sequential(nn.Linear(width, width * mult), SecondOrderSiLU(), nn.Linear(width * mult, width))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.net(x)


class LieTransformer(nn.Module):
    """Invariant set function: embed content, `layers` pre-norm blocks, mean-pool, MLP -> scalar.

    Block: x = x + Attn(LN(x), pair); x = x + FF(LN(x)). Mean over slots is permutation
    invariant, and every input is SE(3) invariant, so the output is too. (B, N, C) -> (B,).
    """

    def __init__(self, in_dim: int, width: int = 128, layers: int = 4, heads: int = 4):
        super().__init__()
        self.embed = nn.Linear(in_dim, width)
        self.blocks = nn.ModuleList(
            nn.ModuleList(
                (nn.LayerNorm(width), LieSelfAttention(width, heads), nn.LayerNorm(width), FeedForward(width))
            )
            for _ in range(layers)
        )
        self.norm = nn.LayerNorm(width)
        self.head = mlp(width, width, 1, 1, norm=False, act=SecondOrderSiLU)

    def forward(self, content: torch.Tensor, pair: torch.Tensor) -> torch.Tensor:
        return self.readout(self.encode(content, pair))

    def encode(self, content: torch.Tensor, pair: torch.Tensor) -> torch.Tensor:
        """The blocks' per-slot output, normalised: invariant, permutation equivariant. -> (B, N, W)."""
        x = self.embed(content)  # (B, N, W)
        for norm_attn, attn, norm_ff, ff in self.blocks:
            x = x + attn(norm_attn(x), pair)
            x = x + ff(norm_ff(x))
        return self.norm(x)

    def readout(self, x: torch.Tensor) -> torch.Tensor:
        """Mean over slots, then the head: (B, N, W) -> (B,)."""
        return self.head(x.mean(dim=-2)).squeeze(-1)


class MomentumEnergy(nn.Module):
    """Invariant kinetic term K(p) = sum_i MLP(Gram(pi^i, p vectors^i), scalars^i) (separable H).

    The Gram matrix of slot i's k + 1 momentum vectors is rotation invariant and p carries no
    translation, so K is SE(3) invariant; the sum over slots makes it permutation invariant.
    (B, N, D) -> (B,).
    """

    def __init__(self, layout: SlotLayout, width: int = 128):
        super().__init__()
        self.layout = layout
        m = layout.num_vectors + 1
        self.register_buffer("triu", torch.triu_indices(m, m), persistent=False)
        self.net = mlp(self.triu.shape[1] + layout.num_scalars, width, 2, 1, norm=False, act=SecondOrderSiLU)

    def forward(self, p: torch.Tensor) -> torch.Tensor:
        pi, pv, ps = self.layout.split(p)
        vectors = torch.cat((pi.unsqueeze(-2), pv), dim=-2)  # (B, N, k + 1, 3)
        gram = vectors @ vectors.transpose(-1, -2)  # (B, N, k + 1, k + 1)
        gram = gram[..., self.triu[0], self.triu[1]]  # (B, N, (k + 1)(k + 2) / 2)
        return self.net(torch.cat((gram, ps), dim=-1)).squeeze(-1).sum(-1)  # (B,)


# ----------------------------------------------------------------------------- Hamiltonians
class InvariantHamiltonian(nn.Module):
    """H_phi(q, p): SE(3)- and permutation-invariant Lie Transformer (paper Eq. 2, Supp. C.2).

    Defaults are the paper's: 4 Lie self-attention layers, 4 heads, width 128, N = 6 slots of
    D = 64, k = 4 vector channels per q^i and p^i (se3.SlotLayout).
    separable=False: H(q, p) = LieTransformer(content(q, p), pair(q))           (paper)
    separable=True:  H(q, p) = K(p) + V(q), K = MomentumEnergy, V = LieTransformer(content(q), pair(q)),
                     for which the leapfrog step is symplectic (docs/decisions.md).
    (B, N, D), (B, N, D) -> (B,). num_slots is not a constraint: any N works.

    Other forms of H (a unit-mass kinetic energy, a metric) subclass it in dreamsac/research/:
    `potential_reads_p` and `make_kinetic` say what the Lie Transformer reads and what K(p) is.
    """

    def __init__(
        self,
        num_slots: int = 6,
        dim: int = 64,
        layers: int = 4,
        heads: int = 4,
        width: int = 128,
        separable: bool = False,
        *,
        num_vectors: int = 4,
        frame_eps: float = FRAME_EPS,
    ):
        super().__init__()
        self.num_slots = num_slots
        self.layout = SlotLayout(dim, num_vectors)
        self.separable, self.width = separable, width
        self.frame_eps = frame_eps
        self.potential = LieTransformer(content_dim(self.layout, self.potential_reads_p()), width, layers, heads)
        self.kinetic = self.make_kinetic(width)

    def potential_reads_p(self) -> bool:
        """Whether the Lie Transformer's content features include p (a non-separable H)."""
        return not self.separable

    def make_kinetic(self, width: int) -> nn.Module | None:
        """K(p) of a separable H: the invariant MomentumEnergy; None for a non-separable one."""
        return MomentumEnergy(self.layout, width) if self.separable else None

    def forward(self, q: torch.Tensor, p: torch.Tensor) -> torch.Tensor:
        if self.separable:
            return self.kinetic_energy(p) + self.potential_energy(q)  # (B,)
        frames, points = lift(q, self.layout, self.frame_eps)  # (B, N, 3, 3), (B, N, 3)
        pair = pair_features(frames, points)  # (B, N, N, 12)
        return self.potential(content_features(q, p, frames, self.layout), pair)  # (B,)

    def potential_energy(self, q: torch.Tensor) -> torch.Tensor:
        """V(q) of a separable H: the Lie Transformer on q alone. (B, N, D) -> (B,)."""
        if not self.separable:
            raise RuntimeError("potential_energy is defined only for separable=True")
        frames, points = lift(q, self.layout, self.frame_eps)
        return self.potential(content_features(q, None, frames, self.layout), pair_features(frames, points))

    def kinetic_energy(self, p: torch.Tensor) -> torch.Tensor:
        """K(p) of a separable H. (B, N, D) -> (B,)."""
        if not self.separable:
            raise RuntimeError("kinetic_energy is defined only for separable=True")
        return self.kinetic(p)


class MLPHamiltonian(nn.Module):
    """Unconstrained H(q, p) = MLP(flatten(q, p)) for the "w/o H_phi" ablation (not invariant).

    `layers` hidden layers of `width` units with SiLU. (B, N, D), (B, N, D) -> (B,).
    `inputs`: how many of (q, p) the MLP reads, 2 here; a subclass whose MLP is V(q) alone sets 1.
    """

    inputs = 2

    def __init__(self, num_slots: int = 6, dim: int = 64, width: int = 512, layers: int = 3):
        super().__init__()
        self.separable = False
        self.net = mlp(self.inputs * num_slots * dim, width, layers, 1, norm=False, act=SecondOrderSiLU)

    def forward(self, q: torch.Tensor, p: torch.Tensor) -> torch.Tensor:
        z = torch.cat((q, p), dim=-1).flatten(-2)  # (B, N * 2D)
        return self.net(z).squeeze(-1)  # (B,)


class InputMatrix(nn.Module):
    """g_phi(q^i) in R^{D x A}: 3-layer MLP, 128 hidden, ELU, shared across slots (Supp. C.2).

    The last layer's weight and bias are drawn from U(-init_scale, init_scale), init_scale = 1e-3,
    so the initial dynamics are nearly autonomous. (B, N, D) -> (B, N, D, A); contracted with the
    action (B, A) over A it gives the generalised force on p (integrators.control_force).
    """

    def __init__(
        self, dim: int = 64, action_dim: int | None = None, hidden: int = 128, init_scale: float = 1e-3
    ):
        super().__init__()
        if not exists(action_dim):
            raise TypeError("InputMatrix needs action_dim")
        self.dim, self.action_dim = dim, action_dim
        self.net = mlp(dim, hidden, 2, dim * action_dim, norm=False, act=nn.ELU)
        nn.init.uniform_(self.net[-1].weight, -init_scale, init_scale)
        nn.init.uniform_(self.net[-1].bias, -init_scale, init_scale)

    def forward(self, q: torch.Tensor) -> torch.Tensor:
        return self.net(q).unflatten(-1, (self.dim, self.action_dim))  # (B, N, D, A)
