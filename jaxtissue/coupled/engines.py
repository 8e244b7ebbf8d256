"""The kinetics engines of a coupled run, one type each: the delay equations
(:class:`Deterministic`), the exact delayed SSA (:class:`ExactSSA`) and the slow-scale SSA
(:class:`SlowScaleSSA`).

An engine owns the kinetic state of every cell slot (a :class:`~jaxtissue.dde.DDEState` or an
:class:`~jaxtissue.ssa.SSAState` with one lane per slot) and what that state needs beside the
parameters: the SSA network of one cell, the slow-scale tables. It answers the questions the
coupled step and its driver ask, so that neither branches on the kind of kinetics: how the
start is drawn, how the kinetics advance over one mechanics step on the frozen geometry, how a
mother's state is shared between her daughters, how the state grows when the tissue gets new
cell slots, which of its buffers is full, and what a frame records of it.

Methods that take ``model`` read the parameters from it (a
:class:`~jaxtissue.coupled.CoupledModel`): ``model.kinetic``, ``model.tissue``,
``model.coupling`` and ``model.n_sub``, the delay-solver steps per mechanics step.
"""

from __future__ import annotations

import abc
from typing import Any, ClassVar

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Bool, Float, Int, PRNGKeyArray

from .. import dde, ssa
from ..cost import Cost, ssa_cost
from ..driver import Overflow
from ..errors import ParameterError
from ..kinetics import cell_kinetics, tissue_rhs
from ..neighbours import neighbour_sum
from ..ssa import slow_scale
from ..ssa.network import AUTOREPRESSOR_SPECIES, Network, at_system_size
from ..params import KineticParams, TissueParams
from ..tissue.geometry import neighbour_table
from ..tissue.mesh import Mesh
from . import start
from .transport import check_transport_step, transport


def _carries_share(tissue: TissueParams, coupling) -> bool:
    """Whether the deterministic state carries each cell's share of the production in flight
    (fixed volume with division)."""
    return coupling.volume == "fixed" and tissue.division


def start_y_max(kinetic: KineticParams, counts) -> int:
    """The slow-scale table size for a start with these full counts (C, 7)."""
    return slow_scale.default_y_max(kinetic, slow_scale.slow_variable(counts))


