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

from typing import Any, NamedTuple

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from .. import dde, ssa
from .. import devices as dv
from ..driver import Checkpoint, Overflow, run_chunks
from ..errors import ParameterError, SolverError, TissueError
from ..io import fingerprint
from ..params import KineticParams, TissueParams
from ..tissue.geometry import cell_areas, cell_centroids, self_intersecting
from ..tissue import run as tissue_run
from ..tissue.topology import check_topology
from ..ssa.network import AUTOREPRESSOR_SPECIES
from ..ssa.slow_scale import default_y_max
from .step import Coupling, CoupledState, init_state, network_of, sharing_of, steps
from .transport import check_transport_step


class CoupledRun(NamedTuple):
    """Result of :func:`run_coupled`.

    Attributes:
        state: the final :class:`~jaxtissue.coupled.CoupledState`.
        frames: one dict per frame (t = 0 and every ``frame_every``) of host arrays: ``t``;
            per cell slot ``alive, mother, centroid (C, 2), area, sides`` and the kinetics,
            ``x, theta`` (deterministic) or ``counts`` (C, S) and ``x`` = X / omega
            (stochastic); the mesh, ``vertices`` (V, 2), ``vertex_alive``, ``rings`` (C, K);
            and the counters ``T_total``, ``T_drift``, ``t1_events``, ``divisions``.
        species: names of the ``counts`` columns (stochastic), else ().
        events: SSA events per frame interval, summed over cells (stochastic; zeros else).
    """

    state: CoupledState
    frames: list[dict[str, Any]]
    species: tuple[str, ...]
    events: np.ndarray


@eqx.filter_jit
def _frame_arrays(state: CoupledState, deterministic: bool) -> dict:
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
    if deterministic:
        out.update(x=state.kinetics.y[0], theta=state.kinetics.y[1])
    else:
        out.update(counts=state.kinetics.counts, lane_events=state.kinetics.events)
    return out


@eqx.filter_jit
def _frames_chunk(state, kinetic, tissue, coupling, network, key, n, most, per_frame, n_sub,
                  sharing):
    """``n`` frames of ``per_frame`` steps in one call, ``n <= most`` (``most`` static, ``n``
    an argument: the host sizes the call by its wall time without compiling again): the final
    state, the step records (most, per_frame, ...) and the frames' arrays (most, ...), of
    which the first ``n`` are the run's (the others are zeros)."""
    deterministic = coupling.kinetics == "deterministic"

    def run(s):
        s, rec = steps(s, kinetic, tissue, coupling, network, key, per_frame, n_sub, sharing)
        return s, (rec, _frame_arrays(s, deterministic))

    unused = jax.tree.map(lambda a: jnp.zeros(a.shape, a.dtype), jax.eval_shape(run, state)[1])

    def frame(s, i):
        return jax.lax.cond(i < n, run, lambda s: (s, unused), s)

    state, (recs, frames) = jax.lax.scan(frame, state, jnp.arange(most))
    return state, recs, frames


def _frame(state: CoupledState, kinetic: KineticParams, tissue: TissueParams,
           coupling: Coupling, dt: float) -> dict:
    """What a frame keeps of the state (host arrays); x is X / omega_i for stochastic runs,
    with omega_i = omega S_i / S0 under ``volume="area"`` with division."""
    return _host_frame(jax.device_get(_frame_arrays(state, coupling.kinetics == "deterministic")),
                       kinetic, tissue, coupling, dt)


def _host_frame(out: dict, kinetic: KineticParams, tissue: TissueParams, coupling: Coupling,
                dt: float) -> dict:
    """A frame from the host copy of its arrays (see :func:`_frame`)."""
    out["t"] = np.asarray(int(out["step"]) * dt)
    alive = out["alive"]
    if coupling.kinetics == "deterministic":
        out["T_total"] = np.asarray(float(kinetic.omega) * out["theta"][alive].sum())
    else:
        counts = out["counts"]
        omega = float(kinetic.omega)
        if coupling.volume == "area" and tissue.division:
            omega = omega * np.where(alive, out["reference_area"], 1.0) / float(tissue.S0)
        iT = 1 if coupling.slow_scale else AUTOREPRESSOR_SPECIES.index("T")
        out.update(x=counts[:, 0] / omega, T_total=np.asarray(counts[:, iT].sum()))
    return out


