"""How smooth are the filter's positions? (results/README.md 7m; a one-off diagnostic, not part
of the package)

    python docs/results/probe/diagnostics/diag_jitter.py RUN...

`dreamsac.momentum: velocity` makes the momentum the positions' first difference, and the force
H must explain their second. That works if the filtered q_t moves as smoothly as the bodies. Along
8 fresh random-action episodes (seed 0), with z = the posterior means' q projected on its top-8
principal components (for DreamerV3, which has no q, its posterior's class probabilities)
(fitted on the first 4 episodes; not rescaled, so the sums below weigh each
direction by its variance, and directions of little variance, noise or not, count little):
    roughness   sum var(d2 z) / sum var(d z), d the difference along time within an episode:
                small for a smooth path sampled finely (about (omega dt)^2 for a swing of
                frequency omega), 3 for white noise (var d2 = 6 s^2, var d = 2 s^2)
    top2        the same on the top-2 components alone (a pendulum's bob moves in a plane)
    h           the same for the GRU state h (its top-8 components), smooth by construction
    truth       the same for the bodies' true positions (`readout_target`'s position columns),
                the value a filter that follows the bodies exactly would give
    pos_r2      held-out R^2 (last 4 episodes) of a ridge read-out of the true positions from z,
                fitted on the first 4: the chart does hold the positions
    acc_r2      held-out R^2 of a ridge read-out of the *true* second difference of the positions
                from d2 z: how much of the filter's acceleration is the bodies'
"""
import sys

import numpy as np
import torch
from sklearn.decomposition import PCA
from sklearn.linear_model import Ridge

from dreamsac.envs import env_kwargs, make_env
from dreamsac.evaluation.evaluate import EvalOptions, collect, episode_posterior, readout_target
from dreamsac.runs import load_run

sys.path.insert(0, __file__.rsplit("/", 1)[0])
from diag_curl import r2  # noqa: E402

torch.set_num_threads(1)


def roughness(series: list[np.ndarray]) -> float:
    """sum var(d2 x) / sum var(d x), pooled over episodes; series: (T, k) each."""
    d1 = np.concatenate([np.diff(x, 1, 0) for x in series])
    d2 = np.concatenate([np.diff(x, 2, 0) for x in series])
    return float(d2.var(0).sum() / d1.var(0).sum())


def heldout_r2(x_fit, y_fit, x_test, y_test) -> float:
    pred = Ridge(alpha=1e-3).fit(np.concatenate(x_fit), np.concatenate(y_fit)).predict(np.concatenate(x_test))
    return r2(np.concatenate(y_test), pred)


if __name__ == "__main__":
    rng, t = np.random.default_rng(0), np.arange(250)[:, None]
    print("controls: white noise", round(roughness([rng.normal(size=(250, 8)) for _ in range(8)]), 3),
          "(3 expected); a swing of 0.2 rad per step", round(roughness([np.sin(0.2 * t + rng.uniform(0, 6, 8))]), 4),
          "(0.04 expected)", flush=True)
    for run in sys.argv[1:]:
        cfg, agent, _ = load_run(run)
        env = make_env(cfg.env.name, seed=0, **env_kwargs(cfg))
        eps = collect(env, agent, EvalOptions(episodes=8, seed=0))
        dyn = agent.wm.dynamics
        with torch.no_grad():
            posts = [episode_posterior(agent.wm, ep) for ep in eps]
            # DreamSAC: the slots' q; DreamerV3 (no q): its posterior's class probabilities
            qs = [post["mean"].float()[..., :dyn.half].flatten(1).numpy() if "mean" in post
                  else torch.softmax(post["logits"].float(), -1).flatten(1).numpy() for post in posts]
            hs = [post["deter"].float().numpy() for post in posts]
        pca = PCA(8).fit(np.concatenate(qs[:4]))
        zs = [pca.transform(q) for q in qs]                                                # (T, 8) each
        pos = []
        for ep in eps:
            target = readout_target(env, ep["state"])                                    # (T, 2K + dim)
            pos.append(target[:, :target.shape[1] - env.unwrapped.dim])                  # (T, 2K)
        acc = [np.diff(x, 2, 0) for x in pos]
        hpca = PCA(8).fit(np.concatenate(hs[:4]))
        out = {"roughness": round(roughness(zs), 4), "h": round(roughness([hpca.transform(h) for h in hs]), 4), "top2": round(roughness([z[:, :2] for z in zs]), 4),
               "truth": round(roughness(pos), 4),
               "pos_r2": round(heldout_r2(zs[:4], pos[:4], zs[4:], pos[4:]), 3),
               "acc_r2": round(heldout_r2([np.diff(z, 2, 0) for z in zs[:4]], acc[:4],
                                          [np.diff(z, 2, 0) for z in zs[4:]], acc[4:]), 3)}
        print(run, out, flush=True)
