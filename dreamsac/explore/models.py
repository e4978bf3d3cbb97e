"""The reward models of unsupervised pre-training (paper §3.3, Supp. B.4): the
networks and statistics each intrinsic reward is computed with. Which of them an update
trains and how imagination reads them is `streams.py`; the behaviour is `behavior.py`.

DreamSAC's exploration reward anneals from a pixel novelty bonus to symmetry probing:

    r_sym,t+1 = |H_target(Z_{t+1}) - H_target(Z_t)| - lambda_s ||a_t - a_{t-1}||^2      (Eq. 6)
                taken on the deterministic flow: |H_target(Phi(Z_t, a_t)) - H_target(Phi(Z_t, 0))|
                in place of the first term (SymmetryCuriosity, docs/exploration.md)
    r~_i      = r_i / sigma_i        (each stream over its own running std, Supp. B.4)
    r_int,t   = (1 - w_t) r~_RND,t + w_t r~_sym,t                                     (Eq. 7)
    w_t       = clip(t / T_anneal, 0, 1)                                  (Supp. B.4 schedule)

plus the baselines on the same backbone: RND (Burda et al. 2018), ICM's forward-model error
(Pathak et al. 2017) and Plan2Explore's ensemble disagreement (Sekar et al. 2020).

Shapes: T time, B batch, N slots, D slot half-size (q or p, 64), A action size, F feature size,
Y target size, M ensemble members, H/W/C image height/width/channels. Every `reward` is computed
without gradient; every `loss` trains only the module's own networks (inputs are detached).
"""

from __future__ import annotations

import copy
import math

import torch
import torch.nn.functional as F
from torch import nn

from dreamsac.nets import mlp


# ----------------------------------------------------------------------------- statistics
class RunningStd(nn.Module):
    """Running mean and (population) variance of a stream with trailing shape `shape`.

    `update(x)` merges a batch over all leading dims of x with the parallel form of Welford's
    algorithm (Chan et al.), so feeding a stream in batches of any sizes gives the same result
    as one update on everything, up to rounding. Before the first update mean = 0, var = 1, so
    `normalize` and `standardize` are the identity (up to eps). Statistics are kept in float64
    buffers (saved in the state_dict); outputs have the input's dtype.

    std = sqrt(var + eps). normalize(x) = x / std (reward streams, Supp. B.4: no mean removed);
    standardize(x) = (x - mean) / std (RND's observation normalisation); rms = sqrt(var + mean^2
    + eps), the running root mean square (the unit of r_sym's work term).
    """

    def __init__(self, shape: tuple[int, ...] | int = (), eps: float = 1e-8):
        super().__init__()
        self.shape = (shape,) if isinstance(shape, int) else tuple(shape)
        self.eps = eps
        self.register_buffer("mean", torch.zeros(self.shape, dtype=torch.float64))
        self.register_buffer("var", torch.ones(self.shape, dtype=torch.float64))
        self.register_buffer("count", torch.zeros((), dtype=torch.float64))

    @torch.no_grad()
    def update(self, x: torch.Tensor) -> None:
        """Merge the samples x (..., *shape) into the running statistics."""
        x = x.detach().to(self.mean.dtype).reshape(-1, *self.shape)  # (n, *shape)
        n = x.shape[0]
        if n == 0 or not torch.isfinite(x).all():  # a non-finite batch must not poison the statistics
            return
        batch_mean = x.mean(0)
        batch_var = x.var(0, correction=0)
        total = self.count + n
        delta = batch_mean - self.mean
        m2 = self.var * self.count + batch_var * n + delta.square() * self.count * n / total
        self.mean += delta * (n / total)
        self.var.copy_(m2 / total)
        self.count.copy_(total)

    @property
    def std(self) -> torch.Tensor:
        return torch.sqrt(self.var + self.eps)  # (*shape)

    @property
    def rms(self) -> torch.Tensor:
        return torch.sqrt(self.var + self.mean.square() + self.eps)  # (*shape)

    def normalize(self, x: torch.Tensor) -> torch.Tensor:
        """x / std, x (..., *shape)."""
        return x / self.std.to(x.dtype)

    def standardize(self, x: torch.Tensor) -> torch.Tensor:
        """(x - mean) / std, x (..., *shape)."""
        return (x - self.mean.to(x.dtype)) / self.std.to(x.dtype)


# ----------------------------------------------------------------------------- symmetry
def slots_from_feat(feat: torch.Tensor, deter: int, num_slots: int) -> torch.Tensor:
    """Z from world-model features: feat (..., F) = concat(h, flat(Z)) -> Z (..., N, 2D)."""
    return feat[..., deter:].unflatten(-1, (num_slots, -1))


