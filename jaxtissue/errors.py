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
