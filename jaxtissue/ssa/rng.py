"""Per-lane random streams for the SSA: xoshiro128+ in uint32 arithmetic, seeded by jax.random.

Why not ``jax.random`` inside the event loop: its threefry generator yields about 18M uniforms/s
on the project's CPU, which would cap the engine at about 9M events/s (two uniforms per event).
xoshiro128+ (Blackman & Vigna, "Scrambled linear pseudorandom number generators", 2018) costs
a handful of shifts and xors per draw. Each lane keeps its own 128-bit state, so lanes are
independent streams and a lane's sequence does not depend on how many lanes run beside it.

Seeding: lane ``i`` of ``seed_lanes(key, n)`` takes its state from ``jax.random.split(key, n)[i]``
(128 random bits; the all-zero state, which xoshiro cannot leave, is replaced). Streams of
different lanes are therefore as independent as jax.random's keys.

Uniforms use the top 24 bits of xoshiro128+'s output (its low bits are weaker, the high ones
pass BigCrush): u = (k + 1) / 2^24 with k in [0, 2^24), so u lies in (0, 1] and -log(u) is finite.
The engine's statistical tests (DSMTS-style z and y scores) validate the generator in use.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from jaxtyping import Array, Float, PRNGKeyArray, UInt32

_SCALE = 2.0 ** -24


def seed_lanes(key: PRNGKeyArray, n: int) -> UInt32[Array, "n 4"]:
    """Independent xoshiro128 states for ``n`` lanes, derived from one jax key."""
    keys = jax.random.split(key, n)
    state = jax.vmap(lambda k: jax.random.bits(k, (4,), jnp.uint32))(keys)
    zero = jnp.all(state == 0, axis=-1, keepdims=True)
    return jnp.where(zero, jnp.array([1, 2, 3, 4], jnp.uint32), state)


def _rotl(x, k: int):
    return (x << k) | (x >> (32 - k))


def next_uniform_words(words, dtype):
    """One xoshiro128+ step on the state held as four separate uint32 lane arrays: the new
    four words and a uniform in (0, 1]."""
    s0, s1, s2, s3 = words
    out = s0 + s3
    t = s1 << 9
    s2 = s2 ^ s0
    s3 = s3 ^ s1
    s1 = s1 ^ s2
    s0 = s0 ^ s3
    s2 = s2 ^ t
    s3 = _rotl(s3, 11)
    u = ((out >> 8) + 1).astype(dtype) * _SCALE
    return (s0, s1, s2, s3), u


def next_uniform(s: UInt32[Array, "4 *lanes"], dtype) -> tuple[UInt32[Array, "4 *lanes"],
                                                                 Float[Array, "*lanes"]]:
    """One xoshiro128+ step per lane (state word-first): the new state and a uniform in (0, 1]."""
    words, u = next_uniform_words(tuple(s[i] for i in range(4)), dtype)
    return jnp.stack(words), u
