"""Are the filter's (q, p) canonical coordinates of *some* Hamiltonian? (results/README.md 7l;
a one-off diagnostic, not part of the package)

    python docs/results/probe/diagnostics/diag_canonical.py [--truth cartesian] [--episodes 8] RUN...

7i/7j fitted the filter's change of momentum alone. A Hamiltonian prior must explain both halves
of the step with one function F(q, p):  dq = dt dF/dp,  dp = -dt dF/dq + dt g(q) a.  Along 8
fresh random-action episodes (the first 3/8 to fit, the next 1/8 to pick each ridge strength,
the last half held out; --episodes sets how many) take the posterior means and one canonical change of coordinates for both halves:
R = q's top-8 principal directions, z = R q / s and w = s (R p) (s = the components' std), so
that a Hamiltonian flow in (q, p) restricted to these directions stays one in (z, w). The
targets are the filter's one-step changes (dz, dw); the control term c(z, a) = a (x) [1, z] is
added to the dw half of every model. Ridge fits:
    control:       dz = b,           dw = b' + c         what every model must beat
    free1, free2:  dz = G(z, w),     dw = F(z, w) + c    any polynomial field of degree 1 / 2
    hamiltonian2, hamiltonian3:  dz = dF/dw, dw = -dF/dz + c   F every polynomial of degree 2 / 3
                   in (z, w): the Hamiltonian fields among free1 / free2 (a nested pair)
    hamiltonian4:  the same with F of degree 4 (and free3, its free counterpart, where 2D <= 8)
    metric4:       the same with F = V(z) + w^T M(z) w / 2: V of degree <= 4, M of degree <= 2 (the
                   class of `dreamsac.kinetic: metric`, which holds Dirac's F below)
    separable3:    the same with F = K(w) + V(z) (no product of z and w)
    velocity3:     the same with F = k |p|^2 / 2 + V(z), one scale k: the quadratic kinetic's
                   (|p|^2 = sum_i w_i^2 / s_i^2 within these directions)
    hamiltonian3_dp: hamiltonian3 fitted to dw alone, scored on both: the dz its F implies
and the learned prior's own step (no fit). Every design's columns are scaled to unit norm
before the ridge, so that the penalty treats every term alike. Prints held-out R^2 of dz, of dw, and of both
(pooled, in the unscaled principal components). If hamiltonian3 comes close to free2 on both
halves, one F explains the filter's flow and a learned H could; if it fits dw only at the cost
of dz (or the other way), these (q, p) are not canonical for any H.

--truth cartesian replaces the posterior by the pendulum's true state along the same episodes,
as the bob's position and m times its velocity in the plane (a control: what the test says of a
known system seen, as a camera sees it, in coordinates where it is constrained). Its flow is
the Hamiltonian flow of F = |p|^2/2m + V(q) + mu(q, p) (|q|^2 - l^2) / 2 on the circle (Dirac's
multiplier mu, the rod's tension, is quadratic in p): a quartic, not a cubic. (The angle itself
is no control here: under random actions the held-out swings leave the fitted range, where no
polynomial in theta extrapolates.) D = min(8, the coordinates' dimension)."""
import sys

import numpy as np
import torch
from sklearn.decomposition import PCA

from dreamsac.envs import env_kwargs, make_env
from dreamsac.evaluation.evaluate import EvalOptions, collect, episode_posterior
from dreamsac.runs import load_run
from dreamsac.world_model.hssm import bound_action
from dreamsac.world_model.integrators import control_force

sys.path.insert(0, __file__.rsplit("/", 1)[0])
from diag_curl import control, d_mono, mono, monomials, r2, ridge  # noqa: E402

