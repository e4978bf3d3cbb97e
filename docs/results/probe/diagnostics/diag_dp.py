"""What does the filter's change of momentum, dp_t = p_{t+1} - p_t (posterior means), depend on?
Held-out R^2 (ridge, fit on the first half of 8 fresh episodes) of dp from degree-2 polynomial
features of the top-8 principal components of q alone, and of (q, p), and the R^2 of the
prior's own kick dt (-dH/dq + g(q) a). A separable H = |p|^2/2 + V(q) can only produce a kick
that is a function of q (and a): if (q, p) explains dp far better than q, the latent's
momentum change is velocity-dependent (e.g. the centripetal term of a curved embedding of the
angle), which no V(q) with unit mass can fit."""
import sys, numpy as np, torch
from sklearn.decomposition import PCA
from sklearn.linear_model import Ridge
from sklearn.preprocessing import PolynomialFeatures, StandardScaler
from sklearn.pipeline import make_pipeline
from dreamsac.runs import load_run
from dreamsac.envs import make_env, env_kwargs
from dreamsac.evaluation.evaluate import EvalOptions, collect, episode_posterior
from dreamsac.world_model.integrators import control_force
from dreamsac.world_model.hssm import bound_action
torch.set_num_threads(1)

def r2(y, yhat):
    return 1 - ((y - yhat) ** 2).sum() / ((y - y.mean(0)) ** 2).sum()

for run in sys.argv[1:]:
    cfg, agent, _ = load_run(run)
    env = make_env(cfg.env.name, seed=0, **env_kwargs(cfg))
    eps = collect(env, agent, EvalOptions(episodes=8, seed=0))
    dyn = agent.wm.dynamics
    Q, P, DP, KICK, DQ, DRIFT = [], [], [], [], [], []
    with torch.no_grad():
        for ep in eps:
            z = episode_posterior(agent.wm, ep)["mean"].float()                 # (T, N, Z)
            a = bound_action(torch.as_tensor(ep["action"][:len(ep["image"]) - 1]).float())
            q, p = z[:-1].split(dyn.half, -1)
            field = dyn.vector_field(z[:-1])
            kick = dyn.dt * (field[..., dyn.half:] + control_force(dyn.input_matrix, q, a))
            Q.append(q.flatten(1).numpy()); P.append(p.flatten(1).numpy())
            DP.append((z[1:, :, dyn.half:] - p).flatten(1).numpy()); KICK.append(kick.flatten(1).numpy())
            DQ.append((z[1:, :, :dyn.half] - q).flatten(1).numpy()); DRIFT.append((dyn.dt * field[..., :dyn.half]).flatten(1).numpy())
    half = len(eps) // 2
    split = lambda xs: (np.concatenate(xs[:half]), np.concatenate(xs[half:]))
    (q1, q2), (p1, p2), (d1, d2), (k1, k2) = split(Q), split(P), split(DP), split(KICK)
    (dq1, dq2), (dr1, dr2) = split(DQ), split(DRIFT)
    out = {}
    for name, (x1, x2) in {"q": (q1, q2), "q,p": (np.hstack([q1, p1]), np.hstack([q2, p2]))}.items():
        for deg in (1, 2):
            m = make_pipeline(StandardScaler(), PCA(8), PolynomialFeatures(deg), Ridge(1.0)).fit(x1, d1)
            out[f"dp~{name} deg{deg}"] = round(float(r2(d2, m.predict(x2))), 3)
    pq, pp = PCA(8).fit(q1), PCA(8).fit(p1)
    zq1, zq2, zp1, zp2 = pq.transform(q1), pq.transform(q2), pp.transform(p1), pp.transform(p2)
    outer = lambda a, b: (a[:, :, None] * b[:, None, :]).reshape(len(a), -1)
    feats = {"q2+p": lambda zq, zp: np.hstack([zq, outer(zq, zq), zp]),
             "q2+p+pp": lambda zq, zp: np.hstack([zq, outer(zq, zq), zp, outer(zp, zp)]),
             "q2+p+qp": lambda zq, zp: np.hstack([zq, outer(zq, zq), zp, outer(zq, zp)])}
    for name, f in feats.items():
        m = make_pipeline(StandardScaler(), Ridge(1.0)).fit(f(zq1, zp1), d1)
        out[f"dp~{name}"] = round(float(r2(d2, m.predict(f(zq2, zp2)))), 3)
    out["dp~prior kick"] = round(float(r2(d2, k2)), 3)
    out["dq~prior drift"] = round(float(r2(dq2, dr2)), 3)
    pca = PCA(4).fit(q1)
    out["q PCA var (4)"] = [round(float(v), 3) for v in pca.explained_variance_ratio_]
    print(run, out, flush=True)
