"""The reduced deterministic model of one cell and of a tissue (Eqs. 10-11, docs/model.md section 3).

    (1 + 4 c x_i) dx_i/dt = A / (1 + K x_i(t - tau)^2) + B_T theta_i - B x_i
    dtheta_i/dt = N A_T sigma x_i / (1 + sigma x_i) - B_T theta_i
                  + alpha sum_j L_ij (theta_j - theta_i)

with K = eps*delta and c = KineticParams.c (``prefactor`` "derived": delta, "paper": eps). A lone
cell has no T: theta is absent (equivalently theta = 0 and N = 0). With ``signal="repress"``
(docs/model.md 10) T is not converted into X but represses the completing production:

    (1 + 4 c x_i) dx_i/dt = A / (1 + K x_i(t - tau)^2) / (1 + rho theta_i) - B x_i

(theta at the time of completion, not of initiation), the theta equation unchanged.

The right-hand sides have the signature ``f(t, y, y_delayed, args)`` of :mod:`jaxtissue.dde`.
The tissue's neighbour table is an argument, not a constant, so the mechanics can rewire it
(T1 transitions) and change the edge lengths L_ij between calls.
"""

from __future__ import annotations

from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, ArrayLike, Float

from .neighbours import Neighbours, neighbour_sum
from .params import KineticParams
from .validation import check_positive


def cell_rhs(t: Any, x: Float[ArrayLike, "*C"], x_delayed: Float[ArrayLike, "*C"],
             params: KineticParams) -> Float[Array, "*C"]:
    """dx/dt of lone cells (no T): ``(A / (1 + K x(t-tau)^2) - B x) / (1 + 4 c x)``.

    ``x`` and ``x_delayed`` (the value at t - tau) are concentrations of any common shape;
    ``t`` is unused (the model is autonomous) but kept for the solver's signature.
    """
    del t
    zero = jnp.zeros_like(x)
    return cell_kinetics(params, (x, zero), (x_delayed, zero), zero)[0]


def cell_kinetics(params: KineticParams,
                  y: tuple[Float[ArrayLike, "*C"], Float[ArrayLike, "*C"]],
                  y_delayed: tuple[Float[ArrayLike, "*C"], Any],
                  exchange: Float[ArrayLike, "*C"], production_scale: Any = 1.0
                  ) -> tuple[Float[Array, "*C"], Float[Array, "*C"]]:
    """(dx/dt, dtheta/dt) of cells given the T they exchange with their neighbours, Eqs. 10-11.

    ``y = (x, theta)``, ``y_delayed`` its value at t - tau (its theta is used only with
    ``repress_at="initiation"``) and ``exchange``
    the transport term ``alpha sum_j L_ij (theta_j - theta_i)``; ``production_scale``
    multiplies the delayed production (the share of a mother's production still in flight
    that a daughter of fixed volume receives, see :mod:`jaxtissue.coupled`). The one place
    where the reduced model's kinetics is written: the tissue right-hand side and the
    linearisation of :mod:`jaxtissue.bifurcation` both call it.
    """
    x, theta = y
    production = production_scale * params.A / (1.0 + params.K * y_delayed[0] ** 2)
    if params.signal == "repress":
        # At completion the signal of now divides the production completing now; at
        # initiation the signal of tau ago, when that production started.
        signal = y_delayed[1] if params.repress_at == "initiation" else theta
        gain = production / (1.0 + params.rho * signal)
    else:
        gain = production + params.B_T * theta
    dx = (gain - params.B * x) / (1.0 + 4.0 * params.c * x)
    activation = params.N * params.A_T * params.sigma * x / (1.0 + params.sigma * x)
    return dx, activation - params.B_T * theta + exchange


def tissue_rhs(t: Any, y: tuple[Float[Array, " C"], Float[Array, " C"]],
               y_delayed: tuple[Float[Array, " C"], Any],
               args: tuple[KineticParams, Neighbours]
               ) -> tuple[Float[Array, " C"], Float[Array, " C"]]:
    """(dx/dt, dtheta/dt) of a tissue of C cells, Eqs. 10-11.

    ``y = (x, theta)``, ``y_delayed`` its value at t - tau (only its x is used), ``args =
    (params, nbrs)`` with ``nbrs`` a padded :class:`~jaxtissue.neighbours.Neighbours` table whose
    weights are the shared-edge lengths L_ij.
    """
    del t
    params, nbrs = args
    return cell_kinetics(params, y, y_delayed, params.alpha * neighbour_sum(y[1], nbrs))


