"""Batched environments: several :func:`dreamsac.envs.make_env` envs in one VectorEnv.

Contract relied on by the trainer (gymnasium 1.x, ``AutoresetMode.NEXT_STEP``):

* ``obs, infos = venv.reset()``; ``obs["image"]`` is uint8 (N, size, size, 3) and,
  for Fetch, ``obs["goal"]`` is float32 (N, 3). Env i is seeded with ``seed + i``.
* ``obs, reward, terminated, truncated, infos = venv.step(actions)`` with
  ``actions`` float32 (N, A) in [-1, 1]; reward float64 (N,), flags bool (N,).
* After env i reports ``terminated[i] or truncated[i]``, the *next* ``step()``
  ignores ``actions[i]``, resets env i and returns its first observation with
  ``reward[i] == 0`` and both flags False. So a transition whose previous step
  ended the episode must not be stored as (last obs, action, first obs).
* ``infos`` is a dict of arrays, one entry per env, with a boolean mask
  ``infos["_key"]`` saying which envs set ``key`` on this step:
  ``infos["episode_return"][i]`` (float64) and ``infos["episode_length"][i]``
  (int64) are valid where ``infos["_episode_return"][i]`` is True, i.e. on the
  step that ended env i's episode; ``infos["success"][i]`` (Fetch only) is valid
  where ``infos["_success"][i]`` (every step except reset steps). Keys absent on
  a step are absent from ``infos``, so read them with ``infos.get(...)``.

Parallel envs run in ``spawn``-ed worker processes: each worker imports
``dreamsac.envs`` (and re-imports the launching ``__main__`` module), so keep
those imports light and guard scripts with ``if __name__ == "__main__":``.
"""

from __future__ import annotations

import functools
import signal

import gymnasium as gym
from gymnasium.vector import AsyncVectorEnv, AutoresetMode, SyncVectorEnv

from dreamsac.errors import ConfigError

from .gl import ensure_gl
from .registry import make_env, parse_env_name


def make_vector_env(name: str, num_envs: int, seed: int = 0, parallel: bool | None = None,
                    **env_kwargs) -> gym.vector.VectorEnv:
    """``num_envs`` copies of ``make_env(name, seed + i, **env_kwargs)``.

    ``parallel=None`` means parallel (AsyncVectorEnv, one spawned process per env)
    when ``num_envs > 1``, else in-process (SyncVectorEnv).
    """
    if num_envs < 1:
        raise ConfigError(f"num_envs must be >= 1, got {num_envs}")
    _, options = parse_env_name(name)  # fail here, not inside a worker: unknown names, bad options
    if options:  # a probe (numpy, milliseconds): its option values are checked by building one
        make_env(name, seed, **env_kwargs).close()
    if parallel is None:
        parallel = num_envs > 1
    make = _worker_env if parallel else make_env
    fns = [functools.partial(make, name, seed + i, **env_kwargs) for i in range(num_envs)]
    if parallel:
        ensure_gl()  # children inherit MUJOCO_GL and the probe cache through os.environ
        return AsyncVectorEnv(fns, context="spawn", autoreset_mode=AutoresetMode.NEXT_STEP)
    return SyncVectorEnv(fns, autoreset_mode=AutoresetMode.NEXT_STEP)


def _worker_env(name: str, seed: int, **env_kwargs):
    """make_env inside a worker process, which leaves SIGINT and SIGTERM to its parent: a
    Ctrl-C reaches the whole process group, and the trainer checkpoints and closes the
    workers itself (a worker killed by the signal would break its pipe first). A worker
    whose parent dies exits when its pipe closes."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, signal.SIG_IGN)
    return make_env(name, seed, **env_kwargs)
