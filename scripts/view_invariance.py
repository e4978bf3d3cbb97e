"""Viewpoint-invariance score of a DreamSAC encoder: same states, several camera azimuths.

    python scripts/view_invariance.py runs/vr_gamma1 runs/vr_gamma0 --out docs/results/view_invariance.json

For each run: rebuild the agent from RUN/config.yaml and RUN/checkpoint.pt, reset the run's
DMC task with M seeds and take 10 random actions each (M physical states), render each from V azimuths with a
dm_control MovableCamera (same look-at, distance and elevation), and encode every image as a
first frame (posterior slot means from the initial state: deterministic). Score:

    ratio = mean ||z(s, v) - z(s, v')||  (same state, different views)
            / mean ||z(s, v) - z(s', v)||  (different states, same view)

0 means the latents ignore the camera; about 1 or more means the camera matters as much as the
state. A freshly initialised model with the same config is scored too, as a reference.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
import torch

from dreamsac.envs import ensure_gl, make_env
from dreamsac.evaluation.metrics import first_frame, invariance
from dreamsac.logger import print_json
from dreamsac.runs import load_run


def render_views(env_name: str, states: int, azimuths: list[float], seed: int, size: int = 64,
                 distance: float = 0.9, elevation: float = -60.0) -> np.ndarray:
    """(M, V, size, size, 3) uint8 images of M states seen from V azimuths."""
    ensure_gl()  # before dm_control is imported, so it renders with the chosen backend
    from dm_control.mujoco.engine import MovableCamera

    env = make_env(env_name, seed=seed, shadows=False)
    rng = np.random.default_rng(seed)
    images = []
    for m in range(states):
        env.reset(seed=seed + m)  # a new random initial state (and target) per state
        for _ in range(10):
            env.step(rng.uniform(-1, 1, env.action_space.shape).astype(np.float32))
        cam = MovableCamera(env.physics, size, size)
        views = []
        for az in azimuths:
            cam.set_pose(np.zeros(3), distance, az, elevation)
            views.append(cam.render().copy())
        images.append(views)
    env.close()
    return np.asarray(images)


@torch.no_grad()
def latents(agent, images: np.ndarray) -> torch.Tensor:
    """(M, V, H, W, 3) -> (M, V, N*Z) posterior slot means of each image as a first frame."""
    M, V = images.shape[:2]
    flat = torch.as_tensor(images.reshape(M * V, *images.shape[2:]))
    return agent.wm.dynamics.latent(first_frame(agent.wm, {"image": flat})).reshape(M, V, -1)


def score(z: torch.Tensor) -> dict:
    """The same ratio as `dreamsac evaluate` (dreamsac.evaluation.metrics.invariance)."""
    return invariance(z)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("runs", nargs="+", type=Path)
    p.add_argument("--states", type=int, default=8)
    p.add_argument("--azimuths", type=float, nargs="+", default=[0, 22.5, 45, 67.5, 90])
    p.add_argument("--seed", type=int, default=123)
    p.add_argument("--out", type=Path)
    args = p.parse_args()

    results = []
    for run in args.runs:
        cfg, agent, counters = load_run(run)
        images = render_views(cfg.env.name, args.states, args.azimuths, args.seed, cfg.env.size)
        trained = score(latents(agent, images))
        _, fresh, _ = load_run(run, fresh=True)
        results.append({"run": str(run), "env": cfg.env.name, "gamma_vr": cfg.model.loss_scales.vr,
                        "agent_steps": counters["step"], "updates": counters["updates"],
                        "trained": trained, "untrained_same_config": score(latents(fresh, images))})
    out = {"azimuths_deg": args.azimuths, "states": args.states, "elevation_deg": -60.0,
           "results": results}
    print_json(out, args.out)


if __name__ == "__main__":
    main()
