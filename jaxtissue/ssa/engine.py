"""The batched exact delayed SSA (delay-rejection method), one lane per cell x seed.

Method (Bratsun et al., PNAS 102 (2005) 14593; Barrio et al., PLoS Comput. Biol. 2 (2006) e117):
at time t with propensities a and a0 = sum(a), draw a waiting time dt ~ Exp(a0). If a queued
delayed completion falls before t + dt, jump to it, apply it and discard dt (memorylessness
makes this exact); otherwise fire reaction j with probability a_j / a0 at t + dt, and if j is
delayed, queue its completion at t + dt + tau_j. A lane stops at ``t_end`` when the next
event (reaction or completion) would fall at or after it: the state at time t is the state
after all events strictly before t (never snapped to a grid), and the discarded waiting time
is redrawn on the next call.

Lanes are independent: each has its own clock, counts, random stream, queues and event
counter; :func:`advance` moves every lane to ``t_end`` and is pure and shape-static, so it runs
under ``jit`` and ``vmap`` and can be called in short steps (the coupled tissue changes T counts
between steps). A lane's trajectory depends only on its own state and the sequence of
``t_end`` values it is advanced to, not on the other lanes, the queue capacity or the loop
tuning (``block``, ``inner``).

Loop structure: an outer ``while_loop`` refills each lane's head block (the first ``block``
pending completions, see :mod:`.queue`), then an inner loop runs up to ``inner`` event steps
that only read the head block and only append to the ring buffer. A lane whose next completion
is not in its head block (it consumed the block and more events are pending) waits for the
next refill; it does not draw random numbers while waiting.

Time precision: inside a call, time is measured from each lane's start time, so waiting times
of ~1e-6 are not lost against a large clock in float32.
"""

from __future__ import annotations

from typing import Any, Mapping

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Bool, Float, Int, PRNGKeyArray, UInt32

from ..errors import ParameterError
from ..params import check_count, check_finite
from . import queue as q
from .network import Network
from .rng import next_uniform, seed_lanes


def _materialise(fn, args, pred):
    """``fn(*args)`` inside a conditional, so that XLA stores its outputs once.

    Without it, XLA's CPU fusion recomputes the propensities and random draws inside the fusion
    of every state update that uses them (measured several times slower at 1560 lanes).
    ``pred`` false (no lane active) gives all-False flags at no cost."""
    def skip(*a):
        out = jax.eval_shape(fn, *a)
        return jax.tree.map(lambda o: jnp.zeros(o.shape, o.dtype), out)

    return jax.lax.cond(pred, fn, skip, *args)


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


