"""Cell geometry from gathered vertex coordinates: areas, perimeters, centroids, edges, shape.

Every function is pure and works on one :class:`~jaxtissue.tissue.Mesh`; ``vmap`` batches it
over stacked meshes. Each cell's ring is gathered as (C, K) x and y coordinates relative to
its first vertex (minimum image per periodic axis), which keeps float32 sums accurate far
from the origin and makes the padding slots (copies of the first vertex) contribute nothing.
Lengths are in units of the initial hexagon side, areas in its square. Dead cell slots give 0.
"""

from __future__ import annotations

from typing import NamedTuple

import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Bool, Float

from ..neighbours import Neighbours
from .mesh import Mesh


class _Rings(NamedTuple):
    """Each cell's first vertex (ox, oy: (C,)) and its ring relative to it (x, y: (C, K))."""

    ox: Float[Array, " C"]
    oy: Float[Array, " C"]
    x: Float[Array, "C K"]
    y: Float[Array, "C K"]


def _local_rings(mesh: Mesh) -> _Rings:
    """The rings gathered per coordinate: (C, K) arrays instead of a trailing axis of 2.

    Why: element-wise geometry on (C, K, 2) arrays (slicing the last axis, stacking it back)
    dominated the energy and its gradient; separate x and y arrays avoid that work.
    """
    # On the device also for a mesh of host arrays (a recorded frame drawn).
    vertices, ring = jnp.asarray(mesh.vertices), jnp.asarray(mesh.cell_vertices)
    x = vertices[:, 0][ring]
    y = vertices[:, 1][ring]
    ox, oy = x[:, 0], y[:, 0]
    return _Rings(ox, oy, mesh.wrap(x - ox[:, None], 0), mesh.wrap(y - oy[:, None], 1))


def _next(a: Float[Array, "C K"]) -> Float[Array, "C K"]:
    """Ring slot k -> k+1 (cyclic); padding slots repeat the first vertex, so this closes it."""
    return jnp.roll(a, -1, axis=-1)


def _lengths(mask: Bool[Array, "C K"], ex: Float[Array, "C K"], ey: Float[Array, "C K"]
             ) -> Float[Array, "C K"]:
    """Edge lengths, 0 for padding, with finite gradients (sqrt is not differentiable at 0)."""
    d2 = jnp.where(mask, ex * ex + ey * ey, 1.0)
    return jnp.where(mask, jnp.sqrt(d2), 0.0)


def cell_polygons(mesh: Mesh) -> Float[Array, "C K 2"]:
    """(C, K, 2) unwrapped ring coordinates of every cell (first vertex as stored), for drawing."""
    r = _local_rings(mesh)
    return jnp.stack([r.ox[:, None] + r.x, r.oy[:, None] + r.y], axis=-1)


def edge_vectors(mesh: Mesh) -> Float[Array, "C K 2"]:
    """(C, K, 2) vector of edge k (vertex slot k -> k+1) of every cell; 0 for padding."""
    r = _local_rings(mesh)
    return jnp.stack([_next(r.x) - r.x, _next(r.y) - r.y], axis=-1)


def edge_lengths(mesh: Mesh, vectors: Float[Array, "C K 2"] | None = None) -> Float[Array, "C K"]:
    """(C, K) length of edge k of every cell (the shared-edge length L_ij); 0 for padding.

    ``vectors``: the :func:`edge_vectors` of ``mesh`` when the caller already has them.
    """
    if vectors is not None:
        return _lengths(mesh.edge_mask, vectors[..., 0], vectors[..., 1])
    r = _local_rings(mesh)
    return _lengths(mesh.edge_mask, _next(r.x) - r.x, _next(r.y) - r.y)


def _shoelace(r: _Rings) -> Float[Array, " C"]:
    return 0.5 * jnp.sum(r.x * _next(r.y) - r.y * _next(r.x), axis=-1)


def cell_areas(mesh: Mesh) -> Float[Array, " C"]:
    """(C,) signed areas (shoelace formula): positive for counter-clockwise rings."""
    return _shoelace(_local_rings(mesh))


def cell_perimeters(mesh: Mesh) -> Float[Array, " C"]:
    """(C,) perimeters L (sum of edge lengths)."""
    return jnp.sum(edge_lengths(mesh), axis=-1)


def areas_and_perimeters(mesh: Mesh) -> tuple[Float[Array, " C"], Float[Array, " C"]]:
    """(C,) areas and (C,) perimeters from one gather of the rings (the energy's inputs)."""
    r = _local_rings(mesh)
    ex, ey = _next(r.x) - r.x, _next(r.y) - r.y
    return _shoelace(r), jnp.sum(_lengths(mesh.edge_mask, ex, ey), axis=-1)


def _moments(mesh: Mesh):
    """Area, first and second moments of every ring about its first vertex (polygon formulas)."""
    r = _local_rings(mesh)
    x0, y0, x1, y1 = r.x, r.y, _next(r.x), _next(r.y)
    w = x0 * y1 - y0 * x1
    origin = jnp.stack([r.ox, r.oy], axis=-1)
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
    """The current neighbours as a :class:`jaxtissue.neighbours.Neighbours` table (C, K_max).

    ``idx[i, k]`` is the cell across edge k of cell i and ``weight[i, k]`` that edge's length
    L_ij; boundary edges, padding and dead cells point to the cell itself with weight 0.
    """
    nb = mesh.cell_neighbours
    valid = (nb >= 0) & mesh.cell_alive[:, None]
    self_idx = jnp.broadcast_to(jnp.arange(nb.shape[0])[:, None], nb.shape)
    return Neighbours(jnp.where(valid, nb, self_idx), jnp.where(valid, edge_lengths(mesh), 0.0))


def self_intersecting(mesh: Mesh) -> Bool[Array, " C"]:
    """(C,) whether two non-adjacent edges of a cell's ring cross (the ring is not simple)."""
    r = _local_rings(mesh)
    p, q = (r.x, r.y), (_next(r.x), _next(r.y))
    k_max = mesh.k_max
    i, j = np.triu_indices(k_max, 2)
    n = mesh.cell_sides[:, None]
    # Edges i < j of a ring are adjacent when j = i + 1 (excluded above) or (0, n - 1).
    used = (j < n) & ~((i == 0) & (j == n - 1))

    def orient(a, b, c):
        """Sign of the turn a -> b -> c (points as (x, y) pairs of arrays)."""
        return (b[0] - a[0]) * (c[1] - a[1]) - (b[1] - a[1]) * (c[0] - a[0])

    def ends(e, k):
        return e[0][:, k], e[1][:, k]

    a, b, c, d = ends(p, i), ends(q, i), ends(p, j), ends(q, j)
    cross = (orient(a, b, c) * orient(a, b, d) < 0) & (orient(c, d, a) * orient(c, d, b) < 0)
    return jnp.any(cross & used, axis=-1)
