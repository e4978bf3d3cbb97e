"""A training run on disk: its directory, its checkpoint's payload, and rebuilding its agent.

A run directory holds everything a run makes (written by `train.Trainer`):
    config.yaml        the resolved configuration (a resumed run reads it back)
    checkpoint.pt      the payload below (atomic, `checkpoint.save_rotating`);
                       checkpoint.prev.pt the one before it (resume falls back to it)
    metrics.jsonl      one JSON object per log step; tb/ the same for TensorBoard
    replay/            episodes as .npz (ongoing ones as .partial.npz at each checkpoint)
    predictions/       open-loop prediction strips (truth / prediction / error)
    eval/              `dreamsac evaluate`'s metrics.json and figures
    .lock              held by the one process that runs in the directory (`rundir.RunLock`)

The checkpoint payload, format "dreamsac-1" (its keys are the format: every checkpoint
written so far resumes, so they are never renamed):
    format, method, config (cfg.to_dict()), explore (cfg.explore.kind),
    agent (state_dict), optimizers {name: state_dict},
    counters {step (agent steps), updates, episodes, credit (fractional updates owed)},
    rng (`checkpoint.rng_state`),
    replay {rng (bit generator state), total_added, episodes (listing), saved_at (time.time())},
    checksum (added by `checkpoint.save_rotating`: SHA-256 of the rest; older files have none)
`offline.fit` writes the same keys (counting updates as steps) plus `offline_data`; its
`agent` holds the world model's `wm.*` keys alone (`load_weights` loads either kind).

`task_config(cfg)` fills in the settings whose 0 means "the task's value" from the env
registry (`explore.t_anneal`: `envs.t_anneal_for`); the trainer and `load_run` apply it before
they build an agent, so the layers below (the exploration streams) never look envs up.
"""

from __future__ import annotations

import os
from collections.abc import Iterable
from pathlib import Path

import torch

from dreamsac import checkpoint as ckpt
from dreamsac.agent import Agent, obs_shapes
from dreamsac.config import Config, eval_config, load_saved
from dreamsac.envs import env_kwargs, make_env, t_anneal_for
from dreamsac.optim import load_optimizer_state
from dreamsac.replay import Replay
from dreamsac.rundir import RunError

FORMAT = "dreamsac-1"
COUNTERS = ("step", "updates", "episodes", "credit")


def task_config(cfg: Config) -> Config:
    """cfg with `explore.t_anneal: 0` (the task's) replaced by the task's T_anneal
    (`envs.t_anneal_for(env.name)`) when the run explores; otherwise cfg itself. A copy: the
    given cfg is not changed."""
    if cfg.explore.kind == "none" or cfg.explore.t_anneal:
        return cfg
    out = Config(cfg.to_dict())
    out.explore["t_anneal"] = t_anneal_for(cfg.env.name)
    return out


def load_weights(agent, weights: dict) -> None:
    """A checkpoint's `agent` state into `agent`: a whole agent's, or a world model's alone
    (`dreamsac fit` saves only the `wm.*` keys; the rest of the agent keeps its initialisation).
    A state that does not fit raises torch's RuntimeError naming the keys."""
    if weights and all(k.startswith("wm.") for k in weights):
        agent.wm.load_state_dict({k[len("wm."):]: v for k, v in weights.items()})
    else:
        agent.load_state_dict(weights)


def payload(cfg: Config, agent, counters: dict, replay: Replay, saved_at: float) -> dict:
    """The checkpoint of a training run (keys in the module docstring)."""
    return {
        "format": FORMAT, "method": cfg.method, "config": cfg.to_dict(),
        "explore": cfg.explore.kind,
        "agent": agent.state_dict(),
        "optimizers": {k: o.state_dict() for k, o in agent.optimizers().items()},
        "counters": {k: counters[k] for k in COUNTERS},
        "rng": ckpt.rng_state(),
        "replay": {"rng": replay.rng.bit_generator.state, "total_added": replay.total_added,
                   "episodes": replay.listing(), "saved_at": saved_at},
    }


def restore(state: dict, cfg: Config, agent, replay: Replay, image_shape: tuple, path: os.PathLike) -> dict:
    """Load a payload into agent, optimisers, RNGs and replay; return its counters. Errors
    name `path` and say what does not fit (another method, a changed model)."""
    if state.get("method") != cfg.method:
        raise RunError(f"checkpoint {path} is of method '{state.get('method')}', the config says '{cfg.method}'")
    try:
        agent.load_state_dict(state["agent"])
    except RuntimeError as err:
        raise RunError(f"checkpoint {path} does not fit this model "
                       f"(was the config changed?): {str(err).splitlines()[0]}") from err
    for name, opt in agent.optimizers().items():
        load_optimizer_state(opt, state["optimizers"][name])
    ckpt.set_rng_state(state["rng"])
    r = state["replay"]
    replay.load(r.get("episodes"), r.get("saved_at"), image_shape, getattr(agent, "action_dim", None))
    replay.rng.bit_generator.state = r["rng"]
    replay.total_added = r["total_added"]
    return dict(state["counters"])


def load_run(run: str | os.PathLike, fresh: bool = False, overrides: Iterable[str] = ()) -> tuple[Config, Agent, dict]:
    """Rebuild a run's agent from RUN/config.yaml and RUN/checkpoint.pt (for evaluation and
    scripts). Returns (cfg, agent in eval mode on CPU, counters). `fresh=True` skips loading
    the weights: the same architecture at its initialisation, as a reference. `overrides`
    ("key=value", config.EVAL_KEYS only) change how the model is stepped, e.g.
    dreamsac.imag_integrator=euler."""
    run = Path(run)
    cfg = load_saved(run / "config.yaml")
    if overrides:
        cfg = eval_config(cfg, overrides, str(run / "config.yaml"))
    cfg = task_config(cfg)
    env = make_env(cfg.env.name, **env_kwargs(cfg))
    obs, action_dim = obs_shapes(env.observation_space), int(env.action_space.shape[0])
    env.close()
    state = ckpt.load_checkpoint(run / "checkpoint.pt")
    torch.manual_seed(cfg.seed)
    agent = Agent(obs, action_dim, cfg, "cpu")
    if not fresh:
        load_weights(agent, state["agent"])
    return cfg, agent.eval(), state["counters"]
