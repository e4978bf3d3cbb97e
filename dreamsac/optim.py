"""The pieces every update is made of: the optimiser, the clipped step, resuming an optimiser,
and the profiler ranges that name the phases of an update.

    clipped_step   backward into the given parameters only, clip the global grad norm, step;
                   a non-finite loss or norm steps nothing (docs/reliability.md)
    frozen         a forward pass that records no gradient for a module's parameters
"""

from __future__ import annotations

import contextlib

import torch
from torch import nn

# The phases of one update, as torch.profiler ranges (benchmarks/profile_update.py sums them);
# a range costs about a microsecond when no profiler is running.
PHASES = ("wm/forward", "wm/backward_step", "ac/imagine_loss", "ac/backward_step", "dyn/energy_metrics")


def phase(name: str):
    """A named profiler range around one phase of the update (one of PHASES)."""
    return torch.profiler.record_function(name)


@contextlib.contextmanager
def frozen(*modules: nn.Module):
    """Run a forward pass with the modules' parameters not requiring grad, restored after.

    For a loss whose backward goes into other parameters only (the actor-critic's, through the
    world model's imagination): autograd then saves no input for a weight gradient that would
    be thrown away, e.g. a Linear keeps its weight but not its (N, in) input, and the leapfrog's
    H-gradient graph drops the same terms in its second order. The gradients into every other
    tensor are the same. Parameters frozen before (adaptation) stay frozen.
    Only for modules that run outside autocast: autocast caches its cast of a weight only while
    that weight requires grad, so a frozen bf16 layer would cast (and save) it at every call."""
    params = [p for m in modules for p in m.parameters() if p.requires_grad]
    for p in params:
        p.requires_grad_(False)
    try:
        yield
    finally:
        for p in params:
            p.requires_grad_(True)


def adamw_factory(device: torch.device):
    """AdamW with the fused (single-kernel) update on CPU and CUDA (torch >= 2.4): ~3x faster
    optimiser steps on this CPU for the tiny models (docs/performance.md); the math is AdamW's."""
    fused = torch.device(device).type in ("cpu", "cuda")

    def make(params, lr, **kwargs):
        return torch.optim.AdamW(params, lr, fused=fused, **kwargs)

    return make


def load_optimizer_state(opt: torch.optim.Optimizer, saved: dict) -> None:
    """opt.load_state_dict(saved), keeping this optimiser's own `fused` choice: torch would
    otherwise take the flag of the run that wrote the checkpoint (e.g. an older, unfused one)."""
    groups = [{**g, "fused": own.get("fused")} for g, own in zip(saved["param_groups"], opt.param_groups)]
    opt.load_state_dict({**saved, "param_groups": groups})


def clipped_step(opt: torch.optim.Optimizer, loss: torch.Tensor, params, clip: float) -> torch.Tensor:
    """Backward into `params` only, clip the global grad norm, step; returns the norm.

    Non-finite guard: a non-finite loss or gradient norm skips the step (the parameters and
    the optimiser state stay as they were) and the returned norm is non-finite, which
    `Agent.train_step` counts as `train/skipped_steps`.
    """
    params = [p for p in params if p.requires_grad]
    opt.zero_grad(set_to_none=True)
    if not torch.isfinite(loss):
        return torch.tensor(float("nan"))
    torch.autograd.backward(loss, inputs=params)
    norm = nn.utils.clip_grad_norm_(params, clip)
    if not torch.isfinite(norm):
        opt.zero_grad(set_to_none=True)
        return norm.detach()
    opt.step()
    return norm.detach()
