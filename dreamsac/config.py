"""Configuration: named presets from one YAML file, merged in order, plus dotted overrides.

    cfg = load_config(["tiny"], ["train.steps=2000", "env.name=dmc:cartpole_swingup"])
    cfg.train.steps          # 2000 (typed like the default: int)

Resolution order: `defaults` < the `sizes` row named by `model.size` < presets (in the order
given) < overrides. Every key must already exist in `defaults`; an unknown key, preset or size
raises `ConfigError` naming the valid ones. Override values are parsed with `yaml.safe_load`
and must match the type of the default (an int is accepted where a float is expected).
"""

from __future__ import annotations

import copy
import math
import os
import re
from pathlib import Path
from typing import Any, Iterable

import yaml

from dreamsac.checkpoint import atomic_write_text
from dreamsac.errors import ConfigError

CONFIG_FILE = Path(__file__).with_name("configs.yaml")


class Config(dict):
    """A dict with attribute access (`cfg.model.lr`); nested dicts are Configs too."""

    def __init__(self, data: dict | None = None):
        super().__init__()
        for key, value in (data or {}).items():
            self[key] = Config(value) if isinstance(value, dict) else value

    def __getattr__(self, key: str) -> Any:
        try:
            return self[key]
        except KeyError:
            raise AttributeError(f"config has no key '{key}'; valid: {sorted(self)}") from None

    def to_dict(self) -> dict:
        return {k: v.to_dict() if isinstance(v, Config) else v for k, v in self.items()}


def read_file(path: str | os.PathLike = CONFIG_FILE) -> dict:
    with open(path) as f:
        return yaml.safe_load(f)


def _check_type(path: str, default: Any, value: Any) -> Any:
    if isinstance(value, str) and isinstance(default, (int, float)) and not isinstance(default, bool):
        try:  # YAML 1.1 reads "1e6" as a string
            value = float(value)
        except ValueError:
            pass
    if isinstance(default, bool):
        ok = isinstance(value, bool)
    elif isinstance(default, float):
        ok = isinstance(value, (int, float)) and not isinstance(value, bool)
        value = float(value) if ok else value
    elif isinstance(default, int):
        ok = isinstance(value, int) and not isinstance(value, bool)
        if not ok and isinstance(value, float) and value.is_integer():  # allow 1e6 for steps
            ok, value = True, int(value)
        if ok and path != "seed" and not -2**63 <= value < 2**63:  # torch and NumPy hold 64-bit integers
            raise ConfigError(f"'{path}' must fit in a 64-bit integer, got {value!r}; set it with --set {path}=...")
    elif isinstance(default, str):  # a bare number is fine where a name is expected
        value = str(value) if isinstance(value, (int, float)) and not isinstance(value, bool) else value
        ok = isinstance(value, str)
    elif isinstance(default, dict):
        ok = isinstance(value, dict)
    else:
        ok = True
    if not ok:
        raise ConfigError(f"'{path}' expects {type(default).__name__}, got {value!r}")
    return value


def merge(base: dict, update: dict, prefix: str = "") -> dict:
    """Return `base` with `update` merged in; keys of `update` must exist in `base`."""
    out = copy.deepcopy(base)
    for key, value in update.items():
        path = f"{prefix}{key}"
        if key not in out:
            hint = f" ({path} is now {MOVED[path]}; docs/research.md)" if path in MOVED else ""
            raise ConfigError(f"unknown config key '{path}'{hint}; valid keys here: {sorted(out)}")
        if isinstance(value, dict) and value and not isinstance(out[key], dict):
            raise ConfigError(f"'{path}' is a setting ({type(out[key]).__name__}), not a section: it has no key "
                              f"'{next(iter(value))}' below it; set it with --set {path}=VALUE")
        if isinstance(out[key], dict) and isinstance(value, dict):
            out[key] = merge(out[key], value, path + ".")
        else:
            out[key] = _check_type(path, out[key], value)
    return out


