"""warpgran: batched quasi-2D granular dynamics (LAMMPS gran/hertz/history semantics) on NVIDIA Warp.

Public API::

    from warpgran import ModelBuilder, MaterialTable, ContactParameters, Simulator
"""

from .errors import CapacityError, ConfigError
from .materials import ContactParameters, MaterialTable, paper_grain_contact, paper_wall_contact
from .model import Control, Features, Model, ModelBuilder, Precision, State
from .simulate import Simulator

__version__ = "0.1.0"

__all__ = [
    "CapacityError",
    "ConfigError",
    "ContactParameters",
    "Control",
    "Features",
    "MaterialTable",
    "Model",
    "ModelBuilder",
    "Precision",
    "Simulator",
    "State",
    "paper_grain_contact",
    "paper_wall_contact",
]