def init_state(network: Network, counts: Any, key: PRNGKeyArray, lanes: int | None = None,
               t0: Any = 0.0, capacity: int = 64, dtype=None,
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
            before t0 (a start consistent with a history, MODEL.md section 6). Times are (n,)
            for every lane or (L, n) per lane, increasing along n, padded at the end with inf,
            each in [t0, t0 + delay]. The capacity grows to hold them if needed.
    """
    check_count("counts", counts)
    arr = np.asarray(counts)
    if arr.ndim not in (1, 2) or arr.shape[-1] != network.n_species:
        raise ParameterError(f"counts must have shape (S,) or (L, S) with S = "
                             f"{network.n_species} species {network.species}, got shape {arr.shape}")
    if lanes is None:
        lanes = arr.shape[0] if arr.ndim == 2 else 1
    if not isinstance(lanes, (int, np.integer)) or lanes < 1:
        raise ParameterError(f"lanes must be a positive integer, got {lanes!r}")
    if arr.ndim == 2 and arr.shape[0] != lanes:
        raise ParameterError(f"counts has {arr.shape[0]} lanes but lanes={lanes}")
    if not isinstance(capacity, (int, np.integer)) or capacity < 1:
        raise ParameterError(f"capacity must be a positive integer, got {capacity!r}")
    check_finite("t0", t0)
    dtype = jnp.zeros(()).dtype if dtype is None else jnp.dtype(dtype)
    C = network.n_channels
    queued = _pending_times(network, pending, lanes, t0)
    filled = [np.isfinite(q).sum(axis=1) for q in queued]
    capacity = max([capacity] + [int(f.max(initial=0)) for f in filled])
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


def advance(network: Network, state: SSAState, t_end: Float[Array, "*L"], *, block: int = 16,
            inner: int = 16, unroll: int = 2) -> SSAState:
    """Advance every lane to ``t_end`` (scalar or (L,)); lanes already past it are unchanged.

    Pure and jittable. ``block`` (head-block size), ``inner`` (event steps per refill) and
    ``unroll`` (steps per loop iteration) tune speed only. Check ``state.overflow`` and
    ``state.negative`` afterwards (the driver :func:`jaxtissue.ssa.simulate` does).
    """
    L = state.t.shape[0]
    C = network.n_channels
    S = network.n_species
    R = network.n_reactions
    dtype = state.t.dtype
    Q = state.capacity
    t0 = state.t
    t_end = jnp.broadcast_to(jnp.asarray(t_end, dtype), (L,))
    s_end = jnp.maximum(t_end - t0, 0)
    delays = network.delays.astype(dtype)
    inf = jnp.asarray(jnp.inf, dtype)

    change_now = jnp.asarray(np.asarray(network.change_now, np.int32).reshape(R, S).T)
    change_late = jnp.asarray(np.asarray(network.change_late, np.int32).reshape(C, S).T)
    channel = jnp.asarray(np.asarray(network.channel, np.int32))

    def lane_active(done, stalled, neg, ovf):
        act = ~(done | stalled | neg)
        for k in range(C):
            act = act & (ovf[k] == 0)
        return act

    def decide(s, x, rng, t_comp, active):
        """Draw the next reaction and decide each lane's event: (j, rng, t_react, flags)."""
        a = network.propensities(x.astype(dtype))
        cum = jnp.cumsum(a, axis=0)
        a0 = cum[-1]
        rng2, u1 = next_uniform(rng, dtype)
        rng2, u2 = next_uniform(rng2, dtype)
        t_react = s + jnp.where(a0 > 0, -jnp.log(u1) / jnp.where(a0 > 0, a0, 1), inf)
        comp = active & (t_comp < jnp.minimum(t_react, s_end))
        react = active & ~comp & (t_react < s_end)
        finish = active & ~comp & ~react
        # Reaction j fires when cum[j-1] < u2 a0 <= cum[j]; since u2 a0 <= a0 = cum[-1], j < R
        # and a zero-propensity reaction is never chosen.
        j = jnp.minimum(jnp.sum((cum < (u2 * a0)[None]).astype(jnp.int32), axis=0), R - 1)
        return j, rng2, t_react, comp, react, finish

    def step(carry, blk):
        (s, x, rng, hp, extra, frontier, tail, buf, events, ovf, neg, done, stalled) = carry
        block_t, n_block, head0 = blk
        active = lane_active(done, stalled, neg, ovf)
        # Next pending completion per channel: in the head block, else the frontier.
        t_comp = jnp.full((L,), inf)
        which = jnp.zeros((L,), jnp.int32)
        for k in range(C):
            in_blk = jnp.take_along_axis(block_t[k], jnp.minimum(hp[k], block - 1)[None], 0)[0]
            nxt = jnp.where(hp[k] < n_block[k], in_blk, frontier[k])
            which = jnp.where(nxt < t_comp, k, which)
            t_comp = jnp.minimum(t_comp, nxt)
        j, rng2, t_react, comp, react, finish = _materialise(
            decide, (s, x, rng, t_comp, active), jnp.any(active))
        chan = channel[j]
        new_ovf, push = [], []
        fired = react
        for k in range(C):
            want = react & (chan == k)
            full = want & (tail[k] - (head0[k] + hp[k] + extra[k]) >= Q)
            new_ovf.append(jnp.where(full, Q + 1, ovf[k]))
            push.append(want & ~full)
            fired = fired & ~full
        dx = jnp.where(fired[None], jnp.take(change_now, j, axis=1), 0)
        if C:
            dx = dx + jnp.where(comp[None], jnp.take(change_late, which, axis=1), 0)
        x = x + dx
        new_hp, new_extra, new_front, new_tail, new_buf = [], [], [], [], []
        stalled_now = stalled
        for k in range(C):
            when = t_react + delays[k]
            # The queue past the head block is empty: the new event is the frontier.
            fr = jnp.where(push[k] & (tail[k] == head0[k] + n_block[k] + extra[k]), when,
                           frontier[k])
            pop = comp & (which == k)
            in_block = hp[k] < n_block[k]
            pf = pop & ~in_block
            ex = extra[k] + pf.astype(jnp.int32)
            tl = tail[k] + push[k].astype(jnp.int32)
            # After popping the frontier, the next pending event is not known until the refill.
            stalled_now = stalled_now | (pf & (tl > head0[k] + n_block[k] + ex))
            new_front.append(jnp.where(pf, inf, fr))
            new_hp.append(hp[k] + (pop & in_block).astype(jnp.int32))
            new_extra.append(ex)
            new_tail.append(tl)
            new_buf.append(q.push(buf[k], tail[k], push[k], t0 + when))
        s = jnp.where(comp, t_comp, jnp.where(fired, t_react, jnp.where(finish, s_end, s)))
        rng = jnp.where(active[None], rng2, rng)
        events = events + (comp | fired).astype(jnp.uint32)
        neg = neg | (active & jnp.any(x < 0, axis=0))
        done = done | finish
        return (s, x, rng, tuple(new_hp), tuple(new_extra), tuple(new_front), tuple(new_tail),
                tuple(new_buf), events, tuple(new_ovf), neg, done, stalled_now)

    def outer_body(c):
        s, x, rng, head, tail, buf, events, ovf, neg, done = c
        blocks = [q.head_block(buf[k], head[k], tail[k], t0, block) for k in range(C)]
        block_t = tuple(b[0] for b in blocks)
        n_block = tuple(b[1] for b in blocks)
        frontier = tuple(b[2] for b in blocks)
        zeros = tuple(jnp.zeros((L,), jnp.int32) for _ in range(C))
        blk = (block_t, n_block, head)
        carry = (s, x, rng, zeros, zeros, frontier, tail, buf, events, ovf, neg, done,
                 jnp.zeros((L,), bool))

        def inner_cond(ic):
            i, carry = ic
            (s, x, rng, hp, extra, frontier, tail, buf, events, ovf, neg, done, stalled) = carry
            return (i < inner) & jnp.any(lane_active(done, stalled, neg, ovf))

        def inner_body(ic):
            i, carry = ic
            for _ in range(unroll):
                carry = step(carry, blk)
            return i + unroll, carry

        _, carry = jax.lax.while_loop(inner_cond, inner_body, (0, carry))
        (s, x, rng, hp, extra, frontier, tail, buf, events, ovf, neg, done, _) = carry
        head = tuple(head[k] + hp[k] + extra[k] for k in range(C))
        return (s, x, rng, head, tail, buf, events, ovf, neg, done)

    def outer_cond(c):
        s, x, rng, head, tail, buf, events, ovf, neg, done = c
        return jnp.any(lane_active(done, jnp.zeros_like(done), neg, ovf))

    done0 = s_end <= 0
    # Per-channel arrays travel as tuples: stacking them inside the loop would copy the queues.
    split = lambda a: tuple(a[k] for k in range(C))
    init = (jnp.zeros((L,), dtype), state.counts.T, state.rng.T, split(state.head),
            split(state.tail), split(state.queue), state.events, split(state.overflow),
            state.negative, done0)
    s, x, rng, head, tail, buf, events, ovf, neg, done = jax.lax.while_loop(
        outer_cond, outer_body, init)
    join = lambda parts, like: jnp.stack(parts) if C else like
    # Finished lanes sit exactly at t_end; stopped (overflow/negative) lanes keep their clock.
    t = jnp.where(done & ~done0, t_end, jnp.where(done0, t0, t0 + s))
    return SSAState(t=t, counts=x.T, rng=rng.T, queue=join(buf, state.queue),
                    head=join(head, state.head), tail=join(tail, state.tail), events=events,
                    overflow=join(ovf, state.overflow), negative=neg)


def divide(state: SSAState, parent: Int[Array, " k"], child: Int[Array, " k"],
           key: PRNGKeyArray) -> SSAState:
    """Split lanes at cell division (MODEL.md 5): each molecule of lane ``parent[i]`` and each
    of its queued delayed events goes to lane ``child[i]`` with probability 1/2, independently.

    Both daughters keep the parent's clock; their queues keep FIFO order (rewritten from slot 0);
    the child gets a fresh random stream from ``key`` and an event counter of 0. ``child`` lanes
    are overwritten, and all indices must be distinct. Pure and jittable (k is static).
    """
    Q = state.capacity
    C = state.queue.shape[0]
    k_counts, k_queue, k_rng = jax.random.split(key, 3)
    n = state.counts[parent]
    to_child = jax.random.binomial(k_counts, n.astype(state.t.dtype), 0.5).astype(n.dtype)
    to_child = jnp.clip(to_child, 0, n)
    counts = state.counts.at[parent].set(n - to_child).at[child].set(to_child)
    slots = jnp.arange(Q)
    queue, head, tail = state.queue, state.head, state.tail
    coins = jax.random.bernoulli(k_queue, 0.5, (C, parent.shape[0], Q))
    for c in range(C):
        h, t = state.head[c, parent], state.tail[c, parent]
        entries = h[:, None] + slots[None, :]                    # oldest first
        pending = entries < t[:, None]
        times = jnp.take_along_axis(state.queue[c, parent], entries % Q, axis=1)
        rows = []
        for keep in (pending & ~coins[c], pending & coins[c]):
            # Stable compaction: the j-th kept event goes to slot j; the rest to the scratch slot.
            dest = jnp.where(keep, jnp.cumsum(keep, axis=1) - 1, Q)
            row = jnp.full((parent.shape[0], Q + 1), jnp.inf, times.dtype)
            rows.append((row.at[jnp.arange(parent.shape[0])[:, None], dest].set(times)
                         .at[:, Q].set(jnp.inf), keep.sum(axis=1).astype(head.dtype)))
        (q_parent, n_parent), (q_child, n_child) = rows
        queue = queue.at[c, parent].set(q_parent).at[c, child].set(q_child)
        head = head.at[c, parent].set(0).at[c, child].set(0)
        tail = tail.at[c, parent].set(n_parent).at[c, child].set(n_child)
    return SSAState(
        t=state.t.at[child].set(state.t[parent]), counts=counts,
        rng=state.rng.at[child].set(seed_lanes(k_rng, parent.shape[0])), queue=queue,
        head=head, tail=tail, events=state.events.at[child].set(0),
        overflow=state.overflow.at[:, child].set(0),
        negative=state.negative.at[child].set(False))
