"""World models: the DreamerV3 RSSM baseline (rssm.py), the DreamSAC Hamiltonian state-space
model (hssm.py) with its slot encoders (slots.py), and the shared model and loss (model.py)."""

from dreamsac.world_model.model import WorldModel
from dreamsac.world_model.rssm import RSSM

__all__ = ["RSSM", "WorldModel"]
