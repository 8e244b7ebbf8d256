"""A mechanics-only tissue run: mechanics + T1 + proliferation, in jitted chunks from the host.

The jitted step is :func:`jaxtissue.tissue.tissue_step` (Eq. 2 and one T1 pass) followed, when
``params.division`` is on, by :func:`jaxtissue.tissue.proliferate` (growth of the reference
areas and division). :func:`run_chunk` scans it over a chunk of steps; :func:`run_tissue`
drives the chunks from a host loop: progress bar, overflow flags (the arrays grow and the
chunk is repeated from its start, which gives the result of a run that had the capacity from
the beginning), one recorded frame per chunk, and the topology table of the ``tissue`` command.
"""

from __future__ import annotations

from typing import Any, Callable, NamedTuple

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float, Int, PRNGKeyArray

from ..driver import Checkpoint
from ..driver import progress as progress_bar
from ..errors import CapacityError, ParameterError, TissueError
from ..io import fingerprint
from ..params import TissueParams, check_positive
from .mechanics import tissue_step
from .mesh import Mesh, grow_mesh
from .proliferation import Divisions, proliferate
from .render import Frame

SIDE_COLUMNS = ("sides_3", "sides_4", "sides_5", "sides_6", "sides_7", "sides_8", "sides_more")
# Columns of the topology table (TissueRun.topology).
_ROW_COLUMNS = ("t", "cells", *SIDE_COLUMNS, "t1_events", "divisions", "guarded",
                "edge_merges")


class TissueState(eqx.Module):
    """State of a mechanics-only run.

    Attributes:
        mesh: the tissue.
        target_area: (C,) reference area S0 of each cell slot (area units); grows with
            proliferation, reset to S0 in both daughters.
        step: () int32, global index of the next step (its noise key is fold_in(key, step)).
        t1_events: () int32, T1 transitions so far.
        divisions: () int32, divisions so far.
        guarded: () int32, vertex displacements the step guard reduced so far
            (:func:`jaxtissue.tissue.guard_displacements`).
        edge_merges: () int32, short boundary edges merged so far
            (:func:`jaxtissue.tissue.boundary_merge_pass`).
    """

    mesh: Mesh
    target_area: Float[Array, " C"]
    step: Int[Array, ""]
    t1_events: Int[Array, ""]
    divisions: Int[Array, ""]
    guarded: Int[Array, ""] = 0
    edge_merges: Int[Array, ""] = 0


class StepRecord(eqx.Module):
    """What one step did (stacked over the steps of a chunk by :func:`run_chunk`).

    Attributes:
        t1: () int32, T1 transitions of the step.
        t1_overflow: () int32, a cell that needed more than K_max sides for a T1, or -1.
        divisions: the step's :class:`~jaxtissue.tissue.Divisions` (mother, daughter pairs
            and the capacity flags); all -1 / False when division is off.
        guarded: () int32, vertices whose displacement the step guard reduced.
        edge_merges: () int32, short boundary edges merged in the step.
    """

    t1: Int[Array, ""]
    t1_overflow: Int[Array, ""]
    divisions: Divisions
    guarded: Int[Array, ""] = 0
    edge_merges: Int[Array, ""] = 0


def init_state(mesh: Mesh, params: TissueParams,
               target_area: Float[Array, " C"] | None = None) -> TissueState:
    """The state at t = 0: every alive cell with the reference area ``params.S0``, or with
    ``target_area`` (C,) per cell slot when given (area units)."""
    s0 = jnp.asarray(params.S0 if target_area is None else target_area, mesh.vertices.dtype)
    s0 = jnp.where(mesh.cell_alive, jnp.broadcast_to(s0, mesh.cell_alive.shape), 0.0)
    zero = jnp.zeros((), jnp.int32)
    return TissueState(mesh, s0, zero, zero, zero, zero, zero)


def grow_state(state: TissueState, *, k_max: int | None = None, cells: int | None = None,
               vertices: int | None = None) -> TissueState:
    """A copy with larger capacities (host function; see :func:`jaxtissue.tissue.grow_mesh`)."""
    mesh = grow_mesh(state.mesh, k_max=k_max, cells=cells, vertices=vertices)
    extra = mesh.cell_sides.shape[0] - state.target_area.shape[0]
    return eqx.tree_at(lambda s: (s.mesh, s.target_area), state,
                       (mesh, jnp.pad(state.target_area, (0, extra))))


