"""Can any force field fitted in this filter's latent space be iterated, if it is fitted over
several steps instead of one? (results/README.md 7q; a one-off diagnostic, not part of the package)

    python docs/results/probe/diagnostics/diag_unroll_fit.py RUN [--models kick kickp gradV gradVB gradVR gradVM gradVQ H H0 Hmlp]
        [--unroll 1 16] [--updates 2000] [--lr 1e-3] [--h-width W --h-layers L --h-lr 3e-4] [--true-state] [--decode [--strips DIR]]

diag_kick_fit showed that a one-step fit of the filter's kick, unconstrained, runs off when
iterated (34 times q's variance at 16 steps). This asks whether that is the latent space or the
one-step objective. On 16 fresh random-action episodes of a `momentum: velocity` fit (seed 0;
the first 8 to fit, the other 8 to score) the filter's own (q_t, p_t, a_t) are kept fixed and a
force is fitted to them, with the rule the prior uses (symplectic Euler in displacement momenta):

    p_{t+1} = p_t + kick(q_t, a_t),   q_{t+1} = q_t + dt p_{t+1}

models (q enters the MLPs through its first 16 principal components, centred):
    kick   an unconstrained MLP (2 x 128) of (q, a): what no gradient constraint limits
    kickp  the same of (q, p, a): a force that may also depend on the velocity
    gradV  kick = -dt^2 dV/dq + B a, V an MLP (2 x 128) of q: a potential force, as H_phi's
    gradVB gradV + dt U^T (W(q) - W(q)^T) U p: plus a gyroscopic (magnetic-like) force, linear in the
           velocity and doing no work, so E = |p|^2/2 + V is still conserved and q' = q + dt p' still
           holds: the one velocity-dependent force a conservative system with q_dot = p can have
    gradVR gradV - dt U^T L(q) L(q)^T U p: plus a dissipative (friction-like) force, which does negative work
    gradVM gradV + dt U^T M(q) U p, M unconstrained: any force linear in the velocity (both of the above)
    gradVQ gradV + dt U^T Q(q)[U p, U p], Q (16 x 16 x 16): a force quadratic in the velocity, the form
           of a centripetal or constraint force (a pendulum's rod tension in the bob's x, y is m |v|^2 / l
           along the rod) and of the Christoffel terms of a position-dependent mass in velocity form
           (Q's MLP has its last layer zero-initialised, so that gradVQ starts as gradV)
           (W, L, M: 16 x 16 matrices from an MLP (2 x 128) of q, entries tanh(.) / 16 so that each has
           spectral norm <= 1 (unbounded, gradVB's fit overflowed to NaN), acting on p's first 16
           principal components of q, U)
    H      the run's own H_phi and g(q) (its `step_mean`, train integrator), from its trained weights
    H0     the same architecture from its initialisation (the run's seed)
    Hmlp   the "w/o H_phi" MLP H (`dreamsac.hamiltonian: mlp`, the run's kinetic) from its initialisation
(H0 and Hmlp take the run's dreamsac.h_width / h_layers unless --h-width / --h-layers say otherwise;
the probe preset's H is one Lie layer of width 32, against the MLPs' 2 x 128)
objectives: unroll K = 1 is the one-step loss (what L_dyn asks); K > 1 rolls K steps from every
filtered (q_t, p_t) with the recorded actions and scores mean_k |q_hat_{t+k} - q_{t+k}|^2 over q's
variance (PlaNet-style overshooting, in this latent space, with the filter's states as targets).
With --true-state the same fits are made to the bodies' true world positions (the known-answer
reference: what this procedure gives where the coordinates are the physics' own).
Every fit: Adam 1e-3 (--lr; --h-lr, 3e-4, for H), 2000 updates of 256 windows, gradient norm clipped at 10.
Scored as diag_kick_fit: the open loop from every 4th filtered state of the held-out episodes,
|q - q_filter|^2 over q's variance at k = 1..64, beside copy and a free particle. With --decode,
each 16-step open loop is also decoded by the run's decoder and scored in pixels as `dreamsac
evaluate` scores H = 16 (position error with the lost share and the found bodies' error,
foreground MSE), beside copy (the
frame held still), the free particle, and the filter's own states decoded (the decoder's best).
"""
import argparse
import copy
import time
from pathlib import Path

