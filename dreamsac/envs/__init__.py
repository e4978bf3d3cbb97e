"""Gymnasium pixel environments for DreamSAC.

Names: ``dmc:<domain>_<task>`` for every dm_control suite task (plus the alias
``dmc:cup_catch``), ``fetch:reach`` / ``fetch:push`` / ``fetch:slide``, and the
known-energy physics probes ``probe:pendulum`` / ``probe:spring`` / ``probe:two_body``
(numpy-rendered, no OpenGL; :mod:`dreamsac.envs.probe`), whose names may carry options
(``probe:spring?radius=0.8,bg=grey``, ``probe:pendulum?params=dm``: body size, background, the
DM suite's setting; :func:`registry.parse_env_name`).

Every env returned by :func:`make_env` (:mod:`dreamsac.envs.registry`) has

* observation space ``Dict(image=Box(0, 255, (size, size, 3), uint8))``, plus
  ``goal=Box(-inf, inf, (3,), float32)`` (the desired goal) for Fetch;
* action space ``Box(-1, 1, (A,), float32)``, linearly rescaled to the task's
  bounds; out-of-range actions are clipped;
* action repeat (default 2 for DMC, 1 for Fetch and the probes) with rewards
  summed and one render per agent step, reported by the env as ``env.repeat``
  (:func:`action_repeat` reads it, also of a vector env);
* a time limit in agent steps (default: DMC ceil(1000 / repeat), i.e. 500;
  Fetch ceil(50 / repeat)), ending episodes with ``truncated=True``;
* info: ``success`` (float) at every step for Fetch only (DMC has no such key),
  and ``episode_return`` (float) / ``episode_length`` (int, agent steps) on the
  step that ends an episode; probes add ``energy``, ``work`` and ``state``;
* with ``variant=...`` (:mod:`dreamsac.envs.variants`) the OOD variant's ``train``
  or ``test`` split, and the applied values in the reset info's ``variant``;
* DMC envs expose ``env.physics`` (dm_control's Physics).

:func:`env_kwargs` turns a run's ``cfg.env`` into these keyword arguments and
:func:`from_config` builds its (vector) environment: the trainer's env factory.
:func:`t_anneal_for` is the paper's annealing duration of the exploration reward by task
(``explore.t_anneal: 0`` means this value).

Nothing here imports torch; dm_control and gymnasium_robotics are imported only
when an env is built, after :func:`ensure_gl` has picked ``MUJOCO_GL``.
"""

from __future__ import annotations

import gymnasium as gym

from .gl import RendererUnavailable, ensure_gl
from .registry import T_ANNEAL, known_envs, make_env, t_anneal_for
from .variants import SPLITS, VARIANTS, variants_for
from .vector import make_vector_env

__all__ = ["make_env", "make_vector_env", "known_envs", "ensure_gl", "RendererUnavailable",
           "VARIANTS", "SPLITS", "variants_for", "env_kwargs", "from_config", "action_repeat", "T_ANNEAL",
           "t_anneal_for"]


def env_kwargs(cfg) -> dict:
    """make_env's keyword arguments from a run config's ``env`` section (``cfg.env``; 0 means
    the env's default repeat and time limit)."""
    e = cfg.env
    kw = dict(size=e.size, repeat=e.repeat or None, time_limit=e.time_limit or None, shadows=e.shadows)
    if e.name.startswith("fetch:"):
        kw["reward_type"] = e.reward_type
    if e.variant:
        kw.update(variant=e.variant, split=e.split)
    return kw


def from_config(cfg, num_envs: int = 1, seed: int = 0) -> gym.vector.VectorEnv:
    """``num_envs`` copies of cfg's environment, env i seeded ``seed + i`` (in worker
    processes when ``num_envs > 1``): the env factory of ``train.Trainer``."""
    return make_vector_env(cfg.env.name, num_envs, seed=seed, **env_kwargs(cfg))


def action_repeat(env: gym.Env | gym.vector.VectorEnv) -> int:
    """Environment frames per agent step, as the env reports it (``repeat``); for a vector
    env, its first env's."""
    if isinstance(env, gym.vector.VectorEnv):
        return int(env.get_attr("repeat")[0])
    return int(env.get_wrapper_attr("repeat"))
