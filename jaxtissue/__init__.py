"""jaxtissue: time delay and intrinsic noise in gene regulation forming protein patterns in a
mobile epithelium (Bratsun & Zakharov, arXiv:1506.03687), in JAX.

The public API is re-exported here; see README.md for a tour.
"""

from .errors import CapacityError, ParameterError
from .lattice import Neighbours, hex_centres, hex_neighbours
from .params import PRESETS, KineticParams, preset, replace_params

__version__ = "0.1.0"

__all__ = [
    "CapacityError",
    "KineticParams",
    "Neighbours",
    "PRESETS",
    "ParameterError",
    "hex_centres",
    "hex_neighbours",
    "preset",
    "replace_params",
]
