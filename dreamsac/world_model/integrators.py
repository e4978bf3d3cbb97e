"""Integrators of the controlled Hamiltonian dynamics (paper Eq. 1, Supp. B.2).

    dq/dt = dH/dp,    dp/dt = -dH/dq + g(q) a

euler_step: explicit Euler, used while training the world model (Supp. B.2 "Dual Integration").
leapfrog_step: the paper's explicit leapfrog with the control in both momentum half-steps,
    used in imagination and evaluation; symplectic when H = K(p) + V(q) and a = 0.
symplectic_euler_step: kick, then drift (not in the paper): the step of the `velocity` research
    variant, where p_t is the last step's velocity, half a step behind q_t; with
    H = |p|^2/2 + V(q) it is Stormer-Verlet in position form (docs/research.md).

Every step has the signature step(hamiltonian, input_matrix, q, p, action, dt, *, create_graph)
-> (q_next, p_next). Shapes: q, p (B, ...) alike; hamiltonian(q, p) -> (B,); input_matrix(q)
-> (B, ..., A); action (B, A). input_matrix=None or action=None: autonomous dynamics.

Gradients of H come from torch.autograd.grad inside torch.enable_grad(), so the steps also run
under torch.no_grad(). create_graph=False (imagination, evaluation): q, p are detached before H
is differentiated, the returned dH terms carry no graph and nothing is kept; the explicit q, p
and g(q) a terms still follow the ambient autograd mode. create_graph=True (world-model
training): the dH terms are differentiable w.r.t. H's parameters and the upstream q, p. They
are partial derivatives in both modes, also when steps are chained directly (`rollout`), where
p_{t+1} is itself computed from q_{t+1}: each differentiated input enters H through an alias
node, so autograd does not also follow the path from q_{t+1} through p_{t+1}.
torch.inference_mode() is not supported (its tensors cannot enter autograd); use no_grad.
"""

from __future__ import annotations

from typing import Callable

import torch

Hamiltonian = Callable[[torch.Tensor, torch.Tensor], torch.Tensor]
InputMatrixFn = Callable[[torch.Tensor], torch.Tensor]
Step = Callable[..., tuple[torch.Tensor, torch.Tensor]]

DT = 0.1  # paper, Supp. Table 7: physics integration step


def _grads(
    hamiltonian: Hamiltonian, q: torch.Tensor, p: torch.Tensor, wrt: tuple[int, ...], create_graph: bool
) -> tuple[torch.Tensor, ...]:
    """Partial derivatives of sum_b H(q, p)_b w.r.t. the inputs listed in wrt (0: q, 1: p)."""
    # the label lets benchmarks/bench_update.py report the share of an update spent here
    with torch.enable_grad(), torch.profiler.record_function("hamiltonian_grads"):
        inputs = [q, p]
        for i in wrt:
            x = inputs[i]
            if not create_graph or not x.requires_grad:
                inputs[i] = x.detach().requires_grad_(True)
            else:
                # an alias node, so that the gradient is the partial derivative: differentiated
                # w.r.t. x itself, autograd would also follow every path from x into the other
                # argument (p_{t+1} is computed from q_{t+1} when steps are chained)
                inputs[i] = x.view_as(x)
        if not create_graph:
            inputs = [x if i in wrt else x.detach() for i, x in enumerate(inputs)]
        energy = _energy_for(hamiltonian, inputs, wrt)  # (B,)
        if not energy.requires_grad:  # H independent of every differentiated input
            return tuple(torch.zeros_like(inputs[i]) for i in wrt)
        return torch.autograd.grad(
            energy.sum(), [inputs[i] for i in wrt], create_graph=create_graph, materialize_grads=True
        )


def _energy_for(hamiltonian: Hamiltonian, inputs: list[torch.Tensor], wrt: tuple[int, ...]) -> torch.Tensor:
    """H(q, p), or only the term that depends on the one differentiated input when H is
    separable, H = K(p) + V(q), and says so (`separable` plus `kinetic_energy(p)` and
    `potential_energy(q)`, as InvariantHamiltonian(separable=True)): dH/dp = dK/dp needs no
    V, the Lie Transformer, and dH/dq = dV/dq no K. Leapfrog's dH/dp step then skips H's
    expensive part. The gradient is the same either way."""
    if getattr(hamiltonian, "separable", False) and len(wrt) == 1:
        if wrt == (0,):
            return hamiltonian.potential_energy(inputs[0])
        return hamiltonian.kinetic_energy(inputs[1])
    return hamiltonian(*inputs)


def hamiltonian_grads(
    hamiltonian: Hamiltonian, q: torch.Tensor, p: torch.Tensor, create_graph: bool = False
) -> tuple[torch.Tensor, torch.Tensor]:
    """(dH/dq, dH/dp) at (q, p), each shaped like q (the vector field of paper Eq. 1)."""
    dh_dq, dh_dp = _grads(hamiltonian, q, p, (0, 1), create_graph)
    return dh_dq, dh_dp


def control_force(input_matrix: InputMatrixFn | None, q: torch.Tensor, action: torch.Tensor | None):
    """g(q) a: (B, ..., A) contracted with (B, A) over A -> (B, ...), or None when autonomous."""
    if input_matrix is None or action is None:
        return None
    return torch.einsum("b...a,ba->b...", input_matrix(q), action.to(q.dtype))


