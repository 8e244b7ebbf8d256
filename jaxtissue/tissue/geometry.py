"""Cell geometry from gathered vertex coordinates: areas, perimeters, centroids, edges, shape.

Every function is pure and works on one :class:`~jaxtissue.tissue.Mesh`; ``vmap`` batches it
over stacked meshes. Each cell's ring is gathered once as (C, K, 2) coordinates relative to
its first vertex (minimum image along periodic axes), which keeps float32 sums accurate far
from the origin and makes the padding slots (copies of the first vertex) contribute nothing.
Lengths are in units of the initial hexagon side, areas in its square. Dead cell slots give 0.
"""

from __future__ import annotations

from typing import NamedTuple

import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Bool, Float

from ..lattice import Neighbours
from .mesh import Mesh


def _local_rings(mesh: Mesh) -> tuple[Float[Array, "C 2"], Float[Array, "C K 2"]]:
    """(origin, ring): each cell's first vertex and its ring relative to that vertex."""
    ring = mesh.vertices[mesh.cell_vertices]
    origin = ring[:, 0, :]
    return origin, mesh.minimum_image(ring - origin[:, None, :])


def _cross(a, b):
    return a[..., 0] * b[..., 1] - a[..., 1] * b[..., 0]


def cell_polygons(mesh: Mesh) -> Float[Array, "C K 2"]:
    """(C, K, 2) unwrapped ring coordinates of every cell (first vertex as stored), for drawing."""
    origin, ring = _local_rings(mesh)
    return origin[:, None, :] + ring


def edge_vectors(mesh: Mesh) -> Float[Array, "C K 2"]:
    """(C, K, 2) vector of edge k (vertex slot k -> k+1) of every cell; 0 for padding."""
    _, ring = _local_rings(mesh)
    return jnp.roll(ring, -1, axis=-2) - ring


def edge_lengths(mesh: Mesh, vectors: Float[Array, "C K 2"] | None = None) -> Float[Array, "C K"]:
    """(C, K) length of edge k of every cell (the shared-edge length L_ij); 0 for padding.

    ``vectors``: the :func:`edge_vectors` of ``mesh`` when the caller already has them.
    """
    e = edge_vectors(mesh) if vectors is None else vectors
    mask = mesh.edge_mask
    # A safe norm: padding edges have length 0, where sqrt has an infinite derivative.
    d2 = jnp.where(mask, jnp.sum(e * e, axis=-1), 1.0)
    return jnp.where(mask, jnp.sqrt(d2), 0.0)


def cell_areas(mesh: Mesh) -> Float[Array, " C"]:
    """(C,) signed areas (shoelace formula): positive for counter-clockwise rings."""
    _, ring = _local_rings(mesh)
    return 0.5 * jnp.sum(_cross(ring, jnp.roll(ring, -1, axis=-2)), axis=-1)


def cell_perimeters(mesh: Mesh) -> Float[Array, " C"]:
    """(C,) perimeters L (sum of edge lengths)."""
    return jnp.sum(edge_lengths(mesh), axis=-1)


def _moments(mesh: Mesh):
    """Area, first and second moments of every ring about its first vertex (polygon formulas)."""
    origin, p = _local_rings(mesh)
    p1 = jnp.roll(p, -1, axis=-2)
    w = _cross(p, p1)
    x0, y0, x1, y1 = p[..., 0], p[..., 1], p1[..., 0], p1[..., 1]
    area = 0.5 * jnp.sum(w, axis=-1)
    sx = jnp.sum(w * (x0 + x1), axis=-1) / 6.0
    sy = jnp.sum(w * (y0 + y1), axis=-1) / 6.0
    sxx = jnp.sum(w * (x0 * x0 + x0 * x1 + x1 * x1), axis=-1) / 12.0
    syy = jnp.sum(w * (y0 * y0 + y0 * y1 + y1 * y1), axis=-1) / 12.0
    sxy = jnp.sum(w * (x0 * y1 + 2 * x0 * y0 + 2 * x1 * y1 + x1 * y0), axis=-1) / 24.0
    return origin, area, sx, sy, sxx, syy, sxy


