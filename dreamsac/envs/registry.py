"""The environment registry: every name :func:`make_env` accepts, building one (the contract
is in :mod:`dreamsac.envs`), and the per-task constant of the paper that depends on the task
alone: T_anneal, the duration of the exploration reward's annealing (:func:`t_anneal_for`).

A probe's name may carry options after a ``?``, separated by ``,`` (or ``&``):
``probe:spring?radius=0.6,bg=grey``, ``probe:pendulum?params=dm`` (:func:`parse_env_name`;
the options are in :mod:`dreamsac.envs.probe`). The name is the run's ``env.name``, so the
options are recorded in its config.yaml and every env built from it (training, evaluation,
vector workers) has them."""

from __future__ import annotations

import gymnasium as gym

from dreamsac.errors import ConfigError

from .dmc import DMCEnv, dmc_tasks
from .fetch import FETCH_TASKS, FetchEnv
from .gl import ensure_gl
from .probe import OPTIONS as PROBE_OPTIONS
from .probe import PROBE_CLASSES, PROBES
from .variants import SPLITS, get_variant
from .wrappers import EpisodeStats, TimeLimit


def _registry() -> dict[str, tuple[str, dict]]:
    """Map env name -> (family, constructor args)."""
    names = {f"dmc:{n}": ("dmc", {"domain": d, "task": t}) for n, (d, t) in dmc_tasks().items()}
    names.update({f"fetch:{t}": ("fetch", {"task": t}) for t in FETCH_TASKS})
    names.update({f"probe:{t}": ("probe", {"system": t}) for t in PROBES})
    return names


# T_anneal in environment steps (paper Supp. B.4, Table "Annealing duration"): Fetch tasks by
# their exact env name, DMC tasks by domain (every task of a listed domain shares the value).
T_ANNEAL: dict[str, float] = {
    "fetch:reach": 2e5,
    "fetch:push": 5e5,
    "fetch:slide": 1e6,
    "acrobot": 2e5,
    "reacher": 5e5,
    "hopper": 5e5,
    "walker": 5e5,
    "cheetah": 5e5,
    "quadruped": 1e6,
    "humanoid": 1e6,
}


def t_anneal_for(env_name: str, default: float = 5e5) -> float:
    """T_anneal of an env name: exact match first ('fetch:slide'), then the domain of a
    'dmc:<domain>_<task>' name ('dmc:walker_walk' -> 'walker'); anything else -> `default`.
    The domain comes from the dm_control task list (:func:`dmc_tasks`), since domains and
    tasks both contain underscores ('humanoid_CMU_run', 'acrobot_swingup_sparse'). The runs
    layer fills `explore.t_anneal: 0` in with it (`runs.task_config`)."""
    env_name = base_env_name(env_name)
    if env_name in T_ANNEAL:
        return float(T_ANNEAL[env_name])
    if env_name.startswith("dmc:"):
        domain, _ = dmc_tasks().get(env_name[len("dmc:"):], (None, None))
        if domain in T_ANNEAL:
            return float(T_ANNEAL[domain])
    return float(default)


def parse_env_name(name: str) -> tuple[str, dict[str, str]]:
    """``"probe:spring?radius=0.6,bg=grey"`` -> ``("probe:spring", {"radius": "0.6", "bg": "grey"})``;
    a name without ``?`` -> (name, {}). Raises one ConfigError line for an unknown base name, an
    option on a non-probe env, an unknown or repeated option or an item that is not key=value
    (the values are checked by the env)."""
    base, sep, query = str(name).partition("?")
    registry = _registry()
    if base not in registry:
        raise ConfigError(f"unknown environment {base!r}; known: {', '.join(sorted(registry))}")
    if not sep:
        return base, {}
    example = "e.g. probe:spring?radius=0.6,bg=grey"
    if registry[base][0] != "probe":
        raise ConfigError(f"{name!r}: options after '?' exist for the probes only ({example})")
    options: dict[str, str] = {}
    for item in query.replace("&", ",").split(","):
        key, eq, value = (part.strip() for part in item.partition("="))
        if not eq or not key or not value:
            raise ConfigError(f"env option {item!r} in {name!r} is not key=value ({example}; "
                              f"options: {', '.join(PROBE_OPTIONS)})")
        if key not in PROBE_OPTIONS:
            raise ConfigError(f"unknown env option {key!r} in {name!r}; options: {', '.join(PROBE_OPTIONS)} "
                              f"(docs/envs.md)")
        if key in options:
            raise ConfigError(f"env option {key!r} is given twice in {name!r}")
        options[key] = value
    return base, options


