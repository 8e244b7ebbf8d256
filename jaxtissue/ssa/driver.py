"""Chunked host driver of the SSA: records at the saved times, grows queues, loses no event.

A jitted chunk advances all lanes through a few saved times (``lax.scan`` over
:func:`~jaxtissue.ssa.engine.advance`) and records the counts at each; the chunks run on
:func:`jaxtissue.driver.run_chunks`. Between chunks the host shows progress, and checks the
overflow flags (:func:`overflow`): when a lane's queue was full, the chunk is
repeated from its start with a larger queue (``grow=True``, the default; the repeat gives
exactly the trajectory a large queue would have given, since a lane's random stream does not
depend on the capacity), or a :class:`~jaxtissue.errors.CapacityError` names the lane and the
capacity it needs.

A long run can be checkpointed (``simulate(..., checkpoint=path)``): the state, the counts
recorded so far and the event totals are saved between chunks, and a call that finds the
checkpoint of the same run resumes from it and gives exactly the uninterrupted result.
"""

from __future__ import annotations

from collections.abc import Sequence
from functools import partial
from pathlib import Path

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, ArrayLike, Float

from .. import devices as dv
from .._typing import Count
from ..driver import Checkpoint, Overflow, run_chunks
from ..errors import CapacityError, ParameterError
from ..io import fingerprint
from ..results import Result, Status, save_times
from ..validation import check_positive_int
from . import queue as q
from .engine import SSAState, advance_grid, default_tuning, lane_axes
from .network import Network


class SSARun(Result):
    """Output of :func:`simulate`.

    Attributes:
        ts: (T,) the saved times.
        counts: (T, L, S) int32 numpy array, counts at each saved time (after all events
            strictly before it), time first as in every engine's output.
        events: (L,) int64 numpy array, events per lane during the call (reactions fired plus
            delayed completions).
        state: the final :class:`SSAState`, at ``t1`` (continue from it with another call).
        status: :data:`~jaxtissue.results.NONFINITE` when the total propensity of a lane was
            not finite at a saved time or at ``t1`` (a user propensity, or a NaN or infinite
            rate set on the network after its checks): the engine takes such a total for no
            reaction, so that lane's counts from then on are not meaningful. ``t`` is the first
            such time and ``cell`` the lane. Only the recorded counts are checked: a total that
            is not finite only between two of them goes unseen.
    """

    ts: np.ndarray
    counts: np.ndarray
    events: np.ndarray
    state: SSAState
    status: Status


@partial(jax.jit, static_argnames=("block", "inner", "tail"))
def _chunk(network: Network, state: SSAState, times: Float[Array, " k"], block: int, inner: int,
           tail: int):
    state, counts = advance_grid(network, state, times, block=block, inner=inner, tail=tail)
    # The engine reads a total propensity that is not finite as no reaction at all (it draws
    # no waiting time from it): the lane goes on without failing, so the failure is reported.
    total = jax.vmap(lambda c: network.propensities(c.T.astype(times.dtype)).sum(axis=0))(counts)
    return state, (counts, Status.of_values(times, total))


def grow_capacity(state: SSAState, capacity: int) -> SSAState:
    """The same state with queues of ``capacity`` slots per channel and lane (host call)."""
    pending = int(np.max(np.asarray(state.tail - state.head), initial=0))
    if capacity < pending:
        raise CapacityError(f"queue capacity {capacity} is below the {pending} pending events")
    buf = jnp.stack([q.regrow(state.queue[k], state.head[k], state.tail[k], capacity)
                     for k in range(state.queue.shape[0])]) if state.queue.shape[0] else \
        jnp.zeros((0, state.n_lanes, capacity + 1), state.queue.dtype)
    return eqx.tree_at(lambda s: s.queue, state, buf)


def grow_lanes(state: SSAState, lanes: Count) -> SSAState:
    """The same state with ``lanes`` lanes in all (host call): the new lanes, appended after
    the existing ones, are dead (zero counts, so no gene copy; empty queues, event counter 0,
    a zero random stream) at the clock of the latest lane. They are free slots for daughters
    (:func:`~jaxtissue.ssa.engine.divide` writes a live cell into one); the existing lanes'
    trajectories do not change, since a lane's trajectory does not depend on the others. A
    network with per-lane rates needs rows for the new lanes too."""
    L = state.n_lanes
    if not isinstance(lanes, (int, np.integer)) or lanes < L:
        raise ParameterError(f"lanes must be an integer >= the state's {L} lanes, got {lanes!r}")
    extra = lanes - L

    def append(a, axis, fill):
        shape = list(a.shape)
        shape[axis] = extra
        return jnp.concatenate([a, jnp.full(shape, fill, a.dtype)], axis=axis)

    return SSAState(
        t=append(state.t, 0, jnp.max(state.t)), counts=append(state.counts, 0, 0),
        rng=append(state.rng, 0, 0), queue=append(state.queue, 1, jnp.inf),
        head=append(state.head, 1, 0), tail=append(state.tail, 1, 0),
        events=append(state.events, 0, 0), overflow=append(state.overflow, 1, 0),
        negative=append(state.negative, 0, False))


