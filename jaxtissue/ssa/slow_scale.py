"""Slow-scale delayed SSA of the auto-repressor (Cao, Gillespie & Petzold, J. Chem. Phys. 122,
014116 (2005)): the fast reversible reactions are replaced by their stationary law.

Reactions 1, 2, 5, 6, 8, 9 (dimerisation, repression, T-operator binding; docs/model.md
section 2) are fast and conserve the slow variable ``Y = X + 2 XD + 2 D1 + D1T``. Their network
is reversible with deficiency zero, so on each class (fixed Y, one promoter, N operator sites)
the stationary law is product-form (Anderson, Craciun & Kurtz, Bull. Math. Biol. 72 (2010)
1947)::

    pi(XD, b, k | Y)  ~  delta^XD / (X! XD!) * (eps delta)^b * sigma^k / (k! (N - k)!),
    X = Y - 2 XD - 2 b - k >= 0,  b = D1 in {0, 1},  k = D1T in 0..N,

with delta = kpd/kmd (halved for the combinatorial propensity), eps = kp1/km1, sigma = kp2/km2,
each divided by the system size omega. The slow process over (Y, T) fires degradation
``B <X|Y>``, the delayed production ``A omega <D0|Y>`` (Y += 1 after tau, non-consuming),
T production ``A_T omega <D1T|Y>`` and T conversion ``B_T T`` (T -= 1, Y += 1); with the
repressive signal (docs/model.md section 10) T loss ``B_T T`` (T -= 1) instead, and each
completing production yields its Y with probability ``1 / (1 + rho T / omega)``, as in the exact
network: the signal acts on the slow reactions only, so the fast law is the same. Its propensities
change only at its own events, so the exact engine (:mod:`.engine`) simulates the reduced
process exactly: :func:`slow_scale_network` is an ordinary :class:`~.network.Network` whose
user propensities look the conditional means up in tables over Y = 0..y_max.

The tables come from the dimer partition function ``Z(n) = sum_d delta^d / ((n-2d)! d!)``,
the coefficient of t^n in exp(t + delta t^2), which obeys ``(n+1) Z(n+1) = Z(n) + 2 delta
Z(n-1)``: its ratio r(n) = Z(n)/Z(n-1) is one scan in log space (positive terms only, no
cancellation), and ``<X | n> = 1/r(n)``, ``<X(X-1) | n> = 1/(r(n) r(n-1))``. Differences of
log Z over the few (b, k) classes are sums of a few log r, never differences of large
cumulative sums, so float32 tables hold to Y ~ 1e5.
"""

from __future__ import annotations

import functools
import hashlib
import math
from collections.abc import Mapping
from typing import Any, NamedTuple

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jax.scipy.special import gammaln, logsumexp, xlogy
from jaxtyping import Array, Float, Int, PRNGKeyArray

from ..errors import CapacityError, ParameterError
from ..params import KineticParams
from ..results import Result, Status
from ..validation import check_count, check_positive_int
from .driver import SSARun, simulate
from .engine import SSAState, init_state
from .engine import divide as divide_lanes
from .network import (AUTOREPRESSOR_SPECIES, Network, Reaction, signal_reaction,
                      signal_thinning)

SLOW_SPECIES = ("Y", "T", "overflow")
"""Species of the slow-scale network: the slow variable Y, the transport protein T, and a
flag that a lane's Y left the tables (0, or 1 once it did)."""

# Rate of the overflow reaction: so far above every other propensity that it fires at the
# instant Y leaves the table (waiting time ~1e-30, chosen with probability 1 - 1e-25), before
# any lookup past the table could matter. The lane's run is discarded and redone.
_OVERFLOW_RATE = 1e30
# Above this many Y the dense table of the dimer law per class would not fit comfortably in
# memory ((n/2)^2/2 entries); larger classes are drawn from a skewness-corrected normal law.
EXACT_BELOW = 2048


