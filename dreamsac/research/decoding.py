"""What the image decoder reads (not in the paper; docs/research.md)."""

from __future__ import annotations

import torch

from dreamsac.errors import ConfigError
from dreamsac.research.registry import variant
from dreamsac.world_model.model import WorldModel
from dreamsac.world_model.ssm import State


@variant("slot_decoder", "world_model")
class SlotDecoder(WorldModel):
    """p(x_t | Z_t): the decoder reads the slots alone, not (h_t, Z_t), so that a predicted frame
    can only come from the slots, and hence from the Hamiltonian's flow. DreamSAC only."""

    def __init__(self, obs_space, action_dim, cfg, **kwargs):
        if cfg.method != "dreamsac":
            raise ConfigError("research variant 'slot_decoder' decodes DreamSAC's slots: use method=dreamsac")
        super().__init__(obs_space, action_dim, cfg, **kwargs)

    def decoder_input_dim(self) -> int:
        return self.dynamics.slots * self.dynamics.zdim

    def decode(self, state: State) -> torch.Tensor:
        z = state["stoch"]                                                     # (B, [T,] N, Z)
        return self.decoder(z.reshape(*z.shape[:-2], -1))
