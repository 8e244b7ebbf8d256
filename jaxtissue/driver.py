"""The host side of chunked runs: one chunk loop, progress display, checkpoints, overflow.

Long runs are driven in chunks: a jitted function advances k steps, and :func:`run_chunks`
shows progress, checks the overflow record of the chunk, grows what was full and repeats the
chunk, records outputs, and saves checkpoints between chunks.
"""

from __future__ import annotations

import contextlib
import dataclasses
import signal
import sys
import threading
import time
from collections.abc import Callable, Iterable, Iterator
from pathlib import Path
from typing import Any, TypeVar

from tqdm.auto import tqdm

from .cost import check_remaining, phase
from .errors import CapacityError, Interrupted, ParameterError
from .io import load_checkpoint, save_checkpoint
from .validation import check_nonnegative

T = TypeVar("T")


def progress(iterable: Iterable[T], total: int | None = None, desc: str = "",
             enabled: bool | None = None) -> Iterator[T]:
    """Iterate with a tqdm progress bar on stderr.

    ``enabled=None`` shows the bar only when there is more than one item and stderr is a
    terminal (so logs and CI output stay clean); elsewhere a long run still shows a sign of
    life: one start line, after the second item (the first one compiles) the time per item
    and the expected time to go, then every :data:`LOG_SECONDS` and at the end a line with
    the items done, the time elapsed, the time to go and the items per second. True or False
    force the bar on or off (False: silent).
    """
    meter = _Meter(total, desc, enabled)
    try:
        for item in iterable:
            yield item
            meter.update(1)
    finally:
        meter.close()


# Without a terminal, a progress line (done, elapsed, to go, rate) at most this often.
LOG_SECONDS = 30.0


class _Meter:
    """What :func:`progress` shows, advanced by any number of items at a time (the chunk
    loop's calls cover one or more chunks)."""

    def __init__(self, total: int | None, desc: str, enabled: bool | None, unit: str = "chunk"):
        self.total, self.desc, self.unit = total, desc, unit
        self.bar, self.calls, self.done = None, 0, 0
        self.log = enabled is None and not sys.stderr.isatty() and bool(total) and total >= 3
        if self.log:
            print(f"{desc}: {total} {unit}s", file=sys.stderr, flush=True)
        elif enabled or (enabled is None and sys.stderr.isatty()
                         and (total is None or total > 1)):
            self.bar = tqdm(total=total, desc=desc, leave=False, file=sys.stderr, unit=unit)
        self.clock = self.started = time.monotonic()

    def update(self, n: int) -> None:
        now = time.monotonic()
        self.calls, self.done = self.calls + 1, self.done + n
        if self.bar is not None:
            self.bar.update(n)
        elif self.log and self.calls == 1:
            # The rate is counted from here: the first call compiles.
            self.warm, self.warm_done, self.line = now, self.done, now
        elif self.log and self.calls == 2:
            took = (now - self.clock) / n
            print(f"{self.desc}: {took:.2f} s per {self.unit} after compilation; about "
                  f"{took * (self.total - self.done):.0f} s to go", file=sys.stderr, flush=True)
            self.line = now
        elif self.log and (now - self.line >= LOG_SECONDS or self.done == self.total):
            rate = (self.done - self.warm_done) / max(now - self.warm, 1e-9)
            print(f"{self.desc}: {self.done}/{self.total} {self.unit}s, "
                  f"{now - self.started:.0f} s elapsed, about "
                  f"{(self.total - self.done) / rate:.0f} s to go, {rate:.3g} {self.unit}s/s",
                  file=sys.stderr, flush=True)
            self.line = now
        self.clock = now

    def close(self) -> None:
        if self.bar is not None:
            self.bar.close()


