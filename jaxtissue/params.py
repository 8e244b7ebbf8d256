"""Parameter pytrees of the model, their validation, and the paper's presets.

Conventions are those of ``docs/model.md``: rate names follow its section 2
(``kpd = k_{+d}``, ``kmd = k_{-d}``, ...), the reduced model is that of its section 3.

Parameters are immutable equinox Modules. Numeric fields are stored as numpy values (a Python
number becomes a numpy scalar: ``np.float64`` for a rate, whose type is also a Python float;
``np.int64`` for the count N, ``np.bool_`` for a switch; a list becomes an array), so they are
pytree leaves that every transformation traces: a parameter set can be passed through ``jit`` and
``eqx.filter_jit`` (a new value is a new input, never a new compilation), stacked for ``vmap``
and differentiated with ``grad``; options (strings) are static fields. numpy rather than jax
arrays, so that host-side code (steady states, Hopf points, cost estimates) keeps float64
whatever jax's precision. Validation (:mod:`jaxtissue.validation`) runs when a parameter set is
built from concrete numbers; inside ``jit``/``vmap``/``grad`` (traced values) it is skipped,
because the values were validated when the concrete parameters were built.
"""

from __future__ import annotations

import dataclasses
import functools
from typing import Any, Mapping

import equinox as eqx
import jax
import numpy as np

from .errors import ParameterError
from .validation import (_concrete, check_count, check_nonnegative, check_option, check_positive,
                         plain)

PREFACTORS = ("derived", "paper")
PROPENSITIES = ("mass_action", "combinatorial")
# The role of T arriving in a cell: converted into X (the paper) or repressing X production.
SIGNALS = ("convert", "repress")
# When the repressive signal acts on a production: as it completes (the signal of now) or as
# it starts (the signal of tau ago; deterministic model only).
REPRESS_AT = ("completion", "initiation")
# The fields of KineticParams that are options (text), not numbers.
OPTION_FIELDS = ("prefactor", "propensity", "signal", "repress_at")


def format_fields(module: eqx.Module, width: int = 88) -> str:
    """``Name(field=value, ...)`` with every field of a parameter Module, wrapped at ``width``.

    Equinox's own repr leaves out each field whose value *is* its default object, and the
    presets' numbers are those very objects (CPython stores equal float literals of one module
    as one constant), so ``preset("fig3")`` printed as ``KineticParams()``. A parameter set that is
    printed, logged or saved must show every value, defaults included.
    """
    head = f"{type(module).__name__}("
    indent = " " * len(head)
    items = [f"{f.name}={_format_value(getattr(module, f.name))}"
             for f in dataclasses.fields(module)]
    lines, line = [], head
    for i, item in enumerate(items):
        piece = item + ("," if i < len(items) - 1 else "")
        if line in (head, indent):
            line += piece
        elif len(line) + 1 + len(piece) < width:
            line += " " + piece
        else:
            lines.append(line)
            line = indent + piece
    lines.append(line + ")")
    return "\n".join(lines)


def _format_value(value: Any) -> str:
    """A scalar as its Python repr (``500.0``, ``'derived'``); arrays and traced values as
    equinox shows them (``f32[3]``), since a batch of parameters has no single value."""
    if isinstance(value, np.generic):
        value = value.item()
    if isinstance(value, (str, bool, int, float)):
        return repr(value)
    if isinstance(value, (np.ndarray, jax.Array)) and not isinstance(value, jax.core.Tracer) \
            and np.ndim(value) == 0:
        return repr(np.asarray(value).item())
    return eqx.tree_pformat(value)


def _as_leaf(value: Any, real: bool) -> Any:
    """A numeric field's value as a numpy value: Python and numpy numbers become numpy scalars
    (nested lists of them arrays), of float64 where the field is ``real`` and the value an
    integer (a rate typed as ``10`` is the rate 10.0: integers would overflow and refuse
    negative powers) and of their own dtype otherwise; jax arrays, tracers and anything that is
    not a number are kept as given, for validation to name."""
    if isinstance(value, (jax.Array, np.ndarray)):
        return value
    if isinstance(value, (bool, int, float, np.generic, list, tuple)):
        arr = np.asarray(value)
        if arr.dtype.kind in "biu" and real:
            arr = arr.astype(np.float64)
        if arr.dtype.kind in "biuf":
            return arr[()] if arr.ndim == 0 else arr
    return value