import numpy as np
import torch
from torch import nn

from dreamsac.evaluation import metrics as M
from dreamsac.evaluation import plots
from dreamsac.evaluation.evaluate import true_positions
from dreamsac.evaluation.report import safe_name
from dreamsac.world_model.hamiltonian import InputMatrix, InvariantHamiltonian, MLPHamiltonian
from dreamsac.world_model.hssm import bound_action
from diag_kick_fit import filtered_episodes  # this folder's sibling script (on sys.path when run as a script)

torch.set_num_threads(1)
KS = (1, 2, 4, 8, 16, 32, 64)


def mlp(n_in, n_out):
    return nn.Sequential(nn.Linear(n_in, 128), nn.SiLU(), nn.Linear(128, 128), nn.SiLU(), nn.Linear(128, n_out))


class Kick(nn.Module):
    """kick(q, a) (n, ND) from an unconstrained MLP or as a potential's gradient."""

    def __init__(self, kind, mu, U, act_dim, dt):
        super().__init__()
        self.kind, self.dt = kind, dt
        self.register_buffer("mu", mu)
        self.register_buffer("U", U)                                          # (16, ND)
        n = U.shape[0]
        if kind in ("kick", "kickp"):
            self.net = mlp((2 if kind == "kickp" else 1) * n + act_dim, U.shape[1])
        else:
            self.net = mlp(n, 1)
            self.B = nn.Linear(act_dim, U.shape[1], bias=False)
            if kind != "gradV":  # a velocity-linear force: W, L or M (n_pc x n_pc) from q; or quadratic, Q
                self.M = mlp(n, n ** 3 if kind == "gradVQ" else n * n)
            if kind == "gradVQ":  # Q starts at 0, so the fit starts as gradV's (from a random Q its |p|^2 term
                nn.init.zeros_(self.M[-1].weight)   # overflowed to NaN within the 16 steps, session 21-22)
                nn.init.zeros_(self.M[-1].bias)

    def velocity_force(self, q, p):
        """gradVB / gradVR / gradVM's force linear in p (gradVQ's quadratic), in p's principal components (n, ND)."""
        x = (q - self.mu) @ self.U.T                                          # (n, n_pc)
        n_pc = x.shape[-1]
        if self.kind == "gradVQ":  # Q[i] (v, v) for each output i, entries tanh(.) / n_pc
            Q = torch.tanh(self.M(x)).unflatten(-1, (n_pc, n_pc, n_pc)) / n_pc   # (n, n_pc, n_pc, n_pc)
            v = p @ self.U.T                                                      # (n, n_pc)
            return torch.einsum("nijk,nj,nk->ni", Q, v, v) @ self.U               # (n, ND)
        M = torch.tanh(self.M(x)).unflatten(-1, (n_pc, n_pc)) / n_pc           # (n, n_pc, n_pc), |M|_2 <= 1
        if self.kind == "gradVB":
            M = M - M.transpose(-1, -2)                                       # antisymmetric: no work
        elif self.kind == "gradVR":
            M = -M @ M.transpose(-1, -2)                                      # negative semidefinite
        return (M @ (p @ self.U.T)[..., None])[..., 0] @ self.U               # (n, ND)

    def forward(self, q, p, a):
        if self.kind == "kick":
            return self.net(torch.cat([(q - self.mu) @ self.U.T, a], -1))
        if self.kind == "kickp":
            return self.net(torch.cat([(q - self.mu) @ self.U.T, p @ self.U.T, a], -1))
        with torch.enable_grad():
            q = q if q.requires_grad else q.requires_grad_(True)
            V = self.net((q - self.mu) @ self.U.T).sum()
            dV = torch.autograd.grad(V, q, create_graph=torch.is_grad_enabled())[0]
        kick = -self.dt ** 2 * dV + self.B(a)
        return kick if self.kind == "gradV" else kick + self.dt * self.velocity_force(q, p)


