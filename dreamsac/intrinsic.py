"""Intrinsic behaviour for unsupervised pretraining: reward streams + their own actor-critic.

`explore.kind` picks the stream (paper §3.3, Supp. B.4; SPEC §4):
    symmetry       r_int = (1 - w_t) r~_RND + w_t r~_sym,  w_t = clip(t / T_anneal, 0, 1)
    rnd            r_int = r~_RND
    icm            forward-model error of the next latent        (same latent features)
    plan2explore   ensemble disagreement about the next latent   (same latent features)
    random         uniform actions; no intrinsic actor-critic
Where each is computed: r_sym with H_target on the world model's mean step Phi(Z_t, a_t)
against Phi(Z_t, 0) from each imagined latent; RND needs pixels, so
its (normalised) values on replayed frames are regressed by a head on the features and that
head is what imagination reads; ICM and Plan2Explore models are trained on real transitions
(feat_t, a_t) -> Z_{t+1} and evaluated on imagined ones. Every stream is divided by its own
running standard deviation. The intrinsic actor and critic learn in imagination exactly like
the task ones (same `ActorCritic` class and losses).
"""

from __future__ import annotations

import torch
from torch import nn

from dreamsac.behavior import ActorCritic
from dreamsac.exploration import (ICM, RND, EXPLORATIONS, Plan2Explore, RunningStd, SymmetryCuriosity,
                                  anneal_weight, combine, t_anneal_for)
from dreamsac.nets import mlp


