"""DreamSAC: Hamiltonian world models via symmetry exploration, on a DreamerV3 backbone.

Subpackages are imported lazily so that environment worker processes stay free of torch.
"""

__version__ = "0.1.0"
