"""Fixed-step solver for delay-differential equations with one constant delay.

Solves ``y'(t) = f(t, y(t), y(t - tau), args)`` for t > t0, with ``y(t) = history(t)`` for
t <= t0, where ``y`` is any pytree of arrays. Methods: explicit Euler (the paper's) and
classical RK4.

Design: the step ``dt`` must divide ``tau``: ``m = tau/dt`` is an integer, so
every delayed grid value is a stored value and the breakpoints t0 + k tau (where derivatives of
y jump) are grid points. The past is a ring buffer of m slots (slot ``k mod m`` holds y at step
k). The solver is a fixed-step method of steps: an outer scan over segments of at most m steps
reads the segment's delayed values from the ring ONCE (one gather), hands them to an inner scan
over the segment's steps as its ``xs``, and writes the segment's new values back ONCE (one
scatter). No step of the inner scan touches the ring, which would make XLA copy the whole buffer
every step.

RK4 needs y at t - tau + dt/2: the ring keeps a second set of slots with midpoint values. For
t - tau <= t0 they are the history function evaluated exactly there; after that they come from
RK4's third-order continuous extension on the step (a cubic Hermite-type interpolant built from
the step's four stages, Hairer-Norsett-Wanner, Solving ODEs I, II.6), which keeps the global
order 4 and needs no extra evaluation of f. Interpolation never crosses a grid point, so the
derivative jump at t0 (history slope vs. f) is handled exactly.

Entry points: :func:`init` (history -> :class:`DDEState`), :func:`advance` (pure, resumable:
n steps with the given ``args``; call it repeatedly inside an outer jitted loop whose ``args``
change, e.g. a neighbour table rewired by the mechanics), :func:`solve` (pure, one shot, with
output at requested times), :func:`solve_chunked` (host loop over jitted chunks with a progress
bar), :func:`solve_reference` (diffrax method of steps, adaptive, for validation), and
:func:`solve_interpolated`, for a delay that is not a multiple of dt or is traced (a fit's free
parameter): the delayed value from a cubic Hermite interpolant of the stored steps.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float, Int, PyTree

from . import devices as dv
from .driver import Checkpoint, Overflow, run_chunks
from .errors import ParameterError, SolverError
from .io import fingerprint
from .params import check_option, check_positive, check_positive_int

METHODS = ("euler", "rk4")

Field = Callable[[Any, PyTree, PyTree, Any], PyTree]

tmap = jax.tree_util.tree_map


class DDEState(eqx.Module):
    """Resumable state of the fixed-step delay solver at time ``t0 + n dt``.

    Attributes:
        n: () int32, number of steps taken since t0.
        y: pytree of arrays, the current value y(t).
        past: pytree like ``y`` with a leading axis of m = tau/dt slots; slot ``k mod m`` holds
            y at step k, for the m steps k = n - m .. n - 1 (the history for k < 0).
        past_mid: like ``past``, y at the midpoints ``t0 + (k + 1/2) dt`` (RK4); None for Euler.
        t0: start time (static, dimensionless time units).
        dt: step (static).
        tau: the delay (static), an integer multiple of ``dt``.
        method: ``"euler"`` or ``"rk4"`` (static).
    """

    n: Int[Array, ""]
    y: PyTree
    past: PyTree
    past_mid: PyTree | None
    t0: float = eqx.field(static=True)
    dt: float = eqx.field(static=True)
    tau: float = eqx.field(static=True)
    method: str = eqx.field(static=True)

    @property
    def m(self) -> int:
        """Steps per delay interval, tau/dt."""
        return int(round(self.tau / self.dt))

    @property
    def t(self) -> Float[Array, ""]:
        """Current time t0 + n dt."""
        return self.t0 + self.n * self.dt


SUCCESS, NONFINITE, DELAY_RANGE = 0, 1, 2
STATUS_NAMES = {SUCCESS: "success", NONFINITE: "non-finite", DELAY_RANGE: "delay out of range"}


class Status(eqx.Module):
    """How a solve went, a value computed inside the jitted solve (no host check per step).

    Attributes:
        code: () int32, :data:`SUCCESS` (0), :data:`NONFINITE` (1): y became NaN or
            infinite (values saved after that time are not meaningful), or
            :data:`DELAY_RANGE` (2): a traced delay of :func:`solve_interpolated` outside
            ``[dt, tau_max]`` (no value is meaningful).
        t: () float, the first step time at which y was not finite; NaN on success.
        cell: () int32, where: the index on the leading axis of the first leaf of y that was
            not finite (the cell of a tissue state; 0 for a scalar y); -1 on success.
    """

    code: Int[Array, ""]
    t: Float[Array, ""]
    cell: Int[Array, ""]

    @property
    def ok(self) -> bool:
        """True when the solve succeeded (host; needs concrete values)."""
        return bool(np.all(np.asarray(self.code) == SUCCESS))

    def error(self) -> SolverError | None:
        """The :class:`~jaxtissue.errors.SolverError` that describes a failure, or None (host;
        under vmap, the failed member with the earliest time)."""
        code, t, cell = (np.ravel(np.asarray(a)) for a in (self.code, self.t, self.cell))
        failed = np.flatnonzero(code != SUCCESS)
        if not failed.size:
            return None
        batch = f" (batch member {int(failed[0])})" if code.size > 1 else ""
        if code[failed[0]] == DELAY_RANGE:
            return SolverError(f"the delay lies outside [dt, tau_max]{batch}: the solve's "
                               "ring does not hold it; raise tau_max", float("nan"), -1)
        i = failed[np.argmin(t[failed])]
        batch = f" (batch member {int(i)})" if code.size > 1 else ""
        return SolverError(f"the solution became non-finite (NaN or infinite) at t = "
                           f"{float(t[i]):.6g} in cell {int(cell[i])}{batch}; try a smaller "
                           "dt, RK4, or float64 (--x64)", float(t[i]), int(cell[i]))


def _no_failure() -> Status:
    return Status(jnp.asarray(SUCCESS, jnp.int32), jnp.asarray(jnp.nan, jnp.result_type(float)),
                  jnp.asarray(-1, jnp.int32))


def _first_failure(earlier: Status, later: Status) -> Status:
    return tmap(lambda a, b: jnp.where(earlier.code != SUCCESS, a, b), earlier, later)


def _watch(ys: PyTree, t_first: Float[Array, ""], dt: float) -> Status:
    """The status of the values ``ys`` (leading axis: consecutive steps, the first at
    ``t_first``): the first step with a value that is not finite, and its cell."""
    rows, cells = [], []
    for leaf in jax.tree.leaves(ys):
        bad = ~jnp.isfinite(leaf.reshape(leaf.shape[:2] + (-1,)) if leaf.ndim > 1
                            else leaf[:, None, None])
        per_cell = bad.any(axis=2)                      # (steps, cells)
        rows.append(per_cell.any(axis=1))
        cells.append(per_cell)
    bad_step = jnp.stack(rows).any(axis=0)              # (steps,)
    i = jnp.argmax(bad_step)
    leaf = jnp.argmax(jnp.stack([r[i] for r in rows]))
    cell = jnp.stack([jnp.argmax(c[i]) for c in cells])[leaf]
    failed = bad_step.any()
    return Status(jnp.where(failed, NONFINITE, SUCCESS).astype(jnp.int32),
                  jnp.where(failed, t_first + i * dt, jnp.nan).astype(jnp.result_type(float)),
                  jnp.where(failed, cell, -1).astype(jnp.int32))


class Solution(eqx.Module):
    """Output of :func:`solve`: ``ys`` at times ``ts`` (leading axis of each leaf), the final
    state, and the :class:`Status` of the solve (``status.code == SUCCESS`` unless y became
    non-finite: with ``throw=False`` a failed solve is returned, not raised). ``state`` is None
    for :func:`solve_interpolated`, which does not resume."""

    ts: Float[Array, " S"]
    ys: PyTree
    state: DDEState | None
    status: Status


def _concrete_float(name: str, value: Any) -> float:
    if isinstance(value, jax.core.Tracer):
        raise ParameterError(f"{name} must be a concrete number (it fixes array shapes), got a "
                             "traced value; pass it as a static argument")
    if name in ("tau", "dt"):
        check_positive(name, value)
    arr = np.asarray(value, dtype=float)
    if arr.ndim:
        raise ParameterError(f"{name} must be a scalar, got shape {arr.shape}")
    return float(arr)


def steps_per_delay(tau: float, dt: float) -> int:
    """m = tau/dt, checked to be a positive integer (to 1e-9 relative)."""
    tau = _concrete_float("tau", tau)
    dt = _concrete_float("dt", dt)
    ratio = tau / dt
    m = int(round(ratio))
    if m < 1 or abs(ratio - m) > 1e-9 * max(1.0, ratio):
        raise ParameterError(f"tau/dt must be a positive integer, got tau={tau!r}, dt={dt!r} "
                             f"(tau/dt = {ratio!r})")
    return m


def _as_history(history: Any) -> Callable[[Any], PyTree]:
    if callable(history):
        return history
    constant = tmap(jnp.asarray, history)
    return lambda t: constant


def init(history: Callable[[Float[Array, ""]], PyTree] | PyTree, tau: float, dt: float,
         method: str = "rk4", t0: float = 0.0) -> DDEState:
    """Start state at t0 from a history: a function ``t -> y`` for t <= t0, or a constant pytree.

    The history is evaluated exactly at the m grid times t0 - tau + k dt (and, for RK4, at the
    midpoints) and at t0, which gives y(t0). ``tau/dt`` must be a positive integer.
    """
    check_option("method", method, METHODS)
    m = steps_per_delay(tau, dt)
    t0 = float(_concrete_float("t0", t0))
    tau, dt = float(tau), float(dt)
    fn = _as_history(history)
    # An integer history (x = 0) still gives a floating state.
    y0 = tmap(lambda a: jnp.asarray(a, jnp.result_type(a, float)), fn(jnp.asarray(t0)))
    grid = t0 + (jnp.arange(m) - m) * dt

    def sample(times):
        return tmap(lambda leaf, y: jnp.broadcast_to(leaf, (m,) + jnp.shape(y)).astype(
            jnp.result_type(y)), jax.vmap(fn)(times), y0)

    try:
        past = sample(grid)
        past_mid = sample(grid + 0.5 * dt) if method == "rk4" else None
    except (ValueError, TypeError) as err:
        raise ParameterError(f"history must return the same shapes at every time as at t0 "
                             f"({tmap(jnp.shape, y0)}): {err}") from err
    return DDEState(n=jnp.zeros((), jnp.int32), y=y0, past=past,
                    past_mid=past_mid, t0=t0, dt=dt, tau=tau, method=method)


def _check_field(f: Field, state: DDEState, args: Any) -> None:
    """The field must map y (and the delayed y) to a pytree of y's structure and shapes."""
    t = jax.ShapeDtypeStruct((), jnp.result_type(float))
    spec = tmap(lambda a: jax.ShapeDtypeStruct(jnp.shape(a), jnp.result_type(a)), state.y)
    try:
        out = jax.eval_shape(f, t, spec, spec, args)
    except (ValueError, TypeError, IndexError) as err:
        raise ParameterError(f"history has shapes {tmap(jnp.shape, state.y)} that the field "
                             f"f cannot take: {err}") from err
    want = jax.tree_util.tree_structure(state.y), tmap(jnp.shape, state.y)
    got = jax.tree_util.tree_structure(out), tmap(jnp.shape, out)
    if want != got:
        raise ParameterError(f"history has shapes {want[1]} but f returns {got[1]}")


