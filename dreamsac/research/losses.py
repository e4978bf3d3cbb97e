"""Research loss terms of the world model (not in the paper; docs/research.md): open-loop
image overshooting, PlaNet's latent overshooting, and a penalty on V's hills across the motion.

A term is called as `term(wm, post, batch) -> ()` after the filter, with the posterior states
post (B, T, ...) and the batch; the world model adds `term.scale` times it to its loss and logs
it as wm/<name>_loss. Terms run in the order of `research.variants`.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F

from dreamsac.errors import ConfigError
from dreamsac.research.kinetic import UnitMass
from dreamsac.research.registry import variant
from dreamsac.world_model.ssm import State


class OpenLoopWindows:
    """K-step open-loop windows (K at most T - 1): S starts s_t per sequence (S = starts, 0 =
    every start), t drawn uniformly without replacement from [0, T - K); W = B S windows."""

    def __init__(self, steps: int = 16, starts: int = 1, scale: float = 1.0):
        if steps < 1 or starts < 0:
            raise ConfigError(f"research.{self.variant_name}: steps must be >= 1 and starts >= 0 "
                              f"(0 = every start), got steps={steps}, starts={starts}")
        self.steps, self.starts, self.scale = steps, starts, scale

    def check(self, wm) -> None:
        pass

    def windows(self, wm, post: State, batch: dict[str, torch.Tensor]):
        """The K prior states rolled from the starts with the recorded actions (mode transitions
        with the imagination step, as in `predict_video`; K x (W, ...)), their steps t+1..t+K
        (W, K) with the rows (W,) to index the batch, and valid (W, K): 0 at and after an
        is_first inside the window."""
        B, T = batch["action"].shape[:2]
        K = min(self.steps, T - 1)
        S = min(self.starts or T - K, T - K)
        device = batch["action"].device
        if S == 1:  # one start per sequence
            t0 = torch.randint(0, T - K, (B,), device=device)                   # (W,) = (B,)
        else:
            t0 = torch.rand(B, T - K, device=device).argsort(-1)[:, :S].reshape(-1)  # (W,)
        rows = torch.arange(B, device=device).repeat_interleave(S)                   # (W,)
        state = {k: v[rows, t0] for k, v in post.items()}                      # (W, ...)
        steps = t0[:, None] + torch.arange(1, K + 1, device=device)            # (W, K)
        valid = torch.cumprod((~batch["is_first"][rows[:, None], steps]).float(), 1)   # (W, K)
        states = wm.dynamics.rollout(state, batch["action"][rows[:, None], steps])    # K x (W, ...)
        return states, rows, steps, valid


@variant("overshoot", "loss")
class Overshoot(OpenLoopWindows):
    """Open-loop image loss over K = steps: over the windows (W K frames decoded), the rolled
    prior means are decoded against the frames that follow,

        L_os = mean over valid (b, k) of || decode(s^prior_{t+k}) - x_{t+k} ||^2,  k = 1..K

    summed over pixels like the image loss. The one-step KL reaches H_phi only through the
    prior mean, divided by Sigma_phi^2; this term asks the dynamics to predict frames several
    steps ahead. Its cost grows with the windows: S K frames decoded per update."""

    def __call__(self, wm, post: State, batch: dict[str, torch.Tensor]) -> torch.Tensor:
        states, rows, steps, valid = self.windows(wm, post, batch)
        target = batch["image"][rows[:, None], steps].float() / 255.0          # (W, K, H, W, 3)
        err = torch.stack([((wm.decode(s) - target[:, k]) ** 2).sum((-3, -2, -1))
                           for k, s in enumerate(states)], 1)                   # (W, K)
        return (err * valid).sum() / valid.sum().clamp(min=1.0)


@variant("latent_overshoot", "loss")
class LatentOvershoot(OpenLoopWindows):
    """Latent overshooting over K = steps (after PlaNet, Hafner et al. 2019, §4): rolled from the
    stopped posterior s_t, the K-step open-loop prior is scored against the stopped posterior,

        L_lo = mean over valid (b, k) of KL[ sg(q(s_{t+k})) || p(s_{t+k} | sg(s_t), a_{t:t+k}) ]

    with the dynamics' `open_loop_kl` (for the HSSM Sigma_phi is held, so that the open loop's
    larger error cannot widen the one-step prior). Only the prior's dynamics learns from it, as
    only the prior learns from L_dyn; PlaNet lets the start's gradient reach the posterior. No
    decoder is involved, so unlike `overshoot` a blur cannot lower it. scale 0.5 is the dynamics
    KL's, so that K = 1 is the dynamics KL again."""

    def __init__(self, steps: int = 16, starts: int = 1, scale: float = 0.5):
        super().__init__(steps, starts, scale)

    def __call__(self, wm, post: State, batch: dict[str, torch.Tensor]) -> torch.Tensor:
        post = {k: v.detach() for k, v in post.items()}
        states, rows, steps, valid = self.windows(wm, post, batch)
        kl = torch.stack([wm.dynamics.open_loop_kl({k: v[rows, steps[:, i]] for k, v in post.items()}, s)
                          for i, s in enumerate(states)], 1)                    # (W, K)
        return (kl * valid).sum() / valid.sum().clamp(min=1.0)


