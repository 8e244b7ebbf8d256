"""Timing helper shared by the benchmark scripts (run as ``python benchmarks/NAME.py``, so this
folder is on the import path)."""

from __future__ import annotations

import time

import jax


def best(fn, repeats: int = 3) -> float:
    """Fastest of ``repeats`` timed calls after one untimed (compiling) call, seconds: the least
    disturbed call on a shared machine."""
    jax.block_until_ready(fn())
    out = []
    for _ in range(repeats):
        t = time.perf_counter()
        jax.block_until_ready(fn())
        out.append(time.perf_counter() - t)
    return min(out)
