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

from .. import dde
from .. import ssa
from ..errors import ParameterError
from ..kinetics import cell_kinetics, tissue_rhs
from ..neighbours import neighbour_sum
from ..params import KineticParams, TissueParams
from ..validation import check_option, check_positive_int
from ..ssa.network import at_system_size
from ..ssa import slow_scale
from ..ssa.slow_scale import default_y_max, slow_variable
from ..tissue.geometry import neighbour_table
from ..tissue.run import StepRecord, TissueState, no_divisions
from ..tissue.run import step as tissue_step
from .transport import TRANSPORT, transport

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

    def carries_share(self, tissue: TissueParams) -> bool:
        """Whether the deterministic state carries each cell's share of the production in
        flight, ``y = (x, theta, v)`` (fixed volume with division), instead of ``(x, theta)``."""
        return self.kinetics == "deterministic" and self.volume == "fixed" and tissue.division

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
    kinetics: Any
    mother: Int[Array, " C"]
    drift: Int[Array, ""]
    negative: Bool[Array, ""]


def _kinetics(state: CoupledState, kinetic: KineticParams, tissue: TissueParams,
              coupling: Coupling, network, n_sub: int, key: PRNGKeyArray | None):
    """Step 1 (and 2): the kinetics over one mechanics step on the frozen geometry; ``key``
    draws the hops of T (hopping transport; None otherwise)."""
    mesh = state.tissue.mesh
    if coupling.kinetics == "deterministic":
        args = (mesh.cell_alive, (kinetic, neighbour_table(mesh)))
        field = shared_rhs if coupling.carries_share(tissue) else tissue_rhs
        return dde.advance(dde.masked(field), state.kinetics, n_sub, args), 0, False
    t_end = (state.tissue.step + 1).astype(state.kinetics.t.dtype) * tissue.dt
    if coupling.slow_scale:
        # The slow network has no gene to lose: a dead slot is made inert by its rates.
        alive = mesh.cell_alive.astype(network.rates.dtype)
        network = eqx.tree_at(lambda n: n.rates, network, network.rates[None, :] * alive[:, None])
    elif coupling.volume == "area" and tissue.division:
        # Each cell's system size follows its reference area: omega_i = omega S_i / S0, in
        # the rates and, with the repressive signal, in its thinning factor rho / omega_i.
        scale = jnp.where(mesh.cell_alive, state.tissue.target_area / tissue.S0, 1.0)
        network = at_system_size(network, scale)
    lanes = ssa.advance(network, state.kinetics, t_end)
    iT = network.index("T")
    moved = transport(mesh, lanes.counts[:, iT], kinetic.alpha, tissue.dt, coupling.transport,
                      key)
    lanes = eqx.tree_at(lambda s: s.counts, lanes, lanes.counts.at[:, iT].set(moved.T))
    return lanes, moved.drift, moved.negative


def shared_rhs(t, y, y_delayed, args):
    """Eqs. 10-11 for ``y = (x, theta, v)``: the delayed production of a cell is scaled by its
    share v(t - tau) of the production initiated then (1, or 1/2 per division since; v itself
    is constant, so a share enters the history at a division and leaves it tau later)."""
    params, nbrs = args
    x, theta, v = y
    dx, dtheta = cell_kinetics(params, (x, theta), y_delayed[:2],
                               params.alpha * neighbour_sum(theta, nbrs), y_delayed[2])
    return dx, dtheta, jnp.zeros_like(v)