def _overflow(new: CoupledState, rec, coupling: Coupling, network) -> Overflow | None:
    """The first buffer a chunk found full, or None."""
    full = tissue_run.overflow(new.tissue, rec, coupling.max_divisions)
    if full is not None:
        return full
    if coupling.slow_scale:
        over = np.asarray(new.kinetics.counts[:, 2])
        if over.any():
            return Overflow("table", int(np.asarray(new.kinetics.counts[:, 0]).max()) + 1,
                            f"cell {int(np.argmax(over))}")
    if coupling.kinetics == "stochastic":
        return ssa.overflow(network, new.kinetics)
    return None


def _grow(state: CoupledState, full: Overflow, coupling: Coupling, k_limit: int
          ) -> CoupledState:
    """The state with room for ``full`` (host): each engine grows its own buffer, and new cell
    slots get as many kinetic cells (DDE) or lanes (SSA)."""
    if full.buffer == "table":
        return state                # the tables live in the network: see run_coupled
    if full.buffer == "queue":
        return eqx.tree_at(lambda s: s.kinetics, state, ssa.grow(state.kinetics, full))
    tissue = tissue_run.grow(state.tissue, full, k_limit=k_limit)
    if full.buffer == "k_max":
        return eqx.tree_at(lambda s: s.tissue, state, tissue)
    cells = tissue.mesh.cell_sides.shape[0]
    extra = cells - state.tissue.mesh.cell_sides.shape[0]
    if coupling.kinetics == "deterministic":
        kinetics = dde.grow(state.kinetics, Overflow("cells", cells))
    else:
        kinetics = ssa.grow(state.kinetics, Overflow("lanes", cells))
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
                key, t1: float, *, frame_every: float = 1.0, grow: bool = True,
                k_limit: int = 32, cycle=None, network=None, queue_capacity: int = 64,
                progress: bool | None = None,
                checkpoint: Any = None, checkpoint_every: float = 60.0,
                check: bool = True, full_check_every: int = 10,
                max_frames_per_chunk: int = 10, devices: int | None = None) -> CoupledRun:
    """Run the coupled tissue from the random-phase start to ``t1`` with a frame every
    ``frame_every`` time units (a multiple of the mechanics step ``tissue.dt``).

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
    per_frame = int(round(frame_every / dt))
    if per_frame < 1 or abs(per_frame * dt - frame_every) > 1e-9 * frame_every:
        raise ParameterError(f"frame_every must be a positive multiple of the mechanics step "
                             f"{dt:g}, got {frame_every!r}")
    n_frames = int(round(t1 / frame_every))
    if n_frames < 1 or abs(n_frames * frame_every - t1) > 1e-9 * t1:
        raise ParameterError(f"t1 must be a positive multiple of frame_every={frame_every:g}, "
                             f"got {t1!r}")
    if not (isinstance(key, jax.Array) and key.shape == ()
            and jax.dtypes.issubdtype(key.dtype, jax.dtypes.prng_key)):
        raise ParameterError(f"key must be a jax.random key (e.g. jax.random.key(0)), got "
                             f"{key!r}")
    if coupling.kinetics == "stochastic":
        check_transport_step(mesh, kinetic.alpha, dt)
    k_start, k_run = jax.random.split(key)
    state = init_state(mesh, kinetic, tissue, coupling, k_start, cycle=cycle,
                       queue_capacity=queue_capacity)
    slow = {}
    if coupling.slow_scale:
        slow["y_max"] = default_y_max(kinetic, np.asarray(state.kinetics.counts[:, 0]))
        slow["key"] = jax.random.fold_in(k_run, 2)
    if network is None:
        network = network_of(kinetic, coupling, slow.get("y_max"))
    net = {"network": network, "sharing": sharing_of(kinetic, tissue, coupling,
                                                     slow.get("y_max"))}
    most = max(1, min(int(max_frames_per_chunk), n_frames))
    n_sub = coupling.substeps(tissue)

    def frame_of(f):
        """The recorded frame of a frame's host arrays, and its lanes' event counters (every
        frame, the one at t = 0 too, has the same fields: a checkpoint's structure is the
        frames')."""
        lane_events = f.pop("lane_events", np.zeros(0)).astype(np.int64)
        f = _host_frame(f, kinetic, tissue, coupling, dt)
        return (_full_counts(f, kinetic, slow) if coupling.slow_scale else f), lane_events

    frames = [frame_of(jax.device_get(_frame_arrays(state,
                                                    coupling.kinetics == "deterministic")))[0]]
    events = [0]

    def advance(s, c, k):
        new, recs, arrays = _frames_chunk(s, kinetic, tissue, coupling, net["network"],
                                          k_run, jnp.int32(k), most, per_frame, n_sub,
                                          net["sharing"])
        # Only the first k frames of the call are the run's (the rest are its padding).
        return new, jax.tree.map(lambda a: a[:k], jax.device_get((recs, arrays)))

    def tables(y_max):
        slow["y_max"] = y_max
        net["network"] = network_of(kinetic, coupling, y_max)
        net["sharing"] = sharing_of(kinetic, tissue, coupling, y_max)

    def grow_run(s, full):
        if full.buffer == "table":
            tables(max(2 * slow["y_max"], full.needed))
        return _grow(s, full, coupling, k_limit)

    def record(start, s, out, c, k):
        arrays = out[1]
        before = _lane_events(start, coupling)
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
            mesh, kinetic, tissue, coupling, key, t1, frame_every, grow, k_limit,
            None if cycle is None else tuple(cycle), network), checkpoint_every)

    # The slow-scale tables' size is part of the carry: a resumed run needs the tables it
    # had grown to (the fast law drawn for a frame depends on their size).
    def snapshot(s):
        return (s, frames, np.array(events, np.int64), np.int64(slow.get("y_max", 0)))

    def restore(tree):
        s, saved, ev, y_max = tree
        frames[:] = [dict(f) for f in saved]
        events[:] = [int(e) for e in ev]
        if coupling.slow_scale:
            tables(int(y_max))
        return s

    def like(done):
        return (state, [frames[0]] * (done + 1), np.zeros(done + 1, np.int64), np.int64(0))

    split = dv.split_mesh(devices)

    def place(s):
        return dv.shard_cells(s, split, s.tissue.mesh.slots)

    state = run_chunks(state, n_frames, advance,
                       overflow=lambda s, out: _overflow(s, out[0], coupling, net["network"]),
                       grow=grow_run if grow else None,
                       record=record, checkpoint=ckpt, snapshot=snapshot, restore=restore,
                       like=like, place=place, batch=most, desc="run", unit="frame",
                       progress=progress)
    species = () if network is None else (
        AUTOREPRESSOR_SPECIES if coupling.slow_scale else tuple(network.species))
    return CoupledRun(state, frames, species, np.array(events, np.int64))


