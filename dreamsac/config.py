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
import os
from pathlib import Path
from typing import Any, Iterable

import yaml

CONFIG_FILE = Path(__file__).with_name("configs.yaml")


class ConfigError(ValueError):
    """A preset, key or value that the configuration does not know."""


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
            raise ConfigError(f"unknown config key '{path}'; valid keys here: {sorted(out)}")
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
        for part in parts[:-1]:
            node = node.setdefault(part, {})
        node[parts[-1]] = value
    return tree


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

    if base is not None:
        return Config(layered(merge(defaults, base)))
    size = layered(defaults)["model"]["size"]
    if size not in sizes:
        raise ConfigError(f"unknown model.size '{size}'; valid sizes: {sorted(sizes)}")
    return Config(layered(merge(defaults, {"model": sizes[size]})))


def save_config(cfg: Config, path: str | os.PathLike) -> None:
    from dreamsac.checkpoint import atomic_write_text

    atomic_write_text(path, yaml.safe_dump(cfg.to_dict(), sort_keys=False))


def load_saved(path: str | os.PathLike) -> Config:
    """Load a run's resolved config (written by `save_config`), checked against defaults."""
    data = read_file(path)
    return Config(merge(read_file()["defaults"], data))


def known_presets(path: str | os.PathLike = CONFIG_FILE) -> list[str]:
    return sorted(read_file(path).get("presets", {}))
