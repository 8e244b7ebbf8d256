"""The coupled tissue: gene kinetics, transport of T and the moving mesh in one step.

One step of the mechanics time dt (``TissueParams.dt``, 0.05), in the paper's order:

1. kinetics over dt with the geometry frozen: deterministic, dt / ``Coupling.dt`` steps of Eqs.
   10-11 with the current edge lengths L_ij; stochastic, every cell's lane of the exact delayed
   SSA (reactions 1-10) advanced to t + dt;
2. stochastic only: transport of T between neighbours (Eq. 12 or hopping, :mod:`.transport`);
3. mechanics (Eq. 2 with the random force) and one T1 pass, which give the next step's
   neighbours and edge lengths;
4. when ``TissueParams.division`` is on: growth of the reference areas and division, each
   daughter's kinetic state shared out from the mother's.

Cell slots are shared by the three parts: slot c of the mesh is lane c of the SSA and cell c of
the delay solver, and one alive mask (the mesh's) says which slots hold a cell. A dead slot is
inert: no gene and no molecule in the SSA (so no event), zero derivative in the delay solver,
and no edge in the mesh.
"""

from __future__ import annotations

from typing import Any

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Bool, Int, PRNGKeyArray

from .. import dde, ssa
from ..errors import ParameterError
from ..params import KineticParams, TissueParams
from ..tissue import run as tissue_run
from ..tissue.run import StepRecord, TissueState, no_divisions
from ..tissue.run import step as tissue_step
from ..validation import check_option, check_positive_int
from . import start
from .engines import Engine, engine_type
from .transport import TRANSPORT

KINETICS = ("deterministic", "stochastic")
SSA_METHODS = ("exact", "slow-scale")
METHODS = dde.METHODS
VOLUMES = ("area", "fixed")


class Coupling(eqx.Module):
    """How the parts of a coupled run are put together (every field static).

    Attributes:
        kinetics: ``"deterministic"`` (Eqs. 10-11, default) or ``"stochastic"`` (reactions
            1-10 by the exact delayed SSA, and Eq. 12).
        method: the delay solver's step, ``"euler"`` (the paper's, default) or ``"rk4"``.
        dt: the delay solver's step (time units); must divide the mechanics step and tau.
            Default 0.005.
        transport: ``"conservative"`` (default) or ``"paper"``: how Eq. 12 rounds; or
            ``"hopping"``: each molecule of T hops to a neighbour with probability
            dt alpha L_ij, unrounded (stochastic; :mod:`.transport`).
        volume: ``"area"`` (default: a cell's system size follows its reference area, so
            daughters copy the mother's concentrations) or ``"fixed"`` (every cell has system
            size omega; daughters share the mother's molecules). Matters only with division.
        mechanics: move the tissue (default True); False keeps the initial mesh, a static
            lattice.
        ssa: the stochastic kinetics' method, ``"exact"`` (reactions 1-10, default) or
            ``"slow-scale"`` (only the slow reactions, with propensities averaged over the fast
            reactions' stationary law given Y = X + 2 XD + 2 D1 + D1T; see
            :mod:`jaxtissue.ssa.slow_scale`). With division it needs ``volume="fixed"``.
        max_divisions: at most this many divisions per step (default 8); more wait.
    """

    kinetics: str = eqx.field(default="deterministic", static=True)
    method: str = eqx.field(default="euler", static=True)
    dt: float = eqx.field(default=0.005, static=True)
    transport: str = eqx.field(default="conservative", static=True)
    volume: str = eqx.field(default="area", static=True)
    mechanics: bool = eqx.field(default=True, static=True)
    ssa: str = eqx.field(default="exact", static=True)
    max_divisions: int = eqx.field(default=8, static=True)

    def __check_init__(self):
        check_option("kinetics", self.kinetics, KINETICS)
        check_option("method", self.method, METHODS)
        check_option("transport", self.transport, TRANSPORT)
        check_option("volume", self.volume, VOLUMES)
        check_option("ssa", self.ssa, SSA_METHODS)
        if not (isinstance(self.dt, (int, float)) and self.dt > 0):
            raise ParameterError(f"dt must be a positive number, got {self.dt!r}")
        check_positive_int("max_divisions", self.max_divisions)

    def substeps(self, tissue: TissueParams) -> int:
        """Delay-solver steps per mechanics step, checked to be a positive integer."""
        ratio = float(tissue.dt) / self.dt
        n = int(round(ratio))
        if n < 1 or abs(ratio - n) > 1e-9 * ratio:
            raise ParameterError(f"the kinetic step dt={self.dt!r} must divide the mechanics "
                                 f"step {float(tissue.dt)!r}")
        return n

    def check(self, kinetic: KineticParams, tissue: TissueParams) -> None:
        """Refuse combinations that are not defined (clear errors, before any work)."""
        self.substeps(tissue)
        if self.kinetics == "deterministic":
            dde.steps_per_delay(kinetic.tau, self.dt)
        if self.slow_scale and tissue.division and self.volume != "fixed":
            raise ParameterError(f"division with ssa='slow-scale' needs volume='fixed', got "
                                 f"volume={self.volume!r}: the fast law is tabulated for one "
                                 "system size, and under 'area' each cell's follows its area")

    @property
    def slow_scale(self) -> bool:
        """Whether the kinetics is the slow-scale SSA."""
        return self.kinetics == "stochastic" and self.ssa == "slow-scale"


