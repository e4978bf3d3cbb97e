"""Why does a one-step-good prior run off when iterated? (results/README.md 7o; a one-off
diagnostic, not part of the package)

    python docs/results/probe/diagnostics/diag_rollout.py RUN [--episodes 8] [--horizon 16] [--fresh-v]

For a `momentum: velocity` fit the prior mean is the Stoermer-Verlet map
    q_{t+1} = 2 q_t - q_{t-1} + dt^2 (-dV/dq(q_t) + g(q_t) a_t),
whose linearisation at q has the one-step matrix [[2I - dt^2 K, -I], [I, 0]], K = d^2V/dq^2.
It is stable along an eigenvector of K only for 0 <= dt^2 k <= 4: above 4 the step overshoots
and the error grows by a factor |1 - dt^2 k/2 - sqrt(...)| > 1 every step; below 0 (a hill of V)
it grows as exp(sqrt(-k) dt t). Along fresh random-action episodes (seed 0) of the filter:

  1. the spectrum of K at the filter's positions: how often dt^2 k leaves [0, 4], and how much of
     the data's variance lies along the eigenvectors of each kind (a hill the data never moves
     along is one that nothing in the one-step loss shaped), globally and along each state's own
     velocity (the data's local tangent: the global spread also covers directions normal to a
     curved trajectory);
  2. the filter's kick p_{t+1} - p_t split along each state's velocity and across it (a curved
     path's centripetal acceleration is across its velocity): each part's share, and the prior's R^2 on it;
  3. the open loop of the prior mean from each filtered (q_t0, p_t0) with the recorded actions,
     against the filter's own q_{t0+k}, as a share of q's variance (1 = as far as a random
     filtered state), next to three rules of the trivial kind:
        copy      q held at q_t0
        free      V = 0, g = 0: q moves on with the filter's last velocity p_t0
        own       the run's V and g (what `dreamsac evaluate` decodes)
        own, p=0  the run's V and g from rest (p_t0 = 0)
  4. the tangent map of K prior steps along the filter's own trajectory (each step's Jacobian
     taken at the filtered state): its largest singular value says how much the prior's own
     dynamics amplifies an error while the state is still on the data (a free particle's grows
     as K dt; per-state hills of V need not mean growth, since V also turns the motion);
  5. how far each open loop is from the data: the distance of its q to the nearest filtered q of
     the other episodes, over the same distance for the filter's own q (1 = on the data).
With --fresh-v, V is the run's H_phi at its initialisation (the run's seed) on the trained filter's
states: how many hills a V that no data shaped has there (7p).
"""
import argparse

import numpy as np
import torch

from dreamsac.envs import env_kwargs, make_env
from dreamsac.evaluation.evaluate import EvalOptions, collect, episode_posterior
from dreamsac.runs import load_run
from dreamsac.world_model.hssm import bound_action

torch.set_num_threads(1)


def hessian_spectrum(dyn, q):
    """Eigenvalues (n, N D) and eigenvectors (n, N D, N D) of d^2V/dq^2 at each q (n, N, D)."""
    flat = q.flatten(1)
    shape = q.shape[1:]
    V = lambda x: dyn.hamiltonian.potential_energy(x.reshape(1, *shape)).sum()
    hs = [torch.autograd.functional.hessian(V, x) for x in flat]
    return torch.linalg.eigh(torch.stack(hs))


@torch.no_grad()
def open_loop(dyn, q0, p0, actions, rule):
    """q over K steps (K, n, N, D) from (q0, p0) (n, N, D) with actions (K, n, A)."""
    dt, q, p, out = dyn.dt, q0, p0, []
    if rule == "own, p=0":
        p = torch.zeros_like(p0)
    for a in actions:
        if rule == "copy":
            pass
        elif rule == "free":
            q = q + dt * p
        else:  # the prior mean that `dreamsac evaluate` decodes
            q, p = dyn.flow(torch.cat([q, p], -1), a).split(dyn.half, -1)
        out.append(q)
    return torch.stack(out)


@torch.no_grad()
def kick_split(dyn, qs, acts):
    """The filter's kick p_{t+1} - p_t and the prior's (the flow's p minus p_t), split along the
    state's velocity v = p_t / |p_t| (over all slots together) and across it, for t >= 1 (p_t a
    displacement): each part's share of the filter's kick (sum of squares) and the prior's R^2
    on it, 1 - |filter - prior|^2 / |filter - its mean|^2 pooled over steps and coordinates."""
    h, parts = dyn.half, {"along": [[], []], "across": [[], []]}
    for z, a in zip(qs, acts):
        cur, nxt = z[1:-1], z[2:]                                                        # (T-2, N, Z)
        p = cur[:, :, h:].flatten(1)
        v = p / p.norm(dim=1, keepdim=True).clamp_min(1e-8)                              # (T-2, N D)
        seen = (nxt[:, :, h:] - cur[:, :, h:]).flatten(1)
        pred = (dyn.flow(cur, a[1:])[:, :, h:] - cur[:, :, h:]).flatten(1)
        for k, x in (("along", 0), ("across", 1)):
            for i, kick in enumerate((seen, pred)):
                along = (kick * v).sum(1, keepdim=True) * v
                parts[k][i].append(along if x == 0 else kick - along)
    total = sum(float((torch.cat(parts[k][0]) ** 2).sum()) for k in parts)
    out = {}
    for k, (seen, pred) in parts.items():
        seen, pred = torch.cat(seen), torch.cat(pred)
        r2 = 1 - float(((seen - pred) ** 2).sum() / ((seen - seen.mean(0)) ** 2).sum())
        out[k] = (float((seen ** 2).sum()) / total, r2)
    return out