class Checkpoint:
    """The checkpoint file of a chunked run: its carry and outputs so far, saved between chunks.

    ``run`` identifies the run (:func:`jaxtissue.io.fingerprint` of everything that determines
    its result); a file of another run or kind is refused, never overwritten. Saves happen when
    ``every`` seconds of wall clock have passed since the last one, and after the last chunk.
    """

    def __init__(self, path: str | Path, kind: str, run: str, every: float):
        check_nonnegative("checkpoint_every", every)
        self.path, self.kind, self.run, self.every = Path(path), kind, run, float(every)
        self._saved = time.monotonic()
        self.saved: int | None = None     # the chunks done that the file holds, once known

    def load(self, like: Any) -> tuple[Any, int]:
        """The saved tree in the structure of ``like``, or of ``like(chunks_done)`` when it is a
        function (leaves that are jax arrays there come back as jax arrays), and the chunks
        done; (None, 0) without a file."""
        if not self.path.exists():
            return None, 0

        def structure(meta):
            if meta.get("kind") != self.kind or meta.get("run") != self.run:
                raise ParameterError(f"checkpoint {self.path} belongs to another run (different "
                                     "model, start, grid or chunking); remove it or choose "
                                     "another file")
            return like(meta["chunks_done"]) if callable(like) else like

        tree, meta = load_checkpoint(self.path, structure)
        self.saved = int(meta["chunks_done"])
        return tree, self.saved

    def due(self, done: int, total: int) -> bool:
        return done == total or time.monotonic() - self._saved >= self.every

    def save(self, tree: Any, done: int, total: int) -> None:
        save_checkpoint(self.path, tree, {"kind": self.kind, "run": self.run,
                                          "chunks_done": done, "chunks": total})
        self._saved, self.saved = time.monotonic(), done


@dataclasses.dataclass(frozen=True)
class Overflow:
    """A fixed-capacity buffer that a chunk found full.

    Every engine reports its full buffers this way (its ``overflow(state, ...)`` function) and
    makes room with its host-side ``grow(state, overflow)``.

    Attributes:
        buffer: which buffer: ``"queue"`` (SSA event queue), ``"lanes"`` (SSA lanes),
            ``"cells"`` (cell slots of the tissue or the DDE), ``"k_max"`` (sides of a cell's
            vertex ring), ``"table"`` (slow-scale tables).
        needed: the size it needs at least (the engine's ``grow`` may give more).
        where: where it was found full (a lane, a cell, a time), for messages.
        capacity: its size when it was found full.
    """

    buffer: str
    needed: int
    where: str = ""
    capacity: int | None = None

    def __str__(self) -> str:
        size = "" if self.capacity is None else f"capacity {self.capacity}, "
        return (f"{self.where + ': ' if self.where else ''}the {self.buffer} buffer is full "
                f"({size}needs at least {self.needed})")


# A call of the chunk function runs this long at most, about, where the driver may size it
# (``batch``): a signal is handled between two calls, so this bounds the time to stop.
CHUNK_SECONDS = 1.0

_STOP_SIGNALS = (signal.SIGINT, signal.SIGTERM)


@contextlib.contextmanager
def _signals_caught() -> Iterator[list[int]]:
    """SIGINT and SIGTERM recorded (the list gets the signal's number) instead of acted on,
    so the chunk loop stops between two chunks with its checkpoint written; the previous
    handlers are back afterwards. Only the main thread can take signals: elsewhere nothing
    is caught."""
    caught: list[int] = []
    if threading.current_thread() is not threading.main_thread():
        yield caught
        return
    before = {sig: signal.getsignal(sig) for sig in _STOP_SIGNALS}
    for sig in _STOP_SIGNALS:
        signal.signal(sig, lambda signum, frame: caught.append(signum))
    try:
        yield caught
    finally:
        for sig, handler in before.items():
            # None: a handler installed outside Python, which cannot be put back from here.
            signal.signal(sig, signal.SIG_DFL if handler is None else handler)