class CoupledState(eqx.Module):
    """State of a coupled run: the tissue, the kinetics of every cell slot, the lineage.

    Attributes:
        tissue: the mesh, reference areas and counters (``tissue.step`` counts the steps).
        kinetics: a :class:`~jaxtissue.dde.DDEState` with ``y = (x, theta)`` of shape (C,)
            each (deterministic) or an :class:`~jaxtissue.ssa.SSAState` with C lanes.
        mother: (C,) int32, the slot of each cell's mother at its birth; -1 for the cells of
            the start (and for dead slots).
        drift: () int32, change of the total T made by the transport so far (0 in the
            conservative and hopping modes).
        negative: () bool, a T count went negative in a transfer (the run is not valid).
    """

    tissue: TissueState
    kinetics: dde.DDEState | ssa.SSAState
    mother: Int[Array, " C"]
    drift: Int[Array, ""]
    negative: Bool[Array, ""]


class CoupledModel(eqx.Module):
    """Everything a coupled step needs beside its state and key, derived once: the
    parameters, the options, the kinetics engine (:mod:`.engines`: the network of one cell,
    the slow-scale tables) and the delay-solver steps per mechanics step.

    Build it with :meth:`build`; the numbers (parameters, rates, tables) are array leaves, so
    a new value runs the compiled step again, and the options, shapes and ``n_sub`` are static.

    Attributes:
        kinetic, tissue, coupling: the run's parameters and options.
        engine: the kinetics engine, of the type the options name (:func:`.engines.engine_type`).
        n_sub: delay-solver steps per mechanics step (:meth:`Coupling.substeps`).
    """

    kinetic: KineticParams
    tissue: TissueParams
    coupling: Coupling = eqx.field(static=True)
    engine: Engine
    n_sub: int = eqx.field(static=True)

    @classmethod
    def build(cls, kinetic: KineticParams, tissue: TissueParams, coupling: Coupling, *,
              network: Any = None, y_max: int | None = None) -> "CoupledModel":
        """The model of a run (host function): ``network`` replaces the default SSA network
        of one cell (stochastic kinetics), ``y_max`` sizes the slow-scale tables."""
        engine = engine_type(coupling).build(kinetic, tissue, coupling, network=network,
                                             y_max=y_max)
        return cls(kinetic, tissue, coupling, engine, coupling.substeps(tissue))

    @classmethod
    def stepping(cls, kinetic: KineticParams, tissue: TissueParams, coupling: Coupling,
                 network: Any, y_max: int | None, n_sub: int) -> "CoupledModel":
        """The model of runs that only step, from parameters and a network that may be traced
        (a vmapped batch of runs; ``n_sub`` from :meth:`Coupling.substeps` on the host): see
        :meth:`.engines.Engine.stepping`."""
        engine = engine_type(coupling).stepping(tissue, coupling, network, y_max)
        return cls(kinetic, tissue, coupling, engine, n_sub)

    def with_tables(self, y_max: int) -> "CoupledModel":
        """The slow-scale model with tables up to ``y_max`` (the default network)."""
        engine = type(self.engine).build(self.kinetic, self.tissue, self.coupling, y_max=y_max)
        return CoupledModel(self.kinetic, self.tissue, self.coupling, engine, self.n_sub)


