"""jaxtissue: time delay and intrinsic noise in gene regulation forming protein patterns in a
mobile epithelium (Bratsun & Zakharov, arXiv:1506.03687), in JAX.

The public API is re-exported here; see README.md for a tour.
"""

from .analysis import find_peaks, lna_spectrum, order_parameters, phases, welch
from .bifurcation import (Curve, HopfCurve, TissueStability, characteristic, continue_curve,
                          generator_matrix, hopf_system, laplacian_modes, linearise,
                          lone_cell_characteristic, lone_cell_hopf_curve, lone_cell_neutral_curve,
                          lone_cell_rightmost_root, mode_rightmost_roots, rightmost_root,
                          steady_state_summary, tissue_stability)
from .dde import DDEState
from .dde import Solution as DDESolution
from .dde import advance as advance_dde
from .dde import init as init_dde
from .dde import solve as solve_dde
from .dde import solve_chunked as solve_dde_chunked
from .dde import solve_reference as solve_dde_reference
from .errors import CapacityError, ParameterError
from .kinetics import cell_rhs, neighbour_sum, steady_state, tissue_rhs
from .lattice import Neighbours, hex_centres, hex_neighbours
from .params import PRESETS, KineticParams, TissueParams, preset, replace_params
from .tissue import Mesh, check_topology, neighbour_table, stripe, validate_mesh
from .ssa import (FastLaw, Network, Reaction, Record, SlowScaleRecord, SSAState, advance,
                  advance_grid, autorepressor, autorepressor_counts, divide, fast_law, init_state,
                  sample_fast_state, simulate, simulate_slow_scale, slow_scale_network)
from .workflows.spectrum import SpectrumResult, lone_cell_spectrum
from .tissue import proliferate, run_tissue, save_animation, save_tissue_png

__version__ = "0.1.0"

__all__ = [
    "FastLaw",
    "SlowScaleRecord",
    "fast_law",
    "sample_fast_state",
    "simulate_slow_scale",
    "slow_scale_network",
    "Network",
    "Reaction",
    "Record",
    "SSAState",
    "SpectrumResult",
    "advance",
    "advance_grid",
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
    "DDESolution",
    "DDEState",
    "advance_dde",
    "cell_rhs",
    "init_dde",
    "neighbour_sum",
    "solve_dde",
    "solve_dde_chunked",
    "solve_dde_reference",
    "tissue_rhs",
    "welch",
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