def no_divisions(max_divisions: int) -> Divisions:
    """The record of a step without division (all -1, no flag), for steps that skip it."""
    none = jnp.full((max_divisions,), -1, jnp.int32)
    false = jnp.zeros((), bool)
    return Divisions(none, none, jnp.zeros((), jnp.int32), false, false, false)


def step(state: TissueState, params: TissueParams, key: PRNGKeyArray,
         max_divisions: int = 8) -> tuple[TissueState, StepRecord]:
    """One step of duration ``params.dt``: mechanics, a T1 pass, then (when ``params.division``
    is on) growth and division, at most ``max_divisions`` (static) of them (jittable)."""
    moved, guarded = tissue_step(state.mesh, params, jax.random.fold_in(key, state.step),
                                 state.target_area)
    mesh = moved.mesh
    if params.division:
        mesh, target, div = proliferate(mesh, state.target_area, params, max_divisions)
    else:
        target, div = state.target_area, no_divisions(max_divisions)
    new = TissueState(mesh, target, state.step + 1, state.t1_events + moved.count,
                      state.divisions + div.count, state.guarded + guarded,
                      state.edge_merges + moved.merged)
    return new, StepRecord(moved.count, moved.overflow, div, guarded, moved.merged)


def run_chunk(state: TissueState, params: TissueParams, key: PRNGKeyArray, n_steps: int,
              max_divisions: int = 8) -> tuple[TissueState, StepRecord]:
    """``n_steps`` (static) steps in one jitted ``lax.scan``; the records stacked, shape
    (n_steps, ...).

    Same key, same result, however a run is cut into chunks (step t uses fold_in(key, t)).
    Batch over states or keys with ``vmap``. The numeric fields of ``params`` enter as
    arrays, so a new value of one (``noise``, ``kappa``, ...) runs the compiled chunk again;
    only the static fields (``boundary``, ``division``, ``division_trigger``), the shapes
    and ``n_steps`` compile anew.
    """
    return _run_chunk(state, jax.tree.map(jnp.asarray, params), key, n_steps, max_divisions)


@eqx.filter_jit
def _run_chunk(state, params, key, n_steps, max_divisions):
    return jax.lax.scan(lambda s, _: step(s, params, key, max_divisions), state, None,
                        length=n_steps)


def side_counts(mesh: Mesh) -> dict[str, int]:
    """Alive cells by number of sides: the SIDE_COLUMNS counts (3..8 and more than 8)."""
    sides = np.asarray(mesh.cell_sides)[np.asarray(mesh.cell_alive)]
    counts = {f"sides_{n}": int(np.sum(sides == n)) for n in range(3, 9)}
    counts["sides_more"] = int(np.sum(sides > 8))
    return counts


class TissueRun(NamedTuple):
    """Result of :func:`run_tissue`.

    Attributes:
        state: the final :class:`TissueState`.
        frames: the recorded :class:`~jaxtissue.tissue.render.Frame` s (t = 0 and every chunk),
            coloured by cell area.
        topology: columns ``t, cells, sides_3 .. sides_8, sides_more, t1_events, divisions,
            guarded, edge_merges`` (the last four cumulative; ``guarded``: vertex
            displacements reduced by the step guard; ``edge_merges``: short boundary edges
            merged), one row per frame.
        divisions: (n, 3) int array of every division: step index, mother slot, daughter slot.
        t1_per_step: (n_steps,) int array of T1 transitions per step.
    """

    state: TissueState
    frames: list[Frame]
    topology: dict[str, np.ndarray]
    divisions: np.ndarray
    t1_per_step: np.ndarray


def _host(tree):
    return jax.tree.map(np.asarray, tree)