def base_env_name(name: str) -> str:
    """The name without its options: ``"probe:spring?radius=0.6"`` -> ``"probe:spring"``
    (not checked)."""
    return str(name).partition("?")[0]


def known_envs() -> list[str]:
    """Sorted list of every name accepted by :func:`make_env` (probes also with options,
    :func:`parse_env_name`)."""
    return sorted(_registry())


def make_env(name: str, seed: int | None = 0, *, size: int = 64, repeat: int | None = None,
             time_limit: int | None = None, shadows: bool = True, variant: str | None = None,
             split: str = "train", **kwargs) -> gym.Env:
    """Build the pixel environment ``name`` (the contract: :mod:`dreamsac.envs`).

    Args:
        name: e.g. ``"dmc:walker_walk"`` or ``"fetch:push"``; see :func:`known_envs`. A probe's
            name may carry options: ``"probe:spring?radius=0.6,bg=grey"`` (:func:`parse_env_name`).
        seed: seeds the task's randomness for the first ``reset()``; ``reset(seed=s)``
            reseeds later.
        size: image height and width in pixels.
        repeat: action repeat (default 2 for DMC, 1 for Fetch and the probes); the env
            reports it as ``env.repeat``.
        time_limit: episode length in agent steps (default: ceil(1000 / repeat) for
            DMC, i.e. 1000 dm_control steps; ceil(50 / repeat) for Fetch).
        shadows: False turns off shadow casting: faster rendering, different images.
        variant: an OOD variant defined for ``name`` (``variants_for(name)``), or None.
        split: ``"train"`` or ``"test"`` side of the variant.
        **kwargs: DMC: ``camera`` (int); Fetch: ``reward_type`` ("sparse" | "dense");
            probe: ``dt``, ``substeps``, ``force_scale``, and the name's options ``radius``,
            ``bg``, ``params`` (given both ways, they must agree).
    """
    name, options = parse_env_name(name)
    for key, value in options.items():
        if key in kwargs and str(kwargs[key]) != value:
            raise ConfigError(f"env option {key}={value} in the name contradicts {key}={kwargs[key]!r}")
        kwargs[key] = value
    family, args = _registry()[name]
    if variant is not None:
        v = get_variant(name, variant, split)
        kwargs.update(variant=v, split=split, **v.build_kwargs(split))
    elif split not in SPLITS:
        raise ConfigError(f"unknown split {split!r}; valid splits: {', '.join(SPLITS)}")
    if repeat is not None:
        kwargs["repeat"] = repeat
    if family == "probe":
        env = PROBE_CLASSES[args["system"]](seed=seed, size=size, shadows=shadows, **kwargs)
        env = TimeLimit(env, env.default_time_limit if time_limit is None else time_limit)
        return EpisodeStats(env)
    ensure_gl()  # before dm_control / gymnasium_robotics import mujoco (inside DMCEnv / FetchEnv)
    cls = DMCEnv if family == "dmc" else FetchEnv
    env = cls(**args, seed=seed, size=size, shadows=shadows, **kwargs)
    env = TimeLimit(env, env.default_time_limit if time_limit is None else time_limit)
    return EpisodeStats(env)