def _number(default: Any, real: bool = True) -> Any:
    """A numeric parameter field with ``default``, stored as an array (see the module's doc):
    ``real`` (float) unless the field is a count or a switch."""
    return eqx.field(default=default, converter=functools.partial(_as_leaf, real=real))


class KineticParams(eqx.Module):
    """Kinetic parameters of one cell's gene network and of T transport (docs/model.md 1-3).

    All rates are per unit dimensionless time; molecule numbers are counts at ``omega = 1``.
    Defaults are those of the paper's Fig. 3 caption with ``B_T = 1`` (docs/model.md, section 8).

    Attributes:
        A: production rate of X from a free promoter D0 (reaction 4), completed after ``tau``.
            Default 500.
        B: degradation rate of X monomers (reaction 3). Default 5.
        tau: transcription/translation delay of reaction 4; must be > 0. Default 6.
        kpd: dimerisation rate ``k_{+d}`` (reaction 1). Default 200.
        kmd: dimer dissociation rate ``k_{-d}`` (reaction 2). Default 1000.
        kp1: repression (promoter binding) rate ``k_{+1}`` (reaction 5). Default 100.
        km1: promoter unbinding rate ``k_{-1}`` (reaction 6). Default 1000.
        kp2: T-operator binding rate ``k_{+2}`` (reaction 8). Default 100.
        km2: T-operator unbinding rate ``k_{-2}`` (reaction 9). Default 1000.
        A_T: production rate of T per occupied T operator (reaction 7). Default 500.
        B_T: rate of reaction 10: with ``signal="convert"`` the conversion of T into X, with
            ``"repress"`` the loss of T; not given by the paper. Default 1.
        N: number of T-gene operator copies (a non-negative integer; 0 means no T). Default 1.
        alpha: transfer coefficient of T across a shared edge, per unit edge length. Default 0.05.
        omega: system size: concentrations are counts / omega (docs/model.md 1). Default 1.
        prefactor: ``"derived"`` (c = delta, the limit of the reactions; default) or ``"paper"``
            (c = eps, as printed in Eq. 10), the coefficient in ``(1 + 4 c x) dx/dt``.
        propensity: ``"mass_action"`` (``kpd X (X-1)``, default) or ``"combinatorial"``
            (``kpd X (X-1) / 2``) for the stochastic dimerisation propensity.
        signal: the role of T (docs/model.md 10): ``"convert"`` (T -> X at rate B_T, the
            paper; default) or ``"repress"`` (T is lost at rate B_T and divides the completing
            delayed production by ``1 + rho theta``).
        rho: repression strength of T per unit concentration (``signal="repress"`` only).
            Default 0.1.
        repress_at: when the repressive signal acts on a production (``signal="repress"``
            only, docs/model.md 10): ``"completion"`` (divided by ``1 + rho theta(t)`` as it
            completes; default, every engine) or ``"initiation"`` (by ``1 + rho theta(t -
            tau)``, the signal when it started; the deterministic model and its stability
            tools only: the stochastic engines refuse it).

    Derived quantities: ``delta = kpd/kmd``, ``eps = kp1/km1``, ``sigma = kp2/km2``,
    ``K = eps*delta``, ``c`` (the prefactor coefficient).
    """

    A: Any = _number(500.0)
    B: Any = _number(5.0)
    tau: Any = _number(6.0)
    kpd: Any = _number(200.0)
    kmd: Any = _number(1000.0)
    kp1: Any = _number(100.0)
    km1: Any = _number(1000.0)
    kp2: Any = _number(100.0)
    km2: Any = _number(1000.0)
    A_T: Any = _number(500.0)
    B_T: Any = _number(1.0)
    N: Any = _number(1, real=False)
    alpha: Any = _number(0.05)
    omega: Any = _number(1.0)
    rho: Any = _number(0.1)
    prefactor: str = eqx.field(default="derived", static=True)
    propensity: str = eqx.field(default="mass_action", static=True)
    signal: str = eqx.field(default="convert", static=True)
    repress_at: str = eqx.field(default="completion", static=True)

    def __check_init__(self):
        for name in ("A", "B", "kpd", "kp1", "kp2", "A_T", "B_T", "alpha", "rho"):
            check_nonnegative(name, getattr(self, name))
        # The dissociation rates divide in delta, eps, sigma; omega divides counts.
        for name in ("tau", "kmd", "km1", "km2", "omega"):
            check_positive(name, getattr(self, name))
        check_count("N", self.N)
        check_option("prefactor", self.prefactor, PREFACTORS)
        check_option("propensity", self.propensity, PROPENSITIES)
        check_option("signal", self.signal, SIGNALS)
        check_option("repress_at", self.repress_at, REPRESS_AT)

    @property
    def delta(self):
        """Dimerisation equilibrium constant kpd/kmd."""
        return self.kpd / self.kmd

    @property
    def eps(self):
        """Promoter repression equilibrium constant kp1/km1."""
        return self.kp1 / self.km1

    @property
    def sigma(self):
        """T-operator activation equilibrium constant kp2/km2."""
        return self.kp2 / self.km2

    @property
    def K(self):
        """Repression strength eps*delta in A / (1 + K x(t - tau)^2)."""
        return self.eps * self.delta

    @property
    def c(self):
        """Coefficient c of the prefactor (1 + 4 c x): delta ("derived") or eps ("paper")."""
        return self.delta if self.prefactor == "derived" else self.eps

    def __repr__(self) -> str:
        return format_fields(self)

    def replace(self, **changes: Any) -> "KineticParams":
        """A copy with fields changed; see :func:`replace_params` for the accepted names."""
        return replace_params(self, **changes)