def tangent_maps(dyn, z, a, rule):
    """The one-step Jacobians J_t = d flow(z_t, a_t) / d z_t at the filter's own states (T-1, f, f),
    f = N Z; for rule "free" (V = 0, g = 0) J = [[I, dt I], [0, I]] on each slot's (q, p)."""
    shape = z.shape[1:]
    if rule == "free":
        d = dyn.half
        one = torch.eye(2 * d)
        one[:d, d:] = dyn.dt * torch.eye(d)
        return torch.block_diag(*[one] * shape[0]).expand(len(z) - 1, -1, -1)
    # one backward pass over f copies of every state, copy j asking for row j of J
    T, f = len(z) - 1, shape.numel()
    with torch.enable_grad():
        x = z[:-1].repeat(f, 1, 1).requires_grad_(True)                                   # (f T, N, Z)
        y = dyn.flow(x, a.repeat(f, 1)).flatten(1)                                        # (f T, f)
        rows = torch.eye(f).repeat_interleave(T, 0)                                       # (f T, f)
        grad, = torch.autograd.grad((y * rows).sum(), x)
    return grad.reshape(f, T, f).transpose(0, 1)                                          # (T, f, f): J[t, j] = row j


def tangent_growth(J, K):
    """Largest singular value of the K-step tangent map J_{t+K-1} ... J_t along the filter's own
    trajectory (J from `tangent_maps`, taken at the filter's states, not the open loop's): how much
    the prior's own dynamics amplifies an error while the state is still on the data. One value per
    start t (every 4th step, from t = 1)."""
    out = []
    for t in range(1, len(J) + 1 - K, 4):
        M = torch.eye(J.shape[1])
        for k in range(K):
            M = J[t + k] @ M
        out.append(float(torch.linalg.matrix_norm(M, 2)))
    return out


