"""The padded neighbour table every engine shares, and the weighted graph Laplacian it defines.

The coupled model needs, per cell, the indices of its neighbours and a weight per neighbour
(the shared-edge length L_ij): the tissue right-hand side of Eqs. 10-11, the coupled step, the
stability analysis of :mod:`jaxtissue.bifurcation` and the mesh's geometry all use one table. It comes from a
static lattice (:func:`jaxtissue.lattice.hex_neighbours`) or from the current mesh
(:func:`jaxtissue.tissue.neighbour_table`).

Padding convention (used everywhere in jaxtissue): a missing neighbour slot points to the cell
itself with weight 0, so ``sum_k w[i, k] * (f[idx[i, k]] - f[i])`` needs no mask.
"""

from __future__ import annotations

from typing import NamedTuple

import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float, Int


class Neighbours(NamedTuple):
    """Padded neighbour table of C cells with up to K neighbours each.

    Attributes:
        idx: (C, K) int32, index of neighbour k of cell i; padding slots hold i itself.
        weight: (C, K) float, the weight (shared-edge length L_ij) of that neighbour; 0 for padding.
    """

    idx: Int[Array, "C K"]
    weight: Float[Array, "C K"]


def neighbour_sum(f: Float[Array, " C"], nbrs: Neighbours) -> Float[Array, " C"]:
    """``sum_k w[i, k] (f[idx[i, k]] - f[i])`` over the padded neighbour table (shape (C,)).

    One 1-D gather per neighbour column: on CPU this is ~2.5x faster than one (C, K) gather
    (measured); padding slots point to the cell itself with weight 0. Inside an
    unrolled multi-stage step XLA fuses the stage arithmetic into these gathers and gets slow;
    :mod:`jaxtissue.dde` therefore rolls its RK4 stages into a loop.
    """
    total = jnp.zeros_like(f)
    for k in range(nbrs.idx.shape[1]):
        total = total + nbrs.weight[:, k] * (f[nbrs.idx[:, k]] - f)
    return total


def laplacian(nbrs: Neighbours, n_cells: int | None = None) -> np.ndarray:
    """Dense weighted graph Laplacian M with (M f)_i = sum_k w_ik (f_j - f_i) (host, numpy)."""
    idx = np.asarray(nbrs.idx)
    w = np.asarray(nbrs.weight, dtype=float)
    n = idx.shape[0] if n_cells is None else n_cells
    m = np.zeros((n, n))
    rows = np.repeat(np.arange(idx.shape[0]), idx.shape[1])
    np.add.at(m, (rows, idx.ravel()), w.ravel())
    m[np.arange(idx.shape[0]), np.arange(idx.shape[0])] -= w.sum(axis=1)
    return m
