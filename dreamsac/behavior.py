"""Actor-critic learning in imagination (DreamerV3, Sec. 3).

    imagine      s_0 = posterior states of the replay batch, a_t ~ pi(a | s_t), s_{t+1} ~ prior
    returns      R_t = r_{t+1} + gamma c_{t+1} ((1 - lam) v(s_{t+1}) + lam R_{t+1}),  R_H = v(s_H)
    critic       twohot regression of sg(R_t) + regulariser toward a slow EMA critic
    actor        REINFORCE: -log pi(a_t|s_t) sg((R_t - v(s_t)) / max(1, P95 - P5)) - eta H[pi]
                 or backprop ("dynamics"): -(R_t - P5) / max(1, P95 - P5) - eta H[pi], with
                 the gradient through the reparameterised actions and the learned dynamics
    actor_grad   "reinforce" (default) as the cited DreamerV3 (2024 code, journal version) for
                 every action space; "auto" is its 2023 recipe: dynamics for continuous actions,
                 reinforce for discrete ones (`resolve_actor_grad`; docs/dreamerv3.md)

`ActorCritic` owns its actor and critic optimisers; `update(...)` is the whole behaviour step
(imagine, both losses, both clipped steps, the slow critic), called alike by the task
behaviour (agent.py) and the intrinsic one (explore/behavior.py).
"""

from __future__ import annotations

import contextlib
import copy

import torch
from torch import nn

from dreamsac.config import CHOICES
from dreamsac.errors import ConfigError, NonFiniteError
from dreamsac.nets import TanhNormal, TwoHot, activation, mlp, to_autocast_dtype, zero_init_last
from dreamsac.optim import adamw_factory, clipped_step, frozen, phase

ACTOR_GRADS = ("auto", "dynamics", "reinforce")


def resolve_actor_grad(actor_grad: str, discrete: bool = False) -> str:
    """`behavior.actor_grad` -> the estimator used: "auto" is DreamerV3 2023's
    `actor_grad_cont: backprop` / `actor_grad_disc: reinforce` (docs/dreamerv3.md)."""
    if actor_grad not in ACTOR_GRADS:
        raise ConfigError(f"unknown behavior.actor_grad '{actor_grad}'; valid: {list(ACTOR_GRADS)}")
    if actor_grad == "auto":
        return "reinforce" if discrete else "dynamics"
    return actor_grad


class Actor(nn.Module):
    """Gaussian policy over actions in [-1, 1], std in [min_std, max_std], from an MLP of
    `layers` x `units` with activation `act` (nets.ACTIVATIONS). `dist` (behavior.actor_dist):

    - "normal": DreamerV3's bounded Gaussian Normal(tanh(mu), std); samples are clipped to
      [-1, 1] where they are acted on;
    - "tanh_normal": the DreamSAC paper's tanh-Gaussian (Supp. C.2), tanh(u) with
      u ~ Normal(5 tanh(mu / 5), std) (nets.TanhNormal); the pre-squash mean is kept in
      [-5, 5] as in Dreamer v1/v2, so that tanh is never so flat that its gradient vanishes.

    Either is a distribution with event shape (A,); its `mode` is the greedy action (tanh(mu),
    tanh of the base mean for tanh_normal)."""

    DISTS = CHOICES["behavior.actor_dist"]  # the names config validates

    def __init__(self, feat: int, action: int, units: int, layers: int, min_std: float, max_std: float,
                 act: str = "silu", dist: str = "normal"):
        super().__init__()
        if dist not in self.DISTS:
            raise ConfigError(f"unknown behavior.actor_dist '{dist}'; valid: {list(self.DISTS)}")
        self.net = mlp(feat, units, max(layers, 1), 2 * action, act=activation(act))
        self.min_std, self.max_std, self.dist = min_std, max_std, dist

    def forward(self, feat: torch.Tensor) -> torch.distributions.Distribution:
        mean, std = self.net(feat).float().chunk(2, -1)            # (..., A) each
        std = (self.max_std - self.min_std) * torch.sigmoid(std + 2.0) + self.min_std
        if self.dist == "tanh_normal":
            return TanhNormal(5.0 * torch.tanh(mean / 5.0), std)
        # validate_args=False: a non-finite mean must reach the loss (and the non-finite guard),
        # not raise inside the update
        normal = torch.distributions.Normal(torch.tanh(mean), std, validate_args=False)
        return torch.distributions.Independent(normal, 1, validate_args=False)


