"""Hamiltonian world-model core: SE(3) layout and action, invariant H, integrators. (The research
forms of H, with a fixed or structured kinetic energy, are tested in tests/test_research.py.)

Fast (tiny float64 tensors); see docs/hamiltonian.md for what each property means.
"""

from __future__ import annotations

import math

import pytest
import torch

from dreamsac.world_model import (
    DEFAULT_LAYOUT,
    InputMatrix,
    InvariantHamiltonian,
    MLPHamiltonian,
    SlotLayout,
    apply_se3,
    control_force,
    euler_step,
    hamiltonian_grads,
    leapfrog_step,
    random_se3,
    rollout,
    symplectic_euler_step,
)
from dreamsac.world_model.se3 import canonical_frame
from worldmodel_checks import check_se3_invariant, f64, gen, rel_close, slots, symplectic_defect



pytestmark = pytest.mark.usefixtures("one_thread")


def hat(w: torch.Tensor) -> torch.Tensor:
    x, y, z = w.unbind(-1)
    o = torch.zeros_like(x)
    return torch.stack((o, -z, y, z, o, -x, -y, x, o), -1).unflatten(-1, (3, 3))


# ----------------------------------------------------------------------------- layout and group action
def test_slot_layout_constants_and_roundtrip():
    assert (DEFAULT_LAYOUT.dim, DEFAULT_LAYOUT.num_vectors) == (64, 4)
    assert (DEFAULT_LAYOUT.geometric, DEFAULT_LAYOUT.num_scalars) == (15, 49)
    z = torch.randn(2, 6, 64, dtype=f64)
    point, vectors, scalars = DEFAULT_LAYOUT.split(z)
    assert point.shape == (2, 6, 3) and vectors.shape == (2, 6, 4, 3) and scalars.shape == (2, 6, 49)
    assert torch.equal(vectors[..., 1, :], z[..., 6:9])
    assert torch.equal(DEFAULT_LAYOUT.join(point, vectors, scalars), z)
    with pytest.raises(ValueError):
        SlotLayout(dim=10, num_vectors=4)


def test_random_se3_is_uniform_rotation():
    rot, trans = random_se3(4000, generator=gen(1))
    eye = torch.eye(3, dtype=f64)
    assert torch.allclose(rot @ rot.transpose(-1, -2), eye.expand_as(rot), atol=1e-12)
    assert torch.allclose(torch.linalg.det(rot), torch.ones(4000, dtype=f64), atol=1e-12)
    assert rot.mean(0).abs().max() < 0.05  # Haar measure: E[R] = 0
    assert trans.shape == (4000, 3) and trans.std() > 0.5


def test_apply_se3_is_a_group_action():
    q, p = slots(3)
    r1, t1 = random_se3(3, generator=gen(2))
    r2, t2 = random_se3(3, generator=gen(3))
    # identity
    eye, zero = torch.eye(3, dtype=f64).expand(3, 3, 3), torch.zeros(3, 3, dtype=f64)
    qi, pi = apply_se3(q, p, eye, zero)
    assert torch.allclose(qi, q) and torch.allclose(pi, p)
    # composition: g2 . (g1 . Z) = (g2 g1) . Z, with g2 g1 = (R2 R1, R2 t1 + t2)
    qa, pa = apply_se3(*apply_se3(q, p, r1, t1), r2, t2)
    qb, pb = apply_se3(q, p, r2 @ r1, (r2 @ t1[..., None]).squeeze(-1) + t2)
    assert torch.allclose(qa, qb, atol=1e-12) and torch.allclose(pa, pb, atol=1e-12)
    # inverse: (R^T, -R^T t)
    r_inv = r1.transpose(-1, -2)
    qc, pc = apply_se3(*apply_se3(q, p, r1, t1), r_inv, -(r_inv @ t1[..., None]).squeeze(-1))
    assert torch.allclose(qc, q, atol=1e-12) and torch.allclose(pc, p, atol=1e-12)
    # scalars untouched, momentum not translated, vectors rotated (norms kept), positions moved
    q1, p1 = apply_se3(q, p, r1, t1)
    assert torch.equal(q1[..., 15:], q[..., 15:]) and torch.equal(p1[..., 15:], p[..., 15:])
    assert torch.allclose(p1[..., :3].norm(dim=-1), p[..., :3].norm(dim=-1))
    assert not torch.allclose(q1[..., :3].norm(dim=-1), q[..., :3].norm(dim=-1))
    def vector_norms(z):
        return z[..., 3:15].unflatten(-1, (4, 3)).norm(dim=-1)

    assert torch.allclose(vector_norms(q1), vector_norms(q))
    assert not torch.allclose(q1[..., 3:15], q[..., 3:15])
    # an unbatched (3, 3), (3,) element broadcasts over the batch
    qd, pd = apply_se3(q, p, r1[0], t1[0])
    qe, pe = apply_se3(q, p, r1[:1].expand(3, 3, 3), t1[:1].expand(3, 3))
    assert torch.allclose(qd, qe) and torch.allclose(pd, pe)


