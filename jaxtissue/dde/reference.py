"""The reference solver: diffrax's adaptive method of steps, for validation."""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any

import equinox as eqx
import jax
import jax.numpy as jnp
from jaxtyping import PyTree

from ..results import save_times
from .base import Field, Solution, Status, _as_history, _concrete_float, tmap

# diffrax is imported by the reference solver alone: at the top it would add ~1 s to
# `import jaxtissue` (which imports this package) and to every command line.


class _HistoryInterp(eqx.Module):
    """The history function seen as a dense interpolant (for the reference solver)."""

    fn: Callable

    def evaluate(self, t):
        return self.fn(t)


def solve_reference(f: Field, history: Callable | PyTree, tau: float, args: Any = None, *,
                    t1: float | None = None, t0: float = 0.0, ts: Any = None,
                    save_every: float | None = None, rtol: float = 1e-10, atol: float = 1e-10,
                    max_steps: int = 4096, solver: Any = None) -> Solution:
    """Adaptive reference solution by the method of steps with diffrax (Dopri8, dense output).

    One adaptive solve per delay interval [t0 + k tau, t0 + (k+1) tau] (the breakpoints, where
    derivatives jump, are interval ends); the delayed value is the previous interval's dense
    interpolant (7th order for Dopri8), or the history on the first interval. Run it under
    ``jax.enable_x64(True)`` for tight tolerances. ``solver`` is any diffrax solver with dense
    output (default ``diffrax.Dopri8()``; ``Tsit5()`` compiles faster). ``max_steps`` bounds the
    adaptive steps of one interval (diffrax allocates the dense output for all of them: memory
    ~ 7 * max_steps * the size of y).

    The time arguments are keyword-only and follow :mod:`jaxtissue.results`, without a step:
    ``ts`` may be any increasing times in [t0, t1], ``save_every`` any positive interval that
    divides ``t1 - t0``; with neither, only t1 is saved.

    Returns a :class:`Solution` with ``ts`` (S,), ``ys`` (each leaf (S, ...)), ``state`` None
    and the :class:`Status` of the saved values.
    """
    tau = _concrete_float("tau", tau)
    t0 = float(t0)
    times, t1 = save_times(t0, t1=t1, save_every=save_every, ts=ts)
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
        # The first and last intervals also take the times that save_times lets lie within
        # rounding outside [t0, t1].
        inside = times[((times >= a) | (k == 0)) & ((times < b) | (k == n_intervals - 1))]
        if inside.size:
            outputs.append(jax.vmap(sol.evaluate)(jnp.asarray(inside)))
        y = tmap(lambda leaf: leaf[-1], sol.ys)
        past = sol
    ys = tmap(lambda *a: jnp.concatenate(a), *outputs)
    # A leaf with no cell axis is one cell.
    leaves = [a if a.ndim > 1 else a[:, None] for a in jax.tree.leaves(ys)]
    return Solution(ts=jnp.asarray(times), ys=ys, state=None,
                    status=Status.of_values(times, *leaves))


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
