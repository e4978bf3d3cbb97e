"""One agent = world model + actor-critic + their optimisers. Methods differ by configuration.

`train_step(batch)` is the whole update, every loss in one place:
    1. world model   L = L_pred + 0.5 L_dyn + 0.1 L_rep          (world_model/model.py)
    2. actor, critic on imagined trajectories from the posteriors  (behavior.py)
"""

from __future__ import annotations

import contextlib
import warnings

import numpy as np
import torch
from torch import nn

from dreamsac.behavior import ActorCritic
from dreamsac.config import DEVICE_FORMS, DEVICE_TEXT
from dreamsac.errors import ConfigError
from dreamsac.explore import intrinsic_behavior
from dreamsac.optim import adamw_factory, clipped_step, phase
from dreamsac.errors import NonFiniteError
from dreamsac.research import build_world_model
from dreamsac.world_model.model import METHODS
from dreamsac.world_model.ssm import group_of


def obs_shapes(space) -> dict[str, tuple]:
    """gymnasium Dict space -> {key: shape}."""
    return {k: tuple(s.shape) for k, s in space.spaces.items()}


def resolve_device(name: str) -> torch.device:
    """`device` -> a torch.device: auto is cuda where a CUDA GPU is usable, else cpu. Any other
    name must be one of config.DEVICE_FORMS and exist on this machine: one ConfigError line
    otherwise (the CLI checks it before a run directory is touched)."""
    if name == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    if not (isinstance(name, str) and DEVICE_FORMS.fullmatch(name)):
        raise ConfigError(f"'device' must be {DEVICE_TEXT}, got {name!r}; set it with --device or --set device=...")
    device = torch.device(name)
    fix = "use --device cpu or auto (--set device=cpu on --resume)"
    if device.type == "cuda":
        count = torch.cuda.device_count() if torch.cuda.is_available() else 0
        if count == 0:
            why = "this torch is a CPU-only build" if torch.version.cuda is None else "no usable CUDA GPU or driver"
            raise ConfigError(f"device {name!r} is not available on this machine ({why}: "
                              f"torch.cuda.is_available() is False); {fix}")
        if device.index is not None and device.index >= count:
            raise ConfigError(f"device {name!r} does not exist: this machine has {count} CUDA GPU"
                              f"{'s' if count > 1 else ''} (cuda:0 to cuda:{count - 1}); pick one of them or {fix}")
    if device.type == "mps" and not torch.backends.mps.is_available():
        raise ConfigError(f"device {name!r} is not available on this machine (torch.backends.mps.is_available() "
                          f"is False: MPS needs Apple silicon and a torch built with it); {fix}")
    return device


def cpu_has_fast_bf16() -> bool:
    """True on a CPU with native bf16 matmuls: AMX tiles, or AVX-512 BF16 (VDPBF16PS). Without
    either, oneDNN emulates bf16 and autocast is several times slower than fp32 (docs/performance.md). torch's checks are private, hence the fallbacks."""
    return any(getattr(torch.cpu, name, lambda: False)()
               for name in ("_is_amx_tile_supported", "_is_avx512_bf16_supported"))


def resolve_precision(name: str, device: torch.device) -> str:
    """`precision` -> float32 | bfloat16. "auto" is bfloat16 where its matmuls are fast: a CUDA
    GPU with bf16 support, or a CPU with AMX or AVX-512 BF16 (`cpu_has_fast_bf16`;
    docs/performance.md: 2.1x faster than fp32 at the dreamerv3-torch size on AMX, 1.2–1.8x at
    the probe preset on AVX-512 BF16, but slower at the tiny preset on AMX, whose ops are too small)."""
    if name != "auto":
        if name == "bfloat16" and device.type == "cpu" and not cpu_has_fast_bf16():
            warnings.warn("precision=bfloat16 on a CPU without AMX or AVX-512 BF16 emulates bf16, several times "
                          "slower than float32 (docs/performance.md); set precision=auto to pick "
                          "the fast one", stacklevel=2)
        return name
    if device.type == "cuda":  # native bf16 from Ampere (compute capability 8) on; older cards emulate it
        return "bfloat16" if torch.cuda.get_device_properties(device).major >= 8 else "float32"
    return "bfloat16" if device.type == "cpu" and cpu_has_fast_bf16() else "float32"


