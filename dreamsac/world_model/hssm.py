"""The DreamSAC state-space model: object slots with Hamiltonian dynamics (paper §3.2, Eq. 1-4).

    slots        Z_t = {z^i_t}, z^i = [q^i, p^i] in R^{64+64}                      (B, N, Z)
    prior        p(Z_{t+1} | Z_t, a_t) = prod_i N(z^i_{t+1}; mu^i_{t+1}, Sigma_phi)     (Eq. 3)
                 mu_{t+1} = integrator(H_phi, g, q_t, p_t, a_t, dt)   Euler in training,
                 leapfrog in imagination (Supp. B.2); Sigma_phi learned, state-independent
    first step   an episode's first slots have the prior N(z_0, Sigma_0), both learned
                 (no transition leads to a first frame; docs/decisions.md)
    deter        h_{t+1} = GRU(h_t, Z_t, a_t)
    posterior    q(Z_t | x_t, h_t): SAVi slots started from mu_t and corrected by x_t
It implements the state-space-model interface (ssm.py), as `RSSM` does, so the world model,
imagination and actor-critic are shared between methods. This is the paper's model and only
that; research variants subclass it in dreamsac/research/ and override the hooks named below
(`hamiltonian_classes`, `build_dynamics`, `filter_start`, `transition_noise`, `first_step_prior`,
`posterior_step`).
State: {"deter": (B, D), "mean": (B, N, Z), "std": (B, N, Z), "stoch": (B, N, Z)}.
"""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F
from torch import nn

from dreamsac.errors import ConfigError
from dreamsac.world_model.hamiltonian import InputMatrix, InvariantHamiltonian, MLPHamiltonian
from dreamsac.world_model.integrators import (DT, euler_step, hamiltonian_grads, leapfrog_step,
                                                symplectic_euler_step)
from dreamsac.world_model.rssm import NormGRUCell
from dreamsac.world_model.ssm import State, StateSpaceModel

INTEGRATORS = {"euler": euler_step, "leapfrog": leapfrog_step, "symplectic_euler": symplectic_euler_step}