class Critic(nn.Module):
    """State value v(s) as a twohot distribution over symlog bins; zero-initialised output.

    The DreamSAC paper's critic "outputs a scalar value estimate" (Supp. C.2): here that scalar
    is the twohot distribution's mean, DreamerV3's way of regressing it (kept as is)."""

    def __init__(self, feat: int, units: int, layers: int, bins: int, act: str = "silu"):
        super().__init__()
        self.net = zero_init_last(mlp(feat, units, max(layers, 1), bins, act=activation(act)))

    def forward(self, feat: torch.Tensor) -> TwoHot:
        return TwoHot(self.net(feat))


def lambda_return(reward: torch.Tensor, value: torch.Tensor, cont: torch.Tensor,
                  discount: float, lam: float) -> torch.Tensor:
    """TD(lambda) targets (DreamerV3, Eq. 7).

    reward (H, N) = r_1..r_H, value (H+1, N) = v_0..v_H, cont (H, N) = c_1..c_H.
    Returns (H, N) = R_0..R_{H-1}, with R_H = v_H as the bootstrap.
    """
    ret = value[-1]
    out = []
    for t in reversed(range(reward.shape[0])):
        ret = reward[t] + discount * cont[t] * ((1 - lam) * value[t + 1] + lam * ret)
        out.append(ret)
    return torch.stack(out[::-1])


class ReturnNormalizer(nn.Module):
    """EMA of the 5th and 95th return percentiles; scale = max(limit, P95 - P5) (Eq. 8)."""

    def __init__(self, decay: float = 0.99, limit: float = 1.0, lo: float = 0.05, hi: float = 0.95):
        super().__init__()
        self.decay, self.limit, self.q = decay, limit, (lo, hi)
        self.register_buffer("low", torch.zeros(()))
        self.register_buffer("high", torch.zeros(()))
        self.register_buffer("count", torch.zeros((), dtype=torch.long))

    @torch.no_grad()
    def update(self, ret: torch.Tensor) -> None:
        flat = ret.detach().float().flatten()
        if not torch.isfinite(flat).all():  # a non-finite batch (its update is skipped) must not poison the EMAs
            return
        lo, hi = torch.quantile(flat, flat.new_tensor(self.q))
        self.low.lerp_(lo, 1 - self.decay)            # EMAs start at 0, as in DreamerV3
        self.high.lerp_(hi, 1 - self.decay)
        self.count += 1

    def scale(self) -> torch.Tensor:
        return torch.clamp(self.high - self.low, min=self.limit)