BOUNDARIES = ("pinned", "periodic", "free")
DIVISION_TRIGGERS = ("area", "reference")
S0_HEXAGON = 3.0 * 3.0 ** 0.5 / 2.0  # area of the regular hexagon of side 1


# The random force may move a vertex by at most this fraction of the initial edge per step
# (its standard deviation times dt): the step guard's default limit, beyond which most of
# every random step would be clipped by the guard rather than move the tissue.
MAX_NOISE_STEP = 0.25


class TissueParams(eqx.Module):
    """Parameters of the vertex-model mechanics, T1 and proliferation (docs/model.md, section 5).

    Lengths are in units of the initial hexagon side, time in the paper's units. The energy is
    Eq. 1, ``E = 1/2 sum_cells (kappa L^2 + eta (S - S0)^2)``; the motion is Eq. 2,
    ``dR/dt = F H(|F| - F0)`` with ``F = -dE/dR + F_st``.

    Attributes:
        kappa: contractility of the cell perimeter L (energy / length^2); > 0. Default 1.
        eta: area elasticity (energy / area^2); > 0. Default 1.
        S0: reference area of a cell; > 0. Default 3 sqrt(3)/2 (the unit hexagon).
        F0: threshold force below which a vertex does not move; >= 0. Default 0.02.
        noise: standard deviation of each component of the random force F_st, drawn
            independently per vertex and step (force units); >= 0, with ``noise * dt`` at
            most :data:`MAX_NOISE_STEP` of the initial edge. Default 0.01.
        dt: time step of the mechanics (and of the coupled transport); > 0. Default 0.05.
        t1_threshold: an inner edge shorter than this is flipped (T1); > 0. Default 0.1.
        t1_new_length: length of the edge a T1 creates; > t1_threshold. Default 0.15.
        boundary: ``"pinned"`` (default), ``"periodic"`` or ``"free"``: the stripe's
            boundary option (static).
        division: whether cells grow and divide (static). Default False.
        growth_rate: growth of each cell's reference area per unit time when division is on;
            >= 0. Default 0.02 * S0 (of the default S0).
        division_area: a cell divides when its area exceeds this (or its reference area
            reaches it, see ``division_trigger``); > 0. Default 2 * S0.
        step_guard: whether the mechanics step guards the cells (a bool leaf, not static:
            off and on are the same compiled step; default True):
            a vertex moves at most ``step_limit`` times its shortest incident edge per step,
            and a step that would invert a cell or make it non-simple is shortened there
            (:func:`jaxtissue.tissue.guard_displacements`). At the default noise it never
            acts, so it changes nothing there.
        step_limit: that fraction; in (0, 0.5]. Default 0.25.
        division_trigger: what reaches ``division_area`` to make a cell divide (static):
            ``"area"`` (default: the cell's actual area) or ``"reference"`` (its reference
            area, a growth clock: each cell divides once per
            ``(division_area - S0) / growth_rate`` time units whatever its neighbours let its
            area be, so a confined tissue becomes denser).
    """

    kappa: Any = _number(1.0)
    eta: Any = _number(1.0)
    S0: Any = _number(S0_HEXAGON)
    F0: Any = _number(0.02)
    noise: Any = _number(0.01)
    dt: Any = _number(0.05)
    t1_threshold: Any = _number(0.1)
    t1_new_length: Any = _number(0.15)
    boundary: str = eqx.field(default="pinned", static=True)
    division: bool = eqx.field(default=False, static=True)
    growth_rate: Any = _number(0.02 * S0_HEXAGON)
    division_area: Any = _number(2.0 * S0_HEXAGON)
    division_trigger: str = eqx.field(default="area", static=True)
    step_guard: Any = _number(True, real=False)
    step_limit: Any = _number(0.25)

    def __check_init__(self):
        for name in ("kappa", "eta", "S0", "dt", "t1_threshold", "division_area"):
            check_positive(name, getattr(self, name))
        for name in ("F0", "noise", "growth_rate"):
            check_nonnegative(name, getattr(self, name))
        check_positive("t1_new_length", self.t1_new_length)
        noise, dt = _concrete(self.noise), _concrete(self.dt)
        # A random step of a large fraction of an edge tears the lattice apart in a few steps
        # (the step guard can only shorten it, and the tissue would show the noise).
        if noise is not None and dt is not None and np.any(noise * dt > MAX_NOISE_STEP):
            raise ParameterError(
                f"noise={plain(self.noise)} moves a vertex by ~noise * dt = {float(np.max(noise * dt)):.3g} "
                f"per step (one standard deviation), more than {MAX_NOISE_STEP:g} of the initial "
                f"edge; at dt={plain(self.dt)} use noise <= {MAX_NOISE_STEP / float(np.min(dt)):.3g}")
        new, old = _concrete(self.t1_new_length), _concrete(self.t1_threshold)
        # A new edge at or below the threshold would be flipped back at once.
        if new is not None and old is not None and np.any(new <= old):
            raise ParameterError(f"t1_new_length must be > t1_threshold={plain(self.t1_threshold)}, "
                                 f"got {plain(self.t1_new_length)}")
        check_option("boundary", self.boundary, BOUNDARIES)
        check_option("division_trigger", self.division_trigger, DIVISION_TRIGGERS)
        check_positive("step_limit", self.step_limit)
        limit = _concrete(self.step_limit)
        # Two ends of an edge moving towards each other by more than half of it could cross.
        if limit is not None and np.any(limit > 0.5):
            raise ParameterError(f"step_limit must be in (0, 0.5], got {plain(self.step_limit)}")
        s0, area = _concrete(self.S0), _concrete(self.division_area)
        # The daughters restart at S0: a clock that starts at or past its end never stops.
        if (self.division_trigger == "reference" and s0 is not None and area is not None
                and np.any(area <= s0)):
            raise ParameterError(f"division_area must be > S0={plain(self.S0)} with "
                                 f"division_trigger='reference', got {plain(self.division_area)}")
        if not isinstance(self.division, (bool, np.bool_)):
            raise ParameterError(f"division must be true or false, got {self.division!r}")
        guard = self.step_guard
        if not (isinstance(guard, jax.Array) or np.asarray(guard).dtype == bool):
            raise ParameterError(f"step_guard must be true or false, got {plain(guard)}")

    def __repr__(self) -> str:
        return format_fields(self)

    def replace(self, **changes: Any) -> "TissueParams":
        """A copy with fields changed, validated again (see :func:`replace_params`)."""
        return replace_params(self, **changes)