class Engine(eqx.Module):
    """The kinetics of every cell slot of a coupled run (see the module docstring).

    Class attributes: ``title``, the engine in words; ``x_label``, what a frame's ``x`` is.
    """

    title: ClassVar[str]
    x_label: ClassVar[str] = "x"

    @classmethod
    @abc.abstractmethod
    def state_bytes(cls, kinetic: KineticParams, coupling, cells: int) -> float:
        """Bytes the kinetic state of ``cells`` cells needs, roughly (host function)."""

    @classmethod
    def cost(cls, kinetic: KineticParams, cells: int, t1: float, dt: float) -> Cost | None:
        """The measured cost of ``cells`` cells to ``t1`` in windows ``dt`` where the engine's
        work is its events (:func:`jaxtissue.cost.ssa_cost`), else None."""
        return None

    @classmethod
    @abc.abstractmethod
    def build(cls, kinetic: KineticParams, tissue: TissueParams, coupling, *,
              network: Network | None = None, y_max: int | None = None) -> "Engine":
        """The engine of a run (host function): ``network`` replaces the default network of
        one cell, ``y_max`` is the slow-scale tables' size."""

    @classmethod
    def stepping(cls, tissue: TissueParams, coupling, network: Network | None,
                 y_max: int | None = None) -> "Engine":
        """The engine of runs that only step, built from a (possibly traced, vmapped)
        ``network`` without host work: no slow-scale frame law and no division shares, so
        for static tissues whose frames are read off the counts."""
        if tissue.division:
            raise ParameterError("an engine built by stepping() cannot divide cells "
                                 "(tissue.division must be False)")
        return cls._stepping(tissue, coupling, network, y_max)

    @classmethod
    @abc.abstractmethod
    def _stepping(cls, tissue, coupling, network, y_max):
        """:meth:`stepping` for the engine type."""

    @classmethod
    @abc.abstractmethod
    def default_network(cls, kinetic: KineticParams, y_max: int | None = None
                        ) -> Network | None:
        """The SSA network of one cell of the parameters (None without one); the slow-scale
        network needs its tables' size ``y_max``."""

    @classmethod
    @abc.abstractmethod
    def start(cls, kinetic: KineticParams, tissue: TissueParams, coupling, x: np.ndarray,
              theta0: np.ndarray, alive: np.ndarray, key: PRNGKeyArray,
              key_lanes: PRNGKeyArray, queue_capacity: int) -> Any:
        """The kinetic state of the random-phase start from the history tables ``x`` (C, n)
        on the grid :meth:`grid_dt` and ``theta0`` (C,) (host function; ``key`` draws the
        counts and the productions under way, ``key_lanes`` the lanes' random streams)."""

    @classmethod
    @abc.abstractmethod
    def grid_dt(cls, kinetic: KineticParams, coupling) -> float:
        """The grid step of the start's history tables."""

    @abc.abstractmethod
    def advance(self, model, kinetics: Any, mesh: Mesh, target_area: Float[Array, " C"],
                step: Int[Array, ""], key: PRNGKeyArray | None
                ) -> tuple[Any, Int[Array, ""] | int, Bool[Array, ""] | bool]:
        """The kinetics over mechanics step ``step`` (to ``(step + 1) dt``) on the frozen
        geometry, with the transport of T where the engine moves it apart from its kinetics;
        ``key`` draws the hops of T (hopping transport; None otherwise). Returns the state,
        the change of the total T the transport made and whether a count went negative."""

    @abc.abstractmethod
    def divide(self, model, kinetics: Any, mother: Int[Array, " k"], daughter: Int[Array, " k"],
               key: PRNGKeyArray) -> Any:
        """Each daughter slot's share of its mother's state (daughter -1: no division)."""

    @abc.abstractmethod
    def grow_cells(self, kinetics: Any, cells: int) -> Any:
        """The state with ``cells`` cell slots (host function)."""

    def grow(self, kinetics: Any, full: Overflow) -> Any:
        """The state with room for the engine's own full buffer ``full`` (host function)."""
        raise NotImplementedError(f"{type(self).__name__} has no buffer {full.buffer!r}")

    def overflow(self, kinetics: Any) -> Overflow | None:
        """The engine's first full buffer, or None (host function)."""
        return None

    @abc.abstractmethod
    def fields(self, kinetics: Any) -> dict:
        """What a frame records of the state, as device arrays (traced)."""

    @abc.abstractmethod
    def host_fields(self, model, out: dict) -> dict:
        """A frame's ``x`` (concentration) and ``T_total`` from the host copy ``out`` of its
        arrays (with ``alive`` and ``reference_area``)."""

    @classmethod
    def check_run(cls, mesh: Mesh, kinetic: KineticParams, tissue: TissueParams) -> None:
        """Refuse a run the engine cannot make right, before any work (host function)."""

    @classmethod
    def start_tables(cls, kinetic: KineticParams, kinetics: Any) -> int | None:
        """The size of the tables a run needs from its start state (None: no tables)."""
        return None

    @property
    def tables(self) -> int:
        """The size of the engine's tables (0: none)."""
        return 0

    def complete_frame(self, model, frame: dict, key: PRNGKeyArray) -> dict:
        """A host frame completed with what the state holds only implicitly (``key``: the
        run's stream for such draws, ``fold_in`` by the frame's step)."""
        return frame

    def lane_events(self, kinetics: Any) -> np.ndarray:
        """Each lane's event counter (host), empty for an engine without events."""
        return np.zeros(0, np.int64)

    @property
    def species(self) -> tuple[str, ...]:
        """Names of the columns of a frame's ``counts`` (empty without counts)."""
        return ()


def shared_rhs(t, y, y_delayed, args):
    """Eqs. 10-11 for ``y = (x, theta, v)``: the delayed production of a cell is scaled by its
    share v(t - tau) of the production initiated then (1, or 1/2 per division since; v itself
    is constant, so a share enters the history at a division and leaves it tau later)."""
    params, nbrs = args
    x, theta, v = y
    dx, dtheta = cell_kinetics(params, (x, theta), y_delayed[:2],
                               params.alpha * neighbour_sum(theta, nbrs), y_delayed[2])
    return dx, dtheta, jnp.zeros_like(v)


