"""Reaction networks for the stochastic engine: species, stoichiometry, propensities, delays.

A :class:`Network` is built from :class:`Reaction` descriptions. A reaction has reactants and
products (species name -> stoichiometric coefficient), a rate constant and a propensity, which is
either mass action or a user function. A reaction with a ``delay`` is a delayed channel:

- non-consuming (default): nothing changes at initiation; after ``delay`` the net change
  (products - reactants) is applied, e.g. transcription ``D0 -> D0 + X`` (the promoter is not
  held). Its net change may not remove molecules, since they were never reserved.
- consuming (``consuming=True``): the reactants are removed at initiation, the products appear
  after ``delay``.

Each delayed channel has one constant delay, so its completions leave in the order they were
initiated (a FIFO queue per channel, see :mod:`jaxtissue.ssa.queue`).

A non-consuming delayed reaction may be *thinned* (``thinning=(species, q)``): each completion
applies its change with probability ``1 / (1 + q X_s)``, X_s the species' count at that
instant, and otherwise changes nothing (it still counts as an event and leaves the queue).
This is the repressive signal of docs/model.md section 10: a production whose product is
kept only if the promoter was not held by the signal when it completed.

Mass action follows ``convention``: ``"mass_action"`` uses falling factorials,
``rate * prod_s X_s (X_s - 1) ... (X_s - nu_s + 1)`` (docs/model.md's default ``kpd X (X-1)``), and
``"combinatorial"`` divides by ``prod_s nu_s!`` (Gillespie's per-combination constant).

Genes (:class:`Gene`) are declared with the network: a gene's copies are each free or bound,
and reactions only move copies between the two states. At division (:func:`divide` in
:mod:`jaxtissue.ssa.engine`) genes are copied, while free molecules are shared out.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping
from typing import Any, NamedTuple

import equinox as eqx
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float

from .._typing import Count
from ..errors import ParameterError
from ..params import KineticParams
from ..validation import check_nonnegative, check_option, check_positive, check_positive_int

CONVENTIONS = ("mass_action", "combinatorial")

PropensityFn = Callable[[Mapping[str, Array], Array], Array]
"""A user propensity ``f(x, rate) -> a``: ``x`` maps species names to float count arrays of one
shape (the lanes), ``rate`` is the reaction's rate constant; returns the propensity (per unit
time, same shape). It must be 0 wherever the reaction's reactants are absent."""


class Reaction(eqx.Module):
    """One reaction channel.

    Attributes:
        name: label used in messages.
        reactants: species name -> stoichiometric coefficient (positive integers).
        products: species name -> stoichiometric coefficient (positive integers).
        rate: rate constant (per unit time, >= 0): a scalar, or (L,) one per lane.
        delay: None for an instantaneous reaction, else the constant delay (> 0, time units).
        consuming: for a delayed reaction, whether reactants are removed at initiation.
        propensity: None for mass action, else a :data:`PropensityFn`.
        thinned_by: None, or the species s whose count thins the completions (non-consuming
            delayed reactions only): a completion applies its change with probability
            ``1 / (1 + thinning X_s)``, else nothing.
        thinning: the factor q of that probability (per molecule of s, >= 0): a scalar, or (L,)
            one per lane; 0 without ``thinned_by``.
    """

    name: str = eqx.field(static=True)
    reactants: tuple[tuple[str, int], ...] = eqx.field(static=True)
    products: tuple[tuple[str, int], ...] = eqx.field(static=True)
    rate: Any
    delay: Any = None
    consuming: bool = eqx.field(default=False, static=True)
    propensity: PropensityFn | None = eqx.field(default=None, static=True)
    thinned_by: str | None = eqx.field(default=None, static=True)
    thinning: Any = 0.0

    def __init__(self, name: str, reactants: Mapping[str, Count], products: Mapping[str, Count],
                 rate: Any, delay: Any = None, consuming: bool = False,
                 propensity: PropensityFn | None = None,
                 thinning: tuple[str, Any] | None = None):
        self.name = str(name)
        self.reactants = _stoich(name, "reactants", reactants)
        self.products = _stoich(name, "products", products)
        check_nonnegative(f"rate of reaction {name!r}", rate)
        self.rate = rate
        if np.ndim(rate) > 1:
            raise ParameterError(f"rate of reaction {name!r} must be a scalar or one value per "
                                 f"lane (L,), got shape {np.shape(rate)}")
        if delay is not None:
            check_positive(f"delay of reaction {name!r}", delay)
            if np.ndim(delay) != 0:
                raise ParameterError(f"delay of reaction {name!r} must be a scalar (a delayed "
                                     f"channel has one delay), got shape {np.shape(delay)}")
        self.delay = delay
        self.consuming = bool(consuming)
        if propensity is not None and not callable(propensity):
            raise ParameterError(f"propensity of reaction {name!r} must be callable, got {propensity!r}")
        self.propensity = propensity
        self.thinned_by, self.thinning = None, 0.0
        if thinning is not None:
            if not (isinstance(thinning, (tuple, list)) and len(thinning) == 2
                    and isinstance(thinning[0], str)):
                raise ParameterError(f"thinning of reaction {name!r} must be a pair (species "
                                     f"name, factor), got {thinning!r}")
            if delay is None or consuming:
                # A dropped completion of a consuming reaction would lose the reactants it
                # holds; an instantaneous reaction has no completion to drop.
                raise ParameterError(f"thinning of reaction {name!r} needs a non-consuming "
                                     f"delayed reaction, got delay={delay!r}, "
                                     f"consuming={consuming!r}")
            check_nonnegative(f"thinning factor of reaction {name!r}", thinning[1])
            if np.ndim(thinning[1]) > 1:
                raise ParameterError(f"thinning factor of reaction {name!r} must be a scalar or "
                                     f"one value per lane (L,), got shape "
                                     f"{np.shape(thinning[1])}")
            self.thinned_by, self.thinning = thinning