def run_chunks(state: T, n_chunks: int, advance: Callable[..., tuple[T, Any]], *,
               overflow: Callable[[T, Any], Overflow | None] | None = None,
               grow: Callable[[T, Overflow], T] | None = None,
               record: Callable[..., bool | None] | None = None,
               checkpoint: Checkpoint | None = None,
               snapshot: Callable[[T], Any] | None = None,
               restore: Callable[[Any], T] | None = None,
               like: Any = None,
               place: Callable[[T], T] | None = None,
               batch: int | None = None, chunk_seconds: float = CHUNK_SECONDS,
               desc: str = "run", unit: str = "chunk", progress: bool | None = None) -> T:
    """The chunk loop of every driver: returns the state after ``n_chunks`` chunks.

    A chunk is one call of the jitted ``advance`` between two host checks; each driver says
    how many steps make its chunk (its ``chunk`` argument).

    - ``advance(state, c) -> (new, out)`` runs chunk c (a jitted function). With ``batch``,
      ``advance(state, c, k)`` runs the k chunks c, ..., c + k - 1 in one call (k <= batch,
      the same compiled function for every k), and the loop sizes k so that a call takes
      about ``chunk_seconds`` (measured; it starts at 1 and at most doubles per call).
    - ``overflow(new, out)`` returns an :class:`Overflow` when a buffer was full during the
      chunk (its result is then not valid); ``grow(state, overflow)`` returns the state at the
      chunk's start with room for it (or raises CapacityError), and the chunk is repeated.
      Growth must not change the run, so a grown run equals one that had the room from the
      start. Without ``grow`` a full buffer raises CapacityError.
    - ``record(start, new, out, c)`` (with ``batch``: ``record(start, new, out, c, k)``) keeps
      what the call produced (host side); ``start`` is the state the call started from
      (grown, when it was). A true return value ends the run after it (a failure the driver
      returns as a value), without a checkpoint.
    - ``checkpoint``: saved when due with ``snapshot(state)`` (the carry and everything
      recorded so far); a saved run is resumed with ``restore(tree) -> state``, its structure
      given by ``like`` (a tree, or a function of the chunks done).
    - ``place(state)`` puts a state where the chunks run (e.g. split over devices,
      :func:`jaxtissue.devices.shard_cells`): the start, a restored and a grown state pass
      through it, since growth and loading build new arrays on the default device.
    - SIGINT and SIGTERM (main thread) stop the loop after the call in progress: the
      checkpoint is written, when there is one, and :class:`~jaxtissue.errors.Interrupted`
      is raised.
    - Progress: :func:`progress` (a bar on a terminal; elsewhere a start line and the expected
      time; ``progress=False``: silent); ``unit`` names a chunk in its lines.
    - Inside :func:`jaxtissue.cost.limit` (every command), the rate of the first call after
      compilation sizes the rest, and a run that would exceed the limit is refused there
      (ParameterError; the checkpoint, if any, is written first, so a run that allows it
      resumes).
    """
    place = (lambda s: s) if place is None else place
    # Signals are caught from the start: one that comes while the first chunk compiles stops
    # the run after that chunk.
    with _signals_caught() as caught:
        done = 0
        if checkpoint is not None:
            saved, done = checkpoint.load(like)
            if saved is not None:
                state = restore(saved)
        state = place(state)
        meter = _Meter(n_chunks - done, desc, progress, unit)
        size, start, timed = 1, done, None
        try:
            while done < n_chunks and not caught:
                k = min(size, n_chunks - done)
                clock = time.monotonic()
                # The first call compiles: its phase tells the start-up cost from the rate.
                with phase("chunks" if done > start else "first chunk (compiles)"):
                    while True:
                        new, out = (advance(state, done) if batch is None
                                    else advance(state, done, k))
                        full = None if overflow is None else overflow(new, out)
                        if full is None:
                            break
                        if grow is None:
                            raise CapacityError(f"{full}; use grow=True")
                        state = place(grow(state, full))
                    if batch is not None:
                        took = max(time.monotonic() - clock, 1e-9)
                        size = max(1, min(batch, 2 * k, int(chunk_seconds * k / took)))
                    args = (state, new, out, done) if batch is None else (state, new, out, done,
                                                                          k)
                    if record is not None and record(*args):
                        return new
                state, done = new, done + k
                meter.update(k)
                if timed is None and done > start + k:
                    # The first call after compilation sets the rate the rest will run at.
                    timed = (time.monotonic() - clock) / k
                    try:
                        check_remaining(desc, timed * (n_chunks - done), done, n_chunks, unit)
                    except ParameterError:
                        if checkpoint is not None:    # a rerun that allows it resumes here
                            checkpoint.save(snapshot(state), done, n_chunks)
                        raise
                if checkpoint is not None and checkpoint.due(done, n_chunks):
                    with phase("checkpoints"):
                        checkpoint.save(snapshot(state), done, n_chunks)
        finally:
            meter.close()
        if caught:
            if checkpoint is not None and checkpoint.saved != done:
                checkpoint.save(snapshot(state), done, n_chunks)
            raise Interrupted(caught[0], None if checkpoint is None else checkpoint.path,
                              done, n_chunks, unit)
    return state