class SymmetryCuriosity(nn.Module):
    """Symmetry-aware curiosity r_sym (paper §3.3, Eq. 6) with an EMA target Hamiltonian.

    Eq. 6's first term is the energy the action puts into the system: along the exact flow
    of Eq. 1, dH/dt = dH/dp^T g(q) a (Supp. A), so it vanishes for a = 0. We take it on the
    world model's deterministic flow Phi (the imagination integrator's mean step), not on a
    sampled next state, and net of the step's own drift:

        W_t       = |H_target(Phi(Z_t, a_t)) - H_target(Phi(Z_t, 0))|
                  = dt |dH/dp^T g(q_t) a_t| + O(dt^2)
        r_sym,t+1 = W_t / s_W - lambda_s ||a_t - a_{t-1}||^2

    A sampled Z_{t+1} = mu + Sigma eps would add |Delta H| of the prior noise (the same for
    every action), and H_target(Phi(Z_t, 0)) - H_target(Z_t) is the integrator's and the
    EMA lag's drift; neither is work done by the action, and with both removed a zero action
    earns exactly 0.

    s_W is the running root mean square of W (the stream keeps it and passes it as
    `work_scale`): the work term is measured in units of its own size before lambda_s applies,
    so that lambda_s = `smooth` (0.01, Supp. Table 7) weighs smoothness against a unit-scale
    work term. (W >= 0, so its RMS, unlike its std, is zero only when no action does work.)
    Eq. 6 subtracts lambda_s ||Delta a||^2 from the raw |Delta H|, but H's scale is arbitrary: at g(q)'s 1e-3 initialisation W is ~1e-5, the penalty ~1e-2, and the raw
    difference pays only for constant actions (docs/exploration.md). H_target is a frozen copy
    of H_phi moved towards it by `update_target`: target <- (1 - ema) target + ema source.
    Z = [q, p] on the last axis. Only the target is a submodule (the source is passed to
    `update_target`), so H_phi's parameters are not registered twice.
    """

    def __init__(self, hamiltonian: nn.Module, smooth: float = 0.01, ema: float = 0.01):
        super().__init__()
        self.smooth, self.ema = smooth, ema
        self.target = copy.deepcopy(hamiltonian).requires_grad_(False)

    @torch.no_grad()
    def update_target(self, source: nn.Module) -> None:
        """target <- (1 - ema) target + ema source on parameters; buffers are copied."""
        params = dict(source.named_parameters())
        for name, tp in self.target.named_parameters():
            tp.copy_((1.0 - self.ema) * tp + self.ema * params[name].detach())
        buffers = dict(source.named_buffers())
        for name, tb in self.target.named_buffers():
            tb.copy_(buffers[name])

    @torch.no_grad()
    def energy(self, z: torch.Tensor) -> torch.Tensor:
        """H_target(Z): z (..., N, 2D) -> (...)."""
        lead = z.shape[:-2]
        q, p = z.reshape(-1, *z.shape[-2:]).chunk(2, dim=-1)  # (L, N, D) each
        return self.target(q, p).reshape(lead)

    def work(self, z: torch.Tensor) -> torch.Tensor:
        """|H_target(Z_{t+1}) - H_target(Z_t)| along given states: z (T+1, B, N, 2D) -> (T, B).
        (A diagnostic on replayed posteriors; the reward uses `action_work`.)"""
        energy = self.energy(z)  # (T+1, B)
        return (energy[1:] - energy[:-1]).abs()

    @torch.no_grad()
    def action_work(self, z: torch.Tensor, action: torch.Tensor, flow) -> torch.Tensor:
        """W_t = |H_target(Phi(Z_t, a_t)) - H_target(Phi(Z_t, 0))|, one time step at a time.

        z (T, B, N, 2D), action (T, B, A); flow(z (M, N, 2D), a (M, A)) -> mean next z (M, N, 2D).
        Returns (T, B).
        """
        out = []
        for z_t, a_t in zip(z, action):                     # (B, N, 2D), (B, A)
            B = z_t.shape[0]
            nxt = flow(torch.cat((z_t, z_t)), torch.cat((a_t, torch.zeros_like(a_t))))   # (2B, N, 2D)
            energy = self.energy(nxt)                       # (2B,)
            out.append((energy[:B] - energy[B:]).abs())
        return torch.stack(out)

    @torch.no_grad()
    def reward(self, z: torch.Tensor, action: torch.Tensor, prev_action: torch.Tensor, flow,
               work_scale: torch.Tensor | float = 1.0, work: torch.Tensor | None = None) -> torch.Tensor:
        """r_sym,t+1 for t = 0..T-1 (Eq. 6 on the deterministic flow), no gradient.

        z (T+1, B, N, 2D) latent slots along a trajectory (the last one is not needed);
        action (T, B, A), a_t taken from Z_t; prev_action (B, A) the action a_{-1} before the
        first step; flow as in `action_work`; work_scale s_W, the unit of the work term;
        work: W (T, B) if already computed. Returns (T, B).
        """
        prev = torch.cat((prev_action.unsqueeze(0), action[:-1]), dim=0)  # (T, B, A)
        penalty = (action - prev).square().sum(-1)  # (T, B)
        if work is None:
            work = self.action_work(z[: action.shape[0]], action, flow)    # (T, B)
        return work / work_scale - self.smooth * penalty


