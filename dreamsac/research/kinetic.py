"""Forms of H_phi with a fixed or structured kinetic energy (not in the paper).

    QuadraticLieHamiltonian   H = 1/2 |p|^2 + V(q), V the Lie Transformer on q     (separable)
    QuadraticMLPHamiltonian   H = 1/2 |p|^2 + MLP(flatten(q))                      (separable)
    ResidualLieHamiltonian    H = 1/2 |p|^2 + LieTransformer(content(q, p), pair(q))
    ResidualMLPHamiltonian    H = 1/2 |p|^2 + MLP(flatten(q, p))
    MetricLieHamiltonian      H = 1/2 sum_i |L_i(q) p~_i|^2 + V(q), unit mass at the start
    SeparableMLPHamiltonian   H = K(p) + V(q), two MLPs (HGN++'s)

With a unit mass dq/dt = dH/dp = p from the first update on: the momentum is the velocity of
the coordinates. Each is an InvariantHamiltonian / MLPHamiltonian subclass, so H's interface
(forward, potential_energy, kinetic_energy where separable) is unchanged. (B, N, D) x 2 -> (B,).
"""

from __future__ import annotations

import torch
from torch import nn

from dreamsac.errors import ConfigError
from dreamsac.nets import SecondOrderSiLU, mlp
from dreamsac.world_model.hamiltonian import (InvariantHamiltonian, MLPHamiltonian, content_features,
                                              momentum_in_frame, pair_features)
from dreamsac.world_model.se3 import SlotLayout, lift


def quadratic_kinetic(p: torch.Tensor) -> torch.Tensor:
    """K(p) = 1/2 |p|^2 summed over slots (unit mass): (B, N, D) -> (B,).

    SE(3) invariant (a sum of squared norms of p's vectors and scalars; p carries no
    translation) and permutation invariant. A unit mass loses nothing: the encoder sets the
    scale of p, and V(q) is learned."""
    return 0.5 * p.pow(2).sum((-2, -1))


class UnitMass:
    """Marker: H = 1/2 |p|^2 + V(q), so dq/dt = p and `potential_energy(q)` is V."""


class QuadraticLieHamiltonian(UnitMass, InvariantHamiltonian):
    def __init__(self, *args, **kwargs):
        super().__init__(*args, **{**kwargs, "separable": True})

    def make_kinetic(self, width: int) -> None:
        return None

    def kinetic_energy(self, p: torch.Tensor) -> torch.Tensor:
        return quadratic_kinetic(p)


class ResidualLieHamiltonian(InvariantHamiltonian):
    """dq/dt = p + dH_phi/dp, as with the quadratic form, and a force that may depend on p."""

    def __init__(self, *args, **kwargs):
        if kwargs.get("separable"):
            raise ConfigError("the residual kinetic energy is a non-separable H (its force depends on p): "
                              "use dreamsac.separable=false, or the quadratic_kinetic variant")
        super().__init__(*args, **kwargs)

    def forward(self, q: torch.Tensor, p: torch.Tensor) -> torch.Tensor:
        return super().forward(q, p) + quadratic_kinetic(p)


def metric_kinetic(p: torch.Tensor, frames: torch.Tensor, factor: torch.Tensor, layout: SlotLayout) -> torch.Tensor:
    """K(q, p) = 1/2 |p|^2 + 1/2 sum_i (|L_i(q) p~_i|^2 - |p~_i|^2): a position-dependent inverse
    mass M^-1(q)_i = L_i^T L_i acting on p~_i, slot i's momentum in its own frame (R_i^T on pi^i
    and p's k vectors; scalars as they are). p (B, N, D), frames (B, N, 3, 3), factor L
    (B, N, D, D) -> (B,).

    Where R_i is orthogonal it is 1/2 sum_i |L_i p~_i|^2. Written as a correction to 1/2 |p|^2 so
    that L = I gives the unit mass exactly, also where the smooth Gram-Schmidt shrinks a frame
    (se3.canonical_frame). Then dq/dt = dH/dp = R_i L^T L p~ and the force -dH/dq gains
    -1/2 p~^T d(L^T L)/dq p~: quadratic in the velocity, as the centripetal force of a bob whose
    coordinates draw a curve. SE(3) invariant: L depends on invariant features of q alone, p~ is
    invariant, and p carries no translation."""
    p_frame = torch.cat((momentum_in_frame(p, frames, layout), layout.split(p)[2]), dim=-1)  # (B, N, D)
    mapped = (factor @ p_frame.unsqueeze(-1)).squeeze(-1)  # (B, N, D)
    return quadratic_kinetic(p) + 0.5 * (mapped.pow(2) - p_frame.pow(2)).sum((-2, -1))