# Classical RK4: stage times c (padded with 0 for the unused fifth), weights b, and the weights
# of its continuous extension at theta = 1/2 (5/24, 1/6, 1/6, -1/24).
_RK4_C = np.array([0.0, 0.5, 0.5, 1.0, 0.0])
_RK4_B = np.array([1.0, 2.0, 2.0, 1.0]) / 6
_RK4_MID = np.array([5.0, 4.0, 4.0, -1.0]) / 24


def _axpy(y: PyTree, h, k: PyTree) -> PyTree:
    return tmap(lambda a, b: a + h * b, y, k)


def _segment(f: Field, state: DDEState, s: int, args: Any, rows: Int[Array, " Q"] | None,
             watch: bool = False):
    """Advance ``s <= m`` steps; return the new state, ``y`` at local steps ``rows`` and, with
    ``watch``, the :class:`Status` of the segment's values (else None)."""
    m, dt, n = state.m, state.dt, state.n
    slots = (n - m + jnp.arange(s + 1)) % m
    grid = tmap(lambda p: p[slots], state.past)
    if s == m:
        # The delayed value at the end of a full segment is y(t) itself, not in the ring.
        grid = tmap(lambda g, y: g.at[-1].set(y), grid, state.y)
    t_start = state.t

    if state.method == "euler":
        xs = tmap(lambda g: g[:-1], grid)

        def step(carry, yd):
            i, y = carry
            y_new = _axpy(y, dt, f(t_start + i * dt, y, yd, args))
            return (i + 1, y_new), (y_new, None)
    else:
        xs = (tmap(lambda g: g[:-1], grid), tmap(lambda p: p[slots[:-1]], state.past_mid),
              tmap(lambda g: g[1:], grid))

        def step(carry, delayed):
            i, y = carry
            yd0, ydh, yd1 = delayed
            t = t_start + i * dt

            # A rolled loop over the four stages: each stage's state is materialised. Unrolled,
            # XLA fuses every stage into the gathers of the next one (a neighbour sum) and the
            # step of the 1560-cell tissue costs ~4.5x more (measured ~480 vs ~105 us).
            # An explicit dtype: jnp.asarray of a module-level numpy constant is cached, and a
            # float32 copy made outside enable_x64 was seen to be reused inside it.
            real = jnp.result_type(float)
            c, b, w = (jnp.array(v, dtype=real) for v in (_RK4_C, _RK4_B, _RK4_MID))

            def stage(j, acc):
                y_stage, y_new, mid = acc
                yd = tmap(lambda at0, atmid, at1: jnp.where(j == 0, at0,
                                                            jnp.where(j == 3, at1, atmid)),
                          yd0, ydh, yd1)
                k = f(t + c[j] * dt, y_stage, yd, args)
                return (_axpy(y, c[j + 1] * dt, k), _axpy(y_new, b[j] * dt, k),
                        _axpy(mid, w[j] * dt, k))

            _, y_new, mid = jax.lax.fori_loop(0, 4, stage, (y, y, y))
            return (i + 1, y_new), (y_new, mid)

    # Not unrolled: with unroll=2..8 XLA fuses consecutive steps through the neighbour gathers
    # and the 1560-cell Euler step gets 4-25x slower (measured).
    (_, y_end), (post, mid) = jax.lax.scan(step, (jnp.zeros((), n.dtype), state.y), xs,
                                           length=s)
    ext = tmap(lambda y, p: jnp.concatenate([y[None], p]), state.y, post)
    write = (n + jnp.arange(s)) % m
    past = tmap(lambda p, e: p.at[write].set(e[:-1]), state.past, ext)
    past_mid = None if mid is None else tmap(lambda p, e: p.at[write].set(e), state.past_mid, mid)
    new = DDEState(n=n + s, y=y_end, past=past, past_mid=past_mid, t0=state.t0, dt=dt,
                   tau=state.tau, method=state.method)
    saved = None if rows is None else tmap(lambda e: e[rows], ext)
    return new, saved, _watch(post, t_start + dt, dt) if watch else None


