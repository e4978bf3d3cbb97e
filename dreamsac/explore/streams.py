"""Intrinsic reward streams: one class per reward, each trained on replay and read in imagination.

    update(batch, feat) -> (loss | None, metrics)   trains the stream's own models on a replay
                                                    batch; feat (B, T, F) posterior features, detached
    reward(feat, action) -> (r, metrics)            r_1..r_H (H, N) for an imagined trajectory,
                                                    feat (H+1, N, F), action (H, N, A); no gradient

    rnd            r~_RND: RND's error on replayed pixels, regressed by a head on the features
                   (imagination has no pixels), in units of its running std
    symmetry       (1 - w_t) r~_RND + w_t r~_sym, w_t = clip(t / T_anneal, 0, 1)    (Eq. 7, Supp. B.4),
                   r~_sym = W / s_W - lambda_s ||a_t - a_{t-1}||^2: the work term W in units of its
                   running RMS s_W (`sym_std`), then the smoothness penalty (models.SymmetryCuriosity)
    icm            ICM's forward-model error of the next latent Z_{t+1}, over its running std
    plan2explore   ensemble disagreement about Z_{t+1}, over its running std
`STREAMS` is the registry behind `explore.kind` and `dreamsac pretrain --explore` (plus
`random`, uniform actions, which has no stream). The reward models are in `models.py`.

T_anneal is `explore.t_anneal` as given. The per-task value of the paper belongs to the
environments (`envs.t_anneal_for`); the runs layer fills `explore.t_anneal: 0` ("the task's")
in with it before it builds an agent (`runs.task_config`), so nothing here knows envs. A 0 that
still arrives here (an agent built by hand) means no annealing: w_t = 1 (`anneal_weight`).
"""

from __future__ import annotations

import abc

import torch
from torch import nn

from dreamsac.errors import ConfigError
from dreamsac.explore.models import ICM, RND, Plan2Explore, RunningStd, SymmetryCuriosity, slots_from_feat
from dreamsac.nets import mlp

def anneal_weight(step: float, t_anneal: float) -> float:
    """w_t = clip(t / T_anneal, 0, 1) (Supp. B.4); T_anneal <= 0 means no annealing (w = 1)."""
    if t_anneal <= 0:
        return 1.0
    return float(min(max(step / t_anneal, 0.0), 1.0))


def combine(r_rnd: torch.Tensor, r_sym: torch.Tensor, w: float) -> torch.Tensor:
    """r_int = (1 - w) r~_RND + w r~_sym (Eq. 7 / Supp. B.4); both inputs already normalised."""
    return (1.0 - w) * r_rnd + w * r_sym


class Stream(nn.Module, abc.ABC):
    """The interface of a reward stream (module docstring). `step` holds the env steps seen,
    set by `progress` once per update (the symmetry stream's w_t reads it)."""

    def __init__(self):
        super().__init__()
        self.register_buffer("step", torch.zeros((), dtype=torch.long))

    def progress(self, env_step: int) -> None:
        self.step.fill_(env_step)

    @abc.abstractmethod
    def update(self, batch: dict, feat: torch.Tensor) -> tuple[torch.Tensor | None, dict]:
        ...

    @abc.abstractmethod
    def reward(self, feat: torch.Tensor, action: torch.Tensor) -> tuple[torch.Tensor, dict]:
        ...


