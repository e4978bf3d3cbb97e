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

from dreamsac.errors import ConfigError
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


def quadratic_kinetic(p: torch.Tensor) -> torch.Tensor:
    """K(p) = 1/2 |p|^2 summed over slots (unit mass; `dreamsac.kinetic: quadratic`): (B, N, D) -> (B,).

    Then dq/dt = dH/dp = p, so the momentum *is* the velocity of the coordinates, from the
    first update on. SE(3) invariant (a sum of squared norms of p's vectors and scalars; p
    carries no translation) and permutation invariant. A unit mass loses nothing: the encoder
    sets the scale of p, and V(q) is learned."""
    return 0.5 * p.pow(2).sum((-2, -1))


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


def metric_kinetic(p: torch.Tensor, frames: torch.Tensor, factor: torch.Tensor, layout: SlotLayout) -> torch.Tensor:
    """K(q, p) = 1/2 |p|^2 + 1/2 sum_i (|L_i(q) p~_i|^2 - |p~_i|^2) (`dreamsac.kinetic: metric`):
    a position-dependent inverse mass M^-1(q)_i = L_i^T L_i acting on p~_i, slot i's momentum in
    its own frame (R_i^T on pi^i and p's k vectors; scalars as they are). p (B, N, D), frames
    (B, N, 3, 3), factor L (B, N, D, D) -> (B,).

    Where R_i is orthogonal it is 1/2 sum_i |L_i p~_i|^2. Written as a correction to 1/2 |p|^2 so
    that L = I gives the unit mass exactly, also where the smooth Gram-Schmidt shrinks a frame
    (se3.canonical_frame). Then dq/dt = dH/dp = R_i L^T L p~ and the force -dH/dq gains
    -1/2 p~^T d(L^T L)/dq p~: quadratic in the velocity, as the centripetal force of a bob whose
    coordinates draw a curve (results/README.md 7i). SE(3) invariant: L depends on invariant
    features of q alone, p~ is invariant, and p carries no translation."""
    p_frame = torch.cat((momentum_in_frame(p, frames, layout), layout.split(p)[2]), dim=-1)  # (B, N, D)
    mapped = (factor @ p_frame.unsqueeze(-1)).squeeze(-1)  # (B, N, D)
    return quadratic_kinetic(p) + 0.5 * (mapped.pow(2) - p_frame.pow(2)).sum((-2, -1))


# ----------------------------------------------------------------------------- Hamiltonians
class InvariantHamiltonian(nn.Module):
    """H_phi(q, p): SE(3)- and permutation-invariant Lie Transformer (paper Eq. 2, Supp. C.2).

    Defaults are the paper's: 4 Lie self-attention layers, 4 heads, width 128, N = 6 slots of
    D = 64, k = 4 vector channels per q^i and p^i (se3.SlotLayout).
    separable=False: H(q, p) = LieTransformer(content(q, p), pair(q))           (paper)
    separable=True:  H(q, p) = K(p) + V(q), K = MomentumEnergy, V = LieTransformer(content(q), pair(q)),
                     for which the leapfrog step is symplectic (SPEC §2 notes).
    kinetic="quadratic": H(q, p) = 1/2 |p|^2 + V(q) (implies separable; docs/dreamsac.md).
    kinetic="residual":  H(q, p) = 1/2 |p|^2 + LieTransformer(content(q, p), pair(q)) (not separable):
                     dq/dt = p + ..., as with "quadratic", and a force that may depend on p.
    kinetic="metric":    H(q, p) = 1/2 sum_i |L_i(q) p~_i|^2 + V(q) (not separable; metric_kinetic): one
                     Lie Transformer on q gives V (pooled) and, per slot, L_i = I + a bounded
                     map of its output (mass_factor), zero at initialisation, so the start is
                     "quadratic"; metric_bound b keeps the inverse mass in ((1 - b)^2, (1 + b)^2).
    (B, N, D), (B, N, D) -> (B,). num_slots is not a constraint: any N works.
    """

    def __init__(
        self,
        num_slots: int = 6,
        dim: int = 64,
        layers: int = 4,
        heads: int = 4,
        width: int = 128,
        separable: bool = False,
        kinetic: str = "learned",
        *,
        metric_bound: float = 0.5,
        num_vectors: int = 4,
        frame_eps: float = FRAME_EPS,
    ):
        super().__init__()
        self.num_slots = num_slots
        self.layout = SlotLayout(dim, num_vectors)
        check_kinetic(kinetic, separable)
        self.separable = separable = separable or kinetic == "quadratic"
        self.residual = kinetic == "residual"
        self.frame_eps = frame_eps
        if not 0 <= metric_bound < 1:
            raise ConfigError(f"dreamsac.metric_bound must be in [0, 1) (0: unbounded), got {metric_bound}")
        self.metric_bound = metric_bound
        with_p = not (separable or kinetic == "metric")
        self.potential = LieTransformer(content_dim(self.layout, with_p), width, layers, heads)
        self.kinetic = MomentumEnergy(self.layout, width) if separable and kinetic == "learned" else None
        self.metric = None  # L_i - I, zero at the start; made without drawing from torch's generator,
        if kinetic == "metric":  # so every other weight is drawn as with kinetic="quadratic" (a paired A/B)
            self.metric = nn.Linear(width, dim * dim, device="meta").to_empty(device="cpu")
            nn.init.zeros_(self.metric.weight)
            nn.init.zeros_(self.metric.bias)

    def forward(self, q: torch.Tensor, p: torch.Tensor) -> torch.Tensor:
        if self.separable:
            return self.kinetic_energy(p) + self.potential_energy(q)  # (B,)
        frames, points = lift(q, self.layout, self.frame_eps)  # (B, N, 3, 3), (B, N, 3)
        pair = pair_features(frames, points)  # (B, N, N, 12)
        if exists(self.metric):
            x = self.potential.encode(content_features(q, None, frames, self.layout), pair)  # (B, N, W)
            return self.potential.readout(x) + metric_kinetic(p, frames, self.mass_factor(x), self.layout)  # (B,)
        h = self.potential(content_features(q, p, frames, self.layout), pair)  # (B,)
        return h + quadratic_kinetic(p) if self.residual else h

    def mass_factor(self, x: torch.Tensor) -> torch.Tensor:
        """L_i = I + b W_i / sqrt(1 + |W_i|_F^2), W_i a linear map of slot i's features x_i, b the
        metric_bound: |L_i - I|_2 < b, so L_i's singular values lie in (1 - b, 1 + b) and the
        inverse mass L^T L in ((1 - b)^2, (1 + b)^2). Unbounded, the mass grew without limit
        (L^T L -> 0: a prior that holds still; results/README.md 7j). (B, N, W) -> (B, N, D, D)."""
        d = self.layout.dim
        w = self.metric(x).unflatten(-1, (d, d))  # (B, N, D, D)
        w = w * torch.rsqrt(1 + w.pow(2).sum((-2, -1), keepdim=True)) if self.metric_bound else w
        return torch.eye(d, dtype=x.dtype, device=x.device) + (self.metric_bound or 1.0) * w

    def potential_energy(self, q: torch.Tensor) -> torch.Tensor:
        """V(q) of a separable H: the Lie Transformer on q alone. (B, N, D) -> (B,)."""
        if not self.separable:
            raise RuntimeError("potential_energy is defined only for separable=True")
        frames, points = lift(q, self.layout, self.frame_eps)
        return self.potential(content_features(q, None, frames, self.layout), pair_features(frames, points))

    def kinetic_energy(self, p: torch.Tensor) -> torch.Tensor:
        """K(p) of a separable H (MomentumEnergy, or 1/2 |p|^2). (B, N, D) -> (B,)."""
        if not self.separable:
            raise RuntimeError("kinetic_energy is defined only for separable=True")
        return self.kinetic(p) if exists(self.kinetic) else quadratic_kinetic(p)