def fast_constants(params: KineticParams):
    """(delta, eps, sigma) of the fast law in counts: per docs/model.md sections 1-2,
    delta = kpd/kmd (halved for ``propensity="combinatorial"``), eps = kp1/km1,
    sigma = kp2/km2, each divided by ``omega``."""
    p = params
    delta = p.kpd / p.kmd / p.omega
    if p.propensity == "combinatorial":
        delta = delta / 2
    return delta, p.kp1 / p.km1 / p.omega, p.kp2 / p.km2 / p.omega


def n_sites(params: KineticParams) -> int:
    """The number N of T-operator sites as a Python int (it sets the tables' shape)."""
    if isinstance(params.N, jax.core.Tracer):
        raise ParameterError("N must be concrete (it sets the shape of the slow-scale tables), "
                             "got a traced value")
    check_count("N", params.N)
    return int(np.asarray(params.N))


class FastLaw(eqx.Module):
    """The fast subsystem's stationary law, tabulated over the slow variable Y = 0..y_max.

    Attributes:
        y_max: the largest Y in the tables (static).
        N: T-operator sites (static).
        dense: classes n = 0..dense have an exact inverse-CDF table of the dimer law (static);
            larger ones are drawn from an approximation (see :func:`sample_fast_state`).
        log_ratio: (y_max+1,) log r(n) = log Z(n) - log Z(n-1) of the dimer partition function
            (entry 0 is unused: 0).
        class_cdf: (y_max+1, 2(N+1)) CDF of (b, k) given Y, index b (N+1) + k.
        mean_X, mean_D0, mean_D1T: (y_max+1,) conditional means given Y.
        var_X: (y_max+1,) conditional variance of X given Y.
        dimer_cdf: (dense+1, dense//2+1) CDF of the dimer count d given n = X + 2 d.
    """

    y_max: int = eqx.field(static=True)
    N: int = eqx.field(static=True)
    dense: int = eqx.field(static=True)
    log_ratio: Float[Array, " Y"]
    class_cdf: Float[Array, "Y BK"]
    mean_X: Float[Array, " Y"]
    mean_D0: Float[Array, " Y"]
    mean_D1T: Float[Array, " Y"]
    var_X: Float[Array, " Y"]
    dimer_cdf: Float[Array, "n d"]


def _dimer_log_ratio(delta, y_max: int, dtype):
    """log r(n), n = 0..y_max, from (n+1) r(n+1) = 1 + 2 delta / r(n), r(1) = 1."""
    log2d = jnp.log(2 * jnp.asarray(delta, dtype))

    def step(lr, n):
        nxt = jnp.logaddexp(0.0, log2d - lr) - jnp.log(n + 1.0)
        return nxt, nxt

    n = jnp.arange(1, max(y_max, 1), dtype=dtype)
    _, rest = jax.lax.scan(step, jnp.zeros((), dtype), n)
    return jnp.concatenate([jnp.zeros((2,), dtype), rest])[:y_max + 1]


def fast_law(params: KineticParams, y_max: int, exact_below: int = EXACT_BELOW) -> FastLaw:
    """Tables of the fast law over Y = 0..y_max for ``params`` (pure in the rate parameters:
    jittable and differentiable in them; N must be concrete, since it sets the shapes).

    Args:
        params: kinetic parameters (kpd, kmd, kp1, km1, kp2, km2, N, omega, propensity).
        y_max: largest slow variable Y tabulated (>= 1).
        exact_below: classes up to min(y_max, exact_below) get an exact inverse-CDF table of
            the dimer law for :func:`sample_fast_state`; larger ones an approximation.
    """
    check_positive_int("y_max", y_max)
    check_positive_int("exact_below", exact_below)
    N = n_sites(params)
    delta, eps, sigma = fast_constants(params)
    dtype = jnp.result_type(float)
    return _tables(*(jnp.asarray(v, dtype) for v in (delta, eps, sigma)), N=N, y_max=int(y_max),
                   dense=int(min(y_max, exact_below)))


