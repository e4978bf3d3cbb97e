"""System identification: the world-model objective of the field's Hamiltonian models from
pixels (HGN, Toth et al. 2020; HGN++, Botev et al. 2021), as a research variant of DreamSAC's
world model (not in the paper; docs/research.md).

    infer     Z_{C-1} from the first C frames of a chunk: the slot filter over them (`filter`),
              or the C frames stacked along channels into one Gaussian (`stacked`, HGN's)
    integrate Z_{t+1} = integrator(H_phi, g, Z_t, a_t) open loop for the next `horizon` steps,
              with the recorded actions (mode transitions; leapfrog by default, as HGN trains)
    decode    every frame from the slots alone: q (`decode: q`, HGN's) or q and p (`qp`)
    loss      L = sum_t ||decode(Z_t) - x_t||^2 (+ reward and continue, summed alike)
                  + kl_scale * KL on the inferred initial state only

The KL of `filter` is the filter's own over the C context frames (its priors: N(z_0, Sigma_0)
at the first, H's one-step prior after it), of `stacked` KL(q(Z_{C-1} | x_{0:C}) || N(0, I)),
HGN's. Unlike the paper's filter objective, H_phi is fitted over the horizon it is scored on:
a one-step filter objective is what the probe study found cannot train H. Shapes: B batch,
C context, K horizon, W = C + K the window, N slots, Z = 2 D slot size.
"""

from __future__ import annotations

import torch
from torch import nn

from dreamsac.errors import ConfigError
from dreamsac.nets import ConvEncoder, mlp
from dreamsac.research.registry import variant
from dreamsac.world_model.hssm import diagonal_kl
from dreamsac.world_model.model import WorldModel
from dreamsac.world_model.ssm import State


