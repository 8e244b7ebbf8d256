"""jaxtissue: time delay and intrinsic noise in gene regulation forming protein patterns in a
mobile epithelium (Bratsun & Zakharov, arXiv:1506.03687), in JAX.

The public API is re-exported here; see README.md for a tour.
"""

from .errors import CapacityError, ParameterError
from .lattice import Neighbours, hex_centres, hex_neighbours
from .params import PRESETS, KineticParams, TissueParams, preset, replace_params
from .tissue import Mesh, check_topology, neighbour_table, stripe, validate_mesh
from .tissue import proliferate, run_tissue, save_animation, save_tissue_png

__version__ = "0.1.0"

__all__ = [
    "CapacityError",
    "KineticParams",
    "Mesh",
    "Neighbours",
    "PRESETS",
    "ParameterError",
    "TissueParams",
    "check_topology",
    "hex_centres",
    "hex_neighbours",
    "neighbour_table",
    "preset",
    "proliferate",
    "replace_params",
    "run_tissue",
    "save_animation",
    "save_tissue_png",
    "stripe",
    "validate_mesh",
]