class WorldModelLearner(nn.Module):
    """A world model and its optimiser: what `dreamsac fit` trains, and the first half of an
    `Agent`. `wm` is cfg's world model (`research.build_world_model`), `wm_opt` its AdamW on
    `wm_param_groups`; the state_dict is the `wm.*` keys, so a fit's checkpoint loads wherever an
    agent's world model does (evaluate, fit --from, finetune --from)."""

    def __init__(self, obs_space: dict[str, tuple], action_dim: int, cfg, device="cpu"):
        super().__init__()
        if cfg.method not in METHODS:
            raise ConfigError(f"unknown method '{cfg.method}'; valid methods: {list(METHODS)}")
        self.cfg, self.action_dim = cfg, action_dim
        self.device = torch.device(device)
        self.precision = resolve_precision(cfg.precision, self.device)  # float32 | bfloat16
        self.wm = build_world_model(obs_space, action_dim, cfg)
        self.build_behavior(obs_space, action_dim, cfg)
        self.to(self.device)
        m = cfg.model
        self.wm_opt = adamw_factory(self.device)(wm_param_groups(self.wm, cfg), m.lr, eps=m.eps,
                                                 weight_decay=m.weight_decay)

    def build_behavior(self, obs_space: dict[str, tuple], action_dim: int, cfg) -> None:
        """What learns on top of the world model: nothing here (the Agent's actor-critic)."""

    def optimizers(self) -> dict[str, torch.optim.Optimizer]:
        """Every optimiser by name (checkpointed together)."""
        return {"wm_opt": self.wm_opt}

    def autocast(self):
        if self.precision == "bfloat16":
            return torch.autocast(self.device.type, dtype=torch.bfloat16)
        return contextlib.nullcontext()

    def to_torch(self, data: dict[str, np.ndarray], pin: bool = False) -> dict[str, torch.Tensor]:
        """numpy arrays -> tensors on the device; pin=True (training batches) stages them in
        page-locked memory on CUDA so the copy can overlap compute."""
        out = {}
        for k, v in data.items():
            t = torch.as_tensor(v)
            if t.dtype == torch.float64:
                t = t.float()
            if pin and self.device.type == "cuda":
                t = t.pin_memory()
            out[k] = t.to(self.device, non_blocking=True)
        return out

    def world_model_step(self, data: dict[str, torch.Tensor]) -> tuple[dict | None, dict]:
        """One world-model update on a (B, T) batch of tensors: (posterior states, metrics).

        Non-finite guard: a non-finite loss steps nothing and moves no running statistic, and
        the posterior comes back as None; the trainer counts such updates and stops the run
        after train.max_nonfinite in a row.
        """
        with self.autocast(), phase("wm/forward"):
            wm_loss, post, metrics = self.wm.loss(data)
        if not torch.isfinite(wm_loss):
            return None, {"wm/loss": wm_loss.detach(), "train/nonfinite": torch.tensor(1.0),
                          "train/skipped_steps": torch.tensor(1.0)}
        with phase("wm/backward_step"):
            metrics["wm/grad_norm"] = clipped_step(self.wm_opt, wm_loss, self.wm.parameters(), self.cfg.model.clip)
        return post, metrics


