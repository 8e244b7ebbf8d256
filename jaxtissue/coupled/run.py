"""The host driver of a coupled run: chunks between frames, growth, frames, checkpoints.

Each chunk is one jitted call over several frames: a scan over the frames of a scan over the
steps between two frames, which also computes each frame's arrays and its cheap check (no
inverted cell), so the host pays one dispatch, one copy of the state and one transfer per
chunk rather than per frame. :func:`jaxtissue.driver.run_chunks` runs the chunks, grows what
a chunk found full (event queues, cell and vertex slots, ring length) and repeats that chunk,
and checks every frame: a broken mesh, a negative count or a non-finite value stops the run
with an error that names the time.
"""

from __future__ import annotations

from typing import Any


import equinox as eqx
import jax
import jax.extend.core
import jax.numpy as jnp
import numpy as np

from .. import devices as dv
from ..driver import Checkpoint, Overflow, run_chunks
from ..errors import ParameterError, SolverError, TissueError
from ..frames import Frames
from ..io import fingerprint
from ..params import KineticParams, TissueParams
from ..results import Result, Status, save_times
from ..tissue.geometry import cell_areas, cell_centroids, self_intersecting
from ..tissue import run as tissue_run
from ..tissue.topology import check_topology
from .engines import Engine, engine_type
from .step import CoupledModel, CoupledState, Coupling, init_state, steps


class CoupledRun(Result):
    """Result of :func:`run_coupled`.

    Attributes:
        ts: (F,) the frames' times: t = 0 and every ``save_every`` up to ``t1``.
        frames: the :class:`~jaxtissue.frames.Frames`, one stacked array per field (per cell
            slot ``alive, mother, centroid, area, sides``; the kinetics, ``x, theta``
            (deterministic) or ``counts`` and ``x`` = X / omega (stochastic); the mesh; the
            counters), with ``.to_xarray()``.
        events: (F,) SSA events per frame interval, summed over cells (stochastic; zeros
            else).
        state: the final :class:`~jaxtissue.coupled.CoupledState`.
        status: a :class:`~jaxtissue.results.Status`: with ``check=True`` a non-finite value
            stops the run with an error, so a returned run succeeded; with ``check=False`` the
            first frame time with a non-finite concentration or vertex of a live cell, and the
            cell.
    """

    ts: np.ndarray
    frames: Frames
    events: np.ndarray
    state: CoupledState
    status: Status

    @property
    def species(self) -> tuple[str, ...]:
        """Names of the ``counts`` columns (stochastic), else ()."""
        return self.frames.species


def _status(frames: Frames) -> Status:
    """The first frame with a non-finite concentration or vertex among the live cells."""
    x = np.where(frames.alive, frames.x, 0.0)
    corners = np.take_along_axis(frames.vertices[:, :, 0], np.maximum(frames.rings, 0)
                                 .reshape(len(frames), -1), axis=1).reshape(frames.rings.shape)
    ring = np.arange(frames.rings.shape[-1]) < frames.sides[..., None]
    corners = np.where(frames.alive[..., None] & ring, corners, 0.0)
    return Status.of_values(frames.t, x, corners)


@eqx.filter_jit
def _frame_arrays(state: CoupledState, engine: Engine) -> dict:
    """A frame's arrays on the device, in one call (eager geometry would dispatch many small
    kernels per frame)."""
    mesh = state.tissue.mesh
    out = dict(alive=mesh.cell_alive, mother=state.mother, centroid=cell_centroids(mesh),
               area=cell_areas(mesh), sides=mesh.cell_sides, vertices=mesh.vertices,
               vertex_alive=mesh.vertex_alive, rings=mesh.cell_vertices,
               t1_events=state.tissue.t1_events, divisions=state.tissue.divisions,
               T_drift=state.drift, step=state.tissue.step,
               reference_area=state.tissue.target_area)
    # The cheap part of the mesh check, on every frame: no alive cell inverted or crossed.
    broken = mesh.cell_alive & ((out["area"] <= 0) | self_intersecting(mesh))
    out["broken"] = jnp.where(broken.any(), jnp.argmax(broken), -1)
    out["negative"] = state.negative
    out.update(engine.fields(state.kinetics))
    return out


@eqx.filter_jit
def _frames_chunk(model, state, key, n, most, per_frame):
    """``n`` frames of ``per_frame`` steps in one call, ``n <= most`` (``most`` static, ``n``
    an argument: the host sizes the call by its wall time without compiling again): the final
    state, the step records (most, per_frame, ...) and the frames' arrays (most, ...), of
    which the first ``n`` are the run's (the others are zeros)."""
    def traced(s):
        s, rec = steps(model, s, key, per_frame)
        return s, (rec, _frame_arrays(s, model.engine))

    # Traced once: the padding frames need the shapes of a frame's outputs, and taking them
    # from a second trace (eval_shape) would trace the whole coupled step twice per compile.
    jaxpr, shapes = jax.make_jaxpr(traced, return_shape=True)(state)
    out_tree = jax.tree.structure(shapes)
    evaluate = jax.extend.core.jaxpr_as_fun(jaxpr)

    def run(s):
        return jax.tree.unflatten(out_tree, evaluate(*jax.tree.leaves(s)))

    unused = jax.tree.map(lambda a: jnp.zeros(a.shape, a.dtype), shapes[1])

    def frame(s, i):
        return jax.lax.cond(i < n, run, lambda s: (s, unused), s)

    state, (recs, frames) = jax.lax.scan(frame, state, jnp.arange(most))
    return state, recs, frames


