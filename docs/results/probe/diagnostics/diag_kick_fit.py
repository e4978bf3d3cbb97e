"""Is the filter's own force a function of q, and is it stable when iterated? (results/README.md
7p; a one-off diagnostic, not part of the package)

    python docs/results/probe/diagnostics/diag_kick_fit.py RUN [--sigma 0.03]

For a `momentum: velocity` fit, on 16 fresh random-action episodes (seed 0), the filter's kick
p_{t+1} - p_t (t >= 1, where p_t is a displacement) is fitted by an MLP (scikit-learn, 2 x 128)
on the first 8 episodes and scored on the other 8:
  1. from q_t alone, from (q_t, a_t) and from (q_t, p_t, a_t) (q and p through q's first 8
     principal components): held-out R^2 in all, and of the parts along the state's velocity
     p_t and across it. A kick that q predicts needs no velocity-dependent force;
  2. the fitted kick from q iterated as the prior is, q_{t+1} = q_t + dt p_{t+1},
     p_{t+1} = p_t + kick(q_t), from filtered states every 4th step, scored as diag_rollout's
     open loop (|q - q_filter|^2 over q's variance) beside copy and a free particle. With
     --sigma, 4 noisy copies of the training states q + sigma eps are added with the target
     kick - eps / dt^2 (prior_noise's denoising target, p held), and q enters through 16
     components: a field fitted off the data as well as on it.
No constraint makes the fitted kick a gradient, so it bounds what any V(q) could do here.
"""
import argparse

import numpy as np
import torch
from sklearn.neural_network import MLPRegressor

from dreamsac.envs import env_kwargs, make_env
from dreamsac.evaluation.evaluate import EvalOptions, collect, episode_posterior
from dreamsac.runs import load_run

torch.set_num_threads(1)


def r2(pred, y):
    return 1 - float(((y - pred) ** 2).sum() / ((y - y.mean(0)) ** 2).sum())


def fit(x, y):
    return MLPRegressor(hidden_layer_sizes=(128, 128), max_iter=2000, random_state=0, early_stopping=True).fit(x, y)


def filtered_episodes(run, script, episodes=16):
    """A `momentum: velocity` fit's filter on fresh random-action episodes (env seed 0): the run's
    cfg and agent, the env, the episodes (`collect`), and per episode the posterior means'
    q (T, N D), p (T, N D) and the actions a (T-1, A), a_t leading from frame t to t+1."""
    cfg, agent, _ = load_run(run)
    if cfg.dreamsac.momentum != "velocity":
        raise SystemExit(f"{run}: {script} needs a dreamsac.momentum=velocity fit")
    env = make_env(cfg.env.name, seed=0, **env_kwargs(cfg))
    eps = collect(env, agent, EvalOptions(episodes=episodes, seed=0))
    h = agent.wm.dynamics.half
    qpa = []
    with torch.no_grad():
        for ep in eps:
            z = episode_posterior(agent.wm, ep)["mean"].float()                        # (T, N, Z)
            a = np.asarray(ep["action"][:len(ep["image"]) - 1], np.float32)            # (T-1, A): a_t
            qpa.append((z[:, :, :h].flatten(1).numpy(), z[:, :, h:].flatten(1).numpy(), a))
    return cfg, agent, env, eps, qpa


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("run")
    ap.add_argument("--sigma", type=float, default=0.0)
    args = ap.parse_args()
    cfg, agent, env, eps, eps_qpa = filtered_episodes(args.run, "diag_kick_fit")
    dt = agent.wm.dynamics.dt
    train, test = eps_qpa[:8], eps_qpa[8:]
    stack = lambda part, f: np.concatenate([f(*e) for e in part])
    q_of, p_of = (lambda q, p, a: q[1:-1]), (lambda q, p, a: p[1:-1])
    a_of, kick_of = (lambda q, p, a: a[1:]), (lambda q, p, a: p[2:] - p[1:-1])
    X, Y = stack(train, q_of), stack(train, kick_of)
    mu = X.mean(0)
    U = np.linalg.svd(X - mu, full_matrices=False)[2][:8]                              # (8, N D)
    feats = {"q": lambda s: (stack(s, q_of) - mu) @ U.T}
    feats["q, a"] = lambda s: np.concatenate([feats["q"](s), stack(s, a_of)], 1)
    feats["q, p, a"] = lambda s: np.concatenate([feats["q, a"](s), stack(s, p_of) @ U.T], 1)
    Yt, V = stack(test, kick_of), stack(test, p_of)
    V = V / np.linalg.norm(V, axis=1, keepdims=True).clip(1e-8)
    along = lambda k: (k * V).sum(1, keepdims=True) * V
    print(f"{args.run}: the filter's kick on 8 held-out episodes, {len(Yt)} steps")
    for name, f in feats.items():
        pred = fit(f(train), Y).predict(f(test))
        print(f"  kick from {name:<8} R^2 {r2(pred, Yt):.2f}; along the velocity {r2(along(pred), along(Yt)):.2f}; "
              f"across it {r2(pred - along(pred), Yt - along(Yt)):.2f}")

    if args.sigma > 0:
        noise = args.sigma * np.random.default_rng(0).standard_normal((4, *X.shape))
        X, Y = np.concatenate([X, *(X + e for e in noise)]), np.concatenate([Y, *(Y - e / dt ** 2 for e in noise)])
        U = np.linalg.svd(X - mu, full_matrices=False)[2][:16]
    model = fit((X - mu) @ U.T, Y)
    kick = lambda q: model.predict((q - mu) @ U.T)
    allq = np.concatenate([q for q, _, _ in test])
    var = ((allq - allq.mean(0)) ** 2).sum(1).mean()
    K, rules = 16, ("copy", "free", "fitted kick")
    err = {r: np.zeros(K) for r in rules}
    for q, p, _ in test:
        starts = np.arange(4, len(q) - K, 4)
        for r in rules:
            qq, pp = q[starts].copy(), p[starts].copy()
            for k in range(K):
                if r == "fitted kick":
                    pp = pp + kick(qq)
                if r != "copy":
                    qq = qq + dt * pp
                err[r][k] += ((qq - q[starts + k + 1]) ** 2).sum(1).mean() / var / len(test)
    print(f"  open loop of the kick fitted from q (sigma {args.sigma}), |q - q_filter|^2 over q's variance:")
    for r in rules:
        print(f"    {r:<12}" + "".join(f"  k={k}: {err[r][k - 1]:.3g}" for k in (1, 2, 4, 8, 16)))


if __name__ == "__main__":
    main()
