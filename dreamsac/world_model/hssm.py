"""The DreamSAC state-space model: object slots with Hamiltonian dynamics (paper §3.2, Eq. 1-4).

    slots        Z_t = {z^i_t}, z^i = [q^i, p^i] in R^{64+64}                      (B, N, Z)
    prior        p(Z_{t+1} | Z_t, a_t) = prod_i N(z^i_{t+1}; mu^i_{t+1}, Sigma_phi)     (Eq. 3)
                 mu_{t+1} = integrator(H_phi, g, q_t, p_t, a_t, dt)   Euler in training,
                 leapfrog in imagination (Supp. B.2); Sigma_phi learned, state-independent
    deter        h_{t+1} = GRU(h_t, Z_t, a_t)
    posterior    q(Z_t | x_t, h_t): SAVi slots started from mu_t and corrected by x_t
                 (`momentum: velocity`, not in the paper: only q_t; p_t = (q_t - q_{t-1}) / dt)
It implements the state-space-model interface (ssm.py), as `RSSM` does, so the world model,
imagination and actor-critic are shared between methods.
State: {"deter": (B, D), "mean": (B, N, Z), "std": (B, N, Z), "stoch": (B, N, Z)}.
"""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F
from torch import nn

from dreamsac.errors import ConfigError
from dreamsac.nets import mlp
from dreamsac.world_model.hamiltonian import InputMatrix, InvariantHamiltonian, MLPHamiltonian
from dreamsac.world_model.integrators import (euler_step, hamiltonian_grads, leapfrog_step,
                                                symplectic_euler_step)
from dreamsac.world_model.rssm import NormGRUCell
from dreamsac.world_model.ssm import State, StateSpaceModel

INTEGRATORS = {"euler": euler_step, "leapfrog": leapfrog_step, "symplectic_euler": symplectic_euler_step}
MOMENTA = ("free", "velocity")
FIRST_PRIORS = ("initial", "step")
NOISE_DIRS = ("all", "across")


class MLPDynamics(nn.Module):
    """Black-box prior mean for comparison (`dynamics: mlp`): mu = Z + MLP(Z, a)."""

    def __init__(self, slots: int, zdim: int, action: int, units: int):
        super().__init__()
        self.net = mlp(slots * zdim + action, units, 2, slots * zdim)

    def forward(self, z: torch.Tensor, action: torch.Tensor) -> torch.Tensor:
        return z + self.net(torch.cat([z.flatten(1), action], -1)).reshape(z.shape).float()


