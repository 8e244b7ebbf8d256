"""The stochastic engine: reaction networks, the batched exact delayed SSA, its host driver."""

from .driver import Record, check_grid, grow_capacity, grow_lanes, simulate
from .engine import SSAState, advance, advance_grid, divide, init_state
from .network import Gene, Network, Reaction, autorepressor, autorepressor_counts

__all__ = ["Gene", "Network", "Reaction", "Record", "SSAState", "advance", "advance_grid",
           "autorepressor", "autorepressor_counts", "check_grid", "divide", "grow_capacity",
           "grow_lanes", "init_state", "simulate"]
