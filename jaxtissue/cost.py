"""What a long run will cost, known before it starts: its work and its wall time on this machine.

A command counts the work it expects (SSA events, solver steps) and measures the rate at which
this machine does that work with a short calibration of the same engine (a few compiled calls,
a second or two), so that the estimate follows the machine, the engine and its batch size
rather than a constant. :func:`check_cost` announces the estimate and refuses a run above
``max_hours`` (default :data:`MAX_HOURS`) with the estimate and the ways to make it smaller.
"""

from __future__ import annotations

import dataclasses
import sys
import time
from typing import Callable

from .errors import ParameterError

MAX_HOURS = 1.0
"""A run expected to take longer than this is refused unless the caller allows more."""

# A calibration times calls of its work until this much wall clock has passed (after the
# first call, which compiles): long enough to average over a call's jitter, short enough
# that the estimate costs little next to the run.
CALIBRATION_SECONDS = 0.5


@dataclasses.dataclass(frozen=True)
class Cost:
    """The expected work of a run and the rate this machine does it at.

    Attributes:
        work: units of work the run expects (e.g. SSA events, steps).
        unit: what a unit is, plural (``"SSA events"``, ``"steps"``).
        rate: units per second, measured by a calibration.
    """

    work: float
    unit: str
    rate: float

    @property
    def seconds(self) -> float:
        """The expected wall time of the work, in seconds."""
        return self.work / self.rate if self.rate > 0 else float("inf")

    def text(self) -> str:
        return (f"{self.work:.2g} {self.unit}, about {duration(self.seconds)} at "
                f"{self.rate:.3g} {self.unit}/s measured on this machine")


def duration(seconds: float) -> str:
    """A wall time for people: ``42 s``, ``7.5 min``, ``3.2 h``."""
    if seconds < 90:
        return f"{seconds:.0f} s"
    if seconds < 5400:
        return f"{seconds / 60:.1f} min"
    return f"{seconds / 3600:.1f} h"


def measured_rate(call: Callable[[], float], seconds: float = CALIBRATION_SECONDS,
                  most: int = 1000) -> float:
    """Units of work per second of ``call()`` (which does some work, waits for it and returns
    how many units it did): the first call compiles and is not timed, then calls are timed
    until ``seconds`` have passed (at most ``most`` calls)."""
    call()
    done, start = 0.0, time.perf_counter()
    for _ in range(most):
        done += call()
        took = time.perf_counter() - start
        if took >= seconds:
            break
    return done / max(took, 1e-9)


def ssa_rate(network, counts, lanes: int, window: float, pending=None,
             capacity: int = 64) -> float:
    """Events per second of the exact delayed SSA engine on this machine: ``lanes`` lanes of
    ``network`` from ``counts`` ((S,) or (lanes, S)), advanced ``window`` time units per call
    (the run's own window, e.g. the mechanics step), as :func:`measured_rate` times it.
    Start the lanes near the state the run spends its time in (its steady state): the rate
    depends on the counts. ``capacity``: the queues' size; give what the delayed events in
    flight need, since a full queue is grown and the engine compiled again."""
    import jax
    import jax.numpy as jnp
    import numpy as np

    from . import ssa

    counts = np.broadcast_to(np.asarray(counts), (lanes, np.shape(counts)[-1]))
    state = [ssa.init_state(network, counts, jax.random.key(0), capacity=capacity,
                            pending=pending)]
    advance = jax.jit(ssa.advance)

    def call() -> float:
        before = state[0]
        new = advance(network, before, before.t + window)
        if bool(np.asarray(new.overflow).any()):
            new = advance(network, ssa.grow_capacity(before, 2 * before.capacity),
                          before.t + window)
        state[0] = new
        return float(((np.asarray(new.events).astype(np.int64)
                       - np.asarray(before.events).astype(np.int64)) % 2 ** 32).sum())

    return measured_rate(call)


# Events a calibration call makes, about: enough that the call's fixed costs do not count,
# few enough that a call takes a fraction of a second at the engine's ~1e7 events/s.
CALL_EVENTS = 2e6


def cell_ssa_rate(kinetic, cells: int, window: float, events_per_cell: float) -> float:
    """SSA events per second of ``cells`` tissue cells (the auto-repressor with T) on this
    machine, by :func:`ssa_rate` on as many lanes (at most 256: the engine's batch is about
    as efficient from there on) at the uniform steady state, in windows of ``window`` (the
    mechanics step) or shorter ones of :data:`CALL_EVENTS` events, given the expected
    ``events_per_cell`` per unit time. The slow-scale SSA is timed on the exact engine: its
    events are fewer, not much cheaper, so the event count makes the difference."""
    import numpy as np

    from . import ssa
    from .kinetics import lna_params, steady_state

    p = lna_params(kinetic)
    x, theta = (float(v) for v in steady_state(p))
    w = float(p.omega)
    counts = ssa.autorepressor_counts(kinetic, X=round(w * x),
                                      XD=round(w * float(p.delta) * x**2), T=round(w * theta))
    # Productions in flight: about A omega tau per cell, below its mean plus 8 deviations.
    flight = float(kinetic.A) * w * float(kinetic.tau)
    capacity = 1 << max(6, int(np.ceil(np.log2(flight + 8 * np.sqrt(flight) + 8))))
    lanes = min(cells, 256)
    window = min(window, CALL_EVENTS / max(events_per_cell * lanes, 1e-300))
    return ssa_rate(ssa.autorepressor(kinetic, with_T=True), counts, lanes, window,
                    capacity=capacity)


def check_cost(what: str, cost: Cost, max_hours: float | None, fix: str) -> None:
    """Refuse ``what`` (a ParameterError naming the estimate and ``fix``, the ways to make
    it smaller) when ``cost`` exceeds ``max_hours`` (None: :data:`MAX_HOURS`); else print the
    estimate on stderr, one line."""
    limit = MAX_HOURS if max_hours is None else float(max_hours)
    if not limit > 0:
        raise ParameterError(f"--max-hours must be a positive number, got {max_hours!r}")
    if not cost.seconds <= limit * 3600:
        raise ParameterError(f"{what} would need about {cost.text()}; refused above "
                             f"{limit:g} h: {fix}, or --max-hours H to allow it")
    print(f"{what}: expects {cost.text()}", file=sys.stderr, flush=True)
