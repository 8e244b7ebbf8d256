"""A mechanics-only tissue run: mechanics + T1 + proliferation, in jitted chunks from the host.

The jitted step is :func:`jaxtissue.tissue.tissue_step` (Eq. 2 and one T1 pass) followed, when
``params.division`` is on, by :func:`jaxtissue.tissue.proliferate` (growth of the reference
areas and division). :func:`run_chunk` scans it over a chunk of steps; :func:`run_tissue`
drives the chunks with :func:`jaxtissue.driver.run_chunks`: progress bar, overflow flags
(:func:`overflow`; :func:`grow` enlarges the arrays and the chunk is repeated from its start,
which gives the result of a run that had the capacity from the beginning), one recorded frame
per chunk, and the topology table of the ``tissue`` command. Its times follow
:mod:`jaxtissue.results`, and it returns a :class:`~jaxtissue.results.Result`.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, ArrayLike, Float, Int, PRNGKeyArray

from .. import devices as dv
from ..driver import Checkpoint, Overflow, run_chunks
from ..errors import CapacityError, ParameterError, TissueError
from ..io import fingerprint
from ..params import TissueParams
from ..results import NONFINITE, Result, Status, save_times
from ..validation import check_positive
from .geometry import cell_areas
from .mechanics import tissue_step
from .mesh import Mesh, grow_mesh
from .proliferation import Divisions, proliferate
from .render import Frame
from .topology import check_topology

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
               target_area: Float[ArrayLike, " C"] | None = None) -> TissueState:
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
    Batch over states or keys with ``vmap``. The numeric fields of ``params`` are arrays
    (:mod:`jaxtissue.params`), so a new value of one (``noise``, ``kappa``, ...) runs the
    compiled chunk again; only the static fields (``boundary``, ``division``, ``division_trigger``), the shapes
    and ``n_steps`` compile anew.
    """
    return _run_chunk(state, params, key, n_steps, max_divisions)


def _steps(state, params, key, n_steps, max_divisions):
    return jax.lax.scan(lambda s, _: step(s, params, key, max_divisions), state, None,
                        length=n_steps)


_run_chunk = eqx.filter_jit(_steps)


def side_counts(mesh: Mesh) -> dict[str, int]:
    """Alive cells by number of sides: the SIDE_COLUMNS counts (3..8 and more than 8)."""
    sides = np.asarray(mesh.cell_sides)[np.asarray(mesh.cell_alive)]
    counts = {f"sides_{n}": int(np.sum(sides == n)) for n in range(3, 9)}
    counts["sides_more"] = int(np.sum(sides > 8))
    return counts


class TissueRun(Result):
    """Result of :func:`run_tissue` (host arrays but ``state``).

    Attributes:
        ts: (F,) float, the times of the frames: 0, ``save_every``, 2 ``save_every``, ... and
            ``t1``.
        frames: the F recorded :class:`~jaxtissue.tissue.render.Frame` s, coloured by cell
            area.
        topology: columns ``t, cells, sides_3 .. sides_8, sides_more, t1_events, divisions,
            guarded, edge_merges`` (the last four cumulative; ``guarded``: vertex
            displacements reduced by the step guard; ``edge_merges``: short boundary edges
            merged), one row per frame.
        divisions: (n, 3) int array of every division: step index, mother slot, daughter slot.
        t1_per_step: (t1 / dt,) int array of T1 transitions per step.
        state: the final :class:`TissueState`.
        status: the first frame with a vertex position that is not finite, and a cell of that
            vertex (:class:`~jaxtissue.results.Status`); success otherwise.
    """

    ts: np.ndarray
    frames: list[Frame]
    topology: dict[str, np.ndarray]
    divisions: np.ndarray
    t1_per_step: np.ndarray
    state: TissueState
    status: Status


def _host(tree):
    return jax.tree.map(np.asarray, tree)


# Steps between two frames when save_every is not given.
SAVE_EVERY_STEPS = 100