def _run(f: Field, state: DDEState, n_steps: int, args: Any, table: Int[Array, "G Q"] | None,
         watch: bool = False):
    """``n_steps`` steps as full segments of m steps (scanned) and one shorter remainder.

    ``table[g]`` lists the local steps (0..segment length) of segment g to save; the saved
    values come back flattened to (G * Q, ...). With ``watch``, also the :class:`Status` of
    every step's value (else None).
    """
    m = state.m
    full, rest = divmod(int(n_steps), m)
    pieces = []
    status = _no_failure() if watch else None
    if full:
        def body(carry, rows):
            st, status = carry
            st, saved, seg = _segment(f, st, m, args, rows, watch)
            return (st, None if seg is None else _first_failure(status, seg)), saved

        xs = None if table is None else table[:full]
        (state, status), saved = jax.lax.scan(body, (state, status), xs, length=full)
        if table is not None:
            pieces.append(tmap(lambda a: a.reshape((-1,) + a.shape[2:]), saved))
    if rest:
        state, saved, seg = _segment(f, state, rest, args,
                                     None if table is None else table[full], watch)
        status = None if seg is None else _first_failure(status, seg)
        if table is not None:
            pieces.append(saved)
    if table is None:
        return state, None, status
    return state, tmap(lambda *a: jnp.concatenate(a), *pieces), status


