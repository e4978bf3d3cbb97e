"""Can the run's H architecture represent the force its filter asks for? (results/README.md 7n;
a one-off diagnostic, not part of the package)

    python docs/results/probe/diagnostics/diag_hfit.py RUN [--episodes 24] [--steps 3000]

For a `momentum: velocity` fit (H = |p|^2/2 + V(q), stepped momentum first) the prior's kick is
    dp_t = p_{t+1} - p_t = dt (-dV/dq(q_t) + g(q_t) a_t),
so its V and g can be fitted to the filter's own (q_t, a_t, dp_t) by plain regression, with no
KL, no sampling and no encoder in the way. Along fresh random-action episodes (seed 0; the first
2/3 to fit, the next 1/6 to stop early, the last 1/6 held out) take the posterior means and fit,
by Adam on the mean squared error of dp over every slot and coordinate:
    trained       the run's own V and g, not fitted (its prior's kick)
    trained+fit   the run's own V and g, fitted from where the run left them
    lie           a fresh Lie Transformer V of the run's size (h_layers, h_width) and a fresh g
    lie_big       a fresh Lie Transformer V, 2 layers of width 128, and a fresh g
    mlp           a fresh MLP V (hamiltonian: mlp; 2 layers of 128) and a fresh g
    g_only        no V: g(q) a alone (what every V must add to)
Prints the held-out R^2 of dp, pooled over all outputs, and on q's top-8 principal components
(the numbers diag_curl.py's polynomial fields give). If a fresh V reaches the polynomial fields'
R^2 by regression but the run's training did not, the architecture can hold the force and what
failed is the training signal; if no V does, the architecture is the limit.
"""
import argparse
import copy

import torch
from sklearn.decomposition import PCA

from dreamsac.envs import env_kwargs, make_env
from dreamsac.evaluation.evaluate import EvalOptions, collect, episode_posterior
from dreamsac.runs import load_run
from dreamsac.world_model.hamiltonian import InputMatrix, InvariantHamiltonian, MLPHamiltonian
from dreamsac.world_model.hssm import bound_action
from dreamsac.world_model.integrators import control_force

torch.set_num_threads(1)


def kick(V, g, q, a, dt, create_graph):
    """dt (-dV/dq + g(q) a): (n, N, D) each; V None = g alone."""
    force = control_force(g, q, a)
    if V is None:
        return dt * force
    q = q.detach().requires_grad_(True)
    dv = torch.autograd.grad(V.potential_energy(q).sum(), q, create_graph=create_graph)[0]
    return dt * (force - dv)


def r2(y, yhat):
    return float(1 - ((y - yhat) ** 2).sum() / ((y - y.mean(0)) ** 2).sum())


def fit(V, g, data, dt, steps, lr=1e-3, batch=512, seed=0):
    """Adam on the dp MSE; the parameters of the best validation loss (checked every 50 steps)."""
    params = [p for m in (V, g) if m is not None for p in m.parameters()]
    for p in params:
        p.requires_grad_(True)
    opt = torch.optim.Adam(params, lr=lr)
    gen = torch.Generator().manual_seed(seed)
    (q, a, y), (qv, av, yv) = data["train"], data["val"]
    best, best_state, best_step, curve = float("inf"), None, 0, {}
    var_v = float(((yv - yv.mean(0)) ** 2).mean())
    for step in range(steps + 1):
        if step % 50 == 0:
            loss_v = float(((kick(V, g, qv, av, dt, False) - yv) ** 2).mean().detach())
            if step in (100, 500, 1000) or step == steps:
                curve[step] = round(1 - loss_v / var_v, 3)                              # validation R^2
            if loss_v < best:
                best, best_state, best_step = loss_v, copy.deepcopy([m.state_dict() if m is not None else None for m in (V, g)]), step
        if step == steps:
            break
        i = torch.randint(len(q), (batch,), generator=gen)
        loss = ((kick(V, g, q[i], a[i], dt, True) - y[i]) ** 2).mean()
        opt.zero_grad()
        loss.backward()
        opt.step()
    for m, s in zip((V, g), best_state):
        if m is not None:
            m.load_state_dict(s)
    return best_step, curve


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("run")
    ap.add_argument("--episodes", type=int, default=24)
    ap.add_argument("--steps", type=int, default=3000)
    args = ap.parse_args()
    cfg, agent, _ = load_run(args.run)
    dyn, s = agent.wm.dynamics, cfg.dreamsac
    if s.momentum != "velocity":
        raise SystemExit(f"{args.run}: diag_hfit needs a dreamsac.momentum=velocity fit (its dp is the kick of V alone)")
    env = make_env(cfg.env.name, seed=0, **env_kwargs(cfg))
    eps = collect(env, agent, EvalOptions(episodes=args.episodes, seed=0))
    rows = []
    with torch.no_grad():
        for ep in eps:
            z = episode_posterior(agent.wm, ep)["mean"].float()                      # (T, N, Z)
            q, p = z.split(dyn.half, -1)
            a = bound_action(torch.as_tensor(ep["action"][:len(ep["image"]) - 1]).float())
            rows.append((q[:-1], a, p[1:] - p[:-1]))                                 # dp_t: (T-1, N, D)
    n = len(rows)
    parts = {"train": range(0, 2 * n // 3), "val": range(2 * n // 3, 5 * n // 6), "test": range(5 * n // 6, n)}
    data = {k: tuple(torch.cat([rows[i][j] for i in r]) for j in range(3)) for k, r in parts.items()}
    qt, at, yt = data["test"]
    flat = lambda x: x.flatten(1).numpy()
    pca = PCA(8).fit(flat(data["train"][0]))
    N, D, A = dyn.slots, dyn.half, at.shape[-1]

    def score(V, g):
        pred = flat(kick(V, g, qt, at, dyn.dt, False).detach())
        y = flat(yt)
        return round(r2(y, pred), 3), round(r2(y @ pca.components_.T, pred @ pca.components_.T), 3)

    torch.manual_seed(0)
    fresh_g = lambda: InputMatrix(D, A, s.g_hidden)
    candidates = {
        "trained": None,
        "trained+fit": (copy.deepcopy(dyn.hamiltonian), copy.deepcopy(dyn.input_matrix)),
        "lie": (InvariantHamiltonian(N, D, s.h_layers, s.h_heads, s.h_width, kinetic="quadratic"), fresh_g()),
        "lie_big": (InvariantHamiltonian(N, D, 2, 4, 128, kinetic="quadratic"), fresh_g()),
        "mlp": (MLPHamiltonian(N, D, 128, 2, kinetic="quadratic"), fresh_g()),
        "g_only": (None, fresh_g()),
    }
    print(f"{args.run}: {len(data['train'][0])} / {len(data['val'][0])} / {len(qt)} steps (fit / stop / held out), "
          f"dp variance {float(yt.var(0).sum()):.3g}", flush=True)
    for name, models in candidates.items():
        if models is None:
            V, g = dyn.hamiltonian, dyn.input_matrix
        else:
            V, g = models
            best_step, curve = fit(V, g, data, dyn.dt, args.steps)
        full, pcs = score(V, g)
        note = "" if models is None else f"  (best at step {best_step}; validation R^2 by step {curve})"
        print(f"  {name:<12} held-out R^2 of dp: all {full:+.3f}, q's top-8 PCs {pcs:+.3f}{note}", flush=True)


if __name__ == "__main__":
    main()
