"""Exceptions raised by jaxtissue.

Every error a user can cause names the parameter (or cell, lane, queue) and the offending value.
"""

import re
import signal as signals
from collections.abc import Callable

# An argument's name in a ParameterError's message, marked `name`, or `name`= before a value.
_NAMED = re.compile(r"`([^`]+)`(=?)")


class ParameterError(ValueError):
    """A parameter, option or input array is invalid; the message names it and its value.

    The message marks the names of a function's arguments with backquotes, as in
    `` `t1` must be > 0 `` or `` `max_hours`=H `` (a name and its value), so that a caller
    that gives them under other names (the command line, as its flags) can say them its way
    (:meth:`spelled`); ``str()`` shows the Python names: ``t1 must be > 0``, ``max_hours=H``.
    """

    def __str__(self) -> str:
        return self.spelled(lambda name: None)

    def spelled(self, other: Callable[[str], str | None]) -> str:
        """The message with each marked argument named ``other(name)`` (a flag, followed by
        its value after a space), or by its Python name where that returns None."""
        def say(m: re.Match) -> str:
            alias = other(m[1])
            if alias is None:
                return m[1] + m[2]
            return alias + (" " if m[2] else "")
        return _NAMED.sub(say, str(self.args[0]) if self.args else "")


class CapacityError(RuntimeError):
    """A fixed-capacity buffer (event queue, cell or vertex array) would overflow.

    Raised by host drivers after a chunk reports an overflow flag and growth is disabled or
    impossible. The message says which buffer, which lane or cell, and the capacity needed.
    """


class TissueError(RuntimeError):
    """The tissue mesh became invalid during a run (an inverted or non-simple cell, or
    inconsistent edges).

    Raised by :func:`jaxtissue.tissue.run_tissue` when its check after a chunk fails; the
    message names the first step after which the mesh is invalid and the offending cell.

    Attributes:
        step: index of that step (the mesh is invalid after it; it was valid before it).
        t: the time at the end of that step.
    """

    def __init__(self, message: str, step: int, t: float):
        super().__init__(message)
        self.step = step
        self.t = t


class SolverError(RuntimeError):
    """A solver's state became NaN or infinite during a run (e.g. an Euler step beyond the
    stability bound, or parameters large enough to overflow float32).

    Raised by the drivers with ``throw=True`` (the default; :func:`jaxtissue.dde.solve_chunked`,
    :func:`jaxtissue.dde.solve`, the coupled run); with ``throw=False`` the failure comes back
    as the result's status. The message names the time and the cell.

    Attributes:
        t: the first time at which the state was not finite (for the coupled run: the frame
            by which it was).
        cell: the cell (slot) where it was not finite.
    """

    def __init__(self, message: str, t: float, cell: int):
        super().__init__(message)
        self.t = t
        self.cell = cell


class Interrupted(KeyboardInterrupt):
    """A run stopped by SIGINT or SIGTERM between two chunks (a KeyboardInterrupt, so code
    that stops on Ctrl-C stops on it too).

    Raised by :func:`jaxtissue.driver.run_chunks` after the call in progress, once the
    checkpoint (when the run has one) holds everything done so far.

    Attributes:
        signal: the signal's number (``signal.SIGINT`` or ``signal.SIGTERM``).
        checkpoint: the checkpoint file the run can be resumed from, or None.
        done, total: the chunks done and the chunks of the whole run.
        unit: what a chunk is (e.g. ``"frame"``), for messages.
    """

    def __init__(self, signal: int, checkpoint, done: int, total: int, unit: str = "chunk"):
        self.signal, self.checkpoint = int(signal), checkpoint
        self.done, self.total, self.unit = int(done), int(total), unit
        self.name = signals.Signals(self.signal).name
        where = ("no checkpoint was asked for" if checkpoint is None else
                 f"checkpoint {checkpoint} holds it: the same call again resumes")
        super().__init__(f"stopped by {self.name} after {self.done} of {self.total} "
                         f"{unit}s; {where}")

    def __str__(self) -> str:
        return self.args[0]