def advance(f: Field, state: DDEState, n_steps: int, args: Any = None) -> DDEState:
    """Take ``n_steps`` (static) steps of the state's method with field ``f`` and ``args``.

    Pure and jit-able (``jax.jit(advance, static_argnums=(0, 2))``); repeated calls with the same
    ``args`` give exactly the result of one call with the summed steps, so a caller can change
    ``args`` (neighbour table, edge lengths) between calls.
    """
    if int(n_steps) < 0:
        raise ParameterError(f"n_steps must be >= 0, got {n_steps!r}")
    return _run(f, state, n_steps, args, None)[0]


def _watched_run(f: Field, state: DDEState, n_steps: int, args: Any, table: Int[Array, "G Q"]):
    return _run(f, state, n_steps, args, table, watch=True)


# The chunk of solve_chunked: compiled once per field, chunk length and save width.
_chunk = jax.jit(_watched_run, static_argnums=(0, 2))


def _save_steps(saveat: Any, t0: float, t1: float, dt: float) -> tuple[np.ndarray, int]:
    """Validated step indices of the save times, and the total number of steps to t1."""
    total = (t1 - t0) / dt
    n_total = int(round(total))
    if not t1 > t0:
        raise ParameterError(f"t1 must be > t0, got t1={t1!r}, t0={t0!r}")
    if abs(total - n_total) > 1e-9 * max(1.0, total):
        raise ParameterError(f"t1 - t0 must be a multiple of dt, got t1={t1!r}, t0={t0!r}, "
                             f"dt={dt!r}")
    if saveat is None:
        return np.array([n_total]), n_total
    if isinstance(saveat, jax.core.Tracer):
        raise ParameterError("saveat must be concrete (it fixes the output's shape)")
    ts = np.asarray(saveat, dtype=float)
    if ts.ndim != 1 or ts.size == 0 or not np.all(np.isfinite(ts)):
        raise ParameterError(f"saveat must be a non-empty 1-D array of finite times, "
                             f"got {saveat!r}")
    tol = 1e-9 * max(1.0, abs(t1), abs(t0))
    bad = (ts < t0 - tol) | (ts > t1 + tol)
    if bad.any():
        raise ParameterError(f"saveat times must lie in [t0, t1] = [{t0!r}, {t1!r}], got "
                             f"{float(ts[bad][0])!r}")
    if np.any(np.diff(ts) <= 0):
        i = int(np.argmax(np.diff(ts) <= 0))
        raise ParameterError(f"saveat times must be strictly increasing, got {float(ts[i])!r} then "
                             f"{float(ts[i + 1])!r}")
    steps = (ts - t0) / dt
    k = np.round(steps).astype(np.int64)
    off = np.abs(steps - k) > 1e-6
    if off.any():
        raise ParameterError(f"saveat times must be on the step grid t0 + k*dt (dt={dt!r}), "
                             f"got {float(ts[off][0])!r}")
    return k, n_total