def parse_overrides(items: Iterable[str]) -> dict:
    """Turn ["a.b=1", "c=x"] into {"a": {"b": 1}, "c": "x"} (values via yaml.safe_load)."""
    tree: dict = {}
    for item in items:
        if "=" not in item:
            raise ConfigError(f"override '{item}' is not of the form key.path=value")
        key, raw = item.split("=", 1)
        value = yaml.safe_load(raw) if raw.strip() else ""
        node = tree
        parts = key.strip().split(".")
        for i, part in enumerate(parts[:-1]):
            node = node.setdefault(part, {})
            if not isinstance(node, dict):  # train.steps=5 train.steps.x=1
                above = ".".join(parts[:i + 1])
                raise ConfigError(f"override '{item}' puts a key below '{above}', which another override sets "
                                  f"to the value {node!r}; a setting has no keys below it: drop one of the two")
        if isinstance(node.get(parts[-1]), dict) and not isinstance(value, dict):  # train.steps.x=1 train.steps=5
            raise ConfigError(f"override '{item}' sets '{key.strip()}' to a value, but another override sets keys "
                              f"below it; a setting has no keys below it: drop one of the two")
        node[parts[-1]] = value
    return tree


# Methods that are another method with a preset: `method: hgn` (`--method hgn`) resolves to
# method dreamsac with the `hgn` preset merged after the other presets and before the overrides
# (HGN++'s recipe from DreamSAC's parts, docs/research.md); the saved config says dreamsac.
METHOD_ALIASES: dict[str, tuple[str, str]] = {"hgn": ("dreamsac", "hgn")}


def load_config(
    presets: Iterable[str] = (),
    overrides: Iterable[str] | dict = (),
    path: str | os.PathLike = CONFIG_FILE,
    base: dict | None = None,
) -> Config:
    """Resolve defaults < size row < presets < overrides into one Config.

    With `base` (e.g. a pretrained run's config) the layers go on top of it instead of the
    defaults and the size row is not applied again: the architecture is the base's.
    """
    spec = read_file(path)
    defaults, sizes, known = spec["defaults"], spec.get("sizes", {}), spec.get("presets", {})
    presets = list(presets)
    for name in presets:
        if name not in known:
            raise ConfigError(f"unknown preset '{name}'; valid presets: {sorted(known)}")
    over = overrides if isinstance(overrides, dict) else parse_overrides(overrides)

    def layered(base: dict) -> dict:
        cfg = base
        for name in presets:
            cfg = merge(cfg, known[name])
        return merge(cfg, over)

    alias = METHOD_ALIASES.get(layered(merge(defaults, base or {})).get("method"))
    if alias is not None:  # method=hgn: method=dreamsac with the hgn preset after the others
        method, preset = alias
        presets = [*(n for n in presets if n != preset), preset]
        over = merge(over, {"method": method})

    if base is not None:
        return Config(validate(layered(merge(defaults, base))))
    size = layered(defaults)["model"]["size"]
    if size not in sizes:
        raise ConfigError(f"unknown model.size '{size}'; valid sizes: {sorted(sizes)}")
    return Config(validate(layered(merge(defaults, {"model": sizes[size]}))))