def _safe_area(area):
    return jnp.where(area == 0, 1.0, area)


def cell_centroids(mesh: Mesh) -> Float[Array, "C 2"]:
    """(C, 2) area centroids (unwrapped next to each cell's first vertex); 0 for dead slots."""
    origin, area, sx, sy, *_ = _moments(mesh)
    a = _safe_area(area)
    c = origin + jnp.stack([sx / a, sy / a], axis=-1)
    return jnp.where(mesh.cell_alive[:, None], c, 0.0)


class CellShape(NamedTuple):
    """Shape of each cell from its second moment of area about the centroid.

    Attributes:
        long_axis: (C, 2) unit vector along the principal axis of the largest moment
            (sign arbitrary; undefined, returned as (1, 0)-like, for an isotropic cell).
        aspect: (C,) sqrt(lambda_max / lambda_min) of the moment tensor: 1 for a regular
            polygon, a/b for an a x b rectangle.
    """

    long_axis: Float[Array, "C 2"]
    aspect: Float[Array, " C"]


def cell_shape(mesh: Mesh) -> CellShape:
    """Long axis and aspect ratio of every cell (second moment of area about the centroid)."""
    _, area, sx, sy, sxx, syy, sxy = _moments(mesh)
    a = _safe_area(area)
    # Central moments: integrals of x^2, y^2, xy about the centroid.
    mxx = sxx - sx * sx / a
    myy = syy - sy * sy / a
    mxy = sxy - sx * sy / a
    theta = 0.5 * jnp.arctan2(2 * mxy, mxx - myy)
    half_diff = jnp.sqrt(0.25 * (mxx - myy) ** 2 + mxy ** 2)
    mean = 0.5 * (mxx + myy)
    lam_min = jnp.where(mean - half_diff > 0, mean - half_diff, 1.0)
    aspect = jnp.where(mesh.cell_alive, jnp.sqrt((mean + half_diff) / lam_min), 0.0)
    return CellShape(jnp.stack([jnp.cos(theta), jnp.sin(theta)], axis=-1), aspect)


def neighbour_table(mesh: Mesh) -> Neighbours:
    """The current neighbours as a :class:`jaxtissue.lattice.Neighbours` table (C, K_max).

    ``idx[i, k]`` is the cell across edge k of cell i and ``weight[i, k]`` that edge's length
    L_ij; boundary edges, padding and dead cells point to the cell itself with weight 0.
    """
    nb = mesh.cell_neighbours
    valid = (nb >= 0) & mesh.cell_alive[:, None]
    self_idx = jnp.broadcast_to(jnp.arange(nb.shape[0])[:, None], nb.shape)
    return Neighbours(jnp.where(valid, nb, self_idx), jnp.where(valid, edge_lengths(mesh), 0.0))


def self_intersecting(mesh: Mesh) -> Bool[Array, " C"]:
    """(C,) whether two non-adjacent edges of a cell's ring cross (the ring is not simple)."""
    _, p = _local_rings(mesh)
    q = jnp.roll(p, -1, axis=-2)
    k_max = mesh.k_max
    i, j = np.triu_indices(k_max, 2)
    n = mesh.cell_sides[:, None]
    # Edges i < j of a ring are adjacent when j = i + 1 (excluded above) or (0, n - 1).
    used = (j < n) & ~((i == 0) & (j == n - 1))

    def orient(a, b, c):
        return _cross(b - a, c - a)

    a, b, c, d = p[:, i], q[:, i], p[:, j], q[:, j]
    cross = (orient(a, b, c) * orient(a, b, d) < 0) & (orient(c, d, a) * orient(c, d, b) < 0)
    return jnp.any(cross & used, axis=-1)