# Derived names accepted by ``replace``: each sets the forward rate, keeping the reverse one.
_DERIVED = {"delta": ("kpd", "kmd"), "eps": ("kp1", "km1"), "sigma": ("kp2", "km2")}


def replace_params(params: eqx.Module, **changes: Any) -> eqx.Module:
    """Return a copy of a parameter Module with some fields changed, validated again.

    Besides field names, ``KineticParams`` accepts the derived names ``delta``, ``eps`` and
    ``sigma``: each sets the forward rate (kpd, kp1, kp2) so that the ratio takes the given
    value with the reverse rate unchanged. An unknown name raises ParameterError.
    """
    fields = {f.name for f in dataclasses.fields(params)}
    values = {f.name: getattr(params, f.name) for f in dataclasses.fields(params)}
    for name, value in changes.items():
        if name in fields:
            values[name] = value
        elif isinstance(params, KineticParams) and name in _DERIVED:
            forward, reverse = _DERIVED[name]
            check_nonnegative(name, value)
            values[forward] = value * values[reverse]
        else:
            known = sorted(fields | (set(_DERIVED) if isinstance(params, KineticParams) else set()))
            raise ParameterError(f"unknown parameter {name!r} (known: {', '.join(known)})")
    return type(params)(**values)


# The paper's parameter sets. Fig. 2a fixes only eps = 0.1 and delta = 0.2 (the curve is in the
# (tau*A, tau*B) plane); its marked points are (3000, 30) inside and (120, 30) outside.
PRESETS: Mapping[str, Mapping[str, Any]] = {
    # Fig. 2a: eps = kp1/km1 = 0.1, delta = kpd/kmd = 0.2; upper marked point (tau A, tau B) = (3000, 30).
    "fig2a": dict(A=500.0, B=5.0, tau=6.0, N=0),
    # Fig. 2b: lone cell below Hopf, no T.
    "fig2b": dict(A=20.0, B=5.0, tau=6.0, kp1=100.0, kpd=200.0, km1=1000.0, kmd=1000.0, N=0),
    # Fig. 3: above the lone-cell Hopf curve, tissue with T (B_T not given; docs/model.md section 8).
    "fig3": dict(A=500.0, A_T=500.0, B=5.0, tau=6.0, N=1, alpha=0.05, kpd=200.0, kmd=1000.0,
                 km1=1000.0, km2=1000.0, kp1=100.0, kp2=100.0),
    # Fig. 4: as Fig. 3 but far below Hopf, A = 20, N = 8.
    "fig4": dict(A=20.0, A_T=500.0, B=5.0, tau=6.0, N=8, alpha=0.05, kpd=200.0, kmd=1000.0,
                 km1=1000.0, km2=1000.0, kp1=100.0, kp2=100.0),
}


