"""World models: the state-space-model interface (ssm.py), the DreamerV3 RSSM (rssm.py), the
DreamSAC Hamiltonian state-space model (hssm.py) with its slot encoders (slots.py), and the
shared model and loss (model.py).

The Hamiltonian API (docs/hamiltonian.md) is exported here: the integrators
(world_model.integrators), the slot layout and SE(3) action (world_model.se3), and H_phi and
g(q) (world_model.hamiltonian).
"""

from dreamsac.world_model.hamiltonian import InputMatrix, InvariantHamiltonian, MLPHamiltonian
from dreamsac.world_model.integrators import (
    DT,
    control_force,
    euler_step,
    hamiltonian_grads,
    leapfrog_step,
    rollout,
    symplectic_euler_step,
)
from dreamsac.world_model.model import WorldModel
from dreamsac.world_model.rssm import RSSM
from dreamsac.world_model.se3 import (
    DEFAULT_LAYOUT,
    NUM_VECTORS,
    POINT,
    SCALARS,
    SLOT_DIM,
    VECTORS,
    SlotLayout,
    apply_se3,
    random_se3,
)
from dreamsac.world_model.ssm import StateSpaceModel

__all__ = [
    "RSSM",
    "StateSpaceModel",
    "WorldModel",
    "DEFAULT_LAYOUT",
    "DT",
    "NUM_VECTORS",
    "POINT",
    "SCALARS",
    "SLOT_DIM",
    "VECTORS",
    "InputMatrix",
    "InvariantHamiltonian",
    "MLPHamiltonian",
    "SlotLayout",
    "apply_se3",
    "control_force",
    "euler_step",
    "hamiltonian_grads",
    "leapfrog_step",
    "random_se3",
    "rollout",
    "symplectic_euler_step",
]