class Deterministic(Engine):
    """Eqs. 10-11 in every cell by the fixed-step delay solver, ``model.n_sub`` steps of
    ``Coupling.dt`` per mechanics step, with the current edge lengths L_ij.

    Attributes:
        carries_share: the state is ``y = (x, theta, v)``, with each cell's share v of the
            production in flight (fixed volume with division), instead of ``(x, theta)``.
    """

    carries_share: bool = eqx.field(static=True)
    title: ClassVar[str] = "deterministic"

    @classmethod
    def state_bytes(cls, kinetic, coupling, cells):
        # The ring buffer: ~3 values per cell and grid point of one delay, float32.
        return cells * 3 * (float(kinetic.tau) / coupling.dt) * 4.0

    @classmethod
    def build(cls, kinetic, tissue, coupling, *, network=None, y_max=None):
        return cls(_carries_share(tissue, coupling))

    @classmethod
    def default_network(cls, kinetic, y_max=None):
        return None

    @classmethod
    def _stepping(cls, tissue, coupling, network, y_max):
        return cls(_carries_share(tissue, coupling))

    @classmethod
    def start(cls, kinetic, tissue, coupling, x, theta0, alive, key, key_lanes, queue_capacity):
        return start.deterministic_state(x, theta0, kinetic.tau, coupling.dt, coupling.method,
                                         _carries_share(tissue, coupling))

    @classmethod
    def grid_dt(cls, kinetic, coupling):
        return coupling.dt

    def advance(self, model, kinetics, mesh, target_area, step, key):
        args = (mesh.cell_alive, (model.kinetic, neighbour_table(mesh)))
        field = shared_rhs if self.carries_share else tissue_rhs
        return dde.advance(dde.masked(field), kinetics, model.n_sub, args), 0, False

    def divide(self, model, kinetics, mother, daughter, key):
        kinetics = dde.divide(kinetics, mother, daughter)
        if not self.carries_share:
            return kinetics         # volume "area": concentrations are intensive, both copy
        # Fixed volume: each daughter holds half the mother's molecules now and receives half
        # of her production still in flight; her history of x (the repression) stays the
        # mother's.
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

    def grow_cells(self, kinetics, cells):
        return dde.grow(kinetics, Overflow("cells", cells))

    def fields(self, kinetics):
        return dict(x=kinetics.y[0], theta=kinetics.y[1])

    def host_fields(self, model, out):
        alive = out["alive"]
        return dict(T_total=np.asarray(float(model.kinetic.omega) * out["theta"][alive].sum()))


