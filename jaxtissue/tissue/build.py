"""Building valid meshes: from user polygons, and the paper's hexagonal stripe (host functions).

Kept apart from :mod:`.mesh` (the data) because a built mesh is validated, and validation
(:mod:`.topology`) needs the geometry, which needs the data: mesh <- geometry <- topology <-
build, with no import going back.
"""

from __future__ import annotations

from collections.abc import Sequence

import jax.numpy as jnp
import numpy as np

from ..errors import ParameterError
from ..params import BOUNDARIES
from ..validation import check_option, check_positive_int
from .mesh import DEFAULT_K_MAX, Mesh, ring_neighbours
from .topology import validate_mesh


def from_polygons(vertices, cells: Sequence[Sequence[int]] | np.ndarray, *, box=None,
                  periodic: tuple[bool, bool] = (False, False), pinned=None,
                  k_max: int = DEFAULT_K_MAX, cell_capacity: int | None = None,
                  vertex_capacity: int | None = None) -> Mesh:
    """Build and validate a mesh from vertex positions and CCW vertex-index rings.

    Args:
        vertices: (n_v, 2) positions.
        cells: one sequence of vertex indices per cell, counter-clockwise.
        box: (2,) periods, required when an axis is periodic.
        periodic: whether x and y are periodic.
        pinned: (n_v,) bool, vertices held fixed (default none).
        k_max: ring capacity; cell_capacity, vertex_capacity: slot counts (default: exact).

    Raises ParameterError naming the cell or vertex when the input is not a valid mesh
    (see :func:`jaxtissue.tissue.validate_mesh`).
    """
    pos = np.asarray(vertices, dtype=float)
    if pos.ndim != 2 or pos.shape[1] != 2:
        raise ParameterError(f"vertices must have shape (n, 2), got {pos.shape}")
    n_v, n_c = pos.shape[0], len(cells)
    v_cap = n_v if vertex_capacity is None else vertex_capacity
    c_cap = n_c if cell_capacity is None else cell_capacity
    if v_cap < n_v:
        raise ParameterError(f"vertex_capacity must be >= {n_v}, got {v_cap}")
    if c_cap < n_c:
        raise ParameterError(f"cell_capacity must be >= {n_c}, got {c_cap}")
    if any(periodic) and box is None:
        raise ParameterError("box is required when an axis is periodic")
    sides = np.zeros(c_cap, dtype=np.int64)
    sides[:n_c] = [len(cell) for cell in cells]
    bad = np.flatnonzero((sides[:n_c] < 3) | (sides[:n_c] > k_max))
    if bad.size:
        raise ParameterError(f"cell {bad[0]} must have 3..k_max={k_max} vertices, "
                             f"got {sides[bad[0]]}")
    ring = np.zeros((c_cap, k_max), dtype=np.int64)
    if n_c and np.all(sides[:n_c] == sides[0]):
        ring[:n_c, :sides[0]] = np.asarray(cells, dtype=np.int64)
    else:
        for c, cell in enumerate(cells):
            ring[c, :sides[c]] = cell
    ring = np.where(np.arange(k_max) < sides[:, None], ring, ring[:, :1])
    out = (ring < 0) | (ring >= n_v)
    if np.any(out):
        c, k = np.argwhere(out)[0]
        raise ParameterError(f"cell {c}: vertex index {ring[c, k]} out of range 0..{n_v - 1}")
    nbrs, _ = ring_neighbours(ring, sides, n_v)
    pos_full = np.zeros((v_cap, 2))
    pos_full[:n_v] = pos
    pin = np.zeros(v_cap, dtype=bool)
    if pinned is not None:
        pin[:n_v] = np.asarray(pinned, dtype=bool)
    mesh = Mesh(vertices=jnp.asarray(pos_full),
               cell_vertices=jnp.asarray(ring, dtype=jnp.int32),
               cell_sides=jnp.asarray(sides, dtype=jnp.int32),
               cell_neighbours=jnp.asarray(nbrs, dtype=jnp.int32),
               cell_alive=jnp.asarray(np.arange(c_cap) < n_c),
               vertex_alive=jnp.asarray(np.arange(v_cap) < n_v),
               pinned=jnp.asarray(pin),
               box=jnp.asarray(np.zeros(2) if box is None else np.asarray(box, dtype=float)),
               periodic=(bool(periodic[0]), bool(periodic[1])))
    validate_mesh(mesh)
    return mesh


def stripe(rows: int = 24, cols: int = 65, boundary: str = "pinned", *,
           k_max: int = DEFAULT_K_MAX, cell_capacity: int | None = None,
           vertex_capacity: int | None = None) -> Mesh:
    """A rows x cols stripe of regular unit hexagons (side 1), periodic along x.

    Cell ``r * cols + q`` is pointy-top with centre ``(sqrt(3) (q + (r % 2)/2), 1.5 r)``, the
    layout of :mod:`jaxtissue.lattice`, so the mesh's neighbours equal
    ``hex_neighbours(rows, cols, periodic_rows=(boundary == "periodic"))``. Boundary options
    (docs/model.md section 5): ``"pinned"`` (default; the vertices of the two long edges are
    fixed), ``"periodic"`` (a torus of period ``(sqrt(3) cols, 1.5 rows)``; rows even, >= 4),
    ``"free"`` (the long edges move freely). The default is the paper's 1560-cell stripe.
    """
    check_option("boundary", boundary, BOUNDARIES)
    check_positive_int("rows", rows)
    check_positive_int("cols", cols, 3)  # a periodic row needs three cells
    torus = boundary == "periodic"
    if torus and (rows % 2 or rows < 4):
        raise ParameterError(f"rows must be even and >= 4 for boundary='periodic', got {rows!r}")
    r, q = np.divmod(np.arange(rows * cols), cols)
    # Corners at angles 30 + 60 m degrees (CCW), on the integer grid x = ix sqrt(3)/2, y = iy/2.
    ix = (2 * q + r % 2)[:, None] + np.array([1, 0, -1, -1, 0, 1])
    iy = (3 * r)[:, None] + np.array([1, 2, 1, -1, -2, -1])
    ix = ix % (2 * cols)
    if torus:
        iy = iy % (3 * rows)
    keys, ring = np.unique(np.stack([iy.ravel(), ix.ravel()], axis=1), axis=0,
                           return_inverse=True)
    pos = np.stack([keys[:, 1] * np.sqrt(3) / 2, keys[:, 0] / 2], axis=1)
    ring = ring.reshape(rows * cols, 6)
    # Boundary vertices are those of the long edges: on an edge with one cell only.
    nbrs, _ = ring_neighbours(ring, np.full(len(ring), 6), len(pos))
    pinned = np.zeros(len(pos), dtype=bool)
    if boundary == "pinned":
        pinned[ring[nbrs < 0]] = True
        pinned[np.roll(ring, -1, axis=1)[nbrs < 0]] = True
    return from_polygons(pos, ring, box=(np.sqrt(3) * cols, 1.5 * rows),
                         periodic=(True, torus), pinned=pinned, k_max=k_max,
                         cell_capacity=cell_capacity, vertex_capacity=vertex_capacity)