torch.set_num_threads(1)
args = sys.argv[1:]
opt = {k: args[args.index(k) + 1] for k in ("--truth", "--episodes") if k in args}
runs = [a for i, a in enumerate(args) if a not in opt and (i == 0 or args[i - 1] not in opt)]
truth, EPISODES = opt.get("--truth"), int(opt.get("--episodes", 8))
ALPHAS = [10.0 ** k for k in range(-9, 2)]  # for unit-norm columns
KINDS = ("control", "free1", "hamiltonian2", "free2", "hamiltonian3", "free3", "hamiltonian4",
         "metric4", "separable3", "velocity3", "hamiltonian3_dp")


def true_coordinates(env, state: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """--truth cartesian: the bob's position and m times its velocity, (T, 2) each, from the
    pendulum's true states (T, 2) = (theta, p_theta)."""
    theta, p = state[:, 0], state[:, 1]
    u = env.unwrapped
    omega = p / (u.m * u.l ** 2)
    pos = u.l * np.stack([np.sin(theta), -np.cos(theta)], -1)
    vel = u.l * omega[:, None] * np.stack([np.cos(theta), np.sin(theta)], -1)
    return pos, u.m * vel


def design(kind, z, w, a, s):
    """Rows (n * 2D): the stacked regression of [dz, dw].flatten(); columns per kind (the module
    docstring says what each is)."""
    n = len(z)
    x = np.hstack([z, w])                                            # (n, 2D)
    c = control(z, a)                                                # (n, A (1 + D))
    ctrl = np.zeros((n, 2 * D, D * c.shape[1]))                      # c enters dw only
    ctrl[:, D:] = np.einsum("jk,nf->njkf", np.eye(D), c).reshape(n, D, -1)
    per_out = lambda f: np.einsum("jk,nf->njkf", np.eye(2 * D), f).reshape(n, 2 * D, -1)
    if kind == "control":
        cols = [per_out(np.ones((n, 1)))]
    elif kind.startswith("free"):
        feats = np.stack([mono(x, e) for e in monomials(2 * D, int(kind[-1]))], -1)
        cols = [per_out(np.hstack([feats, np.ones((n, 1))]))]
    else:
        es = monomials(2 * D, 3 if kind.startswith("hamiltonian3") else int(kind[-1]))
        if kind.startswith("metric"):  # w-degree 0 (V), or 2 with z-degree <= 2 (the mass)
            es = [e for e in es if sum(e[D:]) == 0 or (sum(e[D:]) == 2 and sum(e[:D]) <= 2)]
        if kind.startswith("separable"):
            es = [e for e in es if not (any(e[:D]) and any(e[D:]))]
        if kind.startswith("velocity"):  # V(z) plus one kinetic scale: |w|^2 as a single column
            es = [e for e in es if not any(e[D:])]
        # the symplectic gradient (dF/dw, -dF/dz) of each monomial: (n, 2D, K)
        sg = lambda e: np.stack([d_mono(x, e, D + j) for j in range(D)] + [-d_mono(x, e, j) for j in range(D)], 1)
        cols = [np.stack([sg(e) for e in es], -1)]
        if kind.startswith("velocity"):
            # d/dw of sum_i w_i^2 / (2 s_i^2) = w / s^2
            cols.append(np.concatenate([w / s ** 2, np.zeros_like(z)], 1)[:, :, None])
    return np.concatenate(cols + [ctrl], -1).reshape(n * 2 * D, -1)


def scores(y, pred, s):
    """Held-out R^2 of dz, dw and both, with y and pred in scaled (z, w) units and scored in the
    unscaled principal components (dz s, dw / s)."""
    y, pred = y.reshape(-1, 2 * D), pred.reshape(-1, 2 * D)
    u = np.concatenate([s, 1 / s])
    y, pred = y * u, pred * u
    return {"dq": round(r2(y[:, :D], pred[:, :D]), 3), "dp": round(r2(y[:, D:], pred[:, D:]), 3),
            "both": round(r2(y, pred), 3)}


for run in runs:
    cfg, agent, _ = load_run(run)
    env = make_env(cfg.env.name, seed=0, **env_kwargs(cfg))
    eps = collect(env, agent, EvalOptions(episodes=EPISODES, seed=0))
    dyn = agent.wm.dynamics
    Q, P, A, PRIOR = [], [], [], []
    with torch.no_grad():
        for ep in eps:
            zz = episode_posterior(agent.wm, ep)["mean"].float()               # (T, N, Z)
            a = bound_action(torch.as_tensor(ep["action"][:len(ep["image"]) - 1]).float())
            q, p = zz.split(dyn.half, -1)                                      # (T, N, Z/2) each
            field = dyn.vector_field(zz[:-1])
            step = dyn.dt * torch.cat([field[..., :dyn.half], field[..., dyn.half:]
                                       + control_force(dyn.input_matrix, q[:-1], a)], -1)
            Q.append(q.flatten(1).numpy()); P.append(p.flatten(1).numpy()); A.append(a.numpy())
            PRIOR.append(step)
            if truth == "cartesian":
                Q[-1], P[-1] = true_coordinates(env, ep["state"])
            elif truth:
                sys.exit(f"--truth {truth}: the only control is cartesian")
    D = min(8, Q[0].shape[1])
    n_fit, n_val = max(1, 3 * EPISODES // 8), max(1, EPISODES // 8)
    parts = {"train": range(0, n_fit), "val": range(n_fit, n_fit + n_val), "test": range(EPISODES // 2, EPISODES)}
    pca = PCA(D).fit(np.concatenate([Q[i][:-1] for i in parts["train"]]))
    R, s = pca.components_, np.sqrt(pca.explained_variance_)                # (D, Z/2 N), (D,)
    zw = lambda q, p: (((q - pca.mean_) @ R.T) / s, (p @ R.T) * s)         # the canonical change
    data = {}
    for k, idx in parts.items():
        rows = []
        for i in idx:
            z, w = zw(Q[i], P[i])                                           # (T, D) each
            rows.append((z[:-1], w[:-1], A[i], np.hstack([z[1:] - z[:-1], w[1:] - w[:-1]])))
        data[k] = [np.concatenate(c) for c in zip(*rows)]
    out = {}
    for kind in KINDS:
        if kind == "free3" and 2 * D > 8:  # (2D)^3 / 6 terms per output: too many to fit here
            continue
        X = {k: design(kind, *data[k][:3], s) for k in parts}
        norm = np.linalg.norm(np.vstack([X["train"], X["val"]]), axis=0) + 1e-12
        X = {k: v / norm for k, v in X.items()}
        y = {k: data[k][3].reshape(-1) for k in parts}
        fit_rows = {k: np.ones(len(y[k]), bool) for k in parts}
        if kind.endswith("_dp"):  # fit the dw rows alone
            fit_rows = {k: np.tile(np.arange(2 * D) >= D, len(y[k]) // (2 * D)) for k in parts}
        Xf = {k: X[k][fit_rows[k]] for k in parts}
        yf = {k: y[k][fit_rows[k]] for k in parts}
        best = max(ALPHAS, key=lambda al: r2(yf["val"], Xf["val"] @ ridge(Xf["train"], yf["train"], al)))
        coef = ridge(np.vstack([Xf["train"], Xf["val"]]), np.concatenate([yf["train"], yf["val"]]), best)
        out[kind] = scores(y["test"], X["test"] @ coef, s)
    if not truth:  # the learned prior's own step, in the same coordinates
        prior = []
        for i in parts["test"]:
            st = PRIOR[i].flatten(1).numpy().reshape(len(PRIOR[i]), 2, -1)  # (T-1, 2, Z/2 N)
            prior.append(np.hstack([(st[:, 0] @ R.T) / s, (st[:, 1] @ R.T) * s]))
        out["prior"] = scores(data["test"][3], np.concatenate(prior), s)
    print(run, f"truth={truth}" if truth else "", "held-out R^2 (dq / dp / both):", out, flush=True)