def _x_balance(x, params: KineticParams, lone: bool):
    """Net production of X at a uniform steady state, as a function of x alone."""
    production = params.A / (1.0 + params.K * x**2)
    if lone:
        return production - params.B * x
    activation = params.N * params.A_T * params.sigma * x / (1.0 + params.sigma * x)
    if params.signal == "repress":
        return production / (1.0 + params.rho * activation / params.B_T) - params.B * x
    # At steady state B_T theta equals the T production, whatever B_T > 0 is.
    return production + activation - params.B * x


class SteadyState(NamedTuple):
    """A uniform steady state of Eqs. 10-11 (concentrations, in the parameters' dtype).

    Attributes:
        x: x*, the monomer concentration.
        theta: theta*, the T concentration (0 for a lone cell, or where no T is made).
    """

    x: Float[Array, ""]
    theta: Float[Array, ""]


def steady_state(params: KineticParams, lone: bool = False, bisections: int = 80,
                 newton_steps: int = 4) -> SteadyState:
    """Steady state (x*, theta*) of the uniform tissue, or of the lone cell (``lone=True``).

    The lone cell (``lone=True``, or N = 0) solves ``B x (1 + K x^2) = A`` and theta* = 0.
    The uniform tissue (no neighbour flux) solves ``A/(1+K x^2) + N A_T sigma x/(1+sigma x) =
    B x`` (``signal="repress"``: ``A / (1 + K x^2) / (1 + rho theta*(x)) = B x``) with
    ``theta* = N A_T sigma x*/(1 + sigma x*) / B_T``. The root is bracketed in
    [0, (A + N A_T)/B] (the balance is positive at 0 and negative at the upper end), found by
    bisection and polished by Newton steps with the derivative from autodiff; gradients with
    respect to the parameters come from the Newton steps, which gives the implicit-function
    derivative at the root. Works in the dtype of the parameters (float64 under
    ``jax.enable_x64``), under ``jit`` and ``vmap``. Needs B > 0 and, where T is made (N > 0),
    B_T > 0 (ParameterError otherwise). Where the tissue balance has several roots, this returns
    the one bisection finds. ``jnp.stack(steady_state(p))`` is the state as a vector.
    """
    check_positive("B", params.B)
    if not lone and not isinstance(params.N, jax.core.Tracer) and np.any(np.asarray(params.N) > 0):
        check_positive("B_T", params.B_T)  # T is produced but never converted: no steady state
    A = jnp.asarray(params.A)
    upper = A / params.B
    if not lone:
        upper = upper + params.N * params.A_T / params.B
    dtype = jnp.result_type(upper, float)
    lo, hi = jnp.zeros((), dtype), jnp.asarray(upper, dtype)
    frozen = jax.lax.stop_gradient(params)

    def bisect(_, bracket):
        lo, hi = bracket
        mid = 0.5 * (lo + hi)
        positive = _x_balance(mid, frozen, lone) > 0
        return jnp.where(positive, mid, lo), jnp.where(positive, hi, mid)

    lo, hi = jax.lax.fori_loop(0, bisections, bisect, (lo, hi))
    x = 0.5 * (lo + hi)
    slope = jax.grad(_x_balance)
    for _ in range(newton_steps):
        x = x - _x_balance(x, params, lone) / slope(x, params, lone)
    if lone:
        return SteadyState(x, jnp.zeros_like(x))
    activation = params.N * params.A_T * params.sigma * x / (1.0 + params.sigma * x)
    # No T production (N = 0 or A_T = 0) means theta* = 0 even where B_T = 0.
    return SteadyState(x, jnp.where(activation == 0, 0.0, activation / params.B_T))


def lna_params(params: KineticParams) -> KineticParams:
    """Parameters whose reduced model is the deterministic limit of the SSA's propensities.

    The reduced model (and so the LNA) is written for ``kpd X (X-1)``; the combinatorial
    propensity ``kpd X (X-1) / 2`` halves the effective dimerisation rate (docs/model.md 2)."""
    if params.propensity == "combinatorial":
        return params.replace(kpd=params.kpd / 2, propensity="mass_action")
    return params
