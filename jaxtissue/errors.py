"""Exceptions raised by jaxtissue.

Every error a user can cause names the parameter (or cell, lane, queue) and the offending value.
"""


class ParameterError(ValueError):
    """A parameter, option or input array is invalid; the message names it and its value."""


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