def _divide(kinetics, coupling: Coupling, tissue: TissueParams, network, mother, daughter,
            key, sharing):
    """Step 4's kinetic part: each daughter slot gets its share of the mother's state."""
    if coupling.slow_scale:
        return slow_scale.divide(sharing, kinetics, mother, daughter, key)
    if coupling.kinetics == "stochastic":
        return ssa.divide(network, kinetics, mother, daughter, key)
    kinetics = dde.divide(kinetics, mother, daughter)
    if not coupling.carries_share(tissue):
        return kinetics         # volume "area": concentrations are intensive, both copy
    # Fixed volume: each daughter holds half the mother's molecules now and receives half of
    # her production still in flight; her history of x (the repression) stays the mother's.
    n = kinetics.y[0].shape[0]
    both = jnp.concatenate([jnp.where(daughter >= 0, mother, n),
                            jnp.where(daughter >= 0, daughter, n)])
    x, theta, v = kinetics.y
    y = (x.at[both].multiply(0.5, mode="drop"), theta.at[both].multiply(0.5, mode="drop"), v)

    def halve_share(past):
        return (*past[:2], past[2].at[:, both].multiply(0.5, mode="drop"))

    return eqx.tree_at(lambda k: (k.y, k.past), kinetics, (y, halve_share(kinetics.past))) \
        if kinetics.past_mid is None else eqx.tree_at(
            lambda k: (k.y, k.past, k.past_mid), kinetics,
            (y, halve_share(kinetics.past), halve_share(kinetics.past_mid)))