class Agent(WorldModelLearner):
    """The world model, the task actor-critic and, while pretraining, the explorer."""

    def build_behavior(self, obs_space: dict[str, tuple], action_dim: int, cfg) -> None:
        m, b = cfg.model, cfg.behavior
        self.ac = ActorCritic(self.wm.dynamics.feat_dim, action_dim, b, m.units, m.layers, m.bins, self.device)
        self.updates = 0  # updates of this process (not checkpointed): paces occasional metrics
        # unsupervised pretraining (dreamsac pretrain): a reward stream and its own actor-critic
        self.explorer = intrinsic_behavior(self.wm, action_dim, cfg, self.device) if cfg.explore.kind != "none" else None

    def optimizers(self) -> dict[str, torch.optim.Optimizer]:
        out = {**super().optimizers(), **self.ac.optimizers()}
        if self.explorer is not None:
            out.update(self.explorer.optimizers())
        return out

    @property
    def random_behavior(self) -> bool:
        """explore.kind=random: the behaviour policy is uniform noise throughout."""
        return self.cfg.explore.kind == "random"

    # ------------------------------------------------------------------ update
    def train_step(self, batch: dict[str, np.ndarray], env_step: int = 0) -> dict[str, float]:
        """One update of world model, actor and critic on a (B, T) replay batch.

        When pretraining (explore.kind != none) the intrinsic behaviour is trained instead of
        the task actor-critic (unless explore.train_task_actor); `env_step` drives w_t.
        """
        data = self.to_torch(batch, pin=True)
        post, metrics = self.world_model_step(data)
        if post is None:  # skipped: nothing else trains on a non-finite world-model loss
            self.updates += 1
            return {k: float(v) for k, v in metrics.items()}

        # Imagination starts from every posterior state of the batch: N = B * T (the frames of the
        # batch the world model's states are of, `WorldModel.state_frames`: all of them but with
        # an objective that infers only some)
        data = {k: v[:, self.wm.state_frames(data["action"].shape[1])] for k, v in data.items()}
        start = {k: v.detach().reshape(-1, *v.shape[2:]) for k, v in post.items()}
        start_cont = 1.0 - data["is_terminal"].reshape(-1).float()
        if self.explorer is not None:
            with self.autocast():
                metrics.update(self.explorer.train_step(self.wm, data, post, start, start_cont, env_step))
        if self.explorer is None or self.cfg.explore.train_task_actor:
            metrics.update(self.ac.update(self.wm, start, start_cont, autocast=self.autocast))
        self.updates += 1
        every = self.cfg.dreamsac.energy_metrics_every or 1
        if self.wm.dynamics.hamiltonian is not None and (self.updates - 1) % every == 0:
            with phase("dyn/energy_metrics"):
                metrics.update(self.wm.dynamics.energy_metrics(start, self.behavior_actor))  # |dH|, drift
        skipped = sum(int(not torch.isfinite(v)) for k, v in metrics.items() if k.endswith("grad_norm"))
        metrics["train/skipped_steps"] = float(skipped)
        metrics["train/nonfinite"] = float(skipped > 0)
        return {k: float(v) for k, v in metrics.items()}

    # ------------------------------------------------------------------ acting
    @property
    def behavior_actor(self) -> nn.Module:
        """The actor that acts: the intrinsic one while pretraining, else the task actor."""
        if self.explorer is not None and self.explorer.ac is not None:
            return self.explorer.ac.actor
        return self.ac.actor

    def initial_policy_state(self, n: int):
        latent = self.wm.dynamics.initial(n)
        return {k: v.detach() for k, v in latent.items()}, torch.zeros(n, self.action_dim, device=self.device)

    @torch.no_grad()
    def policy(self, obs: dict[str, np.ndarray], state, explore: bool = True):
        """obs (N, ...) with `is_first` (N,) -> actions (N, A) in [-1, 1], new state."""
        latent, prev_action = state
        data = self.to_torch({k: v for k, v in obs.items() if k in self.wm.vector_keys + ["image"]})
        is_first = torch.as_tensor(obs["is_first"], device=self.device).bool()
        with self.autocast():
            embed = self.wm.embed({k: v[:, None] for k, v in data.items()})[:, 0]
            if not torch.isfinite(embed).all():  # diverged weights: stop clearly, keep the last checkpoint
                raise NonFiniteError("the world model's encoder gives non-finite outputs while acting: the "
                                     "weights have diverged (learning rates too large?); the last good "
                                     "checkpoint is kept, fix the settings and resume from it")
            latent, _ = self.wm.dynamics.obs_step(latent, prev_action, embed, is_first)
            dist = self.behavior_actor(self.wm.dynamics.feat(latent))
            action = dist.sample() if explore else dist.mode  # greedy: tanh(mu) (behavior.Actor)
        action = action.float().clamp(-1, 1)
        return action.cpu().numpy(), (latent, action)


def wm_param_groups(wm: nn.Module, cfg, plan: dict[str, float | None] | None = None) -> list[dict]:
    """The world model's optimiser groups, for training and adaptation alike.

    Training (plan None): one group at model.lr, plus `model.group_lr`'s own rates where they
    are > 0: `prior_std` for the prior std Sigma_phi alone, `dynamics` for the prior's dynamics
    (H_phi and g(q), a black box, or the RSSM prior: the "dynamics" group of `param_groups()`).
    Adam moves a parameter by about its lr per update, so a softplus Sigma_phi takes thousands of
    updates at lr 3e-4 to shrink from 1.0, and V(q) as slowly grows the curvature of a restoring
    force; a group of their own lets them move at their own pace (not in the paper).
    Adaptation (plan: adaptation group -> lr, None = frozen; adaptation.plan): one group per
    adaptation group at the plan's rate, frozen groups left out; where the plan gives model.lr,
    model.group_lr's rates still hold for their parameters."""
    m = cfg.model
    std_lr, dyn_lr = m.group_lr.prior_std, m.group_lr.dynamics
    dynamics = tuple("dynamics." + k for k in wm.dynamics.param_groups()["dynamics"])

    def own_rate(name: str) -> tuple[str, float] | None:  # model.group_lr's groups
        if std_lr and name == "dynamics.prior_std_raw":
            return "prior_std", std_lr
        if dyn_lr and name.startswith(dynamics):
            return "dynamics_lr", dyn_lr
        return None

    if plan is None:
        rest, std, dyn = [], [], []
        for n, p in wm.named_parameters():
            special = own_rate(n)
            (rest if special is None else std if special[0] == "prior_std" else dyn).append(p)
        return [{"params": rest}] + ([{"params": std, "lr": std_lr}] if std else []) + \
            ([{"params": dyn, "lr": dyn_lr}] if dyn else [])
    groups: dict[tuple[str, float], list] = {}
    prefixes = wm.param_groups()
    for n, p in wm.named_parameters():
        group = group_of(n, prefixes)
        lr = plan[group]
        if lr is None:
            continue
        special = own_rate(n) if lr == m.lr else None
        key = (f"{group}/{special[0]}", special[1]) if special else (group, lr)
        groups.setdefault(key, []).append(p)
    return [{"params": ps, "lr": lr, "name": name} for (name, lr), ps in groups.items()]
