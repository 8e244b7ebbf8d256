"""The random-phase start of a tissue: per-cell histories, and counts and queues around them.

Each cell's history on [-tau, 0] is the lone cell's limit cycle (found by Newton shooting,
:func:`jaxtissue.orbits.periodic_orbit`) shifted by an independent uniform random phase; where
the lone cell does not oscillate (below the Hopf curve) it is the steady state with
independent Gaussian noise at every grid time. theta starts at its local
equilibrium with x(0), ``N A_T sigma x / (1 + sigma x) / B_T`` (only x enters the delay).

The stochastic start draws, per cell, counts around the history at t = 0 (the equilibria of
the fast reactions given x) and the delayed productions under way: events initiated at
s in [-tau, 0) with intensity ``A omega / (1 + K x(s)^2)`` (the production propensity times
the probability that the promoter is free), completing at s + tau.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import ArrayLike

from .. import dde
from ..kinetics import steady_state
from ..params import KineticParams
from ..kinetics import lna_params

# Relative amplitude of the noise of a start below the Hopf curve.
STEADY_NOISE = 0.1


class Cycle(NamedTuple):
    """The lone cell's limit cycle: ``x`` (n,) at ``times`` (n,) spaced ``dt``, covering at
    least one period plus one delay; ``period`` is None where it does not oscillate (``x`` is
    then the steady state). ``exact``: from Newton shooting (:func:`lone_cycle`), rather than
    read off a simulation (:func:`settled_cycle`)."""

    times: np.ndarray
    x: np.ndarray
    period: float | None
    exact: bool = False


def lone_cycle(params: KineticParams, dt: float = 0.01, delays: int = 60) -> Cycle:
    """The lone cell's (no T) limit cycle by Newton shooting
    (:func:`jaxtissue.orbits.periodic_orbit`, started from ``delays`` delay times of a
    simulation from x = 1.5 x*), sampled every ``dt`` over one period plus one delay; below the
    Hopf point (the steady state's rightmost root has Re <= 0) the steady state, with period
    None (host function)."""
    from ..bifurcation import lone_cell_rightmost_root
    from ..orbits import periodic_orbit
    from ..params import as_float64

    with jax.enable_x64(True):
        root = complex(jax.jit(lone_cell_rightmost_root)(as_float64(params)))
    if not root.real > 0:
        x_star = float(steady_state(params, lone=True).x)
        return Cycle(np.array([0.0, dt]), np.full(2, x_star), None, True)
    # 60 steps per delay: the orbit's O(dt^4) error (~1e-8 in the period at the paper's
    # numbers) is far below what a random start needs.
    orbit = periodic_orbit(params, lone=True, settle=delays, steps_per_delay=60)
    times = np.arange(int(np.ceil((orbit.period + float(params.tau)) / dt)) + 2) * dt
    return Cycle(times, orbit.at(times)[0], orbit.period, True)


def settled_cycle(t: np.ndarray, x: np.ndarray, x_star: float, tau: float) -> Cycle:
    """The :class:`Cycle` read off a lone cell's run ``x`` (n,) at ``t`` (n,) (host function,
    for batched callers). It oscillates where the second half of the run has at least three
    upward crossings of its mean and a last peak-to-peak swing over four delays above 1e-3 x*;
    the period is the mean spacing of the crossings there. Just above Hopf the run may not
    have settled: :func:`history_table` replaces such a cycle by :func:`lone_cycle`'s."""
    t1 = float(t[-1])
    last = t >= t1 - 4 * tau
    half = t >= 0.5 * (t[0] + t1)
    centred = x[half] - x[half].mean()
    up = np.flatnonzero((centred[:-1] < 0) & (centred[1:] >= 0))
    if np.ptp(x[last]) <= 1e-3 * x_star or up.size < 3:
        return Cycle(t[-2:], np.full(2, x_star), None)
    period = float(np.mean(np.diff(t[half][up])))
    keep = t >= t1 - period - tau
    return Cycle(t[keep], x[keep], period)


