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
bar), and :func:`solve_reference` (diffrax method of steps, adaptive, for validation).
"""

from __future__ import annotations

import math
from typing import Any, Callable

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float, Int, PyTree

from .driver import Checkpoint
from .driver import progress as progress_bar
from .errors import ParameterError
from .io import fingerprint
from .params import check_option, check_positive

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


class Solution(eqx.Module):
    """Output of :func:`solve`: ``ys`` at times ``ts`` (leading axis of each leaf), final state."""

    ts: Float[Array, " S"]
    ys: PyTree
    state: DDEState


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


def _segment(f: Field, state: DDEState, s: int, args: Any, rows: Int[Array, " Q"] | None):
    """Advance ``s <= m`` steps; return the new state and ``y`` at local steps ``rows``."""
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
    return new, saved


def _run(f: Field, state: DDEState, n_steps: int, args: Any, table: Int[Array, "G Q"] | None):
    """``n_steps`` steps as full segments of m steps (scanned) and one shorter remainder.

    ``table[g]`` lists the local steps (0..segment length) of segment g to save; the saved
    values come back flattened to (G * Q, ...).
    """
    m = state.m
    full, rest = divmod(int(n_steps), m)
    pieces = []
    if full:
        def body(st, rows):
            return _segment(f, st, m, args, rows)

        xs = None if table is None else table[:full]
        state, saved = jax.lax.scan(body, state, xs, length=full)
        if table is not None:
            pieces.append(tmap(lambda a: a.reshape((-1,) + a.shape[2:]), saved))
    if rest:
        state, saved = _segment(f, state, rest, args, None if table is None else table[full])
        if table is not None:
            pieces.append(saved)
    if table is None:
        return state, None
    return state, tmap(lambda *a: jnp.concatenate(a), *pieces)


def advance(f: Field, state: DDEState, n_steps: int, args: Any = None) -> DDEState:
    """Take ``n_steps`` (static) steps of the state's method with field ``f`` and ``args``.

    Pure and jit-able (``jax.jit(advance, static_argnums=(0, 2))``); repeated calls with the same
    ``args`` give exactly the result of one call with the summed steps, so a caller can change
    ``args`` (neighbour table, edge lengths) between calls.
    """
    if int(n_steps) < 0:
        raise ParameterError(f"n_steps must be >= 0, got {n_steps!r}")
    return _run(f, state, n_steps, args, None)[0]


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
    return int(np.bincount(seg).max())


def solve(f: Field, history: Callable | PyTree, t1: float, dt: float, tau: float, args: Any = None,
          *, t0: float = 0.0, method: str = "rk4", saveat: Any = None) -> Solution:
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

    Returns a :class:`Solution` with ``ts`` (S,), ``ys`` (each leaf (S, ...)) and the final
    state, from which :func:`advance` continues. Pure: works under jit (close over f, t1, dt,
    tau, method and saveat, which fix shapes), vmap (over args and histories) and grad.
    """
    state = init(history, tau, dt, method, t0)
    _check_field(f, state, args)
    steps, n_total = _save_steps(saveat, state.t0, float(t1), state.dt)
    width = _save_width(steps, n_total, state.m)
    table, select = _save_table(steps, n_total, state.m, width)
    state, flat = _run(f, state, n_total, args, jnp.asarray(table))
    ys = tmap(lambda a: a[select], flat)
    return Solution(ts=jnp.asarray(state.t0 + steps * state.dt), ys=ys, state=state)


