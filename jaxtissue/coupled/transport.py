"""Transport of T between neighbouring cells in the stochastic tissue (Eq. 12).

Once per mechanics step dt, T moves across every shared edge in proportion to the edge length
L_ij and the difference of the counts: the flux into cell i from cell j is
``dt * alpha * L_ij * (T_j - T_i)``. The paper applies the integer part of each cell's summed
flux, which does not conserve T; the conservative variant rounds per edge, so every molecule
that leaves one cell arrives in the other.

Both roundings move nothing across an edge whose counts differ by less than
``1 / (dt alpha L_ij)``. The hopping variant rounds nothing: each molecule of cell i moves to
neighbour j with probability ``p_ij = dt alpha L_ij`` (and stays with the rest), independently
of the others, so the mean flux is the one above at any copy number, as in the
reaction-diffusion master equation, and the exchange adds its own noise. A cell's molecules
are shared out by one multinomial draw over its edge slots and staying; every molecule that
leaves arrives, so T is conserved exactly. It needs ``dt alpha sum_j L_ij <= 1``, which
:func:`check_transport_step` checks for every mode.

Each edge's rounded flux is computed once, from the cell of lower index, with one length
L_ij: computed from both sides (two rings) the two lengths can differ by rounding, and
conservation would then hold only to rounding. Hopping draws each direction with the length
of the cell it leaves; a rounding difference there shifts a probability by ~1e-7 of itself,
and conservation is exact whatever the probabilities.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Bool, Float, Int, PRNGKeyArray

from ..errors import ParameterError
from ..tissue.geometry import edge_lengths
from ..tissue.mesh import Mesh

TRANSPORT = ("conservative", "paper", "hopping")


class Transfer(NamedTuple):
    """Result of :func:`transport`.

    Attributes:
        T: (C,) int32, the counts after the transfer.
        drift: () int32, change of the total count (0 in the conservative and hopping modes;
            in the paper's mode the sum over cells of the rounded-away parts of their fluxes).
        negative: () bool, a count went below zero (the step dt alpha L is too large for the
            cells' perimeters; never in the hopping mode, which moves at most what a cell
            holds).
    """

    T: Int[Array, " C"]
    drift: Int[Array, ""]
    negative: Bool[Array, ""]


def edge_fluxes(mesh: Mesh, T: Int[Array, " C"], alpha, dt) -> tuple[Int[Array, "C K"],
                                                                      Float[Array, "C K"]]:
    """The neighbour across each owned edge and the flux into its owner.

    An edge (c, k) is owned by c when its neighbour j has a larger index, so each shared edge
    appears once. Returns ``(j, flux)``, both (C, K): ``j`` the neighbour (c itself where the
    slot is not owned) and ``flux = dt alpha L_cj (T_j - T_c)`` (0 where not owned).
    """
    nb = mesh.cell_neighbours
    c = jnp.arange(nb.shape[0])[:, None]
    own = (nb > c) & mesh.edge_mask & mesh.cell_alive[:, None]
    j = jnp.where(own, nb, c)
    Tf = T.astype(mesh.vertices.dtype)
    flux = jnp.where(own, dt * alpha * edge_lengths(mesh) * (Tf[j] - Tf[:, None]), 0.0)
    return j, flux


def edge_hops(mesh: Mesh, T: Int[Array, " C"], alpha, dt, key: PRNGKeyArray
              ) -> tuple[Int[Array, "C K"], Int[Array, "C K"]]:
    """One hopping step's moves: the neighbour across each edge slot and the molecules that
    leave through it.

    Each of the T_c molecules of cell c leaves through slot k with probability
    ``p_ck = dt alpha L_ck`` (0 where the slot has no neighbour) or stays, independently of the
    others: one multinomial draw per cell, made as a chain of binomials over the slots (slot k
    takes each molecule not yet placed with ``p_ck`` over the probability left to slots k, k+1,
    ... and staying). Returns ``(j, moved)``, both (C, K) int32: ``j`` the neighbour (c itself
    where there is none) and ``moved`` the molecules from c to j; a row of ``moved`` sums to
    at most T_c. The law is exact while ``dt alpha sum_k L_ck <= 1``.
    """
    nb = mesh.cell_neighbours
    c = jnp.arange(nb.shape[0])[:, None]
    shared = (nb >= 0) & mesh.edge_mask & mesh.cell_alive[:, None]
    j = jnp.where(shared, nb, c)
    p = jnp.where(shared, dt * alpha * edge_lengths(mesh), 0.0)
    left = 1.0 - jnp.cumsum(p, axis=1) + p          # 1 - sum_{l<k} p_cl
    # Past the step bound the last slots would get more than all that is left: capped at 1
    # (and never 0 / 0), the draw stays a valid binomial.
    share = jnp.where(p > 0, p / jnp.maximum(left, p), 0.0)

    def slot(remaining, draw):
        q, k = draw
        m = jax.random.binomial(k, remaining.astype(q.dtype), q).astype(T.dtype)
        m = jnp.clip(m, 0, remaining)
        return remaining - m, m

    _, moved = jax.lax.scan(slot, T, (share.T, jax.random.split(key, nb.shape[1])))
    return j, moved.T


def transport(mesh: Mesh, T: Int[Array, " C"], alpha, dt, mode: str = "conservative",
              key: PRNGKeyArray | None = None) -> Transfer:
    """One transfer step of T (Eq. 12) on the current geometry; ``mode`` (static) is
    ``"conservative"`` (default: each edge's flux rounded toward zero, taken from one cell and
    given to the other), ``"paper"`` (each cell's summed flux rounded toward zero, as printed)
    or ``"hopping"`` (each molecule hops to a neighbour with probability dt alpha L_ij:
    :func:`edge_hops`, whose draws come from ``key``; the other modes take no key). Dead cells
    and boundary edges exchange nothing."""
    if mode == "hopping":
        if key is None:
            raise ValueError("transport='hopping' draws its moves: it needs a key")
        j, moved = edge_hops(mesh, T, alpha, dt, key)
        change = (-moved.sum(axis=1)).at[j.ravel()].add(moved.ravel())
        return Transfer(T + change, jnp.zeros((), T.dtype), jnp.zeros((), bool))
    j, flux = edge_fluxes(mesh, T, alpha, dt)
    if mode == "conservative":
        moved = jnp.trunc(flux).astype(T.dtype)
        change = moved.sum(axis=1).at[j.ravel()].add(-moved.ravel())
        drift = jnp.zeros((), T.dtype)
    elif mode == "paper":
        total = flux.sum(axis=1).at[j.ravel()].add(-flux.ravel())
        change = jnp.trunc(total).astype(T.dtype)
        drift = change.sum()
    else:
        raise ValueError(f"transport must be one of {TRANSPORT}, got {mode!r}")
    new = T + change
    return Transfer(new, drift, jnp.any(new < 0))


def check_transport_step(mesh: Mesh, alpha, dt) -> float:
    """Refuse a transfer step on which a cell could give away more T than it holds (a
    negative count, found only after the run has compiled and started) or, hopping, its
    molecules' probabilities of leaving would sum above 1: both are ``dt alpha sum_j L_ij``,
    which must be <= 1 for every alive cell of the start's geometry. Returns that largest
    value."""
    nb = np.asarray(mesh.cell_neighbours)
    shared = np.asarray(mesh.edge_mask) & (nb >= 0) & np.asarray(mesh.cell_alive)[:, None]
    perimeter = float(np.where(shared, np.asarray(edge_lengths(mesh)), 0.0).sum(axis=1).max(
        initial=0.0))
    alpha, dt = float(alpha), float(dt)
    worst = dt * alpha * perimeter
    if not worst <= 1.0:
        raise ParameterError(
            f"alpha={alpha:g} is too large for the transport step dt={dt:g}: dt * alpha * "
            f"max_i sum_j L_ij = {dt:g} * {alpha:g} * {perimeter:.3g} = {worst:.3g} must be "
            f"<= 1 (a cell would give away more T than it has, or hop with a probability "
            f"above 1); use alpha <= "
            f"{1.0 / (dt * perimeter):.3g} or a smaller dt" if perimeter > 0 else
            f"alpha={alpha!r} or dt={dt!r} is not a finite number")
    return worst