def preset(name: str, **overrides: Any) -> KineticParams:
    """The paper's parameter set ``name`` (one of PRESETS), with optional overrides."""
    check_option("preset", name, tuple(PRESETS))
    return KineticParams(**PRESETS[name]).replace(**overrides)


def as_float64(params: eqx.Module) -> eqx.Module:
    """The parameters' numbers as float64 jax arrays, for code that runs inside
    ``jax.enable_x64(True)``: a numpy number given to jit there may reach the program as a
    float32 copy made by an earlier call outside the context (an executable compiled for
    float64 then refuses it)."""
    return jax.tree_util.tree_map(lambda v: jax.numpy.asarray(v, jax.numpy.float64), params)


# --- time steps of the fixed-step solvers ---

def working_precision() -> tuple[str, float]:
    """Name and machine epsilon of jax's default float: float32, or float64 in 64-bit mode."""
    dtype = np.dtype(jax.dtypes.canonicalize_dtype(np.float64))
    return dtype.name, float(np.finfo(dtype).eps)


# Stability polynomials R(z) (lowest power first): a step of y' = lambda y multiplies y by
# R(dt lambda), so the method is linearly stable where |R(dt lambda)| <= 1.
STABILITY_POLYNOMIALS = {"euler": (1.0, 1.0), "rk4": (1.0, 1.0, 1 / 2, 1 / 6, 1 / 24)}