class _Lanes(Engine):
    """What the two stochastic engines share: one SSA lane per cell slot, T moved between
    neighbours after the lanes' kinetics (Eq. 12 or hopping), queues that grow."""

    network: Network
    x_label: ClassVar[str] = "x = X / omega"
    # Whether the lanes fire only the slow reactions (their events are fewer).
    slow_reactions_only: ClassVar[bool] = False

    @classmethod
    def state_bytes(cls, kinetic, coupling, cells):
        # The queues: ~1.5 A omega tau pending productions per cell, 4 bytes each.
        return cells * 1.5 * float(kinetic.A) * float(kinetic.omega) * float(kinetic.tau) * 4

    @classmethod
    def cost(cls, kinetic, cells, t1, dt):
        return ssa_cost(kinetic, cells, t1, dt, slow_scale=cls.slow_reactions_only)

    @classmethod
    def grid_dt(cls, kinetic, coupling):
        return float(kinetic.tau) / 600

    @classmethod
    def start(cls, kinetic, tissue, coupling, x, theta0, alive, key, key_lanes, queue_capacity):
        counts, pending = start.stochastic_counts(kinetic, x, theta0, alive, key)
        network, counts = cls._start_lanes(kinetic, counts)
        return ssa.init_state(network, counts, key_lanes, capacity=queue_capacity,
                              pending={"production": pending})

    @classmethod
    def check_run(cls, mesh, kinetic, tissue):
        # Past the bound the transport draws a wrong law (or counts go negative).
        check_transport_step(mesh, kinetic.alpha, float(tissue.dt))

    def _lanes_network(self, model, mesh: Mesh, target_area) -> Network:
        """The network the lanes advance with in this step."""
        return self.network

    def advance(self, model, kinetics, mesh, target_area, step, key):
        t_end = (step + 1).astype(kinetics.t.dtype) * model.tissue.dt
        network = self._lanes_network(model, mesh, target_area)
        lanes = ssa.advance(network, kinetics, t_end)
        iT = network.index("T")
        moved = transport(mesh, lanes.counts[:, iT], model.kinetic.alpha, model.tissue.dt,
                          model.coupling.transport, key)
        lanes = eqx.tree_at(lambda s: s.counts, lanes, lanes.counts.at[:, iT].set(moved.T))
        return lanes, moved.drift, moved.negative

    def grow_cells(self, kinetics, cells):
        return ssa.grow(kinetics, Overflow("lanes", cells))

    def grow(self, kinetics, full):
        if full.buffer != "queue":
            return super().grow(kinetics, full)
        return ssa.grow(kinetics, full)

    def overflow(self, kinetics):
        return ssa.overflow(self.network, kinetics)

    def fields(self, kinetics):
        return dict(counts=kinetics.counts, lane_events=kinetics.events)

    def lane_events(self, kinetics):
        return np.asarray(kinetics.events).astype(np.int64)


class ExactSSA(_Lanes):
    """Reactions 1-10 in every cell by the exact delayed SSA (one lane per slot).

    Attributes:
        network: the SSA network of one cell (the auto-repressor with T by default).
    """

    title: ClassVar[str] = "stochastic (exact SSA)"

    @classmethod
    def build(cls, kinetic, tissue, coupling, *, network=None, y_max=None):
        return cls(cls.default_network(kinetic) if network is None else network)

    @classmethod
    def default_network(cls, kinetic, y_max=None):
        return ssa.autorepressor(kinetic, with_T=True)

    @classmethod
    def _stepping(cls, tissue, coupling, network, y_max):
        return cls(network)

    @classmethod
    def _start_lanes(cls, kinetic, counts):
        return ssa.autorepressor(kinetic, with_T=True), counts

    def _lanes_network(self, model, mesh, target_area):
        if model.coupling.volume == "area" and model.tissue.division:
            # Each cell's system size follows its reference area: omega_i = omega S_i / S0, in
            # the rates and, with the repressive signal, in its thinning factor rho / omega_i.
            scale = jnp.where(mesh.cell_alive, target_area / model.tissue.S0, 1.0)
            return at_system_size(self.network, scale)
        return self.network

    def divide(self, model, kinetics, mother, daughter, key):
        return ssa.divide(self.network, kinetics, mother, daughter, key)

    def host_fields(self, model, out):
        counts, alive = out["counts"], out["alive"]
        omega = float(model.kinetic.omega)
        if model.coupling.volume == "area" and model.tissue.division:
            omega = omega * np.where(alive, out["reference_area"], 1.0) / float(model.tissue.S0)
        iT = AUTOREPRESSOR_SPECIES.index("T")
        return dict(x=counts[:, 0] / omega, T_total=np.asarray(counts[:, iT].sum()))

    @property
    def species(self) -> tuple[str, ...]:
        return tuple(self.network.species)


