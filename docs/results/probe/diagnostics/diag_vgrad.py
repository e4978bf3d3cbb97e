"""Which loss terms train H? (results/README.md 7n; a one-off diagnostic, not part of the package)

    python docs/results/probe/diagnostics/diag_vgrad.py RUN [--batches 4]

The posterior's corrector reads the prior's predicted slots (the CNN encoder's head takes the
prior mean as an input; SAVi's corrector starts from the predicted slots). So H_phi and g(q)
receive a gradient from every loss downstream of the posterior (the image, the KL's rep term,
L_vr), not only from the KL's dyn term, where a prediction is scored. On replay batches of the
run's own dataset, this prints, for the dynamics group (hamiltonian., input_matrix.), the
gradient norm of each scaled loss term alone and of their sum ("all", what an update follows),
and each one's cosine with the dyn term's gradient; and the dyn term split by the step in the
replay chunk: t = 0 (the prior from the learned initial slots), t = 1 (from the encoder's
one-frame guess of p, with `momentum: velocity`) and t >= 2 (a step between two filtered ones).
"""
import argparse
import json
from pathlib import Path

import torch

from dreamsac.replay import Replay
from dreamsac.runs import load_run

torch.set_num_threads(1)


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("run")
    ap.add_argument("--batches", type=int, default=4)
    args = ap.parse_args()
    cfg, agent, _ = load_run(args.run)
    wm = agent.wm
    data = json.loads((Path(args.run) / "offline.json").read_text())["data"]
    replay = Replay.from_folder(data, cfg.replay.capacity, 0, (cfg.env.size, cfg.env.size, 3))
    params = [p for n, p in wm.dynamics.named_parameters() if n.startswith(("hamiltonian.", "input_matrix."))]
    terms = ("image", "dyn", "rep", "vr", "overshoot", "latent_overshoot", "reward", "cont")
    scales = cfg.model.loss_scales
    rows = {k: [] for k in (*terms, "all", "dyn t=0", "dyn t=1", "dyn t>=2")}
    for b in range(args.batches):
        batch = agent.to_torch(replay.sample(cfg.replay.batch, cfg.replay.length))
        losses = wm.loss_terms(batch)[0]                       # WorldModel.loss's terms, unscaled
        scaled = {k: scales[k] * v.mean() for k, v in losses.items() if k in terms}
        scaled["all"] = sum(scaled.values())
        dyn = scales["dyn"] * losses["dyn"] / losses["dyn"].numel()            # (B, T): its share of the mean
        scaled.update({"dyn t=0": dyn[:, 0].sum(), "dyn t=1": dyn[:, 1].sum(), "dyn t>=2": dyn[:, 2:].sum()})
        grads = {}
        for k, v in scaled.items():
            g = torch.autograd.grad(v, params, allow_unused=True, retain_graph=True)
            grads[k] = torch.cat([(x if x is not None else torch.zeros_like(p)).flatten() for x, p in zip(g, params)])
        for k, g in grads.items():
            cos = float(torch.nn.functional.cosine_similarity(g, grads["dyn"], 0)) if g.norm() > 0 else 0.0
            rows[k].append((float(g.norm()), cos))
    print(f"{args.run}: gradient on H_phi and g(q) ({sum(p.numel() for p in params)} parameters), "
          f"{args.batches} batches of {cfg.replay.batch} x {cfg.replay.length}")
    for k, r in rows.items():
        if r:
            norm = sum(x for x, _ in r) / len(r)
            cos = sum(c for _, c in r) / len(r)
            print(f"  {k:<9} |grad| {norm:.3g}  cosine with dyn's {cos:+.2f}")


if __name__ == "__main__":
    main()