def test_canonical_frame_is_equivariant_and_right_handed():
    v1, v2 = (3 * torch.randn(2, 50, 3, dtype=f64, generator=gen(4))).unbind(0)
    rot, _ = random_se3(50, generator=gen(5))
    frame = canonical_frame(v1, v2)
    moved = canonical_frame((rot @ v1[..., None]).squeeze(-1), (rot @ v2[..., None]).squeeze(-1))
    assert torch.allclose(moved, rot @ frame, atol=1e-12)
    # ~orthonormal, det +1 (up to the epsilon of the smooth normalisation)
    eye = torch.eye(3, dtype=f64).expand(50, 3, 3)
    assert torch.allclose(frame.transpose(-1, -2) @ frame, eye, atol=1e-3)
    assert (torch.linalg.det(frame) > 0.99).all()


# ----------------------------------------------------------------------------- invariance
CONFIGS = {
    "default": {},
    "small": dict(num_slots=3, layers=1, heads=2, width=32),
    "separable": dict(separable=True),
    "separable-small": dict(num_slots=3, layers=2, heads=2, width=32, separable=True),
}  # the research forms of H (quadratic, residual, metric kinetic energy): tests/test_research.py


@pytest.mark.parametrize("name", list(CONFIGS))
def test_invariant_hamiltonian_is_se3_and_permutation_invariant(name):
    torch.manual_seed(0)
    kwargs = CONFIGS[name]
    check_se3_invariant(InvariantHamiltonian(**kwargs).double(), kwargs.get("num_slots", 6))


def test_mlp_hamiltonian_is_not_invariant():
    torch.manual_seed(0)
    model = MLPHamiltonian().double()
    q, p = slots(4, 6, seed=9)
    rot, trans = random_se3(4, generator=gen(11), translation_scale=3.0)
    energy = model(q, p)
    assert energy.shape == (4,)
    moved = model(*apply_se3(q, p, rot, trans))
    assert (moved - energy).abs().max() > 1e-3 * energy.abs().max()  # >> the 1e-9 tolerance above


# ----------------------------------------------------------------------------- integrators
def oscillator(q, p):
    return 0.5 * (p.pow(2).sum(-1) + q.pow(2).sum(-1))


def test_hamiltonian_grads_of_oscillator():
    q, p = torch.randn(2, 5, 3, dtype=f64, generator=gen(12)).unbind(0)
    dh_dq, dh_dp = hamiltonian_grads(oscillator, q, p)
    assert torch.allclose(dh_dq, q) and torch.allclose(dh_dp, p)
    assert not dh_dq.requires_grad


def test_leapfrog_conserves_oscillator_energy_euler_does_not():
    q0 = torch.tensor([[1.0, 0.0, -0.5]], dtype=f64)
    p0 = torch.tensor([[0.0, 1.0, 0.3]], dtype=f64)
    e0 = oscillator(q0, p0)
    qs, ps = rollout(leapfrog_step, oscillator, None, q0, p0, steps=2000, dt=0.1)
    drift = ((oscillator(qs, ps) - e0) / e0).abs().max()
    assert drift < 0.01  # bounded: ~dt^2 / 4 for this integrator
    qs, ps = rollout(euler_step, oscillator, None, q0, p0, steps=2000, dt=0.1)
    assert oscillator(qs[-1], ps[-1]) / e0 > 100  # Euler multiplies the energy by (1 + dt^2) per step


