"""What does each explorer collect? True physics and learned work along its behaviour.

    python scripts/exploration_data.py runs/explore_symmetry runs/explore_rnd runs/explore_random \
        --episodes 2 --out docs/results/exploration_data.json

For each pretraining run: rebuild its agent, act in its DMC task with the run's behaviour
(the intrinsic actor sampling as during collection, or uniform noise for `random`) for
`--episodes` episodes, and record at every step the true joint velocities and the true
mechanical energy (MuJoCo's potential + kinetic, enabled with mjENBL_ENERGY), and, where the
model has a Hamiltonian, on posterior slot means Z_t: the learned |H(Z_{t+1}) - H(Z_t)|, and
the work r_sym pays for, |H(Phi(Z_t, a_t)) - H(Phi(Z_t, 0))| with the model's mean step Phi.
Prints and writes JSON: spread (std) and mean magnitude of each. Nothing is asserted.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
import torch

from dreamsac.envs import env_kwargs, make_env
from dreamsac.logger import print_json
from dreamsac.runs import load_run


def collect(cfg, agent, episodes: int, seed: int) -> dict:
    import mujoco

    env = make_env(cfg.env.name, seed=seed, **env_kwargs(cfg))
    physics = env.physics
    physics.model.opt.enableflags |= mujoco.mjtEnableBit.mjENBL_ENERGY
    rng = np.random.default_rng(seed)
    qvel, energy, work, action_work = [], [], [], []
    for _ in range(episodes):
        obs, _ = env.reset()
        state = agent.initial_policy_state(1)
        first, done, prev_h = True, False, None
        while not done:
            batch = {k: np.asarray(v)[None] for k, v in obs.items()}
            batch["is_first"] = np.array([first])
            action, state = agent.policy(batch, state, explore=True)
            if agent.random_behavior:
                action = rng.uniform(-1, 1, action.shape).astype(np.float32)
                state = (state[0], torch.as_tensor(action))
            if getattr(agent.wm.dynamics, "hamiltonian", None) is not None:
                with torch.no_grad():
                    h = float(agent.wm.dynamics.energy(state[0]["mean"]))
                    z = state[0]["mean"].float()                         # (1, N, Z)
                    a = torch.as_tensor(action, dtype=torch.float32)
                    both = agent.wm.dynamics.flow(torch.cat((z, z)), torch.cat((a, torch.zeros_like(a))))
                    e = agent.wm.dynamics.energy(both)
                    action_work.append(float((e[0] - e[1]).abs()))
                if prev_h is not None:
                    work.append(abs(h - prev_h))
                prev_h = h
            obs, _, terminated, truncated, _ = env.step(action[0])
            mujoco.mj_energyPos(physics.model.ptr, physics.data.ptr)
            mujoco.mj_energyVel(physics.model.ptr, physics.data.ptr)
            qvel.append(physics.data.qvel.copy())
            energy.append(float(np.sum(physics.data.energy)))
            first, done = False, terminated or truncated
    env.close()
    qvel, energy = np.asarray(qvel), np.asarray(energy)
    out = {"steps": len(energy), "qvel_std_per_joint": qvel.std(0).tolist(),
           "qvel_abs_mean": float(np.abs(qvel).mean()), "energy_mean": float(energy.mean()),
           "energy_std": float(energy.std()), "energy_range": float(energy.max() - energy.min())}
    if work:
        out["learned_work_abs_mean"] = float(np.mean(work))
        out["action_work_abs_mean"] = float(np.mean(action_work))
    return out


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("runs", nargs="+", type=Path)
    p.add_argument("--episodes", type=int, default=2)
    p.add_argument("--seed", type=int, default=7)
    p.add_argument("--out", type=Path)
    args = p.parse_args()

    results = []
    for run in args.runs:
        cfg, agent, counters = load_run(run)
        results.append({"run": str(run), "explore": cfg.explore.kind, "env": cfg.env.name,
                        "t_anneal": cfg.explore.t_anneal, "agent_steps": counters["step"],
                        "updates": counters["updates"], **collect(cfg, agent, args.episodes, args.seed)})
    print_json({"episodes": args.episodes, "results": results}, args.out)


if __name__ == "__main__":
    main()