def _full_counts(frame: dict, kinetic: KineticParams, slow: dict) -> dict:
    """A slow-scale frame with every species: X, XD, D1, D1T drawn from the fast law given Y
    (the key of a frame is fold_in of the run's by its step, so a resume draws the same)."""
    from ..ssa.slow_scale import fast_law, full_counts, law_params, sample_fast_state

    if slow.get("law_y_max") != slow["y_max"]:
        slow["law"] = fast_law(law_params(kinetic, True), slow["y_max"])
        slow["law_y_max"] = slow["y_max"]
    Y, T = frame["counts"][:, 0], frame["counts"][:, 1]
    fast = sample_fast_state(slow["law"], jnp.asarray(Y),
                             jax.random.fold_in(slow["key"], int(frame["step"])))
    counts = full_counts(int(np.asarray(kinetic.N)), Y, T, fast) * frame["alive"][:, None]
    out = dict(frame, counts=counts, Y=Y)
    out["x"] = counts[:, 0] / float(kinetic.omega)
    return out


def _lane_events(state: CoupledState, coupling: Coupling) -> np.ndarray:
    """Each lane's event counter (stochastic), or an empty array."""
    if coupling.kinetics != "stochastic":
        return np.zeros(0, np.int64)
    return np.asarray(state.kinetics.events).astype(np.int64)