class MetricLieHamiltonian(InvariantHamiltonian):
    """One Lie Transformer on q gives V (pooled) and, per slot, L_i = I + a bounded map of its
    output (`mass_factor`), zero at initialisation, so the start is the quadratic form;
    metric_bound b keeps the inverse mass in ((1 - b)^2, (1 + b)^2) (0: unbounded)."""

    def __init__(self, *args, metric_bound: float = 0.5, **kwargs):
        if kwargs.get("separable"):
            raise ConfigError("the metric kinetic energy is a non-separable H (its kinetic energy depends on q): "
                              "use dreamsac.separable=false")
        if not 0 <= metric_bound < 1:
            raise ConfigError(f"research.metric_kinetic.metric_bound must be in [0, 1) (0: unbounded), "
                              f"got {metric_bound}")
        super().__init__(*args, **kwargs)
        self.metric_bound = metric_bound
        width, dim = self.width, self.layout.dim
        # L_i - I, zero at the start; made without drawing from torch's generator, so every other
        # weight is drawn as with the quadratic form (a paired A/B)
        self.metric = nn.Linear(width, dim * dim, device="meta").to_empty(device="cpu")
        nn.init.zeros_(self.metric.weight)
        nn.init.zeros_(self.metric.bias)

    def potential_reads_p(self) -> bool:
        return False

    def make_kinetic(self, width: int) -> None:
        return None

    def forward(self, q: torch.Tensor, p: torch.Tensor) -> torch.Tensor:
        frames, points = lift(q, self.layout, self.frame_eps)  # (B, N, 3, 3), (B, N, 3)
        pair = pair_features(frames, points)  # (B, N, N, 12)
        x = self.potential.encode(content_features(q, None, frames, self.layout), pair)  # (B, N, W)
        return self.potential.readout(x) + metric_kinetic(p, frames, self.mass_factor(x), self.layout)  # (B,)

    def mass_factor(self, x: torch.Tensor) -> torch.Tensor:
        """L_i = I + b W_i / sqrt(1 + |W_i|_F^2), W_i a linear map of slot i's features x_i, b the
        metric_bound: |L_i - I|_2 < b, so L_i's singular values lie in (1 - b, 1 + b) and the
        inverse mass L^T L in ((1 - b)^2, (1 + b)^2). Unbounded (b = 0), the mass can grow without
        limit (L^T L -> 0: a prior that holds still). (B, N, W) -> (B, N, D, D)."""
        d = self.layout.dim
        w = self.metric(x).unflatten(-1, (d, d))  # (B, N, D, D)
        w = w * torch.rsqrt(1 + w.pow(2).sum((-2, -1), keepdim=True)) if self.metric_bound else w
        return torch.eye(d, dtype=x.dtype, device=x.device) + (self.metric_bound or 1.0) * w


class QuadraticMLPHamiltonian(UnitMass, MLPHamiltonian):
    inputs = 1  # the MLP is V(flatten(q))

    def __init__(self, *args, **kwargs):
        super().__init__(*args, **kwargs)
        self.separable = True

    def forward(self, q: torch.Tensor, p: torch.Tensor) -> torch.Tensor:
        return self.kinetic_energy(p) + self.potential_energy(q)

    def potential_energy(self, q: torch.Tensor) -> torch.Tensor:
        """V(q) = MLP(flatten(q)). (B, N, D) -> (B,)."""
        return self.net(q.flatten(-2)).squeeze(-1)

    def kinetic_energy(self, p: torch.Tensor) -> torch.Tensor:
        return quadratic_kinetic(p)


class ResidualMLPHamiltonian(MLPHamiltonian):
    def forward(self, q: torch.Tensor, p: torch.Tensor) -> torch.Tensor:
        return super().forward(q, p) + quadratic_kinetic(p)


class SeparableMLPHamiltonian(MLPHamiltonian):
    """H = K(p) + V(q), two MLPs on the flattened momenta and coordinates (HGN++'s H: separable,
    so leapfrog is symplectic; not invariant). `layers` hidden layers of `width` each."""

    inputs = 1  # each MLP reads one of q, p

    def __init__(self, num_slots: int = 6, dim: int = 64, width: int = 250, layers: int = 5):
        super().__init__(num_slots, dim, width, layers)    # self.net: V(q)
        self.separable = True
        self.kinetic = mlp(num_slots * dim, width, layers, 1, norm=False, act=SecondOrderSiLU)

    def forward(self, q: torch.Tensor, p: torch.Tensor) -> torch.Tensor:
        return self.kinetic_energy(p) + self.potential_energy(q)

    def potential_energy(self, q: torch.Tensor) -> torch.Tensor:
        return self.net(q.flatten(-2)).squeeze(-1)

    def kinetic_energy(self, p: torch.Tensor) -> torch.Tensor:
        return self.kinetic(p.flatten(-2)).squeeze(-1)