def run_tissue(mesh: Mesh, params: TissueParams, key: PRNGKeyArray, n_steps: int, *,
               chunk: int = 100, max_divisions: int = 8, grow: bool = True,
               k_limit: int = 32, cell_limit: int | None = None,
               target_area: Float[Array, " C"] | None = None,
               on_chunk: Callable[[TissueState], None] | None = None,
               progress: bool | None = None, checkpoint: Any = None,
               checkpoint_every: float = 60.0, check: bool = True) -> TissueRun:
    """Run ``n_steps`` steps of duration ``params.dt`` in jitted chunks of ``chunk`` steps.

    Between chunks the host checks the overflow flags. A T1 or a division that needs a
    longer ring grows K_max by 2 (up to ``k_limit``); a division without a free cell or vertex
    slot doubles the cell slots (at least ``max_divisions`` more, and two vertex slots per new
    cell slot; up to ``cell_limit`` cells when given); then the chunk is repeated from its
    start. With
    ``grow=False``, or past a limit, a CapacityError names what ran out and the size needed.
    A frame (coloured by cell area) and a row of the topology table are recorded at t = 0 and
    after every chunk; ``on_chunk(state)`` is called after every chunk (``state.mesh`` is the
    mesh). ``target_area`` (C,): the initial reference area of each cell slot (default S0).
    Same key, same result, whatever ``chunk`` is.

    ``check`` (default True): after every chunk the mesh is validated
    (:func:`jaxtissue.tissue.check_topology`: no inverted or non-simple cell, consistent
    edges and neighbours, V - E + F); when that fails, the chunk is re-run one step at a time
    to find the first step that broke the mesh, and a TissueError names it and the cell.

    ``checkpoint``: optional ``.npz`` file of the run so far (state, frames, table, divisions,
    T1 counts), written every ``checkpoint_every`` seconds of wall clock and after the last
    chunk (:class:`jaxtissue.driver.Checkpoint`). A call that finds the checkpoint of the same
    run (mesh, parameters, key, steps, chunk and limits) resumes from it and returns exactly
    the uninterrupted result; ``on_chunk`` is then called for the remaining chunks only.
    """
    from .geometry import cell_areas

    if n_steps < 0 or chunk < 1:
        raise ParameterError(f"n_steps must be >= 0 and chunk >= 1, got {n_steps}, {chunk}")
    if target_area is not None:
        n_cells = mesh.cell_alive.shape[0]
        if np.shape(target_area) != (n_cells,):
            raise ParameterError(f"target_area must have shape ({n_cells},), "
                                 f"got {np.shape(target_area)}")
        check_positive("target_area", np.asarray(target_area)[np.asarray(mesh.cell_alive)])
    state = init_state(mesh, params, target_area)
    dt = float(params.dt)
    frames, rows, divisions, t1 = [], [], [], []

    def record(state):
        m = _host(state.mesh)
        t = int(state.step) * dt
        frames.append(Frame(t, m, np.asarray(cell_areas(state.mesh))))
        rows.append(dict(t=t, cells=int(m.cell_alive.sum()), **side_counts(m),
                         t1_events=int(state.t1_events), divisions=int(state.divisions),
                         guarded=int(state.guarded), edge_merges=int(state.edge_merges)))

    starts = range(0, n_steps, chunk)
    done = 0
    if checkpoint is not None:
        checkpoint = Checkpoint(checkpoint, "jaxtissue.tissue.run_tissue", fingerprint(
            mesh, params, key, n_steps, chunk, max_divisions, grow, k_limit, cell_limit,
            target_area), checkpoint_every)
        saved, done = checkpoint.load(lambda n: _records_like(state, n))
        if saved is not None:
            state, frames, rows, divisions, t1 = _records_from(saved)
    if not done:
        record(state)
    for c in progress_bar(range(done, len(starts)), total=len(starts) - done, desc="tissue",
                          enabled=progress):
        start = starts[c]
        steps = min(chunk, n_steps - start)
        while True:
            new, rec = run_chunk(state, params, key, steps, max_divisions)
            grown = _grown(state, rec, grow, k_limit, cell_limit, max_divisions)
            if grown is None:
                break
            state = grown
        if check:
            _check_chunk(state, new, params, key, max_divisions)
        state = new
        div = rec.divisions
        for k, (mothers, daughters) in enumerate(zip(np.asarray(div.mother),
                                                     np.asarray(div.daughter))):
            for m_, d_ in zip(mothers[mothers >= 0], daughters[mothers >= 0]):
                divisions.append((start + k, int(m_), int(d_)))
        t1.append(np.asarray(rec.t1))
        record(state)
        if on_chunk is not None:
            on_chunk(state)
        if checkpoint is not None and checkpoint.due(c + 1, len(starts)):
            checkpoint.save(_records_tree(state, frames, rows, divisions, t1), c + 1, len(starts))
    topology = {name: np.array([r[name] for r in rows]) for name in _ROW_COLUMNS}
    return TissueRun(state, frames, topology, *_event_arrays(divisions, t1))


