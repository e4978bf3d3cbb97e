"""Gymnasium pixel environments for DreamSAC.

Names: ``dmc:<domain>_<task>`` for every dm_control suite task (plus the alias
``dmc:cup_catch``), ``fetch:reach`` / ``fetch:push`` / ``fetch:slide``, and the
known-energy physics probes ``probe:pendulum`` / ``probe:spring`` / ``probe:two_body``
(numpy-rendered, no OpenGL; :mod:`dreamsac.envs.probe`).

Every env returned by :func:`make_env` has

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

Nothing here imports torch; dm_control and gymnasium_robotics are imported only
when an env is built, after :func:`ensure_gl` has picked ``MUJOCO_GL``.
"""

from __future__ import annotations

import gymnasium as gym

from .gl import RendererUnavailable, ensure_gl
from .variants import SPLITS, VARIANTS, get_variant, variants_for
from .wrappers import EpisodeStats, TimeLimit

__all__ = ["make_env", "make_vector_env", "known_envs", "ensure_gl", "RendererUnavailable",
           "VARIANTS", "SPLITS", "variants_for", "env_kwargs", "from_config", "action_repeat"]


def _registry() -> dict[str, tuple[str, dict]]:
    """Map env name -> (family, constructor args)."""
    from .dmc import dmc_tasks
    from .fetch import FETCH_TASKS
    from .probe import PROBES

    names = {f"dmc:{n}": ("dmc", {"domain": d, "task": t}) for n, (d, t) in dmc_tasks().items()}
    names.update({f"fetch:{t}": ("fetch", {"task": t}) for t in FETCH_TASKS})
    names.update({f"probe:{t}": ("probe", {"system": t}) for t in PROBES})
    return names


def known_envs() -> list[str]:
    """Sorted list of every name accepted by :func:`make_env`."""
    return sorted(_registry())


def make_env(name: str, seed: int | None = 0, *, size: int = 64, repeat: int | None = None,
             time_limit: int | None = None, shadows: bool = True, variant: str | None = None,
             split: str = "train", **kwargs) -> gym.Env:
    """Build the pixel environment ``name`` (see the module docstring for the contract).

    Args:
        name: e.g. ``"dmc:walker_walk"`` or ``"fetch:push"``; see :func:`known_envs`.
        seed: seeds the task's randomness for the first ``reset()``; ``reset(seed=s)``
            reseeds later.
        size: image height and width in pixels.
        repeat: action repeat (default 2 for DMC, 1 for Fetch).
        time_limit: episode length in agent steps (default: ceil(1000 / repeat) for
            DMC, i.e. 1000 dm_control steps; ceil(50 / repeat) for Fetch).
        shadows: False turns off shadow casting: faster rendering, different images.
        variant: an OOD variant defined for ``name`` (``variants_for(name)``), or None.
        split: ``"train"`` or ``"test"`` side of the variant.
        **kwargs: DMC: ``camera`` (int); Fetch: ``reward_type`` ("sparse" | "dense");
            probe: ``dt``, ``substeps``, ``force_scale``.
    """
    registry = _registry()
    if name not in registry:
        raise ValueError(f"unknown environment {name!r}; known: {', '.join(sorted(registry))}")
    family, args = registry[name]
    if variant is not None:
        v = get_variant(name, variant, split)
        kwargs.update(variant=v, split=split, **v.build_kwargs(split))
    elif split not in SPLITS:
        raise ValueError(f"unknown split {split!r}; valid splits: {', '.join(SPLITS)}")
    if repeat is not None:
        kwargs["repeat"] = repeat
    if family == "probe":
        from .probe import PROBE_CLASSES

        env = PROBE_CLASSES[args["system"]](seed=seed, size=size, shadows=shadows, **kwargs)
        env = TimeLimit(env, env.default_time_limit if time_limit is None else time_limit)
        return EpisodeStats(env)
    ensure_gl()  # before dm_control / gymnasium_robotics import mujoco
    if family == "dmc":
        from .dmc import DMCEnv as cls
    else:
        from .fetch import FetchEnv as cls
    env = cls(**args, seed=seed, size=size, shadows=shadows, **kwargs)
    env = TimeLimit(env, env.default_time_limit if time_limit is None else time_limit)
    return EpisodeStats(env)


from .vector import make_vector_env  # noqa: E402  (vector.py imports make_env lazily)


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