# ----------------------------------------------------------------------------- ranges
# Every numeric setting's valid range, checked by `validate` whenever a config is resolved or
# read back. "pos" > 0, "nonneg" >= 0, "prob" in [0, 1]; floats must also be finite. Keys not listed are free (names, flags) or checked where they are used.
RANGES: dict[str, str] = {
    **{f"replay.{k}": "pos" for k in ("batch", "length", "capacity")},
    **{f"train.{k}": "pos" for k in ("steps", "train_ratio", "log_every")},
    **{f"train.{k}": "nonneg" for k in ("prefill", "eval_every", "eval_episodes", "save_every", "video_every", "curve_every",
                                        "max_nonfinite")},
    "threads": "nonneg",
    "env.size": "pos", "env.repeat": "nonneg", "env.time_limit": "nonneg", "env.num_envs": "pos",
    **{f"model.{k}": "pos" for k in ("deter", "hidden", "stoch", "classes", "depth", "units", "bins",
                                       "lr", "eps", "clip")},
    "model.layers": "nonneg", "model.kl_free": "nonneg", "model.weight_decay": "nonneg",
    "model.unimix": "prob", "model.group_lr.prior_std": "nonneg", "model.group_lr.dynamics": "nonneg",
    **{f"model.loss_scales.{k}": "nonneg" for k in ("image", "vector", "reward", "cont", "dyn", "rep", "vr")},
    **{f"dreamsac.{k}": "pos" for k in ("slots", "coord_dim", "slot_dim", "slot_iters", "backbone_width",
                                          "post_min_std", "h_layers", "h_heads", "h_width", "g_hidden", "dt",
                                          "prior_init_std", "prior_min_std", "vr_temperature", "vr_dim")},
    "dreamsac.energy_metrics_every": "nonneg", "dreamsac.vr_frames": "pos",
    "research.prior_noise.sigma": "nonneg", "research.hill.scale": "nonneg", "research.hill.states": "pos",
    "research.sysid.context": "pos", "research.sysid.horizon": "pos", "research.sysid.kl_scale": "nonneg",
    **{f"research.{v}.{k}": kind for v in ("overshoot", "latent_overshoot")
       for k, kind in (("steps", "pos"), ("starts", "nonneg"), ("scale", "nonneg"))},
    "explore.t_anneal": "nonneg", "explore.smooth": "nonneg", "explore.target_ema": "prob",
    **{f"explore.{k}": "pos" for k in ("rnd_feat", "rnd_width", "rnd_frames", "members", "lr")},
    "adapt.hamiltonian_lr": "pos",
    **{f"behavior.{k}": "pos" for k in ("horizon", "min_std", "max_std", "actor_lr", "critic_lr", "eps", "clip",
                                          "slow_critic_every", "retnorm_limit")},
    **{f"behavior.{k}": "prob" for k in ("discount", "lam", "retnorm_decay", "retnorm_lo", "retnorm_hi",
                                           "slow_critic_fraction")},
    "behavior.entropy": "nonneg", "behavior.slow_reg": "nonneg", "behavior.units": "nonneg", "behavior.layers": "nonneg",
}
# Settings that name one of a few options, checked with the ranges (one line naming the valid ones).
CHOICES: dict[str, tuple[str, ...]] = {
    "behavior.act": ("silu", "elu"),                      # the keys of nets.ACTIVATIONS (tested)
    "behavior.actor_dist": ("normal", "tanh_normal"),     # behavior.Actor.DISTS reads these
    "research.prior_noise.dirs": ("all", "across"),       # research.dynamics.PriorNoise.DIRS (tested)
    "research.sysid.initial_encoder": ("filter", "stacked"),  # research.sysid.SystemIdentification's (tested)
    "research.sysid.decode": ("q", "qp"),
    "research.sysid.integrator": ("leapfrog", "euler", "symplectic_euler"),
}
PRECISIONS = ("float32", "bfloat16", "auto")  # auto: agent.resolve_precision
# `device`: its forms (agent.resolve_device also checks that the machine has it, when a run starts)
DEVICE_FORMS = re.compile(r"auto|cpu|mps|cuda(:[0-9]+)?")
DEVICE_TEXT = "auto, cpu, cuda, cuda:N (N = 0, 1, ...) or mps"
# `seed` (and the --seed of collect and evaluate): NumPy's legacy seeding (np.random.seed) and
# MuJoCo / dm_control's task RandomState take seeds below 2**32, and the code adds counts to the
# seed (env i of a vector env: seed + i; episode resets: seed + step; evaluation episodes:
# seed + 10_000 + episodes); a bound of 2**31 - 1 leaves the other 2**31 to those offsets.
SEED_MAX = 2**31 - 1
SEED_TEXT = (f"an integer from 0 to {SEED_MAX} (2**31 - 1: NumPy and MuJoCo take seeds below 2**32, "
             f"and runs add step and episode counts to it)")
_RANGE_TEXT = {"pos": "> 0", "nonneg": ">= 0", "prob": "in [0, 1]"}


def _get(tree: dict, dotted: str):
    node = tree
    for part in dotted.split("."):
        if not isinstance(node, dict) or part not in node:
            return None
        node = node[part]
    return node


