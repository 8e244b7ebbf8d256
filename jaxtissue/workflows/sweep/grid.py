"""The grid of a regime map and its deterministic points: the axes, the static lattice, one
compiled batch of points (stability, random-phase starts, RK4 runs) and what is measured."""

from __future__ import annotations

import dataclasses
import math
from typing import Any, Sequence

import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array

from ... import dde
from ... import devices as dv
from ...analysis import order_parameters, window_phases
from ...bifurcation import (laplacian_modes, linearise, lone_cell_rightmost_root,
                            mode_rightmost_roots)
from ...coupled.start import deterministic_state, history_table, settled_cycle
from ...errors import ParameterError
from ...kinetics import cell_rhs, steady_state, tissue_rhs
from ...lattice import hex_centres, hex_neighbours
from ...patterns import (correlation_length, count_cores, dominant_wavelength, spatial_correlation,
                         winding_numbers)
from ...tissue import stripe
from .regimes import MAX_MODES, SWEEPABLE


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
        raise ParameterError(f"`params` must hold one to three (NAME, LO, HI), got "
                             f"{len(params)}")
    if isinstance(points, bool) or not isinstance(points, (int, np.integer)) or points < 1:
        raise ParameterError(f"`points` must be a positive integer, got {points!r}")
    axes, seen = [], set()
    for name, lo, hi in params:
        if name not in SWEEPABLE:
            raise ParameterError(f"`params` {name!r} cannot be swept (sweepable: "
                                 f"{', '.join(SWEEPABLE)})")
        if name in seen:
            raise ParameterError(f"`params` {name!r} is given twice")
        seen.add(name)
        lo, hi = float(lo), float(hi)
        if not (math.isfinite(lo) and math.isfinite(hi)) or lo > hi or lo < 0 \
                or (log and lo <= 0) or (points > 1 and lo == hi):
            need = "0 < LO < HI" if log else "0 <= LO < HI"
            raise ParameterError(f"`params` {name} LO HI must have {need} (finite), got "
                                 f"{lo:g} {hi:g}")
        if name == "N" and (lo != round(lo) or hi != round(hi)):
            raise ParameterError(f"`params` N takes integers, got {lo:g} {hi:g}")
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
            # throw=False: a point whose cell blows up is read from its values, not raised
            # (under vmap it would stop the whole map).
            sol = dde.solve(cell_rhs, 1.5 * x_star, tau, p, dt=0.01, ts=self.lone_t,
                            method="rk4", throw=False)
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
