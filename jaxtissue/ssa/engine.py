"""The batched exact delayed SSA (delay-rejection method), one lane per cell x seed.

Method (Bratsun et al., PNAS 102 (2005) 14593; Barrio et al., PLoS Comput. Biol. 2 (2006) e117):
at time t with propensities a and a0 = sum(a), draw a waiting time dt ~ Exp(a0). If a queued
delayed completion falls before t + dt, jump to it, apply it and discard dt (memorylessness
makes this exact); otherwise fire reaction j with probability a_j / a0 at t + dt, and if j is
delayed, queue its completion at t + dt + tau_j. A lane stops at ``t_end`` when the next
event (reaction or completion) would fall at or after it: the state at time t is the state
after all events strictly before t (never snapped to a grid), and the discarded waiting time
is redrawn on the next call.

Thinned channels (see :mod:`.network`): a completion applies its change only if the
decision's second uniform u2 is at most 1 / (1 + q X_s), X_s the count just before it; else it
is a dropped completion, an event that leaves the queue and changes no count. A completion
does not otherwise use u2, and whether the decision is a completion depends on the waiting
time (u1) alone, so each completion is kept with exactly that probability, independently of
everything before it. A network without a thinned channel has no dropped-completion events:
its event words and loop are those of the plain method.

Lanes are independent: each has its own clock, counts, random stream, queues and event
counter; :func:`advance` moves every lane to ``t_end`` and is pure and shape-static, so it runs
under ``jit`` and ``vmap`` and can be called in short steps (the coupled tissue changes T counts
between steps). A lane's trajectory depends only on its own state and the sequence of
``t_end`` values it is advanced to, not on the other lanes, the queue capacity or the loop
tuning (``block``, ``tail``, ``inner``).

Loop structure, shaped by how XLA runs loops on a CPU (measured at 1560 lanes):
- An outer ``while_loop`` refills; an inner one runs up to ``inner`` event steps. The ring
  buffers of :mod:`.queue` are touched only at refills: the inner loop works on each lane's
  *window* (its first ``block`` pending completions per channel, a small circular buffer)
  and *tail block* (up to ``tail`` initiations made since the refill). A lane that empties
  its window with more pending, or fills its tail block, waits for the next refill without
  drawing random numbers.
- Every per-lane quantity lives in a few (rows, lanes) arrays and each event step is a
  handful of fused elementwise kernels. Many small independent kernels cost ~0.5 us each in
  XLA's scheduling, and one kernel with several outputs is split by XLA into one kernel per
  output that each recompute everything.
- The inner loop is software-pipelined: an iteration applies the event decided in the
  previous iteration (as an int32 event word, see :class:`_Events`, and the new clock), then
  decides the next. The decision reaches the update kernels as a loop variable, which XLA
  stores once; decided in the same iteration, XLA fuses it into every update kernel and
  computes it again there (measured 3x slower).
- Random draws for the next decision are prepared in the update kernel (xoshiro state plus
  the exponential -log(u1) and u2, float32), so the two decision kernels only read them.
- All lanes of a batch step together, so a call costs as many steps as its busiest lane
  needs. Once half of the lanes have finished, the others are gathered into a batch half as
  wide and go on there (down to 128 lanes): +30% events/s for the fig4 network at 1560 lanes
  in dt_mech = 0.05 windows, where the busiest lane makes ~1.5x the mean number of events.

A single lane (``L == 1``) runs a loop of its own (:func:`_one_lane`), with the same decision
rules (:class:`_Rules`) and so the same trajectory as that lane in a batch: one ``while_loop``
step per event, the ring buffers read and written in place (no windows or refills), every
quantity a scalar, and the whole output grid in the same loop (:func:`advance_grid`), because
XLA's CPU backend compiles a small loop into one kernel only where it is not nested in
another. Measured on a delayed birth-death process: 1.7x faster than the batched loop on one
lane.

Time precision: inside a call, time is measured from each lane's start time, so waiting times
of ~1e-6 are not lost against a large clock in float32.
"""

from __future__ import annotations

import functools
import itertools
from collections.abc import Mapping
from typing import Any, NamedTuple

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, ArrayLike, Bool, Float, Int, PRNGKeyArray, UInt32

from .._typing import Count
from ..errors import ParameterError
from ..validation import check_count, check_finite, check_positive_int
from . import queue as q
from .network import Network
from .rng import next_uniform_words, seed_lanes


class SSAState(eqx.Module):
    """State of L lanes of a network with S species and C delayed channels.

    Attributes:
        t: (L,) float, each lane's clock (time units).
        counts: (L, S) int32 molecule counts, species in ``network.species`` order.
        rng: (L, 4) uint32 xoshiro128+ state of each lane's random stream.
        queue: (C, L, Q + 1) float, ring buffers of absolute completion times (slot Q is
            scratch); see :mod:`jaxtissue.ssa.queue`.
        head: (C, L) int32, completions so far per channel and lane.
        tail: (C, L) int32, delayed initiations so far; ``tail - head`` events are pending.
        events: (L,) uint32, events so far (reactions fired + delayed completions), modulo 2^32;
            the host driver accumulates exact totals.
        overflow: (C, L) int32, 0, or the queue capacity a lane needed when its queue was full
            (the lane then stopped before that event; its state is not valid past it).
        negative: (L,) bool, a count went negative (a user propensity was not 0 where its
            reactants were absent); the lane stopped.
    """

    t: Float[Array, " L"]
    counts: Int[Array, "L S"]
    rng: UInt32[Array, "L 4"]
    queue: Float[Array, "C L Q1"]
    head: Int[Array, "C L"]
    tail: Int[Array, "C L"]
    events: UInt32[Array, " L"]
    overflow: Int[Array, "C L"]
    negative: Bool[Array, " L"]

    @property
    def capacity(self) -> int:
        """Queue slots per channel and lane."""
        return int(self.queue.shape[2]) - 1

    @property
    def n_lanes(self) -> int:
        return int(self.t.shape[0])


def lane_axes(state: SSAState) -> SSAState:
    """The lane axis of each field of ``state`` (its queues and ring counters hold channels
    first): the ``axis`` tree of :func:`jaxtissue.devices.pad`, :func:`~jaxtissue.devices.take`
    and :func:`~jaxtissue.devices.shard_batch`."""
    by_channel = {"queue", "head", "tail", "overflow"}
    # Unflattened, not built: the state's constructor takes arrays, not axis numbers.
    leaves, treedef = jax.tree_util.tree_flatten_with_path(state)
    return jax.tree_util.tree_unflatten(
        treedef, [1 if path[0].name in by_channel else 0 for path, _ in leaves])