def validate(cfg: dict, source: str = "the configuration") -> dict:
    """Check every setting of `RANGES` and a few relations; raise one `ConfigError` naming
    the key, its value, the valid range and where it came from. Returns cfg."""
    for key, kind in RANGES.items():
        value = _get(cfg, key)
        if value is None or isinstance(value, bool) or not isinstance(value, (int, float)):
            continue
        ok = math.isfinite(value) and {"pos": value > 0, "nonneg": value >= 0,
                                        "prob": 0 <= value <= 1}[kind]
        if not ok:
            raise ConfigError(f"'{key}' must be {'finite and ' if isinstance(value, float) else ''}"
                              f"{_RANGE_TEXT[kind]}, got {value!r} (in {source}); set it with --set {key}=...")
    for key, valid in CHOICES.items():
        value = _get(cfg, key)
        if value is not None and value not in valid:
            raise ConfigError(f"'{key}' must be one of {', '.join(valid)}, got {value!r} (in {source}); "
                              f"set it with --set {key}=...")
    seed = cfg.get("seed")
    if seed is not None and not (isinstance(seed, int) and not isinstance(seed, bool) and 0 <= seed <= SEED_MAX):
        raise ConfigError(f"'seed' must be {SEED_TEXT}, got {seed!r} (in {source}); set it with --seed or "
                          f"--set seed=...")
    device = cfg.get("device")
    if device is not None and not (isinstance(device, str) and DEVICE_FORMS.fullmatch(device)):
        raise ConfigError(f"'device' must be {DEVICE_TEXT}, got {device!r} (in {source}); set it with --device "
                          f"or --set device=...")
    precision = cfg.get("precision", "float32")
    if precision not in PRECISIONS:
        raise ConfigError(f"'precision' must be one of {', '.join(PRECISIONS)}, got {precision!r} (in {source}); "
                          f"set it with --set precision=...")
    size = _get(cfg, "env.size")
    if isinstance(size, int) and (size < 16 or size & (size - 1)):
        raise ConfigError(f"'env.size' must be a power of two >= 16 (the encoders halve it down to 4x4), "
                          f"got {size} (in {source})")
    bound = _get(cfg, "research.metric_kinetic.metric_bound")
    if isinstance(bound, (int, float)) and not isinstance(bound, bool) and not 0 <= bound < 1:
        raise ConfigError(f"'research.metric_kinetic.metric_bound' must be in [0, 1) (0: an unbounded mass), "
                          f"got {bound!r} (in {source}); set it with --set research.metric_kinetic.metric_bound=...")
    variants = _get(cfg, "research.variants")
    if variants is not None and not (isinstance(variants, list) and all(isinstance(v, str) for v in variants)):
        raise ConfigError(f"'research.variants' must be a list of variant names, got {variants!r} (in {source}); "
                          f"set it with --set research.variants=[name,...] (docs/research.md)")
    b = cfg.get("behavior", {})
    if isinstance(b.get("min_std"), (int, float)) and isinstance(b.get("max_std"), (int, float)) \
            and b["min_std"] > b["max_std"]:
        raise ConfigError(f"'behavior.min_std' ({b['min_std']}) must not exceed 'behavior.max_std' "
                          f"({b['max_std']}) (in {source})")
    if isinstance(b.get("retnorm_lo"), (int, float)) and isinstance(b.get("retnorm_hi"), (int, float)) \
            and b["retnorm_lo"] >= b["retnorm_hi"]:
        raise ConfigError(f"'behavior.retnorm_lo' must be below 'behavior.retnorm_hi' (in {source})")
    return cfg


def save_config(cfg: Config, path: str | os.PathLike) -> None:
    atomic_write_text(path, yaml.safe_dump(cfg.to_dict(), sort_keys=False))


def load_saved(path: str | os.PathLike) -> Config:
    """Load a run's resolved config (written by `save_config`), checked against defaults."""
    try:
        data = read_file(path)
    except yaml.YAMLError as err:
        raise ConfigError(f"{path} is not valid YAML ({str(err).splitlines()[0]}); restore it or start a new run") from err
    if not isinstance(data, dict):
        raise ConfigError(f"{path} does not hold a configuration (a YAML mapping); restore it or start a new run")
    defaults = read_file()["defaults"]
    for key, value in data.items():  # a section that is not a mapping (`model: 5`) would trip upgrade_legacy
        if isinstance(defaults.get(key), dict) and not isinstance(value, dict):
            raise ConfigError(f"'{key}' in {path} must be a section (a YAML mapping), got {value!r}; fix it "
                              f"there or restore the file")
    try:
        upgraded = upgrade_legacy(data, saved=True)
    except (TypeError, ValueError, AttributeError) as err:  # e.g. model.loss_scales: 5
        raise ConfigError(f"{path} does not hold a run configuration this version can read ({err}); "
                          f"restore it or start a new run") from err
    try:
        merged = merge(defaults, upgraded)
    except ConfigError as err:  # the key's message; the file is where to fix it
        raise ConfigError(f"{err} (in {path}); fix it there or restore the file") from err
    return Config(validate(merged, str(path)))