def _frame(state: CoupledState, model: CoupledModel) -> dict:
    """What a frame keeps of the state (host arrays; see :func:`_host_frame`)."""
    return _host_frame(jax.device_get(_frame_arrays(state, model.engine)), model)


def _host_frame(out: dict, model: CoupledModel) -> dict:
    """A frame from the host copy of its arrays: its time, and x (X / omega_i for stochastic
    runs, with omega_i = omega S_i / S0 under ``volume="area"`` with division) and the total
    T from the engine."""
    out["t"] = np.asarray(int(out["step"]) * float(model.tissue.dt))
    out.update(model.engine.host_fields(model, out))
    return out


def _overflow(new: CoupledState, rec, model: CoupledModel) -> Overflow | None:
    """The first buffer a chunk found full, or None."""
    full = tissue_run.overflow(new.tissue, rec, model.coupling.max_divisions)
    return full if full is not None else model.engine.overflow(new.kinetics)


def _grow(state: CoupledState, full: Overflow, engine: Engine, k_limit: int | None
          ) -> CoupledState:
    """The state with room for ``full`` (host): each part grows its own buffer, and new cell
    slots get as many kinetic cells (DDE) or lanes (SSA). The slow-scale tables live in the
    model (:meth:`CoupledModel.with_tables`), not in the state."""
    if full.buffer == "table":
        return state
    if full.buffer not in tissue_run.BUFFERS:
        return eqx.tree_at(lambda s: s.kinetics, state, engine.grow(state.kinetics, full))
    tissue = tissue_run.grow(state.tissue, full, k_limit=k_limit)
    if full.buffer == "k_max":
        return eqx.tree_at(lambda s: s.tissue, state, tissue)
    cells = tissue.mesh.cell_sides.shape[0]
    extra = cells - state.tissue.mesh.cell_sides.shape[0]
    kinetics = engine.grow_cells(state.kinetics, cells)
    mother = jnp.pad(state.mother, (0, extra), constant_values=-1)
    return CoupledState(tissue, kinetics, mother, state.drift, state.negative)


def check_frame(frame: dict, state: CoupledState | None = None) -> None:
    """Stop a run that went wrong, naming the time: a negative count, a non-finite
    concentration, an inverted or self-intersecting cell and, given the ``state`` of the frame,
    any fault that :func:`~jaxtissue.tissue.check_topology` finds (a host check, ~20 ms at
    1560 cells)."""
    t = float(frame["t"])
    if bool(frame["negative"]):
        raise ParameterError(f"a T count went negative in the transport before t = {t:g}: the "
                             "step dt * alpha * L is too large; lower alpha or dt")
    alive = frame["alive"]
    bad = np.flatnonzero(alive & ~np.isfinite(frame["x"]))
    if bad.size:
        raise SolverError(f"x became non-finite in cell {int(bad[0])} before t = {t:g}: the "
                          "kinetic step is unstable; lower the kinetic dt or use method=rk4",
                          t, int(bad[0]))
    if int(frame["broken"]) >= 0:
        raise TissueError(f"the tissue broke before t = {t:g}: cell {int(frame['broken'])} is "
                          "inverted or self-intersecting", int(frame["step"]), t)
    if state is not None:
        try:
            check_topology(state.tissue.mesh)
        except ParameterError as err:
            raise TissueError(f"the tissue broke before t = {t:g}: {err}", int(frame["step"]),
                              t) from err