class ActorCritic(nn.Module):
    """Actor, critic, slow critic, return normaliser and the two optimisers (AdamW at
    behavior.actor_lr / critic_lr), built on `device`. `behavior` is the config's `behavior`
    subtree; units, layers and bins are the model's MLP sizes. Actor and critic are MLPs of
    behavior.layers x behavior.units (0: the model's layers, units) with activation behavior.act;
    the actor's distribution is behavior.actor_dist (the paper's: 4 x 256, ELU, tanh_normal;
    Supp. C.2)."""

    def __init__(self, feat: int, action: int, behavior, units: int, layers: int, bins: int,
                 device="cpu", discrete: bool = False):
        super().__init__()
        b = self.cfg = behavior
        # every action space of this project is a continuous box: auto -> dynamics here
        self.actor_grad = resolve_actor_grad(b.actor_grad, discrete)
        units, layers = b.units or units, b.layers or layers
        self.actor = Actor(feat, action, units, layers, b.min_std, b.max_std, b.act, b.actor_dist)
        self.critic = Critic(feat, units, layers, bins, b.act)
        self.slow_critic = copy.deepcopy(self.critic).requires_grad_(False)
        self.retnorm = ReturnNormalizer(b.retnorm_decay, b.retnorm_limit, b.retnorm_lo, b.retnorm_hi)
        self.register_buffer("updates", torch.zeros((), dtype=torch.long))
        self.to(device)
        adam = adamw_factory(torch.device(device))
        self.actor_opt = adam(self.actor.parameters(), b.actor_lr, eps=b.eps, weight_decay=0.0)
        self.critic_opt = adam(self.critic.parameters(), b.critic_lr, eps=b.eps, weight_decay=0.0)

    def update(self, wm, start: dict, start_cont: torch.Tensor, reward_fn=None,
               autocast=contextlib.nullcontext) -> dict:
        """One behaviour step from `start` states (N, ...): imagine, the two losses (`loss`),
        a clipped step of each optimiser, the slow critic. Returns the metrics, with the two
        gradient norms as ac/actor_grad_norm and ac/critic_grad_norm (non-finite = skipped)."""
        with autocast(), phase("ac/imagine_loss"):
            actor_loss, critic_loss, metrics = self.loss(wm, start, start_cont, reward_fn)
        with phase("ac/backward_step"):
            metrics["ac/actor_grad_norm"] = clipped_step(self.actor_opt, actor_loss, self.actor.parameters(), self.cfg.clip)
            metrics["ac/critic_grad_norm"] = clipped_step(self.critic_opt, critic_loss, self.critic.parameters(), self.cfg.clip)
        self.update_slow_critic()
        return metrics

    def optimizers(self, prefix: str = "") -> dict[str, torch.optim.Optimizer]:
        """The two optimisers by checkpoint name: {prefix}actor_opt, {prefix}critic_opt."""
        return {f"{prefix}actor_opt": self.actor_opt, f"{prefix}critic_opt": self.critic_opt}

    def imagine(self, wm, start: dict, horizon: int) -> dict:
        """Roll the prior forward from `start` states (N, ...) with the actor.

        Returns feat (H+1, N, F), action (H, N, A), with gradients through the dynamics
        only when the resolved actor_grad is "dynamics".
        """
        grad = self.actor_grad == "dynamics"
        state = {k: v.detach() for k, v in start.items()}
        feats, actions = [wm.dynamics.feat(state)], []
        with torch.set_grad_enabled(grad and torch.is_grad_enabled()):  # REINFORCE needs no graph
            for _ in range(horizon):
                dist = self.actor(feats[-1])
                try:
                    action = dist.rsample() if grad else dist.sample()
                except RuntimeError:  # e.g. "normal expects all elements of std >= 0": NaN parameters
                    self._raise_if_diverged(feats[-1])
                    raise
                state = wm.dynamics.img_step(state, action)
                feats.append(wm.dynamics.feat(state))
                actions.append(action)
        return {"feat": torch.stack(feats), "action": torch.stack(actions)}

    def _raise_if_diverged(self, feat: torch.Tensor) -> None:
        """After sampling the actor failed: a NonFiniteError (one line, the checkpoint kept) when
        its input or its weights are non-finite, as a learning rate far too large makes them."""
        if not torch.isfinite(feat).all() or not all(torch.isfinite(p).all() for p in self.actor.parameters()):
            raise NonFiniteError("the actor's weights or its imagined inputs are non-finite: training has "
                                 "diverged (learning rates too large?); the last good checkpoint is kept, fix "
                                 "the settings and resume from it") from None

    def loss(self, wm, start: dict, start_cont: torch.Tensor, reward_fn=None):
        """Actor and critic losses on an imagined trajectory from `start` (N, ...) states.

        start_cont (N,) = 1 - is_terminal of the start states. `reward_fn(feat, action)` maps the
        imagined feat (H+1, N, F) and actions (H, N, A) to r_1..r_H (H, N); the default is the
        world model's reward head on feat[1:]; exploration swaps in intrinsic rewards.
        """
        b = self.cfg
        N = start_cont.shape[0]
        assert start_cont.shape == (N,) and all(v.shape[0] == N for v in start.values()), \
            {k: tuple(v.shape) for k, v in start.items()}
        # H and g only carry this loss's gradient to the actor: their weights need none, and
        # without it autograd keeps less of their twice-differentiated graph (optim.frozen)
        with frozen(*wm.dynamics.fp32_modules()):
            traj = self.imagine(wm, start, b.horizon)
            H = b.horizon
            assert traj["feat"].shape[:2] == (H + 1, N) and traj["action"].shape[:2] == (H, N), \
                (traj["feat"].shape, traj["action"].shape)
            if reward_fn is not None:  # intrinsic rewards read the full-precision features
                reward = reward_fn(traj["feat"], traj["action"])        # (H, N)
            # cast once for the six heads that read them (reward, continue, critic twice, slow
            # critic, actor), each of which starts with a Linear that would cast it again: the
            # same forward numbers; in backward their gradients now add up in bf16 at this cast
            feat = to_autocast_dtype(traj["feat"])                      # (H+1, N, F)
            if reward_fn is None:
                reward = wm.reward(feat[1:]).mean()                     # (H, N)
            cont = (wm.cont_logits(feat[1:]) > 0).float()              # (H, N), mode of Bernoulli
        value = self.critic(feat).mean()                                # (H+1, N)
        assert reward.shape == cont.shape == (H, N) and value.shape == (H + 1, N), (reward.shape, value.shape)
        ret = lambda_return(reward, value, cont, b.discount, b.lam)     # (H, N)
        # weight_t = prod_{i<=t} gamma c_i / gamma: trajectories past a predicted end count 0
        conts = torch.cat([start_cont[None].float(), cont], 0)          # (H+1, N)
        weight = torch.cumprod(b.discount * conts, 0).detach() / b.discount

        self.retnorm.update(ret)
        scale = self.retnorm.scale()
        adv = (ret - value[:-1]) / scale                                # (H, N)
        dist = self.actor(feat[:-1].detach())
        entropy = dist.entropy()                                        # (H, N)
        if self.actor_grad == "reinforce":
            policy_term = dist.log_prob(traj["action"].detach()) * adv.detach()
        else:  # backprop through the learned dynamics
            policy_term = (ret - self.retnorm.low) / scale
        actor_loss = -(weight[:-1] * (policy_term + b.entropy * entropy)).mean()

        sg_feat = feat[:-1].detach()
        critic_dist = self.critic(sg_feat)
        slow_mean = self.slow_critic(sg_feat).mean().detach()
        critic_loss = -(weight[:-1] * (critic_dist.log_prob(ret.detach())
                                       + b.slow_reg * critic_dist.log_prob(slow_mean))).mean()
        metrics = {
            "ac/actor_loss": actor_loss.detach(), "ac/critic_loss": critic_loss.detach(),
            "ac/entropy": entropy.mean().detach(), "ac/return": ret.mean().detach(),
            "ac/value": value.mean().detach(), "ac/imag_reward": reward.mean().detach(),
            "ac/retnorm_scale": scale.detach(), "ac/adv_abs": adv.abs().mean().detach(),
        }
        return actor_loss, critic_loss, metrics

    @torch.no_grad()
    def update_slow_critic(self) -> None:
        """slow <- (1 - f) slow + f critic, every `slow_critic_every` updates."""
        self.updates += 1
        if int(self.updates) % self.cfg.slow_critic_every == 0:
            f = self.cfg.slow_critic_fraction
            for slow, fast in zip(self.slow_critic.parameters(), self.critic.parameters()):
                slow.lerp_(fast, f)
