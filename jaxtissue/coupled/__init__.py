"""The coupled tissue: gene kinetics (deterministic or stochastic), transport of T and the
moving epithelium in one jitted step, driven in chunks from the host."""

from .engines import (Deterministic, Engine, ExactSSA, SlowScaleSSA, engine_type, network_of,
                      start_y_max)
from ..frames import Frames
from .run import CoupledRun, check_frame, run_coupled
from .start import Cycle, lone_cycle
from .step import (KINETICS, VOLUMES, CoupledModel, CoupledState, Coupling, init_state, run_chunk,
                   step)
from .transport import (TRANSPORT, Transfer, check_transport_step, edge_fluxes, edge_hops,
                        transport)

__all__ = ["KINETICS", "TRANSPORT", "VOLUMES", "CoupledModel", "CoupledRun", "CoupledState",
           "Coupling", "Cycle", "Deterministic", "Engine", "ExactSSA", "Frames", "SlowScaleSSA",
           "Transfer", "check_frame", "check_transport_step", "edge_fluxes", "edge_hops",
           "engine_type", "init_state", "lone_cycle", "network_of", "run_chunk", "run_coupled",
           "start_y_max", "step", "transport"]
