"""Where the memory of a training update goes: MB of tensors saved for backward, per phase.

    python benchmarks/memory_breakdown.py --preset tiny --batch 16 --length 64
    python benchmarks/memory_breakdown.py --methods dreamsac --set dreamsac.checkpoint_backbone=true

Runs the world-model loss of one synthetic batch phase by phase (encoder, posterior filter,
decoder and heads, L_vr), then the actor-critic loss (imagination from every posterior state:
with the backprop actor, the default, autograd keeps the whole imagined graph), under
torch.autograd.graph.saved_tensors_hooks, and sums the bytes of every tensor autograd keeps for
the backward pass (storage shared between saved tensors is counted once). These activations are
what makes one method's peak memory larger than the other's; parameters, gradients, optimiser
moments and temporaries are not included. Nothing is asserted.
"""

from __future__ import annotations

import argparse
import json

import numpy as np
import torch
from bench_update import synthetic_batch

from dreamsac.agent import Agent
from dreamsac.config import load_config


class SavedBytes:
    """Context manager summing the bytes of distinct storages saved for backward."""

    def __init__(self):
        self.storages: dict[int, int] = {}

    def pack(self, t: torch.Tensor) -> torch.Tensor:
        s = t.untyped_storage()
        self.storages[s.data_ptr()] = s.nbytes()
        return t

    def __enter__(self):
        self.hooks = torch.autograd.graph.saved_tensors_hooks(self.pack, lambda t: t)
        self.hooks.__enter__()
        return self

    def __exit__(self, *exc):
        self.hooks.__exit__(*exc)

    @property
    def mb(self) -> float:
        return sum(self.storages.values()) / 2**20


def breakdown(method: str, presets: list[str], overrides: list[str], B: int, T: int) -> dict:
    cfg = load_config(presets, [f"method={method}", f"replay.batch={B}", f"replay.length={T}", "device=cpu",
                                *overrides])
    torch.manual_seed(0)
    agent = Agent({"image": (64, 64, 3)}, 6, cfg, "cpu")
    wm, batch = agent.wm, agent.to_torch(synthetic_batch(B, T, 6, np.random.default_rng(0)))
    phases = {}
    with agent.autocast():
        with SavedBytes() as m:
            embed = wm.embed(batch)                                          # (B, T, ...)
        phases["encoder"] = m.mb
        with SavedBytes() as m:
            post, prior = wm.dynamics.observe(embed, batch["action"], batch["is_first"])
        phases["posterior_filter"] = m.mb
        with SavedBytes() as m:
            feat = wm.dynamics.feat(post)
            image = ((wm.decode(post) - batch["image"].float() / 255.0) ** 2).sum()
            reward = -wm.reward(feat).log_prob(batch["reward"]).sum()
            cont = wm.cont_logits(feat).sum()
            kl = wm.dynamics.kl(post, prior).sum()
        phases["decoder_heads_kl"] = m.mb
        if getattr(wm, "vr_head", None) is not None:
            with SavedBytes() as m:
                wm.view_loss(batch)
            phases["view_loss"] = m.mb
        start = {k: v.detach().reshape(-1, *v.shape[2:]) for k, v in post.items()}
        with SavedBytes() as m:
            losses = agent.ac.loss(wm, start, torch.ones(B * T))
        phases["imagination_actor_critic"] = m.mb
    del image, reward, cont, kl, losses
    return {"method": method, "overrides": overrides, "saved_MB": phases, "total_saved_MB": sum(phases.values()),
            "params_MB": sum(p.numel() * p.element_size() for p in agent.parameters()) / 2**20}


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--methods", nargs="+", default=["dreamerv3", "dreamsac"])
    p.add_argument("--preset", nargs="*", default=["tiny"])
    p.add_argument("--set", nargs="*", default=[], dest="overrides",
                   help="overrides for dreamsac variants (applied to every method)")
    p.add_argument("--batch", type=int, default=16)
    p.add_argument("--length", type=int, default=64)
    args = p.parse_args()
    torch.set_num_threads(1)
    rows = [breakdown(m, args.preset, args.overrides, args.batch, args.length) for m in args.methods]
    print(json.dumps({"benchmark": "memory_breakdown", "preset": args.preset, "batch": [args.batch, args.length],
                      "results": rows}, indent=2))


if __name__ == "__main__":
    main()