class HStep(nn.Module):
    """The run's own prior mean step on flattened (q, p) (n, ND)."""

    def __init__(self, dyn):
        super().__init__()
        self.dyn = dyn

    def forward(self, q, p, a):
        n = q.shape[0]
        N = self.dyn.initial_z.shape[0]
        z = torch.cat([q.reshape(n, N, -1), p.reshape(n, N, -1)], -1)
        with torch.enable_grad():
            out = self.dyn.step_mean(z, bound_action(a), self.dyn.train_integrator)
        qn, pn = out.split(self.dyn.half, -1)
        return qn.flatten(1), pn.flatten(1)


def fresh_h(cfg, name, act_dim, width=None, layers=None):
    """H_phi and g(q) of the run's config at their initialisation (the run's seed), the Lie
    Transformer (H0) or the MLP H (Hmlp), optionally at another width / depth."""
    c = cfg.dreamsac
    width, layers = width or c.h_width, layers or c.h_layers
    torch.manual_seed(cfg.seed)
    if name == "H0":
        h = InvariantHamiltonian(c.slots, c.coord_dim, layers, c.h_heads, width, separable=c.separable,
                                 kinetic=c.kinetic, metric_bound=c.metric_bound)
    else:
        h = MLPHamiltonian(c.slots, c.coord_dim, width, layers, kinetic=c.kinetic)
    return h, InputMatrix(c.coord_dim, act_dim, c.g_hidden)


def step(model, q, p, a, dt):
    if isinstance(model, HStep):
        return model(q, p, a)
    p = p + model(q, p, a)
    return q + dt * p, p


def rollout(model, q, p, acts, dt, K):
    """q over K steps: list of (n, ND); acts (n, >=K, A)."""
    out = []
    for k in range(K):
        q, p = step(model, q, p, acts[:, k], dt)
        out.append(q)
    return out


def windows(eps, K, every=1):
    """Starts (q_t, p_t), the following actions (n, K, A) and targets (n, K, ND)."""
    Q, P, A, Y = [], [], [], []
    for q, p, a in eps:
        for t in range(1, len(q) - K, every):
            Q.append(q[t]), P.append(p[t]), A.append(a[t:t + K]), Y.append(q[t + 1:t + K + 1])
    return [torch.as_tensor(np.stack(x)) for x in (Q, P, A, Y)]


def fit(model, train, K, var, dt, lr, updates=2000, batch=256):
    Q, P, A, Y = windows(train, K)
    opt = torch.optim.Adam([w for w in model.parameters() if w.requires_grad], lr=lr)
    g = torch.Generator().manual_seed(0)
    skipped = 0
    for i in range(updates):
        idx = torch.randint(0, len(Q), (batch,), generator=g)
        qs = rollout(model, Q[idx], P[idx], A[idx], dt, K)
        loss = torch.stack([((qk - Y[idx, k]) ** 2).sum(1).mean() for k, qk in enumerate(qs)]).mean() / var
        opt.zero_grad()
        loss.backward()
        if not torch.isfinite(nn.utils.clip_grad_norm_(model.parameters(), 10.0)):
            skipped += 1  # a window whose rollout overflowed: no step (one NaN step ends a fit)
            continue
        opt.step()
    if skipped:
        print(f"  ({skipped} of {updates} updates skipped: the rollout overflowed)", flush=True)
    return loss.item()


def open_loop_q(rule, Q, P, A, dt, K):
    """q over K steps (list of (n, ND), no graph) from (Q, P) with actions A: "copy" holds q, "free"
    moves it on with the last velocity (V = 0, g = 0), a model steps it as `rollout`."""
    if rule == "copy":
        return [Q] * K
    if rule == "free":
        return [Q + (k + 1) * dt * P for k in range(K)]
    return [q.detach() for q in rollout(rule, Q, P, A, dt, K)]


def score(model, test, var, dt):
    Q, P, A, Y = windows(test, max(KS), every=4)
    qs = open_loop_q(model, Q, P, A, dt, max(KS))
    return [float(((qs[k - 1] - Y[:, k - 1]) ** 2).sum(1).mean() / var) for k in KS]


