"""How far the learned mass moved from unit: |dH/dp| / |p| and the eigenvalues of L^T L along
8 fresh episodes' posterior means. python metric_stats.py RUN"""
import sys
import numpy as np
import torch
from dreamsac.envs import env_kwargs, make_env
from dreamsac.evaluation.evaluate import EvalOptions, collect, episode_posterior
from dreamsac.runs import load_run
from dreamsac.world_model.hamiltonian import content_features, pair_features
from dreamsac.world_model.se3 import lift
torch.set_num_threads(1)
for run in sys.argv[1:]:
    cfg, agent, _ = load_run(run)
    env = make_env(cfg.env.name, seed=0, **env_kwargs(cfg))
    eps = collect(env, agent, EvalOptions(episodes=4, seed=0))
    dyn = agent.wm.dynamics
    H = dyn.hamiltonian
    ratios, eig_lo, eig_hi, pn = [], [], [], []
    with torch.no_grad():
        for ep in eps:
            z = episode_posterior(agent.wm, ep)["mean"].float()
            q, p = z.split(dyn.half, -1)
            field = dyn.vector_field(z)
            dq = field[..., :dyn.half]
            ratios.append(((dq - p).norm(dim=-1) / p.norm(dim=-1).clamp(min=1e-6)).flatten())
            pn.append(p.norm(dim=-1).flatten())
            if getattr(H, "metric", None) is not None:
                frames, points = lift(q, H.layout, H.frame_eps)
                x = H.potential.encode(content_features(q, None, frames, H.layout), pair_features(frames, points))
                d = H.layout.dim
                L = H.mass_factor(x)
                ev = torch.linalg.eigvalsh(L.transpose(-1, -2) @ L)
                eig_lo.append(ev[..., 0].flatten()); eig_hi.append(ev[..., -1].flatten())
    r = torch.cat(ratios).numpy(); print(run, "|dq/dt - p| / |p|: median", np.median(r).round(3), "p90", np.quantile(r, .9).round(3),
                                        "|p| median", np.median(torch.cat(pn).numpy()).round(3))
    if eig_lo:
        lo, hi = torch.cat(eig_lo).numpy(), torch.cat(eig_hi).numpy()
        print("  eig(L^T L): smallest median", np.median(lo).round(3), "min", lo.min().round(3),
              "largest median", np.median(hi).round(3), "max", hi.max().round(3),
              "|metric.weight|", H.metric.weight.norm().item())