def _stoich(reaction: str, what: str, mapping: Mapping[str, Count]) -> tuple[tuple[str, int], ...]:
    if not isinstance(mapping, Mapping):
        raise ParameterError(f"{what} of reaction {reaction!r} must be a mapping species -> "
                             f"coefficient, got {mapping!r}")
    out = []
    for species, nu in mapping.items():
        nu = check_positive_int(f"{what} of reaction {reaction!r}: coefficient of {species!r}", nu)
        out.append((str(species), nu))
    return tuple(out)


class Gene(NamedTuple):
    """Copies of one gene in a cell, each free or bound (e.g. a promoter D0/D1, or the N
    operator sites D0T/D1T). The number of copies, free + bound, is fixed by the cell.

    Attributes:
        free: name of the species counting free copies.
        bound: name of the species counting bound copies (a bound copy holds the molecule
            bound to it, which goes wherever the copy goes).
    """

    free: str
    bound: str


class Network(eqx.Module):
    """A reaction network compiled into the tables the engine uses.

    Attributes:
        species: species names, the order of the count axis.
        names: reaction names, the order of the reaction axis.
        reactants: per reaction, its (species index, coefficient) pairs (for mass action).
        functions: per reaction, its user propensity function or None (mass action).
        convention: ``"mass_action"`` or ``"combinatorial"`` (see the module docstring).
        rates: (R,) rate constants shared by all lanes, or (L, R) per lane (cells of different
            volumes): a pytree leaf, vmappable, and replaceable with ``eqx.tree_at``.
        delays: (C,) delays of the delayed channels, in reaction order (a pytree leaf).
        change_now: (R, S) ints, change applied when reaction r fires (initiation).
        change_late: (C, S) ints, change applied when a queued event of channel c completes.
        channel: (R,) ints, delayed channel of reaction r, or -1 for an instantaneous one.
        thinned_by: (C,) ints, the species index whose count thins channel c's completions
            (see the module docstring), or -1 where they are never thinned.
        thinning: (C,) thinning factors q (0 where a channel is not thinned), or (L, C) per
            lane (a pytree leaf, like ``rates``); None where no channel is thinned.
        genes: the declared :class:`Gene` records (default none); no species is in two genes
            and no reaction changes a gene's number of copies.
    """

    species: tuple[str, ...] = eqx.field(static=True)
    names: tuple[str, ...] = eqx.field(static=True)
    reactants: tuple[tuple[tuple[int, int], ...], ...] = eqx.field(static=True)
    functions: tuple[PropensityFn | None, ...] = eqx.field(static=True)
    convention: str = eqx.field(static=True)
    rates: Float[Array, " R"]
    delays: Float[Array, " C"]
    # Integer tables as nested tuples: static fields must be hashable.
    change_now: tuple[tuple[int, ...], ...] = eqx.field(static=True)
    change_late: tuple[tuple[int, ...], ...] = eqx.field(static=True)
    channel: tuple[int, ...] = eqx.field(static=True)
    thinned_by: tuple[int, ...] = eqx.field(static=True)
    thinning: Float[Array, "*L C"] | None
    genes: tuple[Gene, ...] = eqx.field(static=True)

    def __init__(self, species, reactions, convention: str = "mass_action", genes=()):
        species = tuple(str(s) for s in species)
        if not species:
            raise ParameterError("species must name at least one species, got ()")
        if len(set(species)) != len(species):
            raise ParameterError(f"species names must be unique, got {species!r}")
        reactions = tuple(reactions)
        if not reactions:
            raise ParameterError("reactions must contain at least one reaction, got ()")
        check_option("convention", convention, CONVENTIONS)
        names = [rx.name if isinstance(rx, Reaction) else None for rx in reactions]
        twice = sorted({n for n in names if n is not None and names.count(n) > 1})
        if twice:
            raise ParameterError(f"reaction names must be unique (messages, pending and "
                                 f"checkpoints refer to reactions by name), got {twice[0]!r} "
                                 f"{names.count(twice[0])} times")
        index = {s: i for i, s in enumerate(species)}
        S, R = len(species), len(reactions)
        now = np.zeros((R, S), np.int32)
        late = []
        channel = -np.ones(R, np.int32)
        for r, rx in enumerate(reactions):
            if not isinstance(rx, Reaction):
                raise ParameterError(f"reactions[{r}] must be a Reaction, got {rx!r}")
            vec = {}
            for what, terms in (("reactants", rx.reactants), ("products", rx.products)):
                for s, nu in terms:
                    if s not in index:
                        raise ParameterError(f"{what} of reaction {rx.name!r} name species {s!r}, "
                                             f"which is not in species {species!r}")
                    vec.setdefault(what, np.zeros(S, np.int32))[index[s]] += nu
            reac = vec.get("reactants", np.zeros(S, np.int32))
            prod = vec.get("products", np.zeros(S, np.int32))
            if rx.delay is None:
                now[r] = prod - reac
            elif rx.consuming:
                channel[r] = len(late)
                now[r] = -reac
                late.append(prod)
            else:
                net = prod - reac
                if np.any(net < 0):
                    raise ParameterError(
                        f"delayed reaction {rx.name!r} is non-consuming but its net change removes "
                        f"{', '.join(species[i] for i in np.flatnonzero(net < 0))}: molecules "
                        "not held during the delay could be gone at completion; use consuming=True")
                channel[r] = len(late)
                late.append(net)
            if rx.thinned_by is not None and rx.thinned_by not in index:
                raise ParameterError(f"thinning of reaction {rx.name!r} names species "
                                     f"{rx.thinned_by!r}, which is not in species {species!r}")
        delayed = [rx for rx in reactions if rx.delay is not None]
        self.species = species
        self.names = tuple(rx.name for rx in reactions)
        self.reactants = tuple(tuple((index[s], nu) for s, nu in rx.reactants) for rx in reactions)
        self.functions = tuple(rx.propensity for rx in reactions)
        self.convention = convention
        self.rates = _rate_table(reactions)
        self.delays = jnp.asarray([rx.delay for rx in reactions if rx.delay is not None],
                                  dtype=float).reshape(-1)
        self.change_now = tuple(map(tuple, now.tolist()))
        self.change_late = tuple(tuple(v.tolist()) for v in late)
        self.channel = tuple(channel.tolist())
        self.thinned_by = tuple(-1 if rx.thinned_by is None else index[rx.thinned_by]
                                for rx in delayed)
        self.thinning = (_lane_table(delayed, "thinning", "thinning factors")
                         if any(rx.thinned_by is not None for rx in delayed) else None)
        self.genes = _genes(genes, species, self.names, now, late, channel)

    @property
    def gene_species(self) -> tuple[int, ...]:
        """Positions on the count axis of every gene's free and bound species."""
        return tuple(self.species.index(s) for g in self.genes for s in g)

    @property
    def n_reactions(self) -> int:
        return len(self.names)

    @property
    def n_species(self) -> int:
        return len(self.species)

    @property
    def n_channels(self) -> int:
        """Number of delayed channels (each has its own FIFO queue)."""
        return len(self.change_late)

    def index(self, name: str) -> int:
        """Position of species ``name`` on the count axis."""
        if name not in self.species:
            raise ParameterError(f"unknown species {name!r} (known: {', '.join(self.species)})")
        return self.species.index(name)

    def propensity_rows(self, x) -> list:
        """Propensities of every reaction as a list of R arrays, from a sequence of S count
        arrays of one shape (the lanes); the engine's per-event step keeps every quantity a
        separate lane vector so that XLA fuses the whole step (see engine.py)."""
        named = dict(zip(self.species, x))
        shape = jnp.shape(x[0])
        dtype = x[0].dtype
        rates = self.rates.astype(dtype)
        out = []
        for r, (fn, reactants) in enumerate(zip(self.functions, self.reactants)):
            if fn is not None:
                a = fn(named, rates[..., r])
            else:
                a = jnp.broadcast_to(rates[..., r], shape)
                for s, nu in reactants:
                    for k in range(nu):
                        # Falling factorial: X ... is 0 once fewer than nu molecules remain.
                        a = a * (x[s] - k if k == 0 else jnp.maximum(x[s] - k, 0))
                    if self.convention == "combinatorial":
                        a = a / math.factorial(nu)
            out.append(jnp.broadcast_to(jnp.asarray(a, dtype), shape))
        return out

    def propensities(self, x: Float[Array, "S *lanes"]) -> Float[Array, "R *lanes"]:
        """Propensities (per unit time) of every reaction at counts ``x`` (species first)."""
        return jnp.stack(self.propensity_rows([x[i] for i in range(self.n_species)]))


