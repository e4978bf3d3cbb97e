"""Research variants of the world model: experiments that are not the paper's method, kept
beside the core (docs/research.md). Each is registered by name (registry.py); the config names
the ones to apply, `research.variants: [velocity, mean_start, ...]`, and each variant's
keywords are its subtree `research.<name>`.

    build_world_model(obs_space, action_dim, cfg)   the WorldModel with those variants

The core (dreamsac/world_model/) never imports this package: variants reach it as a subclass of
HamiltonianSSM (kind ssm), of WorldModel (kind world_model), or as loss terms (kind loss).
"""

from __future__ import annotations

from dreamsac.errors import ConfigError
from dreamsac.research import decoding, dynamics, losses, sysid  # noqa: F401  (they register their variants)
from dreamsac.research.registry import VARIANTS, Variant
from dreamsac.world_model.hssm import HamiltonianSSM
from dreamsac.world_model.model import WorldModel

__all__ = ["VARIANTS", "Variant", "build_world_model", "selected"]


def selected(cfg) -> list[Variant]:
    """The variants named in cfg.research.variants, checked: known names, no repeats, at most
    one that decides the prior's dynamics, and the ssm and world_model kinds only with method
    dreamsac."""
    names = list(cfg.research.variants)
    unknown = [n for n in names if n not in VARIANTS]
    if unknown:
        raise ConfigError(f"unknown research variant(s) {unknown} in research.variants; valid: {sorted(VARIANTS)}")
    if len(set(names)) < len(names):
        raise ConfigError(f"research.variants names a variant twice: {names}")
    chosen = [VARIANTS[n] for n in names]
    forms = [v.name for v in chosen if getattr(v.cls, "decides_dynamics", False)]
    if len(forms) > 1:
        raise ConfigError(f"research variants {forms} each decide the prior's dynamics (the form of H, or a "
                          "black box); name one of them (velocity momenta with a black box: black_box_velocity)")
    if cfg.method != "dreamsac":
        only = [v.name for v in chosen if v.kind != "loss"]
        if only:
            raise ConfigError(f"research variant(s) {only} change DreamSAC's world model: use method=dreamsac, "
                              "or only loss variants with dreamerv3")
    return chosen


def compose(base: type, classes: list[type]) -> type:
    """A subclass of base with the variant subclasses first in its MRO, in the order named."""
    if not classes:
        return base
    name = base.__name__ + "+" + "+".join(c.variant_name for c in classes)
    try:
        return type(name, tuple(classes), {"__module__": __name__})
    except TypeError as e:  # an MRO that cannot be linearised
        raise ConfigError(f"research variants {[c.variant_name for c in classes]} cannot be combined: {e}") from None


def build_world_model(obs_space: dict[str, tuple], action_dim: int, cfg) -> WorldModel:
    """The world model of cfg.method with cfg.research.variants applied."""
    chosen = selected(cfg)
    kwargs = lambda v: dict(cfg.research.get(v.name) or {})
    ssm = [v for v in chosen if v.kind == "ssm"]
    ssm_kwargs: dict = {}
    for v in ssm:
        clash = set(ssm_kwargs) & set(kwargs(v))
        if clash:
            raise ConfigError(f"research variant '{v.name}' repeats the keywords {sorted(clash)} of another")
        ssm_kwargs.update(kwargs(v))
    wm_kwargs: dict = {}
    for v in chosen:
        if v.kind == "world_model":
            clash = set(wm_kwargs) & set(kwargs(v))
            if clash:
                raise ConfigError(f"research variant '{v.name}' repeats the keywords {sorted(clash)} of another")
            wm_kwargs.update(kwargs(v))
    wm_class = compose(WorldModel, [v.cls for v in chosen if v.kind == "world_model"])
    try:
        terms = tuple(v.cls(**kwargs(v)) for v in chosen if v.kind == "loss")
        return wm_class(obs_space, action_dim, cfg, ssm_class=compose(HamiltonianSSM, [v.cls for v in ssm]),
                        ssm_kwargs=ssm_kwargs, losses=terms, **wm_kwargs)
    except TypeError as e:  # a keyword in research.<name> that the variant does not take
        if "unexpected keyword" in str(e):
            raise ConfigError(f"research.variants {[v.name for v in chosen]}: {e}") from None
        raise
