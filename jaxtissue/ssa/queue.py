"""Fixed-capacity FIFO queues of delayed completions, one ring buffer per channel and lane.

With one constant delay per channel, events complete in the order they were initiated, so a
channel's pending completion times form a FIFO: a ring buffer ``times[l, 0:Q]`` with counters
``head`` (events completed so far) and ``tail`` (events initiated so far); entry ``i`` lives in
slot ``i % Q`` and ``tail - head`` events are pending. Slot ``Q`` is a scratch slot that
lanes not pushing write to, so a push never needs to read the buffer.

Why the engine's inner loop never touches these buffers: a ``while_loop`` iteration that both
reads the head and writes the tail of the same large buffer with dynamic indices makes XLA
copy the whole buffer every iteration on CPU (measured: 1560 lanes x 256 slots, ~170 us per
iteration). The engine reads the first pending times into a small window
(:func:`head_block`) and appends new ones to a small tail block, and moves data between them
and the ring only between inner loops.
"""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float, Int


def head_block(times: Float[Array, "L Q1"], head: Int[Array, " L"], tail: Int[Array, " L"],
               origin: Float[Array, " L"], size: int):
    """The first ``size`` pending completion times of each lane, relative to ``origin``.

    Returns ``(block (size, L), n_block (L,), frontier (L,))``: ``block[k]`` is the k-th pending
    time (inf past ``n_block``), and ``frontier`` is the time of the first pending event not in
    the block (inf if there is none).
    """
    capacity = times.shape[1] - 1
    offsets = jnp.arange(size + 1, dtype=head.dtype)
    slots = (head[:, None] + offsets[None, :]) % capacity
    got = jnp.take_along_axis(times, slots, axis=1) - origin[:, None]
    pending = (tail - head)[:, None]
    got = jnp.where(offsets[None, :] < pending, got, jnp.inf)
    return got[:, :size].T, jnp.minimum(tail - head, size), got[:, size]


def append(times: Float[Array, "L Q1"], first: Int[Array, " L"], count: Int[Array, " L"],
           values: Float[Array, "L M"]) -> Float[Array, "L Q1"]:
    """Write ``values[l, :count[l]]`` as entries ``first[l], first[l] + 1, ...`` of each lane
    (the rest of ``values`` goes to the scratch slot). The caller checks capacity first."""
    capacity = times.shape[1] - 1
    i = jnp.arange(values.shape[1], dtype=first.dtype)[None, :]
    slot = jnp.where(i < count[:, None], (first[:, None] + i) % capacity, capacity)
    return times.at[jnp.arange(times.shape[0])[:, None], slot].set(values.astype(times.dtype),
                                                                   unique_indices=True)


def regrow(times: Float[Array, "L Q1"], head: Int[Array, " L"], tail: Int[Array, " L"],
           capacity: int) -> Float[Array, "L Q2"]:
    """The same pending events in a ring buffer of a new capacity (>= the pending count):
    (L, Q2) with ``Q2 = capacity + 1``."""
    old = times.shape[1] - 1
    entries = head[:, None] + jnp.arange(capacity, dtype=head.dtype)[None, :]
    src = jnp.take_along_axis(times, entries % old, axis=1)
    src = jnp.where(entries < tail[:, None], src, jnp.inf)
    out = jnp.full((times.shape[0], capacity + 1), jnp.inf, times.dtype)
    rows = jnp.arange(times.shape[0])[:, None]
    return out.at[rows, entries % capacity].set(src)


def pending_times(times: Float[Array, "L Q1"], head: Int[Array, " L"],
                  tail: Int[Array, " L"]) -> list[np.ndarray]:
    """Host helper: the pending completion times of each lane, oldest first."""
    times, head, tail = np.asarray(times), np.asarray(head), np.asarray(tail)
    capacity = times.shape[1] - 1
    return [times[l, np.arange(head[l], tail[l]) % capacity] for l in range(times.shape[0])]