def _rate_table(reactions) -> Float[Array, "*L R"]:
    """(R,) rates when every reaction's rate is a scalar, else (L, R), scalars repeated."""
    return _lane_table(reactions, "rate", "rates")


def _lane_table(reactions, field: str, what: str) -> Float[Array, "*L n"]:
    """The reactions' ``field`` as (n,) when every value is a scalar, else (L, n), scalars
    repeated."""
    values = [getattr(rx, field) for rx in reactions]
    lanes = {np.shape(v) for v in values} - {()}
    if not lanes:
        return jnp.asarray(values, dtype=float)
    if len(lanes) > 1:
        shapes = ", ".join(f"{rx.name!r}: {np.shape(v)}" for rx, v in zip(reactions, values))
        raise ParameterError(f"per-lane {what} must all have one length L, got shapes {shapes}")
    shape = lanes.pop()
    return jnp.stack([jnp.broadcast_to(jnp.asarray(v, float), shape) for v in values], axis=-1)


def _genes(genes, species, names, now, late, channel) -> tuple[Gene, ...]:
    """Validated gene records: known species, none in two genes, copies kept by every reaction."""
    if isinstance(genes, Gene) or not isinstance(genes, (tuple, list)):
        raise ParameterError(f"genes must be a sequence of Gene(free, bound) records, got "
                             f"{genes!r}")
    out, seen = [], {}
    for i, g in enumerate(genes):
        if not isinstance(g, (tuple, list)) or len(g) != 2:
            raise ParameterError(f"genes[{i}] must be a Gene(free, bound) record or a (free, "
                                 f"bound) pair of species names, got {g!r}")
        g = Gene(*(str(s) for s in g))
        for s in g:
            if s not in species:
                raise ParameterError(f"genes[{i}] = {tuple(g)!r} names species {s!r}, which is "
                                     f"not in species {species!r}")
            if s in seen:
                raise ParameterError(f"genes[{i}] = {tuple(g)!r}: species {s!r} is already in "
                                     f"genes[{seen[s]}]; a species counts copies of one gene")
            seen[s] = i
        f, b = species.index(g.free), species.index(g.bound)
        # Division copies genes: that is only sound if no reaction makes or removes a copy.
        delayed = [r for r in range(len(names)) if channel[r] >= 0]
        rows = [(repr(names[r]), now[r]) for r in range(len(names))] + [
            (f"{names[r]!r} at completion", late[channel[r]]) for r in delayed]
        for what, change in rows:
            if change[f] + change[b] != 0:
                raise ParameterError(f"genes[{i}] = {tuple(g)!r}: reaction {what} changes the "
                                     f"number of copies by {int(change[f] + change[b])}; a "
                                     "reaction may only bind or free a copy")
        out.append(g)
    return tuple(out)


