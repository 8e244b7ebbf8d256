"""Static hexagonal lattices as padded neighbour tables (no geometry).

This module builds the :class:`~jaxtissue.neighbours.Neighbours` table of a regular lattice of
unit hexagons, where every L_ij = 1; the vertex model (``jaxtissue.tissue``) produces the same
table from the current geometry, with T1 transitions changing it between steps.

Layout: cell index ``r * cols + q`` for row r (0..rows-1) and column q (0..cols-1); pointy-top
hexagons of side 1, odd rows shifted by half a cell along +x, so the centre of cell (r, q) is
``(sqrt(3) * (q + (r % 2) / 2), 1.5 * r)``. Rows run along x and are periodic with period
``sqrt(3) * cols``; ``periodic_rows=True`` also wraps along y (a torus; needs an even number
of rows).
"""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np

from .errors import ParameterError
from .neighbours import Neighbours
from .validation import check_positive_int


def hex_neighbours(rows: int = 24, cols: int = 65, periodic_rows: bool = False) -> Neighbours:
    """Neighbour table of a rows x cols hexagonal stripe of unit hexagons, all L_ij = 1.

    Periodic along the rows (x); along y the first and last rows have missing neighbours
    (padded) unless ``periodic_rows``.
    """
    check_positive_int("rows", rows)
    check_positive_int("cols", cols, 3)  # a periodic row needs three cells
    if periodic_rows and (rows % 2 or rows < 4):
        raise ParameterError(f"rows must be even and >= 4 when periodic_rows=True, got {rows!r}")
    r, q = np.divmod(np.arange(rows * cols), cols)
    odd = r % 2
    # (dr, dq) offsets for even and odd rows of the odd-r layout.
    dr = np.array([0, 0, -1, -1, 1, 1])
    dq_even = np.array([1, -1, -1, 0, -1, 0])
    dq_odd = np.array([1, -1, 0, 1, 0, 1])
    dq = np.where(odd[:, None] == 1, dq_odd, dq_even)
    nr = r[:, None] + dr
    nq = (q[:, None] + dq) % cols
    if periodic_rows:
        nr = nr % rows
        valid = np.ones_like(nr, dtype=bool)
    else:
        valid = (nr >= 0) & (nr < rows)
    self_idx = np.broadcast_to(np.arange(rows * cols)[:, None], nr.shape)
    idx = np.where(valid, nr * cols + nq, self_idx).astype(np.int32)
    return Neighbours(jnp.asarray(idx), jnp.asarray(valid, dtype=float))


def hex_centres(rows: int = 24, cols: int = 65) -> np.ndarray:
    """(rows*cols, 2) centres of the cells of :func:`hex_neighbours`' layout."""
    r, q = np.divmod(np.arange(rows * cols), cols)
    return np.stack([np.sqrt(3.0) * (q + (r % 2) / 2), 1.5 * r], axis=1)