# ----------------------------------------------------------------------------- old run directories
# Runs saved before the research variants moved out of the core hold them as flat keys of
# `dreamsac` and `model`. `upgrade_legacy` maps such a config onto `research.variants`, so that
# an old run resumes, evaluates and adapts as the model it trained; `MOVED` names each key's new
# place for the one line that refuses an old key in --set.
MOVED = {
    "dreamsac.kinetic": "research.variants=[quadratic_kinetic|residual_kinetic|metric_kinetic]",
    "dreamsac.metric_bound": "research.metric_kinetic.metric_bound",
    "dreamsac.momentum": "research.variants=[velocity] (or black_box_velocity)",
    "dreamsac.dynamics": "research.variants=[black_box]",
    "dreamsac.prior_from": "research.variants=[mean_start]",
    "dreamsac.first_prior": "research.variants=[integrated_first_prior] for 'step'; 'initial' is the default",
    "dreamsac.prior_noise": "research.variants=[prior_noise] with research.prior_noise.sigma",
    "dreamsac.prior_noise_dirs": "research.prior_noise.dirs",
    "dreamsac.hill_margin": "research.hill.margin",
    "dreamsac.decoder_input": "research.variants=[slot_decoder] for 'slots'",
    "dreamsac.prior_std_lr": "model.group_lr.prior_std",
    "dreamsac.dynamics_lr": "model.group_lr.dynamics",
    "model.overshoot": "research.variants=[overshoot] with research.overshoot.steps",
    "model.latent_overshoot": "research.variants=[latent_overshoot] with research.latent_overshoot.steps",
    "model.overshoot_starts": "research.overshoot.starts and research.latent_overshoot.starts",
    "model.loss_scales.overshoot": "research.overshoot.scale",
    "model.loss_scales.latent_overshoot": "research.latent_overshoot.scale",
    "model.loss_scales.hill": "research.variants=[hill] with research.hill.scale",
}


def upgrade_legacy(data: dict, saved: bool = False) -> dict:
    """A config tree (a saved run's, or overrides) in the flat keys of before the research
    variants -> the same model in today's keys. A tree with a `research` section, or (if not
    `saved`) with none of the old keys, is returned as it is. A saved run (`saved`) without
    `dreamsac.first_prior` comes from before that key existed and ran its first step through H
    (`integrated_first_prior`)."""
    d, m = dict(data.get("dreamsac") or {}), dict(data.get("model") or {})
    scales = dict(m.get("loss_scales") or {})
    old = [k for k in MOVED if _get({"dreamsac": d, "model": {**m, "loss_scales": scales}}, k) is not None]
    if "research" in data or not (old or saved):
        return data
    out = copy.deepcopy(data)
    for key in MOVED:
        section, *rest = key.split(".")
        node = out.get(section, {})
        for part in rest[:-1]:
            node = node.get(part, {})
        node.pop(rest[-1], None)
    names, research = [], {}
    dreamsac = data.get("method", "dreamerv3") == "dreamsac"
    if dreamsac:
        if d.get("dynamics") == "mlp":
            names.append("black_box_velocity" if d.get("momentum") == "velocity" else "black_box")
        elif d.get("momentum") == "velocity":
            names.append("velocity")
        elif d.get("kinetic", "learned") != "learned":
            names.append(f"{d['kinetic']}_kinetic")
            if d["kinetic"] == "metric":
                research["metric_kinetic"] = {"metric_bound": d.get("metric_bound", 0.5)}
        if d.get("prior_from") == "mean":
            names.append("mean_start")
        if d.get("first_prior", "step" if saved else "initial") == "step":
            names.append("integrated_first_prior")
        if d.get("prior_noise", 0) > 0:
            names.append("prior_noise")
            research["prior_noise"] = {"sigma": d["prior_noise"], "dirs": d.get("prior_noise_dirs", "all")}
        if d.get("decoder_input") == "slots":
            names.append("slot_decoder")
        if d.get("prior_std_lr") or d.get("dynamics_lr"):
            out.setdefault("model", {})["group_lr"] = {"prior_std": d.get("prior_std_lr", 0.0),
                                                       "dynamics": d.get("dynamics_lr", 0.0)}
    for name in ("overshoot", "latent_overshoot"):
        if m.get(name, 0) > 0:
            names.append(name)
            research[name] = {"steps": m[name], "starts": m.get("overshoot_starts", 1),
                              "scale": scales.get(name, 1.0 if name == "overshoot" else 0.5)}
    if dreamsac and scales.get("hill", 0) > 0:
        names.append("hill")
        research["hill"] = {"margin": d.get("hill_margin", 0.0), "scale": scales["hill"]}
    out["research"] = {"variants": names, **research}
    return out