class MLPHamiltonian(nn.Module):
    """Unconstrained H(q, p) = MLP(flatten(q, p)) for the "w/o H_phi" ablation (not invariant).

    `layers` hidden layers of `width` units with SiLU. (B, N, D), (B, N, D) -> (B,).
    kinetic="quadratic": H(q, p) = 1/2 |p|^2 + MLP(flatten(q)) (separable).
    kinetic="residual":  H(q, p) = 1/2 |p|^2 + MLP(flatten(q, p)) (not separable).
    """

    def __init__(self, num_slots: int = 6, dim: int = 64, width: int = 512, layers: int = 3,
                 kinetic: str = "learned"):
        super().__init__()
        check_kinetic(kinetic)
        if kinetic == "metric":
            raise ConfigError("dreamsac.kinetic 'metric' needs dreamsac.hamiltonian 'lie' (its mass is per slot, "
                              "in the slot's frame); use 'quadratic' or 'residual' with the MLP H")
        self.separable = kinetic == "quadratic"
        self.residual = kinetic == "residual"
        self.net = mlp((1 if self.separable else 2) * num_slots * dim, width, layers, 1, norm=False, act=SecondOrderSiLU)

    def forward(self, q: torch.Tensor, p: torch.Tensor) -> torch.Tensor:
        if self.separable:
            return self.kinetic_energy(p) + self.potential_energy(q)
        z = torch.cat((q, p), dim=-1).flatten(-2)  # (B, N * 2D)
        h = self.net(z).squeeze(-1)  # (B,)
        return h + quadratic_kinetic(p) if self.residual else h

    def potential_energy(self, q: torch.Tensor) -> torch.Tensor:
        """V(q) = MLP(flatten(q)) with kinetic="quadratic". (B, N, D) -> (B,)."""
        if not self.separable:
            raise RuntimeError("potential_energy is defined only for kinetic='quadratic'")
        return self.net(q.flatten(-2)).squeeze(-1)

    def kinetic_energy(self, p: torch.Tensor) -> torch.Tensor:
        if not self.separable:
            raise RuntimeError("kinetic_energy is defined only for kinetic='quadratic'")
        return quadratic_kinetic(p)


KINETICS = ("learned", "quadratic", "residual", "metric")


def check_kinetic(kinetic: str, separable: bool = False) -> None:
    if kinetic not in KINETICS:
        raise ConfigError(f"unknown dreamsac.kinetic '{kinetic}'; valid: {list(KINETICS)}")
    if kinetic in ("residual", "metric") and separable:
        raise ConfigError(f"dreamsac.kinetic '{kinetic}' is a non-separable H (its kinetic energy depends on q "
                          "or its force on p); set dreamsac.separable=false, or use kinetic 'quadratic' "
                          "for a separable one")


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