def _pending_times(network: Network, pending: Mapping[str, Any] | None, lanes: int,
                   t0: Any) -> list[np.ndarray]:
    """Validated (L, n_c) completion times per delayed channel, inf-padded (host)."""
    queued = [np.full((lanes, 0), np.inf) for _ in range(network.n_channels)]
    start = np.broadcast_to(np.asarray(t0, float), (lanes,))[:, None]
    for name, times in (pending or {}).items():
        if name not in network.names:
            raise ParameterError(f"pending: unknown reaction {name!r} (reactions: "
                                 f"{', '.join(network.names)})")
        r = network.names.index(name)
        c = network.channel[r]
        if c < 0:
            raise ParameterError(f"pending: reaction {name!r} has no delay, so nothing of it "
                                 "can be under way")
        q = np.asarray(times, dtype=float)
        q = np.broadcast_to(q, (lanes, q.shape[0])) if q.ndim == 1 else q
        if q.ndim != 2 or q.shape[0] != lanes:
            raise ParameterError(f"pending[{name!r}] must have shape (n,) or ({lanes}, n), got "
                                 f"shape {np.shape(times)}")
        finite = np.isfinite(q)
        if np.isnan(q).any() or np.any(~finite[:, :-1] & finite[:, 1:]) or np.any(
                finite[:, 1:] & (q[:, 1:] < q[:, :-1])):
            raise ParameterError(f"pending[{name!r}] must be increasing along each lane, padded "
                                 "at the end with inf")
        delay = float(np.asarray(network.delays)[c])
        late = finite & ((q < start) | (q > start + delay))
        if late.any():
            lane = int(np.argwhere(late)[0, 0])
            raise ParameterError(f"pending[{name!r}]: lane {lane} has a completion time outside "
                                 f"[t0, t0 + delay] = [{start[lane, 0]:g}, "
                                 f"{start[lane, 0] + delay:g}]: {float(q[late][0])!r}")
        queued[c] = q
    return queued


def init_state(network: Network, counts: Any, key: PRNGKeyArray, lanes: Count | None = None,
               t0: Any = 0.0, capacity: Count = 64, dtype=None,
               pending: Mapping[str, Any] | None = None) -> SSAState:
    """Initial state, with empty queues or with delayed events already under way.

    Args:
        network: the reaction network.
        counts: (S,) or (L, S) non-negative integer initial counts.
        key: jax PRNG key; lane i's stream comes from ``jax.random.split(key, L)[i]``.
        lanes: number of lanes L (default: counts.shape[0], or 1 for (S,) counts).
        t0: start time (scalar or (L,)).
        capacity: queue slots per delayed channel and lane (grown by the driver as needed).
        dtype: float dtype of times (default: jax's default float).
        pending: optional ``{reaction name: completion times}`` of delayed events initiated
            before t0 (a start consistent with a history, docs/model.md section 6). Times are (n,)
            for every lane or (L, n) per lane, increasing along n, padded at the end with inf,
            each in [t0, t0 + delay]. Where they need more than ``capacity`` slots, the
            capacity becomes twice what they need.
    """
    check_count("counts", counts)
    arr = np.asarray(counts)
    if arr.ndim not in (1, 2) or arr.shape[-1] != network.n_species:
        raise ParameterError(f"counts must have shape (S,) or (L, S) with S = "
                             f"{network.n_species} species {network.species}, got shape {arr.shape}")
    if lanes is None:
        lanes = arr.shape[0] if arr.ndim == 2 else 1
    check_positive_int("lanes", lanes)
    if arr.ndim == 2 and arr.shape[0] != lanes:
        raise ParameterError(f"counts has {arr.shape[0]} lanes but lanes={lanes}")
    check_positive_int("capacity", capacity)
    check_finite("t0", t0)
    dtype = jnp.zeros(()).dtype if dtype is None else jnp.dtype(dtype)
    C = network.n_channels
    queued = _pending_times(network, pending, lanes, t0)
    filled = [np.isfinite(q).sum(axis=1) for q in queued]
    needed = max([0] + [int(f.max(initial=0)) for f in filled])
    if needed > capacity:
        # Room for the count in flight to rise as the driver's growth would give it (doubling):
        # a queue filled to the brim by its start overflows at its first initiation.
        capacity = max(2 * capacity, 2 * needed)
    queue = np.full((C, lanes, capacity + 1), np.inf)
    for c, q in enumerate(queued):
        queue[c, :, :q.shape[1]] = q
    return SSAState(
        t=jnp.broadcast_to(jnp.asarray(t0, dtype), (lanes,)),
        counts=jnp.broadcast_to(jnp.asarray(arr, jnp.int32), (lanes, network.n_species)),
        rng=seed_lanes(key, lanes),
        queue=jnp.asarray(queue, dtype),
        head=jnp.zeros((C, lanes), jnp.int32),
        tail=jnp.asarray(np.stack(filled) if C else np.zeros((0, lanes)), jnp.int32),
        events=jnp.zeros((lanes,), jnp.uint32),
        overflow=jnp.zeros((C, lanes), jnp.int32),
        negative=jnp.zeros((lanes,), bool),
    )


# Bits of the per-lane flags; a lane is active while its flags are 0. Overflow of channel k
# sets bit _OVERFLOW << k.
_DONE, _STALLED, _NEGATIVE, _OVERFLOW = 1, 2, 4, 8


def _dead(network: Network, counts: Int[Array, "*L S"]) -> Bool[Array, "*L"] | bool:
    """Lanes with no copy of any gene: no cell there (a free slot of the tissue). They draw
    nothing and their counts never change, whatever the network's zeroth-order reactions;
    since reactions keep each gene's copies, a lane never becomes dead or alive by itself.
    Without declared genes no lane is dead."""
    if not network.genes:
        return False
    return jnp.all(counts[..., list(network.gene_species)] == 0, axis=-1)


# The network's data fields that may hold one row per lane.
_LANE_FIELDS = ("rates", "thinning")


def _lane_fields(network: Network, lanes: int) -> tuple:
    """The network's per-lane tables (rates (L, R), thinning factors (L, C)), each checked to
    have one row per lane, or None where all lanes share it."""
    out = []
    for name in _LANE_FIELDS:
        table = getattr(network, name)
        if table is None or table.ndim == 1:
            out.append(None)
            continue
        if table.shape[0] != lanes:
            raise ParameterError(f"network.{name} has shape {tuple(table.shape)}: per-lane "
                                 f"{name} need one row per lane, and the state has {lanes} lanes")
        out.append(jnp.asarray(table))                # gathered with traced lane indices
    return tuple(out)


def _with_fields(network: Network, fields: tuple) -> Network:
    """The network with the per-lane tables of ``fields`` (None: the network's own)."""
    for name, table in zip(_LANE_FIELDS, fields):
        if table is not None:
            network = eqx.tree_at(lambda n: getattr(n, name), network, table)
    return network


def _check_forward(clock: Float[Array, " n"], t_end: Float[Array, " n"], name: str):
    """``t_end``, checked not to be before ``clock`` (entry by entry): lanes only move
    forward, and advancing a lane to its current time leaves it as it is. On concrete values
    the error names the entry and the values; under jit it is raised by ``eqx.error_if``."""
    early = t_end < clock
    if not isinstance(early, jax.core.Tracer):
        if np.any(np.asarray(early)):
            i = int(np.argmax(np.asarray(early)))
            raise ParameterError(f"{name} = {float(t_end[i]):.9g} (entry {i}) is before the "
                                 f"clock {float(clock[i]):.9g} there: lanes only move forward")
        return t_end
    # The check guards a scalar that is added to t_end (+0 changes no time): guarding t_end
    # itself would gather a lane-split t_end onto one device at every call.
    zero = eqx.error_if(jnp.zeros((), t_end.dtype), jnp.any(early), f"{name} is before the "
                        "clock of a lane (state.t): lanes only move forward")
    return t_end + zero