class RNDStream(Stream):
    """RND on `frames` replayed images per update; imagination reads `rnd_head`, a regression
    of the normalised RND error on the features (feat -> r~_RND)."""

    def __init__(self, feat_dim: int, image_size: int, units: int, layers: int,
                 rnd_feat: int = 64, rnd_width: int = 32, frames: int = 64):
        super().__init__()
        self.frames = frames
        self.rnd = RND(image_size, feat=rnd_feat, width=rnd_width)
        self.rnd_head = mlp(feat_dim, units, max(layers, 1), 1)
        self.rnd_std = RunningStd()

    def update(self, batch: dict, feat: torch.Tensor) -> tuple[torch.Tensor, dict]:
        B, T = feat.shape[:2]
        idx = torch.randperm(B * T, device=feat.device)[: self.frames]
        frames = batch["image"].reshape(B * T, *batch["image"].shape[2:])[idx]     # (K, H, W, C)
        self.rnd.update_obs_stats(frames)
        raw = self.rnd.reward(frames)                                               # (K,)
        self.rnd_std.update(raw)
        target = self.rnd_std.normalize(raw)
        pred = self.rnd_head(feat.reshape(B * T, -1)[idx]).squeeze(-1).float()      # (K,)
        loss = self.rnd.loss(frames) + ((pred - target) ** 2).mean()
        return loss, {"explore/r_rnd_raw": raw.mean(), "explore/r_rnd_norm": target.mean()}

    @torch.no_grad()
    def reward(self, feat: torch.Tensor, action: torch.Tensor) -> tuple[torch.Tensor, dict]:
        return self.rnd_head(feat[1:]).squeeze(-1).float(), {}                   # (H, N), normalised units


class SymmetryStream(RNDStream):
    """DreamSAC's curiosity: RND annealed into r_sym (Eq. 6-7), r_sym taken with the EMA target
    H on the world model's deterministic flow `flow` (models.SymmetryCuriosity). `hamiltonian`
    is the world model's H_phi, the source of the target; it is held outside the module tree,
    so that its parameters are neither saved nor optimised here a second time."""

    def __init__(self, feat_dim: int, image_size: int, units: int, layers: int, hamiltonian: nn.Module,
                 flow, deter: int, slots: int, t_anneal: float, smooth: float = 0.01,
                 target_ema: float = 0.01, **rnd):
        super().__init__(feat_dim, image_size, units, layers, **rnd)
        self.sym = SymmetryCuriosity(hamiltonian, smooth, target_ema)
        self.sym_std = RunningStd(eps=1e-24)   # s_W; W starts ~1e-5 (g's 1e-3 init): W^2 is below the 1e-8 default eps
        self._source = (hamiltonian,)     # a tuple: nn.Module does not register what it holds
        self.flow = flow                  # Phi(Z, a) -> mean next Z
        self.deter, self.num_slots, self.t_anneal = deter, slots, t_anneal

    def update(self, batch: dict, feat: torch.Tensor) -> tuple[torch.Tensor, dict]:
        loss, metrics = super().update(batch, feat)
        self.sym.update_target(self._source[0])
        slots = slots_from_feat(feat, self.deter, self.num_slots)                  # (B, T, N, 2D)
        metrics["explore/real_abs_delta_h"] = self.sym.work(slots.transpose(0, 1).float()).mean()
        return loss, metrics

    @torch.no_grad()
    def reward(self, feat: torch.Tensor, action: torch.Tensor) -> tuple[torch.Tensor, dict]:
        r_rnd, _ = super().reward(feat, action)                                     # (H, N)
        slots = slots_from_feat(feat, self.deter, self.num_slots).float()          # (H+1, N, S, 2D)
        work = self.sym.action_work(slots[:-1], action.float(), self.flow)         # (H, N)
        self.sym_std.update(work)
        r_sym = self.sym.reward(slots, action.float(), action[0].float(), self.flow,
                                work_scale=self.sym_std.rms.float(), work=work)  # W / s_W - lambda_s ||da||^2
        w = anneal_weight(int(self.step), self.t_anneal)
        metrics = {"explore/w": w, "explore/work_raw": work.mean(), "explore/r_sym_norm": r_sym.mean(),
                   "explore/r_rnd_norm_imagined": r_rnd.mean()}
        return combine(r_rnd, r_sym, w), metrics


def real_transitions(batch: dict, feat: torch.Tensor, deter: int):
    """Replayed transitions (feat_t, a_t) -> Z_{t+1}, within episodes: (M, F), (M, A), (M, Z).
    batch["action"][:, t+1] is a_t (DreamerV3 layout)."""
    valid = ~batch["is_first"][:, 1:].reshape(-1)
    f = feat[:, :-1].reshape(-1, feat.shape[-1])[valid]
    a = batch["action"][:, 1:].reshape(-1, batch["action"].shape[-1])[valid]
    z = feat[:, 1:, deter:].reshape(-1, feat.shape[-1] - deter)[valid]
    return f, a, z


