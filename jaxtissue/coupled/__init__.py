"""The coupled tissue: gene kinetics (deterministic or stochastic), transport of T and the
moving epithelium in one jitted step, driven in chunks from the host."""

from .run import CoupledRun, check_frame, run_coupled
from .start import Cycle, lone_cycle
from .step import (KINETICS, VOLUMES, Coupling, CoupledState, init_state, network_of, run_chunk,
                   sharing_of, step)
from .transport import (TRANSPORT, Transfer, check_transport_step, edge_fluxes, edge_hops,
                        transport)

__all__ = ["KINETICS", "TRANSPORT", "VOLUMES", "CoupledRun", "Coupling", "CoupledState", "Cycle",
           "Transfer", "check_frame", "check_transport_step", "edge_fluxes", "edge_hops",
           "init_state", "lone_cycle", "network_of", "run_chunk", "run_coupled", "sharing_of",
           "step", "transport"]