# --- the model's network (docs/model.md section 2) ---

AUTOREPRESSOR_SPECIES = ("X", "XD", "D0", "D1", "T", "D0T", "D1T")
# The power of the system size omega in each rate of reactions 1-10, in order: productions
# (zeroth order in the molecules they make) scale with omega, second-order rates with 1/omega.
AUTOREPRESSOR_OMEGA_POWERS = (-1, 0, 0, 1, -1, 0, 1, -1, 0, 0)
# The power of omega in the thinning factor rho / omega of the repressive signal: T acts
# through its concentration T / omega.
THINNING_OMEGA_POWER = -1


def signal_thinning(params: KineticParams, species: str = "T") -> tuple[str, Any] | None:
    """The thinning of the delayed production by the signal (docs/model.md section 10):
    ``(species, rho / omega)`` with ``signal="repress"`` (a completion yields its product with
    probability ``1 / (1 + rho T / omega)``), None with ``"convert"``."""
    if params.signal != "repress":
        return None
    if params.repress_at != "completion":
        raise ParameterError(f"repress_at={params.repress_at!r} has no stochastic scheme: the "
                             "SSA engines thin a production as it completes; use "
                             "repress_at='completion', or the deterministic model")
    return species, params.rho * params.omega ** THINNING_OMEGA_POWER