def nn_dist(x, bank):
    """Distance of each row of x (m, F) to its nearest row of bank (M, F)."""
    return torch.cdist(x, bank).min(1).values


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("run")
    ap.add_argument("--episodes", type=int, default=8)
    ap.add_argument("--horizon", type=int, default=16)
    ap.add_argument("--context", type=int, default=5)
    ap.add_argument("--hessians", type=int, default=200)
    ap.add_argument("--tangent-episodes", type=int, default=2)
    ap.add_argument("--fresh-v", action="store_true",
                    help="replace H_phi by its initialisation (the run's seed), keeping the trained encoder, g "
                         "and filter: the trivial reference for the share of hills")
    args = ap.parse_args()
    cfg, agent, _ = load_run(args.run)
    dyn = agent.wm.dynamics
    if args.fresh_v:
        dyn.hamiltonian.load_state_dict(load_run(args.run, fresh=True)[1].wm.dynamics.hamiltonian.state_dict())
    if cfg.dreamsac.momentum != "velocity" or dyn.imag_integrator != "symplectic_euler":
        raise SystemExit(f"{args.run}: diag_rollout needs a dreamsac.momentum=velocity fit that imagines with "
                         "symplectic_euler (its prior is then the Verlet map)")
    env = make_env(cfg.env.name, seed=0, **env_kwargs(cfg))
    eps = collect(env, agent, EvalOptions(episodes=args.episodes, seed=0))
    qs, acts = [], []
    with torch.no_grad():
        for ep in eps:
            z = episode_posterior(agent.wm, ep)["mean"].float()                          # (T, N, Z)
            qs.append(z)
            acts.append(bound_action(torch.as_tensor(ep["action"][:len(ep["image"]) - 1]).float()))
    h, dt, K, C = dyn.half, dyn.dt, args.horizon, args.context
    allq = torch.cat([z[:, :, :h] for z in qs])                                          # (M, N, D)
    var = float(((allq - allq.mean(0)) ** 2).sum((1, 2)).mean())

    gen = torch.Generator().manual_seed(0)
    allz = torch.cat(qs)                                                                 # (M, N, Z)
    idx = torch.randperm(len(allq), generator=gen)[:args.hessians]
    pick, vel = allq[idx], allz[idx][:, :, h:].flatten(1)                               # (n, N, D), (n, N D)
    eig, vec = hessian_spectrum(dyn, pick)
    eig = eig * dt ** 2                                                                  # (n, N D)
    cov = torch.cov(allq.flatten(1).T)                                                   # (N D, N D)
    along = torch.einsum("nfi,fg,ngi->ni", vec, cov, vec) / (torch.trace(cov) / cov.shape[0])   # (n, N D)
    top, low = eig.max(1).values, eig.min(1).values
    print(f"{args.run}: {len(eps)} episodes, {len(allq)} filtered steps, q variance {var:.3g}, dt {dt}")
    print(f"  dt^2 d2V/dq2 at {len(pick)} filtered q: largest eigenvalue median {top.median():.3g} "
          f"(q10 {top.quantile(.1):.3g}, q90 {top.quantile(.9):.3g}); smallest median {low.median():.3g}")
    print(f"  share of states with an eigenvalue above 4 (the step overshoots): {(top > 4).float().mean():.2f}; "
          f"below -0.1 (a hill): {(low < -0.1).float().mean():.2f}; "
          f"eigenvalues above 4: {(eig > 4).float().mean():.3f}, below -0.1: {(eig < -0.1).float().mean():.3f} of all")

    hill, bowl = eig < -0.1, eig > 0.1
    print(f"  the data's variance along V's eigenvectors, over the mean per direction (1 = as much as an average "
          f"direction): hills (< -0.1) {along[hill].mean():.3g}, bowls (> 0.1) {along[bowl].mean():.3g}, "
          f"flat {along[~hill & ~bowl].mean():.3g}")
    # the local direction of motion: the filter's own velocity p at that state (the data's tangent there)
    tangent = (torch.einsum("nfi,nf->ni", vec, vel / vel.norm(dim=1, keepdim=True)) ** 2) * vec.shape[1]
    print(f"  alignment with the state's own velocity p, (v . p/|p|)^2 times N D (1 = a random direction): "
          f"hills {tangent[hill].mean():.3g}, bowls {tangent[bowl].mean():.3g}, flat {tangent[~hill & ~bowl].mean():.3g}")

    split = kick_split(dyn, qs, acts)
    print("  the filter's kick p_{t+1} - p_t along the state's velocity p_t and across it: share of its sum of "
          "squares, and the prior's R^2 on it: " + "; ".join(f"{k} {share:.2f}, R^2 {r2:.2f}"
                                                             for k, (share, r2) in split.items()))

    growth = {r: {k: [] for k in (1, 4, 16)} for r in ("free", "own")}
    for z, a in list(zip(qs, acts))[:args.tangent_episodes]:
        for r in growth:
            J = tangent_maps(dyn, z, a, r)                                               # once per episode
            for k in growth[r]:
                growth[r][k] += tangent_growth(J, k)
    print(f"  the K-step tangent map along the filter's trajectory ({args.tangent_episodes} episodes), median largest "
          "singular value (copy: 1): " + "; ".join(f"{r}: " + ", ".join(f"K={k} {np.median(v):.3g}" for k, v in g.items())
                                                  for r, g in growth.items()))

    rules = ("copy", "free", "own", "own, p=0")
    err = {r: np.zeros(K) for r in rules}
    off = {r: np.zeros(K) for r in rules}
    count = 0
    for i, (z, a) in enumerate(zip(qs, acts)):
        bank = torch.cat([w[:, :, :h] for j, w in enumerate(qs) if j != i]).flatten(1)  # other episodes
        T = len(z)
        starts = torch.arange(C - 1, T - K, 4)
        if len(starts) == 0:
            continue
        q0, p0 = z[starts, :, :h], z[starts, :, h:]                                      # (n, N, D)
        steps = starts[:, None] + torch.arange(1, K + 1)                                 # (n, K)
        truth = z[steps, :, :h].transpose(0, 1)                                          # (K, n, N, D)
        actions = a[steps - 1].transpose(0, 1)                                           # (K, n, A)
        base = nn_dist(truth.flatten(2).flatten(0, 1), bank).mean()
        for r in rules:
            pred = open_loop(dyn, q0, p0, actions, r)
            err[r] += (((pred - truth) ** 2).sum((2, 3)).mean(1) / var).numpy()
            off[r] += (nn_dist(pred.flatten(2).flatten(0, 1), bank).reshape(K, -1).mean(1) / base).numpy()
        count += 1
    ks = [k for k in (1, 2, 4, 8, 16, 32, 64) if k <= K]
    print(f"  open loop from t0 = {C - 1}, every 4th step; the error is |q - q_filter|^2 over q's variance:")
    print("    " + f"{'k':<10}" + "".join(f"{k:>9}" for k in ks))
    for r in rules:
        print(f"    {r:<10}" + "".join(f"{err[r][k - 1] / count:9.3g}" for k in ks) + "   error")
        print(f"    {'':<10}" + "".join(f"{off[r][k - 1] / count:9.3g}" for k in ks) + "   distance to the data")


if __name__ == "__main__":
    main()
