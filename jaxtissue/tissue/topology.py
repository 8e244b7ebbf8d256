"""Topology of the mesh: validation (host) and T1 intercalation (jitted, fixed-size arrays)."""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from ..errors import ParameterError
from .geometry import cell_areas, cell_polygons
from .mesh import Mesh


def _segments_cross(a, b, c, d):
    """Whether segments a-b and c-d cross properly (numpy, broadcast over leading axes)."""
    def orient(p, q, r):
        return (q[..., 0] - p[..., 0]) * (r[..., 1] - p[..., 1]) - \
               (q[..., 1] - p[..., 1]) * (r[..., 0] - p[..., 0])
    return (orient(a, b, c) * orient(a, b, d) < 0) & (orient(c, d, a) * orient(c, d, b) < 0)


def validate_mesh(mesh: Mesh) -> None:
    """Check that ``mesh`` is a valid tissue (host function); raise ParameterError if not.

    Checked, for every alive cell (the message names the first offending cell or vertex):
    3..K_max sides; vertex indices in range and alive; the ring closed (padding slots repeat
    the first vertex); no vertex repeated in a ring; no two edges of a ring crossing (a simple
    polygon); positive signed area (counter-clockwise); every directed edge used by one cell
    only and every edge by at most two (inner edges in opposite orientations); the neighbour
    lists equal to those implied by the rings; dead cell slots with 0 sides.
    """
    ring = np.asarray(mesh.cell_vertices)
    sides = np.asarray(mesh.cell_sides)
    nbrs = np.asarray(mesh.cell_neighbours)
    alive = np.asarray(mesh.cell_alive)
    v_alive = np.asarray(mesh.vertex_alive)
    n_v, k_max = v_alive.shape[0], ring.shape[1]
    slots = np.arange(k_max)
    for c in np.flatnonzero(~alive):
        if sides[c] != 0:
            raise ParameterError(f"cell {c} is dead but has {sides[c]} sides (must be 0)")
    cells = np.flatnonzero(alive)
    for c in cells:
        n = sides[c]
        if not 3 <= n <= k_max:
            raise ParameterError(f"cell {c} has {n} sides, must be 3..k_max={k_max}")
        used = ring[c, :n]
        bad = used[(used < 0) | (used >= n_v)]
        if bad.size:
            raise ParameterError(f"cell {c}: vertex index {bad[0]} out of range 0..{n_v - 1}")
        if not np.all(v_alive[used]):
            raise ParameterError(f"cell {c}: vertex {used[~v_alive[used]][0]} is not alive")
        if np.any(ring[c, n:] != used[0]):
            raise ParameterError(f"cell {c}: ring is not closed (padding slots must repeat "
                                 f"its first vertex {used[0]}, got {ring[c, n:].tolist()})")
        values, counts = np.unique(used, return_counts=True)
        if np.any(counts > 1):
            raise ParameterError(f"cell {c} is not a simple closed polygon: vertex "
                                 f"{values[counts > 1][0]} appears twice in its ring")
    # Self-intersection: every pair of non-adjacent edge slots (i < j) of every cell.
    poly = np.asarray(cell_polygons(mesh), dtype=float)
    nxt = np.roll(poly, -1, axis=1)
    i, j = np.triu_indices(k_max, 2)
    n = sides[:, None]
    pair_used = (j < n) & ~((i == 0) & (j == n - 1)) & alive[:, None]
    crossing = _segments_cross(poly[:, i], nxt[:, i], poly[:, j], nxt[:, j]) & pair_used
    if np.any(crossing):
        c = np.flatnonzero(crossing.any(axis=1))[0]
        raise ParameterError(f"cell {c} is self-intersecting (its ring is not a simple polygon)")
    area = np.asarray(cell_areas(mesh), dtype=float)
    bad = cells[area[cells] <= 0]
    if bad.size:
        raise ParameterError(f"cell {bad[0]} has non-positive area {area[bad[0]]:.6g} "
                             "(clockwise or degenerate ring; rings must be counter-clockwise)")
    owner: dict[tuple[int, int], int] = {}
    for c in cells:
        for k in range(sides[c]):
            edge = (int(ring[c, k]), int(ring[c, (k + 1) % sides[c]]))
            if edge in owner:
                raise ParameterError(f"cells {owner[edge]} and {c} both use edge {edge[0]}->"
                                     f"{edge[1]} in the same orientation (overlapping cells)")
            owner[edge] = int(c)
    for c in cells:
        for k in slots:
            if k >= sides[c]:
                expected = -1
            else:
                expected = owner.get((int(ring[c, (k + 1) % sides[c]]), int(ring[c, k])), -1)
            if nbrs[c, k] != expected:
                raise ParameterError(f"cell {c}: neighbour of edge slot {k} is {nbrs[c, k]}, "
                                     f"but the rings imply {expected}")


class TopologyReport(NamedTuple):
    """Counts of a valid mesh: alive vertices, edges, cells, V - E + F, cells by side count."""

    vertices: int
    edges: int
    faces: int
    euler: int
    sides: dict[int, int]


def expected_euler(mesh: Mesh) -> int:
    """V - E + F (cells only, no outer face) of a connected tissue without holes.

    1 for an open patch (a disc), 0 with one periodic axis (a cylinder; the stripe) or two
    (a torus).
    """
    return 0 if any(mesh.periodic) else 1


def check_topology(mesh: Mesh) -> TopologyReport:
    """Validate ``mesh`` (:func:`validate_mesh`) and its global topology; return its counts.

    Also checked: every alive vertex is used by an alive cell and no dead one is, and the
    Euler characteristic V - E + F equals :func:`expected_euler`. Raises ParameterError.
    """
    validate_mesh(mesh)
    ring = np.asarray(mesh.cell_vertices)
    sides = np.asarray(mesh.cell_sides)
    alive = np.asarray(mesh.cell_alive)
    mask = np.arange(ring.shape[1]) < sides[:, None]
    used = np.zeros(mesh.vertices.shape[0], dtype=bool)
    used[ring[mask]] = True
    v_alive = np.asarray(mesh.vertex_alive)
    if np.any(used != v_alive):
        v = np.flatnonzero(used != v_alive)[0]
        raise ParameterError(f"vertex {v} is {'alive' if v_alive[v] else 'dead'} but "
                             f"{'used' if used[v] else 'unused'} by the cells")
    nbrs = np.asarray(mesh.cell_neighbours)
    boundary = int(np.sum(mask & (nbrs < 0)))
    inner = int(np.sum(mask & (nbrs >= 0)))
    v, e, f = int(used.sum()), boundary + inner // 2, int(alive.sum())
    euler = v - e + f
    if euler != expected_euler(mesh):
        raise ParameterError(f"Euler characteristic V - E + F = {v} - {e} + {f} = {euler}, "
                             f"expected {expected_euler(mesh)} for periodic={mesh.periodic}")
    counts = np.bincount(sides[alive], minlength=ring.shape[1] + 1)
    return TopologyReport(v, e, f, euler, {int(n): int(counts[n]) for n in np.flatnonzero(counts)})