def simulate(network: Network, state: SSAState, *,
             ts: Float[ArrayLike, " T"] | Sequence[float] | None = None, t1: float | None = None,
             save_every: float | None = None, grow: bool = True, chunk: Count | None = None,
             progress: bool | None = None,
             block: Count | None = None, inner: Count | None = None, tail: Count | None = None,
             checkpoint: str | Path | None = None, checkpoint_every: float = 60.0,
             devices: Count | None = None) -> SSARun:
    """Run all lanes from the state's clock to ``t1`` and record the counts at the saved times.

    The times follow :mod:`jaxtissue.results`: the start t0 is the state's clock (the latest
    of its lanes' clocks), and either ``save_every`` (with ``t1``: t0, t0 + save_every, ...,
    t1) or ``ts`` (exactly those times; the run ends at ``t1``, by default ``ts[-1]``) is
    required.

    Args:
        network: the reaction network.
        state: the start state (e.g. :func:`init_state`).
        ts: (T,) strictly increasing saved times in [t0, t1].
        t1: the end time.
        save_every: the interval between saved times, instead of ``ts``.
        grow: on a queue overflow, double the capacity and repeat the chunk (default), else
            raise CapacityError.
        chunk: steps per jitted chunk, a step being one saved time (default: about 50
            chunks in all).
        progress: show a progress bar (None: only on a terminal, see driver.progress).
        block, inner, tail: loop tuning of :func:`advance` (speed only). When all three are
            None, :func:`default_tuning` picks them by lane count and share of delayed events:
            for the first chunk the share the propensities give at the start, then the share
            measured in the first chunk.
        checkpoint: optional ``.npz`` file holding the run so far. It is written after a chunk
            when ``checkpoint_every`` seconds (wall clock) have passed since the last write, and
            after the last chunk. If the file exists when the call starts, the run resumes from
            it, provided it belongs to the same run (network, start state, times and chunk; a
            user propensity function counts by its name); else a ParameterError names the file.
            The resumed result equals the uninterrupted one exactly.
        checkpoint_every: seconds between checkpoint writes (0: after every chunk).
        devices: the lanes are split over this many of the local devices (None: all of them;
            :func:`jaxtissue.devices.shard_batch`, padded with copies of the last lane, which
            the result leaves out). Each lane gives the same bits on any number of devices.

    Returns an :class:`SSARun`. A non-finite propensity is reported in its ``status``; these
    failures raise instead: a full queue with ``grow=False`` (CapacityError, naming the lane
    and the capacity it needs) and a count driven negative by a user propensity
    (ParameterError, naming the lane, the species and the time).
    """
    if isinstance(ts, (list, tuple)):     # save_times takes arrays
        ts = np.asarray(ts, float)
    grid, t1 = save_times(float(np.max(np.asarray(state.t))), t1=t1, save_every=save_every,
                          ts=ts, default="required")
    # Past the last saved time the lanes still run to t1, through one more step whose counts
    # are not kept.
    steps = grid if t1 <= grid[-1] else np.append(grid, t1)
    lanes, split = state.n_lanes, dv.split_mesh(devices)
    run_id = (network, state)
    if split is not None:
        state = dv.shard_batch(state, split, lane_axes(state))
        run_id += (state.n_lanes,)      # a checkpoint holds the padded lanes
    T = steps.size
    if chunk is None:
        chunk = max(1, -(-T // 50))
    check_positive_int("chunk", chunk)
    n_chunks = -(-T // chunk)
    # Pad the last chunk with the final time (advancing to the current time is a no-op), so
    # every chunk has the same shape and compiles once.
    padded = np.concatenate([steps, np.full(n_chunks * chunk - T, steps[-1])])
    dtype = state.t.dtype
    out = []
    events = np.zeros(state.n_lanes, np.int64)
    status = [Status.success()]
    tune = {"on": block is None and inner is None and tail is None}
    if tune["on"]:
        # Until the first chunk has measured it: the share the propensities give now (each
        # delayed reaction is two events, its initiation and its completion).
        tune["loop"] = _tuning(state.n_lanes, *np.asarray(_start_share(network, state)))
    else:
        tune["loop"] = block, inner, tail

    def advance_chunk(s, c):
        times = np.asarray(padded[c * chunk:(c + 1) * chunk], dtype)    # no eager XLA op
        return _chunk(network, s, times, *tune["loop"])

    def record(start, new, out_c, c):
        counts, chunk_status = out_c
        _check_negative(network, new)
        step_events = (np.asarray(new.events).astype(np.int64)
                       - np.asarray(start.events)) % 2 ** 32
        events[:] += step_events
        if tune["on"]:
            tune["on"] = False
            queued = sum(int((np.asarray(b) - np.asarray(a)).sum())
                         for a, b in ((start.head, new.head), (start.tail, new.tail)))
            tune["loop"] = _tuning(start.n_lanes, queued, step_events.sum())
        out.append(np.asarray(counts))
        # Chunks come in time order: the first failed one holds the first failure.
        if status[0].ok:
            status[0] = chunk_status

    def snapshot(s):
        out[:] = [np.concatenate(out)]
        return s, out[0], events, status[0]

    def restore(tree):
        s, done, saved_events, saved_status = tree
        out[:] = [done]
        events[:] = saved_events
        status[0] = saved_status
        return s

    ckpt = None
    if checkpoint is not None:
        ckpt = Checkpoint(checkpoint, "jaxtissue.ssa.simulate",
                          fingerprint(*run_id, padded, chunk), checkpoint_every)
    like = (state, np.zeros((0,) + state.counts.shape, state.counts.dtype), events, status[0])
    state = run_chunks(state, n_chunks, advance_chunk, overflow=lambda s, _: overflow(network, s),
                       grow=_grow if grow else None, record=record, checkpoint=ckpt,
                       snapshot=snapshot, restore=restore, like=like,
                       place=None if split is None
                       else (lambda s: dv.shard_batch(s, split, lane_axes(s))),
                       desc="ssa", progress=progress)
    if split is not None:
        state = dv.unpad(state, lanes, lane_axes(state))
    return SSARun(ts=grid, counts=np.concatenate(out)[:grid.size, :lanes],
                  events=events[:lanes], state=state, status=status[0])


def overflow(network: Network, state: SSAState) -> Overflow | None:
    """The first full event queue of a chunk's result (lanes that overflowed stopped before
    the event that found it full), or None."""
    ovf = np.asarray(state.overflow)
    if not ovf.any():
        return None
    k, lane = np.unravel_index(int(np.argmax(ovf)), ovf.shape)
    return Overflow("queue", int(ovf.max()),
                    f"lane {lane}, delayed channel {k} ({_channel_name(network, k)!r}), "
                    f"t = {float(state.t[lane]):.6g}", state.capacity)


def grow(state: SSAState, full: Overflow) -> SSAState:
    """The state with room for ``full`` (host call): a full ``"queue"`` at least doubles the
    capacity (so a run grows a logarithmic number of times, each a new compilation); ``"lanes"``
    gives exactly ``full.needed`` lanes (see :func:`grow_lanes`)."""
    if full.buffer == "queue":
        return grow_capacity(state, max(2 * state.capacity, full.needed))
    if full.buffer == "lanes":
        return grow_lanes(state, full.needed)
    raise ParameterError(f"an SSA state has no {full.buffer!r} buffer (it has queue, lanes)")


_grow = grow    # simulate's flag of the same name hides it there


@jax.jit
def _start_share(network: Network, state: SSAState):
    """Rates of delayed initiations plus completions, and of all events, at the start (each
    delayed reaction is two events). Jitted: evaluated eagerly it cost ~1 ms per call, which
    short calls on few lanes noticed."""
    a = network.propensities(state.counts.T.astype(state.t.dtype)).sum(axis=1)
    late = jnp.sum(jnp.where(jnp.asarray(network.channel) >= 0, a, 0))
    return jnp.stack([2 * late, a.sum() + late])


def _tuning(lanes: int, queued, total) -> tuple[int, int, int]:
    """block, inner, tail of default_tuning for ``queued`` of ``total`` events (or rates)
    being delayed initiations or completions."""
    t = default_tuning(lanes, float(queued) / float(total) if total > 0 else 0.0)
    return t["block"], t["inner"], t["tail"]


def _channel_name(network: Network, k: int | np.integer) -> str:
    return network.names[list(network.channel).index(k)]


def _check_negative(network: Network, state: SSAState) -> None:
    neg = np.asarray(state.negative)
    if neg.any():
        lane = int(np.argmax(neg))
        counts = np.asarray(state.counts[lane])
        bad = [f"{s} = {c}" for s, c in zip(network.species, counts) if c < 0]
        raise ParameterError(f"counts of lane {lane} went negative ({', '.join(bad)}) at "
                             f"t = {float(state.t[lane]):.6g}: a user propensity is not 0 where "
                             "its reaction's reactants are absent")