def signal_reaction(params: KineticParams, product: str = "X") -> Reaction:
    """Reaction 10 at rate B_T: ``T -> product`` (``signal="convert"``, the paper's "T
    conversion") or ``T -> 0`` (``"repress"``, "T loss")."""
    if params.signal == "repress":
        return Reaction("T loss", {"T": 1}, {}, params.B_T)
    return Reaction("T conversion", {"T": 1}, {product: 1}, params.B_T)


def at_system_size(network: Network, scale: Any) -> Network:
    """The auto-repressor ``network`` (of :func:`autorepressor`) with each lane's system size
    multiplied by ``scale`` (L,): per-lane rates scaled by ``scale ** AUTOREPRESSOR_OMEGA_POWERS``
    and, with the repressive signal, per-lane thinning factors by ``scale ** -1``."""
    scale = jnp.asarray(scale, network.rates.dtype)
    powers = jnp.asarray(AUTOREPRESSOR_OMEGA_POWERS, network.rates.dtype)
    network = eqx.tree_at(lambda n: n.rates, network,
                          network.rates[None, :] * scale[:, None] ** powers[None, :])
    if network.thinning is None:
        return network
    return eqx.tree_at(lambda n: n.thinning, network,
                       network.thinning[None, :] * scale[:, None] ** THINNING_OMEGA_POWER)


def autorepressor(params: KineticParams, with_T: bool | None = None) -> Network:
    """The auto-repressor + T network of one cell (docs/model.md section 2, reactions 1-10).

    System size ``params.omega`` scales the rates (docs/model.md section 1): the production rates
    A and A_T (zeroth order in the molecules they make) by omega, the second-order rates kpd,
    kp1, kp2 by 1/omega. Dimerisation uses ``params.propensity`` (kpd X(X-1), or half that with
    "combinatorial"). ``with_T`` (default: ``params.N > 0``) includes reactions 7-10; without
    them the species T, D0T, D1T stay but never change.

    With ``params.signal="repress"`` (docs/model.md section 10) reaction 10 is "T loss",
    ``T -> 0`` at rate B_T, and each completing production yields its X with probability
    ``1 / (1 + rho T / omega)``, else nothing (with or without reactions 7-10: T is then
    whatever count the cell holds).
    """
    p = params
    if with_T is None:
        with_T = bool(np.asarray(p.N) > 0)
    names = ("dimerisation", "dissociation", "degradation", "production", "repression",
             "derepression", "T production", "T operator binding", "T operator unbinding",
             "signal")
    rate = {n: k * p.omega ** e for n, k, e in zip(
        names, (p.kpd, p.kmd, p.B, p.A, p.kp1, p.km1, p.A_T, p.kp2, p.km2, p.B_T),
        AUTOREPRESSOR_OMEGA_POWERS)}
    rx = [
        Reaction("dimerisation", {"X": 2}, {"XD": 1}, rate["dimerisation"]),
        Reaction("dissociation", {"XD": 1}, {"X": 2}, rate["dissociation"]),
        Reaction("degradation", {"X": 1}, {}, rate["degradation"]),
        Reaction("production", {"D0": 1}, {"D0": 1, "X": 1}, rate["production"], delay=p.tau,
                 thinning=signal_thinning(p)),
        Reaction("repression", {"D0": 1, "XD": 1}, {"D1": 1}, rate["repression"]),
        Reaction("derepression", {"D1": 1}, {"D0": 1, "XD": 1}, rate["derepression"]),
    ]
    if with_T:
        rx += [
            Reaction("T production", {"D1T": 1}, {"D1T": 1, "T": 1}, rate["T production"]),
            Reaction("T operator binding", {"D0T": 1, "X": 1}, {"D1T": 1},
                     rate["T operator binding"]),
            Reaction("T operator unbinding", {"D1T": 1}, {"D0T": 1, "X": 1},
                     rate["T operator unbinding"]),
            signal_reaction(p),
        ]
    return Network(AUTOREPRESSOR_SPECIES, rx, convention=p.propensity,
                   genes=(Gene("D0", "D1"), Gene("D0T", "D1T")))


def autorepressor_counts(params: KineticParams, X: Any = 0, XD: Any = 0, T: Any = 0) -> np.ndarray:
    """Initial counts (S,) of the auto-repressor: free promoter (D0 = 1) and free T operators
    (D0T = N), with the given X, XD, T counts."""
    return np.array([X, XD, 1, 0, T, params.N, 0])