def stable_step_bound(rates: Any, method: str) -> float:
    """Largest step for which ``method`` is linearly stable on every decaying mode
    ``exp(lambda t)``, ``lambda`` in ``rates`` with Re < 0 (inf where there is none).

    Found by bisection on ``|R(dt lambda)| <= 1``; for Euler and a real lambda it is -2/lambda."""
    lam = np.asarray(rates, complex).ravel()
    lam = lam[lam.real < 0]
    if not lam.size:
        return float("inf")
    coeffs = np.asarray(STABILITY_POLYNOMIALS[method])[::-1]

    def stable(dt):
        return bool(np.all(np.abs(np.polyval(coeffs, dt * lam)) <= 1 + 1e-12))

    lo, hi = 0.0, 4.0 / float(np.abs(lam).max())
    while stable(hi):
        lo, hi = hi, 2 * hi
    for _ in range(60):
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if stable(mid) else (lo, mid)
    return lo


def grid_step(tau: float, most: float) -> float:
    """The largest step ``tau / k`` (k a positive integer) that is at most ``most``."""
    return tau / max(1, int(np.ceil(tau / most * (1 - 1e-12))))


def check_time_step(dt: float, t1: float, tau: float, *, method: str, y0: Any, increment: Any,
                    scale: Any, rates: Any) -> None:
    """Refuse a fixed step that cannot give a meaningful answer in the working precision.

    Args:
        dt, t1, tau: the step, the end time and the delay (the step must divide it).
        method: ``"euler"`` or ``"rk4"``.
        y0: the start state (one array per component, flattened over cells).
        increment: ``dt |f(y0)|`` per component, the first step's change.
        scale: per component, the larger of ``|y0|`` and ``|y*|`` (the steady state).
        rates: eigenvalues of the instantaneous Jacobian at the steady state (every mode).

    Raises ParameterError, naming ``dt`` and the fix, where (1) ``t + dt == t`` in the
    working precision at the end time; (2) the first step is below the rounding of the state,
    which then never moves; (3) a deviation from the steady state changes per step by less than
    the rounding of itself (``dt |lambda| < eps`` for its slowest mode), so it cannot relax;
    (4) ``dt`` exceeds the linear stability bound of the method on the instantaneous part at
    the steady state (:func:`stable_step_bound`); (5) the first step changes a component by
    more than its scale, so the explicit step overshoots.
    """
    name, eps = working_precision()
    real = np.dtype(name).type
    more = "use `x64` (jax_enable_x64)" if name == "float32" else "use a larger step"
    if real(t1) + real(dt) == real(t1):
        raise ParameterError(f"`dt`={plain(dt)} is below the rounding of t = {plain(t1)} in "
                             f"{name} (t + dt == t); {more} or a larger `dt`")
    for k, (y, inc) in enumerate(zip(y0, increment)):
        y, inc = np.abs(np.asarray(y, float)), np.asarray(inc, float)
        stuck = (inc > 0) & (inc < 0.5 * eps * y)
        if np.any(stuck):
            i = int(np.argmax(stuck))
            raise ParameterError(f"`dt`={plain(dt)}: the first step changes the state by "
                                 f"{inc.flat[i]:.3g}, below the {name} rounding of its value "
                                 f"{y.flat[i]:.6g}, so it never moves; {more} or a larger "
                                 "`dt`")
    lam = np.abs(np.asarray(rates, complex).ravel())
    lam = lam[lam > 0]
    if lam.size and dt * lam.min() < eps:
        raise ParameterError(f"`dt`={plain(dt)}: a deviation from the steady state changes "
                             f"by dt*|lambda| = {dt * lam.min():.3g} of itself per step, below "
                             f"the {name} rounding {eps:.3g}, so it cannot relax or grow; {more} "
                             "or a larger `dt`")
    bound = stable_step_bound(rates, method)
    if dt > bound:
        raise ParameterError(f"`dt`={plain(dt)} exceeds the linear stability bound of "
                             f"{method} at the steady state, dt <= {bound:.4g}; use `dt`="
                             f"{grid_step(tau, bound):g} or smaller")
    for inc, sc in zip(increment, scale):
        inc, sc = float(np.max(inc)), float(np.max(sc))
        if sc > 0 and inc > sc:
            raise ParameterError(
                f"`dt`={plain(dt)}: the first {method} step changes the state by {inc:.3g}, "
                f"more than its scale {sc:.3g} (the larger of the start and the steady state), "
                f"so the step overshoots; use `dt`={grid_step(tau, dt * sc / inc):g} or "
                "smaller")
