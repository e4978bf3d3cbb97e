"""Regression dilution in the training prior (session 13): the filter steps the prior from the
previous posterior's *sample* (mean + std * eps), so the best drift from that input is the
mode's drift shrunk by Var(p) / (Var(p) + E[std_p^2]) per direction (errors in variables).
Prints, along 4 fresh episodes' posteriors: the spread of the posterior mean of q and p, their
posterior std, the predicted shrink factor, and the least-squares slope of the filter's dq/dt
(its change of q over dreamsac.dt) on p from the mean and from one sample. python diag_noise.py RUN..."""
import sys
import torch
from dreamsac.envs import env_kwargs, make_env
from dreamsac.evaluation.evaluate import EvalOptions, collect, episode_posterior
from dreamsac.runs import load_run
torch.set_num_threads(1)
for run in sys.argv[1:]:
    cfg, agent, _ = load_run(run)
    env = make_env(cfg.env.name, seed=0, **env_kwargs(cfg))
    eps = collect(env, agent, EvalOptions(episodes=4, seed=0))
    dyn = agent.wm.dynamics
    means, stds = [], []
    with torch.no_grad():
        for ep in eps:
            post = episode_posterior(agent.wm, ep)
            means.append(post["mean"].float())                 # (T, N, Z)
            stds.append(post["std"].float())
    gen = torch.Generator().manual_seed(0)
    rows = {"q": [], "p": []}
    dq, p_mean, p_samp = [], [], []
    for m, s in zip(means, stds):                       # (T, N, Z) each
        for name, sl in (("q", slice(0, dyn.half)), ("p", slice(dyn.half, None))):
            rows[name].append((m[..., sl], s[..., sl]))
        q, p = m[..., :dyn.half], m[..., dyn.half:]
        dq.append((q[1:] - q[:-1]) / dyn.dt)               # (T-1, N, D): the filter's dq/dt
        p_mean.append(p[:-1])
        p_samp.append(p[:-1] + s[:-1, :, dyn.half:] * torch.randn(p[:-1].shape, generator=gen))
    print(run)
    for name, pairs in rows.items():
        m = torch.cat([a for a, _ in pairs]).reshape(-1, dyn.half)
        s = torch.cat([b for _, b in pairs]).reshape(-1, dyn.half)
        var, noise = m.var(0), (s ** 2).mean(0)             # (D,) each
        shrink = var / (var + noise)
        print(f"  {name}: spread of the mean (median std over dims) {var.sqrt().median():.3f}, posterior std "
              f"(median) {noise.sqrt().median():.3f}, predicted shrink Var/(Var+std^2): median "
              f"{shrink.median():.2f} (range {shrink.min():.2f}-{shrink.max():.2f})")
    y = torch.cat(dq).reshape(-1)
    for label, x in (("posterior mean", torch.cat(p_mean)), ("posterior sample", torch.cat(p_samp))):
        x = x.reshape(-1)
        slope = float((x * y).sum() / (x * x).sum())
        print(f"  slope of dq/dt on p, pooled over dims, from the {label}: {slope:.3f}")
