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
from .errors import CapacityError, ParameterError, SolverError, TissueError
from .kinetics import cell_rhs, neighbour_sum, steady_state, tissue_rhs
from .lattice import Neighbours, hex_centres, hex_neighbours
from .patterns import (correlation_length, count_cores, dominant_wavelength,
                       order_parameter_series, periodic_box, phase_distribution,
                       spatial_correlation, winding_numbers)
from .params import PRESETS, KineticParams, TissueParams, preset, replace_params
from .tissue import Mesh, check_topology, neighbour_table, stripe, validate_mesh
from . import coupled, dde, ssa, tissue
from .ssa import (FastLaw, Gene, Network, Reaction, Record, SlowScaleRecord, SSAState, advance,
                  advance_grid, autorepressor, autorepressor_counts, fast_law, init_state,
                  sample_fast_state, simulate, simulate_slow_scale, slow_scale_network)
from .workflows.spectrum import SpectrumResult, lone_cell_spectrum
from .tissue import proliferate, run_tissue, save_animation, save_tissue_png

__version__ = "0.1.0"

__all__ = [
    "Gene",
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
    "init_state",
    "lone_cell_spectrum",
    "simulate",
    "ssa",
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
    "correlation_length",
    "count_cores",
    "dominant_wavelength",
    "order_parameter_series",
    "periodic_box",
    "phase_distribution",
    "spatial_correlation",
    "winding_numbers",
    "KineticParams",
    "Mesh",
    "Neighbours",
    "PRESETS",
    "ParameterError",
    "SolverError",
    "TissueError",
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
