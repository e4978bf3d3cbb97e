"""Can DreamSAC's Hamiltonian learn a probe's physics from its true state? (No pixels, no encoder.)

    python scripts/h_on_true_state.py DATA [--steps 1500] [--out docs/results/probe/h_on_true_state.json]

DATA is a `dreamsac collect` folder of probe:pendulum episodes (they keep the true state
(theta, p_theta)). Each variant puts the true state into one slot z = [q, p] of the world
model's layout (coord_dim 16: a point, 4 vectors, 1 scalar) and trains H_phi and g(q) alone, by
the one-step error of the leapfrog step (the imagination integrator, dt = dreamsac.dt) against
the next true state, on the first half of the episodes. Variants:
    lie/scalar      the Lie Transformer H, theta and p_theta in the scalar channel
    lie/cartesian   the Lie Transformer H, the bob's position and momentum as the slot's
                    point and momentum vector (what a pixel encoder would most naturally find)
    lie/pivot       the cartesian bob slot plus a pivot slot at the origin, both carrying
                    the world's axes as vector channels (a frame the invariant H can refer to)
    mlp/cartesian   the unconstrained MLP H ("w/o H_phi") on the same cartesian slot
    mlp/pivot       the MLP H on the two slots of lie/pivot
Reported on the held-out half: the one-step and 16-step open-loop RMSE of the bob's position
(world units) against holding the state still ("copy"), and Pearson(H_phi, true energy).
(docs/results/README.md, section 7b.) Nothing is asserted.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
import torch

from dreamsac.logger import print_json
from dreamsac.world_model import InputMatrix, InvariantHamiltonian, MLPHamiltonian, leapfrog_step

D = 16  # coord_dim of the probe preset
VARIANTS = ("lie/scalar", "lie/cartesian", "lie/pivot", "mlp/cartesian", "mlp/pivot")


def embed(state: np.ndarray, kind: str) -> torch.Tensor:
    """(M, 2) true (theta, p_theta) -> (M, N, 2D) slots z = [q, p] (N = 2 for "pivot")."""
    theta, mom = state[:, 0], state[:, 1]
    z = np.zeros((len(state), 2 if kind == "pivot" else 1, 2 * D), np.float32)
    if kind == "scalar":
        z[:, 0, D - 1], z[:, 0, 2 * D - 1] = theta, mom
        return torch.from_numpy(z)
    # bob position (l = 1) and linear momentum m l theta_dot along the tangent
    z[:, 0, 0], z[:, 0, 1] = np.sin(theta), -np.cos(theta)
    z[:, 0, D + 0], z[:, 0, D + 1] = mom * np.cos(theta), mom * np.sin(theta)
    if kind == "pivot":  # both slots carry the world's axes as vector channels (a frame), and a
        for i in range(3):  # second slot, the pivot at the origin: positions enter H only as
            z[:, :, 3 + 3 * i + i] = 1.0  # the pair's relative pose, so V needs a reference
    return torch.from_numpy(z)


def bob(z: torch.Tensor, kind: str) -> torch.Tensor:
    """Slots -> the bob's (x, y) in world units."""
    if kind == "scalar":
        theta = z[:, 0, D - 1]
        return torch.stack([torch.sin(theta), -torch.cos(theta)], -1)
    return z[:, 0, :2]


def load(data: Path):
    episodes = [dict(np.load(f)) for f in sorted(data.glob("*.npz"))]
    if not episodes or "state" not in episodes[0]:
        raise SystemExit(f"{data} holds no episodes with a true state (collect probe:pendulum with dreamsac collect)")
    half = len(episodes) // 2
    return episodes[:half], episodes[half:]


def energy(state: np.ndarray) -> np.ndarray:
    return state[:, 1] ** 2 / 2 + 9.81 * (1 - np.cos(state[:, 0]))


def run(variant: str, train, test, steps: int, dt: float, seed: int) -> dict:
    h_kind, kind = variant.split("/")
    torch.manual_seed(seed)
    slots = 2 if kind == "pivot" else 1
    H = (InvariantHamiltonian(slots, D, layers=1, heads=2, width=32) if h_kind == "lie"
         else MLPHamiltonian(slots, D, width=32, layers=2))
    g = InputMatrix(D, 1, 32)
    opt = torch.optim.Adam([*H.parameters(), *g.parameters()], 1e-3)
    # transitions (s_t, a_t) -> s_{t+1}: action[t + 1] is the action that led to state[t + 1]
    s0 = np.concatenate([e["state"][:-1] for e in train])
    a0 = np.concatenate([e["action"][1:] for e in train])
    s1 = np.concatenate([e["state"][1:] for e in train])
    z0, z1, act = embed(s0, kind), embed(s1, kind), torch.from_numpy(a0)
    rng = np.random.default_rng(seed)
    for _ in range(steps):
        idx = torch.from_numpy(rng.integers(0, len(z0), 256))
        q, p = z0[idx].split(D, -1)
        qn, pn = leapfrog_step(H, g, q, p, act[idx], dt, create_graph=True)
        loss = (torch.cat([qn, pn], -1) - z1[idx]).square().sum((-2, -1)).mean()
        opt.zero_grad()
        loss.backward()
        opt.step()
    out = {"variant": variant, "train_loss": float(loss)}
    for horizon in (1, 16):
        errs, copies = [], []
        for e in test:
            starts = np.arange(0, len(e["state"]) - horizon - 1, 8)
            z = embed(e["state"][starts], kind)
            q, p = z.split(D, -1)
            for k in range(horizon):
                a = torch.from_numpy(e["action"][starts + k + 1])
                q, p = leapfrog_step(H, g, q, p, a, dt)
            true = bob(embed(e["state"][starts + horizon], kind), kind)
            errs.append((bob(torch.cat([q, p], -1), kind) - true).norm(dim=-1).detach())
            copies.append((bob(z, kind) - true).norm(dim=-1))
        out[f"position_error_h{horizon}"] = float(torch.cat(errs).mean())
        out[f"copy/position_error_h{horizon}"] = float(torch.cat(copies).mean())
    states = np.concatenate([e["state"] for e in test])
    with torch.no_grad():
        q, p = embed(states, kind).split(D, -1)
        h = H(q, p).numpy()
    out["pearson_h_energy"] = float(np.corrcoef(h, energy(states))[0, 1])
    return out


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("data", type=Path)
    p.add_argument("--steps", type=int, default=1500)
    p.add_argument("--dt", type=float, default=0.1, help="the integrator step (dreamsac.dt)")
    p.add_argument("--seeds", type=int, nargs="+", default=[0, 1])
    p.add_argument("--out", type=Path)
    args = p.parse_args()
    torch.set_num_threads(1)
    train, test = load(args.data)
    rows = [run(v, train, test, args.steps, args.dt, s) | {"seed": s}
            for v in VARIANTS for s in args.seeds]
    print_json({"data": str(args.data), "steps": args.steps, "dt": args.dt, "rows": rows}, args.out)


if __name__ == "__main__":
    main()
