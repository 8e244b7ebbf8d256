"""The delay solver for a delay that is a traced value (a fit's free parameter): the delayed
value from a cubic Hermite interpolant of the stored steps."""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import PyTree

from ..errors import ParameterError
from ..validation import check_option
from ..results import DELAY_RANGE
from .base import (METHODS, Field, Solution, Status, _as_history, _axpy,
                   _concrete_float, _raise_or_return, _save_steps, _watch, tmap)


# --- a delay that is a traced value ---------------------------------------------------------

def _hermite(y0: PyTree, f0: PyTree, y1: PyTree, f1: PyTree, theta, h) -> PyTree:
    """The cubic Hermite interpolant on a step of length ``h`` at ``theta`` in [0, 1], from the
    values and slopes at its ends (error O(h^4) for a smooth solution)."""
    t2, t3 = theta * theta, theta * theta * theta
    w = (2 * t3 - 3 * t2 + 1, (t3 - 2 * t2 + theta) * h, 3 * t2 - 2 * t3, (t3 - t2) * h)
    return tmap(lambda a, b, c, d: w[0] * a + w[1] * b + w[2] * c + w[3] * d, y0, f0, y1, f1)


def solve_interpolated(f: Field, history: Callable | PyTree, tau: Any, args: Any = None, *,
                       t1: float | None = None, dt: float, tau_max: float, t0: float = 0.0,
                       ts: Any = None, save_every: float | None = None, method: str = "rk4",
                       throw: bool = True) -> Solution:
    """:func:`solve` for a delay that need not be a multiple of ``dt`` and may be traced:
    differentiable in ``tau`` (``jax.grad`` through the solve), so that a fit can free it.

    The solver keeps y and its slope f at the last ``ceil(tau_max / dt) + 2`` grid points and
    reads ``y(t - tau)`` from the cubic Hermite interpolant of the step that holds ``t - tau``
    (from ``history`` where ``t - tau <= t0``). The interpolant is C^1 across grid points, so
    the solution is a differentiable function of tau. Order of accuracy with RK4: 4 for a
    solution smooth across ``t0`` (a history that solves the equation, e.g. a steady state),
    and 4 when tau/dt is an integer (then it agrees with :func:`solve`); otherwise 2: where the
    history's slope at t0 differs from f there, y(t - tau) has a kink at t = t0 + tau, which
    falls inside a step (tests/test_dde_interpolated.py measures 4.0 and 2.0). At tau = k dt
    exactly the derivative in tau is one-sided, for the same kink.
    Every step reads and writes the ring, which :func:`solve` avoids by reading a whole
    segment at once: this path is meant for the small states of a fit, :func:`solve` (tau a
    static multiple of dt) for tissues.

    Args:
        tau: the delay, a number or a traced scalar, with ``dt <= tau <= tau_max``; under
            tracing a value outside is not raised but returned as the status
            :data:`DELAY_RANGE` (with ``throw``, raised once the values are concrete).
        tau_max: the largest delay the ring holds (static).
        history: y(t) for t <= t0, a function of t (traced, so a history that depends on
            ``args`` or tau is differentiated too) or a constant pytree.
        f, args, t1, dt, t0, ts, save_every, method, throw: as in :func:`solve`.

    Returns:
        A :class:`Solution` whose ``state`` is None.
    """
    check_option("method", method, METHODS)
    dt = _concrete_float("dt", dt)
    tau_max = _concrete_float("tau_max", tau_max)
    t0 = _concrete_float("t0", t0)
    if tau_max < dt:
        raise ParameterError(f"tau_max must be >= dt, got tau_max={tau_max!r}, dt={dt!r}")
    if not isinstance(tau, jax.core.Tracer):
        value = float(np.asarray(tau, dtype=float))
        if not (np.isfinite(value) and dt <= value <= tau_max):
            raise ParameterError(f"tau must lie in [dt, tau_max] = [{dt!r}, {tau_max!r}], got "
                                 f"{value!r}")
    fn = _as_history(history)
    y0 = tmap(lambda a: jnp.asarray(a, jnp.result_type(a, float)), fn(jnp.asarray(t0)))
    steps, n_total = _save_steps(t0, dt, t1=t1, ts=ts, save_every=save_every)
    # Slots: the oldest point a step reads is floor((t_i - tau_max - t0) / dt) >= i - R + 2.
    ring = int(math.ceil(tau_max / dt - 1e-9)) + 2
    tau = jnp.asarray(tau, jnp.result_type(float))
    zeros = tmap(lambda a: jnp.zeros((ring,) + a.shape, a.dtype), y0)

    # Where t_i + c dt - tau falls, for the stage offsets c = 0, 1/2, 1: the step j = i + shift
    # and the fraction theta of it. Computed once from tau / dt, so that every step sees the
    # same split (t - tau recomputed per step rounds differently from one fusion to another,
    # and a point on a grid node then lands on either side of it inconsistently).
    q = tau / dt
    q_int = jnp.floor(q)

    def split(c):
        off = c - (q - q_int)
        low = jnp.floor(off)
        return (low - q_int).astype(jnp.int32), off - low

    at_start, at_mid, at_end = split(0.0), split(0.5), split(1.0)

    def delayed(i, where, ys, fs):
        """y at t_i + c dt - tau: the history before t0, else the Hermite interpolant of the
        step j holding it."""
        shift, theta = where
        j = i + shift
        at = lambda tree, k: tmap(lambda a: a[k % ring], tree)  # noqa: E731
        inside = _hermite(at(ys, j), at(fs, j), at(ys, j + 1), at(fs, j + 1), theta, dt)
        # The history at min(s, t0): its unused branch must stay finite for the gradient.
        before = fn(jnp.minimum(t0 + (j + theta) * dt, t0))
        return tmap(lambda b, a: jnp.where(j < 0, b, a), before, inside)

    def step(carry, i):
        y, ys, fs = carry
        t = t0 + i * dt
        write = lambda tree, v: tmap(lambda a, b: a.at[i % ring].set(b), tree, v)  # noqa: E731
        ys = write(ys, y)
        k1 = f(t, y, delayed(i, at_start, ys, fs), args)
        fs = write(fs, k1)
        if method == "euler":
            y_new = _axpy(y, dt, k1)
        else:
            mid = delayed(i, at_mid, ys, fs)
            k2 = f(t + 0.5 * dt, _axpy(y, 0.5 * dt, k1), mid, args)
            k3 = f(t + 0.5 * dt, _axpy(y, 0.5 * dt, k2), mid, args)
            k4 = f(t + dt, _axpy(y, dt, k3), delayed(i, at_end, ys, fs), args)
            y_new = tmap(lambda a, b, c, d, e: a + dt / 6 * (b + 2 * c + 2 * d + e),
                         y, k1, k2, k3, k4)
        return (y_new, ys, fs), y_new

    _, post = jax.lax.scan(step, (y0, zeros, zeros), jnp.arange(n_total))
    every = tmap(lambda a, p: jnp.concatenate([a[None], p]), y0, post)
    ys = tmap(lambda a: a[jnp.asarray(steps)], every)
    status = _watch(post, jnp.asarray(t0 + dt), dt)
    out_of_range = ~((tau >= dt) & (tau <= tau_max))
    status = Status(jnp.where(out_of_range, DELAY_RANGE, status.code).astype(jnp.int32),
                    jnp.where(out_of_range, jnp.nan, status.t), status.cell)
    return _raise_or_return(Solution(ts=jnp.asarray(t0 + steps * dt), ys=ys, state=None,
                                     status=status), throw)
