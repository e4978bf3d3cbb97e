"""What a world model's dynamics is: the state-space-model interface that RSSM (DreamerV3) and
HamiltonianSSM (DreamSAC) implement, so that the world model, imagination, the actor-critic,
exploration, adaptation and evaluation never ask which one they hold.

A state is a dict of tensors with leading shape (B,) (one step) or (B, T) (stacked):
    deter   (B, D)  the GRU state h_t (both models)
    stoch   (B, ...) the sampled latent: (B, K, C) one-hot categoricals | (B, N, Z) slots
plus what the latent's distribution needs: logits (RSSM) or mean and std (HSSM).

Required                                  what it is
    initial(B)                            the learned initial state
    img_step(state, a, mode=False)        prior step s_{t+1} ~ p(s_{t+1} | s_t, a_t)
    obs_step(state, a_prev, embed, first) posterior step -> (post, prior)
    observe(embed, action, is_first)      obs_step over (B, T) -> (post, prior), each (B, T, ...)
    kl(lhs, rhs), entropy(state)          of the latent distributions, summed over latent dims
    hold(prev, prior)                     the "no change" prior: prior with prev's latent distribution
    mode(state)                           the state with its sample replaced by the mode
    latent(state)                         a deterministic summary (B, L) for probes and invariance
    param_groups()                        parameter-name prefixes by adaptation group
Shared here: feat(state) = concat(h, flat(stoch)), reset(...) at is_first, rollout(...),
the open loop of mode transitions, and open_loop_kl(post, prior), the KL that scores it.
Optional, declared rather than probed:
    hamiltonian = None                    H_phi when the prior integrates a Hamiltonian
    energy_metrics(start, actor)          dyn/* metrics of that Hamiltonian ({} without one)
"""

from __future__ import annotations

import abc

import torch
from torch import nn

State = dict[str, torch.Tensor]

# The adaptation groups (adaptation.py); `param_groups` maps each to name prefixes.
GROUPS = ("encoder", "dynamics", "deter", "prior", "decoder", "cont", "reward")


def group_of(name: str, groups: dict[str, tuple[str, ...]]) -> str:
    """A parameter name -> its adaptation group, from a model's `param_groups()` prefixes (the
    encoder, the prior's dynamics: H_phi and g for dreamsac, the RSSM prior for dreamerv3, the
    GRU, the prior's std and initial slots, ...)."""
    for group, prefixes in groups.items():
        if prefixes and name.startswith(prefixes):
            return group
    raise ValueError(f"world-model parameter '{name}' has no adaptation group")