def step(state: CoupledState, kinetic: KineticParams, tissue: TissueParams, coupling: Coupling,
         network, key: PRNGKeyArray, n_sub: int, sharing=None) -> tuple[CoupledState, StepRecord]:
    """One mechanics step dt of the coupled tissue (jittable; see the module docstring).

    ``network`` is the SSA network of the stochastic kinetics (None for deterministic);
    ``n_sub`` (static) the delay-solver steps per mechanics step (``coupling.substeps``);
    ``sharing`` the :class:`~jaxtissue.ssa.slow_scale.Sharing` of a slow-scale run that divides
    (:func:`sharing_of`; None otherwise). The
    random force of step n comes from ``fold_in(key_mech, n)`` and the division draws from
    ``fold_in(key_div, n)``, with ``key_mech, key_div = split(key)``, and the hops of T
    (``transport="hopping"``) from ``fold_in(fold_in(key, 3), n)``, so a run does not depend
    on how it is cut into chunks.
    """
    k_mech, k_div = jax.random.split(key)
    # A stream of its own, made only where it is used, so the other modes draw as they did;
    # 3, since run_coupled takes fold_in(key, 2), the same key as split(key, 3)[2].
    k_hop = jax.random.fold_in(jax.random.fold_in(key, 3), state.tissue.step) \
        if coupling.transport == "hopping" else None
    kinetics, drift, negative = _kinetics(state, kinetic, tissue, coupling, network, n_sub,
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
        kinetics = _divide(kinetics, coupling, tissue, network, div.mother, div.daughter,
                           jax.random.fold_in(k_div, state.tissue.step), sharing)
        slots = jnp.where(div.daughter >= 0, div.daughter, mother.shape[0])
        mother = mother.at[slots].set(div.mother, mode="drop")
    new = CoupledState(new_tissue, kinetics, mother, state.drift + drift,
                       state.negative | negative)
    return new, rec


def run_chunk(state: CoupledState, kinetic: KineticParams, tissue: TissueParams,
              coupling: Coupling, network, key: PRNGKeyArray, n_steps: int, sharing=None
              ) -> tuple[CoupledState, StepRecord]:
    """``n_steps`` (static) coupled steps in one jitted ``lax.scan``; the records stacked
    (n_steps, ...). ``sharing``: see :func:`step`.
    """
    n_sub = coupling.substeps(tissue)
    return _run_chunk(state, kinetic, tissue, coupling, network, key, n_steps, n_sub, sharing)


@eqx.filter_jit
def _run_chunk(state, kinetic, tissue, coupling, network, key, n_steps, n_sub, sharing):
    return steps(state, kinetic, tissue, coupling, network, key, n_steps, n_sub, sharing)


def steps(state, kinetic, tissue, coupling, network, key, n_steps: int, n_sub: int, sharing):
    """The scan of ``n_steps`` steps (traced; shared by :func:`run_chunk` and the frame chunks
    of :func:`~jaxtissue.coupled.run_coupled`)."""
    return jax.lax.scan(
        lambda s, _: step(s, kinetic, tissue, coupling, network, key, n_sub, sharing),
        state, None, length=n_steps)


def network_of(kinetic: KineticParams, coupling: Coupling, y_max: int | None = None):
    """The SSA network of one cell (stochastic kinetics), or None (deterministic); the
    slow-scale network needs its table size ``y_max``."""
    if coupling.kinetics != "stochastic":
        return None
    if coupling.slow_scale:
        return ssa.slow_scale_network(kinetic, y_max, with_T=True)
    return ssa.autorepressor(kinetic, with_T=True)


def sharing_of(kinetic: KineticParams, tissue: TissueParams, coupling: Coupling,
               y_max: int | None):
    """The :class:`~jaxtissue.ssa.slow_scale.Sharing` of a slow-scale run that divides (tables
    up to ``y_max``), or None."""
    if not (coupling.slow_scale and tissue.division):
        return None
    return slow_scale.Sharing(slow_scale.fast_law(slow_scale.law_params(kinetic, True), y_max),
                              ssa.autorepressor(kinetic, with_T=True))


def start_y_max(kinetic: KineticParams, counts) -> int:
    """The slow-scale table size for a start with these full counts (C, 7)."""
    return default_y_max(kinetic, slow_variable(counts))


def init_state(mesh, kinetic: KineticParams, tissue: TissueParams, coupling: Coupling,
               key: PRNGKeyArray, *, cycle=None, queue_capacity: int = 64) -> CoupledState:
    """The random-phase start on ``mesh`` (host function; see :mod:`.start`).

    ``key`` draws the phases (or the noise of a start below the Hopf curve), for the
    stochastic kinetics the counts, the queued productions and the lanes' random streams, and,
    where cells divide on a growth clock (``division_trigger="reference"``), each cell's place
    in its cycle (reference areas uniform between ``S0`` and ``division_area``).
    ``cycle``: a precomputed :func:`~jaxtissue.coupled.start.lone_cycle` (computed if None).
    """
    from ..tissue.run import init_state as tissue_init
    from . import start

    coupling.check(kinetic, tissue)
    alive = np.asarray(mesh.cell_alive)
    k_hist, k_counts, k_lanes = jax.random.split(key, 3)
    grid_dt = coupling.dt if coupling.kinetics == "deterministic" else float(kinetic.tau) / 600
    x, theta0 = start.history_table(kinetic, alive, k_hist, grid_dt, cycle)
    if coupling.kinetics == "deterministic":
        kinetics = start.deterministic_state(x, theta0, kinetic.tau, coupling.dt,
                                             coupling.method, coupling.carries_share(tissue))
    else:
        counts, pending = start.stochastic_counts(kinetic, x, theta0, alive, k_counts)
        network = network_of(kinetic, coupling, start_y_max(kinetic, counts))
        if coupling.slow_scale:
            counts = np.stack([slow_variable(counts), counts[:, 4], 0 * counts[:, 4]], axis=1)
        kinetics = ssa.init_state(network, counts, k_lanes, capacity=queue_capacity,
                                  pending={"production": pending})
    n = alive.shape[0]
    target = None
    if tissue.division and tissue.division_trigger == "reference":
        # Growth clocks spread evenly over one cycle: started equal, every cell would divide
        # at the same instant, once per cycle. A stream of the key the other draws never use.
        u = jax.random.uniform(jax.random.fold_in(key, 7), (n,), mesh.vertices.dtype)
        target = tissue.S0 + u * (tissue.division_area - tissue.S0)
    return CoupledState(tissue_init(mesh, tissue, target), kinetics,
                        jnp.full((n,), -1, jnp.int32), jnp.zeros((), jnp.int32),
                        jnp.zeros((), bool))