class _Events:
    """The event word (int32) that the decision kernel hands to the update kernels.

    Event indices: r < R, reaction r fired; R + k, a completion of channel k; R + C + j, a
    dropped completion of the j-th thinned channel (no count changes; only for thinned
    channels, so a network without thinning has the same indices and words); then NOTHING
    (inactive lane), FINISH (reached t_end), NEGATIVE (a count below 0) and FULL + k (channel
    k's queue was full). The counter rows (species counts, events, and per channel pops and
    pushes) change by ``table[:, index]``. When the changes fit, they are packed into the
    word above the index bits, so that each counter row is updated by a shift and a mask; a
    select chain over the event indices (the fallback) costs ~10x more at 1560 lanes, and
    XLA's CPU gather more still.
    """

    def __init__(self, network: Network):
        R, C, S = network.n_reactions, network.n_channels, network.n_species
        self.R, self.C = R, C
        thinned = [k for k in range(C) if network.thinned_by[k] >= 0]
        # Event index of a dropped completion of channel k, for each thinned channel k.
        self.DROP = {k: R + C + j for j, k in enumerate(thinned)}
        # Completions and dropped completions: the events at the completion time.
        self.COMPLETIONS = R + C + len(thinned)
        self.NOTHING = self.COMPLETIONS
        self.FINISH, self.NEGATIVE, self.FULL = self.NOTHING + 1, self.NOTHING + 2, self.NOTHING + 3
        n = self.FULL + C
        # Rows: species, events, pops of each channel, pushes of each channel.
        self.EVENTS, self.POPS, self.PUSHES = S, S + 1, S + 1 + C
        table = np.zeros((S + 1 + 2 * C, n), np.int64)
        for r in range(R):
            table[:S, r] = network.change_now[r]
            table[self.EVENTS, r] = 1
            if network.channel[r] >= 0:
                table[self.PUSHES + network.channel[r], r] = 1
        for k in range(C):
            table[:S, R + k] = network.change_late[k]
            table[self.EVENTS, R + k] = 1
            table[self.POPS + k, R + k] = 1
        for k, drop in self.DROP.items():
            table[self.EVENTS, drop] = 1
            table[self.POPS + k, drop] = 1
        self.table = table
        self.index_bits = max(1, int(n - 1).bit_length())
        self.mask = (1 << self.index_bits) - 1
        lo = np.minimum(table.min(axis=1), 0)
        width = np.array([int(w).bit_length() for w in table.max(axis=1) - lo])
        shift = self.index_bits + np.concatenate([[0], np.cumsum(width)[:-1]])
        self.packed = bool(self.index_bits + width.sum() <= 31)
        if self.packed:
            self.lo, self.width, self.shift = lo, width, shift
            self.words = np.arange(n) | ((table - lo[:, None]) << shift[:, None]).sum(axis=0)
        else:
            self.words = np.arange(n)

    def pushes(self, word, k):
        """Whether the event of ``word`` initiates a delayed event of channel k."""
        if self.packed:
            return ((word >> int(self.shift[self.PUSHES + k])) & 1) == 1
        return functools.reduce(jnp.logical_or, [
            self.index(word) == r for r in np.flatnonzero(self.table[self.PUSHES + k])])

    def index(self, word):
        return word & self.mask

    def pops(self, index, k):
        """Whether the event ``index`` takes a completion of channel k off its queue (applied or
        dropped)."""
        if k in self.DROP:
            return (index == self.R + k) | (index == self.DROP[k])
        return index == self.R + k

    def counter_rows(self, word):
        """The change of each counter row for a scalar ``word`` (the one-lane loop), as a list."""
        if self.packed:
            return [((word >> int(sh)) & ((1 << int(w)) - 1)) + int(lo)
                    for sh, w, lo in zip(self.shift, self.width, self.lo)]
        index = self.index(word)
        return [functools.reduce(jnp.add, [jnp.where(index == i, int(row[i]), 0)
                                           for i in np.flatnonzero(row)], jnp.int32(0))
                for row in self.table]

    def counter_change(self, word):
        """(rows, L) change of the counter rows."""
        if self.packed:
            col = lambda v: jnp.asarray(v, jnp.int32)[:, None]
            return ((word[None] >> col(self.shift)) & col((1 << self.width) - 1)) + col(self.lo)
        index = self.index(word)
        return functools.reduce(jnp.add, [
            jnp.where(index[None] == i, jnp.asarray(self.table[:, i:i + 1], jnp.int32), 0)
            for i in np.flatnonzero(np.any(self.table, axis=0))])


# From this many lanes on, the inner loop runs its full length instead of testing after every
# step whether any lane is still active: that test is a reduction over the lanes (three
# small kernels per step), while all lanes rarely stop together. Either way a lane that is
# done or waits for a refill draws nothing, so trajectories are the same.
_FIXED_INNER_LANES = 256
# Batches are narrowed to half their width while the half has at least this many lanes.
_COMPACT_MIN_LANES = 128


# Share of events that are delayed initiations or completions from which a network counts as
# queue-heavy in default_tuning.
_QUEUE_HEAVY = 0.05


def default_tuning(lanes: int, queue_share: float | None = None) -> dict:
    """Loop tuning of :func:`advance` by lane count and by ``queue_share``, the share of events
    that are delayed initiations or completions (None: not known; speed only, trajectories do
    not depend on it).

    Measured on one pinned core of a 2-core x86 CPU (2026-12-16), each setting against the
    others on the same lanes and grid:

    - Many lanes (from :data:`_FIXED_INNER_LANES`), queue-light networks (share below
      :data:`_QUEUE_HEAVY`, or not known; e.g. the fig4 auto-repressor at 1560 lanes): block =
      tail = 2 with 16 inner steps (2.47 s against 2.36 s with 32 and 3.61 s with 2 inner
      steps).
    - Many lanes, queue-heavy networks (a delayed birth-death process, share 2/3, 300 and 2000
      lanes): 2/2 with 2 inner steps is the fastest at every grid tried, from 0.15 to 600
      events per lane and output step, and 1.2x (sparse grid) to 3x (the tau/200 grid) faster
      than 8/8/16: a completion ends a lane's inner run, so long runs idle.
    - Few lanes, a known queue-light share (``simulate`` measures it): 2/2/16 (fig2b, 4 to 200
      lanes: level or up to 1.4x faster than 8/8/32).
    - Few lanes otherwise: 8/8/32. Queue-heavy, 8/8/32, 2/2/2 and 8/8/16 are level at 4-128
      lanes; with the share unknown (``advance`` inside a coupled step), the vmapped
      slow-scale runs of a sweep (8 runs of 48 lanes) take 14 s with 8/8/32 against 27 s with
      2/2/16.
    """
    if lanes < _FIXED_INNER_LANES:
        light = queue_share is not None and queue_share < _QUEUE_HEAVY
        return dict(block=2, tail=2, inner=16) if light else dict(block=8, tail=8, inner=32)
    heavy = queue_share is not None and queue_share >= _QUEUE_HEAVY
    return dict(block=2, tail=2, inner=2 if heavy else 16)