class SlowScaleSSA(_Lanes):
    """Only the slow reactions of every cell, with propensities averaged over the fast
    reactions' stationary law given Y = X + 2 XD + 2 D1 + D1T (:mod:`jaxtissue.ssa.slow_scale`;
    the lanes' counts are ``(Y, T, table overflow)``).

    Attributes:
        network: the slow network of one cell, its fast-law tables up to ``y_max``.
        y_max: the tables' size; a lane that passes it is reported full ("table") and the run
            goes on with larger tables (:meth:`~jaxtissue.coupled.CoupledModel.with_tables`).
        sharing: how a dividing cell's molecules are shared (division only, else None).
        law: the fast law up to ``y_max``, from which a frame draws the fast species; None
            where the engine only steps (the vmapped runs of a sweep).
    """

    title: ClassVar[str] = "stochastic (slow-scale SSA)"
    slow_reactions_only: ClassVar[bool] = True
    network: Network
    y_max: int = eqx.field(static=True)
    sharing: slow_scale.Sharing | None = None
    law: slow_scale.FastLaw | None = None

    @classmethod
    def build(cls, kinetic, tissue, coupling, *, network=None, y_max=None):
        if y_max is None:
            raise ParameterError("the slow-scale engine needs the size y_max of its tables")
        if network is None:
            network = cls.default_network(kinetic, y_max)
        law = slow_scale.fast_law(slow_scale.law_params(kinetic, True), y_max)
        sharing = slow_scale.Sharing(law, ssa.autorepressor(kinetic, with_T=True)) \
            if tissue.division else None
        return cls(network, y_max, sharing, law)

    @classmethod
    def default_network(cls, kinetic, y_max=None):
        return ssa.slow_scale_network(kinetic, y_max, with_T=True)

    @classmethod
    def _stepping(cls, tissue, coupling, network, y_max):
        return cls(network, y_max)

    @classmethod
    def _start_lanes(cls, kinetic, counts):
        # Drawn as the exact engine's start, then reduced to the slow variables (Y, T) and
        # the table-overflow flag.
        network = cls.default_network(kinetic, start_y_max(kinetic, counts))
        return network, np.stack([slow_scale.slow_variable(counts), counts[:, 4],
                                  0 * counts[:, 4]], axis=1)

    def _lanes_network(self, model, mesh, target_area):
        # The slow network has no gene to lose: a dead slot is made inert by its rates.
        network = self.network
        alive = mesh.cell_alive.astype(network.rates.dtype)
        return eqx.tree_at(lambda n: n.rates, network, network.rates[None, :] * alive[:, None])

    def divide(self, model, kinetics, mother, daughter, key):
        return slow_scale.divide(self.sharing, kinetics, mother, daughter, key)

    def overflow(self, kinetics):
        over = np.asarray(kinetics.counts[:, 2])
        if over.any():
            return Overflow("table", int(np.asarray(kinetics.counts[:, 0]).max()) + 1,
                            f"cell {int(np.argmax(over))}")
        return super().overflow(kinetics)

    def host_fields(self, model, out):
        counts = out["counts"]
        return dict(x=counts[:, 0] / float(model.kinetic.omega),
                    T_total=np.asarray(counts[:, 1].sum()))

    @classmethod
    def start_tables(cls, kinetic, kinetics):
        return slow_scale.default_y_max(kinetic, np.asarray(kinetics.counts[:, 0]))

    @property
    def tables(self) -> int:
        return self.y_max

    def complete_frame(self, model, frame, key):
        """The frame with every species: X, XD, D1, D1T drawn from the fast law given Y (the
        key of a frame is ``fold_in(key, step)``, so a resumed run draws the same)."""
        Y, T = frame["counts"][:, 0], frame["counts"][:, 1]
        fast = slow_scale.sample_fast_state(self.law, jnp.asarray(Y),
                                            jax.random.fold_in(key, int(frame["step"])))
        counts = slow_scale.full_counts(int(np.asarray(model.kinetic.N)), Y, T, fast) \
            * frame["alive"][:, None]
        out = dict(frame, counts=counts, Y=Y)
        out["x"] = counts[:, 0] / float(model.kinetic.omega)
        return out

    @property
    def species(self) -> tuple[str, ...]:
        return AUTOREPRESSOR_SPECIES


def engine_type(coupling) -> type[Engine]:
    """The engine class of a :class:`~jaxtissue.coupled.Coupling`'s options."""
    if coupling.kinetics == "deterministic":
        return Deterministic
    return SlowScaleSSA if coupling.ssa == "slow-scale" else ExactSSA


def network_of(kinetic: KineticParams, coupling, y_max: int | None = None) -> Network | None:
    """The SSA network of one cell of a coupled run (None for the delay equations); the
    slow-scale network needs its tables' size ``y_max``."""
    return engine_type(coupling).default_network(kinetic, y_max)