def run_tissue(mesh: Mesh, params: TissueParams, key: PRNGKeyArray, *, t1: float,
               save_every: float | None = None, max_divisions: int = 8, grow: bool = True,
               k_limit: int = 32, cell_limit: int | None = None,
               target_area: Float[ArrayLike, " C"] | None = None,
               on_chunk: Callable[[TissueState], None] | None = None,
               progress: bool | None = None, checkpoint: Any = None,
               checkpoint_every: float = 60.0, check: bool = True,
               devices: int | None = None) -> TissueRun:
    """Run from t = 0 to ``t1`` in steps of ``params.dt``, in jitted chunks of
    ``save_every / dt`` steps (default ``save_every``: 100 dt).

    ``t1`` and ``save_every`` are multiples of ``params.dt`` (:mod:`jaxtissue.results`);
    ``t1`` need not be a multiple of ``save_every``: the last chunk is then shorter.

    Between chunks the host checks the overflow flags. A T1 or a division that needs a
    longer ring grows K_max by 2 (up to ``k_limit``); a division without a free cell or vertex
    slot doubles the cell slots (at least ``max_divisions`` more, and two vertex slots per new
    cell slot; up to ``cell_limit`` cells when given); then the chunk is repeated from its
    start. With
    ``grow=False``, or past a limit, a CapacityError names what ran out and the size needed.
    A frame (coloured by cell area) and a row of the topology table are recorded at t = 0 and
    after every chunk (``ts``: 0, ``save_every``, ... and ``t1``); ``on_chunk(state)`` is
    called after every chunk (``state.mesh`` is the mesh). ``target_area`` (C,): the initial
    reference area of each cell slot (default S0).
    Same key, same result, whatever ``save_every`` is.

    ``check`` (default True): after every chunk the mesh is validated
    (:func:`jaxtissue.tissue.check_topology`: no inverted or non-simple cell, consistent
    edges and neighbours, V - E + F); when that fails, the chunk is re-run one step at a time
    to find the first step that broke the mesh, and a TissueError names it and the cell.
    With ``check=False`` a run goes on past such a step; ``status`` reports the first frame
    with a vertex position that is not finite.

    ``checkpoint``: optional ``.npz`` file of the run so far (state, frames, table, divisions,
    T1 counts), written every ``checkpoint_every`` seconds of wall clock and after the last
    chunk (:class:`jaxtissue.driver.Checkpoint`). A call that finds the checkpoint of the same
    run (mesh, parameters, key, ``t1``, ``save_every`` and limits) resumes from it and returns
    exactly the uninterrupted result; ``on_chunk`` is then called for the remaining chunks only.

    ``devices``: the cell and vertex axes are split over this many of the local devices (None:
    all of them; :func:`jaxtissue.devices.shard_cells`); the same run to rounding.
    """
    dt = float(params.dt)
    every = SAVE_EVERY_STEPS * dt if save_every is None else save_every
    times, t1 = save_times(0.0, t1=t1, save_every=every, step=dt, partial=True)
    n_steps, chunk = int(round(t1 / dt)), int(round(float(every) / dt))
    if target_area is not None:
        n_cells = mesh.cell_alive.shape[0]
        if np.shape(target_area) != (n_cells,):
            raise ParameterError(f"target_area must have shape ({n_cells},), "
                                 f"got {np.shape(target_area)}")
        check_positive("target_area", np.asarray(target_area)[np.asarray(mesh.cell_alive)])
    state = init_state(mesh, params, target_area)
    frames, rows, divisions, t1_counts = [], [], [], []

    def record_frame(state):
        m = _host(state.mesh)
        t = int(state.step) * dt
        frames.append(Frame(t, m, np.asarray(cell_areas(state.mesh))))
        rows.append(dict(t=t, cells=int(m.cell_alive.sum()), **side_counts(m),
                         t1_events=int(state.t1_events), divisions=int(state.divisions),
                         guarded=int(state.guarded), edge_merges=int(state.edge_merges)))

    def advance(s, c):
        return run_chunk(s, params, key, min(chunk, n_steps - c * chunk), max_divisions)

    def record(start, new, rec, c):
        if check:
            _check_chunk(start, new, params, key, max_divisions)
        div = rec.divisions
        for k, (mothers, daughters) in enumerate(zip(np.asarray(div.mother),
                                                     np.asarray(div.daughter))):
            for m_, d_ in zip(mothers[mothers >= 0], daughters[mothers >= 0]):
                divisions.append((c * chunk + k, int(m_), int(d_)))
        t1_counts.append(np.asarray(rec.t1))
        record_frame(new)
        if on_chunk is not None:
            on_chunk(new)

    def restore(tree):
        s, *records = _records_from(tree)
        for kept, saved in zip((frames, rows, divisions, t1_counts), records):
            kept[:] = saved
        return s

    ckpt = None
    if checkpoint is not None:
        ckpt = Checkpoint(checkpoint, "jaxtissue.tissue.run_tissue", fingerprint(
            mesh, params, key, n_steps, chunk, max_divisions, grow, k_limit, cell_limit,
            target_area), checkpoint_every)
    record_frame(state)         # t = 0; a resumed run restores its own
    split = dv.split_mesh(devices)

    def place(s):
        return dv.shard_cells(s, split, s.mesh.slots)

    state = run_chunks(
        state, len(times) - 1, advance,
        overflow=lambda s, rec: overflow(s, rec, max_divisions),
        grow=(lambda s, full: _grow(s, full, k_limit=k_limit, cell_limit=cell_limit))
        if grow else None,
        record=record, checkpoint=ckpt,
        snapshot=lambda s: _records_tree(s, frames, rows, divisions, t1_counts),
        restore=restore,
        like=lambda n: _records_like(state, n), place=place, desc="tissue", progress=progress)
    topology = {name: np.array([r[name] for r in rows]) for name in _ROW_COLUMNS}
    return TissueRun(np.array([f.t for f in frames]), frames, topology,
                     *_event_arrays(divisions, t1_counts), state, _status(frames))