class _Rules:
    """The decision and update rules of one event step, shared by the batched loop of
    :func:`advance` and the one-lane loop of :func:`_one_lane`: they differ only in where
    the next completion times come from and how the queues are updated. Elementwise: each
    quantity is a lane vector, or a scalar on one lane."""

    def __init__(self, network: Network, dtype, Q: int):
        self.network, self.dtype, self.Q = network, dtype, Q
        self.R, self.C, self.S = network.n_reactions, network.n_channels, network.n_species
        self.ev = _Events(network)
        self.inf = jnp.asarray(jnp.inf, dtype)
        self.delays = network.delays.astype(dtype)
        self.thinned_by = network.thinned_by
        self.thinning = None if network.thinning is None else network.thinning.astype(dtype)
        self.members = [[r for r in range(self.R) if network.channel[r] == k]
                        for k in range(self.C)]
        # Mass-action propensities vanish where reactants are missing: only a user function
        # can drive a count below 0, and only then is it checked at each step.
        self.checks_negative = any(fn is not None for fn in network.functions)

    @staticmethod
    def any_of(flags):
        return functools.reduce(jnp.logical_or, flags)

    def first_completion(self, fronts, shape):
        """Earliest of the channels' next completion times and its channel (the lowest on ties)."""
        t_comp, which = jnp.full(shape, self.inf), jnp.zeros(shape, jnp.int32)
        for k, front in enumerate(fronts):
            which = jnp.where(front < t_comp, k, which)
            t_comp = jnp.minimum(t_comp, front)
        return t_comp, which

    def reaction_time(self, s, x, expo, u):
        """Cumulative propensities, the draw u2 a0 that picks the reaction, its time, and u2
        (which thins a completion), from the decision's draws -log(u1) and u2."""
        a = self.network.propensity_rows([x[i].astype(self.dtype) for i in range(self.S)])
        cum = list(itertools.accumulate(a))
        a0 = cum[-1]
        return cum, u * a0, s + jnp.where(a0 > 0, expo / jnp.where(a0 > 0, a0, 1), self.inf), u

    def event_word(self, flags, x, t_comp, which, cum, target, t_react, u, s_end, pending):
        """Each lane's event word; ``pending`` is each channel's count of queued events."""
        ev, R = self.ev, self.R
        comp = t_comp < jnp.minimum(t_react, s_end)
        react = ~comp & (t_react < s_end)
        # Reaction j fires when cum[j-1] < u2 a0 <= cum[j]; since u2 a0 <= a0 = cum[-1], j < R
        # and a zero-propensity reaction is never chosen. Its word is summed up along the way.
        word = jnp.full(jnp.shape(flags), ev.words[0], jnp.int32)
        for r in range(R - 1):
            word = word + jnp.where(cum[r] < target, int(ev.words[r + 1] - ev.words[r]), 0)
        word = jnp.where(react, word, int(ev.words[ev.FINISH]))
        for k in range(self.C):
            full = react & ev.pushes(word, k) & (pending[k] >= self.Q)
            word = jnp.where(full, int(ev.words[ev.FULL + k]), word)
            done = int(ev.words[R + k])
            if k in ev.DROP:
                # Kept with probability 1 / (1 + q X_s): u2 in (0, 1] is at most that. A
                # completion does not use u2 otherwise, and the choice of a completion depends
                # on the waiting time only (-log u1), so the thinning is independent of it.
                q = self.thinning[..., k]
                dropped = u * (1 + q * x[self.thinned_by[k]].astype(self.dtype)) > 1
                done = jnp.where(dropped, int(ev.words[ev.DROP[k]]), done)
            word = jnp.where(comp & (which == k), done, word)
        if self.checks_negative:
            word = jnp.where(self.any_of([x[i] < 0 for i in range(self.S)]),
                             int(ev.words[ev.NEGATIVE]), word)
        return jnp.where(flags == 0, word, int(ev.words[ev.NOTHING]))

    def event_clock(self, word, s, t_comp, t_react, s_end):
        """Each lane's clock after the event of ``word``."""
        index = self.ev.index(word)
        return jnp.where(index < self.R, t_react, jnp.where(index < self.ev.COMPLETIONS, t_comp,
                                                            jnp.where(index == self.ev.FINISH,
                                                                      s_end, s)))

    def event_flags(self, flags, index):
        """The flags after an event: done, a negative count, or a full queue."""
        flags = flags | jnp.where(index == self.ev.FINISH, _DONE, 0) | jnp.where(
            index == self.ev.NEGATIVE, _NEGATIVE, 0)
        for k in range(self.C):
            flags = flags | jnp.where(index == self.ev.FULL + k, _OVERFLOW << k, 0)
        return flags

    def completion_times(self, t0, s_new):
        """(C, *L) absolute completion times of delayed events initiated at s_new."""
        return t0[None] + (s_new[None] + self.delays.reshape((self.C,) + (1,) * jnp.ndim(s_new)))