class StackedFrameEncoder(nn.Module):
    """HGN's initial-state encoder: C frames stacked along channels -> a Gaussian over every
    slot's z = [q, p]. (B, C, H, W, 3) uint8 -> mean, std (B, N, Z)."""

    def __init__(self, context: int, size: int, depth: int, units: int, slots: int, zdim: int,
                 min_std: float = 0.01):
        super().__init__()
        self.conv = ConvEncoder(depth, size, channels=3 * context)
        self.head = mlp(self.conv.out_dim, units, 2, 2 * slots * zdim)
        self.slots, self.zdim, self.min_std = slots, zdim, min_std

    def forward(self, frames: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        B, C, H, W, _ = frames.shape
        stacked = frames.permute(0, 2, 3, 1, 4).reshape(B, H, W, 3 * C)       # (B, H, W, 3C)
        out = self.head(self.conv(stacked)).float().reshape(B, self.slots, 2 * self.zdim)
        mean, std = out.chunk(2, -1)                                           # (B, N, Z) each
        return mean, nn.functional.softplus(std) + self.min_std


@variant("sysid", "world_model")
class SystemIdentification(WorldModel):
    ENCODERS = ("filter", "stacked")
    DECODES = ("q", "qp")
    INTEGRATORS = ("leapfrog", "euler", "symplectic_euler")

    def __init__(self, obs_space, action_dim, cfg, *, context: int = 5, horizon: int = 30,
                 initial_encoder: str = "filter", decode: str = "q", integrator: str = "leapfrog",
                 kl_scale: float = 1.0, reverse: bool = False, **kwargs):
        if cfg.method != "dreamsac":
            raise ConfigError("research variant 'sysid' fits DreamSAC's Hamiltonian prior: use method=dreamsac")
        for key, value, valid in (("initial_encoder", initial_encoder, self.ENCODERS),
                                  ("decode", decode, self.DECODES), ("integrator", integrator, self.INTEGRATORS)):
            if value not in valid:
                raise ConfigError(f"unknown research.sysid.{key} '{value}'; valid: {list(valid)}")
        if context < 1 or horizon < 1 or kl_scale < 0:
            raise ConfigError(f"research.sysid needs context >= 1, horizon >= 1 and kl_scale >= 0; got "
                              f"context={context}, horizon={horizon}, kl_scale={kl_scale}")
        if cfg.replay.length < context + horizon:
            raise ConfigError(f"research.sysid fits {context} context + {horizon} open-loop steps, more than a "
                              f"replay chunk of replay.length={cfg.replay.length}: set replay.length="
                              f"{context + horizon} or research.sysid.horizon={cfg.replay.length - context}")
        self.context, self.horizon, self.init_kind = context, horizon, initial_encoder
        self.decode_from, self.integrator, self.kl_scale, self.reverse = decode, integrator, kl_scale, reverse
        super().__init__(obs_space, action_dim, cfg, **kwargs)
        if initial_encoder == "stacked":
            d, m = cfg.dreamsac, cfg.model
            self.initial_encoder = StackedFrameEncoder(context, obs_space["image"][0], m.depth, m.units,
                                                       d.slots, 2 * d.coord_dim)

    # ------------------------------------------------------------------ decoding
    def decoder_input_dim(self) -> int:
        dyn = self.dynamics
        return dyn.slots * (dyn.half if self.decode_from == "q" else dyn.zdim)

    def decode(self, state: State) -> torch.Tensor:
        z = state["stoch"]                                                     # (B, [T,] N, Z)
        z = z[..., :self.dynamics.half] if self.decode_from == "q" else z
        return self.decoder(z.reshape(*z.shape[:-2], -1))

    def param_groups(self) -> dict[str, tuple[str, ...]]:
        groups = super().param_groups()
        return {**groups, "encoder": groups["encoder"] + ("initial_encoder.",)}

    # ------------------------------------------------------------------ inference
    def infer_start(self, batch: dict[str, torch.Tensor]) -> tuple[State, State, torch.Tensor]:
        """The context's states (B, C', ...) (those the loss decodes: every context frame with
        the filter, the last with `stacked`), the start Z_{C-1} (B, ...) and the KL (B,) on it.
        batch values (B, C, ...)."""
        dyn = self.dynamics
        if self.init_kind == "filter":
            post, prior = dyn.observe(self.embed(batch), batch["action"], batch["is_first"])
            return post, {k: v[:, -1] for k, v in post.items()}, dyn.kl(post, prior).sum(1)
        start = self.stacked_state(batch["image"], sample=True)
        unit = {"mean": torch.zeros_like(start["mean"]), "std": torch.ones_like(start["std"])}
        return {k: v[:, None] for k, v in start.items()}, start, diagonal_kl(start, unit)

    def stacked_state(self, frames: torch.Tensor, sample: bool) -> State:
        """`stacked`'s state from C frames (B, C, H, W, 3): the encoder's Gaussian over every
        slot's z, with stoch a sample of it (training) or its mean; values (B, ...)."""
        mean, std = self.initial_encoder(frames)                               # (B, N, Z) each
        stoch = mean + std * torch.randn_like(std) if sample else mean
        return {"deter": self.dynamics.initial(mean.shape[0])["deter"], "mean": mean, "std": std, "stoch": stoch}

    def last_context(self, batch: dict[str, torch.Tensor]) -> dict[str, torch.Tensor]:
        """The last C (= context) of the frames given (B, n, ...): what the objective infers its
        start from. Fewer than C frames cannot be stacked: one clear error."""
        n = batch["image"].shape[1]
        if n < self.context:
            raise ValueError(f"research.sysid infers its start from {self.context} frames; {n} were given "
                             f"(evaluate with --context >= {self.context})")
        return {k: v[:, n - self.context:] for k, v in batch.items()}

    def episode_states(self, batch: dict[str, torch.Tensor]) -> tuple[State, int]:
        """With `stacked`, Z_t from the C frames x_{t-C+1..t} stacked, at every t >= C - 1 (the
        filter is never trained there, so its posterior says nothing): (B, T - C + 1, ...) and
        C - 1, the first frame covered. With `filter`, the core's."""
        if self.init_kind != "stacked":
            return super().episode_states(batch)
        image = batch["image"]                                                 # (B, T, H, W, 3)
        B, T = image.shape[:2]
        if T < self.context:
            raise ValueError(f"research.sysid infers a state from {self.context} frames; the episode has {T}")
        frames = image.unfold(1, self.context, 1).permute(0, 1, 5, 2, 3, 4)  # (B, T', C, H, W, 3)
        n = T - self.context + 1
        states = self.stacked_state(frames.reshape(B * n, *frames.shape[2:]), sample=False)   # (B T', ...)
        return {k: v.reshape(B, n, *v.shape[1:]) for k, v in states.items()}, self.context - 1

    def observe_context(self, batch: dict[str, torch.Tensor]) -> State:
        """The open loop's start from the last C context frames (B, n >= C, ...), its mode (evaluation)."""
        return self.dynamics.mode(self.infer_start(self.last_context(batch))[1])

    @torch.no_grad()
    def predict_video(self, batch: dict[str, torch.Tensor], context: int = 5) -> torch.Tensor:
        """As the core's, from the variant's own start (the last C of the `context` frames) and
        with its training integrator: the decoded context states (with `stacked` the last, the
        earlier ones repeated from it), then the open loop. (B, T, H, W, 3) in [0, 1]."""
        states, start, _ = self.infer_start(self.last_context({k: v[:, :context] for k, v in batch.items()}))
        recon = self.decode(states)
        recon = torch.cat([recon[:, :1].expand(-1, context - recon.shape[1], -1, -1, -1), recon], 1)
        preds = [self.decode(s)[:, None] for s in self.dynamics.rollout(
            self.dynamics.mode(start), batch["action"][:, context:], integrator=self.integrator)]
        return torch.cat([recon, *preds], 1).clamp(0, 1)

    # ------------------------------------------------------------------ loss
    def state_frames(self, T: int) -> slice:
        """The window's decoded frames: the context's (all C with the filter, the last with
        `stacked`) and the open loop's, K = min(horizon, T - C)."""
        K = min(self.horizon, T - self.context)
        return slice(0 if self.init_kind == "filter" else self.context - 1, self.context + K)

    def loss(self, batch: dict[str, torch.Tensor]) -> tuple[torch.Tensor, State, dict]:
        """L = sum over the window's frames of the image (and reward, continue) loss, mean over
        chunks, + kl_scale * KL on the initial state. Returns the scalar loss, the window's
        states (B, W', ...: the decoded context states, then the open loop) for imagination's
        starts, and metrics."""
        scales, C = self.cfg.loss_scales, self.context
        if self.reverse and self.training:
            batch = time_reversed(batch, C + self.horizon)
        K = min(self.horizon, batch["action"].shape[1] - C)
        window = {k: v[:, :C + K] for k, v in batch.items()}
        context_states, start, kl = self.infer_start({k: v[:, :C] for k, v in window.items()})
        rolled = self.dynamics.rollout(start, window["action"][:, C:], integrator=self.integrator)  # K x (B, ...)
        states = {k: torch.cat([context_states[k], torch.stack([s[k] for s in rolled], 1)], 1)
                  for k in start}                                              # (B, W', ...)
        first = context_states["stoch"].shape[1]                               # frames decoded before the loop
        frames = self.state_frames(batch["action"].shape[1])
        # an episode start inside the window ends the open loop there
        valid = torch.cumprod((~window["is_first"][:, C:]).float(), 1)         # (B, K)
        valid = torch.cat([valid.new_ones(valid.shape[0], first), valid], 1)   # (B, W')
        losses = self.prediction_losses(states, {k: v[:, frames] for k, v in window.items()})   # each (B, W')
        image = losses["image"]
        per_chunk = {k: (v * valid).sum(1) for k, v in losses.items()}       # summed over frames (B,)
        total = sum(scales[k] * v.mean() for k, v in per_chunk.items() if not (k == "reward" and self.reward_free))
        total = total + self.kl_scale * kl.mean()
        metrics = {f"wm/{k}_loss": (v.sum() / valid.sum()).detach() for k, v in losses.items()}
        if self.vr_head is not None:
            vr = self.view_loss(batch)
            total = total + scales.vr * vr
            metrics["wm/vr_loss"] = vr.detach()
        open_loop = (image[:, first:] * valid[:, first:]).sum() / valid[:, first:].sum().clamp(min=1.0)
        metrics.update({"wm/kl": kl.mean().detach(), "wm/loss": total.detach(),
                        "wm/open_loop_image_loss": open_loop.detach(), "wm/open_loop_steps": torch.tensor(float(K))})
        return total, states, metrics


def time_reversed(batch: dict[str, torch.Tensor], length: int) -> dict[str, torch.Tensor]:
    """Half the chunks (at random) played backwards over their first `length` steps, where that
    is the same physics: every action zero (a Hamiltonian system's reversed path is a path, with
    p negated) and no episode start inside. Other chunks, and the steps after `length`, as
    they are. Values (B, T, ...)."""
    B, T = batch["action"].shape[:2]
    L = min(length, T)
    still = (batch["action"][:, :L] == 0).flatten(1).all(1) & ~batch["is_first"][:, 1:L].any(1)   # (B,)
    flip = still & (torch.rand(B, device=still.device) < 0.5)
    if not flip.any():
        return batch
    out = {}
    for k, v in batch.items():
        if k in ("action", "is_first", "is_terminal"):   # zeros, the chunk's first step, no end
            out[k] = v
            continue
        rev = torch.cat([v[:, :L].flip(1), v[:, L:]], 1)
        out[k] = torch.where(flip.reshape(-1, *[1] * (v.dim() - 1)), rev, v)
    return out
