"""World models: the DreamerV3 RSSM baseline (rssm.py) and the shared model and loss (model.py)."""

from dreamsac.world_model.model import WorldModel
from dreamsac.world_model.rssm import RSSM

__all__ = ["RSSM", "WorldModel"]