def _one_lane(network: Network, state: SSAState, times: Float[Array, " T"]):
    """A single lane advanced to each of ``times`` in turn: ``(state, counts (T, 1, S))``,
    the same as a ``lax.scan`` of :func:`advance` (its trajectory and its state after each
    time), in one ``while_loop`` of one step per event or grid time.

    Why a loop of its own. On one lane XLA updates the ring buffers in place (a batch of
    lanes is what makes it copy them, see :mod:`.queue`), so this loop reads and writes them
    directly: windows, tail blocks and refills would only cost time. Every carried quantity
    is a scalar: XLA compiles a loop of scalars into straight-line code, where arrays of one
    lane cost ~3x more per event. And it runs the whole grid itself: XLA's CPU backend
    compiles a small while loop into one kernel only where it is not nested in another loop
    (such as a scan over the grid); nested, it ran 15x slower.

    Between grid times it follows :func:`advance` exactly: the lane's clock is set to each
    grid time it reaches (the origin from which the next times are measured), the draws of
    the decision that met the grid time are spent, and a lane already past a grid time, or
    stopped (negative count, full queue), stays as it is.
    """
    # Scalars, like every quantity here.
    network = _with_fields(network, jax.tree.map(lambda a: a[0], _lane_fields(network, 1)))
    rules = _Rules(network, state.t.dtype, state.capacity)
    ev, C, S, Q, dtype, inf = (rules.ev, rules.C, rules.S, rules.Q, rules.dtype,
                               rules.inf)
    T = times.shape[0]
    times = times.astype(dtype)
    head0, tail0 = state.head[:, 0], state.tail[:, 0]
    POPS, PUSHES, EVENTS = ev.POPS, ev.PUSHES, ev.EVENTS
    persistent = ~(_DONE | _STALLED)                        # negative, overflow

    def fronts_of(rings, head, tail, origin):
        """Each channel's next completion time, relative to the origin. Carried from one event
        to the next: read in the decision, XLA would read the ring in every kernel of it and
        copy it each event (measured 5x slower)."""
        return tuple(jnp.where(tail[j] > head[j], rings[j, head[j] % Q] - origin, inf)
                     for j in range(C))

    def draws(words):
        """The next decision's draws -log(u1), u2 and the words past them."""
        words, u1 = next_uniform_words(words, jnp.float32)
        words, u2 = next_uniform_words(words, jnp.float32)
        return words, (-jnp.log(u1)).astype(dtype), u2.astype(dtype)

    dead = _dead(network, state.counts[0])

    def segment(k, origin, flags):
        """Window to grid time k from the origin, and the flags at its start."""
        s_end = jnp.maximum(times[jnp.minimum(k, T - 1)] - origin, 0)
        return s_end, (flags & persistent) | jnp.where((s_end <= 0) | dead, _DONE, 0)

    # The lane's carry holds as few quantities as it can: each is a buffer of its own in the
    # compiled loop, and their number sets its cost. The counters of the batched loop (x:
    # species, events, pops, pushes) become the species and events, and each channel's ring
    # counters head and tail (pops and pushes are their changes).
    def decide(c):
        """The next event's word and the clock after it."""
        k, origin, s, s_end, flags, x, words, expo, u, rings, head, tail, fronts, rec = c
        t_comp, which = rules.first_completion(fronts, ())
        cum, target, t_react, u = rules.reaction_time(s, x, expo, u)
        word = rules.event_word(flags, x, t_comp, which, cum, target, t_react, u, s_end,
                                [tail[j] - head[j] for j in range(C)])
        return word, rules.event_clock(word, s, t_comp, t_react, s_end)

    def apply(c, word, s_new):
        """The state after the event of ``word``, and after the grid time it may reach."""
        k, origin, s, s_end, flags, x, words, expo, u, rings, head, tail, fronts, rec = c
        index = ev.index(word)
        absolute = rules.completion_times(origin, s_new)
        change = ev.counter_rows(word)
        x = tuple(v + d for v, d in zip(x, change[:S] + [change[EVENTS]]))
        for j in range(C):
            push = rules.any_of([index == r for r in rules.members[j]])
            # A lane that does not push writes past the end: dropped.
            rings = rings.at[j, jnp.where(push, tail[j] % Q, Q + 1)].set(absolute[j], mode="drop")
        head = tuple(h + change[POPS + j] for j, h in enumerate(head))
        tail = tuple(t + change[PUSHES + j] for j, t in enumerate(tail))
        # Every decision but NOTHING spends its draws. The words are those before the next
        # decision's draws: the state's stream when the loop ends.
        active = index != ev.NOTHING
        nxt = draws(words)[0]
        nxt = nxt, *draws(nxt)[1:]
        words, expo, u = (jax.tree_util.tree_map(lambda a, b: jnp.where(active, a, b), n, o)
                          for n, o in zip(nxt, (words, expo, u)))
        new_flags = rules.event_flags(flags, index)
        # The window ends (done, already past it, or stopped): record, and go on to the next
        # grid time from the lane's clock, as advance leaves it.
        over = new_flags != 0
        done0 = s_end <= 0
        t_after = jnp.where((new_flags & _DONE) != 0, jnp.where(done0, origin, times[k]),
                            origin + s_new)
        rec = rec.at[jnp.where(over, k, T)].set(jnp.stack(x[:S]), mode="drop")
        k = k + over
        origin = jnp.where(over, t_after, origin)
        s = jnp.where(over, 0, s_new).astype(dtype)
        s_end, start_flags = segment(k, origin, new_flags)
        flags = jnp.where(over, start_flags, new_flags)
        return (k, origin, s, s_end, flags, x, words, expo, u, rings, head, tail,
                fronts_of(rings, head, tail, origin), rec)

    # Software-pipelined like the batched loop: an iteration applies the event decided in the
    # previous one, then decides the next. The decision reaches the update kernels as a loop
    # variable, stored once; decided in the same iteration, XLA fuses it into every update
    # kernel, and the loop then touches too many bytes to be compiled into one kernel
    # (measured 25x slower). The decision left when the grid is done drew nothing.
    def body(c):
        c = apply(*c)
        return (c,) + decide(c)

    flags0 = jnp.where(state.negative[0], _NEGATIVE, 0)
    for j in range(C):
        flags0 = flags0 | jnp.where(state.overflow[j, 0] > 0, _OVERFLOW << j, 0)
    origin = state.t[0]
    s_end, flags0 = segment(0, origin, flags0)
    x = tuple(state.counts[0]) + (jnp.zeros((), jnp.int32),)
    words = tuple(state.rng[0, i] for i in range(4))
    head = tuple(head0[j].astype(jnp.int32) for j in range(C))
    tail = tuple(tail0[j].astype(jnp.int32) for j in range(C))
    rings = state.queue[:, 0]
    carry = (jnp.int32(0), origin, jnp.zeros((), dtype), s_end, flags0, x, words) + \
        draws(words)[1:] + (rings, head, tail, fronts_of(rings, head, tail, origin),
                            jnp.zeros((T, S), state.counts.dtype))
    (_, origin, _, _, flags, x, words, *_, rings, head, tail, _, rec), _, _ = \
        jax.lax.while_loop(lambda c: c[0][0] < T, body, (carry,) + decide(carry))
    join = lambda parts, like: jnp.stack(parts).astype(like.dtype)[:, None] if C else like
    new = SSAState(
        t=origin[None], counts=jnp.stack(x[:S])[None].astype(state.counts.dtype),
        rng=jnp.stack(words)[None], queue=rings[:, None] if C else state.queue,
        head=join(head, state.head), tail=join(tail, state.tail),
        events=state.events + x[S].astype(jnp.uint32),
        overflow=join([jnp.where((flags & (_OVERFLOW << j)) != 0, jnp.maximum(
            state.overflow[j, 0], Q + 1), state.overflow[j, 0]) for j in range(C)],
            state.overflow),
        negative=((flags & _NEGATIVE) != 0)[None])
    return new, rec[:, None]


def advance_grid(network: Network, state: SSAState, times: Float[ArrayLike, " T"], **tuning):
    """Advance every lane to each of ``times`` in turn and record the counts there:
    ``(state, counts (T, L, S))``, the same as a ``lax.scan`` of :func:`advance`. A single
    lane runs the whole grid in one loop (:func:`_one_lane`); ``tuning`` is passed on to
    :func:`advance` for batches."""
    times = jnp.asarray(times, state.t.dtype)
    # Checked once for the grid: its first time against the latest clock, then each time
    # against the one before.
    times = _check_forward(jnp.concatenate([jnp.max(state.t)[None], times[:-1]]), times, "times")
    if state.t.shape[0] == 1:
        return _one_lane(network, state, times)

    def one(st, t):
        st = advance(network, st, t, **tuning)
        return st, st.counts

    return jax.lax.scan(one, state, times)


