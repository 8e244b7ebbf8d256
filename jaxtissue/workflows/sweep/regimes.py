"""The classes of a regime map: thresholds fixed before any sweep, the same for every point."""

from __future__ import annotations

import numpy as np

from ...analysis import null_order


# --- the classification: thresholds fixed before any sweep, the same for every point ---

REGIMES = ("stable uniform", "oscillation death", "synchronised", "travelling or spiral waves",
           "anti-phase clusters", "incoherent", "no stationary oscillation")
# Below this relative amplitude a cell counts as at rest: the random-phase start swings by
# tens of percent, so 1 % left after the transient is a decayed oscillation.
AMPLITUDE_REST = 0.01
# A tissue at rest whose cells sit at levels differing by more than this (relative standard
# deviation of their mean) has died into a patterned state, not into the uniform one.
SPREAD_DEATH = 0.05
# Phase locking: R1 at least this, and NULL_SDS standard deviations above the null of C
# independent phases, sqrt(pi / (4 C)) (0.07 on 12 x 12, 0.02 on 24 x 65).
R1_SYNC = 0.9
# R1 within this many null standard deviations of the null reads as "no common phase".
NULL_SDS = 3.0
# Two anti-phase groups: R2 high while R1 has no common phase (within NULL_SDS of the null).
R2_CLUSTERS = 0.5
# Neighbours in step (mean cos of their phase difference) while the tissue as a whole is not:
# a smooth phase field, i.e. a wave; independent phases give ~0.
LOCAL_WAVES = 0.5
# A spiral is a vertex of non-zero winding that lasts through the middle of the window.
CORES_SPIRAL = 1

SWEEPABLE = ("A", "B", "kpd", "kmd", "kp1", "km1", "kp2", "km2", "A_T", "B_T", "alpha", "rho", "N")
# Modes beyond this number are thinned (evenly in rank, both ends kept) for max_real: on the
# 1560-cell stripe there are hundreds of distinct Laplacian eigenvalues, and the roots vary
# smoothly with the eigenvalue.
MAX_MODES = 64


def classify(amplitude, spread, R1, R2, local, cores, cells) -> np.ndarray:
    """The regime code (index into :data:`REGIMES`) of each point from its numbers (arrays of
    one shape) on a tissue of ``cells`` cells.

    In order: at rest (amplitude < AMPLITUDE_REST, or NaN) -> oscillation death if spread >=
    SPREAD_DEATH, else stable uniform; moving but R1 not defined (no stationary oscillation in
    the window, :func:`jaxtissue.analysis.window_phases`) -> no stationary oscillation; R1 >=
    R1_SYNC and NULL_SDS null standard deviations above the null of ``cells`` independent
    phases, without persistent cores -> synchronised; R2 >= R2_CLUSTERS with R1 within
    NULL_SDS of the null -> anti-phase clusters; local >= LOCAL_WAVES -> travelling or spiral
    waves (a smooth phase field that is not one phase: with cores, spirals, also against a
    synchronised background; without, travelling waves); otherwise incoherent. Cores count
    only in a smooth phase field: independent phases wind around many vertices."""
    amplitude, spread, R1, R2, local, cores = np.broadcast_arrays(
        *(np.asarray(a, float) for a in (amplitude, spread, R1, R2, local, cores)))
    null, sd = null_order(cells)
    code = np.full(amplitude.shape, 5, np.int8)
    code = np.where(local >= LOCAL_WAVES, 3, code)
    code = np.where((R2 >= R2_CLUSTERS) & (R1 <= null + NULL_SDS * sd), 4, code)
    code = np.where((R1 >= R1_SYNC) & (R1 > null + NULL_SDS * sd) & ~(cores >= CORES_SPIRAL),
                    2, code)
    code = np.where(np.isnan(R1), 6, code)
    rest = ~(amplitude >= AMPLITUDE_REST)
    return np.where(rest, np.where(spread >= SPREAD_DEATH, 1, 0), code).astype(np.int8)
