"""The stochastic engine: reaction networks, the batched exact delayed SSA, its host driver."""

from .driver import Record, check_grid, grow_capacity, simulate
from .engine import SSAState, advance, init_state
from .network import Network, Reaction, autorepressor, autorepressor_counts

__all__ = ["Network", "Reaction", "Record", "SSAState", "check_grid", "grow_capacity", "simulate", "advance", "autorepressor", "autorepressor_counts",
           "init_state"]