def run_coupled(mesh, kinetic: KineticParams, tissue: TissueParams, coupling: Coupling,
                key, *, t1: float, save_every: float = 1.0, grow: bool = True,
                k_limit: int = 32, cycle=None, network=None, queue_capacity: int = 64,
                progress: bool | None = None,
                checkpoint: Any = None, checkpoint_every: float = 60.0,
                check: bool = True, full_check_every: int = 10,
                max_frames_per_chunk: int = 10, devices: int | None = None) -> CoupledRun:
    """Run the coupled tissue from the random-phase start to ``t1`` with a frame every
    ``save_every`` time units (a multiple of the mechanics step ``tissue.dt``; the time
    arguments follow :mod:`jaxtissue.results`).

    ``key`` determines the run: the start, the lanes' random streams, the random force and the
    divisions. Same key, same run; growth of a buffer and resuming from ``checkpoint`` (an
    ``.npz`` file written every ``checkpoint_every`` s and at the end) do not change it.
    ``check``: after every frame, stop with an error on an inverted or self-intersecting cell,
    a negative count or a non-finite value, and every ``full_check_every`` frames (at the end
    of the chunk that holds such a frame) and at the end on anything
    :func:`~jaxtissue.tissue.check_topology` finds. ``max_frames_per_chunk``: frames per jitted
    call, at most; the driver sizes each call to about a second of wall clock, so that SIGINT
    or SIGTERM stops the run within about that (:func:`jaxtissue.driver.run_chunks`: the
    checkpoint is written and :class:`~jaxtissue.errors.Interrupted` raised). Speed only: the
    run does not depend on it. ``network``: the
    stochastic kinetics' network of one cell (default the auto-repressor of ``kinetic``, or
    its slow-scale network; another one must keep the species and their order, e.g. the same
    reactions with other rates). ``queue_capacity``: the SSA queues' start size (at least what
    the start's pending productions need; full queues grow). ``devices``: the cell and vertex
    axes are split over this many of the local devices (None: all of them;
    :func:`jaxtissue.devices.shard_cells`); the same run to rounding.
    """
    dt = float(tissue.dt)
    ts, t1 = save_times(0.0, t1=t1, save_every=save_every, step=dt)
    per_frame = int(round(save_every / dt))
    n_frames = ts.size - 1
    if not (isinstance(key, jax.Array) and key.shape == ()
            and jax.dtypes.issubdtype(key.dtype, jax.dtypes.prng_key)):
        raise ParameterError(f"key must be a jax.random key (e.g. jax.random.key(0)), got "
                             f"{key!r}")
    engine = engine_type(coupling)
    engine.check_run(mesh, kinetic, tissue)
    k_start, k_run = jax.random.split(key)
    state = init_state(mesh, kinetic, tissue, coupling, k_start, cycle=cycle,
                       queue_capacity=queue_capacity)
    model = CoupledModel.build(kinetic, tissue, coupling, network=network,
                               y_max=engine.start_tables(kinetic, state.kinetics))
    # The key of the fast species drawn for a slow-scale frame.
    frame_key = jax.random.fold_in(k_run, 2)
    most = max(1, min(int(max_frames_per_chunk), n_frames))

    def frame_of(f):
        """The recorded frame of a frame's host arrays, and its lanes' event counters (every
        frame, the one at t = 0 too, has the same fields: a checkpoint's structure is the
        frames')."""
        lane_events = f.pop("lane_events", np.zeros(0)).astype(np.int64)
        return model.engine.complete_frame(model, _host_frame(f, model), frame_key), lane_events

    frames = [frame_of(jax.device_get(_frame_arrays(state, model.engine)))[0]]
    events = [0]

    def advance(s, c, k):
        new, recs, arrays = _frames_chunk(model, s, k_run, jnp.int32(k), most, per_frame)
        # Only the first k frames of the call are the run's (the rest are its padding).
        return new, jax.tree.map(lambda a: a[:k], jax.device_get((recs, arrays)))

    def grow_run(s, full):
        nonlocal model
        if full.buffer == "table":
            model = model.with_tables(max(2 * model.engine.tables, full.needed))
        return _grow(s, full, model.engine, k_limit)

    def record(start, s, out, c, k):
        arrays = out[1]
        before = model.engine.lane_events(start.kinetics)
        for i in range(k):
            frame, now = frame_of({name: v[i] for name, v in arrays.items()})
            frames.append(frame)
            if check:
                check_frame(frame)
            before = np.pad(before, (0, now.size - before.size))
            # Lane counters wrap at 2^32; a daughter's counter restarts at 0 from a dead lane's 0.
            events.append(int(((now - before) % 2 ** 32).sum()))
            before = now
        if check and ((c + k) // full_check_every > c // full_check_every
                      or c + k == n_frames):
            check_frame(frames[-1], s)

    ckpt = None
    if checkpoint is not None:
        ckpt = Checkpoint(checkpoint, "jaxtissue.coupled.run_coupled", fingerprint(
            mesh, kinetic, tissue, coupling, key, t1, save_every, grow, k_limit,
            None if cycle is None else tuple(cycle), network), checkpoint_every)

    # The slow-scale tables' size is part of the carry: a resumed run needs the tables it
    # had grown to (the fast law drawn for a frame depends on their size).
    def snapshot(s):
        return (s, frames, np.array(events, np.int64), np.int64(model.engine.tables))

    def restore(tree):
        nonlocal model
        s, saved, ev, y_max = tree
        frames[:] = [dict(f) for f in saved]
        events[:] = [int(e) for e in ev]
        if int(y_max):
            model = model.with_tables(int(y_max))
        return s

    def like(done):
        return (state, [frames[0]] * (done + 1), np.zeros(done + 1, np.int64), np.int64(0))

    split = dv.split_mesh(devices)

    def place(s):
        return dv.shard_cells(s, split, s.tissue.mesh.slots)

    state = run_chunks(state, n_frames, advance,
                       overflow=lambda s, out: _overflow(s, out[0], model),
                       grow=grow_run if grow else None,
                       record=record, checkpoint=ckpt, snapshot=snapshot, restore=restore,
                       like=like, place=place, batch=most, desc="run", unit="frame",
                       progress=progress)
    stacked = Frames.stack(frames, model.engine.species)
    return CoupledRun(stacked.t, stacked, np.array(events, np.int64), state, _status(stacked))