def test_leapfrog_constant_force_is_exact():
    g = gen(13)
    q0, p0 = torch.randn(2, 3, 2, 4, dtype=f64, generator=g).unbind(0)  # (B, N, D) = (3, 2, 4)
    gmat = torch.randn(2, 4, 2, dtype=f64, generator=g)  # (N, D, A), the same at every q
    action = torch.randn(3, 2, dtype=f64, generator=g)
    force = torch.einsum("nda,ba->bnd", gmat, action)

    def input_matrix(q):
        return gmat.expand(q.shape[0], *gmat.shape)

    def kinetic(q, p):
        return 0.5 * p.pow(2).flatten(1).sum(-1)

    dt, steps = 0.1, 20
    duration = steps * dt
    qs, ps = rollout(leapfrog_step, kinetic, input_matrix, q0, p0, action.expand(steps, 3, 2), dt=dt)
    assert torch.allclose(qs[-1], q0 + p0 * duration + 0.5 * force * duration**2, atol=1e-12, rtol=0)
    assert torch.allclose(ps[-1], p0 + force * duration, atol=1e-12, rtol=0)
    # Euler is off by F dt T / 2: the test tells the two apart
    qe, _ = rollout(euler_step, kinetic, input_matrix, q0, p0, action.expand(steps, 3, 2), dt=dt)
    assert (qe[-1] - qs[-1]).abs().max() > 1e-3


@pytest.mark.parametrize("step", [euler_step, leapfrog_step, symplectic_euler_step])
def test_discrete_work_identity(step):
    """dH/dt = (dH/dp)^T g(q) a (Supp. B.1): over one small step, Delta H ~ dt (dH/dp)^T g a."""
    torch.manual_seed(1)
    model = InvariantHamiltonian(num_slots=3, layers=1, heads=2, width=32).double()
    gnet = InputMatrix(64, 2, init_scale=0.3).double()
    q, p = slots(2, 3, seed=14)
    action = torch.randn(2, 2, dtype=f64, generator=gen(15))
    _, dh_dp = hamiltonian_grads(model, q, p)
    power = (dh_dp * control_force(gnet, q, action)).flatten(1).sum(-1)  # (B,)
    errors = []
    for dt in (1e-2, 1e-3, 1e-4):
        with torch.no_grad():
            q1, p1 = step(model, gnet, q, p, action, dt)
            delta = model(q1, p1) - model(q, p)
        errors.append(((delta - dt * power).abs() / (dt * power).abs()).max().item())
    assert errors[-1] < 1e-2
    assert errors[1] < errors[0] / 5 and errors[2] < errors[1] / 5  # O(dt)


def test_leapfrog_is_symplectic_for_separable_h():
    def separable(q, p):
        kinetic = 0.5 * p.pow(2).sum(-1) + 0.1 * p.pow(4).sum(-1)
        potential = torch.cos(q).sum(-1) + 0.1 * q.pow(4).sum(-1) + q[..., 0] * q[..., 1]
        return kinetic + potential

    def coupled(q, p):
        return 0.5 * p.pow(2).sum(-1) * (1 + q.pow(2).sum(-1)) + 0.5 * q.pow(2).sum(-1)

    q, p = torch.randn(2, 1, 3, dtype=f64, generator=gen(16)).unbind(0)
    assert symplectic_defect(leapfrog_step, separable, q, p) < 1e-12
    assert symplectic_defect(euler_step, separable, q, p) > 1e-4  # the check can fail
    assert symplectic_defect(leapfrog_step, coupled, q, p) > 1e-4  # explicit scheme, non-separable H

    torch.manual_seed(2)
    model = InvariantHamiltonian(num_slots=2, dim=16, layers=1, heads=2, width=16, separable=True).double()
    q, p = slots(1, 2, dim=16, seed=17)
    assert symplectic_defect(leapfrog_step, model, q, p) < 1e-10


