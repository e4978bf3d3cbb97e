"""Research variants of the DreamSAC state-space model (not in the paper; docs/research.md).

Each is a HamiltonianSSM subclass that overrides one of its hooks, registered by name; the world
model is built with the composition of those named in `research.variants`, and each reads only
its own keywords, `research.<name>` in the config.

    quadratic_kinetic       H = 1/2 |p|^2 + V(q): dq/dt = p from the first update on
    residual_kinetic        H = 1/2 |p|^2 + H_phi(q, p)
    metric_kinetic          H = 1/2 p^T M(q)^-1 p + V(q), unit mass at the start      (Lie H only)
    separable_mlp           H = K(p) + V(q), two MLPs on the flattened slots (HGN++'s)
    velocity                p_t = (q_t - q_{t-1}) / dt with H = 1/2 |p|^2 + V(q), stepped by
                            symplectic Euler in training (the three go together)
    black_box               mu_{t+1} = Z_t + MLP(Z_t, a_t): no H, no g                  (a control)
    black_box_velocity      velocity momenta, the black box gives the kick p_{t+1} - p_t
    mean_start              the filter's prior step starts from the posterior mean, not a sample
    integrated_first_prior  an episode's first prior is H integrated from z_0 (runs saved before
                            the learned N(z_0, Sigma_0) first step)
    prior_noise             the KLs' prior is stepped from positions moved by sigma noise
"""

from __future__ import annotations

import torch

from dreamsac.errors import ConfigError
from dreamsac.nets import mlp
from dreamsac.research.kinetic import (MetricLieHamiltonian, QuadraticLieHamiltonian, QuadraticMLPHamiltonian,
                                       ResidualLieHamiltonian, ResidualMLPHamiltonian, SeparableMLPHamiltonian,
                                       UnitMass)
from dreamsac.research.registry import variant
from dreamsac.world_model.hamiltonian import InputMatrix
from dreamsac.world_model.hssm import HamiltonianSSM, bound_action, diagonal_kl
from dreamsac.world_model.ssm import State


# ----------------------------------------------------------------------------- the form of H
class DynamicsForm(HamiltonianSSM):
    """A variant that decides what the prior's dynamics is (the form of H, or no H at all): at
    most one of them may be named (research.selected)."""

    decides_dynamics = True


@variant("quadratic_kinetic", "ssm")
class QuadraticKinetic(DynamicsForm):
    """H = 1/2 |p|^2 + V(q) (with either H class): the momentum is the coordinates' velocity."""

    hamiltonian_classes = {"lie": QuadraticLieHamiltonian, "mlp": QuadraticMLPHamiltonian}


@variant("residual_kinetic", "ssm")
class ResidualKinetic(DynamicsForm):
    """H = 1/2 |p|^2 + H_phi(q, p): dq/dt = p + dH_phi/dp, a force that may depend on p."""

    hamiltonian_classes = {"lie": ResidualLieHamiltonian, "mlp": ResidualMLPHamiltonian}


@variant("separable_mlp", "ssm")
class SeparableMLP(DynamicsForm):
    """H = K(p) + V(q) with two MLPs on the flattened slots (HGN++'s: 5 x 250 with a smooth
    activation in the paper's runs; `dreamsac.h_layers`, `h_width` here), whatever
    `dreamsac.hamiltonian` names: the separable, non-invariant H of the field's pixel models."""

    def build_dynamics(self, action, units, *, hamiltonian, separable, layers, heads, width, g_hidden):
        self.hamiltonian = SeparableMLPHamiltonian(self.slots, self.half, width, layers)
        self.input_matrix = InputMatrix(self.half, action, g_hidden)


@variant("metric_kinetic", "ssm")
class MetricKinetic(DynamicsForm):
    """H = 1/2 sum_i |L_i(q) p~_i|^2 + V(q): a mass that depends on q, unit at the start, with
    the inverse mass kept in ((1 - b)^2, (1 + b)^2) by metric_bound b (0: unbounded)."""

    hamiltonian_classes = {"lie": MetricLieHamiltonian}

    def __init__(self, *args, metric_bound: float = 0.5, **kwargs):
        self.metric_bound = metric_bound
        super().__init__(*args, **kwargs)

    def build_dynamics(self, action, units, *, hamiltonian, separable, layers, heads, width, g_hidden):
        self.hamiltonian = MetricLieHamiltonian(self.slots, self.half, layers, heads, width, separable=separable,
                                                metric_bound=self.metric_bound)
        self.input_matrix = InputMatrix(self.half, action, g_hidden)

    def neutral_extensions(self) -> tuple[str, ...]:
        """The mass factor starts at zero (L = I): with it, H is the quadratic form's H of the
        same weights, so a quadratic_kinetic model can be extended by it (adaptation.transfer)."""
        return ("hamiltonian.metric.",)


