"""jaxtissue: time delay and intrinsic noise in gene regulation forming protein patterns in a
mobile epithelium (Bratsun & Zakharov, arXiv:1506.03687), in JAX.

The public API is re-exported here; see README.md for a tour.
"""

from .analysis import find_peaks, lna_spectrum, order_parameters, phases, welch
from .bifurcation import (Curve, HopfCurve, TissueStability, characteristic, continue_curve,
                          generator_matrix, hopf_system, laplacian_modes, linearise,
                          lone_cell_characteristic, lone_cell_hopf_curve, lone_cell_neutral_curve,
                          lone_cell_rightmost_root, mode_rightmost_roots, rightmost_root,
                          steady_state, steady_state_summary, tissue_stability)
from .errors import CapacityError, ParameterError
from .lattice import Neighbours, hex_centres, hex_neighbours
from .params import PRESETS, KineticParams, preset, replace_params
from .ssa import (Network, Reaction, Record, SSAState, advance, autorepressor,
                  autorepressor_counts, divide, init_state, simulate)
from .ssa.spectrum import SpectrumResult, lone_cell_spectrum

__version__ = "0.1.0"

__all__ = [
    "Network",
    "Reaction",
    "Record",
    "SSAState",
    "SpectrumResult",
    "advance",
    "autorepressor",
    "autorepressor_counts",
    "divide",
    "init_state",
    "lone_cell_spectrum",
    "simulate",
    "CapacityError",
    "Curve",
    "HopfCurve",
    "TissueStability",
    "characteristic",
    "continue_curve",
    "find_peaks",
    "generator_matrix",
    "hopf_system",
    "laplacian_modes",
    "linearise",
    "lna_spectrum",
    "lone_cell_characteristic",
    "lone_cell_hopf_curve",
    "lone_cell_neutral_curve",
    "lone_cell_rightmost_root",
    "mode_rightmost_roots",
    "order_parameters",
    "phases",
    "rightmost_root",
    "steady_state",
    "steady_state_summary",
    "tissue_stability",
    "welch",
    "KineticParams",
    "Neighbours",
    "PRESETS",
    "ParameterError",
    "hex_centres",
    "hex_neighbours",
    "preset",
    "replace_params",
]