def _save_table(steps: np.ndarray, n_steps: int, m: int, width: int):
    """Per-segment rows to save (G, width) and the flat indices that put them in order."""
    n_seg = -(-n_steps // m)
    seg = np.minimum(steps // m, n_seg - 1)
    table = np.zeros((n_seg, width), np.int32)
    select = np.zeros(len(steps), np.int64)
    for g in range(n_seg):
        mine = np.flatnonzero(seg == g)
        table[g, :len(mine)] = steps[mine] - g * m
        select[mine] = g * width + np.arange(len(mine))
    return table, select


def _save_width(steps: np.ndarray, n_steps: int, m: int) -> int:
    seg = np.minimum(steps // m, -(-n_steps // m) - 1)
    return int(np.bincount(seg).max(initial=0))


def solve(f: Field, history: Callable | PyTree, t1: float, dt: float, tau: float, args: Any = None,
          *, t0: float = 0.0, method: str = "rk4", saveat: Any = None,
          throw: bool = True) -> Solution:
    """Solve ``y' = f(t, y, y(t - tau), args)`` from t0 to t1 with fixed step ``dt``.

    Args:
        f: the field, ``f(t, y, y_delayed, args) -> dy/dt`` (a pytree like y).
        history: y(t) for t <= t0, a function of t or a constant pytree; y(t0) = history(t0).
        t1: end time; ``t1 - t0`` must be a multiple of ``dt``.
        dt: step; ``tau/dt`` must be a positive integer.
        tau: the delay (> 0).
        args: passed to ``f`` (parameters, neighbour table); may be traced (vmap, grad).
        method: ``"euler"`` (order 1) or ``"rk4"`` (order 4).
        saveat: concrete increasing times in [t0, t1] on the grid t0 + k dt; default (t1,).
        throw: raise a :class:`~jaxtissue.errors.SolverError` naming the time and the cell
            when y becomes non-finite (default); False returns the failed solve. Under jit
            (traced values) nothing can be raised with the time: the solve returns its
            ``status`` to read (a check by ``eqx.error_if`` there slows the solve markedly
            and could not name the time either).

    Returns a :class:`Solution` with ``ts`` (S,), ``ys`` (each leaf (S, ...)), the final
    state, from which :func:`advance` continues, and the :class:`Status`. Pure: works under
    jit (close over f, t1, dt, tau, method and saveat, which fix shapes), vmap (over args and
    histories) and grad.
    """
    state = init(history, tau, dt, method, t0)
    _check_field(f, state, args)
    steps, n_total = _save_steps(saveat, state.t0, float(t1), state.dt)
    width = _save_width(steps, n_total, state.m)
    table, select = _save_table(steps, n_total, state.m, width)
    state, flat, status = _run(f, state, n_total, args, jnp.asarray(table), watch=True)
    ys = tmap(lambda a: a[select], flat)
    return _raise_or_return(Solution(ts=jnp.asarray(state.t0 + steps * state.dt), ys=ys,
                                     state=state, status=status), throw)


def _raise_or_return(sol: Solution, throw: bool) -> Solution:
    """Raise the failure of a solve that has concrete values when ``throw``; else return it
    (traced values cannot be raised with their time: the caller reads ``sol.status``)."""
    if not throw or isinstance(sol.status.code, jax.core.Tracer):
        return sol
    error = sol.status.error()
    if error is not None:
        raise error
    return sol


def solve_chunked(f: Field, history: Callable | PyTree, t1: float, dt: float, tau: float,
                  args: Any = None, *, t0: float = 0.0, method: str = "rk4", saveat: Any = None,
                  chunk: int | None = None, progress: bool | None = None,
                  checkpoint: Any = None, checkpoint_every: float = 60.0,
                  throw: bool = True, devices: int | None = None) -> Solution:
    """:func:`solve` driven from the host (:func:`jaxtissue.driver.run_chunks`) in jitted
    chunks of ``chunk`` steps of ``dt`` (default 4 tau/dt, four delay intervals).

    Same arguments and result as :func:`solve` (to rounding); a progress bar
    (:func:`jaxtissue.driver.progress`) shows the chunks. The chunk function is compiled at most
    twice (full chunks and the last, shorter one), and saved values are fetched per chunk, so
    memory holds one chunk's output at a time on the device.

    Failure as a value: every chunk returns its :class:`Status` (computed in the jitted chunk).
    When y becomes non-finite the run stops after that chunk; ``throw=True`` (default) raises
    a :class:`~jaxtissue.errors.SolverError` naming the time and the cell, ``throw=False``
    returns the solution with that status (the saves after the failing chunk are NaN).

    ``checkpoint``: optional ``.npz`` file of the run so far, written every ``checkpoint_every``
    seconds of wall clock and after the last chunk (:class:`jaxtissue.driver.Checkpoint`). A
    call that finds the checkpoint of the same run (field by its name, start state, args, grid,
    saves and chunking) resumes from it and returns exactly the uninterrupted result.

    ``devices``: the cell axis (the leading axis of y's arrays) of the state and of ``args``
    is split over this many of the local devices (None: all of them;
    :func:`jaxtissue.devices.shard_cells`); the same solution to rounding.
    """
    state = init(history, tau, dt, method, t0)
    _check_field(f, state, args)
    steps, n_total = _save_steps(saveat, state.t0, float(t1), state.dt)
    m = state.m
    if chunk is None:
        chunk = 4 * m
    check_positive_int("chunk", chunk)
    n_chunks = -(-n_total // chunk)
    owner = np.minimum(steps // chunk, n_chunks - 1)

    def plan(c):
        """Chunk c's steps, and the local steps it saves."""
        return min(chunk, n_total - c * chunk), steps[owner == c] - c * chunk

    # One save width for every chunk, so that they share a compilation.
    width = max(_save_width(mine, n, m) for n, mine in map(plan, range(n_chunks)))
    outputs, failure = [], []

    def advance_chunk(st, c):
        n_steps, mine = plan(c)
        table, select = _save_table(mine, n_steps, m, width)
        new, flat, status = _chunk(f, st, n_steps, args, jnp.asarray(table))
        return new, (flat, select, status)

    def record(start, new, out, c):
        flat, select, status = out
        outputs.append(tmap(lambda a: np.asarray(a)[select], flat))
        if int(status.code) != SUCCESS:
            failure.append(status)
            return True
        return False

    def snapshot(st):
        outputs[:] = [tmap(lambda *a: np.concatenate(a), *outputs)]
        return st, outputs[0]

    def restore(tree):
        st, done = tree
        outputs[:] = [done]
        return st

    ckpt = None
    if checkpoint is not None:
        ckpt = Checkpoint(checkpoint, "jaxtissue.dde.solve_chunked", fingerprint(
            f, state, args, steps, n_total, chunk), checkpoint_every)
    like = (state, tmap(lambda y: np.zeros((0,) + y.shape, y.dtype), state.y))
    split = dv.split_mesh(devices)
    cells = {np.shape(y)[0] for y in jax.tree.leaves(state.y) if np.ndim(y)}
    args = dv.shard_cells(args, split, cells)
    state = run_chunks(state, n_chunks, advance_chunk, record=record, checkpoint=ckpt,
                       snapshot=snapshot, restore=restore, like=like,
                       place=lambda st: dv.shard_cells(st, split, cells), desc="dde",
                       progress=progress)
    status = failure[0] if failure else _no_failure()
    if failure and throw:
        raise status.error()
    ys = tmap(lambda *a: np.concatenate(a), *outputs)
    # Saves after a failing chunk were not reached.
    ys = tmap(lambda a: jnp.asarray(np.concatenate(
        [a, np.full((steps.size - a.shape[0],) + a.shape[1:], np.nan, a.dtype)])), ys)
    return Solution(ts=jnp.asarray(state.t0 + steps * state.dt), ys=ys, state=state,
                    status=status)


class _HistoryInterp(eqx.Module):
    """The history function seen as a dense interpolant (for the reference solver)."""

    fn: Callable

    def evaluate(self, t):
        return self.fn(t)


def solve_reference(f: Field, history: Callable | PyTree, t1: float, tau: float, args: Any = None,
                    *, t0: float = 0.0, saveat: Any = None, rtol: float = 1e-10,
                    atol: float = 1e-10, max_steps: int = 4096, solver: Any = None
                    ) -> tuple[np.ndarray, PyTree]:
    """Adaptive reference solution by the method of steps with diffrax (Dopri8, dense output).

    One adaptive solve per delay interval [t0 + k tau, t0 + (k+1) tau] (the breakpoints, where
    derivatives jump, are interval ends); the delayed value is the previous interval's dense
    interpolant (7th order for Dopri8), or the history on the first interval. Run it under
    ``jax.enable_x64(True)`` for tight tolerances. ``solver`` is any diffrax solver with dense
    output (default ``diffrax.Dopri8()``; ``Tsit5()`` compiles faster). ``max_steps`` bounds the
    adaptive steps of one interval (diffrax allocates the dense output for all of them: memory
    ~ 7 * max_steps * the size of y). Returns (ts, ys) at ``saveat`` (any increasing times in
    [t0, t1]; default (t1,)).
    """
    tau = _concrete_float("tau", tau)
    t0, t1 = float(t0), float(t1)
    if not t1 > t0:
        raise ParameterError(f"t1 must be > t0, got t1={t1!r}, t0={t0!r}")
    ts = np.array([t1]) if saveat is None else np.asarray(saveat, dtype=float)
    if ts.ndim != 1 or np.any(np.diff(ts) <= 0) or ts[0] < t0 or ts[-1] > t1:
        raise ParameterError(f"saveat must be increasing times in [t0, t1], got {saveat!r}")
    if solver is None:
        import diffrax

        solver = diffrax.Dopri8()
    past: Any = _HistoryInterp(_as_history(history))
    y = past.evaluate(jnp.asarray(t0))
    outputs = []
    n_intervals = math.ceil((t1 - t0) / tau - 1e-12)
    for k in range(n_intervals):
        a, b = t0 + k * tau, min(t0 + (k + 1) * tau, t1)
        sol = _reference_solve(f, solver, past, y, jnp.asarray(a), jnp.asarray(b), tau, args,
                               rtol, atol, max_steps)
        inside = ts[(ts >= a) & ((ts < b) | (k == n_intervals - 1))]
        if inside.size:
            outputs.append(jax.vmap(sol.evaluate)(jnp.asarray(inside)))
        y = tmap(lambda leaf: leaf[-1], sol.ys)
        past = sol
    return ts, tmap(lambda *a: np.concatenate([np.asarray(x) for x in a]), *outputs)


@eqx.filter_jit
def _reference_solve(f, solver, past, y0, a, b, tau, args, rtol, atol, max_steps):
    import diffrax

    def field(t, y, args):
        return f(t, y, past.evaluate(t - tau), args)

    return diffrax.diffeqsolve(
        diffrax.ODETerm(field), solver, a, b, None, y0, args,
        saveat=diffrax.SaveAt(t1=True, dense=True),
        stepsize_controller=diffrax.PIDController(rtol=rtol, atol=atol),
        max_steps=max_steps)


# --- cells that appear and disappear (the coupled tissue) ---

def masked(f: Field) -> Field:
    """The field ``f`` on a tissue with dead cell slots: ``args = (alive, f_args)`` with
    ``alive`` (C,) bool, and the derivative is 0 where a slot holds no cell, so dead slots are
    inert (they keep their values and, having no neighbours, reach no living cell)."""

    def field(t, y, y_delayed, args):
        alive, inner = args
        return tmap(lambda d: jnp.where(alive.reshape(alive.shape + (1,) * (d.ndim - 1)), d, 0),
                    f(t, y, y_delayed, inner))

    return field


def _cell_axis_apply(state: DDEState, now, past) -> DDEState:
    """``now`` applied to every leaf of y (cells on axis 0), ``past`` to the ring buffers
    (cells on axis 1)."""
    return DDEState(n=state.n, y=tmap(now, state.y), past=tmap(past, state.past),
                    past_mid=None if state.past_mid is None else tmap(past, state.past_mid),
                    t0=state.t0, dt=state.dt, tau=state.tau, method=state.method)


def divide(state: DDEState, mother: Int[Array, " k"], daughter: Int[Array, " k"]) -> DDEState:
    """Each ``daughter`` slot becomes a copy of its ``mother``: value and whole history, so the
    delayed feedback of both daughters continues the mother's (concentrations are intensive).

    ``mother``, ``daughter``: (k,) int32 cell slots, padded with -1; padding entries touch no
    cell. Pure and jittable.
    """
    n_cells = jax.tree.leaves(state.y)[0].shape[0]
    ok = (mother >= 0) & (daughter >= 0)
    src = jnp.where(ok, mother, 0)
    dst = jnp.where(ok, daughter, n_cells)       # out of range: dropped by the scatter
    return _cell_axis_apply(
        state, lambda a: a.at[dst].set(a[src], mode="drop"),
        lambda p: p.at[:, dst].set(p[:, src], mode="drop"))


def grow(state: DDEState, full: Overflow) -> DDEState:
    """A copy with room for ``full`` (host call): ``"cells"`` gives exactly ``full.needed``
    cell slots, the new ones zeros (dead cells, see :func:`masked`)."""
    if full.buffer != "cells":
        raise ParameterError(f"a DDE state has no {full.buffer!r} buffer (it has cells)")
    n_cells = jax.tree.leaves(state.y)[0].shape[0]
    cells = full.needed
    if cells < n_cells:
        raise ParameterError(f"cells must be >= the current {n_cells} slots, got {cells}")

    def pad(a, axis):
        width = [(0, 0)] * a.ndim
        width[axis] = (0, cells - n_cells)
        return jnp.pad(a, width)

    return _cell_axis_apply(state, lambda a: pad(a, 0), lambda p: pad(p, 1))


# --- a delay that is a traced value ---------------------------------------------------------

def _hermite(y0: PyTree, f0: PyTree, y1: PyTree, f1: PyTree, theta, h) -> PyTree:
    """The cubic Hermite interpolant on a step of length ``h`` at ``theta`` in [0, 1], from the
    values and slopes at its ends (error O(h^4) for a smooth solution)."""
    t2, t3 = theta * theta, theta * theta * theta
    w = (2 * t3 - 3 * t2 + 1, (t3 - 2 * t2 + theta) * h, 3 * t2 - 2 * t3, (t3 - t2) * h)
    return tmap(lambda a, b, c, d: w[0] * a + w[1] * b + w[2] * c + w[3] * d, y0, f0, y1, f1)


def solve_interpolated(f: Field, history: Callable | PyTree, t1: float, dt: float, tau: Any,
                       args: Any = None, *, tau_max: float, t0: float = 0.0,
                       method: str = "rk4", saveat: Any = None, throw: bool = True) -> Solution:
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
        f, t1, dt, args, t0, method, saveat, throw: as in :func:`solve`.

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
    steps, n_total = _save_steps(saveat, t0, float(t1), dt)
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
