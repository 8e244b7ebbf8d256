"""jaxtissue: time delay and intrinsic noise in gene regulation forming protein patterns in a
mobile epithelium (Bratsun & Zakharov, arXiv:1506.03687), in JAX.

The top level holds what every engine shares: parameters and presets, the reduced kinetics and
its steady state, neighbour tables, bifurcation and stability, spectra and pattern analysis.
Each engine has its own namespace, so a name says whose it is:

- ``jaxtissue.ssa``: reaction networks and the exact (or slow-scale) delayed SSA;
- ``jaxtissue.dde``: the fixed-step delay solver;
- ``jaxtissue.tissue``: the vertex-model mesh, its mechanics, topology and proliferation;
- ``jaxtissue.coupled``: the three together.

The documentation (docs/, a site built by mkdocs) has a page per engine and the API reference.
"""

from . import (analysis, bifurcation, coupled, dde, fit, kinetics, neighbours, patterns, ssa,
               tissue)
from .analysis import (detrend, find_peaks, lna_spectrum, null_order, order_parameters,
                       oscillation, phases, welch, window_phases)
from importlib import metadata as _metadata

from .config import configure_cpu
from .bifurcation import (Curve, HopfCurve, TissueStability, characteristic, continue_curve,
                          generator_matrix, hopf_system, laplacian_modes, linearise,
                          lone_cell_characteristic, lone_cell_hopf_curve, lone_cell_neutral_curve,
                          lone_cell_rightmost_root, mode_rightmost_roots, rightmost_root,
                          steady_state_summary, tissue_stability)
from .errors import CapacityError, Interrupted, ParameterError, SolverError, TissueError
from .kinetics import SteadyState, cell_rhs, steady_state, tissue_rhs
from .lattice import hex_centres, hex_neighbours
from .neighbours import Neighbours, neighbour_sum
from .linear_noise import (mode_noise_spectrum, mode_spectral_matrix, mode_variance,
                           most_amplified, spatial_modes)
from .orbits import (OrbitBranch, PeriodicOrbit, SyncStability, continue_orbit,
                     floquet_multipliers, periodic_orbit, sync_stability)
from .patterns import (OrderSummary, correlation_length, count_cores, dominant_wavelength,
                       order_parameter_series, order_summary, periodic_box, phase_distribution,
                       spatial_correlation, winding_numbers)
from .params import PRESETS, KineticParams, TissueParams, preset, replace_params
from .spectrum import SpectrumResult, lone_cell_spectrum

try:  # the version lives in pyproject.toml alone, read back from the installed metadata
    __version__ = _metadata.version("jaxtissue")
except _metadata.PackageNotFoundError:  # imported from a checkout that was never installed
    __version__ = "unknown"

__all__ = [
    # engine namespaces
    "coupled",
    "dde",
    "ssa",
    "tissue",
    # modules whose names are re-exported below
    "analysis",
    "bifurcation",
    "kinetics",
    "linear_noise",
    "neighbours",
    "patterns",
    # likelihood fits of the delay and rates to stationary traces (jaxtissue.fit.fit, ...)
    "fit",
    # the CPU setting of a process (called by its owner, never at import)
    "configure_cpu",
    # errors
    "CapacityError",
    "Interrupted",
    "ParameterError",
    "SolverError",
    "TissueError",
    # parameters
    "KineticParams",
    "PRESETS",
    "TissueParams",
    "preset",
    "replace_params",
    # reduced kinetics and neighbour tables
    "Neighbours",
    "SteadyState",
    "cell_rhs",
    "hex_centres",
    "hex_neighbours",
    "neighbour_sum",
    "steady_state",
    "tissue_rhs",
    # bifurcation and stability
    "Curve",
    "HopfCurve",
    "TissueStability",
    "characteristic",
    "continue_curve",
    "generator_matrix",
    "hopf_system",
    "laplacian_modes",
    "linearise",
    "lone_cell_characteristic",
    "lone_cell_hopf_curve",
    "lone_cell_neutral_curve",
    "lone_cell_rightmost_root",
    "mode_rightmost_roots",
    "rightmost_root",
    "steady_state_summary",
    "tissue_stability",
    # linear noise of the uniform tissue per spatial mode (module jaxtissue.linear_noise)
    "mode_noise_spectrum",
    "mode_spectral_matrix",
    "mode_variance",
    "most_amplified",
    "spatial_modes",
    # periodic orbits and the stability of synchrony (module jaxtissue.orbits)
    "OrbitBranch",
    "PeriodicOrbit",
    "SyncStability",
    "continue_orbit",
    "floquet_multipliers",
    "periodic_orbit",
    "sync_stability",
    # spectra and patterns
    "OrderSummary",
    "SpectrumResult",
    "correlation_length",
    "count_cores",
    "detrend",
    "dominant_wavelength",
    "find_peaks",
    "lna_spectrum",
    "lone_cell_spectrum",
    "null_order",
    "order_parameter_series",
    "order_parameters",
    "order_summary",
    "oscillation",
    "periodic_box",
    "phase_distribution",
    "phases",
    "spatial_correlation",
    "welch",
    "window_phases",
    "winding_numbers",
]