class IntrinsicBehavior(nn.Module):
    def __init__(self, wm, action_dim: int, cfg):
        super().__init__()
        e = cfg.explore
        if e.kind not in EXPLORATIONS:
            raise ValueError(f"unknown explore.kind '{e.kind}'; valid: {list(EXPLORATIONS)} (or none)")
        if e.kind == "symmetry" and getattr(wm.dynamics, "hamiltonian", None) is None:
            raise ValueError("explore.kind=symmetry needs a Hamiltonian: use --method dreamsac "
                             "with dreamsac.dynamics=hamiltonian")
        self.kind, self.cfg = e.kind, e
        self.t_anneal = e.t_anneal or t_anneal_for(cfg.env.name)
        feat, m = wm.dynamics.feat_dim, cfg.model
        self.deter = m.deter
        self.latent_dim = feat - m.deter                               # flat Z (or flat stoch)
        params = []
        if e.kind in ("symmetry", "rnd"):
            self.rnd = RND(cfg.env.size, feat=e.rnd_feat, width=e.rnd_width)
            self.rnd_head = mlp(feat, m.units, max(m.layers, 1), 1)    # feat -> r~_RND
            self.rnd_std = RunningStd()
            params += [*self.rnd.predictor.parameters(), *self.rnd_head.parameters()]
        if e.kind == "symmetry":
            self.sym = SymmetryCuriosity(wm.dynamics.hamiltonian, e.smooth, e.target_ema)
            self.flow = wm.dynamics.flow      # Phi(Z, a): r_sym is taken on the deterministic flow
            self.sym_std = RunningStd()
            self.slot_shape = (cfg.dreamsac.slots, 2 * cfg.dreamsac.coord_dim)
        if e.kind == "icm":
            self.icm = ICM(feat, action_dim, self.latent_dim, m.units)
            params += list(self.icm.parameters())
        if e.kind == "plan2explore":
            self.p2e = Plan2Explore(feat, action_dim, self.latent_dim, e.members, m.units)
            params += list(self.p2e.parameters())
        if e.kind in ("icm", "plan2explore"):
            self.int_std = RunningStd()
        self.opt = torch.optim.Adam(params, e.lr) if params else None
        self.ac = ActorCritic(feat, action_dim, cfg) if e.kind != "random" else None
        self.register_buffer("step", torch.zeros((), dtype=torch.long))  # env steps, for w_t

    # ------------------------------------------------------------------ reward streams
    def slots(self, feat: torch.Tensor) -> torch.Tensor:
        """(..., F) features -> (..., N, 2D) slots Z."""
        return feat[..., self.deter:].reshape(*feat.shape[:-1], *self.slot_shape)

    def reward(self, feat: torch.Tensor, action: torch.Tensor) -> torch.Tensor:
        """Imagined feat (H+1, N, F), actions (H, N, A) -> r_int (H, N)."""
        with torch.no_grad():
            if self.kind in ("symmetry", "rnd"):
                r = self.rnd_head(feat[1:]).squeeze(-1).float()      # already in normalised units
                if self.kind == "symmetry":
                    raw = self.sym.reward(self.slots(feat).float(), action.float(), action[0].float(), self.flow)
                    self.sym_std.update(raw)
                    w = anneal_weight(int(self.step), self.t_anneal)
                    self._last = {"explore/w": w, "explore/r_sym_raw": raw.mean(),
                                  "explore/r_sym_norm": self.sym_std.normalize(raw).mean(),
                                  "explore/r_rnd_norm_imagined": r.mean()}
                    r = combine(r, self.sym_std.normalize(raw), w)
                return r
            if self.kind == "icm":
                raw = self.icm.reward(feat[:-1], action, feat[1:, ..., self.deter:])
            else:
                raw = self.p2e.reward(feat[:-1], action)
            self.int_std.update(raw)
            self._last = {f"explore/r_{self.kind}_raw": raw.mean(),
                          f"explore/r_{self.kind}_norm": self.int_std.normalize(raw).mean()}
            return self.int_std.normalize(raw)

    # ------------------------------------------------------------------ update
    def train_step(self, wm, data: dict, post: dict, start: dict, start_cont: torch.Tensor,
                   env_step: int) -> dict:
        """Train the stream models on the replay batch, then the intrinsic actor-critic."""
        self.step.fill_(env_step)
        metrics: dict = {}
        feat = wm.dynamics.feat(post).detach()                          # (B, T, F)
        losses = []
        if self.kind in ("symmetry", "rnd"):
            B, T = feat.shape[:2]
            idx = torch.randperm(B * T, device=feat.device)[: self.cfg.rnd_frames]
            frames = data["image"].reshape(B * T, *data["image"].shape[2:])[idx]
            self.rnd.update_obs_stats(frames)
            raw = self.rnd.reward(frames)                               # (K,)
            self.rnd_std.update(raw)
            target = self.rnd_std.normalize(raw)
            pred = self.rnd_head(feat.reshape(B * T, -1)[idx]).squeeze(-1).float()
            losses += [self.rnd.loss(frames), ((pred - target) ** 2).mean()]
            metrics.update({"explore/r_rnd_raw": raw.mean(), "explore/r_rnd_norm": target.mean()})
        if self.kind == "symmetry":
            self.sym.update_target(wm.dynamics.hamiltonian)
            work = self.sym.work(self.slots(feat).transpose(0, 1).float())   # (T-1, B) real data
            metrics["explore/real_abs_delta_h"] = work.mean()
        if self.kind in ("icm", "plan2explore"):
            # transitions (s_t, a_t) -> Z_{t+1}; data["action"][:, t+1] is a_t (DreamerV3 layout)
            valid = ~data["is_first"][:, 1:].reshape(-1)
            f = feat[:, :-1].reshape(-1, feat.shape[-1])[valid]
            a = data["action"][:, 1:].reshape(-1, data["action"].shape[-1])[valid]
            z = feat[:, 1:, self.deter:].reshape(-1, self.latent_dim)[valid]
            model = self.icm if self.kind == "icm" else self.p2e
            losses.append(model.loss(f, a, z))
        if losses:
            loss = sum(losses)
            self.opt.zero_grad(set_to_none=True)
            if torch.isfinite(loss):  # the non-finite guard, as in agent._step
                loss.backward()
                self.opt.step()
            metrics["explore/model_loss"] = loss.detach()
        if self.ac is not None:
            from dreamsac.agent import _step

            actor_loss, critic_loss, ac_metrics = self.ac.loss(wm, start, start_cont, self.reward)
            metrics["explore/actor_grad_norm"] = _step(self.actor_opt, actor_loss, self.ac.actor.parameters(), self.ac.cfg.clip)
            metrics["explore/critic_grad_norm"] = _step(self.critic_opt, critic_loss, self.ac.critic.parameters(), self.ac.cfg.clip)
            self.ac.update_slow_critic()
            metrics.update({k.replace("ac/", "explore/ac_"): v for k, v in ac_metrics.items()})
            metrics.update(getattr(self, "_last", {}))
        return metrics

    def make_optimizers(self, cfg) -> None:
        """Intrinsic actor and critic optimisers, like the task ones (called once on device)."""
        if self.ac is not None:
            from dreamsac.agent import adamw_factory

            b = cfg.behavior
            adam = adamw_factory(next(self.ac.parameters()).device)
            self.actor_opt = adam(self.ac.actor.parameters(), b.actor_lr, eps=b.eps, weight_decay=0.0)
            self.critic_opt = adam(self.ac.critic.parameters(), b.critic_lr, eps=b.eps, weight_decay=0.0)

    def optimizers(self) -> dict:
        out = {"explore_opt": self.opt} if self.opt is not None else {}
        if self.ac is not None:
            out.update({"explore_actor_opt": self.actor_opt, "explore_critic_opt": self.critic_opt})
        return out