class ICMStream(Stream):
    """ICM's forward-model error of the next latent (models.ICM), over its running std."""

    def __init__(self, feat_dim: int, action_dim: int, deter: int, units: int):
        super().__init__()
        self.deter = deter
        self.icm = ICM(feat_dim, action_dim, feat_dim - deter, units)
        self.int_std = RunningStd()

    def update(self, batch: dict, feat: torch.Tensor) -> tuple[torch.Tensor, dict]:
        return self.icm.loss(*real_transitions(batch, feat, self.deter)), {}

    @torch.no_grad()
    def reward(self, feat: torch.Tensor, action: torch.Tensor) -> tuple[torch.Tensor, dict]:
        raw = self.icm.reward(feat[:-1], action, feat[1:, ..., self.deter:])       # (H, N)
        return _normalised(self.int_std, raw, "icm")


class Plan2ExploreStream(Stream):
    """Plan2Explore's ensemble disagreement about the next latent (models.Plan2Explore)."""

    def __init__(self, feat_dim: int, action_dim: int, deter: int, units: int, members: int = 5):
        super().__init__()
        self.deter = deter
        self.p2e = Plan2Explore(feat_dim, action_dim, feat_dim - deter, members, units)
        self.int_std = RunningStd()

    def update(self, batch: dict, feat: torch.Tensor) -> tuple[torch.Tensor, dict]:
        return self.p2e.loss(*real_transitions(batch, feat, self.deter)), {}

    @torch.no_grad()
    def reward(self, feat: torch.Tensor, action: torch.Tensor) -> tuple[torch.Tensor, dict]:
        return _normalised(self.int_std, self.p2e.reward(feat[:-1], action), "plan2explore")


def _normalised(std: RunningStd, raw: torch.Tensor, name: str) -> tuple[torch.Tensor, dict]:
    """Merge `raw` (H, N) into its running std; return raw / std and both means as metrics."""
    std.update(raw)
    r = std.normalize(raw)
    return r, {f"explore/r_{name}_raw": raw.mean(), f"explore/r_{name}_norm": r.mean()}


STREAMS: dict[str, type[Stream]] = {"symmetry": SymmetryStream, "rnd": RNDStream, "icm": ICMStream,
                                     "plan2explore": Plan2ExploreStream}
EXPLORATIONS = (*STREAMS, "random")   # the `explore.kind` choices besides none


def build_stream(kind: str, dynamics, action_dim: int, cfg) -> Stream | None:
    """The stream of `explore.kind` for a world model's `dynamics` (None for random)."""
    if kind not in EXPLORATIONS:
        raise ConfigError(f"unknown explore.kind '{kind}'; valid: {list(EXPLORATIONS)} (or none)")
    if kind == "random":
        return None
    e, m, feat = cfg.explore, cfg.model, dynamics.feat_dim
    if kind in ("symmetry", "rnd"):
        rnd = dict(rnd_feat=e.rnd_feat, rnd_width=e.rnd_width, frames=e.rnd_frames)
        if kind == "rnd":
            return RNDStream(feat, cfg.env.size, m.units, m.layers, **rnd)
        if dynamics.hamiltonian is None:
            raise ConfigError("explore.kind=symmetry needs a Hamiltonian: use --method dreamsac, without a "
                              "research variant that replaces H_phi by a black box")
        return SymmetryStream(feat, cfg.env.size, m.units, m.layers, dynamics.hamiltonian, dynamics.flow,
                              m.deter, cfg.dreamsac.slots, e.t_anneal,
                              e.smooth, e.target_ema, **rnd)
    if kind == "icm":
        return ICMStream(feat, action_dim, m.deter, m.units)
    return Plan2ExploreStream(feat, action_dim, m.deter, m.units, e.members)