def test_symplectic_euler_is_symplectic_and_position_verlet():
    """symplectic_euler_step (the `velocity` variant's step): symplectic for a separable H, not an
    explicit Euler; with H = |p|^2/2 + V(q) its p_{t+1} is (q_{t+1} - q_t) / dt, and a p_t that
    is the last displacement over dt gives q_{t+1} - 2 q_t + q_{t-1} = dt^2 (-dV/dq(q_t) + g a)."""
    def separable(q, p):
        return 0.5 * p.pow(2).sum(-1) + 0.1 * p.pow(4).sum(-1) + torch.cos(q).sum(-1) + q[..., 0] * q[..., 1]

    q, p = torch.randn(2, 1, 3, dtype=f64, generator=gen(40)).unbind(0)
    assert symplectic_defect(symplectic_euler_step, separable, q, p) < 1e-12
    assert symplectic_defect(euler_step, separable, q, p) > 1e-4

    g = gen(41)
    q_prev, q_now = torch.randn(2, 3, 2, 4, dtype=f64, generator=g).unbind(0)  # (B, N, D)
    gmat = torch.randn(2, 4, 2, dtype=f64, generator=g)  # (N, D, A)
    action = torch.randn(3, 2, dtype=f64, generator=g)

    def input_matrix(x):
        return torch.sin(x)[..., None] * gmat  # depends on q: g(q_t) must be the one used

    def pendulum(q_, p_):
        return 0.5 * p_.pow(2).flatten(1).sum(-1) - torch.cos(q_).flatten(1).sum(-1)

    dt = 0.3
    q_next, p_next = symplectic_euler_step(pendulum, input_matrix, q_now, (q_now - q_prev) / dt, action, dt)
    force = -torch.sin(q_now) + torch.einsum("bnda,ba->bnd", input_matrix(q_now), action)
    assert torch.allclose(q_next - 2 * q_now + q_prev, dt ** 2 * force, atol=1e-12, rtol=0)
    assert torch.allclose(p_next, (q_next - q_now) / dt, atol=1e-12, rtol=0)
    # leapfrog from the same state is a different step: the test can tell them apart
    q_lf, _ = leapfrog_step(pendulum, input_matrix, q_now, (q_now - q_prev) / dt, action, dt)
    assert (q_lf - q_next).abs().max() > 1e-3


def degenerate_slots(dtype=f64):
    """Batch 0: random. Batch 1: slot 1 = slot 0; slot 2 shares slot 0's frame; slot 3 has a zero
    vector channel; slot 4 has parallel frame vectors; slot 5's frame is slot 0's turned by pi."""
    q, p = slots(2, 6, seed=18, dtype=dtype)
    q = q.clone()
    d = q[1]
    d[1] = d[0]
    d[2, 3:9] = d[0, 3:9]
    d[3, 3:6] = 0
    d[4, 6:9] = 2 * d[4, 3:6]
    d[5, 3:9] = -d[0, 3:9]
    return q, p


@pytest.mark.parametrize("separable", [False, True])
@pytest.mark.parametrize("dtype", [f64, torch.float32])
def test_gradients_finite_on_degenerate_inputs(separable, dtype):
    torch.manual_seed(3)
    model = InvariantHamiltonian(separable=separable).to(dtype)
    q, p = degenerate_slots(dtype)
    q = torch.cat((q, torch.zeros_like(q[:1])))  # batch 2: every frame collapsed
    p = torch.cat((p, p[:1]))
    q.requires_grad_(True)
    dh_dq, dh_dp = hamiltonian_grads(model, q, p, create_graph=True)
    assert torch.isfinite(dh_dq).all() and torch.isfinite(dh_dp).all()
    assert dh_dq[1].abs().sum() > 0 and dh_dp[1].abs().sum() > 0
    loss = dh_dq.pow(2).sum() + dh_dp.pow(2).sum()
    params = [w for w in model.parameters() if w.requires_grad]
    grads = torch.autograd.grad(loss, params + [q], allow_unused=True, materialize_grads=True)
    assert all(torch.isfinite(gr).all() for gr in grads)
    assert sum(gr.abs().sum() for gr in grads[:-1]) > 0 and grads[-1].abs().sum() > 0
    # the degenerate batch element alone also yields non-zero second-order parameter gradients
    dq1, dp1 = hamiltonian_grads(model, q[1:2], p[1:2], create_graph=True)
    loss1 = dq1.pow(2).sum() + dp1.pow(2).sum()
    grads1 = torch.autograd.grad(loss1, params, allow_unused=True, materialize_grads=True)
    assert all(torch.isfinite(gr).all() for gr in grads1) and sum(gr.abs().sum() for gr in grads1) > 0