class HamiltonianSSM(StateSpaceModel):
    """`posterior(embed, prior_mean, deter) -> (mean, std)` is the slot encoder's (registered in
    the world model); deter, hidden and units are the model's sizes; the keywords are the
    `dreamsac` config's (docs/config.md). `hamiltonian` names H_phi's class in
    `hamiltonian_classes`: lie (the paper's Lie Transformer) | mlp (the "w/o H_phi" ablation)."""

    hamiltonian_classes = {"lie": InvariantHamiltonian, "mlp": MLPHamiltonian}

    def __init__(self, posterior, action: int, deter: int, hidden: int, units: int, *, slots: int = 6,
                 coord_dim: int = 64, hamiltonian: str = "lie", separable: bool = False, h_layers: int = 4,
                 h_heads: int = 4, h_width: int = 128, g_hidden: int = 128, dt: float = DT,
                 train_integrator: str = "euler", imag_integrator: str = "leapfrog",
                 imag_second_order: bool = True, prior_init_std: float = 1.0, prior_min_std: float = 0.01):
        super().__init__()
        self.posterior = posterior  # a bound method of the encoder
        self.slots, self.half = slots, coord_dim
        self.zdim = 2 * coord_dim
        self.deter, self.dt = deter, dt
        self.train_integrator, self.imag_integrator = train_integrator, imag_integrator
        self.imag_second_order = imag_second_order
        for name in (train_integrator, imag_integrator):
            if name not in INTEGRATORS:
                raise ConfigError(f"unknown integrator '{name}'; valid: {sorted(INTEGRATORS)}")
        if hamiltonian not in self.hamiltonian_classes:
            raise ConfigError(f"unknown dreamsac.hamiltonian '{hamiltonian}'; valid: {sorted(self.hamiltonian_classes)}")
        self.feat_dim = deter + slots * self.zdim
        self.build_dynamics(action, units, hamiltonian=hamiltonian, separable=separable, layers=h_layers,
                            heads=h_heads, width=h_width, g_hidden=g_hidden)
        # Sigma_phi: one learned diagonal shared by all slots and states (Eq. 3)
        self.prior_std_raw = nn.Parameter(torch.full((self.zdim,), _softplus_inv(prior_init_std)))
        self.prior_min_std = prior_min_std
        # Sigma_0: the spread of an episode's first slots (first_step_prior)
        self.first_std_raw = nn.Parameter(torch.full((self.zdim,), _softplus_inv(1.0)))
        self.gru_in = nn.Sequential(nn.Linear(slots * self.zdim + action, hidden, bias=False),
                                    nn.LayerNorm(hidden), nn.SiLU())
        self.gru = NormGRUCell(hidden, deter)
        self.initial_deter = nn.Parameter(torch.zeros(deter))
        self.initial_z = nn.Parameter(0.5 * torch.randn(slots, self.zdim))  # distinct learned slots

    def build_dynamics(self, action: int, units: int, *, hamiltonian: str, separable: bool, layers: int,
                       heads: int, width: int, g_hidden: int) -> None:
        """The prior's dynamics: H_phi (`hamiltonian_classes[hamiltonian]`) and g(q) (Eq. 1)."""
        cls = self.hamiltonian_classes[hamiltonian]
        if issubclass(cls, InvariantHamiltonian):
            self.hamiltonian = cls(self.slots, self.half, layers, heads, width, separable=separable)
        else:  # an MLP over all slots: no attention heads, no separable form
            self.hamiltonian = cls(self.slots, self.half, width, layers)
        self.input_matrix = InputMatrix(self.half, action, g_hidden)

    # ------------------------------------------------------------------ helpers
    def prior_std(self) -> torch.Tensor:
        return F.softplus(self.prior_std_raw) + self.prior_min_std         # (Z,)

    def mode(self, state: State) -> State:
        """The state with its sample replaced by the slot means."""
        return {**state, "stoch": state["mean"]}

    def latent(self, state: State) -> torch.Tensor:
        """(B, N*Z): the slot means."""
        return state["mean"].flatten(1).float()

    def param_groups(self) -> dict[str, tuple[str, ...]]:
        """The prior's dynamics is H_phi and g(q); the GRU carries h; the prior's own parameters
        are Sigma_phi, Sigma_0 and the initial slots. (The posterior is the slot encoder, a
        sibling of this module in the world model.)"""
        return {"encoder": (), "dynamics": ("hamiltonian.", "input_matrix."),
                "deter": ("gru", "initial_deter"), "prior": ("prior_std_raw", "initial_z", "first_std_raw")}

    def fp32_modules(self) -> tuple[nn.Module, ...]:
        """H_phi and g(q): the integrators call them with autocast off (step_mean)."""
        return tuple(m for m in (self.hamiltonian, self.input_matrix) if m is not None)

    def energy(self, z: torch.Tensor) -> torch.Tensor:
        """H_phi(Z): (B, N, Z) -> (B,)."""
        q, p = self.split(z)
        with torch.autocast(z.device.type, enabled=False):
            return self.hamiltonian(q, p)

    def vector_field(self, z: torch.Tensor) -> torch.Tensor:
        """The autonomous flow at Z (Eq. 1 with a = 0), [dq/dt, dp/dt] = [dH/dp, -dH/dq]:
        (B, N, Z) -> (B, N, Z), in fp32 with no graph (for diagnostics)."""
        q, p = self.split(z)
        with torch.autocast(z.device.type, enabled=False):
            dh_dq, dh_dp = hamiltonian_grads(self.hamiltonian, q, p)
        return torch.cat([dh_dp, -dh_dq], -1)

    def split(self, z: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """(..., N, Z) -> q, p, each (..., N, D), in fp32."""
        return z.float().split(self.half, -1)

    def autonomous_change(self, z: torch.Tensor) -> torch.Tensor:
        """dt times the autonomous flow at Z, dt [dH/dp, -dH/dq]: what one explicit step with no
        action would change (B, N, Z), for diagnostics."""
        return self.dt * self.vector_field(z)

    def step_change(self, z: torch.Tensor, action: torch.Tensor) -> torch.Tensor:
        """The explicit Euler step's change of Z, action included, dt [dH/dp, -dH/dq + g(q) a]:
        z (B, N, Z), action (B, A) -> (B, N, Z) (for diagnostics: what the prior's step explains)."""
        return self.step_mean(z, action.float(), "euler") - z.float()

    def step_mean(self, z: torch.Tensor, action: torch.Tensor, integrator: str,
                  second_order: bool = True) -> torch.Tensor:
        """mu_{t+1} from Z_t and a_t with the named integrator (Eq. 1 discretised).

        second_order=False (imagination with `dreamsac.imag_second_order: false`): the dH terms
        are constants to the backward pass, so a gradient reaches Z_t only through the explicit
        q, p and g(q) a terms; no graph of the H gradients is built (docs/performance.md)."""
        q, p = self.split(z)                                                # (B, N, 64) each
        # the world-model loss, and the backprop actor, differentiate through the dH terms
        create_graph = torch.is_grad_enabled() and second_order
        with torch.autocast(z.device.type, enabled=False):  # Hamiltonian gradients in fp32
            qn, pn = INTEGRATORS[integrator](self.hamiltonian, self.input_matrix, q, p,
                                             action.float(), self.dt, create_graph=create_graph)
        return torch.cat([qn, pn], -1)

    def flow(self, z: torch.Tensor, action: torch.Tensor) -> torch.Tensor:
        """The deterministic prior mean of imagination, Phi(Z_t, a_t) = mu_{t+1} (no GRU, no
        noise), with the action bounded as in `img_step`: z (B, N, Z), action (B, A)."""
        return self.step_mean(z, bound_action(action), self.imag_integrator)

    # ------------------------------------------------------------------ steps
    def initial(self, batch: int) -> State:
        deter = torch.tanh(self.initial_deter).expand(batch, -1)
        z = self.initial_z.expand(batch, -1, -1)
        std = self.prior_std().expand_as(z)
        return {"deter": deter, "mean": z, "std": std, "stoch": z}

    def img_step(self, state: State, action: torch.Tensor, mode: bool = False,
                 integrator: str | None = None, start: torch.Tensor | None = None) -> State:
        """Prior step: h_{t+1} = f(h_t, Z_t, a_t), Z_{t+1} ~ N(integrator(Z_t, a_t), Sigma).

        integrator=None is imagination (the imagination integrator, and the H gradients' graph
        only with dreamsac.imag_second_order); the posterior filter names its integrator.
        start: the (B, N, Z) slots the integrator starts from, if not Z_t (obs_step)."""
        action = bound_action(action)
        z = state["stoch"]
        deter = self.gru(self.gru_in(torch.cat([z.flatten(1).to(action.dtype), action], -1)), state["deter"])
        z = z if start is None else start
        if integrator is None:
            mean = self.step_mean(z, action, self.imag_integrator, self.imag_second_order)
        else:
            mean = self.step_mean(z, action, integrator)
        std, noise = self.transition_noise(mean)
        stoch = mean if mode else mean + noise
        return {"deter": deter, "mean": mean, "std": std, "stoch": stoch}

    def transition_noise(self, mean: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """The prior's spread Sigma_phi (Eq. 3) and a draw of its noise, each like mean (B, N, Z)."""
        std = self.prior_std().expand_as(mean)
        return std, std * torch.randn_like(mean)

    def filter_start(self, state: State) -> torch.Tensor:
        """The slots the filter's prior step integrates from: the previous posterior's sample,
        as in the paper and DreamerV3. (B, [T,] N, Z)."""
        return state["stoch"]

    def obs_step(self, state: State, action: torch.Tensor, embed: torch.Tensor,
                 is_first: torch.Tensor) -> tuple[State, State]:
        """Posterior step: the prior (training integrator) seeds the slots, the frame corrects them."""
        state, action = self.reset(state, action, is_first)
        prior = self.img_step(state, action, integrator=self.train_integrator, start=self.filter_start(state))
        prior = self.first_step_prior(prior, is_first)
        return self.posterior_step(state, prior, embed, is_first), prior

    def posterior_step(self, prev: State, prior: State, embed: torch.Tensor, is_first: torch.Tensor) -> State:
        """q(Z_t | x_t, h_t): the slot encoder started from the prior mean. prev: the state before
        the step (after `reset`); prior: this step's prior; (B, N, Z)."""
        mean, std = self.posterior(embed, prior["mean"], prior["deter"])
        return {"deter": prior["deter"], "mean": mean, "std": std, "stoch": mean + std * torch.randn_like(std)}

    def first_step_prior(self, prior: State, is_first: torch.Tensor) -> State:
        """An episode's first slots have the prior N(z_0, Sigma_0), the learned initial slots and
        spread, instead of H integrated from z_0: no transition leads to a first frame, and an
        integrated first step makes the KL of every first step (one per replay chunk) train H_phi
        and g(q) to carry the fixed z_0 to wherever episodes start, a gradient that can outweigh
        the rest of the chunk's (docs/decisions.md). prior (B, N, Z), is_first (B,)."""
        first = is_first.reshape(-1, 1, 1)
        mean = torch.where(first, self.initial_z.to(prior["mean"].dtype), prior["mean"])
        std = torch.where(first, F.softplus(self.first_std_raw) + self.prior_min_std, prior["std"])
        stoch = torch.where(first, mean + std * torch.randn_like(std), prior["stoch"])
        return {**prior, "mean": mean, "std": std, "stoch": stoch}

    @torch.no_grad()
    def energy_metrics(self, start: State, actor, steps: int = 10, n: int = 64) -> dict:
        """Logged every update: mean |H(Z_1) - H(Z_0)| over one imagined step with the actor's
        actions, and the energy drift sigma_H (std over time of H, averaged over starts) of a
        `steps`-step zero-action rollout with the imagination integrator (paper Supp. F)."""
        if self.hamiltonian is None:
            return {}
        start = {k: v[:n] for k, v in start.items()}
        z = start["stoch"].float()
        h0 = self.energy(z)                                                # (n,)
        action = actor(self.feat(start)).sample()
        z1 = self.step_mean(z, action, self.imag_integrator)
        energies, zt = [h0], z
        for _ in range(steps):
            zt = self.step_mean(zt, torch.zeros_like(action), self.imag_integrator)
            energies.append(self.energy(zt))
        drift = torch.stack(energies).std(0).mean()
        return {"dyn/abs_delta_h": (self.energy(z1) - h0).abs().mean(), "dyn/energy_drift": drift,
                "dyn/energy": h0.mean(), "dyn/prior_std": self.prior_std().mean()}

    def kl(self, lhs: State, rhs: State) -> torch.Tensor:
        """KL(lhs || rhs) between diagonal Gaussians, summed over slot dims and slots -> (...)."""
        return diagonal_kl(lhs, rhs)

    def open_loop_kl(self, post: State, prior: State) -> torch.Tensor:
        """The KL with Sigma_phi held (no gradient): Sigma_phi is the one-step prior's spread,
        shared by all states, and an open loop's error over K steps would otherwise widen it,
        which divides the one-step KL's pull on the prior mean by a larger Sigma_phi^2."""
        return self.kl(post, {**prior, "std": prior["std"].detach()})

    @staticmethod
    def hold(prev: State, prior: State) -> State:
        """Slot means held still, with the learned prior std Sigma_phi."""
        return {**prior, "mean": prev["mean"]}

    @staticmethod
    def average(state: State) -> State:
        """The mean of the slot means, per slot (with a shared std, it minimises the mean KL)."""
        return {"mean": state["mean"].float().mean(0, keepdim=True)}

    @staticmethod
    def entropy(state: State) -> torch.Tensor:
        s = state["std"].float()
        return (torch.log(s) + 0.5 * math.log(2 * math.pi * math.e)).sum((-2, -1)).mean()


def diagonal_kl(lhs: State, rhs: State) -> torch.Tensor:
    """KL(lhs || rhs) between diagonal Gaussians {"mean", "std"} (..., N, Z), summed over the
    last two axes -> (...)."""
    m1, s1, m2, s2 = lhs["mean"].float(), lhs["std"].float(), rhs["mean"].float(), rhs["std"].float()
    kl = torch.log(s2 / s1) + (s1 ** 2 + (m1 - m2) ** 2) / (2 * s2 ** 2) - 0.5
    return kl.sum((-2, -1))


def bound_action(action: torch.Tensor) -> torch.Tensor:
    """Scale actions outside [-1, 1] back to the box (a sampled Gaussian action can leave it)."""
    return action / action.abs().clamp(min=1.0).detach()


def _softplus_inv(x: float) -> float:
    return math.log(math.expm1(x))
