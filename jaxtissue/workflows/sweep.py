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
"""

from __future__ import annotations

import dataclasses
import json
import math
import time
from pathlib import Path
from typing import Any, Sequence

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array

from .. import coupled, dde
from .. import devices as dv
from ..analysis import null_order, order_parameters, oscillation, window_phases
from ..bifurcation import (laplacian_modes, linearise, lone_cell_rightmost_root,
                           mode_rightmost_roots)
from ..cost import Cost, check_cost, check_memory, event_rate, phase, phase_record, ssa_cost
from ..coupled import run as coupled_run
from ..coupled.start import deterministic_state, history_table, settled_cycle
from ..coupled.step import SSA_METHODS
from ..dde import steps_per_delay
from ..devices import barrier
from ..driver import run_chunks
from ..driver import progress as progress_bar
from ..errors import ParameterError
from ..io import fingerprint, prepare_out_dir, provenance, write_netcdf
from ..kinetics import cell_rhs, steady_state, tissue_rhs
from ..lattice import hex_centres, hex_neighbours
from ..params import check_option, stable_step_bound
from ..patterns import (correlation_length, count_cores, dominant_wavelength, spatial_correlation,
                        winding_numbers)
from ..ssa import grow_capacity
from ..ssa.slow_scale import default_y_max, fast_law, law_params
from ..tissue import stripe
from .scenarios import _fields, setup

# xarray and matplotlib are imported by the dataset and the figure alone: at the top they
# would add ~2 s to every command line (the sweep command imports this module to parse).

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


# --- the grid ---


@dataclasses.dataclass(frozen=True)
class Axis:
    """One swept parameter: its name and its values (ints for N)."""

    name: str
    values: np.ndarray


def make_axes(params: Sequence[tuple[str, float, float]], points: int = 8,
              log: bool = False) -> list[Axis]:
    """The grid's axes from (NAME, LO, HI) triples: ``points`` values from LO to HI, evenly or
    (``log``) geometrically spaced; N takes the distinct integers of that spacing."""
    if not 1 <= len(params) <= 3:
        raise ParameterError(f"--param must be given one to three times, got {len(params)}")
    if isinstance(points, bool) or not isinstance(points, (int, np.integer)) or points < 1:
        raise ParameterError(f"--points must be a positive integer, got {points!r}")
    axes, seen = [], set()
    for name, lo, hi in params:
        if name not in SWEEPABLE:
            raise ParameterError(f"--param {name!r} cannot be swept (sweepable: "
                                 f"{', '.join(SWEEPABLE)})")
        if name in seen:
            raise ParameterError(f"--param {name!r} is given twice")
        seen.add(name)
        lo, hi = float(lo), float(hi)
        if not (math.isfinite(lo) and math.isfinite(hi)) or lo > hi or lo < 0 \
                or (log and lo <= 0) or (points > 1 and lo == hi):
            need = "0 < LO < HI" if log else "0 <= LO < HI"
            raise ParameterError(f"--param {name} LO HI must have {need} (finite), got "
                                 f"{lo:g} {hi:g}")
        if name == "N" and (lo != round(lo) or hi != round(hi)):
            raise ParameterError(f"--param N takes integers, got {lo:g} {hi:g}")
        values = np.geomspace(lo, hi, points) if log else np.linspace(lo, hi, points)
        if name == "N":
            values = np.unique(np.round(values).astype(np.int64))
        axes.append(Axis(name, values))
    return axes


# --- one batch of points ---


# The point's index travels with the swept values, so a batch has a mapped axis even when only
# N (a static group) is swept.
_POINT = "point"


def _at(base, values: dict[str, Any]):
    """The kinetic parameters of one point: ``base`` with its swept values."""
    return base.replace(**{k: v for k, v in values.items() if k != _POINT})


def static_lattice(rows: int, cols: int, boundary: str = "pinned"):
    """(neighbour table, centres (C, 2), periodic box, mesh) of the static rows x cols stripe
    (the mesh only serves the windings of the cell phases)."""
    periodic = boundary == "periodic"
    nbrs = hex_neighbours(rows, cols, periodic_rows=periodic)
    box = (math.sqrt(3.0) * cols, 1.5 * rows if periodic else None)
    return nbrs, jnp.asarray(hex_centres(rows, cols)), box, stripe(rows, cols, boundary)


def _mode_values(nbrs) -> np.ndarray:
    mu = laplacian_modes(nbrs)
    if mu.size > MAX_MODES:
        mu = mu[np.unique(np.round(np.linspace(0, mu.size - 1, MAX_MODES)).astype(int))]
    return mu


class _Group:
    """The compiled functions of the points that share one N (each is traced once: the swept
    values are their arguments, the rest of the parameters constants)."""

    def __init__(self, base, mu, lattice, *, t1, dt, window, save_dt):
        self.base, self.dt = base, dt
        self.n_cells = lattice[0].idx.shape[0]
        tau = float(base.tau)
        with jax.enable_x64(True):
            p64 = jax.tree.map(lambda v: jnp.asarray(v, jnp.float64), base)
            mu64 = jnp.asarray(mu, jnp.float64)

        def stability(v):
            p = _at(p64, v)
            roots = mode_rightmost_roots(p, mu64)
            J0, _, Jc = linearise(p)
            rates = jnp.concatenate([jnp.linalg.eigvals(J0 - p.alpha * m * Jc)
                                     for m in (mu64[0], mu64[-1])])
            return jnp.max(roots.real), lone_cell_rightmost_root(p).real, rates

        # The lone cell settles for 60 delays from 1.5 x*, as coupled.start.lone_cycle does.
        self.lone_t = np.arange(int(round(60 * tau / 0.01)) + 1) * 0.01

        def lone(v):
            p = _at(base, v)
            x_star = steady_state(p, lone=True).x
            sol = dde.solve(cell_rhs, 1.5 * x_star, float(self.lone_t[-1]), 0.01, tau, p,
                            method="rk4", saveat=self.lone_t)
            return x_star, sol.ys

        nbrs, centres, box, mesh = lattice
        n_window = int(round(window / save_dt))
        stride = int(round(save_dt / dt))
        n_before = int(round(t1 / dt)) - n_window * stride
        ts = t1 - window + save_dt * np.arange(1, n_window + 1)

        def run(v, x_table, theta):
            p = _at(base, v)
            state = deterministic_state(x_table, theta, tau, dt, "rk4")
            state = dde.advance(tissue_rhs, state, n_before, (p, nbrs))

            def frame(st, _):
                st = dde.advance(tissue_rhs, st, stride, (p, nbrs))
                return st, st.y[0]

            _, xs = jax.lax.scan(frame, state, None, length=n_window)
            return measure(ts, xs, tau, nbrs, centres, box, mesh)

        self._stability = jax.jit(jax.vmap(stability))
        self._lone = jax.jit(jax.vmap(lone))
        self._run = jax.jit(jax.vmap(run))

    # Each method takes a batch of points and splits it over the devices of ``mesh``
    # (:func:`jaxtissue.devices.on_each_device`).

    def stability(self, values, mesh):
        """(max_real, lone_real, step rates) per point, in float64; the step rates are the
        eigenvalues of the instantaneous Jacobian at the steady state for the extreme modes."""
        with jax.enable_x64(True):
            out = dv.on_each_device(self._stability, mesh,
                              {k: jnp.asarray(a, jnp.float64) for k, a in values.items()})
            return tuple(np.asarray(a) for a in out)

    def histories(self, values, seeds, mesh):
        """Random-phase starts (x table (P, M+1, C), theta0 (P, C)) of the points, seed
        ``seeds[i]`` for point i: the lone cells solved together, each cycle on the host."""
        x_star, xs = (np.asarray(a)
                      for a in dv.on_each_device(self._lone, mesh, _device(values)))
        alive = np.ones(self.n_cells, bool)
        tables, thetas = [], []
        for i in range(x_star.size):
            p = _at(self.base, {k: float(a[i]) for k, a in values.items()})
            cycle = settled_cycle(self.lone_t, xs[i], float(x_star[i]), float(p.tau))
            x, theta = history_table(p, alive, jax.random.key(int(seeds[i])), self.dt, cycle)
            tables.append(x)
            thetas.append(theta)
        return np.stack(tables), np.stack(thetas)

    def run(self, values, table, theta0, mesh):
        """The metrics of the points' deterministic runs (one vmapped call)."""
        out = dv.on_each_device(self._run, mesh, _device(values), jnp.asarray(table),
                          jnp.asarray(theta0))
        return {k: np.asarray(v, float) for k, v in out.items()}