def solve_chunked(f: Field, history: Callable | PyTree, t1: float, dt: float, tau: float,
                  args: Any = None, *, t0: float = 0.0, method: str = "rk4", saveat: Any = None,
                  chunk_intervals: int = 4, progress: bool | None = None,
                  checkpoint: Any = None, checkpoint_every: float = 60.0) -> Solution:
    """:func:`solve` driven from the host in jitted chunks of ``chunk_intervals`` delay intervals.

    Same arguments and result as :func:`solve` (to rounding); a progress bar
    (:func:`jaxtissue.driver.progress`) shows the chunks. The chunk function is compiled at most
    twice (full chunks and the last, shorter one), and saved values are fetched per chunk, so
    memory holds one chunk's output at a time on the device.

    ``checkpoint``: optional ``.npz`` file of the run so far, written every ``checkpoint_every``
    seconds of wall clock and after the last chunk (:class:`jaxtissue.driver.Checkpoint`). A
    call that finds the checkpoint of the same run (field by its name, start state, args, grid,
    saves and chunking) resumes from it and returns exactly the uninterrupted result.
    """
    if not isinstance(chunk_intervals, (int, np.integer)) or chunk_intervals < 1:
        raise ParameterError(f"chunk_intervals must be a positive integer, got {chunk_intervals!r}")
    state = init(history, tau, dt, method, t0)
    _check_field(f, state, args)
    steps, n_total = _save_steps(saveat, state.t0, float(t1), state.dt)
    m = state.m
    width = _save_width(steps, n_total, m)
    length = chunk_intervals * m
    n_chunks = -(-n_total // length)
    owner = np.minimum(steps // length, n_chunks - 1)
    run = jax.jit(_run, static_argnums=(0, 2))
    outputs, start = [], 0
    if checkpoint is not None:
        checkpoint = Checkpoint(checkpoint, "jaxtissue.dde.solve_chunked", fingerprint(
            f, state, args, steps, n_total, length), checkpoint_every)
        saved, start = checkpoint.load(
            (state, tmap(lambda y: np.zeros((0,) + y.shape, y.dtype), state.y)))
        if saved is not None:
            state, done = saved
            outputs = [done]
    for c in progress_bar(range(start, n_chunks), total=n_chunks - start, desc="dde",
                          enabled=progress):
        n_steps = min(length, n_total - c * length)
        mine = steps[owner == c] - c * length
        table, select = _save_table(mine, n_steps, m, width)
        t_start = float(state.t)
        state, flat = run(f, state, n_steps, args, jnp.asarray(table))
        outputs.append(tmap(lambda a: np.asarray(a)[select], flat))
        _check_finite_chunk(state, t_start)
        if checkpoint is not None and checkpoint.due(c + 1, n_chunks):
            outputs = [tmap(lambda *a: np.concatenate(a), *outputs)]
            checkpoint.save((state, outputs[0]), c + 1, n_chunks)
    ys = tmap(lambda *a: jnp.asarray(np.concatenate(a)), *outputs)
    return Solution(ts=jnp.asarray(state.t0 + steps * state.dt), ys=ys, state=state)


def _check_finite_chunk(state: DDEState, t_start: float) -> None:
    """Stop a run whose state has become NaN or infinite, naming when and where: a blown-up
    state stays non-finite, so the chunk's end shows it."""
    for k, leaf in enumerate(jax.tree.leaves(state.y)):
        bad = ~np.isfinite(np.asarray(leaf))
        if bad.any():
            where = f"cell {int(np.argmax(bad.ravel()))}" if bad.ndim else "the cell"
            comp = f" (component {k})" if len(jax.tree.leaves(state.y)) > 1 else ""
            raise ParameterError(f"the solution became non-finite (NaN or infinite) between "
                                 f"t = {t_start:g} and t = {float(state.t):g} in {where}{comp}; "
                                 "try a smaller dt, RK4, or float64 (--x64)")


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


def grow(state: DDEState, cells: int) -> DDEState:
    """A copy with ``cells`` cell slots (host call; the new slots are zeros, for dead cells)."""
    n_cells = jax.tree.leaves(state.y)[0].shape[0]
    if cells < n_cells:
        raise ParameterError(f"cells must be >= the current {n_cells} slots, got {cells}")

    def pad(a, axis):
        width = [(0, 0)] * a.ndim
        width[axis] = (0, cells - n_cells)
        return jnp.pad(a, width)

    return _cell_axis_apply(state, lambda a: pad(a, 0), lambda p: pad(p, 1))
