"""Checks shared by the world-model test files (imported by them; collects no tests).

    batch(...)                 a (B, T) numpy batch of random frames, actions and rewards
    check_one_update(agent, d) one agent update moves every part it should, finitely
    gen, slots, rel_close      float64 slot latents and a relative closeness check
    check_se3_invariant(H, n)  H(g . Z) = H(Z) under SE(3) and slot permutations, and H is not trivial
    check_view_seed(agent)     L_vr's seed is the first-frame prior of the sequence pass
    symplectic_defect(...)     max |J^T Omega J - Omega| of one integrator step
    wm_grads(agent, data)      the world-model loss's gradient on every parameter, from one seed
    first_step_grads(agent)    the dynamics KL's gradients on H and g from first steps and the rest
    check_vector_field(dyn)    dt * vector_field(Z) is the Euler step's change with no action
"""

from __future__ import annotations

import numpy as np
import torch

from dreamsac.world_model import apply_se3, random_se3

f64 = torch.float64


def batch(B=2, T=6, A=2, seed=0, goal=False):
    rng = np.random.default_rng(seed)
    data = {"image": rng.integers(0, 256, (B, T, 64, 64, 3), dtype=np.uint8),
            "action": rng.uniform(-1, 1, (B, T, A)).astype(np.float32),
            "reward": rng.normal(size=(B, T)).astype(np.float32),
            "is_first": np.zeros((B, T), bool), "is_terminal": np.zeros((B, T), bool)}
    data["is_first"][:, 0] = True
    if goal:
        data["goal"] = rng.normal(size=(B, T, 3)).astype(np.float32)
    return data


def check_one_update(agent, data) -> tuple[dict, callable]:
    """Filter the batch (shapes), take one update, and check that every part of the world model
    and the actor-critic moved and every metric is finite. Returns the metrics and `moved(prefix)`."""
    d = agent.to_torch(data)
    post, prior = agent.wm.dynamics.observe(agent.wm.embed(d), d["action"], d["is_first"])
    cfg = agent.cfg.dreamsac
    B, T = data["action"].shape[:2]
    assert post["stoch"].shape == (B, T, cfg.slots, 2 * cfg.coord_dim)
    assert prior["std"].shape == post["mean"].shape
    before = {k: v.clone() for k, v in agent.state_dict().items()}
    metrics = agent.train_step(data)
    assert all(np.isfinite(v) for v in metrics.values()), metrics
    after = agent.state_dict()
    moved = lambda prefix: any(not torch.equal(before[k], after[k]) for k in after if k.startswith(prefix))
    for prefix in ("wm.encoder", "wm.dynamics.gru", "wm.dynamics.prior_std_raw", "wm.decoder",
                   "wm.reward_head", "wm.vr_head", "ac.actor", "ac.critic"):
        assert moved(prefix), prefix
    assert metrics["wm/vr_loss"] > 0
    return metrics, moved


def gen(seed: int = 0) -> torch.Generator:
    return torch.Generator().manual_seed(seed)


def slots(batch=4, n=6, dim=64, seed=0, dtype=f64):
    g = gen(seed)
    q = torch.randn(batch, n, dim, generator=g, dtype=dtype)
    return q, torch.randn(batch, n, dim, generator=g, dtype=dtype)


def rel_close(a: torch.Tensor, b: torch.Tensor, rtol: float = 1e-9):
    scale = max(a.abs().max().item(), b.abs().max().item(), 1e-12)
    assert (a - b).abs().max().item() <= rtol * scale, ((a - b).abs().max().item(), scale)


def check_se3_invariant(model, n: int) -> None:
    """model(q, p) -> (B,) is invariant under random SE(3) moves and slot permutations, depends
    on the slots' relative pose (moving one slot changes it) and on p."""
    q, p = slots(4, n, seed=8)
    energy = model(q, p)
    assert energy.shape == (4,)
    for seed in range(3):
        rot, trans = random_se3(4, generator=gen(10 + seed), translation_scale=3.0)
        perm = torch.randperm(n, generator=gen(20 + seed))
        q2, p2 = apply_se3(q, p, rot, trans)
        rel_close(model(q2[:, perm], p2[:, perm]), energy)
    # not trivially invariant: H depends on the input and on the *relative* pose of the slots
    assert energy.std() > 1e-4
    rot, trans = random_se3(4, generator=gen(30))
    q_one, p_one = apply_se3(q[:, :1], p[:, :1], rot, trans)  # move one slot only
    q3, p3 = torch.cat((q_one, q[:, 1:]), 1), torch.cat((p_one, p[:, 1:]), 1)
    assert (model(q3, p3) - energy).abs().min() > 1e-6
    # the momentum and the scalars matter too
    assert (model(q, 1.5 * p) - energy).abs().min() > 1e-6