@torch.no_grad()
def pixel_scores(model, wm, env, eps, test, dt, bg, var, H=16, strip=None):
    """Decoded open loops of H steps from every 4th filtered state of the held-out episodes,
    scored as `dreamsac evaluate` scores a prediction at horizon H (the mean over steps 1..H):
    position error (world units; lost bodies count as the image width) with the lost share, and
    foreground MSE. "copy" is the observed frame held still, as in evaluate's references;
    "filter" decodes the filter's own (q, p)_{t+k}, the best any open loop could be drawn, and
    "filter, p = 0" its q with the momenta zeroed: how much the decoder reads p; "filter + noise r"
    its q plus isotropic noise of squared size r x q's variance: the decoder's tolerance to an
    open-loop error of that size in no particular direction."""
    errs, lost, found, fg = [], [], [], []
    N = wm.dynamics.initial_z.shape[0]
    for ep, (q, p, a) in zip(eps, test):
        starts = np.arange(1, len(q) - H, 4)
        Q, P = torch.as_tensor(q[starts]), torch.as_tensor(p[starts])
        A = torch.as_tensor(np.stack([a[t:t + H] for t in starts]))
        truth = torch.as_tensor(np.stack([ep["image"][t + 1:t + H + 1] for t in starts]))     # (n, H, h, w, 3)
        if model == "copy":
            pred = truth.new_tensor(np.stack([ep["image"][t] for t in starts]))[:, None].float().div(255).expand_as(truth)
        else:
            ref = model if isinstance(model, str) else ""
            if ref.startswith("filter"):  # the filter's own q_{t+k}: what the decoder draws from the data's states
                qs = [torch.as_tensor(q[starts + k + 1]) for k in range(H)]
                if ref.startswith("filter + noise"):  # isotropic, |eps|^2 = r x q's variance on average
                    r = float(model.split()[-1])
                    g = torch.Generator().manual_seed(0)
                    qs = [x + (r * var / x.shape[-1]) ** 0.5 * torch.randn(x.shape, generator=g) for x in qs]
            else:
                qs = open_loop_q(model, Q, P, A, dt, H)
            qs = torch.stack(qs, 1)                                                          # (n, H, ND)
            prev = torch.cat([Q[:, None], qs[:, :-1]], 1)
            ps = (qs - prev) / dt
            if ref == "filter, p = 0":  # how much the decoder reads the momenta
                ps = torch.zeros_like(ps)
            elif ref.startswith("filter"):
                ps = torch.as_tensor(np.stack([p[t + 1:t + H + 1] for t in starts]))
            z = torch.cat([qs.unflatten(-1, (N, -1)), ps.unflatten(-1, (N, -1))], -1)
            pred = wm.decode({"stoch": z, "mean": z}).clamp(0, 1)                            # (n, H, h, w, 3)
        true_pos = true_positions(env, np.stack([ep["state"][t + 1:t + H + 1] for t in starts]))
        pos = M.position_error(env.unwrapped.locate(pred.numpy()), true_pos, 2 * env.unwrapped.half_width)
        errs.append(pos["error"]), lost.append(pos["lost"]), fg.append(M.foreground_mse(pred, truth, bg))
        found.append(pos["found_error"])
        if strip is not None and len(errs) == 1:  # 4 windows of the first held-out episode
            first = np.stack([ep["image"][t] for t in starts[:4]])[:, None]
            plots.prediction_strip_png(strip, np.concatenate([first, truth[:4].numpy()], 1),
                                       np.concatenate([first / 255.0, pred[:4].numpy()], 1))
    return float(np.mean(errs)), float(np.mean(lost)), float(np.nanmean(found)), float(np.mean(fg))


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("run")
    ap.add_argument("--models", nargs="+", default=["kick", "gradV", "H", "H0"],
                    choices=["kick", "kickp", "gradV", "gradVB", "gradVR", "gradVM", "gradVQ", "H", "H0", "Hmlp"])
    ap.add_argument("--unroll", nargs="+", type=int, default=[1, 16])
    ap.add_argument("--updates", type=int, default=2000)
    ap.add_argument("--lr", type=float, default=1e-3, help="the force models (kick, kickp, gradV*): Adam's learning rate")
    ap.add_argument("--h-lr", type=float, default=3e-4, help="H, H0, Hmlp: Adam's learning rate")
    ap.add_argument("--h-width", type=int, help="H0 / Hmlp: width of H (default the run's dreamsac.h_width)")
    ap.add_argument("--h-layers", type=int, help="H0 / Hmlp: depth of H (default the run's dreamsac.h_layers)")
    ap.add_argument("--strips", metavar="DIR", help="with --decode: a prediction strip per rule into DIR "
                    "(4 windows of the first held-out episode; top truth, bottom the decoded open loop)")
    ap.add_argument("--true-state", action="store_true",
                    help="fit the bodies' true positions instead of the filter's q (the force models only)")
    ap.add_argument("--decode", action="store_true",
                    help="also decode each 16-step open loop and score it as `dreamsac evaluate` does at H = 16")
    args = ap.parse_args()
    if args.true_state and ({"H", "H0", "Hmlp"} & set(args.models) or args.decode):
        raise SystemExit("diag_unroll_fit: --true-state fits only the force models (kick, kickp, gradV*), without --decode")
    cfg, agent, env, eps, data = filtered_episodes(args.run, "diag_unroll_fit")
    dyn = agent.wm.dynamics
    dt = dyn.dt
    if args.true_state:  # the bodies' true world positions, with displacement momenta
        for e, ep in enumerate(eps):
            q = true_positions(env, ep["state"]).reshape(len(ep["state"]), -1).astype(np.float32)
            data[e] = (q, np.concatenate([np.zeros_like(q[:1]), np.diff(q, axis=0) / dt]), data[e][2])
    train, test = data[:8], data[8:]
    X = np.concatenate([q for q, _, _ in train])
    mu = X.mean(0)
    U = np.linalg.svd(X - mu, full_matrices=False)[2][:16]                             # (<=16, ND)
    allq = np.concatenate([q for q, _, _ in test])
    var = float(((allq - allq.mean(0)) ** 2).sum(1).mean())
    what = "true body positions" if args.true_state else "filter's (q, p, a)"
    print(f"{args.run}: forces fitted to the {what} on 8 episodes, open loop on 8 others "
          f"(error over q's variance {var:.3g})")
    print(f"  {'rule':<22}{'fit loss':>9}" + "".join(f"{'k=' + str(k):>9}" for k in KS) + "   s")
    bg = M.background(np.concatenate([ep["image"] for ep in eps[:8]]))
    def decoded(m, name=None):
        if not args.decode:
            return ""
        strip = None
        if args.strips:
            Path(args.strips).mkdir(parents=True, exist_ok=True)
            strip = Path(args.strips) / (safe_name(name or m) + ".png")
        e, lost, found, f = pixel_scores(m, agent.wm, env, eps[8:], test, dt, bg, var, strip=strip)
        return f"   H=16 position {e:.3g} (lost {100 * lost:.0f}%, found {found:.3g}), fg MSE {f:.3g}"

    for ref in ("copy", "free"):
        print(f"  {ref:<31}" + "".join(f"{e:9.3g}" for e in score(ref, test, var, dt)) + decoded(ref))
    if args.decode:
        for ref in ("filter", "filter, p = 0", *(f"filter + noise {r}" for r in (0.01, 0.03, 0.1, 0.3))):
            print(f"  {ref + ' (decoded)':<94}" + decoded(ref))
    act_dim = data[0][2].shape[1]
    for name in args.models:
        for K in args.unroll:
            torch.manual_seed(cfg.seed)
            if name in ("kick", "kickp") or name.startswith("gradV"):
                model, lr = Kick(name, torch.as_tensor(mu), torch.as_tensor(U), act_dim, dt), args.lr
            else:
                d = copy.deepcopy(dyn)
                if name in ("H0", "Hmlp"):
                    d.hamiltonian, d.input_matrix = fresh_h(cfg, name, act_dim, args.h_width, args.h_layers)
                for w in d.parameters():
                    w.requires_grad_(False)
                for m in d.fp32_modules():
                    for w in m.parameters():
                        w.requires_grad_(True)
                model, lr = HStep(d), args.h_lr
            t0 = time.time()
            loss = fit(model, train, K, var, dt, lr, args.updates) if args.updates else float("nan")
            errs = score(model, test, var, dt)
            print(f"  {name + ', unroll ' + str(K):<22}{loss:9.3g}" + "".join(f"{e:9.3g}" for e in errs)
                  + f"  {time.time() - t0:4.0f}" + decoded(model, f"{name}_unroll{K}"), flush=True)


if __name__ == "__main__":
    main()