def _status(frames: list[Frame]) -> Status:
    """The first frame with an alive vertex that is not finite, and the first alive cell that
    has it in its ring (-1 when none has it), or success."""
    for f in frames:
        m = f.mesh
        bad = np.asarray(m.vertex_alive) & ~np.all(np.isfinite(np.asarray(m.vertices)), axis=1)
        if bad.any():
            ring = np.asarray(m.cell_vertices)
            used = np.arange(ring.shape[1]) < np.asarray(m.cell_sides)[:, None]
            cells = np.asarray(m.cell_alive) & (used & bad[ring]).any(axis=1)
            cell = int(np.argmax(cells)) if cells.any() else -1
            return Status(jnp.asarray(NONFINITE, jnp.int32),
                          jnp.asarray(f.t, jnp.result_type(float)), jnp.asarray(cell, jnp.int32))
    return Status.success()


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


# The tissue's own buffers, which a chunk may find full.
BUFFERS = ("k_max", "cells")


def overflow(state: TissueState, rec: StepRecord, max_divisions: int) -> Overflow | None:
    """The first buffer a chunk found full (``rec``: its stacked step records, ``state``: its
    result), or None: ``"k_max"`` when a T1 or a division needed a longer vertex ring,
    ``"cells"`` when a division found no free cell or vertex slot (room for ``max_divisions``
    more is needed: one step's worth)."""
    t1_over = np.asarray(rec.t1_overflow)
    div = rec.divisions
    if np.any(t1_over >= 0) or np.any(np.asarray(div.overflow_sides)):
        where = (f"cell {int(t1_over[t1_over >= 0][0])}" if np.any(t1_over >= 0)
                 else "a dividing cell or its neighbour")
        k_max = state.mesh.k_max
        return Overflow("k_max", k_max + 1, where, k_max)
    if np.any(np.asarray(div.overflow_cells) | np.asarray(div.overflow_vertices)):
        n_cells = state.mesh.cell_sides.shape[0]
        return Overflow("cells", n_cells + max_divisions, "a dividing cell", n_cells)
    return None


def grow(state: TissueState, full: Overflow, *, k_limit: int | None = None,
         cell_limit: int | None = None) -> TissueState:
    """The state with room for ``full`` (host call), or a CapacityError past a limit.

    ``"k_max"`` lengthens the vertex rings by 2 (at least to ``full.needed``; up to
    ``k_limit``); ``"cells"`` at least doubles the cell slots (so a run grows a logarithmic
    number of times, each a new compilation), with two vertex slots per new cell slot (up to
    ``cell_limit`` cells). The grown run equals one that had the room from the start.
    """
    mesh = state.mesh
    if full.buffer == "k_max":
        k_max = max(mesh.k_max + 2, full.needed)
        if k_limit is not None and k_max > k_limit:
            raise CapacityError(f"{full}; k_max is limited to {k_limit}: use a mesh with "
                                f"k_max >= {full.needed}")
        return grow_state(state, k_max=k_max)
    if full.buffer == "cells":
        n_cells, n_verts = mesh.cell_sides.shape[0], mesh.vertices.shape[0]
        cells = max(2 * n_cells, full.needed)
        if cell_limit is not None and cells > cell_limit:
            raise CapacityError(f"{full}; the cells are limited to {cell_limit}")
        return grow_state(state, cells=cells, vertices=n_verts + 2 * (cells - n_cells))
    raise ParameterError(f"a tissue state has no {full.buffer!r} buffer (it has "
                         f"{', '.join(BUFFERS)})")


_grow = grow    # run_tissue's flag of the same name hides it there