@functools.partial(jax.jit, static_argnames=("N", "y_max", "dense"))
def _tables(delta, eps, sigma, *, N: int, y_max: int, dense: int) -> FastLaw:
    dtype = delta.dtype
    lr = _dimer_log_ratio(delta, y_max, dtype)
    Y = jnp.arange(y_max + 1)
    # lr at Y - i for i = 0..N+1 (0 below the table's start; those entries are masked).
    J = N + 2
    shifted = jnp.stack([jnp.where(Y - i >= 1, lr[jnp.maximum(Y - i, 0)], 0.0)
                         for i in range(J)], axis=1)                         # (Y, J)
    # log Z(Y - j) - log Z(Y) = -(sum of lr over Y - j + 1 .. Y).
    drop = jnp.concatenate([jnp.zeros((y_max + 1, 1), dtype), jnp.cumsum(shifted, axis=1)],
                           axis=1)                                           # (Y, J + 1)
    b = jnp.repeat(jnp.arange(2), N + 1)
    k = jnp.tile(jnp.arange(N + 1), 2)
    j = 2 * b + k
    bf, kf = b.astype(dtype), k.astype(dtype)
    logw = (-drop[:, j] + xlogy(bf, eps * delta) + xlogy(kf, sigma)
            - gammaln(k + 1.0) - gammaln(N - k + 1.0))
    n = Y[:, None] - j[None, :]
    logw = jnp.where(n >= 0, logw, -jnp.inf)
    prob = jnp.exp(logw - logsumexp(logw, axis=1, keepdims=True))           # (Y, 2(N+1))
    nn = jnp.maximum(n, 0)
    # <X | n> = 1/r(n) and <X(X-1) | n> = 1/(r(n) r(n-1)), 0 where n < 1 (resp. n < 2).
    ex = jnp.where(n >= 1, jnp.exp(-lr[nn]), 0.0)
    exx = jnp.where(n >= 2, jnp.exp(-lr[nn] - lr[jnp.maximum(nn - 1, 0)]), 0.0)
    mean_X = jnp.sum(prob * ex, axis=1)
    var_X = jnp.sum(prob * (exx + ex), axis=1) - mean_X ** 2
    d = jnp.arange(dense // 2 + 1)
    m = jnp.arange(dense + 1)[:, None]
    x = m - 2 * d[None]
    logd = jnp.where(x >= 0, xlogy(d.astype(dtype), delta) - gammaln(jnp.maximum(x, 0) + 1.0)
                     - gammaln(d + 1.0), -jnp.inf)
    dimer = jnp.cumsum(jnp.exp(logd - logsumexp(logd, axis=1, keepdims=True)), axis=1)
    return FastLaw(y_max=y_max, N=N, dense=dense, log_ratio=lr,
                   class_cdf=jnp.cumsum(prob, axis=1), mean_X=mean_X,
                   mean_D0=jnp.sum(prob[:, :N + 1], axis=1),
                   mean_D1T=jnp.sum(prob * k, axis=1), var_X=jnp.maximum(var_X, 0.0),
                   dimer_cdf=dimer)


def _first_at_least(cdf_at, u, size: int):
    """Smallest index i in [0, size) with cdf_at(i) >= u (size - 1 if none: the last CDF entry
    may round below 1), by bisection: log2(size) single-element gathers per lane instead of a
    row each."""
    lo = jnp.zeros(jnp.shape(u), jnp.int32)
    hi = jnp.full(jnp.shape(u), size - 1, jnp.int32)

    def body(_, bounds):
        lo, hi = bounds
        mid = (lo + hi) // 2
        below = cdf_at(mid) < u
        return jnp.where(below, mid + 1, lo), jnp.where(below, hi, mid)

    lo, _ = jax.lax.fori_loop(0, max(1, int(size).bit_length()), body, (lo, hi))
    return lo


class FastState(NamedTuple):
    """Counts of the fast species drawn from the fast law (int32, the shape of Y)."""

    X: Int[Array, "..."]
    XD: Int[Array, "..."]
    D1: Int[Array, "..."]
    D1T: Int[Array, "..."]


# Jitted: called eagerly (a frame of a run, a record), its bisection loops would otherwise be
# compiled anew at every call (~0.2 s each).
@eqx.filter_jit
def sample_fast_state(law: FastLaw, Y: Int[Array, "..."], key: PRNGKeyArray) -> FastState:
    """Draw (X, XD, D1, D1T) from pi(. | Y), independently for each entry of ``Y``.

    (b, k) = (D1, D1T) come from the class CDF, then the dimer count d from the law of d given
    n = Y - 2 b - k. For n <= ``law.dense`` this is exact (inverse CDF). Above, X given n is
    drawn from its Cornish-Fisher quantile (the normal quantile corrected by the exact
    skewness; mean and variance exact) and rounded: an approximation whose total-variation
    distance to the exact law is 1.6e-4 at n = 1e5, delta = 0.2 (the plain normal's: 6e-3),
    measured in the tests against the exact law in float64.
    Pure and jittable; an entry of Y outside 0..y_max is an error (``eqx.error_if``).
    """
    Y = jnp.asarray(Y, jnp.int32)
    Y = eqx.error_if(Y, (Y < 0) | (Y > law.y_max),
                     f"Y must be in 0..y_max = {law.y_max} of the fast-law tables")
    k_class, k_dimer = jax.random.split(key)
    flat = law.class_cdf.reshape(-1)
    width = law.class_cdf.shape[1]
    # u scaled by the row's total, which may round below 1: the search then always ends on a
    # class of positive weight (a draw u > 0 stops where the CDF rises past it).
    u = jax.random.uniform(k_class, Y.shape, flat.dtype) * flat[Y * width + width - 1]
    c = _first_at_least(lambda i: flat[Y * width + i], u, width)
    b, k = c // (law.N + 1), c % (law.N + 1)
    n = Y - 2 * b - k
    cols = law.dimer_cdf.shape[1]
    row = jnp.minimum(n, law.dense)
    dimer = law.dimer_cdf.reshape(-1)
    v = jax.random.uniform(k_dimer, Y.shape, dimer.dtype)
    d_exact = _first_at_least(lambda i: dimer[row * cols + i], v * dimer[row * cols + cols - 1],
                              cols)
    if law.dense >= law.y_max:           # every class has its exact table (static)
        d = d_exact
    else:
        d = jnp.where(n <= law.dense, d_exact, _approximate_dimers(law, n, v))
    return FastState(X=n - 2 * d, XD=d, D1=b, D1T=k)


def _approximate_dimers(law: FastLaw, n, v):
    """The dimer count of class n for the uniform draw v, approximately (large classes)."""
    # The Cornish-Fisher quantile (normal plus skewness term) of X given n.
    # Its mean is 1/r(n); variance and third cumulant come from the curvature of the log law
    # at the mean, d log p/dd = log delta + 2 psi(X + 1) - psi(d + 1), with the polygammas at
    # X + 1/2 and d + 1/2 (relative error ~1e-5 against the exact cumulants from n = 2048 on).
    # The factorial moments 1/(r(n) r(n-1) ...) would give them exactly, but in float32 their
    # differences cancel to noise at n ~ 1e5.
    mean = jnp.exp(-law.log_ratio[jnp.clip(n, 1, law.y_max)])
    half = (n - mean) / 2
    polygamma = jax.scipy.special.polygamma
    curv2 = 4 * polygamma(1, mean + 0.5) + polygamma(1, half + 0.5)
    curv3 = 8 * polygamma(2, mean + 0.5) - polygamma(2, half + 0.5)
    var = 4 / curv2
    skew = -8 * curv3 / curv2 ** 3 / var ** 1.5
    z = jax.scipy.special.ndtri(jnp.clip(v, 1e-12, 1 - 1e-7))
    x = mean + jnp.sqrt(var) * (z + skew / 6 * (z ** 2 - 1))
    return jnp.clip(jnp.round((n - x) / 2), 0, n // 2).astype(jnp.int32)


_sample = jax.jit(sample_fast_state)


def slow_variable(counts) -> np.ndarray | np.integer:
    """Y = X + 2 XD + 2 D1 + D1T of auto-repressor counts (..., 7) (species in
    ``AUTOREPRESSOR_SPECIES`` order)."""
    c = np.asarray(counts)
    i = {s: AUTOREPRESSOR_SPECIES.index(s) for s in ("X", "XD", "D1", "D1T")}
    return c[..., i["X"]] + 2 * c[..., i["XD"]] + 2 * c[..., i["D1"]] + c[..., i["D1T"]]


# Propensity functions by (table name, digest): the same tables give the same function
# object, so a network rebuilt for the same parameters hits jit's cache (a function is a
# static part of the network) instead of compiling again (~3 s).
_LOOKUPS: dict = {}


def _lookup(table: np.ndarray, name: str, y_max: int):
    """The user propensity ``rate * table[Y]``. Its name carries a digest of the table, so
    that a checkpoint (which counts a user function by its name) tells parameter sets apart."""
    table = np.asarray(table)
    digest = hashlib.sha256(table.tobytes()).hexdigest()[:16]
    key = (name, y_max, table.dtype.str, digest)
    if key not in _LOOKUPS:
        values = jnp.asarray(table)

        def propensity(x, rate):
            return rate * values[jnp.clip(x["Y"].astype(jnp.int32), 0, y_max)]

        propensity.__qualname__ = f"slow_scale.{name}[{y_max}:{digest}]"
        if len(_LOOKUPS) >= 64:
            _LOOKUPS.pop(next(iter(_LOOKUPS)))
        _LOOKUPS[key] = propensity
    return _LOOKUPS[key]


@functools.cache
def _overflow(y_max: int):
    def propensity(x, rate):
        return jnp.where((x["Y"] > y_max) & (x["overflow"] == 0), rate, 0.0)

    propensity.__qualname__ = f"slow_scale.overflow[{y_max}]"
    return propensity


def slow_scale_network(params: KineticParams, y_max: int, with_T: bool | None = None,
                       law: FastLaw | None = None) -> Network:
    """The slow-scale process of one cell as a :class:`Network` over ``SLOW_SPECIES``.

    Reactions (rates as in :func:`~.network.autorepressor`, system size omega):
    ``degradation`` (Y -= 1, B <X|Y>), ``production`` (delayed by tau, non-consuming, Y += 1,
    A omega <D0|Y>), with T (default: N > 0) ``T production`` (T += 1, A_T omega <D1T|Y>) and
    reaction 10 (``T conversion``, T -> Y, B_T T; with ``signal="repress"`` ``T loss``, T -> 0,
    and the completions of ``production`` thinned by ``1 / (1 + rho T / omega)``), and
    ``table overflow``: when a lane's Y exceeds y_max it sets that lane's ``overflow`` count to
    1 at once. Such a lane's later events used clipped tables; :func:`simulate_slow_scale` then
    grows the tables and runs again.

    Args:
        params: kinetic parameters (concrete: the tables are closed over by the propensities).
        y_max: largest Y in the tables.
        with_T: include the T reactions (default: ``params.N > 0``). Without them, as in
            ``autorepressor(params, with_T=False)``, the T operators never bind X either, and
            the tables are those of N = 0.
        law: the tables, if already computed (:func:`fast_law` of :func:`law_params`).
    """
    p = params
    with_T = n_sites(p) > 0 if with_T is None else bool(with_T)
    law = fast_law(law_params(p, with_T), y_max) if law is None else law
    if law.y_max != y_max:
        raise ParameterError(f"law has y_max = {law.y_max}, but y_max = {y_max}")
    w = p.omega
    tables = {name: np.asarray(getattr(law, name)) for name in ("mean_X", "mean_D0", "mean_D1T")}
    rx = [
        Reaction("degradation", {"Y": 1}, {}, p.B, propensity=_lookup(tables["mean_X"],
                                                                      "mean_X", y_max)),
        Reaction("production", {}, {"Y": 1}, p.A * w, delay=p.tau,
                 propensity=_lookup(tables["mean_D0"], "mean_D0", y_max),
                 thinning=signal_thinning(p)),
    ]
    if with_T:
        rx += [
            Reaction("T production", {}, {"T": 1}, p.A_T * w,
                     propensity=_lookup(tables["mean_D1T"], "mean_D1T", y_max)),
            signal_reaction(p, product="Y"),
        ]
    # Last: with its huge propensity it is picked whenever it is on, whatever the draw.
    rx.append(Reaction("table overflow", {}, {"overflow": 1}, _OVERFLOW_RATE,
                       propensity=_overflow(y_max)))
    return Network(SLOW_SPECIES, rx, convention=p.propensity)


def law_params(params: KineticParams, with_T: bool) -> KineticParams:
    """The parameters of the fast law: without the T reactions no operator binds X (N = 0)."""
    return params if with_T else params.replace(N=0)


def default_y_max(params: KineticParams, Y0=0) -> int:
    """A table size that a run rarely leaves: twice the total protein Y at which X would sit
    with no repression, X = omega (A + N A_T)/B, or twice the start, rounded up to 64."""
    p = params
    x = float(p.omega) * (float(p.A) + n_sites(p) * float(p.A_T)) / float(p.B)
    delta = float(fast_constants(p)[0])
    y = max(x + 2 * delta * x * x + 2 + n_sites(p), float(np.max(Y0, initial=0)))
    return int(64 * math.ceil(2 * y / 64))


class SlowScaleRecord(Result):
    """Output of :func:`simulate_slow_scale`.

    Attributes:
        ts: (T,) the output grid.
        counts: (T, L, 7) int32, counts of ``species`` at each grid time: Y and T from the slow
            process, X, XD, D0, D1, D0T, D1T drawn from the fast law given Y.
        Y: (T, L) int32, the slow variable X + 2 XD + 2 D1 + D1T.
        events: (L,) int64, slow events per lane (reactions fired plus delayed completions).
        state: the final :class:`SSAState` of the slow network (continue from it).
        law: the tables (:class:`FastLaw`) the run ended with.
        status: the slow run's :class:`~jaxtissue.results.Status` (see
            :class:`~jaxtissue.ssa.SSARun`).
        y_max: the table size the run ended with (static).
        species: ``AUTOREPRESSOR_SPECIES``, the order of the count axis (static).
    """

    ts: np.ndarray
    counts: np.ndarray
    Y: np.ndarray
    events: np.ndarray
    state: SSAState
    law: FastLaw
    status: Status
    y_max: int = eqx.field(static=True, default=0)
    species: tuple[str, ...] = eqx.field(static=True, default=AUTOREPRESSOR_SPECIES)


def _start(start, lanes):
    """Slow-network start counts (L, 3) or (3,) from full counts (..., 7) or {"Y", "T"}."""
    if isinstance(start, Mapping):
        unknown = set(start) - {"Y", "T"}
        if unknown or "Y" not in start:
            raise ParameterError(f"start as a mapping must have keys 'Y' and optionally 'T', "
                                 f"got {sorted(start)}")
        for name in ("Y", "T"):
            check_count(f"start[{name!r}]", start.get(name, 0))
        Y, T = np.broadcast_arrays(np.asarray(start["Y"]), np.asarray(start.get("T", 0)))
        if Y.ndim > 1:
            raise ParameterError(f"start['Y'] must be a scalar or (L,), got shape {Y.shape}")
    else:
        arr = np.asarray(start)
        if arr.ndim not in (1, 2) or arr.shape[-1] != len(AUTOREPRESSOR_SPECIES):
            raise ParameterError(f"start must be auto-repressor counts (7,) or (L, 7) (species "
                                 f"{AUTOREPRESSOR_SPECIES}) or {{'Y': ..., 'T': ...}}, got shape "
                                 f"{arr.shape}")
        check_count("start", arr)
        Y, T = slow_variable(arr), arr[..., AUTOREPRESSOR_SPECIES.index("T")]
    out = np.stack([Y, T, np.zeros_like(Y)], axis=-1).astype(np.int64)
    if out.ndim == 2 and lanes is not None and out.shape[0] != lanes:
        raise ParameterError(f"start has {out.shape[0]} lanes but lanes={lanes}")
    return out


def simulate_slow_scale(params: KineticParams, start, key: PRNGKeyArray, lanes: int | None,
                        *, ts=None, t1: float | None = None, save_every: float | None = None,
                        y_max: int | None = None,
                        with_T: bool | None = None, capacity: int | None = None,
                        pending: Mapping[str, Any] | None = None,
                        exact_below: int = EXACT_BELOW, progress: bool | None = None,
                        checkpoint=None, **tuning) -> SlowScaleRecord:
    """Run the slow-scale SSA of ``lanes`` independent cells and record full counts at the
    saved times (``ts``, or ``t1`` and ``save_every``, as for :func:`~.driver.simulate`).

    Args:
        params: kinetic parameters (concrete).
        start: auto-repressor counts (7,) or (L, 7) (reduced to Y and T), or
            ``{"Y": Y, "T": T}`` (scalars or (L,); T defaults to 0).
        key: jax PRNG key; the slow process and the draws of the fast state use keys split
            from it.
        lanes: number of lanes (None: from ``start``, or 1).
        ts, t1, save_every: the times (:mod:`jaxtissue.results`), passed to
            :func:`~.driver.simulate`.
        y_max: table size (None: :func:`default_y_max`). A lane whose Y exceeds it is flagged
            (``overflow``), the table doubled and the run repeated, so nothing is clipped.
        with_T: include the T reactions (default: N > 0).
        capacity: queue slots per lane (None: 1.5 A omega tau + 16, grown as needed).
        pending: delayed productions under way, ``{"production": times}`` (see
            :func:`~.engine.init_state`).
        exact_below: see :func:`fast_law`.
        progress, checkpoint, tuning: passed to :func:`~.driver.simulate`.
    """
    k_slow, k_fast = jax.random.split(key)
    counts0 = _start(start, lanes)
    if lanes is None:
        lanes = counts0.shape[0] if counts0.ndim == 2 else 1
    if capacity is None:
        capacity = int(1.5 * float(params.A) * float(params.omega) * float(params.tau)) + 16
    y_max = default_y_max(params, counts0[..., 0]) if y_max is None else y_max
    y_max = max(check_positive_int("y_max", y_max), int(np.max(counts0[..., 0], initial=0)))
    with_T = n_sites(params) > 0 if with_T is None else bool(with_T)
    while True:
        law = fast_law(law_params(params, with_T), y_max, exact_below)
        net = slow_scale_network(params, y_max, with_T=with_T, law=law)
        state = init_state(net, counts0, k_slow, lanes=lanes, capacity=capacity, pending=pending)
        rec: SSARun = simulate(net, state, ts=ts, t1=t1, save_every=save_every,
                               progress=progress, checkpoint=checkpoint, **tuning)
        over = np.asarray(rec.state.counts[:, SLOW_SPECIES.index("overflow")])
        if not over.any():
            break
        if checkpoint is not None:
            raise CapacityError(f"lane {int(np.argmax(over))} left the slow-scale tables "
                                f"(y_max = {y_max}) in a checkpointed run; rerun with a larger "
                                "y_max (and a new checkpoint file)")
        y_max *= 2
    Y = rec.counts[:, :, SLOW_SPECIES.index("Y")]
    # Drawn in (lanes, times) order, which keeps the draws of a key as they always were.
    fast = jax.tree.map(lambda a: a.T, _sample(law, jnp.asarray(Y.T), k_fast))
    counts = full_counts(n_sites(params), Y, rec.counts[:, :, SLOW_SPECIES.index("T")], fast)
    return SlowScaleRecord(ts=rec.ts, counts=counts, Y=Y, events=rec.events, state=rec.state,
                           law=law, status=rec.status, y_max=y_max)


class Sharing(eqx.Module):
    """What a division of slow-scale lanes needs: the fast law's tables (to draw each mother's
    fast state) and the full auto-repressor network (its genes: the promoter and the T sites).

    Attributes:
        law: the :class:`FastLaw` of the run's tables (its y_max at least every lane's Y).
        full: the full network of the same parameters (:func:`~.network.autorepressor`).
    """

    law: FastLaw
    full: Network


def divide(sharing: Sharing, state: SSAState, mother: Int[Array, " k"],
           daughter: Int[Array, " k"], key: PRNGKeyArray) -> SSAState:
    """Division of slow-scale lanes (docs/model.md sections 5 and 9): lane ``mother[i]`` divides
    into itself and lane ``daughter[i]`` (-1: padding).

    Each mother's fast state (X, XD, D1, D1T) is drawn from pi(. | Y), and the full counts are
    shared out as the exact engine shares them (:func:`~.engine.divide`: free X, XD and T by
    binomial halves, the repressed promoter and each occupied T site by a fair coin with the
    X units they hold, each queued production by a fair coin, FIFO order kept); each daughter's
    Y is then X + 2 XD + 2 D1 + D1T of her share. So Y and T of a pair sum to the mother's,
    and no queued event is lost. A lane's table-overflow flag goes to both daughters.
    Pure and jittable (k is static).
    """
    law, full = sharing.law, sharing.full
    L = state.n_lanes
    mother, daughter = jnp.asarray(mother, jnp.int32), jnp.asarray(daughter, jnp.int32)
    valid = (mother >= 0) & (daughter >= 0)
    src = jnp.where(valid, mother, 0)
    iY, iT, iO = (SLOW_SPECIES.index(s) for s in ("Y", "T", "overflow"))
    k_fast, k_share = jax.random.split(key)
    Y, T = state.counts[src, iY], state.counts[src, iT]
    # A lane past the tables has its overflow flag set and the chunk is run again with larger
    # tables; until then any draw will do.
    fast = sample_fast_state(law, jnp.clip(Y, 0, law.y_max), k_fast)
    rows = jnp.stack([fast.X, fast.XD, 1 - fast.D1, fast.D1, T, law.N - fast.D1T, fast.D1T],
                     axis=1).astype(state.counts.dtype)
    to_m, to_d = jnp.where(valid, mother, L), jnp.where(valid, daughter, L)
    counts = jnp.zeros((L, len(AUTOREPRESSOR_SPECIES)), state.counts.dtype)
    shared = divide_lanes(full, eqx.tree_at(lambda s: s.counts, state,
                                            counts.at[to_m].set(rows, mode="drop")),
                          mother, daughter, k_share)
    n = {s: shared.counts[:, full.index(s)] for s in ("X", "XD", "D1", "D1T", "T")}
    slow = jnp.stack([n["X"] + 2 * n["XD"] + 2 * n["D1"] + n["D1T"], n["T"],
                      jnp.zeros_like(n["T"])], axis=1)
    flag = state.counts[src, iO]
    slow = slow.at[:, iO].set(slow[:, iO].at[to_m].set(flag, mode="drop")
                              .at[to_d].set(flag, mode="drop"))
    new = state.counts.at[to_m].set(slow[jnp.where(valid, mother, 0)], mode="drop")
    new = new.at[to_d].set(slow[jnp.where(valid, daughter, 0)], mode="drop")
    return eqx.tree_at(lambda s: s.counts, shared, new)


def full_counts(N: int, Y, T, fast: FastState) -> np.ndarray:
    """Auto-repressor counts (..., 7) in ``AUTOREPRESSOR_SPECIES`` order from a fast state, the
    T count and the N operator sites (D0T = N - D1T)."""
    f = {name: np.asarray(v) for name, v in fast._asdict().items()}
    parts = dict(X=f["X"], XD=f["XD"], D0=1 - f["D1"], D1=f["D1"], T=np.asarray(T),
                 D0T=N - f["D1T"], D1T=f["D1T"])
    return np.stack([np.broadcast_to(parts[s], np.shape(Y)) for s in AUTOREPRESSOR_SPECIES],
                    axis=-1).astype(np.int32)