# Integer rows of each channel's queue in the batched loop (qi): window length, pending past the
# window, tail-block length, window front offset.
_N_WIN, _BEYOND, _NPUSH, _WOFF = range(4)


class _Batch(NamedTuple):
    """What the kernels of the batched loop read besides its carry: the decision and update
    rules of L lanes (with their per-lane tables ``fields``, see :func:`_lane_fields`; None:
    shared), the loop tuning (window ``W`` and tail block ``M`` per channel, ``inner`` event
    steps between refills, ``compact``), and per lane the start times t0, the windows s_end
    and the ring counters head0, tail0 at the call's start.

    The carry of the loop is ``(s, flags, x, rng, qf, qi)``: (L,) clocks from t0, (L,) flags,
    (S + 1 + 2C, L) counter rows (see :class:`_Events`), (6, L) random rows (see
    :func:`_draw`), (C, W + M, L) window and tail-block times and (C, 4, L) queue rows."""

    rules: _Rules
    fields: tuple
    L: int
    W: int
    M: int
    inner: int
    compact: bool
    t0: Float[Array, " L"]
    s_end: Float[Array, " L"]
    head0: Int[Array, "C L"]
    tail0: Int[Array, "C L"]


def _batch(rules: _Rules, fields: tuple, L, W, M, inner, compact, t0, s_end, head0,
           tail0) -> _Batch:
    """The batch of L lanes, its rules built with its per-lane tables where it has any."""
    own = rules if all(f is None for f in fields) else _Rules(
        _with_fields(rules.network, fields), rules.dtype, rules.Q)
    return _Batch(own, fields, L, W, M, inner, compact, t0, s_end, head0, tail0)


# Random rows of the lanes: xoshiro state (4 words) moved past one decision's two draws
# (``used``), then the next decision's draws ready for use: -log(u1) (an exponential) and u2,
# float32 bit-cast. Drawn in the update kernel, so that the two decision kernels only read
# them: computed inside the decision kernels instead, the draws ran 5% faster at 1560 lanes of
# the fig4 network but 2.4x slower on 2000 birth-death lanes (XLA then fused them into more
# kernels).
def _draw(rng, used=True):
    """The random rows after a decision (``used``): the words past its draws, then the next."""
    words = tuple(rng[i] for i in range(4))
    if used:
        words, _ = next_uniform_words(words, jnp.float32)
        words, _ = next_uniform_words(words, jnp.float32)
    nxt, u1 = next_uniform_words(words, jnp.float32)
    _, u2 = next_uniform_words(nxt, jnp.float32)
    bits = lambda v: jax.lax.bitcast_convert_type(v, jnp.uint32)
    return jnp.stack(words + (bits(-jnp.log(u1)), bits(u2)))


def _drawn(rng, dtype):
    """The decision's draws -log(u1) and u2 from the random rows."""
    return (jax.lax.bitcast_convert_type(rng[i], jnp.float32).astype(dtype) for i in (4, 5))


def _next_completion(b: _Batch, qf, qi):
    """Each lane's next delayed completion time (from the windows) and its channel."""
    fronts = []
    for k in range(b.rules.C):
        woff = qi[k, _WOFF]
        front = functools.reduce(lambda acc, i: jnp.where(woff == i, qf[k, i], acc),
                                 range(1, b.W), qf[k, 0])
        fronts.append(jnp.where(qi[k, _N_WIN] > 0, front, b.rules.inf))
    return b.rules.first_completion(fronts, (b.L,))


def _next_reaction(b: _Batch, s, x, rng):
    """Propensities, the draw that picks the reaction, the next reaction time, and u2."""
    return b.rules.reaction_time(s, x, *_drawn(rng, b.rules.dtype))


def _times(b: _Batch, s, x, rng, qf, qi):
    """Shared part of the decision: next completion, propensities, reaction time."""
    return _next_completion(b, qf, qi) + _next_reaction(b, s, x, rng)


def _decide(b: _Batch, c):
    """Kernel 1: each lane's event word."""
    s, flags, x, rng, qf, qi = c
    return b.rules.event_word(flags, x, *_times(b, s, x, rng, qf, qi), b.s_end,
                              [qi[k, _N_WIN] + qi[k, _BEYOND] for k in range(b.rules.C)])


def _clock(b: _Batch, c, word):
    """Kernel 2: each lane's clock after its event."""
    # The reaction time is recomputed here: XLA would split one kernel with two outputs into
    # two that each compute both.
    s, flags, x, rng, qf, qi = c
    t_comp, _, _, _, t_react, _ = _times(b, s, x, rng, qf, qi)
    return b.rules.event_clock(word, s, t_comp, t_react, b.s_end)


def _apply(b: _Batch, c, word, s_new):
    """Kernels 3+: every state array after the decided events (counters, draws, flags, queues)."""
    # Each a cheap elementwise update that reads the stored event word and clock.
    s, flags, x, rng, qf, qi = c
    ev = b.rules.ev
    index = ev.index(word)
    active = index != ev.NOTHING
    x = x + ev.counter_change(word)
    rng = jnp.where(active[None], _draw(rng), rng)
    flags = b.rules.event_flags(flags, index)
    if b.rules.C:
        flags, qf, qi = _apply_queues(b, index, flags, qf, qi, s_new)
    return s_new, flags, x, rng, qf, qi


def _apply_queues(b: _Batch, index, flags, qf, qi, s_new):
    """Flags, windows and tail blocks after the events: completions pop, initiations push."""
    rules, W, M, L = b.rules, b.W, b.M, b.L
    C, ev = rules.C, rules.ev
    pop = jnp.stack([ev.pops(index, k) for k in range(C)])                  # (C, L)
    push = jnp.stack([rules.any_of([index == r for r in rules.members[k]]) for k in range(C)])
    n_win = qi[:, _N_WIN] - pop
    beyond, npush, woff = qi[:, _BEYOND], qi[:, _NPUSH], qi[:, _WOFF]
    into = push & (beyond == 0) & (n_win < W)
    # Past the window lies ring or tail-block data: a lane that empties its window with more
    # pending, or fills its tail block, waits for the refill.
    stall = (pop & (n_win == 0) & (beyond > 0)) | (push & (npush + 1 == M))
    for k in range(C):
        flags = flags | jnp.where(stall[k], _STALLED, 0)
    absolute = rules.completion_times(b.t0, s_new)
    # Kept exactly as a refill reads it back from the ring, so a lane's event times do not
    # depend on when its window is refilled.
    when = absolute - b.t0[None]
    # Ring positions without a remainder (slow for vector integers): woff, n_win < W.
    wrap = lambda v: jnp.where(v >= W, v - W, v)
    slot = jax.lax.broadcasted_iota(jnp.int32, (C, W + M, L), 1)
    qf = jnp.where((slot < W) & into[:, None] & (slot == wrap(woff + n_win)[:, None]),
                   when[:, None], jnp.where(
                       (slot >= W) & (push[:, None] & (slot - W == npush[:, None])),
                       absolute[:, None], qf))
    qi = jnp.stack([n_win + into, beyond + (push & ~into), npush + push,
                    wrap(woff + pop)], axis=1).astype(qi.dtype)
    return flags, qf, qi


