"""The host side of chunked runs: one chunk loop, progress display, checkpoints, overflow.

Long runs are driven in chunks: a jitted function advances k steps, and :func:`run_chunks`
shows progress, checks the overflow record of the chunk, grows what was full and repeats the
chunk, records outputs, and saves checkpoints between chunks.
"""

from __future__ import annotations

import dataclasses
import sys
import time
from pathlib import Path
from typing import Any, Callable, Iterable, Iterator, TypeVar

from .errors import CapacityError, ParameterError
from .io import load_checkpoint, save_checkpoint
from .params import check_nonnegative

T = TypeVar("T")


def progress(iterable: Iterable[T], total: int | None = None, desc: str = "",
             enabled: bool | None = None) -> Iterator[T]:
    """Iterate with a tqdm progress bar on stderr.

    ``enabled=None`` shows the bar only when there is more than one item and stderr is a
    terminal (so logs and CI output stay clean); elsewhere a long run still shows a sign of
    life: one start line, and after the second item (the first one compiles) the time per
    item and the expected time to go. True or False force the bar on or off (False: silent).
    """
    if enabled is None and not sys.stderr.isatty():
        yield from _log_progress(iterable, total, desc)
        return
    if enabled is None:
        enabled = total is None or total > 1
    if not enabled:
        yield from iterable
        return
    from tqdm.auto import tqdm

    yield from tqdm(iterable, total=total, desc=desc, leave=False, file=sys.stderr)


def _log_progress(iterable: Iterable[T], total: int | None, desc: str) -> Iterator[T]:
    """The start line and the expected time of :func:`progress` where stderr is no terminal."""
    if not total or total < 3:
        yield from iterable
        return
    print(f"{desc}: {total} chunks", file=sys.stderr, flush=True)
    clock = time.monotonic()
    for i, item in enumerate(iterable):
        yield item
        if i == 1:
            took = time.monotonic() - clock
            print(f"{desc}: {took:.2f} s per chunk after compilation; about "
                  f"{took * (total - 2):.0f} s to go", file=sys.stderr, flush=True)
        clock = time.monotonic()


# run_chunks takes a ``progress`` flag, as every driver does.
_bar = progress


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
        return tree, int(meta["chunks_done"])

    def due(self, done: int, total: int) -> bool:
        return done == total or time.monotonic() - self._saved >= self.every

    def save(self, tree: Any, done: int, total: int) -> None:
        save_checkpoint(self.path, tree, {"kind": self.kind, "run": self.run,
                                          "chunks_done": done, "chunks": total})
        self._saved = time.monotonic()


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


def run_chunks(state: T, n_chunks: int, advance: Callable[[T, int], tuple[T, Any]], *,
               overflow: Callable[[T, Any], Overflow | None] | None = None,
               grow: Callable[[T, Overflow], T] | None = None,
               record: Callable[[T, T, Any, int], bool | None] | None = None,
               checkpoint: Checkpoint | None = None,
               snapshot: Callable[[T], Any] | None = None,
               restore: Callable[[Any], T] | None = None,
               like: Any = None,
               place: Callable[[T], T] | None = None,
               desc: str = "run", progress: bool | None = None) -> T:
    """The chunk loop of every driver: returns the state after ``n_chunks`` chunks.

    A chunk is one call of the jitted ``advance`` between two host checks; each driver says
    how many steps make its chunk (its ``chunk`` argument).

    - ``advance(state, c) -> (new, out)`` runs chunk c (a jitted function).
    - ``overflow(new, out)`` returns an :class:`Overflow` when a buffer was full during the
      chunk (its result is then not valid); ``grow(state, overflow)`` returns the state at the
      chunk's start with room for it (or raises CapacityError), and the chunk is repeated.
      Growth must not change the run, so a grown run equals one that had the room from the
      start. Without ``grow`` a full buffer raises CapacityError.
    - ``record(start, new, out, c)`` keeps what the chunk produced (host side); ``start`` is
      the state the chunk started from (grown, when it was). A true return value ends the run
      after chunk c (a failure the driver returns as a value), without a checkpoint.
    - ``checkpoint``: saved when due with ``snapshot(state)`` (the carry and everything
      recorded so far); a saved run is resumed with ``restore(tree) -> state``, its structure
      given by ``like`` (a tree, or a function of the chunks done).
    - ``place(state)`` puts a state where the chunks run (e.g. split over devices,
      :func:`jaxtissue.devices.shard_cells`): the start, a restored and a grown state pass
      through it, since growth and loading build new arrays on the default device.
    - Progress: :func:`progress` (a bar on a terminal; elsewhere a start line and the expected
      time; ``progress=False``: silent).
    """
    place = (lambda s: s) if place is None else place
    done = 0
    if checkpoint is not None:
        saved, done = checkpoint.load(like)
        if saved is not None:
            state = restore(saved)
    state = place(state)
    for c in _bar(range(done, n_chunks), total=n_chunks - done, desc=desc, enabled=progress):
        while True:
            new, out = advance(state, c)
            full = None if overflow is None else overflow(new, out)
            if full is None:
                break
            if grow is None:
                raise CapacityError(f"{full}; use grow=True")
            state = place(grow(state, full))
        if record is not None and record(state, new, out, c):
            return new
        state = new
        if checkpoint is not None and checkpoint.due(c + 1, n_chunks):
            checkpoint.save(snapshot(state), c + 1, n_chunks)
    return state
