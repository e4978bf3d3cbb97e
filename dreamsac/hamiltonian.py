"""Public API of DreamSAC's Hamiltonian dynamics (docs/hamiltonian.md): a thin re-export of

dreamsac.world_model.integrators (euler_step, leapfrog_step, hamiltonian_grads, rollout),
dreamsac.world_model.se3 (slot layout, apply_se3, random_se3) and
dreamsac.world_model.hamiltonian (InvariantHamiltonian, MLPHamiltonian, InputMatrix).
"""

from dreamsac.world_model.hamiltonian import InputMatrix, InvariantHamiltonian, MLPHamiltonian
from dreamsac.world_model.integrators import (
    DT,
    control_force,
    euler_step,
    hamiltonian_grads,
    leapfrog_step,
    rollout,
)
from dreamsac.world_model.se3 import (
    DEFAULT_LAYOUT,
    NUM_VECTORS,
    POINT,
    SCALARS,
    SLOT_DIM,
    VECTORS,
    SlotLayout,
    apply_se3,
    log_se3,
    random_se3,
)

__all__ = [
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
    "log_se3",
    "random_se3",
    "rollout",
]