@pytest.mark.parametrize("step", [euler_step, leapfrog_step, symplectic_euler_step])
def test_integrators_under_no_grad_and_with_create_graph(step):
    torch.manual_seed(4)
    model = InvariantHamiltonian(num_slots=3, layers=1, heads=2, width=32).double()
    gnet = InputMatrix(64, 2).double()
    q, p = slots(2, 3, seed=19)
    action = torch.randn(2, 2, dtype=f64, generator=gen(20))
    with torch.no_grad():
        q1, p1 = step(model, gnet, q, p, action, 0.1)
    assert q1.shape == q.shape and p1.shape == p.shape
    assert not q1.requires_grad and not p1.requires_grad
    assert not torch.allclose(q1, q) and not torch.allclose(p1, p)
    # create_graph=False keeps no graph through H even in grad mode
    q2, p2 = step(model, None, q, p, None, 0.1)
    assert not q2.requires_grad and not p2.requires_grad
    # the same numbers with create_graph=True, now differentiable w.r.t. H's and g's parameters
    q3, p3 = step(model, gnet, q, p, action, 0.1, create_graph=True)
    assert torch.allclose(q3, q1, atol=1e-12) and torch.allclose(p3, p1, atol=1e-12)
    (q3.pow(2).sum() + p3.pow(2).sum()).backward()
    assert sum(w.grad.abs().sum() for w in model.parameters() if w.grad is not None) > 0
    assert gnet.net[-1].weight.grad.abs().sum() > 0
    model.zero_grad()
    q4, _ = step(model, None, q, p, None, 0.1, create_graph=True)
    q4.pow(2).sum().backward()  # through dH/dp alone
    assert model.potential.embed.weight.grad.abs().sum() > 0


@pytest.mark.parametrize("step", [euler_step, leapfrog_step, symplectic_euler_step])
def test_chained_steps_with_create_graph_take_partial_derivatives(step):
    """Chained steps (rollout): p_{t+1} is computed from q_{t+1}, so dH/dq taken w.r.t. q_{t+1}
    itself would also follow the path through p_{t+1} (a total derivative). Values must match
    the no-graph rollout, and the gradient of the rollout must match finite differences."""
    torch.manual_seed(6)
    model = InvariantHamiltonian(num_slots=3, dim=16, layers=1, heads=2, width=16).double()
    gnet = InputMatrix(16, 2, 16).double()
    q, p = slots(2, 3, dim=16, seed=22)
    actions = torch.randn(3, 2, 2, dtype=f64, generator=gen(23))
    weight = torch.randn(2, 3, 16, dtype=f64, generator=gen(24))
    with torch.no_grad():
        qs_ref, ps_ref = rollout(step, model, gnet, q, p, actions, dt=0.1)

    def loss(q0):
        qs, ps = rollout(step, model, gnet, q0, p, actions, dt=0.1, create_graph=True)
        return qs, ps, (weight * qs[-1]).sum() + (weight * ps[-1]).sum()

    q0 = q.clone().requires_grad_(True)
    qs, ps, value = loss(q0)
    assert torch.allclose(qs, qs_ref, atol=1e-12) and torch.allclose(ps, ps_ref, atol=1e-12)
    (grad,) = torch.autograd.grad(value, q0)
    for index in [(0, 0, 0), (0, 1, 4), (1, 2, 9), (1, 0, 15)]:
        e = torch.zeros_like(q)
        e[index] = 1e-6
        fd = (loss(q + e)[2] - loss(q - e)[2]).item() / 2e-6
        assert abs(grad[index].item() - fd) < 1e-6 * max(1.0, abs(fd))


def test_rollout_shapes_and_arguments():
    q, p = slots(2, 3, seed=21)
    gnet = InputMatrix(64, 2).double()
    actions = torch.randn(5, 2, 2, dtype=f64)
    qs, ps = rollout(euler_step, oscillator, gnet, q, p, actions, dt=0.1)
    assert qs.shape == ps.shape == (5, 2, 3, 64)
    q1, p1 = euler_step(oscillator, gnet, q, p, actions[0], 0.1)
    assert torch.allclose(qs[0], q1) and torch.allclose(ps[0], p1)
    qs, _ = rollout(leapfrog_step, oscillator, None, q, p, steps=3)
    assert qs.shape == (3, 2, 3, 64)
    with pytest.raises(ValueError):
        rollout(euler_step, oscillator, None, q, p)
    with pytest.raises(ValueError):
        rollout(euler_step, oscillator, gnet, q, p, actions, steps=4)


def test_input_matrix_shape_and_small_initial_scale():
    torch.manual_seed(5)
    gnet = InputMatrix(64, 3)
    q = torch.randn(4, 6, 64)
    out = gnet(q)
    assert out.shape == (4, 6, 64, 3)
    last = gnet.net[-1]
    assert last.weight.abs().max() <= 1e-3 and last.bias.abs().max() <= 1e-3
    assert out.abs().max() < 0.05 and out.std() > 1e-5
    assert len([m for m in gnet.modules() if isinstance(m, torch.nn.Linear)]) == 3
    # shared across slots: a slot's matrix depends on its own q only
    assert torch.allclose(gnet(q[:, 2:3])[:, 0], out[:, 2])
    force = control_force(gnet, q, torch.ones(4, 3))
    assert torch.allclose(force, out.sum(-1))
    with pytest.raises(TypeError):
        InputMatrix(64)