def check_view_seed(agent) -> torch.Tensor:
    """L_vr's views start from the same slots as the sequence pass's is_first steps, the same
    for every frame. Returns the seed's slot means (3, N, Z)."""
    wm = agent.wm
    d = agent.to_torch(batch(B=3, T=2))
    with torch.no_grad():
        mean, deter = wm.view_seed(3)
        _, prior = wm.dynamics.observe(wm.embed(d), d["action"], d["is_first"])
    assert torch.allclose(mean, prior["mean"][:, 0], atol=1e-6)
    assert torch.allclose(deter, prior["deter"][:, 0], atol=1e-6)
    assert torch.equal(mean[0], mean[2])                               # frame-independent
    return mean


def symplectic_defect(step, hamiltonian, q, p, dt=0.1):
    shape, n = q.shape, q.numel()

    def flow(z):
        q1, p1 = step(hamiltonian, None, z[:n].view(shape), z[n:].view(shape), None, dt, create_graph=True)
        return torch.cat((q1.flatten(), p1.flatten()))

    jac = torch.autograd.functional.jacobian(flow, torch.cat((q.flatten(), p.flatten())))
    eye, zero = torch.eye(n, dtype=q.dtype), torch.zeros(n, n, dtype=q.dtype)
    omega = torch.cat((torch.cat((zero, eye), 1), torch.cat((-eye, zero), 1)))
    return (jac.T @ omega @ jac - omega).abs().max().item()


def wm_grads(agent, data, seed=0):
    """{name: gradient} of the world-model loss (zeros where none arrives), and its metrics."""
    torch.manual_seed(seed)                         # same view crops, noise and L_vr frames
    loss, _, metrics = agent.wm.loss(agent.to_torch(data))
    agent.wm.zero_grad(set_to_none=True)
    loss.backward()
    return {k: (p.grad.clone() if p.grad is not None else torch.zeros_like(p))
            for k, p in agent.wm.named_parameters()}, metrics


def first_step_grads(agent):
    """The dynamics KL's gradients on H and g from an episode's first step and from the rest;
    also the KL (B, T), the prior and the gradient function."""
    dyn, wm = agent.wm.dynamics, agent.wm
    data = agent.to_torch(batch(B=2, T=6))
    post, prior = dyn.observe(wm.embed(data), data["action"], data["is_first"])
    kl = dyn.kl({k: v.detach() for k, v in post.items()}, prior)           # (B, T)
    dynamics = [*dyn.hamiltonian.parameters(), *dyn.input_matrix.parameters()]
    grad = lambda loss, params: [g for g in torch.autograd.grad(loss, params, retain_graph=True,
                                                                allow_unused=True) if g is not None]
    return grad(kl[:, 0].sum(), dynamics), grad(kl[:, 1:].sum(), dynamics), kl, prior, grad


def check_vector_field(dyn) -> tuple[torch.Tensor, torch.Tensor]:
    """dt * vector_field(Z) is exactly the explicit Euler step's change of Z with no action, and
    so is step_change(Z, 0); returns Z (4, N, Z) and the field."""
    z = torch.randn(4, dyn.slots, dyn.zdim)                                   # (B, N, Z)
    with torch.no_grad():
        step = dyn.step_mean(z, torch.zeros(4, 2), "euler") - z
    field = dyn.vector_field(z)
    assert field.shape == z.shape and not field.requires_grad
    assert torch.allclose(dyn.dt * field, step, atol=1e-6)
    assert torch.allclose(dyn.step_change(z, torch.zeros(4, 2)), step, atol=1e-6)
    return z, field