# ----------------------------------------------------------------------------- momenta
class VelocityFilter(HamiltonianSSM):
    """The posterior's p_t is its last displacement over dt, p_t = (q_t - q_{t-1}) / dt, for the
    mean and the sample alike; the encoder gives only q_t. The prior's sample carries q's noise,
    over dt, in p, and the KL scores q alone (p is a function of the q's). At a first step
    (is_first, no q_{t-1}) p_t is the encoder's guess from one frame."""

    def posterior_step(self, prev: State, prior: State, embed: torch.Tensor, is_first: torch.Tensor) -> State:
        return self.velocity_momenta(prev, super().posterior_step(prev, prior, embed, is_first), is_first)

    def velocity_momenta(self, prev: State, post: State, is_first: torch.Tensor) -> State:
        """prev: the state before the step (after `reset`), post: the encoder's posterior (B, N, Z)."""
        h, dt = self.half, self.dt
        first = is_first.reshape(-1, 1, 1)
        q_mean, q_std, q_stoch = (post[k][..., :h] for k in ("mean", "std", "stoch"))
        vel_mean = (q_mean - prev["mean"][..., :h].float()) / dt
        vel_stoch = (q_stoch - prev["stoch"][..., :h].float()) / dt
        vel_std = torch.sqrt(q_std ** 2 + prev["std"][..., :h].float() ** 2) / dt
        pick = lambda vel, own: torch.where(first, own[..., h:], vel)                # (B, N, D)
        return {"deter": post["deter"],
                "mean": torch.cat([q_mean, pick(vel_mean, post["mean"])], -1),
                "std": torch.cat([q_std, pick(vel_std, post["std"])], -1),
                "stoch": torch.cat([q_stoch, pick(vel_stoch, post["stoch"])], -1)}

    def transition_noise(self, mean: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        # p_{t+1} = (q_{t+1} - q_t) / dt also for the sample: q's noise, over dt, in p
        std_q = self.prior_std().expand_as(mean)[..., :self.half]
        noise = std_q * torch.randn_like(std_q)
        return torch.cat([std_q, std_q / self.dt], -1), torch.cat([noise, noise / self.dt], -1)

    def kl(self, lhs: State, rhs: State) -> torch.Tensor:
        """Over q only: p is a function of the q's (velocity_momenta)."""
        lhs, rhs = ({k: s[k][..., :self.half] for k in ("mean", "std")} for s in (lhs, rhs))
        return diagonal_kl(lhs, rhs)


@variant("velocity", "ssm")
class Velocity(VelocityFilter, QuadraticKinetic):
    """Velocity momenta with H = 1/2 |p|^2 + V(q), stepped momentum first (symplectic Euler) in
    training: then p is the canonical momentum (dq/dt = dH/dp = p), the prior's p_{t+1} is
    (q_{t+1} - q_t) / dt as well, and the KL on q alone scores the whole step,
    q_{t+1} - 2 q_t + q_{t-1} = dt^2 (-dV/dq + g a). The imagination integrator stays
    `dreamsac.imag_integrator` (symplectic_euler keeps the same p in imagination)."""

    def __init__(self, *args, **kwargs):
        super().__init__(*args, **kwargs)
        self.train_integrator = "symplectic_euler"


# ----------------------------------------------------------------------------- black box
class MLPDynamics(torch.nn.Module):
    """Black-box prior mean: mu = Z + MLP(Z, a). z (B, N, Z), action (B, A) -> (B, N, Z)."""

    def __init__(self, slots: int, zdim: int, action: int, units: int):
        super().__init__()
        self.net = mlp(slots * zdim + action, units, 2, slots * zdim)

    def forward(self, z: torch.Tensor, action: torch.Tensor) -> torch.Tensor:
        return z + self.net(torch.cat([z.flatten(1), action], -1)).reshape(z.shape).float()


@variant("black_box", "ssm")
class BlackBox(DynamicsForm):
    """A black-box prior mean in place of H and g, for comparison: what the slots and the
    filter can predict without a Hamiltonian. No energy, no integrator."""

    def build_dynamics(self, action, units, **unused):
        self.hamiltonian = self.input_matrix = None
        self.mlp_dynamics = MLPDynamics(self.slots, self.zdim, action, units)

    def param_groups(self) -> dict[str, tuple[str, ...]]:
        return {**super().param_groups(), "dynamics": ("mlp_dynamics.",)}

    def step_mean(self, z, action, integrator, second_order=True):
        return self.mlp_dynamics(z, action)

    def step_change(self, z, action):
        raise NotImplementedError("the black-box prior has no Euler step")


@variant("black_box_velocity", "ssm")
class BlackBoxVelocity(VelocityFilter, BlackBox):
    """Velocity momenta with a black-box step: the MLP gives the kick, p' = p + dp(q, p, a),
    and q' = q + dt p'."""

    def step_mean(self, z, action, integrator, second_order=True):
        out = self.mlp_dynamics(z, action)
        return torch.cat([z[..., :self.half].float() + self.dt * out[..., self.half:], out[..., self.half:]], -1)


# ----------------------------------------------------------------------------- the filter
@variant("mean_start", "ssm")
class MeanStart(HamiltonianSSM):
    """The filter's prior step starts from the previous posterior's mean. From a sample, the
    best drift is the mean's shrunk by Var(p) / (Var(p) + std_p^2) (regression dilution)."""

    def filter_start(self, state: State) -> torch.Tensor:
        return state["mean"]


@variant("integrated_first_prior", "ssm")
class IntegratedFirstPrior(HamiltonianSSM):
    """An episode's first prior is one training-integrator step of H from the learned z_0 with
    no action, a transition no data has: the behaviour of runs saved before the learned first
    step N(z_0, Sigma_0), so that they load and continue as they were trained."""

    def __init__(self, *args, **kwargs):
        super().__init__(*args, **kwargs)
        del self.first_std_raw  # made without drawing from torch's generator: the rest is unchanged

    def first_step_prior(self, prior: State, is_first: torch.Tensor) -> State:
        return prior


@variant("prior_noise", "ssm")
class PriorNoise(HamiltonianSSM):
    """In training, the prior that the KLs score at every step t >= 1 that is not an episode's
    first is stepped from the previous posterior with its positions moved,

        mu_t = integrator(q_{t-1} + sigma eps, p_{t-1}, a_{t-1}),   eps ~ N(0, I),

    and scored against the clean posterior at t, so the dynamics learns to carry a state a little
    off the filter's back toward it (the noise injection of learned simulators,
    Sanchez-Gonzalez et al. 2020). p is held. dirs: `all` moves q in every direction; `across`
    removes eps's component along the state's velocity dq/dt = p (needs a unit-mass H), so V is
    shaped off the trajectory and left to the data along it. The posterior itself is filtered
    from the clean prior; this is one batched integrator step over B (T - 1) after the filter."""

    DIRS = ("all", "across")

    def __init__(self, *args, sigma: float = 0.1, dirs: str = "all", **kwargs):
        if dirs not in self.DIRS:
            raise ConfigError(f"unknown research.prior_noise.dirs '{dirs}'; valid: {list(self.DIRS)}")
        if dirs == "across" and not issubclass(self.hamiltonian_classes.get("lie", object), UnitMass):
            raise ConfigError("research.prior_noise.dirs=across moves q across its velocity dq/dt = p, which is "
                              "p only with H = |p|^2/2 + V(q): add the quadratic_kinetic (or velocity) variant")
        super().__init__(*args, **kwargs)
        self.sigma, self.dirs = sigma, dirs

    def kl_prior(self, post: State, prior: State, action: torch.Tensor, is_first: torch.Tensor) -> State:
        """post, prior (B, T, N, Z); action (B, T, A) = a_{t-1}; is_first (B, T)."""
        B, T = action.shape[:2]
        if not (self.training and self.sigma > 0 and T > 1):
            return prior
        start = self.filter_start(post)[:, :-1].float()
        q, p = start.split(self.half, -1)                                      # (B, T-1, N, D) each
        eps = torch.randn_like(q)
        if self.dirs == "across":
            eps = across(eps, p)
        q = q + self.sigma * eps
        z = torch.cat([q, p], -1).flatten(0, 1)                                # (B (T-1), N, Z)
        a = bound_action(action[:, 1:]).flatten(0, 1)                          # (B (T-1), A)
        mean = self.step_mean(z, a, self.train_integrator).reshape(start.shape)
        keep = is_first[:, 1:].reshape(B, T - 1, 1, 1)
        mean = torch.where(keep, prior["mean"][:, 1:].float(), mean).to(prior["mean"].dtype)
        return {**prior, "mean": torch.cat([prior["mean"][:, :1], mean], 1)}


def across(eps: torch.Tensor, velocity: torch.Tensor) -> torch.Tensor:
    """eps with its component along velocity removed, over all slots' coordinates together:
    eps - (eps . v^) v^ with v^ = v / |v| (v = 0 leaves eps whole). (..., N, D) each."""
    v = velocity.flatten(-2)
    v = v / v.norm(dim=-1, keepdim=True).clamp_min(1e-8)
    flat = eps.flatten(-2)
    return (flat - (flat * v).sum(-1, keepdim=True) * v).reshape(eps.shape)