def test_separable_h_differentiates_only_the_needed_term():
    """For H = K(p) + V(q) the integrators evaluate K alone for dH/dp and V alone for dH/dq:
    the steps (and the parameter gradients through them) equal those of the full H, and the
    Lie Transformer V runs twice per leapfrog step instead of three times."""
    torch.manual_seed(3)
    model = InvariantHamiltonian(num_slots=3, dim=16, layers=1, heads=2, width=16, separable=True).double()
    g = InputMatrix(16, 2, 8).double()
    q, p = slots(2, 3, dim=16, seed=19)
    action = torch.randn(2, 2, dtype=f64, generator=gen(20))

    def full(q, p):  # a plain callable: the integrators cannot see that it is separable
        return model(q, p)

    calls = []
    handle = model.potential.register_forward_hook(lambda *_: calls.append(1))
    for step in (leapfrog_step, euler_step):
        for create_graph in (False, True):
            calls.clear()
            fast = step(model, g, q, p, action, 0.1, create_graph=create_graph)
            n_fast = len(calls)
            calls.clear()
            ref = step(full, g, q, p, action, 0.1, create_graph=create_graph)
            n_ref = len(calls)
            for a, b in zip(fast, ref):
                torch.testing.assert_close(a, b, rtol=1e-12, atol=1e-12)
            if step is leapfrog_step:
                assert (n_fast, n_ref) == (2, 3)
            if create_graph:
                params = list(model.parameters())
                gf = torch.autograd.grad(sum(x.square().sum() for x in fast), params, allow_unused=True)
                gr = torch.autograd.grad(sum(x.square().sum() for x in ref), params, allow_unused=True)
                for a, b in zip(gf, gr):
                    if a is None or b is None:
                        assert a is None and b is None
                    else:
                        torch.testing.assert_close(a, b, rtol=1e-10, atol=1e-12)
    handle.remove()
    with pytest.raises(RuntimeError, match="separable"):
        InvariantHamiltonian(num_slots=2, dim=16, layers=1, heads=2, width=16).kinetic_energy(p[:, :2])


def axis_rotation(angle_deg: float, axis=(0.0, 0.0, 1.0)) -> torch.Tensor:
    """Rodrigues with a unit axis: I + sin(a) K + (1 - cos(a)) K^2 (defined at a = 0 too)."""
    k, a = hat(torch.tensor(axis, dtype=f64)), math.radians(angle_deg)
    return torch.eye(3, dtype=f64) + math.sin(a) * k + (1 - math.cos(a)) * (k @ k)


def test_pair_features_tell_large_rotations_apart():
    """178 deg and 86 deg about one axis (the softened log map gave both |omega| = 1.50), and
    180 deg and the identity, give different pair features; invariance stays exact."""
    from dreamsac.world_model.hamiltonian import PAIR_DIM, pair_features

    def pair(angle):  # two slots: frame 0 the identity, frame 1 rotated by `angle`, 1 apart
        frames = torch.stack((torch.eye(3, dtype=f64), axis_rotation(angle)))[None]  # (1, 2, 3, 3)
        points = torch.tensor([[[0.0, 0.0, 0.0], [1.0, 0.0, 0.0]]], dtype=f64)         # (1, 2, 3)
        return pair_features(frames, points)[0, 0, 1]                                   # (12,)

    assert pair(178.0).shape == (PAIR_DIM,)
    assert (pair(178.0) - pair(86.0)).abs().max() > 0.5
    assert (pair(180.0) - pair(0.0)).abs().max() > 1.0
    gaps = [(pair(a + 1.0) - pair(a)).norm().item() for a in range(0, 180, 10)]
    assert min(gaps) > 0.5 * max(gaps)          # no angle is compressed: the map does not fold
    # exact invariance of the features themselves under a common SE(3) motion, in float64
    q, _ = slots(4, 6, seed=3)
    from dreamsac.world_model.se3 import lift
    frames, points = lift(q)
    rot, trans = random_se3(4, generator=gen(5), translation_scale=3.0)
    q2, _ = apply_se3(q, q, rot, trans)
    frames2, points2 = lift(q2)
    rel_close(pair_features(frames2, points2), pair_features(frames, points))
