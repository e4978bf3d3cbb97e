"""Does an explorer do work? The true work per step of a pretrained policy on a physics probe,
against a uniform-random and a zero-action policy in the same episodes' settings.

    python scripts/probe_work.py runs/p_sym runs/p_rnd --episodes 4 --out docs/results/probe_work.json

The probes (`probe:pendulum`, `probe:spring`, `probe:two_body`) integrate the work W done by the
agent's force along with the state (`info["work"]`, cumulative since reset; envs/probe.py), so
|W_{t+1} - W_t| is the true work of one agent step. For each run: rebuild its agent, act with
its behaviour (the intrinsic actor sampling, as during collection; uniform noise for `random`)
for `--episodes` episodes from seeds `--seed`, `--seed` + 1, ...; then the same for three
reference policies: uniform random actions, random +-1 actions (the largest force, in a random
direction: more work than uniform only by being larger) and zero action. Prints and writes JSON: per policy the mean |work per step|, its std over
episodes, the mean |action| and the mean |a_t - a_{t-1}|. Nothing is asserted.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
import torch

from dreamsac.envs import env_kwargs, make_env
from dreamsac.logger import print_json
from dreamsac.runs import load_run


def rollout(cfg, policy, episodes: int, seed: int) -> dict:
    """Run `policy(obs, first, rng) -> action (A,)` for `episodes` episodes of cfg's probe env."""
    per_episode, actions = [], []
    for k in range(episodes):
        env = make_env(cfg.env.name, seed=seed + k, **env_kwargs(cfg))
        rng = np.random.default_rng(seed + k)
        obs, info = env.reset(seed=seed + k)
        done, first, prev_work, work, acts = False, True, float(info["work"]), [], []
        while not done:
            action = np.asarray(policy(obs, first, rng), np.float32)
            obs, _, terminated, truncated, info = env.step(action)
            work.append(abs(float(info["work"]) - prev_work))
            prev_work, first, done = float(info["work"]), False, terminated or truncated
            acts.append(action)
        env.close()
        per_episode.append(float(np.mean(work)))
        actions.append(np.asarray(acts))
    a = np.concatenate(actions)
    jumps = np.concatenate([np.abs(np.diff(x, axis=0)).sum(-1) for x in actions])
    return {"work_abs_mean": float(np.mean(per_episode)), "work_abs_std_over_episodes": float(np.std(per_episode)),
            "work_abs_per_episode": per_episode, "action_abs_mean": float(np.abs(a).mean()),
            "action_jump_mean": float(jumps.mean()), "steps": int(len(a))}


def agent_policy(agent):
    """The run's behaviour policy, sampling as during collection (uniform for `random`)."""
    state = {"s": None}

    def act(obs, first, rng):
        if first:
            state["s"] = agent.initial_policy_state(1)
        batch = {k: np.asarray(v)[None] for k, v in obs.items()}
        batch["is_first"] = np.array([first])
        action, state["s"] = agent.policy(batch, state["s"], explore=True)
        if agent.random_behavior:
            action = rng.uniform(-1, 1, action.shape).astype(np.float32)
            state["s"] = (state["s"][0], torch.as_tensor(action))
        return action[0]
    return act


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("runs", nargs="+", type=Path)
    p.add_argument("--episodes", type=int, default=4)
    p.add_argument("--seed", type=int, default=100)
    p.add_argument("--out", type=Path)
    args = p.parse_args()

    results, cfg = [], None
    for run in args.runs:
        cfg, agent, counters = load_run(run)
        if not cfg.env.name.startswith("probe:"):
            raise SystemExit(f"{run}: env {cfg.env.name} is not a physics probe (probe:pendulum, ...)")
        results.append({"policy": str(run), "explore": cfg.explore.kind, "agent_steps": counters["step"],
                        "updates": counters["updates"], **rollout(cfg, agent_policy(agent), args.episodes, args.seed)})
    dim = make_env(cfg.env.name, **env_kwargs(cfg)).action_space.shape
    results.append({"policy": "uniform random", **rollout(cfg, lambda o, f, rng: rng.uniform(-1, 1, dim),
                                                          args.episodes, args.seed)})
    results.append({"policy": "random +-1", **rollout(cfg, lambda o, f, rng: rng.choice([-1.0, 1.0], dim),
                                                      args.episodes, args.seed)})
    results.append({"policy": "zero action", **rollout(cfg, lambda o, f, rng: np.zeros(dim), args.episodes, args.seed)})
    print_json({"env": cfg.env.name, "episodes": args.episodes, "seed": args.seed, "results": results}, args.out)


if __name__ == "__main__":
    main()
