"""Imagination throughput: imagined latent steps per second, DreamSAC with Euler and with
leapfrog (and DreamerV3 for reference), as the actor-critic uses it (REINFORCE: no graph).

    python benchmarks/bench_imagine.py --preset tiny --starts 1024 --horizon 15 --rounds 3

Each round runs every variant once (interleaved, same process, same start states drawn from
the prior); reported per variant: median, min and max steps/s over rounds, and the ratio
leapfrog / euler per round. Nothing is asserted.
"""

from __future__ import annotations

import argparse
import json
import statistics
import time

import torch

from dreamsac.agent import Agent
from dreamsac.config import load_config


def build(method: str, integrator: str, presets: list[str], device: str):
    over = [f"method={method}", f"device={device}"]
    if method == "dreamsac":
        over.append(f"dreamsac.imag_integrator={integrator}")
    cfg = load_config(presets, over)
    torch.manual_seed(0)
    return Agent({"image": (64, 64, 3)}, 6, cfg, device).eval()


@torch.no_grad()
def steps_per_second(agent, starts: int, horizon: int) -> float:
    dyn = agent.wm.dynamics
    state = dyn.initial(starts)
    state = dyn.img_step(state, torch.zeros(starts, agent.action_dim, device=agent.device))  # a prior sample
    t = time.perf_counter()
    with agent.autocast():
        traj = agent.ac.imagine(agent.wm, state, horizon)
    traj["feat"].sum().item()
    return starts * horizon / (time.perf_counter() - t)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--preset", nargs="*", default=["tiny"])
    p.add_argument("--starts", type=int, default=1024, help="B x T start states (16 x 64)")
    p.add_argument("--horizon", type=int, default=15)
    p.add_argument("--rounds", type=int, default=3)
    p.add_argument("--device", default="cuda" if torch.cuda.is_available() else "cpu")
    args = p.parse_args()
    variants = {"dreamsac_euler": ("dreamsac", "euler"), "dreamsac_leapfrog": ("dreamsac", "leapfrog"),
                "dreamerv3": ("dreamerv3", "")}
    agents = {k: build(m, i, args.preset, args.device) for k, (m, i) in variants.items()}
    for a in agents.values():  # warm-up
        steps_per_second(a, min(args.starts, 64), 2)
    rates = {k: [] for k in agents}
    for _ in range(args.rounds):
        for k, a in agents.items():
            rates[k].append(steps_per_second(a, args.starts, args.horizon))
    ratio = [lf / eu for lf, eu in zip(rates["dreamsac_leapfrog"], rates["dreamsac_euler"])]
    print(json.dumps({
        "benchmark": "imagine", "device": args.device, "preset": args.preset, "starts": args.starts,
        "horizon": args.horizon, "threads": torch.get_num_threads(),
        "steps_per_s": {k: {"median": statistics.median(v), "min": min(v), "max": max(v)} for k, v in rates.items()},
        "leapfrog_over_euler": {"median": statistics.median(ratio), "min": min(ratio), "max": max(ratio)},
        "note": "leapfrog takes three gradient evaluations of H per step, Euler one"}, indent=2))


if __name__ == "__main__":
    main()
