"""Summarise a training run against a random policy: return curve (PNG) and final returns (JSON).

    python scripts/learning_check.py runs/learn_cartpole --episodes 10 --out docs/results

Reads RUN/metrics.jsonl for the curve (training episode returns and periodic evaluation),
evaluates the run's checkpoint greedily for `--episodes` fresh episodes, and a uniform-random
policy for the same number of episodes with the same environment settings. Writes
OUT/<run name>.png and OUT/<run name>.json. Prints the JSON.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

from dreamsac.config import load_saved
from dreamsac.envs import env_kwargs, make_env
from dreamsac.train import Trainer


def random_returns(env_name: str, kwargs: dict, episodes: int, seed: int, constant: float | None = None) -> list[float]:
    """Returns of a uniform-random policy, or of one fixed action in every dimension."""
    env = make_env(env_name, seed=seed, **kwargs)
    rng = np.random.default_rng(seed)
    out = []
    for _ in range(episodes):
        env.reset()
        done, total = False, 0.0
        while not done:
            action = (rng.uniform(-1, 1, env.action_space.shape) if constant is None
                      else np.full(env.action_space.shape, constant)).astype(np.float32)
            _, reward, terminated, truncated, _ = env.step(action)
            total += float(reward)
            done = terminated or truncated
        out.append(total)
    env.close()
    return out


def plot(rows: list[dict], random: list[float], final: tuple, title: str, path: Path, repeat: int) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6, 3.6), dpi=120)
    train = [(r["step"], r["episode/return"]) for r in rows if "episode/return" in r]
    if train:
        ax.plot(*zip(*train), color="tab:blue", alpha=0.5, label="training episodes (explore)")
    ev = [(r["step"], r["eval/return_mean"], r.get("eval/return_std", 0.0)) for r in rows
          if "eval/return_mean" in r]
    if ev:
        s, m, sd = map(np.array, zip(*ev))
        ax.plot(s, m, "o-", color="tab:green", label="evaluation (greedy, mean ± std)")
        ax.fill_between(s, m - sd, m + sd, color="tab:green", alpha=0.2)
    ax.errorbar([final[0]], [final[1]], yerr=[final[2]], fmt="*", ms=12, color="black",
                label=f"final checkpoint ({final[1]:.0f} ± {final[2]:.0f})")
    mu, sd = np.mean(random), np.std(random)
    ax.axhline(mu, color="tab:red", ls="--", label=f"random policy ({mu:.0f} ± {sd:.0f})")
    ax.set_xlabel(f"agent steps (x{repeat} = environment steps)")
    ax.set_ylabel("episode return")
    ax.set_title(title)
    ax.legend(fontsize=7, loc="upper left")
    ax.grid(alpha=0.3)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("run", type=Path)
    p.add_argument("--episodes", type=int, default=10)
    p.add_argument("--out", type=Path, default=Path("docs/results"))
    p.add_argument("--constants", type=float, nargs="*", default=[-1.0, -0.5, 0.5, 1.0],
                   help="fixed actions to score as well (2 episodes each)")
    args = p.parse_args()

    cfg = load_saved(args.run / "config.yaml")
    rows = [json.loads(line) for line in (args.run / "metrics.jsonl").read_text().splitlines()]
    trainer = Trainer(cfg, args.run, resume=True)
    final = trainer.evaluate(args.episodes)
    step, updates, repeat = trainer.step, trainer.updates, trainer.repeat
    actor_grad = trainer.agent.ac.actor_grad
    trainer.close()
    kwargs = env_kwargs(cfg)
    random = random_returns(cfg.env.name, kwargs, args.episodes, seed=cfg.seed + 20_000)
    # a policy can beat random without using the state at all: fixed actions as a second bar
    constants = {str(c): float(np.mean(random_returns(cfg.env.name, kwargs, 2, cfg.seed + 30_000, c)))
                 for c in args.constants}
    name = args.run.name
    summary = {
        "run": str(args.run), "env": cfg.env.name, "agent_steps": step, "updates": updates,
        "agent_final_return_mean": final["eval/return_mean"], "agent_final_return_std": final["eval/return_std"],
        "random_return_mean": float(np.mean(random)), "random_return_std": float(np.std(random)),
        "episodes": args.episodes, "constant_action_return_mean": constants,
        "action_repeat": repeat, "actor_grad": actor_grad,
        "eval_curve": [{"step": r["step"], "mean": r["eval/return_mean"], "std": r.get("eval/return_std")}
                       for r in rows if "eval/return_mean" in r],
    }
    plot(rows, random, (step, final["eval/return_mean"], final["eval/return_std"]),
         f"DreamerV3 ({cfg.env.name}, repeat {repeat}, actor grad {actor_grad}, CPU check)",
         args.out / f"{name}.png", repeat)
    (args.out / f"{name}.json").write_text(json.dumps(summary, indent=2) + "\n")
    print(json.dumps(summary, indent=2))


if __name__ == "__main__":
    main()