def known_presets(path: str | os.PathLike = CONFIG_FILE) -> list[str]:
    return sorted(read_file(path).get("presets", {}))


# ----------------------------------------------------------------------------- a run's config
# The three ways a run gets its configuration (`dreamsac train / pretrain / finetune / fit`):
# a new run resolves presets and overrides (`load_config`); a resumed run reads its saved
# config.yaml (`resume_config`); an adaptation starts from the source run's (`adaptation_config`).

# Settings a resume may change: none of them is part of the saved state's shape or meaning.
RESUME_KEYS = ("train", "replay.batch", "replay.length", "replay.capacity", "threads", "device",
               "precision", "env.num_envs", "dreamsac.energy_metrics_every", "dreamsac.checkpoint_backbone")


# what `dreamsac evaluate --set` may change: how a trained world model is stepped, none of its
# parameters (docs/evaluation.md)
EVAL_KEYS = ("dreamsac.imag_integrator", "dreamsac.train_integrator", "dreamsac.dt")


def keys_outside(over: dict, allowed: tuple[str, ...], prefix: str = "") -> list[str]:
    """Dotted keys of the overrides `over` not under any of the `allowed` keys (RESUME_KEYS:
    what a resume may not change; EVAL_KEYS: what an evaluation may not)."""
    bad = []
    for k, v in over.items():
        key = f"{prefix}{k}"
        if key in allowed:
            continue
        bad += keys_outside(v, allowed, key + ".") if isinstance(v, dict) else [key]
    return bad


def eval_config(cfg: Config, overrides: Iterable[str], source: str) -> Config:
    """A saved run's configuration with evaluation-time overrides (EVAL_KEYS) applied; any other
    key is refused, naming it, since it would not match the checkpoint's training."""
    over = parse_overrides(overrides)
    bad = keys_outside(over, EVAL_KEYS)
    if bad:
        raise ConfigError(f"evaluate --set cannot change {', '.join(bad)}; it may change only "
                          f"{', '.join(EVAL_KEYS)} (docs/evaluation.md)")
    return Config(validate(merge(cfg.to_dict(), over), f"{source} with --set"))


def resume_config(logdir: str | os.PathLike, overrides: Iterable[str] = ()) -> Config:
    """The configuration of a resumed run: LOGDIR/config.yaml with the overrides of the
    RESUME_KEYS applied (any other key is refused, naming it)."""
    logdir = Path(logdir)
    if not any((logdir / f).exists() for f in ("checkpoint.pt", "checkpoint.prev.pt")):
        raise ConfigError(f"nothing to resume: {logdir / 'checkpoint.pt'} does not exist")
    saved = logdir / "config.yaml"
    cfg = load_saved(saved)
    over = parse_overrides(overrides)
    bad = keys_outside(over, RESUME_KEYS)
    if bad:
        raise ConfigError(f"--resume cannot change {', '.join(bad)} (it is part of the saved state); "
                          f"only {', '.join(RESUME_KEYS)} may change (docs/config.md)")
    return Config(validate(merge(cfg.to_dict(), over), f"{saved} with --set"))


def source_checkpoint(path: str | os.PathLike) -> Path:
    """A run directory or a checkpoint file -> the checkpoint file."""
    path = Path(path)
    file = path / "checkpoint.pt" if path.is_dir() else path
    if not file.exists():
        raise FileNotFoundError(f"no pretrained checkpoint at {file} (give a run directory or a .pt file)")
    return file


def adaptation_config(source: str | os.PathLike, mode: str, presets: Iterable[str] = (),
                      overrides: Iterable[str] = (), method: str | None = None) -> Config:
    """The configuration of a new adaptation run (`dreamsac finetune`, `fit --from`): the
    source run's config.yaml, which fixes the architecture, then presets and overrides, with
    no exploration and adapt.mode / adapt.source set. The weights are loaded once, later, by
    `adaptation.prepare`."""
    file = source_checkpoint(source)
    saved = file.parent / "config.yaml"
    if not saved.exists():
        raise ConfigError(f"no config.yaml beside {file}: adaptation reads the source run's configuration "
                          f"from it; give the run directory, or put its config.yaml next to the checkpoint")
    base = load_saved(saved).to_dict()
    if method and method != base["method"]:
        raise ConfigError(f"the checkpoint is a '{base['method']}' model; --method {method} does not match it")
    return load_config(presets, ["explore.kind=none", f"adapt.mode={mode}", f"adapt.source={file.resolve()}",
                                 *overrides], base=base)