# ----------------------------------------------------------------------------- RND
def conv_trunk(channels: int, width: int, stages: int) -> nn.Sequential:
    """`stages` x (4x4 stride-2 conv, LeakyReLU), channels width x (1, 2, 4, ...), then flatten."""
    layers: list[nn.Module] = []
    inp = channels
    for i in range(stages):
        out = width * 2**i
        layers += [nn.Conv2d(inp, out, 4, 2, 1), nn.LeakyReLU()]
        inp = out
    return nn.Sequential(*layers, nn.Flatten())


def orthogonal_init(module: nn.Module, gain: float = math.sqrt(2)) -> nn.Module:
    """Orthogonal weights and zero biases for every conv / linear layer (as in Burda et al.)."""
    for m in module.modules():
        if isinstance(m, (nn.Conv2d, nn.Linear)):
            nn.init.orthogonal_(m.weight, gain)
            nn.init.zeros_(m.bias)
    return module


class RND(nn.Module):
    """Random network distillation on pixels (Burda et al. 2018), the novelty bonus r_RND (§3.3).

    A fixed random conv network f (target, never trained) and a trained conv predictor f^ map
    the normalised image to `feat` features; r_RND(x) = mean_k (f^(x) - f(x))_k^2. Images are
    scaled to [0, 1], standardised per pixel by a RunningStd over images (fed by
    `update_obs_stats`, e.g. first with random-policy frames) and clipped to +-`clip`.
    The predictor has an extra hidden layer of `feat` units on top of the trunk (more capacity
    than the target, as in Burda et al.). Images uint8 (..., size, size, channels).
    """

    def __init__(self, size: int = 64, channels: int = 3, feat: int = 64, width: int = 32,
                 clip: float = 5.0, stages: int = 3):
        super().__init__()
        self.clip = clip
        flat = width * 2 ** (stages - 1) * (size // 2**stages) ** 2
        self.target = orthogonal_init(nn.Sequential(conv_trunk(channels, width, stages), nn.Linear(flat, feat)))
        self.target.requires_grad_(False)
        self.predictor = orthogonal_init(nn.Sequential(
            conv_trunk(channels, width, stages), nn.Linear(flat, feat), nn.ReLU(), nn.Linear(feat, feat)
        ))
        self.obs_stats = RunningStd((size, size, channels))

    @staticmethod
    def _scale(images: torch.Tensor) -> torch.Tensor:
        return images.float() / 255.0  # (..., H, W, C) in [0, 1]

    def update_obs_stats(self, images: torch.Tensor) -> None:
        """Merge images (..., H, W, C) uint8 into the per-pixel observation statistics."""
        self.obs_stats.update(self._scale(images))

    def _normalize(self, images: torch.Tensor) -> torch.Tensor:
        """(..., H, W, C) uint8 -> (L, C, H, W) standardised and clipped, L = prod(...)."""
        x = self.obs_stats.standardize(self._scale(images)).clamp(-self.clip, self.clip)
        return x.reshape(-1, *x.shape[-3:]).permute(0, 3, 1, 2)

    def _error(self, images: torch.Tensor) -> torch.Tensor:
        x = self._normalize(images)  # (L, C, H, W)
        with torch.no_grad():
            target = self.target(x)  # (L, feat)
        return (self.predictor(x) - target).square().mean(-1).reshape(images.shape[:-3])  # (...)

    @torch.no_grad()
    def reward(self, images: torch.Tensor) -> torch.Tensor:
        """r_RND: images (..., H, W, C) uint8 -> (...) prediction error, no gradient."""
        return self._error(images)

    def loss(self, images: torch.Tensor) -> torch.Tensor:
        """Distillation loss, a scalar; gradients reach the predictor only."""
        return self._error(images).mean()


# ----------------------------------------------------------------------------- ICM
class ICM(nn.Module):
    """ICM's forward-model curiosity (Pathak et al. 2017) on world-model latents (a baseline of the paper).

    A `layers`-deep MLP f(feat_t, a_t) predicts target_{t+1} (e.g. the next step's flat Z);
    r_ICM = mean_k (f(feat_t, a_t) - target_{t+1})_k^2. The inverse model is left out: the
    features already come from the world model. feat (..., F), action (..., A), target (..., Y).
    """

    def __init__(self, feat_dim: int, action_dim: int, target_dim: int, units: int = 256, layers: int = 2):
        super().__init__()
        self.net = mlp(feat_dim + action_dim, units, layers, target_dim)

    def forward(self, feat: torch.Tensor, action: torch.Tensor) -> torch.Tensor:
        return self.net(torch.cat((feat, action), dim=-1))  # (..., Y)

    def _error(self, feat: torch.Tensor, action: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
        pred = self(feat.detach(), action.detach())
        return (pred - target.detach()).square().mean(-1)  # (...)

    def loss(self, feat: torch.Tensor, action: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
        """Forward-model MSE, a scalar; inputs and target are detached."""
        return self._error(feat, action, target).mean()

    @torch.no_grad()
    def reward(self, feat: torch.Tensor, action: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
        """Per-sample squared prediction error averaged over target dims: (...)."""
        return self._error(feat, action, target)


# ----------------------------------------------------------------------------- Plan2Explore
class EnsembleLinear(nn.Module):
    """M independent linear maps applied in one batched matmul: (M, L, in) -> (M, L, out).

    Weight (M, in, out) and bias (M, 1, out), each member initialised like nn.Linear.
    """

    def __init__(self, members: int, inp: int, out: int):
        super().__init__()
        bound = 1.0 / math.sqrt(inp)
        self.weight = nn.Parameter(torch.empty(members, inp, out).uniform_(-bound, bound))
        self.bias = nn.Parameter(torch.empty(members, 1, out).uniform_(-bound, bound))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return torch.baddbmm(self.bias, x, self.weight)  # (M, L, out)


class EnsembleLayerNorm(nn.Module):
    """LayerNorm over the last axis with a separate affine per member: (M, L, d) -> (M, L, d)."""

    def __init__(self, members: int, dim: int, eps: float = 1e-5):
        super().__init__()
        self.eps = eps
        self.weight = nn.Parameter(torch.ones(members, 1, dim))
        self.bias = nn.Parameter(torch.zeros(members, 1, dim))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return F.layer_norm(x, x.shape[-1:], eps=self.eps) * self.weight + self.bias


class Plan2Explore(nn.Module):
    """Plan2Explore (Sekar et al. 2020): disagreement of an ensemble of one-step predictors.

    `members` MLPs (`layers` x (Linear, LayerNorm, SiLU), then Linear), vectorised over members,
    each predict target_{t+1} from (feat_t, a_t) from their own initialisation;
    r_P2E = mean_k Var_m[pred_m,k] (population variance across members).
    feat (..., F), action (..., A), target (..., Y).
    """

    def __init__(self, feat_dim: int, action_dim: int, target_dim: int, members: int = 5,
                 units: int = 256, layers: int = 2):
        super().__init__()
        self.members = members
        mods: list[nn.Module] = []
        inp = feat_dim + action_dim
        for _ in range(layers):
            mods += [EnsembleLinear(members, inp, units), EnsembleLayerNorm(members, units), nn.SiLU()]
            inp = units
        self.net = nn.Sequential(*mods, EnsembleLinear(members, inp, target_dim))

    def forward(self, feat: torch.Tensor, action: torch.Tensor) -> torch.Tensor:
        """Every member's prediction: (..., F), (..., A) -> (M, ..., Y)."""
        x = torch.cat((feat, action), dim=-1)  # (..., F + A)
        lead = x.shape[:-1]
        x = x.reshape(1, -1, x.shape[-1]).expand(self.members, -1, -1)  # (M, L, F + A)
        return self.net(x).reshape(self.members, *lead, -1)  # (M, ..., Y)

    def loss(self, feat: torch.Tensor, action: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
        """Sum over members of each member's MSE on the same data (inputs detached), a scalar."""
        pred = self(feat.detach(), action.detach())  # (M, ..., Y)
        err = (pred - target.detach().unsqueeze(0)).square()
        return err.reshape(self.members, -1).mean(-1).sum()

    @torch.no_grad()
    def reward(self, feat: torch.Tensor, action: torch.Tensor) -> torch.Tensor:
        """Ensemble disagreement: variance across members averaged over target dims, (...)."""
        return self(feat, action).var(0, correction=0).mean(-1)