def _merge(b: _Batch, c, buf):
    """Append each channel's tail block to its ring buffer."""
    s, flags, x, rng, qf, qi = c
    ev = b.rules.ev
    return tuple(q.append(buf[k], b.tail0[k] + x[ev.PUSHES + k] - qi[k, _NPUSH],
                          qi[k, _NPUSH], qf[k, b.W:].T) for k in range(b.rules.C))


def _refill(b: _Batch, c, buf):
    """Merge the tail blocks into the rings and reload each window from its ring."""
    buf = _merge(b, c, buf)
    s, flags, x, rng, qf, qi = c
    C, W = b.rules.C, b.W
    if C:
        pending = qi[:, _N_WIN] + qi[:, _BEYOND]
        head = b.head0 + x[b.rules.ev.POPS:b.rules.ev.POPS + C]
        win = [q.head_block(buf[k], head[k], head[k] + pending[k], b.t0, W)[0]
               for k in range(C)]
        n_win = jnp.minimum(pending, W)
        qf = qf.at[:, :W].set(jnp.stack(win))
        qi = jnp.stack([n_win, pending - n_win, jnp.zeros_like(n_win),
                        jnp.zeros_like(n_win)], axis=1)
    return (s, flags & ~_STALLED, x, rng, qf, qi), buf


# Software-pipelined inner loop: each iteration applies the event word and clock carried in
# from the previous iteration and decides the next event. The decision then reaches the update
# kernels as a loop variable, which XLA stores once; decided in the same iteration, it is fused
# into every update kernel and recomputed there (measured 3x slower at 1560 lanes). The
# decision left over at the end of an inner loop is dropped: it drew nothing (random words
# advance in `_apply`), and is made again after the refill.
def _decision(b: _Batch, carry):
    """The next event's word and the clock after it."""
    word = _decide(b, carry)
    return word, _clock(b, carry, word)


def _inner_cond(b: _Batch, c):
    """Whether the inner loop goes on (fewer than ``inner`` steps, and some lane has an event)."""
    i, _, word, _ = c
    if b.L >= _FIXED_INNER_LANES:
        return i < b.inner
    if b.L == 1:                  # a scalar test, not a reduction (two kernels fewer)
        return (i < b.inner) & (b.rules.ev.index(word[0]) != b.rules.ev.NOTHING)
    return (i < b.inner) & jnp.any(b.rules.ev.index(word) != b.rules.ev.NOTHING)


def _inner_body(b: _Batch, c):
    """One event step: apply the decided events, then decide the next."""
    i, carry, word, s_new = c
    carry = _apply(b, carry, word, s_new)
    return (i + 1, carry) + _decision(b, carry)


def _outer_body(b: _Batch, c):
    """One refill, then an inner loop of event steps."""
    carry, buf = _refill(b, *c)
    _, carry, _, _ = jax.lax.while_loop(functools.partial(_inner_cond, b),
                                        functools.partial(_inner_body, b),
                                        (0, carry) + _decision(b, carry))
    return carry, buf


def _outer_cond(stop_at, c):
    """Whether more than ``stop_at`` lanes are still going (not done or stopped)."""
    return jnp.sum(((c[0][1] & ~_STALLED) == 0).astype(jnp.int32)) > stop_at


def _run(b: _Batch, carry, buf, stop_at):
    """Outer loop until at most ``stop_at`` lanes are still going."""
    return jax.lax.while_loop(functools.partial(_outer_cond, stop_at),
                              functools.partial(_outer_body, b), (carry, buf))


def _gather(b: _Batch, idx, L) -> _Batch:
    """The batch of the L lanes ``idx`` of ``b``."""
    t0, s_end, head0, tail0 = b.t0[idx], b.s_end[idx], b.head0[:, idx], b.tail0[:, idx]
    return _batch(b.rules, jax.tree.map(lambda a: a[idx], b.fields), L, b.W, b.M, b.inner,
                  b.compact, t0, s_end, head0, tail0)


def _run_compacting(b: _Batch, carry, buf):
    """Run the lanes to the end, narrowing the batch to half as lanes finish."""
    # Once half of the lanes have finished, the others go on gathered into a batch half as wide
    # (and so on): every step costs time in all lanes of the batch, and the last lanes of a
    # window often need many more steps than the typical one. The gathered lanes make the same
    # steps (trajectories are unchanged).
    half = b.L // 2
    if not b.compact or half < _COMPACT_MIN_LANES:
        return _run(b, carry, buf, 0)
    carry, buf = _run(b, carry, buf, half)
    going = (carry[1] & ~_STALLED) == 0
    # At most `half` lanes go on; the rest of the batch repeats a finished lane.
    idx = jnp.nonzero(going, size=half, fill_value=jnp.argmin(going))[0]
    sub = tuple(a[..., idx] for a in carry)
    sub_buf = tuple(a[idx] for a in buf)
    sub, sub_buf = _run_compacting(_gather(b, idx, half), sub, sub_buf)
    carry = tuple(a.at[..., idx].set(v) for a, v in zip(carry, sub))
    return carry, tuple(a.at[idx].set(v) for a, v in zip(buf, sub_buf))


def _start(rules: _Rules, state: SSAState, done0, W, M):
    """The loop's carry at the call's start (lanes with an empty window are done)."""
    C, L = rules.C, state.t.shape[0]
    flags0 = jnp.where(done0 | _dead(rules.network, state.counts), _DONE, 0) | jnp.where(
        state.negative, _NEGATIVE, 0)
    for k in range(C):
        flags0 = flags0 | jnp.where(state.overflow[k] > 0, _OVERFLOW << k, 0)
    zeros = jnp.zeros((C, L), jnp.int32)
    counters = jnp.concatenate([state.counts.T, jnp.zeros((1 + 2 * C, L), jnp.int32)])
    pending = (state.tail - state.head).astype(jnp.int32)
    return (jnp.zeros((L,), rules.dtype), flags0.astype(jnp.int32), counters,
            _draw(jnp.concatenate([state.rng.T, jnp.zeros((2, L), jnp.uint32)]), used=False),
            jnp.full((C, W + M, L), rules.inf), jnp.stack([zeros, pending, zeros, zeros], axis=1))


