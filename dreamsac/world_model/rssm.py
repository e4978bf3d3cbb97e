"""DreamerV3's recurrent state-space model with categorical latents (Hafner et al. 2023, Sec. 2).

    sequence model   h_t = f(h_{t-1}, z_{t-1}, a_{t-1})       block GRU with LayerNorm
    posterior        z_t ~ q(z_t | h_t, x_t)                   K categoricals of C classes
    prior            z_t ~ p(z_t | h_t)
Categoricals mix 1% uniform ("unimix") and are sampled with straight-through gradients.

A state is a dict {"deter": (B, D), "logits": (B, K, C), "stoch": (B, K, C)}; its feature
vector is concat(deter, flat(stoch)) of size F = D + K*C.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn

from dreamsac.nets import to_autocast_dtype
from dreamsac.world_model.ssm import State, StateSpaceModel, filter_sequence


class NormGRUCell(nn.Module):
    """GRU cell with LayerNorm on the gates and update bias -1 (DreamerV3's `GRU`)."""

    def __init__(self, inp: int, size: int):
        super().__init__()
        self.linear = nn.Linear(inp + size, 3 * size, bias=False)
        self.norm = nn.LayerNorm(3 * size)

    def forward(self, x: torch.Tensor, h: torch.Tensor) -> torch.Tensor:
        reset, cand, update = self.norm(self.linear(torch.cat([x, h], -1))).chunk(3, -1)
        reset = torch.sigmoid(reset)
        cand = torch.tanh(reset * cand)
        update = torch.sigmoid(update - 1.0)
        return update * cand + (1 - update) * h


class RSSM(StateSpaceModel):
    def __init__(self, embed: int, action: int, deter: int, hidden: int, stoch: int,
                 classes: int, unimix: float = 0.01):
        super().__init__()
        self.deter, self.stoch, self.classes, self.unimix = deter, stoch, classes, unimix
        self.feat_dim = deter + stoch * classes
        self.img_in = nn.Sequential(nn.Linear(stoch * classes + action, hidden, bias=False),
                                    nn.LayerNorm(hidden), nn.SiLU())
        self.gru = NormGRUCell(hidden, deter)
        self.prior_net = nn.Sequential(nn.Linear(deter, hidden, bias=False), nn.LayerNorm(hidden),
                                       nn.SiLU(), nn.Linear(hidden, stoch * classes))
        self.post_net = nn.Sequential(nn.Linear(deter + embed, hidden, bias=False),
                                      nn.LayerNorm(hidden), nn.SiLU(),
                                      nn.Linear(hidden, stoch * classes))
        self.initial_deter = nn.Parameter(torch.zeros(deter))  # learned initial state

    # ------------------------------------------------------------------ distributions
    def _logits(self, raw: torch.Tensor) -> torch.Tensor:
        """Raw (B, K*C) -> (B, K, C) log-probabilities of the unimix categorical."""
        probs = torch.softmax(raw.float().reshape(*raw.shape[:-1], self.stoch, self.classes), -1)
        probs = (1 - self.unimix) * probs + self.unimix / self.classes
        return torch.log(probs)

    @staticmethod
    def sample(logits: torch.Tensor, mode: bool = False) -> torch.Tensor:
        """One-hot sample with straight-through gradients. (B, K, C) -> (B, K, C).

        Sampling is Gumbel-max, argmax(log p + G), the same categorical draw as
        torch.multinomial; unlike it, non-finite logits give a non-finite sample, which the
        non-finite guard then skips, instead of an error in the middle of an update."""
        probs = logits.exp()
        if mode:
            idx = probs.argmax(-1)
        else:
            gumbel = -torch.log(-torch.log(torch.rand_like(probs).clamp_(min=1e-20)))
            idx = (logits.detach() + gumbel).argmax(-1)
        onehot = F.one_hot(idx, probs.shape[-1]).to(probs.dtype)
        return onehot + probs - probs.detach()

    @staticmethod
    def kl(lhs: State, rhs: State) -> torch.Tensor:
        """KL(lhs || rhs) of two states' categoricals, summed over latents -> (...)."""
        a, b = lhs["logits"], rhs["logits"]                     # (..., K, C) log-probabilities
        return (a.exp() * (a - b)).sum((-2, -1))

    @staticmethod
    def hold(prev: State, prior: State) -> State:
        return {**prior, "logits": prev["logits"]}

    @staticmethod
    def average(state: State) -> State:
        """The mean of the class probabilities (the mixture minimises the mean KL to it)."""
        return {"logits": state["logits"].float().exp().mean(0, keepdim=True).log()}

    @staticmethod
    def entropy(state: State) -> torch.Tensor:
        logits = state["logits"]
        return -(logits.exp() * logits).sum((-2, -1)).mean()

    def mode(self, state: State) -> State:
        """The state with its sample replaced by the argmax latents."""
        return {**state, "stoch": self.sample(state["logits"], mode=True)}

    def latent(self, state: State) -> torch.Tensor:
        """(B, D + K*C): the deterministic state with the categorical probabilities."""
        probs = torch.softmax(state["logits"].float(), -1).flatten(1)
        return torch.cat([state["deter"].float(), probs], -1)

    def param_groups(self) -> dict[str, tuple[str, ...]]:
        """The posterior net sees the frame (encoder); the prior's dynamics is img_in and
        prior_net; the GRU carries h."""
        return {"encoder": ("post_net.",), "dynamics": ("img_in.", "prior_net."),
                "deter": ("gru.", "initial_deter")}

    # ------------------------------------------------------------------ steps
    def initial(self, batch: int) -> State:
        deter = torch.tanh(self.initial_deter).expand(batch, -1)
        logits = self._logits(self.prior_net(deter))
        return {"deter": deter, "logits": logits, "stoch": self.sample(logits, mode=True)}

    def img_step(self, state: State, action: torch.Tensor, mode: bool = False) -> State:
        """Prior step: h_t = f(h_{t-1}, z_{t-1}, a_{t-1}); z_t ~ p(z_t | h_t)."""
        action = action / action.abs().clamp(min=1.0).detach()  # DreamerV3 clips |a| to 1
        stoch = state["stoch"].reshape(*state["stoch"].shape[:-2], -1)
        x = self.img_in(torch.cat([stoch, action], -1))
        deter = self.gru(x, state["deter"])
        logits = self._logits(self.prior_net(deter))
        return {"deter": deter, "logits": logits, "stoch": self.sample(logits, mode)}

    def obs_step(self, state: State, action: torch.Tensor, embed: torch.Tensor,
                 is_first: torch.Tensor) -> tuple[State, State]:
        """Posterior step. `action` is a_{t-1}; rows with is_first start from the initial state."""
        w_deter, w_embed = self._post_weights()
        return self._obs_step_projected(state, action, F.linear(embed, w_embed), is_first, w_deter)

    def _post_weights(self) -> tuple[torch.Tensor, torch.Tensor]:
        """post_net's first layer on concat(h, e) is W_h h + W_e e: its weight split into
        W_h (hidden, D) and W_e (hidden, E)."""
        w = self.post_net[0].weight
        return w[:, :self.deter], w[:, self.deter:]

    def _obs_step_projected(self, state: State, action: torch.Tensor, embed_proj: torch.Tensor,
                            is_first: torch.Tensor, w_deter: torch.Tensor) -> tuple[State, State]:
        """obs_step with the embedding already projected, embed_proj = W_e e (B, hidden)."""
        state, action = self.reset(state, action, is_first)
        prior = self.img_step(state, action)
        x = F.linear(prior["deter"], w_deter) + embed_proj
        for layer in self.post_net[1:]:                          # LayerNorm, SiLU, Linear
            x = layer(x)
        logits = self._logits(x)
        post = {"deter": prior["deter"], "logits": logits, "stoch": self.sample(logits)}
        return post, prior

    def observe(self, embed: torch.Tensor, action: torch.Tensor, is_first: torch.Tensor,
                state: State | None = None) -> tuple[State, State]:
        """Filter a sequence. embed (B, T, E), action (B, T, A) = a_{t-1}, is_first (B, T).

        Returns posterior and prior states stacked over time: each value (B, T, ...).

        W_e e needs no h, so it is computed for all T steps in one matmul, and W_h is sliced
        once: inside the loop, every step's backward wrote a full (hidden, E) weight gradient
        from B rows and added it up (E = 4096 at CNN depth 32; docs/performance.md).
        """
        w_deter, w_embed = self._post_weights()
        w_deter = to_autocast_dtype(w_deter)  # once: autocast caches casts of parameters, not of a slice
        step = lambda s, a, e, first: self._obs_step_projected(s, a, e, first, w_deter)
        return filter_sequence(self, F.linear(embed, w_embed), action, is_first, state, step)  # (B, T, hidden)

