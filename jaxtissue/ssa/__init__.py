"""The stochastic engine: reaction networks, the batched exact delayed SSA, its host driver."""

from .driver import SSARun, grow, grow_capacity, grow_lanes, overflow, simulate
from .engine import SSAState, advance, advance_grid, divide, init_state, lane_axes
from .network import Gene, Network, Reaction, autorepressor, autorepressor_counts
from .slow_scale import (FastLaw, FastState, SlowScaleRecord, fast_law, sample_fast_state,
                         simulate_slow_scale, slow_scale_network)

__all__ = ["FastLaw", "FastState", "Gene", "Network", "Reaction", "SSARun", "SSAState",
           "SlowScaleRecord", "advance", "advance_grid", "autorepressor", "autorepressor_counts",
           "divide", "fast_law", "grow", "grow_capacity", "grow_lanes", "init_state", "lane_axes",
           "overflow", "sample_fast_state", "simulate", "simulate_slow_scale",
           "slow_scale_network"]
