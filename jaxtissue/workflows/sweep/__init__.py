"""Regime maps: a scenario's kinetics swept over one to three parameters on the static lattice.

Every point of the grid gets numbers, then a class:

- ``max_real``: the largest real part of the characteristic roots of the uniform steady state
  over the lattice's spatial modes (:func:`jaxtissue.bifurcation.mode_rightmost_roots`, float64);
  ``lone_real`` the same for the lone cell (no T);
- a deterministic run of Eqs. 10-11 (RK4) on the static hexagonal stripe from the random-phase
  start of :mod:`jaxtissue.coupled.start`, measured over its last ``window`` time units:
  ``amplitude`` (median over cells of half the peak-to-peak swing, over the mean of x),
  ``spread`` (standard deviation over cells of the time-mean of x, over the mean of x),
  ``period_over_tau`` (median over cells of the spacing of upward mean crossings, over tau),
  ``R1``, ``R2`` (Kuramoto order parameters of the window's detrended, band-passed phases,
  docs/model.md 6, averaged over the middle half of the window, where the FFT filter has no
  edge effects; NaN where the window holds no stationary oscillation, and the dataset's
  ``R1_null``, ``R1_null_sd`` give the value of independent phases), ``local``
  (mean cosine of the phase difference of neighbouring cells, same frames), ``wavelength``
  (:func:`jaxtissue.patterns.dominant_wavelength` of x, in cell sides), ``correlation_length``
  (:func:`jaxtissue.patterns.correlation_length` of the pair correlation of x,
  :func:`jaxtissue.patterns.spatial_correlation`, over the same eight frames as
  ``wavelength``; inf where it never drops below 1/e, as for a uniform field) and ``cores``
  (the smallest number, over the sampled frames, of vertices of non-zero winding: spiral cores
  that persist through the middle of the window);
- ``regime``: an integer code, names in :data:`REGIMES`, from :func:`classify`;
- with ``stochastic_seeds`` S > 0, S runs of the stochastic tissue (exact or slow-scale SSA,
  Eq. 12 transport, no mechanics) on the same stripe from the random-phase start to t1,
  measured over the same window (:func:`stochastic_points`): ``stoch_R1``, ``stoch_R2``,
  ``stoch_peak_over_pi_tau``, ``stoch_wavelength``, ``stoch_correlation_length``, the mean
  over the seeds, and ``stoch_*_std``, their sample standard deviation.

Points are run in batches under ``jax.vmap``; the float parameters are traced, so one compiled
function serves a whole map (N, which sets no shape but is an integer count, is grouped: each
value has its batches). The stochastic runs (points x seeds) run together under ``jax.vmap``,
up to :data:`STOCH_LANES` per batch, where the points share their network's structure
(:func:`network_shape`): the slow-scale tables are closed over by the propensities, so points
of another N, omega or fast rate form their own batches, each compiled anew. Each finished
batch and stochastic point is saved in ``DIR/batches/``; a rerun of the same sweep skips them,
so an interrupted map resumes where it stopped.

The package, one module per job: :mod:`.regimes` (the classes and their thresholds),
:mod:`.grid` (the axes, the static lattice, the deterministic batches and their measures),
:mod:`.stochastic` (the stochastic tissue's runs), :mod:`.run` (:func:`sweep`: batches, files,
processes) and :mod:`.dataset` (sweep.nc and sweep.png).
"""

from .dataset import plot_sweep, regime_names
from .grid import METRICS, Axis, make_axes, measure, static_lattice
from .regimes import (AMPLITUDE_REST, CORES_SPIRAL, LOCAL_WAVES, MAX_MODES, NULL_SDS, R1_SYNC,
                      R2_CLUSTERS, REGIMES, SPREAD_DEATH, SWEEPABLE, classify)
from .run import sweep
from .stochastic import (EXACT_EVENTS, STOCH_FRAMES_PER_CHUNK, STOCH_LANES, STOCH_METRICS,
                         check_stochastic_cost, choose_ssa, network_shape, stochastic_frames,
                         stochastic_points)

__all__ = ["AMPLITUDE_REST", "Axis", "check_stochastic_cost", "choose_ssa", "classify",
           "CORES_SPIRAL", "EXACT_EVENTS", "LOCAL_WAVES", "make_axes", "MAX_MODES", "measure",
           "METRICS", "network_shape", "NULL_SDS", "plot_sweep", "R1_SYNC", "R2_CLUSTERS",
           "regime_names", "REGIMES", "SPREAD_DEATH", "static_lattice", "STOCH_FRAMES_PER_CHUNK",
           "STOCH_LANES", "STOCH_METRICS", "stochastic_frames", "stochastic_points", "sweep",
           "SWEEPABLE"]