def history_table(params: KineticParams, alive: np.ndarray, key, dt: float,
                  cycle: Cycle | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Per-cell histories on the grid s_k = -tau + k dt, k = 0..tau/dt: ``(x (M + 1, C),
    theta0 (C,))``; dead slots (``alive`` False) get 0. ``dt`` must divide tau. The cycle is
    :func:`lone_cycle`'s unless an exact one is given (one read off a simulation, which may
    not have settled, is replaced by it)."""
    cycle = lone_cycle(params) if cycle is None or not cycle.exact else cycle
    m = dde.steps_per_delay(params.tau, dt)
    s = (np.arange(m + 1) - m) * dt
    n = alive.shape[0]
    k_phase, k_noise = jax.random.split(key)
    if cycle.period is None:
        noise = np.asarray(jax.random.normal(k_noise, (m + 1, n)))
        x = np.maximum(cycle.x[0] * (1.0 + STEADY_NOISE * noise), 0.0)
    else:
        shift = np.asarray(jax.random.uniform(k_phase, (n,))) * cycle.period
        # The last period of the cycle ends at times[-1]; cell i sits at phase shift_i in it.
        at = cycle.times[-1] - cycle.period + shift[None, :] + s[:, None]
        x = np.interp(at, cycle.times, cycle.x)
    x = np.where(alive[None, :], x, 0.0)
    p = params
    activation = p.N * p.A_T * p.sigma * x[-1] / (1.0 + p.sigma * x[-1])
    theta = np.where(activation > 0, activation / np.maximum(float(p.B_T), 1e-300), 0.0)
    return x, np.where(alive, theta, 0.0)


def deterministic_state(x: ArrayLike, theta0: ArrayLike, tau: float, dt: float,
                        method: str, share: bool = False) -> dde.DDEState:
    """The delay solver's start from a history table (rows at s_k = -tau + k dt; the last row
    is t = 0): linear interpolation between rows (RK4's midpoints), exact on the grid.
    ``share``: the state is ``(x, theta, v)`` with every cell's share of its production in
    flight v = 1 (fixed volume with division), else ``(x, theta)``."""
    grid = jnp.asarray((np.arange(x.shape[0]) - (x.shape[0] - 1)) * dt)
    table = jnp.asarray(x)
    theta = jnp.asarray(theta0, table.dtype)

    def history(t):
        u = jnp.clip((t - grid[0]) / dt, 0, x.shape[0] - 1)
        i = jnp.minimum(jnp.floor(u).astype(jnp.int32), x.shape[0] - 2)
        w = u - i
        value = (1 - w) * table[i] + w * table[i + 1]
        return (value, theta, jnp.ones_like(theta)) if share else (value, theta)

    return dde.init(history, tau, dt, method)


def stochastic_counts(params: KineticParams, x: np.ndarray, theta0: np.ndarray,
                      alive: np.ndarray, key) -> tuple[np.ndarray, np.ndarray]:
    """Counts (C, 7) of the auto-repressor species (X, XD, D0, D1, T, D0T, D1T) drawn around
    the history's last row, and the completion times (C, n) of the productions under way
    (inf-padded, increasing), from a history table on [-tau, 0] (host function).

    Dead slots get no molecule and no gene, so they draw no events."""
    p = lna_params(params)  # the deterministic limit of the propensity convention in use
    w = float(p.omega)
    delta, K, sigma = float(p.delta), float(p.K), float(p.sigma)
    rng = np.random.default_rng(np.asarray(jax.random.randint(key, (4,), 0, 2**31 - 1)).tolist())
    x0 = x[-1]
    X = rng.poisson(w * x0)
    XD = rng.poisson(w * delta * x0**2)
    D1 = rng.random(x0.shape) < K * x0**2 / (1.0 + K * x0**2)
    N = int(np.asarray(p.N))
    D1T = rng.binomial(N, sigma * x0 / (1.0 + sigma * x0))
    T = rng.poisson(w * theta0)
    counts = np.stack([X, XD, 1 - D1, D1, T, N - D1T, D1T], axis=1) * alive[:, None]
    # Productions initiated in each history interval [s_k, s_k+1), at the rate of its start;
    # one initiated at s completes at s + tau, in [0, tau).
    m = x.shape[0] - 1
    tau = float(p.tau)
    h = tau / m
    rate = float(p.A) * w / (1.0 + K * x[:-1] ** 2)            # (m, C)
    per_bin = rng.poisson(rate * h) * alive[None, :]
    n_max = int(per_bin.sum(axis=0).max(initial=0))
    times = np.full((x.shape[1], max(n_max, 1)), np.inf)
    for c in np.flatnonzero(per_bin.sum(axis=0)):
        starts = np.repeat(np.arange(m) * h, per_bin[:, c])
        times[c, :starts.size] = np.sort(starts + h * rng.random(starts.size))
    return counts.astype(np.int64), times