@variant("hill", "loss")
class Hill:
    """The penalty on V's hills across the motion, with margin m, at n filtered states:

        L_hill = mean_t sum_i relu(m - k_i(t)),   k_i(t): eigenvalues of dt^2 P_t (d^2V/dq^2)(q_t) P_t

    with P_t = I - v v^T the projection across the state's velocity v = p_t / |p_t| (over all
    slots' coordinates together; v itself is left out). Along an eigenvector with k < 0, a hill,
    the Stoermer-Verlet step grows an error exponentially, and the one-step KL never shapes V
    across the trajectory. The hinge leaves V alone along the motion, where its force is the
    data's, and wherever it already curves up by m. The states are detached: only H_phi is
    shaped, not the encoder. The Hessian is N D Hessian-vector products per state (double
    backward through V, batched over n N D copies of q). Needs H = |p|^2/2 + V(q)."""

    def __init__(self, margin: float = 0.0, scale: float = 1.0, states: int = 32):
        self.margin, self.scale, self.n = margin, scale, states

    def check(self, wm) -> None:
        if not isinstance(getattr(wm.dynamics, "hamiltonian", None), UnitMass):
            raise ConfigError("research variant 'hill' penalises the curvature of V(q) across the velocity "
                              "dq/dt = p, which needs H = |p|^2/2 + V(q): use method=dreamsac with the "
                              "quadratic_kinetic (or velocity) variant")

    def __call__(self, wm, post: State, batch: dict[str, torch.Tensor]) -> torch.Tensor:
        dyn = wm.dynamics
        z = post["mean"].detach().float().flatten(0, 1)                        # (B T, N, Z)
        z = z[torch.randperm(len(z), device=z.device)[:self.n]]                # (n, N, Z)
        q, p = z.split(dyn.half, -1)                                           # (n, N, D)
        n, f = len(q), q[0].numel()
        basis = torch.eye(f, device=q.device).repeat_interleave(n, 0).reshape(f * n, *q.shape[1:])
        with torch.enable_grad():
            copies = q.repeat(f, 1, 1).requires_grad_(True)                    # (f n, N, D): copy j*n+t is q_t
            force, = torch.autograd.grad(dyn.hamiltonian.potential_energy(copies).sum(), copies,
                                         create_graph=True)
            rows, = torch.autograd.grad((force * basis).sum(), copies, create_graph=True)
        hess = rows.reshape(f, n, f).transpose(0, 1)                           # (n, f, f) with f = N D: row j = K e_j
        hess = dyn.dt ** 2 * 0.5 * (hess + hess.transpose(1, 2))
        v = p.flatten(1)
        v = v / v.norm(dim=1, keepdim=True).clamp_min(1e-8)                    # (n, f)
        proj = torch.eye(f, device=q.device) - v[:, :, None] * v[:, None, :]   # (n, f, f)
        across_motion = proj @ hess @ proj + 1e3 * v[:, :, None] * v[:, None, :]   # v's eigenvalue: 1e3, no hinge
        return F.relu(self.margin - torch.linalg.eigvalsh(across_motion)).sum(1).mean()