class HamiltonianSSM(StateSpaceModel):
    """`posterior(embed, prior_mean, deter) -> (mean, std)` is the slot encoder's (registered in
    the world model); deter, hidden and units are the model's sizes; the keywords are the
    `dreamsac` config's (docs/config.md)."""

    def __init__(self, posterior, action: int, deter: int, hidden: int, units: int, *, slots: int = 6,
                 coord_dim: int = 64, dynamics: str = "hamiltonian", hamiltonian: str = "lie",
                 separable: bool = False, kinetic: str = "learned", metric_bound: float = 0.5, h_layers: int = 4, h_heads: int = 4, h_width: int = 128,
                 g_hidden: int = 128, dt: float = 0.1, train_integrator: str = "euler",
                 imag_integrator: str = "leapfrog", imag_second_order: bool = True,
                 prior_init_std: float = 1.0, prior_min_std: float = 0.01, prior_from: str = "sample",
                 momentum: str = "free", first_prior: str = "initial", prior_noise: float = 0.0,
                 prior_noise_dirs: str = "all", hill_margin: float = 0.0):
        super().__init__()
        self.posterior = posterior  # a bound method of the encoder
        self.slots, self.half = slots, coord_dim
        self.zdim = 2 * coord_dim
        self.deter, self.dt = deter, dt
        self.train_integrator, self.imag_integrator = train_integrator, imag_integrator
        self.imag_second_order = imag_second_order
        if prior_from not in ("sample", "mean"):
            raise ConfigError(f"unknown dreamsac.prior_from '{prior_from}'; valid: ['sample', 'mean']")
        self.prior_from = prior_from
        for name in (train_integrator, imag_integrator):
            if name not in INTEGRATORS:
                raise ConfigError(f"unknown integrator '{name}'; valid: {sorted(INTEGRATORS)}")
        if momentum not in MOMENTA:
            raise ConfigError(f"unknown dreamsac.momentum '{momentum}'; valid: {list(MOMENTA)}")
        if momentum == "velocity" and dynamics == "hamiltonian" and (kinetic != "quadratic"
                                                                     or train_integrator != "symplectic_euler"):
            raise ConfigError("dreamsac.momentum=velocity makes p_t the last step's velocity, the canonical "
                              "momentum only of H = |p|^2/2 + V(q) stepped momentum first: set "
                              "dreamsac.kinetic=quadratic and dreamsac.train_integrator=symplectic_euler "
                              "(and dreamsac.imag_integrator=symplectic_euler; docs/dreamsac.md)")
        self.momentum = momentum
        if first_prior not in FIRST_PRIORS:
            raise ConfigError(f"unknown dreamsac.first_prior '{first_prior}'; valid: {list(FIRST_PRIORS)}")
        self.first_prior = first_prior
        self.prior_noise = prior_noise
        if prior_noise_dirs not in NOISE_DIRS:
            raise ConfigError(f"unknown dreamsac.prior_noise_dirs '{prior_noise_dirs}'; valid: {list(NOISE_DIRS)}")
        if prior_noise_dirs == "across" and (dynamics != "hamiltonian" or kinetic != "quadratic"):
            raise ConfigError("dreamsac.prior_noise_dirs=across moves q across its velocity dq/dt = p, which is "
                              "p only with H = |p|^2/2 + V(q): set dreamsac.kinetic=quadratic (docs/dreamsac.md)")
        self.prior_noise_dirs = prior_noise_dirs
        self.hill_margin = hill_margin
        self.feat_dim = deter + slots * self.zdim
        if dynamics == "hamiltonian":
            if hamiltonian == "lie":
                self.hamiltonian = InvariantHamiltonian(slots, coord_dim, h_layers, h_heads, h_width,
                                                        separable=separable, kinetic=kinetic,
                                                        metric_bound=metric_bound)
            elif hamiltonian == "mlp":
                self.hamiltonian = MLPHamiltonian(slots, coord_dim, h_width, h_layers, kinetic=kinetic)
            else:
                raise ConfigError(f"unknown dreamsac.hamiltonian '{hamiltonian}'; valid: ['lie', 'mlp']")
            self.input_matrix = InputMatrix(coord_dim, action, g_hidden)
            self.mlp_dynamics = None
        elif dynamics == "mlp":
            self.hamiltonian = self.input_matrix = None
            self.mlp_dynamics = MLPDynamics(slots, self.zdim, action, units)
        else:
            raise ConfigError(f"unknown dreamsac.dynamics '{dynamics}'; valid: ['hamiltonian', 'mlp']")
        # Sigma_phi: one learned diagonal shared by all slots and states (Eq. 3)
        self.prior_std_raw = nn.Parameter(torch.full((self.zdim,), _softplus_inv(prior_init_std)))
        self.prior_min_std = prior_min_std
        if first_prior == "initial":  # the spread of an episode's first slots, Sigma_0 (docs/dreamsac.md)
            self.first_std_raw = nn.Parameter(torch.full((self.zdim,), _softplus_inv(1.0)))
        self.gru_in = nn.Sequential(nn.Linear(slots * self.zdim + action, hidden, bias=False),
                                    nn.LayerNorm(hidden), nn.SiLU())
        self.gru = NormGRUCell(hidden, deter)
        self.initial_deter = nn.Parameter(torch.zeros(deter))
        self.initial_z = nn.Parameter(0.5 * torch.randn(slots, self.zdim))  # distinct learned slots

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
        """The prior's dynamics is H_phi and g(q) (or the black-box MLP); the GRU carries h;
        the prior's own parameters are Sigma_phi and the initial slots. (The posterior is the
        slot encoder, a sibling of this module in the world model.)"""
        return {"encoder": (), "dynamics": ("hamiltonian.", "input_matrix.", "mlp_dynamics."),
                "deter": ("gru", "initial_deter"), "prior": ("prior_std_raw", "initial_z", "first_std_raw")}

    def neutral_extensions(self) -> tuple[str, ...]:
        """`kinetic: metric`'s mass factor starts at zero (L = I): with it, H is the quadratic
        kinetic H of the same weights, so a `kinetic: quadratic` model can be extended by it."""
        return ("hamiltonian.metric.",) if getattr(self.hamiltonian, "metric", None) is not None else ()

    def fp32_modules(self) -> tuple[nn.Module, ...]:
        """H_phi and g(q): the integrators call them with autocast off (step_mean)."""
        return tuple(m for m in (self.hamiltonian, self.input_matrix) if m is not None)

    def energy(self, z: torch.Tensor) -> torch.Tensor:
        """H_phi(Z): (B, N, Z) -> (B,)."""
        q, p = z.float().split(self.half, -1)
        with torch.autocast(z.device.type, enabled=False):
            return self.hamiltonian(q, p)

    def vector_field(self, z: torch.Tensor) -> torch.Tensor:
        """The autonomous flow at Z (Eq. 1 with a = 0), [dq/dt, dp/dt] = [dH/dp, -dH/dq]:
        (B, N, Z) -> (B, N, Z), in fp32 with no graph (for diagnostics)."""
        q, p = z.float().split(self.half, -1)
        with torch.autocast(z.device.type, enabled=False):
            dh_dq, dh_dp = hamiltonian_grads(self.hamiltonian, q, p)
        return torch.cat([dh_dp, -dh_dq], -1)

    def step_mean(self, z: torch.Tensor, action: torch.Tensor, integrator: str,
                  second_order: bool = True) -> torch.Tensor:
        """mu_{t+1} from Z_t and a_t with the named integrator (Eq. 1 discretised).

        second_order=False (imagination with `dreamsac.imag_second_order: false`): the dH terms
        are constants to the backward pass, so a gradient reaches Z_t only through the explicit
        q, p and g(q) a terms; no graph of the H gradients is built (docs/performance.md)."""
        if self.mlp_dynamics is not None:
            out = self.mlp_dynamics(z, action)
            if self.momentum == "velocity":  # the black box gives the kick: p' = p + dp(q, p, a), q' = q + dt p'
                return torch.cat([z[..., :self.half].float() + self.dt * out[..., self.half:], out[..., self.half:]], -1)
            return out
        q, p = z.float().split(self.half, -1)                              # (B, N, 64) each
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
        std = self.prior_std().expand_as(mean)
        if self.momentum == "velocity":
            # p_{t+1} = (q_{t+1} - q_t) / dt also for the sample: q's noise, over dt, in p
            std_q = std[..., :self.half]
            std = torch.cat([std_q, std_q / self.dt], -1)
            noise = std_q * torch.randn_like(std_q)
            noise = torch.cat([noise, noise / self.dt], -1)
        else:
            noise = std * torch.randn_like(mean)
        stoch = mean if mode else mean + noise
        return {"deter": deter, "mean": mean, "std": std, "stoch": stoch}

    def obs_step(self, state: State, action: torch.Tensor, embed: torch.Tensor,
                 is_first: torch.Tensor) -> tuple[State, State]:
        """Posterior step: the prior (training integrator) seeds the slots, the frame corrects them.
        The integrator starts from the previous posterior's sample (`prior_from: sample`, the paper's
        and DreamerV3's) or its mean (`mean`): from a sample, the best drift is the mean's shrunk
        by Var(p) / (Var(p) + std_p^2), regression dilution (docs/dreamsac.md)."""
        state, action = self.reset(state, action, is_first)
        start = state["mean"] if self.prior_from == "mean" else None
        prior = self.img_step(state, action, integrator=self.train_integrator, start=start)
        if self.first_prior == "initial":
            prior = self.first_step_prior(prior, is_first)
        mean, std = self.posterior(embed, prior["mean"], prior["deter"])
        post = {"deter": prior["deter"], "mean": mean, "std": std, "stoch": mean + std * torch.randn_like(std)}
        if self.momentum == "velocity":
            post = self.velocity_momenta(state, post, is_first)
        return post, prior

    def first_step_prior(self, prior: State, is_first: torch.Tensor) -> State:
        """`first_prior: initial`: an episode's first slots have the prior N(z_0, Sigma_0), the
        learned initial slots and spread, instead of H integrated from z_0 (`step`). No transition
        leads to a first frame, and `step` made the KL of every first step (one per replay chunk)
        train H_phi and g(q) to carry the fixed z_0 to wherever episodes start: with Sigma_phi
        0.1 that one step's gradient on them was 5.5x that of the 30 steps from t = 2 on together
        (docs/dreamsac.md). prior (B, N, Z)."""
        first = is_first.reshape(-1, 1, 1)
        mean = torch.where(first, self.initial_z.to(prior["mean"].dtype), prior["mean"])
        std = torch.where(first, F.softplus(self.first_std_raw) + self.prior_min_std, prior["std"])
        stoch = torch.where(first, mean + std * torch.randn_like(std), prior["stoch"])
        return {**prior, "mean": mean, "std": std, "stoch": stoch}

    def kl_prior(self, post: State, prior: State, action: torch.Tensor, is_first: torch.Tensor) -> State:
        """`prior_noise` sigma > 0, in training (not in the paper; docs/dreamsac.md): the prior
        that the KLs score at every step t >= 1 that is not an episode's first is stepped from the
        previous posterior with its positions moved,

            mu_t = integrator(q_{t-1} + sigma eps, p_{t-1}, a_{t-1}),   eps ~ N(0, I),

        and scored against the clean posterior at t, so the dynamics learns to carry a state a
        little off the filter's back toward it (the noise injection of learned simulators,
        Sanchez-Gonzalez et al. 2020). p is held: the whole past is moved by sigma eps, so with
        `momentum: velocity` p_{t-1} is still the last displacement. The one-step prior only ever
        starts from filtered states, where an open loop leaves within a few steps and nothing
        shapes the dynamics (results/README.md 7o). With `prior_noise_dirs: across`, eps is drawn
        only across each state's motion (`across`): the component along its velocity dq/dt = p,
        over all slots' coordinates together, is removed, so V is shaped off the trajectory and
        left to the data along it (7p). The posterior itself is filtered from the
        clean prior; this is one batched integrator step over (B (T - 1)) after the filter.
        post, prior (B, T, N, Z); action (B, T, A) = a_{t-1}; is_first (B, T)."""
        B, T = action.shape[:2]
        if not (self.training and self.prior_noise > 0 and T > 1):
            return prior
        start = (post["mean"] if self.prior_from == "mean" else post["stoch"])[:, :-1].float()
        q, p = start.split(self.half, -1)                                      # (B, T-1, N, D) each
        eps = torch.randn_like(q)
        if self.prior_noise_dirs == "across":
            eps = across(eps, p)
        q = q + self.prior_noise * eps
        z = torch.cat([q, p], -1).flatten(0, 1)                                # (B (T-1), N, Z)
        a = bound_action(action[:, 1:]).flatten(0, 1)                          # (B (T-1), A)
        mean = self.step_mean(z, a, self.train_integrator).reshape(start.shape)
        keep = is_first[:, 1:].reshape(B, T - 1, 1, 1)
        mean = torch.where(keep, prior["mean"][:, 1:].float(), mean).to(prior["mean"].dtype)
        return {**prior, "mean": torch.cat([prior["mean"][:, :1], mean], 1)}

    def hill_loss(self, post: State, n: int = 32) -> torch.Tensor:
        """The penalty on V's hills across the motion (`model.loss_scales.hill` > 0, with
        `hill_margin` m; not in the paper; docs/dreamsac.md), at n filtered states of the batch:

            L_hill = mean_t sum_i relu(m - k_i(t)),   k_i(t): eigenvalues of dt^2 P_t (d^2V/dq^2)(q_t) P_t

        with P_t = I - v v^T the projection across the state's velocity v = p_t / |p_t| (over all
        slots' coordinates together; v itself is left out). Along an eigenvector with k < 0, a
        hill, the Stoermer-Verlet step grows an error exponentially; the one-step KL never shapes V
        across the trajectory, and the velocity fits grow hills there at 98-100% of the filtered
        states (results/README.md 7o). The hinge leaves V alone along the motion, where its force
        is the data's, and wherever it already curves up by m. The states are detached: only H_phi
        is shaped, not the encoder. The Hessian is N D Hessian-vector products per state (double
        backward through V, batched over n N D copies of q). post (B, T, N, Z)."""
        z = post["mean"].detach().float().flatten(0, 1)                        # (B T, N, Z)
        z = z[torch.randperm(len(z), device=z.device)[:n]]                     # (n, N, Z)
        q, p = z.split(self.half, -1)                                          # (n, N, D)
        n, f = len(q), q[0].numel()
        basis = torch.eye(f, device=q.device).repeat_interleave(n, 0).reshape(f * n, *q.shape[1:])
        with torch.enable_grad():
            copies = q.repeat(f, 1, 1).requires_grad_(True)                    # (f n, N, D): copy j*n+t is q_t
            force, = torch.autograd.grad(self.hamiltonian.potential_energy(copies).sum(), copies,
                                         create_graph=True)
            rows, = torch.autograd.grad((force * basis).sum(), copies, create_graph=True)
        hess = rows.reshape(f, n, f).transpose(0, 1)                           # (n, f, f) with f = N D: row j = K e_j
        hess = self.dt ** 2 * 0.5 * (hess + hess.transpose(1, 2))
        v = p.flatten(1)
        v = v / v.norm(dim=1, keepdim=True).clamp_min(1e-8)                    # (n, f)
        proj = torch.eye(f, device=q.device) - v[:, :, None] * v[:, None, :]   # (n, f, f)
        across_motion = proj @ hess @ proj + 1e3 * v[:, :, None] * v[:, None, :]   # v's eigenvalue: 1e3, no hinge
        return F.relu(self.hill_margin - torch.linalg.eigvalsh(across_motion)).sum(1).mean()

    def velocity_momenta(self, prev: State, post: State, is_first: torch.Tensor) -> State:
        """`momentum: velocity`: the posterior's p_t is its last displacement over dt,
        p_t = (q_t - q_{t-1}) / dt, for the mean and the sample alike; the encoder gives only
        q_t. With H = |p|^2/2 + V(q) that is the canonical momentum (dq/dt = dH/dp = p), so the
        filter's (q, p) cannot be other coordinates than the prior's, and stepped momentum first
        (symplectic_euler_step) the prior's p_{t+1} is (q_{t+1} - q_t) / dt as well: the KL on q
        alone (`kl`) then scores the whole step, q_{t+1} - 2 q_t + q_{t-1} = dt^2 (-dV/dq + g a).
        At a first step (is_first, no q_{t-1}) p_t is the encoder's guess from one frame.
        prev: the state before the step (after `reset`), post: the encoder's posterior (B, N, Z)."""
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
        """KL(lhs || rhs) between diagonal Gaussians, summed over slot dims and slots -> (...).
        `momentum: velocity`: over q only, since p is a function of the q's (velocity_momenta)."""
        if self.momentum == "velocity":
            lhs, rhs = ({k: s[k][..., :self.half] for k in ("mean", "std")} for s in (lhs, rhs))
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


def across(eps: torch.Tensor, velocity: torch.Tensor) -> torch.Tensor:
    """eps with its component along velocity removed, over all slots' coordinates together:
    eps - (eps . v^) v^ with v^ = v / |v| (v = 0 leaves eps whole). (..., N, D) each."""
    v = velocity.flatten(-2)
    v = v / v.norm(dim=-1, keepdim=True).clamp_min(1e-8)
    flat = eps.flatten(-2)
    return (flat - (flat * v).sum(-1, keepdim=True) * v).reshape(eps.shape)


def _softplus_inv(x: float) -> float:
    return math.log(math.expm1(x))
