"""The sweep: the grid's batches and the stochastic points run, each saved as it finishes, shared
between processes and skipped on a rerun."""

from __future__ import annotations

import json
import math
import time
from pathlib import Path
from typing import Any, Sequence

import jax
import numpy as np

from ... import devices as dv
from ...cost import check_memory, phase, phase_record
from ...coupled.step import SSA_METHODS
from ...dde import steps_per_delay
from ...devices import barrier
from ...driver import progress as progress_bar
from ...errors import ParameterError
from ...io import fingerprint, prepare_out_dir, write_netcdf
from ...params import stable_step_bound
from ...validation import check_option
from ..scenarios import setup
from .dataset import _dataset, plot_sweep
from .grid import METRICS, _COMPILED, _POINT, _Group, _mode_values, make_axes, static_lattice
from .regimes import (AMPLITUDE_REST, CORES_SPIRAL, LOCAL_WAVES, MAX_MODES, NULL_SDS, R1_SYNC,
                      R2_CLUSTERS, REGIMES, SPREAD_DEATH, classify)
from .stochastic import (STOCH_LANES, STOCH_METRICS, _stochastic_points_of, check_stochastic_cost,
                         network_shape, stochastic_points)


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
        raise ParameterError(f"`seeds` must be a positive integer, got {seeds!r}")
    if isinstance(stochastic_seeds, bool) or not isinstance(stochastic_seeds, (int, np.integer)) \
            or stochastic_seeds < 0:
        raise ParameterError(f"`stochastic_seeds` must be a non-negative integer, got "
                             f"{stochastic_seeds!r}")
    if ssa is not None:
        check_option("`ssa`", ssa, SSA_METHODS)
    mesh = dv.split_mesh(devices)
    tau = float(base.tau)
    m = steps_per_delay(tau, dt)
    window = min(t1 / 2, 10 * tau) if window is None else float(window)
    for name, value in (("t1", t1), ("window", window), ("save_dt", save_dt)):
        if not (math.isfinite(value) and value > 0):
            raise ParameterError(f"`{name}` must be a positive number, got {value!r}")
    if window > t1 or abs(save_dt / dt - round(save_dt / dt)) > 1e-9 or \
            abs(window / save_dt - round(window / save_dt)) > 1e-9 or \
            abs(t1 / dt - round(t1 / dt)) > 1e-9 or window / save_dt < 8:
        raise ParameterError(f"need `window` <= `t1`, and `t1`, `window`, `save_dt` on the "
                             f"step grid with >= 8 frames in the window; got t1={t1:g}, "
                             f"window={window:g}, save_dt={save_dt:g}, dt={dt:g}")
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
                raise ParameterError(f"`dt`={dt:g} exceeds RK4's stability bound {bound:.3g} at "
                                     f"the point {where}; use a smaller `dt`")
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
                                 "choose another `out`")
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
