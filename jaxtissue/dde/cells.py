"""Cell slots that appear and disappear (the coupled tissue): the field on living cells, a
division's copy of the mother's past, more slots."""

from __future__ import annotations

import jax
import jax.numpy as jnp
from jaxtyping import Array, Int

from ..driver import Overflow
from ..errors import ParameterError
from .base import DDEState, Field, tmap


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