def _event_arrays(divisions, t1):
    """The (n, 3) division table and the T1 count of every step so far."""
    return (np.array(divisions, np.int64).reshape(-1, 3),
            np.concatenate(t1) if t1 else np.zeros(0, np.int32))


def _records_tree(state, frames, rows, divisions, t1):
    """A run's carry and records as one pytree of arrays (for its checkpoint)."""
    return (state, [(np.asarray(f.t, float), f.mesh, np.asarray(f.values)) for f in frames],
            {k: np.array([r[k] for r in rows], float if k == "t" else np.int64)
             for k in _ROW_COLUMNS}, *_event_arrays(divisions, t1))


def _records_like(state, chunks_done):
    """The structure of :func:`_records_tree` after ``chunks_done`` chunks (one frame each, and
    one at t = 0); shapes may differ from the saved ones (capacities grown on the way)."""
    values = np.zeros(state.target_area.shape, np.asarray(state.target_area).dtype)
    frames = [Frame(0.0, _host(state.mesh), values)] * (chunks_done + 1)
    return _records_tree(state, frames, [], [], [])


def _records_from(tree):
    state, frames, table, divisions, t1 = tree
    n = len(frames)
    rows = [{k: (float(table[k][i]) if k == "t" else int(table[k][i])) for k in _ROW_COLUMNS}
            for i in range(n)]
    return (state, [Frame(float(t), m, v) for t, m, v in frames], rows,
            [tuple(int(x) for x in d) for d in divisions], [t1] if t1.size else [])


def _check_chunk(before: TissueState, after: TissueState, params: TissueParams, key,
                 max_divisions: int) -> None:
    """Raise TissueError naming the first step between ``before`` (valid) and ``after`` after
    which the mesh is invalid; nothing when ``after`` is valid."""
    from .topology import check_topology

    try:
        check_topology(after.mesh)
        return
    except ParameterError as err:
        error = err
    # Steps are reproducible (fold_in(key, step)), so stepping again finds the same break.
    state = before
    while int(state.step) < int(after.step):
        state, _ = run_chunk(state, params, key, 1, max_divisions)
        try:
            check_topology(state.mesh)
        except ParameterError as err:
            error = err
            break
    step = int(state.step) - 1
    t = (step + 1) * float(params.dt)
    raise TissueError(f"the tissue broke in step {step} (t = {t:g}): {error}", step, t) from error


def _grown(state: TissueState, rec: StepRecord, grow: bool, k_limit: int,
           cell_limit: int | None, max_divisions: int) -> TissueState | None:
    """The state with the capacities a chunk ran out of, or None when nothing ran out."""
    t1_over = np.asarray(rec.t1_overflow)
    div = rec.divisions
    sides = bool(np.any(np.asarray(div.overflow_sides))) or bool(np.any(t1_over >= 0))
    slots = bool(np.any(np.asarray(div.overflow_cells) | np.asarray(div.overflow_vertices)))
    if not (sides or slots):
        return None
    k_max = state.mesh.k_max
    n_cells, n_verts = state.mesh.cell_sides.shape[0], state.mesh.vertices.shape[0]
    if sides:
        where = (f"cell {int(t1_over[t1_over >= 0][0])}" if np.any(t1_over >= 0)
                 else "a dividing cell or its neighbour")
        if not grow or k_max + 2 > k_limit:
            raise CapacityError(f"{where} needs more than k_max={k_max} sides; "
                                f"use a mesh with k_max >= {k_max + 1}")
        return grow_state(state, k_max=k_max + 2)
    # Doubling keeps the number of growths (each one a new compilation) logarithmic.
    extra = max(max_divisions, n_cells)
    if not grow or (cell_limit is not None and n_cells + extra > cell_limit):
        raise CapacityError(f"a dividing cell found no free slot: the cell capacity {n_cells} "
                            f"and vertex capacity {n_verts} are full; cells capacity needed "
                            f"> {n_cells} (and 2 vertex slots per division)")
    return grow_state(state, cells=n_cells + extra, vertices=n_verts + 2 * extra)