def _kick(p: torch.Tensor, dh_dq: torch.Tensor, force: torch.Tensor | None, dt) -> torch.Tensor:
    """p + dt (-dH/dq + g(q) a)."""
    drift = -dh_dq if force is None else force - dh_dq
    return p + dt * drift


def euler_step(
    hamiltonian: Hamiltonian,
    input_matrix: InputMatrixFn | None,
    q: torch.Tensor,
    p: torch.Tensor,
    action: torch.Tensor | None,
    dt,
    *,
    create_graph: bool = False,
) -> tuple[torch.Tensor, torch.Tensor]:
    """Explicit Euler on paper Eq. 1 (Supp. B.2, world-model training):

    q_{t+1} = q_t + dt dH/dp(q_t, p_t),   p_{t+1} = p_t + dt (-dH/dq(q_t, p_t) + g(q_t) a_t).
    """
    dh_dq, dh_dp = hamiltonian_grads(hamiltonian, q, p, create_graph)
    force = control_force(input_matrix, q, action)
    return q + dt * dh_dp, _kick(p, dh_dq, force, dt)


def leapfrog_step(
    hamiltonian: Hamiltonian,
    input_matrix: InputMatrixFn | None,
    q: torch.Tensor,
    p: torch.Tensor,
    action: torch.Tensor | None,
    dt,
    *,
    create_graph: bool = False,
) -> tuple[torch.Tensor, torch.Tensor]:
    """Explicit leapfrog with control in both momentum half-steps, exactly as paper Supp. B.2:

    p_{t+1/2} = p_t + dt/2 (-dH/dq(q_t, p_t) + g(q_t) a_t)
    q_{t+1}   = q_t + dt dH/dp(q_t, p_{t+1/2})
    p_{t+1}   = p_{t+1/2} + dt/2 (-dH/dq(q_{t+1}, p_{t+1/2}) + g(q_{t+1}) a_t)

    Three gradient evaluations of H, each w.r.t. one argument only.
    """
    half = 0.5 * dt
    (dh_dq,) = _grads(hamiltonian, q, p, (0,), create_graph)
    p_half = _kick(p, dh_dq, control_force(input_matrix, q, action), half)
    (dh_dp,) = _grads(hamiltonian, q, p_half, (1,), create_graph)
    q_next = q + dt * dh_dp
    (dh_dq,) = _grads(hamiltonian, q_next, p_half, (0,), create_graph)
    p_next = _kick(p_half, dh_dq, control_force(input_matrix, q_next, action), half)
    return q_next, p_next


def symplectic_euler_step(
    hamiltonian: Hamiltonian,
    input_matrix: InputMatrixFn | None,
    q: torch.Tensor,
    p: torch.Tensor,
    action: torch.Tensor | None,
    dt,
    *,
    create_graph: bool = False,
) -> tuple[torch.Tensor, torch.Tensor]:
    """Semi-implicit (symplectic) Euler, the momentum first (not in the paper):

    p_{t+1} = p_t + dt (-dH/dq(q_t, p_t) + g(q_t) a_t),   q_{t+1} = q_t + dt dH/dp(q_t, p_{t+1}).

    Symplectic when H = K(p) + V(q) and a = 0 (for such H, dH/dq(q_t, p_t) does not depend on
    p_t). With H = |p|^2/2 + V(q), p_{t+1} = (q_{t+1} - q_t) / dt exactly, so a p_t that is the
    last step's displacement over dt stays one, and the step is Stormer-Verlet in position form:
    q_{t+1} - 2 q_t + q_{t-1} = dt^2 (-dV/dq(q_t) + g(q_t) a_t). Two gradient evaluations of H.
    """
    (dh_dq,) = _grads(hamiltonian, q, p, (0,), create_graph)
    p_next = _kick(p, dh_dq, control_force(input_matrix, q, action), dt)
    (dh_dp,) = _grads(hamiltonian, q, p_next, (1,), create_graph)
    return q + dt * dh_dp, p_next


def rollout(
    step: Step,
    hamiltonian: Hamiltonian,
    input_matrix: InputMatrixFn | None,
    q: torch.Tensor,
    p: torch.Tensor,
    actions: torch.Tensor | None = None,
    steps: int | None = None,
    dt=DT,
    *,
    create_graph: bool = False,
) -> tuple[torch.Tensor, torch.Tensor]:
    """Iterate `step` T times: actions (T, B, A), or None with steps=T for a zero-action rollout.

    Returns qs, ps of shape (T, B, ...): the states *after* each step, so qs[t] follows
    actions[t]; the initial (q, p) is not included (cat it in front for T + 1 states).
    """
    if actions is not None:
        if steps is not None and steps != actions.shape[0]:
            raise ValueError(f"steps={steps} but actions has {actions.shape[0]} steps")
        steps = actions.shape[0]
    if steps is None:
        raise ValueError("give actions (T, B, A) or steps=T")
    qs, ps = [], []
    for t in range(steps):
        action = None if actions is None else actions[t]
        q, p = step(hamiltonian, input_matrix, q, p, action, dt, create_graph=create_graph)
        qs.append(q)
        ps.append(p)
    return torch.stack(qs), torch.stack(ps)
