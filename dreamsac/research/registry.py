"""The registry of research variants: a name -> (kind, class), filled by the @variant decorator
in this folder's modules. kind says what a variant changes:

    ssm          a HamiltonianSSM subclass (the prior, the filter, the form of H); DreamSAC only
    world_model  a WorldModel subclass (what the decoder reads)
    loss         a loss term object, `term(wm, post, batch) -> ()`, added to the world-model loss
                 at its own `scale` and logged as wm/<name>_loss; both methods
"""

from __future__ import annotations

from dataclasses import dataclass

KINDS = ("ssm", "world_model", "loss")


@dataclass(frozen=True)
class Variant:
    name: str
    kind: str
    cls: type


VARIANTS: dict[str, Variant] = {}


def variant(name: str, kind: str):
    """Register the decorated class as the research variant `name` of the given kind."""
    if kind not in KINDS:
        raise ValueError(f"unknown variant kind '{kind}'; valid: {list(KINDS)}")

    def register(cls: type) -> type:
        if name in VARIANTS:
            raise ValueError(f"research variant '{name}' is registered twice")
        VARIANTS[name] = Variant(name, kind, cls)
        cls.variant_name = name
        return cls
    return register
