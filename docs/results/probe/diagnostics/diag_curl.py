"""Is the filter's change of momentum a gradient field of the coordinates? (results/README.md 7i;
a one-off diagnostic, not part of the package)

    python docs/results/probe/diagnostics/diag_curl.py RUN...

A separable H = |p|^2/2 + V(q) can only kick the momenta by dt (-dV/dq + g(q) a): a curl-free
field of q plus the control term. Along 8 fresh random-action episodes (the first 4 to fit, the
last 4 held out) take the posterior means, z = q's top-8 principal components (a rotation, so a
gradient field of q restricted to them stays one) scaled to unit variance, and y = the same
components of dp_t = p_{t+1} - p_t, rescaled so that a gradient field stays one. Ridge fits, each
with the control term c(z, a) = a (x) [1, z] and a ridge strength picked on the last training
episode:
    free2:      y = F(z) + c       F: every degree-2 polynomial field R^8 -> R^8 (360 terms + 8)
    gradient3:  y = -dV/dz + c     V: every polynomial of degree <= 3 (164 terms), so -dV/dz is
                                   one of those fields too, the curl-free ones: a nested pair
    free1, gradient2: the same pair one degree lower (linear fields; symmetric ones)
    free_zp2:   y = F(z, zp) + c   zp: p's top-8 components, degree 2 (a velocity-dependent force)
    control1:   y = b + c          the control term alone: what every field must beat
Which part of the velocity dependence (session 12), each nested in free_zp2:
    free2_p1:   y = F2(z) + L zp + c             + a force linear in the velocity
    free2_zp:   y = F2(z) + sum B_ij z_i zp_j + c + bilinear in position and velocity
    free2_pp:   y = F2(z) + sum C_ij zp_i zp_j + c + quadratic in the velocity (centripetal)
and which of it a non-separable H could give (-dH/dq for H of q and p; nested in free_zp2):
    metric3:      y = -d/dz [V(z) + 1/2 (zp + m)^T M(z) (zp + m)] + c   V of degree <= 3, M linear
                  in z, m any offset (zp is centred): a position-dependent mass, whose force is
                  quadratic in the velocity
    gradient_zp3: y = -d/dz F(z, zp) + c   F every polynomial of degree <= 3 in (z, zp)
and the prior's own kick (no fit). Prints held-out R^2, pooled over the 8 outputs. If the
gradient fit is close to the free one, dp is (nearly) conservative in the latent coordinates
and a learned V could represent it; if it is far below, no V(q) can."""
import itertools
import sys

import numpy as np
import torch
from sklearn.decomposition import PCA

from dreamsac.envs import env_kwargs, make_env
from dreamsac.evaluation.evaluate import EvalOptions, collect, episode_posterior
from dreamsac.runs import load_run
from dreamsac.world_model.hssm import bound_action
from dreamsac.world_model.integrators import control_force

torch.set_num_threads(1)
KINDS = ("control1", "free1", "gradient2", "free2", "gradient3", "free_zp2",
         "free2_p1", "free2_zp", "free2_pp", "metric3", "gradient_zp3")
ALPHAS = [1e-3, 1e-2, 1e-1, 1, 10, 100, 1e3, 1e4, 1e5]


def r2(y, yhat):
    return float(1 - ((y - yhat) ** 2).sum() / ((y - y.mean(0)) ** 2).sum())


def monomials(d, degree):
    """Exponent tuples of every monomial in d variables of degree 1..degree."""
    return [e for k in range(1, degree + 1) for c in itertools.combinations_with_replacement(range(d), k)
            for e in [tuple(c.count(i) for i in range(d))]]


def mono(z, e):
    return np.prod([z[:, i] ** k for i, k in enumerate(e) if k], axis=0) if any(e) else np.ones(len(z))


def d_mono(z, e, j):
    """d/dz_j of the monomial with exponents e."""
    if e[j] == 0:
        return np.zeros(len(z))
    e2 = list(e); e2[j] -= 1
    return e[j] * mono(z, e2)


def control(z, a):
    return (a[:, :, None] * np.hstack([np.ones((len(z), 1)), z])[:, None, :]).reshape(len(z), -1)