def step(model: CoupledModel, state: CoupledState, key: PRNGKeyArray
         ) -> tuple[CoupledState, StepRecord]:
    """One mechanics step dt of the coupled tissue (jittable; see the module docstring).

    The random force of step n comes from ``fold_in(key_mech, n)`` and the division draws from
    ``fold_in(key_div, n)``, with ``key_mech, key_div = split(key)``, and the hops of T
    (``transport="hopping"``) from ``fold_in(fold_in(key, 3), n)``, so a run does not depend
    on how it is cut into chunks.
    """
    tissue, coupling = model.tissue, model.coupling
    k_mech, k_div = jax.random.split(key)
    # A stream of its own, made only where it is used, so the other modes draw as they did;
    # 3, since run_coupled takes fold_in(key, 2), the same key as split(key, 3)[2].
    k_hop = jax.random.fold_in(jax.random.fold_in(key, 3), state.tissue.step) \
        if coupling.transport == "hopping" else None
    # Step 1 (and 2): the kinetics over one mechanics step on the frozen geometry.
    kinetics, drift, negative = model.engine.advance(
        model, state.kinetics, state.tissue.mesh, state.tissue.target_area, state.tissue.step,
        k_hop)
    if coupling.mechanics:
        new_tissue, rec = tissue_step(state.tissue, tissue, k_mech, coupling.max_divisions)
    else:
        new_tissue = eqx.tree_at(lambda s: s.step, state.tissue, state.tissue.step + 1)
        rec = StepRecord(jnp.zeros((), jnp.int32), jnp.full((), -1, jnp.int32),
                         no_divisions(coupling.max_divisions))
    mother = state.mother
    if tissue.division:
        div = rec.divisions
        kinetics = model.engine.divide(model, kinetics, div.mother, div.daughter,
                                       jax.random.fold_in(k_div, state.tissue.step))
        slots = jnp.where(div.daughter >= 0, div.daughter, mother.shape[0])
        mother = mother.at[slots].set(div.mother, mode="drop")
    new = CoupledState(new_tissue, kinetics, mother, state.drift + drift,
                       state.negative | negative)
    return new, rec


def run_chunk(model: CoupledModel, state: CoupledState, key: PRNGKeyArray, n_steps: int
              ) -> tuple[CoupledState, StepRecord]:
    """``n_steps`` (static) coupled steps in one jitted ``lax.scan``; the records stacked
    (n_steps, ...)."""
    return _run_chunk(model, state, key, n_steps)


@eqx.filter_jit
def _run_chunk(model, state, key, n_steps):
    return steps(model, state, key, n_steps)


def steps(model: CoupledModel, state: CoupledState, key: PRNGKeyArray, n_steps: int):
    """The scan of ``n_steps`` steps (traced; shared by :func:`run_chunk` and the frame chunks
    of :func:`~jaxtissue.coupled.run_coupled`)."""
    return jax.lax.scan(lambda s, _: step(model, s, key), state, None, length=n_steps)


def init_state(mesh, kinetic: KineticParams, tissue: TissueParams, coupling: Coupling,
               key: PRNGKeyArray, *, cycle=None, queue_capacity: int = 64) -> CoupledState:
    """The random-phase start on ``mesh`` (host function; see :mod:`.start`).

    ``key`` draws the phases (or the noise of a start below the Hopf curve), for the
    stochastic kinetics the counts, the queued productions and the lanes' random streams, and,
    where cells divide on a growth clock (``division_trigger="reference"``), each cell's place
    in its cycle (reference areas uniform between ``S0`` and ``division_area``).
    ``cycle``: a precomputed :func:`~jaxtissue.coupled.start.lone_cycle` (computed if None).
    """
    coupling.check(kinetic, tissue)
    alive = np.asarray(mesh.cell_alive)
    k_hist, k_counts, k_lanes = jax.random.split(key, 3)
    engine = engine_type(coupling)
    x, theta0 = start.history_table(kinetic, alive, k_hist, engine.grid_dt(kinetic, coupling),
                                    cycle)
    kinetics = engine.start(kinetic, tissue, coupling, x, theta0, alive, k_counts, k_lanes,
                            queue_capacity)
    n = alive.shape[0]
    target = None
    if tissue.division and tissue.division_trigger == "reference":
        # Growth clocks spread evenly over one cycle: started equal, every cell would divide
        # at the same instant, once per cycle. A stream of the key the other draws never use.
        u = jax.random.uniform(jax.random.fold_in(key, 7), (n,), mesh.vertices.dtype)
        target = tissue.S0 + u * (tissue.division_area - tissue.S0)
    return CoupledState(tissue_run.init_state(mesh, tissue, target), kinetics,
                        jnp.full((n,), -1, jnp.int32), jnp.zeros((), jnp.int32),
                        jnp.zeros((), bool))