class StateSpaceModel(nn.Module, abc.ABC):
    deter: int
    feat_dim: int

    def __init__(self):
        super().__init__()
        # the optional part, set in __init__ (a class attribute would hide a registered module)
        self.hamiltonian: nn.Module | None = None

    # ------------------------------------------------------------------ required
    @abc.abstractmethod
    def initial(self, batch: int) -> State:
        ...

    @abc.abstractmethod
    def img_step(self, state: State, action: torch.Tensor, mode: bool = False) -> State:
        ...

    @abc.abstractmethod
    def hold(self, prev: State, prior: State) -> State:
        """The trivial prior that predicts no change: `prior` with its latent distribution
        replaced by `prev`'s (evaluation's "copy" reference for the one-step KL)."""

    @abc.abstractmethod
    def average(self, state: State) -> State:
        """The best constant latent distribution of the states (B, ...), as a state of batch 1
        for `hold`: the one that minimises their mean KL(state_b || it) (evaluation's "mean"
        reference for the one-step KL: a prior that predicts the average state)."""

    @abc.abstractmethod
    def obs_step(self, state: State, action: torch.Tensor, embed: torch.Tensor,
                 is_first: torch.Tensor) -> tuple[State, State]:
        ...

    def observe(self, embed: torch.Tensor, action: torch.Tensor, is_first: torch.Tensor,
                state: State | None = None) -> tuple[State, State]:
        """Filter a sequence: embed (B, T, ...), action (B, T, A) = a_{t-1}, is_first (B, T)
        -> posterior and prior states, each value (B, T, ...)."""
        return filter_sequence(self, embed, action, is_first, state)

    @abc.abstractmethod
    def kl(self, lhs: State, rhs: State) -> torch.Tensor:
        """KL(lhs || rhs) -> (...); a model may read its own settings (HamiltonianSSM with
        the `velocity` research variant scores q alone), so call it on the instance."""
        ...

    @staticmethod
    @abc.abstractmethod
    def entropy(state: State) -> torch.Tensor:
        ...

    @abc.abstractmethod
    def mode(self, state: State) -> State:
        ...

    @abc.abstractmethod
    def latent(self, state: State) -> torch.Tensor:
        ...

    @abc.abstractmethod
    def param_groups(self) -> dict[str, tuple[str, ...]]:
        """Adaptation group -> prefixes of this module's parameter names (only the groups
        'encoder', 'dynamics', 'deter', 'prior' live in the dynamics)."""

    def kl_prior(self, post: State, prior: State, action: torch.Tensor, is_first: torch.Tensor) -> State:
        """The prior that the world model's dynamics and representation KLs score `post`
        against, (B, T, ...): the filter's own `prior`, unless a model trains its dynamics on
        other starts (the `prior_noise` research variant). action (B, T, A) = a_{t-1}, is_first (B, T)."""
        return prior

    def energy_metrics(self, start: State, actor) -> dict:
        """dyn/* metrics of the prior's Hamiltonian along imagined steps; {} without one."""
        return {}

    def neutral_extensions(self) -> tuple[str, ...]:
        """Prefixes of parameters whose initial values leave the model's function unchanged (a
        learned mass that starts at the unit mass). A checkpoint without them can be adapted
        into this model (adaptation.transfer); () without such parameters."""
        return ()

    def fp32_modules(self) -> tuple[nn.Module, ...]:
        """The modules that run in fp32 under any autocast (H_phi and g(q)); () without them.
        The actor-critic loss freezes these while it imagines (optim.frozen)."""
        return ()

    # ------------------------------------------------------------------ shared
    def feat(self, state: State) -> torch.Tensor:
        """(..., F) features: concat(h, flat(stoch)), F = D + the latent's size."""
        stoch, deter = state["stoch"], state["deter"]
        flat = stoch.reshape(*deter.shape[:-1], -1)
        return torch.cat([deter, flat.to(deter.dtype)], -1)

    def rollout(self, state: State, actions: torch.Tensor, **step) -> list[State]:
        """The open loop: prior states s_1..s_K from `state` (B, ...) with actions (B, K, A),
        mode (mean) transitions; `step` goes to every `img_step` (e.g. an HSSM integrator)."""
        states = []
        for a in actions.unbind(1):
            state = self.img_step(state, a, mode=True, **step)
            states.append(state)
        return states

    def open_loop_kl(self, post: State, prior: State) -> torch.Tensor:
        """KL(post || prior) for a prior state reached by `rollout` (latent overshooting,
        the `latent_overshoot` research variant); the one-step `kl` unless a model says otherwise."""
        return self.kl(post, prior)

    def reset(self, state: State, action: torch.Tensor, is_first: torch.Tensor) -> tuple[State, torch.Tensor]:
        """Rows with is_first (B,) start again from the initial state, with no previous action."""
        keep = (~is_first).to(action.dtype)  # (B,)
        init = self.initial(action.shape[0])
        state = {k: v * _bcast(keep, v) + init[k] * (1 - _bcast(keep, v)) for k, v in state.items()}
        return state, action * keep[:, None]


def filter_sequence(model, embed, action: torch.Tensor, is_first: torch.Tensor,
                    state: State | None = None, step=None) -> tuple[State, State]:
    """Run `model.obs_step` (or `step`, with its signature) over T steps.

    embed (B, T, ...), action (B, T, A) = a_{t-1}, is_first (B, T) -> posterior and prior
    states stacked over time, each value (B, T, ...).
    """
    step = step or model.obs_step
    B, T = action.shape[:2]
    state = model.initial(B) if state is None else state
    posts, priors = [], []
    # unbind once: indexing embed[:, t] in the loop would make every step's backward write a
    # zero-filled gradient of the whole (B, T, ...) embedding (O(T^2) memory traffic)
    for a, e, first in zip(action.unbind(1), embed.unbind(1), is_first.unbind(1)):
        state, prior = step(state, a, e, first)
        posts.append(state)
        priors.append(prior)
    stack = lambda xs: {k: torch.stack([x[k] for x in xs], 1) for k in xs[0]}
    return stack(posts), stack(priors)


def _bcast(mask: torch.Tensor, like: torch.Tensor) -> torch.Tensor:
    return mask.reshape(-1, *([1] * (like.dim() - 1))).to(like.dtype)