def design(kind, z, zp, a):
    """Rows (n * 8) x columns: the stacked regression of y.flatten() for each model; kind is
    one of KINDS (the module docstring says what each is)."""
    n, d = z.shape
    deg = int(kind[-1]) if kind[-1].isdigit() else 2
    c = control(z, a)                                          # (n, A (1 + d))
    per_out = lambda feats: np.einsum("jk,nf->njkf", np.eye(d), feats).reshape(n * d, d * feats.shape[1])
    if kind.startswith("control"):  # the trivial answer: the control term (and a constant) alone
        return per_out(np.hstack([np.ones((n, 1)), c]))
    if kind.startswith(("gradient", "metric")):
        x = z if kind[:-1] == "gradient" else np.hstack([z, zp])
        es = [e for e in monomials(x.shape[1], deg) if any(e[:d])]  # those that depend on z
        if kind.startswith("metric"):  # V(z) (zp-degree 0), and z_k zp_i zp_j, z_k zp_i: zp is centred, so
            # (zp + m)^T M(z) (zp + m) with M linear in z has both
            es = [e for e in es if sum(e[d:]) == 0 or (sum(e[d:]) in (1, 2) and sum(e[:d]) == 1)]
        grad = np.stack([np.stack([-d_mono(x, e, j) for e in es], -1) for j in range(d)], 1)  # (n, d, K)
        return np.hstack([grad.reshape(n * d, -1), per_out(c)])
    if kind.startswith("free2_"):  # a degree-2 field of z plus one kind of velocity term
        f2 = np.stack([mono(z, e) for e in monomials(d, 2)], -1)
        extra = {"p1": zp,
                 "zp": (z[:, :, None] * zp[:, None, :]).reshape(n, -1),
                 "pp": np.stack([mono(zp, e) for e in monomials(d, 2) if sum(e) == 2], -1)}[kind[6:]]
        return per_out(np.hstack([f2, extra, np.ones((n, 1)), c]))
    x = np.hstack([z, zp]) if kind.startswith("free_zp") else z
    feats = np.stack([mono(x, e) for e in monomials(x.shape[1], deg)], -1)
    return per_out(np.hstack([feats, np.ones((n, 1)), c]))


def ridge(X, y, alpha):
    return np.linalg.solve(X.T @ X + alpha * np.eye(X.shape[1]), X.T @ y)


def fit(kind, train, val, test):
    Xtr, Xva, Xte = (design(kind, *s[:3]) for s in (train, val, test))
    ytr, yva = train[3].reshape(-1), val[3].reshape(-1)
    best = max(ALPHAS, key=lambda al: r2(yva.reshape(-1, 8), (Xva @ ridge(Xtr, ytr, al)).reshape(-1, 8)))
    Xall = np.vstack([Xtr, Xva]); yall = np.concatenate([ytr, yva])
    return (Xte @ ridge(Xall, yall, best)).reshape(-1, 8), best


if __name__ == "__main__":
    for run in sys.argv[1:]:
        cfg, agent, _ = load_run(run)
        env = make_env(cfg.env.name, seed=0, **env_kwargs(cfg))
        eps = collect(env, agent, EvalOptions(episodes=8, seed=0))
        dyn = agent.wm.dynamics
        Q, P, DP, A, KICK = [], [], [], [], []
        with torch.no_grad():
            for ep in eps:
                zz = episode_posterior(agent.wm, ep)["mean"].float()               # (T, N, Z)
                a = bound_action(torch.as_tensor(ep["action"][:len(ep["image"]) - 1]).float())
                q, p = zz[:-1].split(dyn.half, -1)
                field = dyn.vector_field(zz[:-1])
                kick = dyn.dt * (field[..., dyn.half:] + control_force(dyn.input_matrix, q, a))
                Q.append(q.flatten(1).numpy()); P.append(p.flatten(1).numpy()); A.append(a.numpy())
                DP.append((zz[1:, :, dyn.half:] - p).flatten(1).numpy()); KICK.append(kick.flatten(1).numpy())
        parts = {"train": range(0, 3), "val": range(3, 4), "test": range(4, 8)}
        cat = lambda xs, part: np.concatenate([xs[i] for i in parts[part]])
        pq = PCA(8).fit(cat(Q, "train")); pp = PCA(8).fit(cat(P, "train"))
        sq, sp = np.sqrt(pq.explained_variance_), np.sqrt(pp.explained_variance_)
        # z' = z / s: a gradient field y = -dV/dz becomes y' = s y = -dV/dz' (so fit y', score y)
        data = {k: (pq.transform(cat(Q, k)) / sq, pp.transform(cat(P, k)) / sp, cat(A, k),
                    (cat(DP, k) @ pq.components_.T) * sq) for k in parts}
        y_test = data["test"][3] / sq
        out = {}
        for kind in KINDS:
            pred, alpha = fit(kind, data["train"], data["val"], data["test"])
            out[kind] = round(r2(y_test, pred / sq), 3)
            out[kind + " alpha"] = alpha
        out["prior kick"] = round(r2(y_test, cat(KICK, "test") @ pq.components_.T), 3)
        out["share of dp in q's 8 PCs"] = round(float(((cat(DP, "test") @ pq.components_.T) ** 2).sum()
                                                     / (cat(DP, "test") ** 2).sum()), 3)
        print(run, "held-out R^2:", out, flush=True)
