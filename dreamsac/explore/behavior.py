"""Intrinsic behaviour for unsupervised pretraining: one reward stream + its own actor-critic.

`explore.kind` picks the stream (paper §3.3, Supp. B.4; `streams.STREAMS`); `random` has
neither stream nor actor-critic (uniform actions). Each update trains the stream's models on the
replay batch (one Adam at explore.lr), then the intrinsic actor and critic in imagination like
the task ones (the same `ActorCritic` and its `update`), with the stream's reward in place of the
reward head's.

The intrinsic actor always learns by REINFORCE, whatever `behavior.actor_grad` says for the
task actor. Every intrinsic reward is a statistic of a separately trained model read without
gradient (RND's regressed error, the EMA target H of r_sym, ICM's and Plan2Explore's
predictors), so backprop through the dynamics would give the actor no gradient from its reward
at all: only the critic's bootstrap and the entropy would shape it. REINFORCE needs only the
reward's value (docs/exploration.md).
"""

from __future__ import annotations

import torch
from torch import nn

from dreamsac.behavior import ActorCritic
from dreamsac.config import Config
from dreamsac.explore.streams import Stream, build_stream

INTRINSIC_ACTOR_GRAD = "reinforce"   # the intrinsic rewards carry no gradient (module docstring)


class IntrinsicBehavior(nn.Module):
    """A stream (None for random) and an actor-critic (None for random)."""

    def __init__(self, stream: Stream | None, ac: ActorCritic | None, lr: float = 1e-4):
        super().__init__()
        self.stream, self.ac = stream, ac
        params = [p for p in stream.parameters() if p.requires_grad] if stream is not None else []
        self.opt = torch.optim.Adam(params, lr) if params else None
        self._register_load_state_dict_pre_hook(self._legacy_keys)

    def train_step(self, wm, data: dict, post: dict, start: dict, start_cont: torch.Tensor,
                   env_step: int) -> dict:
        """Train the stream on the replay batch, then the intrinsic actor-critic from `start`."""
        metrics: dict = {}
        if self.stream is not None:
            self.stream.progress(env_step)
            loss, metrics = self.stream.update(data, wm.dynamics.feat(post).detach())   # feat (B, T, F)
            if loss is not None:
                self.opt.zero_grad(set_to_none=True)
                if torch.isfinite(loss):  # the non-finite guard, as in optim.clipped_step
                    loss.backward()
                    self.opt.step()
                metrics["explore/model_loss"] = loss.detach()
        if self.ac is not None:
            metrics.update(self.actor_critic_step(wm, start, start_cont))
        return metrics

    def actor_critic_step(self, wm, start: dict, start_cont: torch.Tensor) -> dict:
        """One intrinsic actor-critic update from `start` states (N, ...), rewarded by the stream."""
        reward_metrics: dict = {}

        def reward(feat, action):  # (H+1, N, F), (H, N, A) -> (H, N)
            r, m = self.stream.reward(feat, action)
            reward_metrics.update(m)
            return r

        ac_metrics = self.ac.update(wm, start, start_cont, reward)
        return {**{_explore_name(k): v for k, v in ac_metrics.items()}, **reward_metrics}

    def _legacy_keys(self, state_dict, prefix, *args) -> None:
        """Checkpoints written before the reward streams existed kept the stream's modules and `step`
        on this module: explorer.rnd.* is now explorer.stream.rnd.*, and so on (`random`, which
        has no stream now, had only `step`: it is dropped)."""
        for key in [k for k in state_dict if k.startswith(prefix)]:
            rest = key[len(prefix):]
            if rest.startswith(_STREAM_KEYS):
                value = state_dict.pop(key)
                if self.stream is not None:
                    state_dict[f"{prefix}stream.{rest}"] = value

    def optimizers(self) -> dict:
        """By checkpoint name: explore_opt, explore_actor_opt, explore_critic_opt."""
        out = {"explore_opt": self.opt} if self.opt is not None else {}
        if self.ac is not None:
            out.update(self.ac.optimizers(prefix="explore_"))
        return out


def intrinsic_behavior(wm, action_dim: int, cfg, device) -> IntrinsicBehavior:
    """The intrinsic behaviour of `explore.kind` for world model `wm`, on `device`."""
    stream = build_stream(cfg.explore.kind, wm.dynamics, action_dim, cfg)
    ac = None
    if stream is not None:
        m = cfg.model
        behavior = Config({**cfg.behavior.to_dict(), "actor_grad": INTRINSIC_ACTOR_GRAD})
        ac = ActorCritic(wm.dynamics.feat_dim, action_dim, behavior, m.units, m.layers, m.bins, device)
    return IntrinsicBehavior(stream, ac, cfg.explore.lr).to(device)


def _explore_name(key: str) -> str:
    """The task behaviour's metric name -> the intrinsic one's: ac/x -> explore/ac_x, but
    ac/actor_grad_norm -> explore/actor_grad_norm (and the critic's likewise)."""
    name = key.split("/", 1)[1]
    return f"explore/{name}" if name.endswith("grad_norm") else f"explore/ac_{name}"


_STREAM_KEYS = ("rnd.", "rnd_head.", "rnd_std.", "sym.", "sym_std.", "icm.", "p2e.", "int_std.", "step")
