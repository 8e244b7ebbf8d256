"""Transport of T between neighbouring cells in the stochastic tissue (Eq. 12).

Once per mechanics step dt, T moves across every shared edge in proportion to the edge length
L_ij and the difference of the counts: the flux into cell i from cell j is
``dt * alpha * L_ij * (T_j - T_i)``. The paper applies the integer part of each cell's summed
flux, which does not conserve T; the conservative variant rounds per edge, so every molecule
that leaves one cell arrives in the other.

Each edge's flux is computed once, from the cell of lower index, with one length L_ij: computed
from both sides (two rings) the two lengths can differ by rounding, and conservation would then
hold only to rounding.
"""

from __future__ import annotations

from typing import NamedTuple

import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Bool, Float, Int

from ..errors import ParameterError
from ..tissue.geometry import edge_lengths
from ..tissue.mesh import Mesh

TRANSPORT = ("conservative", "paper")


class Transfer(NamedTuple):
    """Result of :func:`transport`.

    Attributes:
        T: (C,) int32, the counts after the transfer.
        drift: () int32, change of the total count (0 in the conservative mode; in the paper's
            mode the sum over cells of the rounded-away parts of their fluxes).
        negative: () bool, a count went below zero (the step dt alpha L is too large for the
            cells' perimeters).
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


def transport(mesh: Mesh, T: Int[Array, " C"], alpha, dt, mode: str = "conservative"
              ) -> Transfer:
    """One transfer step of T (Eq. 12) on the current geometry; ``mode`` (static) is
    ``"conservative"`` (default: each edge's flux rounded toward zero, taken from one cell and
    given to the other) or ``"paper"`` (each cell's summed flux rounded toward zero, as
    printed). Dead cells and boundary edges exchange nothing."""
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
    """Refuse a transfer step that lets a cell give away more T than it holds (a negative
    count, found only after the run has compiled and started): each cell's outflow is at most
    ``dt alpha sum_j L_ij`` of its count, so that must be <= 1 for every alive cell of the
    start's geometry. Returns that largest value."""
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
            f"<= 1 (a cell would give away more T than it has); use alpha <= "
            f"{1.0 / (dt * perimeter):.3g} or a smaller dt" if perimeter > 0 else
            f"alpha={alpha!r} or dt={dt!r} is not a finite number")
    return worst
