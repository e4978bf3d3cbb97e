"""How much of the backprop actor's gradient `dreamsac.imag_second_order: false` keeps, and what it saves.

    python benchmarks/imag_grad.py RUN --data DATA [--batches 4] [--threads 1]

RUN is a DreamSAC run directory (`dreamsac train` or `dreamsac fit`), DATA a folder of episodes
(`dreamsac collect`; default: the run's own replay). For each of `--batches` replay batches
(the run's replay.batch x replay.length) the posterior states start an imagination of
behavior.horizon steps, and the actor loss of `ActorCritic.loss` is differentiated twice: with
the H gradients' second-order graph (exact) and without it (dH terms held constant). Prints
JSON: per batch the cosine between the two actor gradients and the norm ratio
first-order / exact, and the seconds of imagination + actor backward for each. Both passes
start from the same return statistics and the same random numbers; which runs first
alternates between batches, after one warm-up pass. Nothing is asserted.
"""

from __future__ import annotations

import argparse
import json
import statistics
import time
from pathlib import Path

import torch

from dreamsac.replay import Replay
from dreamsac.runs import load_run


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("run", type=Path)
    p.add_argument("--data", type=Path, help="episodes folder (default: RUN/replay)")
    p.add_argument("--batches", type=int, default=4)
    p.add_argument("--threads", type=int, default=1)
    p.add_argument("--seed", type=int, default=0)
    args = p.parse_args()

    torch.set_num_threads(args.threads)
    cfg, agent, _ = load_run(args.run)
    if cfg.method != "dreamsac" or agent.wm.dynamics.hamiltonian is None:
        raise SystemExit(f"{args.run} is not a DreamSAC run with a Hamiltonian prior")
    replay = Replay.from_folder(args.data or args.run / "replay", cfg.replay.capacity, args.seed)
    dyn, params = agent.wm.dynamics, list(agent.ac.actor.parameters())
    rows = []
    for i in range(args.batches):
        data = agent.to_torch(replay.sample(cfg.replay.batch, cfg.replay.length))
        with torch.no_grad(), agent.autocast():
            _, post, _ = agent.wm.loss(data)
        start = {k: v.reshape(-1, *v.shape[2:]) for k, v in post.items()}
        cont = 1.0 - data["is_terminal"].reshape(-1).float()
        grads, secs = {}, {}
        retnorm = {k: v.clone() for k, v in agent.ac.retnorm.state_dict().items()}
        order = (True, False) if i % 2 else (False, True)  # alternate which runs first
        if i == 0:  # warm-up, so that the first timed pass is not the first one run
            with agent.autocast():
                agent.ac.loss(agent.wm, start, cont)
        for second in order:
            dyn.imag_second_order = second
            agent.ac.retnorm.load_state_dict(retnorm)  # loss() updates the return EMAs: same for both
            torch.manual_seed(args.seed + i)  # the same imagined noise and actions for both
            began = time.perf_counter()
            with agent.autocast():
                actor_loss, _, _ = agent.ac.loss(agent.wm, start, cont)
            grad = torch.autograd.grad(actor_loss, params)
            secs[second] = time.perf_counter() - began
            grads[second] = torch.cat([g.flatten() for g in grad]).float()
        exact, first = grads[True], grads[False]
        rows.append({"cosine": float(torch.nn.functional.cosine_similarity(exact, first, dim=0)),
                     "norm_ratio": float(first.norm() / exact.norm()),
                     "sec_exact": secs[True], "sec_first_order": secs[False]})
    summary = {k: {"median": statistics.median(r[k] for r in rows), "min": min(r[k] for r in rows),
                   "max": max(r[k] for r in rows)} for k in rows[0]}
    print(json.dumps({"benchmark": "imag_grad", "run": str(args.run), "horizon": cfg.behavior.horizon,
                      "batch": [cfg.replay.batch, cfg.replay.length], "threads": args.threads,
                      "batches": rows, "summary": summary}, indent=2))


if __name__ == "__main__":
    main()