# Compiled groups of this process by their fingerprint, so that a resumed or repeated sweep
# (a notebook, a test) does not compile again.
_COMPILED: dict[str, _Group] = {}


def _device(values):
    return {k: jnp.asarray(a) for k, a in values.items()}


def measure(ts, x, tau, nbrs, centres, box, mesh) -> dict[str, Array]:
    """The numbers of one run (module docstring) from its frames ``x`` (S, C) at the evenly
    spaced times ``ts`` (S,), on the static lattice: neighbour table ``nbrs``, cell centres
    (C, 2), periodic ``box`` (:mod:`jaxtissue.patterns`) and the lattice's ``mesh`` (for the
    windings). Pure JAX (vmapped over points in a sweep)."""
    dt = ts[1] - ts[0]
    mean = jnp.mean(x)
    amplitude = jnp.median(0.5 * (x.max(0) - x.min(0))) / mean
    spread = jnp.std(x.mean(0)) / mean
    # Period: spacing of each cell's upward crossings of its own mean (linear interpolation).
    c = x - x.mean(0)
    up = (c[:-1] < 0) & (c[1:] >= 0)
    frac = -c[:-1] / jnp.where(up, c[1:] - c[:-1], 1.0)
    tc = jnp.asarray(ts[:-1])[:, None] + frac * dt
    n_up = up.sum(0)
    first = jnp.min(jnp.where(up, tc, jnp.inf), axis=0)
    last = jnp.max(jnp.where(up, tc, -jnp.inf), axis=0)
    per_cell = jnp.where(n_up >= 2, (last - first) / jnp.maximum(n_up - 1, 1), jnp.nan)
    period = jnp.nanmedian(per_cell) / tau
    # NaN where the window holds no stationary oscillation: R1, R2 and local are then NaN.
    phi = window_phases(x.T, float(dt)).phi.T                        # (S, C)
    s = x.shape[0]
    mid = slice(s // 4, s - s // 4)
    R1, R2 = order_parameters(phi[mid], axis=1)
    d = phi[mid][:, nbrs.idx] - phi[mid][:, :, None]
    w = nbrs.weight
    local = jnp.mean(jnp.sum(w * jnp.cos(d), axis=-1) / jnp.sum(w, axis=-1))
    sample = np.unique(np.linspace(s // 4, s - s // 4 - 1, 8).round().astype(int))
    wavelength = dominant_wavelength(x[sample], centres, box=box)
    xi = correlation_length(*spatial_correlation(x[sample], centres, box=box))
    n_plus, n_minus = count_cores(winding_numbers(phi[sample], mesh))
    return {"amplitude": amplitude, "spread": spread, "period_over_tau": period,
            "R1": R1.mean(), "R2": R2.mean(), "local": local, "wavelength": wavelength,
            "correlation_length": xi, "cores": jnp.min(n_plus + n_minus)}


METRICS = ("amplitude", "spread", "period_over_tau", "R1", "R2", "local", "wavelength",
           "correlation_length", "cores")


# --- the stochastic tissue on the same stripe ---

# The exact SSA is chosen by default only while a point's estimated events (seeds x cells x t1
# x the steady-state event rate of the exact network) stay below this: ~10 s at the ~2e7
# events per second that one core gives at 240 cells; beyond it the slow-scale SSA, whose
# events are only the slow reactions (~400 times fewer at the Fig. 3 numbers).
EXACT_EVENTS = 2e8
# Frames of the stochastic runs per jitted call (speed only: the runs do not depend on it).
STOCH_FRAMES_PER_CHUNK = 20
# Runs (points x seeds) per vmapped stochastic batch, at most: a batch's while loops run until
# its slowest lane is done, so very wide batches wait on their busiest run.
STOCH_LANES = 32
STOCH_METRICS = ("R1", "R2", "peak_over_pi_tau", "wavelength", "correlation_length")


def choose_ssa(kinetics: Sequence, cells: int, seeds: int, t1: float) -> str:
    """The default SSA of a stochastic sweep: ``"exact"`` when every point's estimated events
    (``seeds * cells * t1 * event_rate``) are at most :data:`EXACT_EVENTS`, else
    ``"slow-scale"``."""
    most = max(event_rate(k) for k in kinetics)
    return "exact" if seeds * cells * t1 * most <= EXACT_EVENTS else "slow-scale"


def network_shape(kinetic, coupling):
    """What must agree between points that share one compiled stochastic run: the structure
    of their SSA networks (static fields, the slow-scale tables among them) at a common table
    size; points that differ only in rates (A, B, A_T, B_T, alpha) agree."""
    return jax.tree.structure(coupled.network_of(kinetic, coupling,
                                                 64 if coupling.slow_scale else None))


def stochastic_frames(setup, kinetics: Sequence, mesh, seeds: Sequence[int], t1: float,
                      save_dt: float, keep: int, *, queue_capacity: int = 64,
                      y_max: int | None = None, devices: int | None = None) -> np.ndarray:
    """x = X / omega (P, S, keep, C) of the last ``keep`` frames, spaced ``save_dt``, of the
    stochastic tissue (``setup.coupling``, static mesh) to ``t1``: one run per point (kinetic
    parameters ``kinetics``, of one :func:`network_shape`) and seed, all in one vmapped call
    per chunk of frames. Seed s is the run of :func:`jaxtissue.coupled.run_coupled` with
    ``key(s)``: the same random-phase start and lanes, whatever the other runs of the batch.
    For the slow-scale SSA x is the mean of X given the slow variable Y, ``<X|Y> / omega``
    (the value its degradation propensity uses); for the exact SSA the X count.

    The chunks run in :func:`jaxtissue.driver.run_chunks`: full queues and tables grow and
    the chunk is repeated, as in ``run_coupled``; ``queue_capacity`` and ``y_max`` are their
    start sizes (default: what the start needs, and ``default_y_max``), which do not change
    the frames. ``devices``: the runs are split over that many local devices (None: all;
    :mod:`jaxtissue.devices`), which does not change them either.
    """
    coupling, tissue = setup.coupling, setup.tissue
    per_frame = int(round(save_dt / float(tissue.dt)))
    n_frames = int(round(t1 / save_dt))
    if per_frame < 1 or abs(per_frame * float(tissue.dt) - save_dt) > 1e-9 * save_dt:
        raise ParameterError(f"save_dt must be a multiple of the mechanics step "
                             f"{float(tissue.dt):g}, got {save_dt!r}")
    if len({network_shape(k, coupling) for k in kinetics}) > 1:
        raise ParameterError("the points of one stochastic batch must share their network's "
                             "structure (see network_shape)")
    # Before any run, as run_coupled does: past the bound hopping draws a wrong law without a
    # negative count to show it.
    for k in kinetics:
        coupled.check_transport_step(mesh, k.alpha, tissue.dt)
    spread = dv.split_mesh(devices)
    runs = [(k, seed) for k in kinetics for seed in seeds]
    keys = [jax.random.split(jax.random.key(int(seed))) for _, seed in runs]
    cycles = [coupled.lone_cycle(k) for k in kinetics]
    states = [coupled.init_state(mesh, k, tissue, coupling, key[0],
                                 cycle=cycles[i // len(seeds)], queue_capacity=queue_capacity)
              for i, ((k, _), key) in enumerate(zip(runs, keys))]
    # One queue capacity and one table size for all: the runs are stacked.
    capacity = max(st.kinetics.capacity for st in states)
    states = [eqx.tree_at(lambda st: st.kinetics, st, grow_capacity(st.kinetics, capacity))
              for st in states]
    slow = {}
    if coupling.slow_scale:
        slow["y_max"] = y_max if y_max is not None else max(
            default_y_max(k, np.asarray(st.kinetics.counts[:, 0]))
            for (k, _), st in zip(runs, states))

    # Each device runs its share of the runs (state, kinetics, networks and keys alike).
    def networks():
        return dv.shares(_stack([coupled.network_of(k, coupling, slow.get("y_max"))
                                 for k, _ in runs]), spread)

    kinetic = dv.shares(_stack([jax.tree.map(jnp.asarray, k) for k, _ in runs]), spread)
    lane_keys = dv.shares(jnp.stack([k[1] for k in keys]), spread)
    net = {"network": networks()}
    n_chunks = -(-n_frames // STOCH_FRAMES_PER_CHUNK)

    def length(c):          # frames of chunk c: the last one may be shorter
        return min(STOCH_FRAMES_PER_CHUNK, n_frames - c * STOCH_FRAMES_PER_CHUNK)

    def advance(shares, c):
        # Every share is dispatched before any result is read: the devices run at once.
        out = [_runs_chunk(s, k, tissue, coupling, n, key, length(c), per_frame)
               for s, k, n, key in zip(shares, kinetic, net["network"], lane_keys)]
        return [o[0] for o in out], [o[1:] for o in out]

    def overflow(new, out):
        # Run by run, as run_coupled checks its one run, on one host copy of the batch.
        host, recs, network = (dv.join_shares(jax.device_get(t)) for t in
                               (new, [o[0] for o in out], net["network"]))
        for r in range(len(runs)):
            full = coupled_run._overflow(_member(host, r), _member(recs, r), coupling,
                                         _member(network, r))
            if full is not None:
                return dataclasses.replace(full, where=f"run {r} (point {r // len(seeds)}, "
                                           f"seed {runs[r][1]}): {full.where}")
        return None

    def grow(shares, full):
        if full.buffer == "table":
            slow["y_max"] = max(2 * slow["y_max"], full.needed)
            net["network"] = networks()
        # A static tissue fills no tissue buffer, so no limit on the vertex rings is needed.
        return [_stack([coupled_run._grow(_member(s, r), full, coupling, None)
                        for r in range(dv.batch_size(s))]) for s in shares]

    frames = []

    def record(start, new, out, c):
        if any(bool(np.asarray(s.negative).any()) or bool(np.asarray(s.kinetics.negative).any())
               for s in new):
            t = (c * STOCH_FRAMES_PER_CHUNK + length(c)) * save_dt
            raise ParameterError(f"a count went negative before t = {t:g}: the transport step "
                                 "dt * alpha * L is too large; lower alpha")
        frames.append(np.concatenate([np.asarray(o[1][..., 0]) for o in out])[:len(runs)])

    run_chunks(dv.shares(_stack(states), spread), n_chunks, advance, overflow=overflow,
               grow=grow, record=record, place=lambda parts: dv.place_shares(parts, spread),
               progress=False)
    x = np.concatenate(frames, axis=1)[:, n_frames - keep:]
    x = x.reshape(len(kinetics), len(seeds), *x.shape[1:])
    if not coupling.slow_scale:
        return x / np.array([float(k.omega) for k in kinetics])[:, None, None, None]
    return np.stack([np.asarray(fast_law(law_params(k, True), slow["y_max"]).mean_X)[f]
                     / float(k.omega) for k, f in zip(kinetics, x)])


def _stack(trees):
    """One tree with a leading run axis from a list of trees of one structure."""
    return jax.tree.map(lambda *a: jnp.stack(a), *trees)


def _member(tree, r: int):
    """Member ``r`` of a tree with a leading run axis."""
    return jax.tree.map(lambda a: a[r], tree)


@eqx.filter_jit
def _runs_chunk(state, kinetic, tissue, coupling, network, keys, n_frames: int,
                per_frame: int):
    """``n_frames`` frames of ``per_frame`` coupled steps for every run (vmapped over the
    state, the kinetics, the network's rates and the key): the final states, the step records
    (runs, n_frames, per_frame, ...) and the counts (runs, n_frames, C, species) at the
    frames."""
    def one(st, kin, net, key):
        def frame(s, _):
            s, rec = coupled.run_chunk(s, kin, tissue, coupling, net, key, per_frame)
            return s, (rec, s.kinetics.counts)

        st, (recs, counts) = jax.lax.scan(frame, st, None, length=n_frames)
        return st, recs, counts

    return jax.vmap(one)(state, kinetic, network, keys)


def stochastic_points(setup, kinetics: Sequence, lattice, seeds: Sequence[int], *, t1: float,
                      window: float, save_dt: float, devices: int | None = None
                      ) -> dict[str, np.ndarray]:
    """The :data:`STOCH_METRICS` of each seed's stochastic run at each point, (P, S) each, from
    one batch of :func:`stochastic_frames` over the last ``window`` time units, measured by
    :func:`measure` (the same numbers and frames as the deterministic runs), and
    ``peak_over_pi_tau``, the angular frequency of the cells' oscillatory peak over the window
    (:func:`jaxtissue.analysis.oscillation`; NaN where there is none), over pi/tau (resolution
    2 tau / window). ``devices``:
    see :func:`stochastic_frames`."""
    nbrs, centres, box, mesh = lattice
    keep = int(round(window / save_dt))
    x = stochastic_frames(setup, kinetics, mesh, seeds, t1, save_dt, keep, devices=devices)
    ts = t1 - window + save_dt * np.arange(1, keep + 1)
    tau = float(kinetics[0].tau)
    key = fingerprint(nbrs, box, ts, tau)
    if key not in _SEED_MEASURES:
        def one(xs):
            m = measure(ts, xs, tau, nbrs, centres, box, mesh)
            osc = oscillation(xs.T, save_dt)
            m["peak_over_pi_tau"] = jnp.where(osc.code == 0, osc.omega / (np.pi / tau), jnp.nan)
            return {k: m[k] for k in STOCH_METRICS}

        _SEED_MEASURES[key] = jax.jit(jax.vmap(one))
    out = _SEED_MEASURES[key](jnp.asarray(x.reshape(-1, *x.shape[2:]), jnp.float32))
    return {k: np.asarray(v, float).reshape(x.shape[:2]) for k, v in out.items()}


# The vmapped measures of the seeds, by lattice and frame times.
_SEED_MEASURES: dict[str, Any] = {}


# --- the sweep ---


def sweep(scenario: str, params: Sequence[tuple[str, float, float]], out: str | Path, *,
          points: int = 8, log: bool = False, seeds: int = 1, rows: int | None = None,
          cols: int | None = None, t1: float = 200.0, dt: float = 0.05,
          window: float | None = None, save_dt: float = 0.5, batch: int | None = None,
          overrides: dict[str, Any] | None = None, progress: bool | None = None,
          stochastic_seeds: int = 0, ssa: str | None = None, devices: int | None = None):
    """Sweep ``scenario``'s kinetics over ``params`` and write ``out/sweep.nc`` and
    ``out/sweep.png``; returns the xarray Dataset.

    Args:
        scenario: a name of :data:`jaxtissue.workflows.scenarios.SCENARIOS`; its kinetic
            parameters (with ``overrides``) are the base, its stripe the default lattice.
        params: (NAME, LO, HI) per swept parameter (one to three; names in :data:`SWEEPABLE`).
        points: values per axis; ``log``: geometric spacing.
        seeds: random-phase starts per point (seeds 0..S-1; a ``seed`` dimension when > 1).
        rows, cols: the static stripe (default the scenario's).
        t1, dt: end time and RK4 step (tau/dt an integer); ``save_dt`` the frame spacing.
        window: the measured time at the end of the run (default min(t1/2, 10 tau)).
        batch: points per vmapped batch (default: as many as fit in ~1 GB, at most 64).
        stochastic_seeds: S > 0 also runs, per point, S seeds (0..S-1) of the stochastic
            tissue on the same static stripe to ``t1``, measured over the same window
            (:func:`stochastic_points`; ``stoch_*`` and ``stoch_*_std``: mean and sample
            standard deviation over the seeds, no seed dimension); 0 (default): none.
        ssa: the stochastic kinetics, ``"exact"`` or ``"slow-scale"``; default
            :func:`choose_ssa`'s choice.
        devices: each batch (points; for the stochastic part points x seeds) is split over
            this many local devices (None: all; :mod:`jaxtissue.devices`), padded to a
            multiple of them with copies of its last point; the map does not depend on it.
    """
    s = setup(scenario, overrides=overrides, rows=rows, cols=cols)
    base = s.kinetic
    axes = make_axes(params, points, log)
    for a in axes:  # the parameters' own checks (e.g. kmd > 0) on both ends of each range
        for end in (a.values[0], a.values[-1]):
            base.replace(**{a.name: end.item()})
    if isinstance(seeds, bool) or not isinstance(seeds, (int, np.integer)) or seeds < 1:
        raise ParameterError(f"--seeds must be a positive integer, got {seeds!r}")
    if isinstance(stochastic_seeds, bool) or not isinstance(stochastic_seeds, (int, np.integer)) \
            or stochastic_seeds < 0:
        raise ParameterError(f"--stochastic-seeds must be a non-negative integer, got "
                             f"{stochastic_seeds!r}")
    if ssa is not None:
        check_option("--ssa", ssa, SSA_METHODS)
    mesh = dv.split_mesh(devices)
    tau = float(base.tau)
    m = steps_per_delay(tau, dt)
    window = min(t1 / 2, 10 * tau) if window is None else float(window)
    for name, value in (("--t1", t1), ("window", window), ("save_dt", save_dt)):
        if not (math.isfinite(value) and value > 0):
            raise ParameterError(f"{name} must be a positive number, got {value!r}")
    if window > t1 or abs(save_dt / dt - round(save_dt / dt)) > 1e-9 or \
            abs(window / save_dt - round(window / save_dt)) > 1e-9 or \
            abs(t1 / dt - round(t1 / dt)) > 1e-9 or window / save_dt < 8:
        raise ParameterError(f"need window <= --t1, and --t1, window, save_dt on the step grid "
                             f"with >= 8 frames in the window; got t1={t1:g}, window={window:g}, "
                             f"save_dt={save_dt:g}, dt={dt:g}")
    if stochastic_seeds:
        check_stochastic_cost(base, axes, s.rows * s.cols, stochastic_seeds, t1, dt, ssa)
    out = prepare_out_dir(out)
    lattice = static_lattice(s.rows, s.cols, s.tissue.boundary)
    n_cells = s.rows * s.cols
    mu = _mode_values(lattice[0])
    n_window = int(round(window / save_dt))
    # Per point: the RK4 ring (x, theta, values and midpoints) with the copies a segment makes
    # of it, and the window's frames with their phases.
    per_point = n_cells * 8 * (2 * 2 * m * 3 + 4 * n_window)
    batch = batch or max(1, min(64, int(1e9 // per_point)))
    # The points of a call: a multiple of the devices.
    width = batch if mesh is None else dv.padded_size(batch, mesh)
    check_memory(f"a sweep batch of {width} points on {s.rows} x {s.cols} cells",
                 width * per_point)

    shape = tuple(a.values.size for a in axes) + ((seeds,) if seeds > 1 else ())
    grids = np.meshgrid(*[a.values for a in axes], np.arange(seeds), indexing="ij")
    flat = {a.name: g.ravel() for a, g in zip(axes, grids[:-1])}
    seed_of = grids[-1].ravel()
    n_points = seed_of.size
    names = tuple(a.name for a in axes if a.name != "N")
    groups = np.unique(flat["N"]) if "N" in flat else [None]
    run_id = fingerprint(base, [(a.name, a.values) for a in axes], seeds, s.rows, s.cols,
                         s.tissue.boundary, t1, dt, window, save_dt, batch, MAX_MODES,
                         REGIMES, AMPLITUDE_REST, SPREAD_DEATH, R1_SYNC, NULL_SDS,
                         R2_CLUSTERS, LOCAL_WAVES, CORES_SPIRAL)
    folder = out / "batches"
    folder.mkdir(exist_ok=True)
    jobs = []
    for n_value in groups:
        idx = np.flatnonzero(flat["N"] == n_value) if n_value is not None else np.arange(n_points)
        for k in range(0, idx.size, batch):
            jobs.append((n_value, idx[k:k + batch]))
    results = {k: np.full(n_points, np.nan) for k in ("max_real", "lone_real") + METRICS}
    clock = time.monotonic()
    todo = [(j, n_value, idx) for j, (n_value, idx) in enumerate(jobs)
            if not _load(folder / f"batch_{j:04d}.npz", run_id, results, idx)]
    for j, n_value, idx in progress_bar(_share(todo), total=len(_share(todo)), desc="sweep",
                                        enabled=progress):
        kin = base if n_value is None else base.replace(N=int(n_value))
        key = fingerprint(kin, s.rows, s.cols, s.tissue.boundary, t1, dt, window, save_dt)
        if key not in _COMPILED:
            _COMPILED[key] = _Group(kin, mu, lattice, t1=t1, dt=dt, window=window,
                                    save_dt=save_dt)
        group = _COMPILED[key]
        full = np.concatenate([idx, np.full(width - idx.size, idx[-1])])  # one compiled shape
        values = {k: flat[k][full].astype(float) for k in names}
        values[_POINT] = full.astype(float)
        with phase("stability of the points"):
            max_real, lone_real, rates = group.stability(values, mesh)
        for i in range(idx.size):
            bound = stable_step_bound(rates[i], "rk4")
            if dt > bound:
                where = ", ".join(f"{k}={flat[k][full[i]]:g}" for k in flat)
                raise ParameterError(f"--dt {dt:g} exceeds RK4's stability bound {bound:.3g} at "
                                     f"the point {where}; use a smaller --dt")
        with phase("deterministic runs"):
            table, theta0 = group.histories(values, seed_of[full], mesh)
            record = {"max_real": max_real, "lone_real": lone_real,
                      **group.run(values, table, theta0, mesh)}
        for k in results:
            results[k][idx] = record[k][:idx.size]
        np.savez(folder / f"batch_{j:04d}.npz", run=run_id,
                 **{k: record[k][:idx.size] for k in results})
    _gather("jaxtissue sweep points", [(folder / f"batch_{j:04d}.npz", idx)
                                       for j, _, idx in todo], run_id, results)
    stoch, method, stoch_run = {}, None, 0
    if stochastic_seeds:
        stoch, method, stoch_run = _stochastic(scenario, overrides, s, base, axes, lattice,
                                               stochastic_seeds, ssa, run_id, folder, t1=t1,
                                               window=window, save_dt=save_dt,
                                               progress=progress, devices=devices)
    wall = time.monotonic() - clock
    regime = classify(*(results[k] for k in ("amplitude", "spread", "R1", "R2", "local",
                                             "cores")), n_cells)
    ds = _dataset(axes, seeds, shape, results, regime, base, s, t1, dt, window, wall, todo,
                  stoch, method, stochastic_seeds, stoch_run)
    ds.attrs["phases_s"] = json.dumps(phase_record())
    if jax.process_index() == 0:
        write_netcdf(out / "sweep.nc", ds)
        plot_sweep(ds, out / "sweep.png")
    return ds


def _load(path: Path, run_id: str, results: dict, idx) -> bool:
    """Read a finished batch (or point) file into ``results[k][idx]``; False if there is none
    yet. A file of another sweep is an error."""
    if not path.exists():
        return False
    with np.load(path) as f:
        if str(f["run"]) != run_id:
            raise ParameterError(f"{path} belongs to another sweep; remove {path.parent} or "
                                 "choose another --out")
        for k in results:
            results[k][idx] = f[k]
    return True


def _share(items: list) -> list:
    """This process's share of the work items of a group of processes (every n-th, so that
    batches of different cost spread evenly); all of them in a single process."""
    n = jax.process_count()
    return items if n == 1 else items[jax.process_index()::n]


def _gather(tag: str, files, run_id: str, results: dict) -> None:
    """In a group of processes: wait for every process, then read the files the others
    wrote (``files``: (path, index) pairs) into ``results``. One process: nothing to do."""
    if jax.process_count() == 1:
        return
    barrier(tag)
    for path, idx in files:
        if not _load(path, run_id, results, idx):
            raise ParameterError(f"{path} was not written by the process that ran it")


def _stochastic_points_of(base, axes, cells: int, n_seeds: int, t1: float, ssa: str | None):
    """The points of the stochastic part of a sweep: their values ({name: value} each), their
    kinetics and the SSA method they run with."""
    grids = np.meshgrid(*[a.values for a in axes], indexing="ij")
    flat = [{a.name: g.ravel()[i].item() for a, g in zip(axes, grids)}
            for i in range(grids[0].size)]
    kinetics = [base.replace(**v) for v in flat]
    return flat, kinetics, ssa or choose_ssa(kinetics, cells, n_seeds, t1)


def check_stochastic_cost(base, axes, cells: int, n_seeds: int, t1: float, dt: float,
                          ssa: str | None) -> None:
    """Announce the stochastic part's events and its time on this machine, or refuse it above
    the limit (:func:`jaxtissue.cost.check_cost`), before the sweep starts: the events of
    every point's seeds at its own steady state, at the rate of the engine measured on one
    batch's lanes (the base point)."""
    _, kinetics, method = _stochastic_points_of(base, axes, cells, n_seeds, t1, ssa)
    slow = method == "slow-scale"
    lanes = min(max(1, STOCH_LANES // n_seeds), len(kinetics)) * n_seeds * cells   # a batch's
    one = ssa_cost(base, lanes, t1, dt, slow_scale=slow)
    work = sum(event_rate(k, slow) for k in kinetics) * n_seeds * cells * t1
    check_cost(f"the stochastic part of the sweep ({len(kinetics)} points x {n_seeds} seeds, "
               f"{cells} cells, t1 = {t1:g}, {method} SSA)", Cost(work, one.unit, one.rate),
               None, "use fewer --stochastic-seeds or points, --ssa slow-scale, a smaller "
               "tissue or --t1")


def _stochastic(scenario, overrides, s, base, axes, lattice, n_seeds, ssa, run_id, folder, *,
                t1, window, save_dt, progress, devices):
    """The stochastic seeds of every point (see :func:`sweep`), each point's per-seed numbers
    saved in ``folder`` as it finishes and read back on a rerun: ({name: (points..., S)},
    the SSA method, the number of points run)."""
    flat, kinetics, method = _stochastic_points_of(base, axes, s.rows * s.cols, n_seeds, t1, ssa)
    st = setup(scenario, overrides={**(overrides or {}), "mechanics": False, "ssa": method},
               rows=s.rows, cols=s.cols, kinetics="stochastic")
    stoch_id = fingerprint(run_id, n_seeds, method, st.coupling, st.tissue)
    results = {k: np.full((len(flat), n_seeds), np.nan) for k in STOCH_METRICS}
    todo = [i for i in range(len(flat))
            if not _load(folder / f"stoch_{i:04d}.npz", stoch_id, results, i)]
    # Points of one network structure run together, at most STOCH_LANES runs per batch.
    shapes = [network_shape(kinetics[i], st.coupling) for i in todo]
    per_batch = max(1, STOCH_LANES // n_seeds)
    batches = []
    for shape in dict.fromkeys(shapes):
        same = [i for i, sh in zip(todo, shapes) if sh == shape]
        batches += [same[k:k + per_batch] for k in range(0, len(same), per_batch)]
    for idx in progress_bar(_share(batches), total=len(_share(batches)), desc="stochastic",
                            enabled=progress):
        record = stochastic_points(st, [kinetics[i] for i in idx], lattice, range(n_seeds),
                                   t1=t1, window=window, save_dt=save_dt, devices=devices)
        for j, i in enumerate(idx):
            for k in results:
                results[k][i] = record[k][j]
            np.savez(folder / f"stoch_{i:04d}.npz", run=stoch_id,
                     **{k: v[j] for k, v in record.items()})
    _gather("jaxtissue sweep stochastic", [(folder / f"stoch_{i:04d}.npz", i) for i in todo],
            stoch_id, results)
    shape = tuple(a.values.size for a in axes) + (n_seeds,)
    return {k: v.reshape(shape) for k, v in results.items()}, method, len(todo)


def _dataset(axes, seeds, shape, results, regime, base, s, t1, dt, window, wall, todo,
             stoch, method, n_stoch, stoch_run):
    import xarray as xr

    dims = tuple(a.name for a in axes) + (("seed",) if seeds > 1 else ())
    coords = {a.name: a.values for a in axes}
    if seeds > 1:
        coords["seed"] = np.arange(seeds)
    data = {k: (dims, v.reshape(shape)) for k, v in results.items()}
    data["regime"] = (dims, regime.reshape(shape).astype(np.int8))
    with np.errstate(invalid="ignore"):   # an infinite correlation length has no spread
        for k, v in stoch.items():
            data[f"stoch_{k}"] = (dims[:len(axes)], v.mean(axis=-1))
            data[f"stoch_{k}_std"] = (dims[:len(axes)], v.std(axis=-1, ddof=1) if n_stoch > 1
                                      else np.full(v.shape[:-1], np.nan))
    attrs = {"scenario": s.name, "regime_names": json.dumps(list(REGIMES)),
             "thresholds": json.dumps({
                 "AMPLITUDE_REST": AMPLITUDE_REST, "SPREAD_DEATH": SPREAD_DEATH,
                 "R1_SYNC": R1_SYNC, "NULL_SDS": NULL_SDS, "R2_CLUSTERS": R2_CLUSTERS,
                 "LOCAL_WAVES": LOCAL_WAVES, "CORES_SPIRAL": CORES_SPIRAL}),
             "R1_null": float(null_order(s.rows * s.cols)[0]),
             "R1_null_sd": float(null_order(s.rows * s.cols)[1]),
             "rows": s.rows, "cols": s.cols, "boundary": s.tissue.boundary, "t1": t1,
             "dt": dt, "window": window, "method": "rk4", "lattice": "static",
             "base": json.dumps(_fields(base)), "wall_time_s": wall,
             "batches_run": len(todo), "stochastic_seeds": n_stoch,
             "stochastic_points_run": stoch_run, "ssa": method or "",
             **{k: json.dumps(v) if not isinstance(v, (str, int, float))
                                          else v for k, v in provenance().items()}}
    return xr.Dataset(data, coords=coords, attrs=attrs)


def regime_names(ds) -> list[str]:
    """The class names of a sweep Dataset's ``regime`` codes."""
    return json.loads(ds.attrs["regime_names"])


def plot_sweep(ds, path: str | Path) -> Path:
    """Maps of max_real, amplitude, period_over_tau, R1, R2, wavelength, cores and regime (the
    first seed; for three parameters, at the middle value of the third); the scenario's own
    values of the swept parameters are marked with a white star where they are in range."""
    import matplotlib.pyplot as plt
    from matplotlib.colors import ListedColormap

    if "seed" in ds.dims:
        ds = ds.isel(seed=0)
    dims = [d for d in ds.dims]
    if len(dims) == 3:
        ds = ds.isel({dims[2]: ds.sizes[dims[2]] // 2})
        dims = dims[:2]
    base = json.loads(ds.attrs["base"])
    names = ["max_real", "amplitude", "period_over_tau", "R1", "R2", "wavelength", "cores",
             "regime"]
    fig, axs = plt.subplots(2, 4, figsize=(16, 7), constrained_layout=True)
    labels = regime_names(ds)
    colours = ListedColormap(["#bbbbbb", "#7f3b08", "#1b7837", "#2166ac", "#b2182b", "#e08214",
                              "#ffffff"][:len(labels)])
    for ax, name in zip(axs.ravel(), names):
        v = np.asarray(ds[name], float)
        if len(dims) == 1:
            x = ds[dims[0]].values
            ax.plot(x, v, "o-")
            if name == "regime":
                ax.set_yticks(range(len(labels)), labels, fontsize=7)
            ax.set_xlabel(dims[0])
            if _is_log(x):
                ax.set_xscale("log")
            mark = base.get(dims[0])
            if mark is not None and x.min() <= mark <= x.max():
                ax.axvline(mark, color="k", ls=":")
        else:
            x, y = ds[dims[0]].values, ds[dims[1]].values
            kw = dict(cmap=colours, vmin=-0.5, vmax=len(labels) - 0.5) if name == "regime" \
                else dict(cmap="RdBu_r" if name == "max_real" else "viridis")
            if name == "max_real":
                lim = np.nanmax(np.abs(v)) or 1.0
                kw.update(vmin=-lim, vmax=lim)
            im = ax.pcolormesh(_edges(y), _edges(x), v, shading="flat", **kw)
            cb = fig.colorbar(im, ax=ax)
            if name == "regime":
                cb.set_ticks(range(len(labels)), labels=labels, fontsize=7)
            if name == "max_real" and np.nanmin(v) < 0 < np.nanmax(v):
                ax.contour(y, x, v, levels=[0.0], colors="k", linewidths=1)
            ax.set_xlabel(dims[1])
            ax.set_ylabel(dims[0])
            if _is_log(y):
                ax.set_xscale("log")
            if _is_log(x):
                ax.set_yscale("log")
            mx, my = base.get(dims[1]), base.get(dims[0])
            if mx is not None and my is not None and y.min() <= mx <= y.max() \
                    and x.min() <= my <= x.max():
                ax.plot([mx], [my], "*", color="w", mec="k", ms=14)
        ax.set_title(name)
    fig.suptitle(f"{ds.attrs['scenario']}: static {ds.attrs['rows']} x {ds.attrs['cols']} "
                 f"lattice, t1 = {ds.attrs['t1']:g} (star: the scenario's values)")
    fig.savefig(path, dpi=90)
    plt.close(fig)
    return Path(path)


def _is_log(v) -> bool:
    v = np.asarray(v, float)
    return v.size > 2 and v.min() > 0 and np.allclose(np.diff(np.log(v)), np.log(v[1] / v[0]))


def _edges(v) -> np.ndarray:
    """Cell edges around grid values (geometric midpoints on a log axis)."""
    v = np.asarray(v, float)
    if v.size == 1:
        return np.array([v[0] * 0.9, v[0] * 1.1]) if v[0] else np.array([-0.5, 0.5])
    f = np.log if _is_log(v) else (lambda a: a)
    g = np.exp if _is_log(v) else (lambda a: a)
    u = f(v)
    mid = 0.5 * (u[1:] + u[:-1])
    return g(np.concatenate([[2 * u[0] - mid[0]], mid, [2 * u[-1] - mid[-1]]]))