def _finish(rules: _Rules, state: SSAState, t_end, done0, carry, buf) -> SSAState:
    """The state after the loop, from its carry and the ring buffers."""
    C, S, Q, ev, t0 = rules.C, rules.S, rules.Q, rules.ev, state.t
    s, flags, x, rng, _, _ = carry
    done = (flags & _DONE) != 0
    # Finished lanes sit exactly at t_end; stopped (overflow/negative) lanes keep their clock.
    t = jnp.where(done & ~done0, t_end, jnp.where(done0, t0, t0 + s))
    join = lambda parts, like: jnp.stack(parts).astype(like.dtype) if C else like
    return SSAState(
        t=t, counts=x[:S].T.astype(state.counts.dtype), rng=rng[:4].T, queue=join(buf, state.queue),
        head=join([state.head[k] + x[ev.POPS + k] for k in range(C)], state.head),
        tail=join([state.tail[k] + x[ev.PUSHES + k] for k in range(C)], state.tail),
        events=state.events + x[ev.EVENTS].astype(jnp.uint32),
        overflow=join([jnp.where((flags & (_OVERFLOW << k)) != 0, jnp.maximum(
            state.overflow[k], Q + 1), state.overflow[k]) for k in range(C)], state.overflow),
        negative=(flags & _NEGATIVE) != 0)


def advance(network: Network, state: SSAState, t_end: Float[ArrayLike, "*L"], *,
            block: Count | None = None, inner: Count | None = None,
            tail: Count | None = None, compact: bool = True) -> SSAState:
    """Advance every lane to ``t_end`` (scalar or (L,)), which must not be before any lane's
    clock (a ParameterError, or under jit an ``eqx.error_if`` error); advancing to the current
    time leaves the state as it is. Lanes with no gene copy (free slots, see
    :func:`~jaxtissue.ssa.driver.grow_lanes`) only move their clock. The network's rates are
    shared by all lanes, or (L, R) one row per lane, and so are its thinning factors ((C,) or
    (L, C)).

    Pure and jittable. Loop tuning of batches, speed only (None: :func:`default_tuning`):
    ``block`` (queue window per channel), ``tail`` (delayed initiations per channel held
    between ring writes), ``inner`` (event steps between refills) and ``compact`` (narrow the
    batch to the lanes still going as they finish); a single lane runs its own loop and does
    not use them. Check ``state.overflow`` and ``state.negative`` afterwards (the driver
    :func:`jaxtissue.ssa.simulate` does). To record counts on a grid, :func:`advance_grid`
    is faster for a single lane than a scan of this function.
    """
    L = state.t.shape[0]
    tuning = default_tuning(L)
    W = tuning["block"] if block is None else block
    M = tuning["tail"] if tail is None else tail
    inner = tuning["inner"] if inner is None else inner
    for name, value in (("block", W), ("tail", M), ("inner", inner)):
        check_positive_int(name, value)
    dtype = state.t.dtype
    t0 = state.t
    t_end = _check_forward(t0, jnp.broadcast_to(jnp.asarray(t_end, dtype), (L,)), "t_end")
    if L == 1:
        return _one_lane(network, state, t_end)[0]
    s_end = jnp.maximum(t_end - t0, 0)
    rules = _Rules(network, dtype, state.capacity)
    done0 = s_end <= 0
    carry = _start(rules, state, done0, W, M)
    buf = tuple(state.queue[k] for k in range(rules.C))
    b = _batch(rules, _lane_fields(network, L), L, W, M, inner, compact, t0, s_end, state.head,
               state.tail)
    carry, buf = _run_compacting(b, carry, buf)
    buf = _merge(b, carry, buf)         # the pushes of the last inner loop
    return _finish(rules, state, t_end, done0, carry, buf)


def divide(network: Network, state: SSAState, mother: Int[Array, " k"],
           daughter: Int[Array, " k"], key: PRNGKeyArray) -> SSAState:
    """Cell division (docs/model.md 5): lane ``mother[i]`` divides into itself and lane
    ``daughter[i]``; pairs with a -1 entry are padding and touch no lane.

    Free molecules (species in no gene of ``network.genes``) go to the daughter each with
    probability 1/2, and so does each queued delayed event (FIFO order kept in both). Genes
    are copied: each bound copy of the mother goes to the daughter with probability 1/2, and
    each daughter's other copies are free, so both have the mother's number of copies and the
    molecule held by a bound copy goes with it. Nothing is created or lost.

    Both keep the mother's clock; the daughter gets a fresh random stream from ``key`` and an
    event counter of 0. ``daughter`` lanes are overwritten, and the valid indices must be
    distinct. Per-lane rates belong to the network: the caller sets the daughters' rows there.
    Pure and jittable (k is static).
    """
    Q, C, L = state.capacity, state.queue.shape[0], state.n_lanes
    mother, daughter = jnp.asarray(mother, jnp.int32), jnp.asarray(daughter, jnp.int32)
    k = mother.shape[0]
    valid = (mother >= 0) & (daughter >= 0)
    # -1 would index the last lane: padding reads lane 0 and writes past the end (dropped).
    src = jnp.where(valid, mother, 0)
    to_m, to_d = jnp.where(valid, mother, L), jnp.where(valid, daughter, L)
    put = lambda a, idx, v: a.at[idx].set(v, mode="drop")
    k_counts, k_queue, k_rng = jax.random.split(key, 3)
    n = state.counts[src]
    got = jnp.clip(jax.random.binomial(k_counts, n.astype(state.t.dtype), 0.5).astype(n.dtype),
                   0, n)
    kept = n - got
    for gene in network.genes:
        f, b = network.index(gene.free), network.index(gene.bound)
        copies = n[:, f] + n[:, b]
        got, kept = got.at[:, f].set(copies - got[:, b]), kept.at[:, f].set(copies - kept[:, b])
    counts = put(put(state.counts, to_m, kept), to_d, got)
    slots = jnp.arange(Q)
    queue, head, tail = state.queue, state.head, state.tail
    coins = jax.random.bernoulli(k_queue, 0.5, (C, k, Q))
    for c in range(C):
        h, t = state.head[c, src], state.tail[c, src]
        entries = h[:, None] + slots[None, :]                    # oldest first
        pending = entries < t[:, None]
        times = jnp.take_along_axis(state.queue[c, src], entries % Q, axis=1)
        rows = []
        for keep in (pending & ~coins[c], pending & coins[c]):
            # Stable compaction: the j-th kept event goes to slot j; the rest to the scratch slot.
            dest = jnp.where(keep, jnp.cumsum(keep, axis=1) - 1, Q)
            row = jnp.full((k, Q + 1), jnp.inf, times.dtype)
            rows.append((row.at[jnp.arange(k)[:, None], dest].set(times).at[:, Q].set(jnp.inf),
                         keep.sum(axis=1).astype(head.dtype)))
        (q_mother, n_mother), (q_daughter, n_daughter) = rows
        zero = jnp.zeros((k,), head.dtype)
        queue = queue.at[c].set(put(put(queue[c], to_m, q_mother), to_d, q_daughter))
        head = head.at[c].set(put(put(head[c], to_m, zero), to_d, zero))
        tail = tail.at[c].set(put(put(tail[c], to_m, n_mother), to_d, n_daughter))
    return SSAState(
        t=put(state.t, to_d, state.t[src]), counts=counts,
        rng=put(state.rng, to_d, seed_lanes(k_rng, k)), queue=queue, head=head, tail=tail,
        events=put(state.events, to_d, jnp.zeros((k,), state.events.dtype)),
        overflow=state.overflow.at[:, to_d].set(0, mode="drop"),
        negative=put(state.negative, to_d, False))
