"""Proliferation (docs/model.md section 5): growth of the reference areas and cell division.

Each alive cell's reference area S0_c grows at ``growth_rate`` per unit time; a cell whose area
exceeds ``division_area`` (or, with ``division_trigger="reference"``, whose reference area
reaches it) divides along the line through its centroid perpendicular to its long axis.
The cut crosses two edges of the cell; a new vertex is put on each, the mother keeps its slot for the daughter on the positive side of the long axis and the other daughter takes the
first free cell slot; the two new vertices take the first two free vertex slots. Both
daughters start with the reference area ``S0``. The neighbours across the two cut edges get the
new vertex in their rings (collinear, so their areas do not change).

Everything is jitted on the fixed-capacity arrays of :class:`~jaxtissue.tissue.Mesh`. When a
division needs a cell slot, two vertex slots or a ring longer than K_max that the arrays do not
have, it is not done and an overflow flag says which capacity ran out; the host driver
(:func:`jaxtissue.tissue.run_tissue`) grows the arrays with :func:`grow_state` and repeats the
chunk. Free slots are taken lowest index first, so a run that had to grow gives the same
result as one that had the capacity from the start.
"""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp
from jaxtyping import Array, Bool, Float, Int

from ..params import TissueParams
from .geometry import cell_areas, cell_centroids, cell_shape
from .mesh import Mesh



class Divisions(eqx.Module):
    """What :func:`divide_cells` did in one call (fixed size D = max_divisions).

    Attributes:
        mother: (D,) int32, slot of each dividing cell (it keeps one daughter); -1 padding.
        daughter: (D,) int32, slot of the new daughter cell; -1 padding.
        count: () int32, the number of divisions done.
        overflow_cells: () bool, a division needed a free cell slot and found none.
        overflow_vertices: () bool, a division needed two free vertex slots.
        overflow_sides: () bool, a daughter or a neighbour would exceed K_max sides.
    """

    mother: Int[Array, " D"]
    daughter: Int[Array, " D"]
    count: Int[Array, ""]
    overflow_cells: Bool[Array, ""]
    overflow_vertices: Bool[Array, ""]
    overflow_sides: Bool[Array, ""]

    @property
    def overflow(self) -> Bool[Array, ""]:
        """Whether any capacity ran out (the step must be repeated with larger arrays)."""
        return self.overflow_cells | self.overflow_vertices | self.overflow_sides


def grow_reference_areas(s0: Float[Array, " C"], mesh: Mesh, params: TissueParams
                         ) -> Float[Array, " C"]:
    """(C,) reference areas after one step ``params.dt`` of growth at ``params.growth_rate``
    (area per unit time); dead slots stay as they are."""
    return jnp.where(mesh.cell_alive, s0 + params.growth_rate * params.dt, s0)


def _first_free(alive: Bool[Array, " N"], skip: Int[Array, ""] = -1):
    """Index of the first False of ``alive`` other than ``skip``, and whether there is one."""
    free = ~alive & (jnp.arange(alive.shape[0]) != skip)
    return jnp.argmax(free).astype(jnp.int32), jnp.any(free)


def _insert_vertex(mesh: Mesh, cell, a, b, new, left, right):
    """Ring and neighbour rows of ``cell`` with ``new`` inserted on its edge a -> b, the
    edge a -> new bordering ``left`` and new -> b bordering ``right``; and its new side count."""
    k_max = mesh.k_max
    ring, nb, n = mesh.cell_vertices[cell], mesh.cell_neighbours[cell], mesh.cell_sides[cell]
    slots = jnp.arange(k_max)
    # The ring's padding repeats its first vertex, so rolling it gives each slot's successor.
    k = jnp.argmax((ring == a) & (jnp.roll(ring, -1) == b) & (slots < n))
    old = jnp.where(slots <= k, slots, slots - 1)
    new_ring = jnp.where(slots == k + 1, new, ring[old])
    new_nb = jnp.where(slots == k, left, jnp.where(slots == k + 1, right, nb[old]))
    used = slots < n + 1
    return (jnp.where(used, new_ring, new_ring[0]), jnp.where(used, new_nb, -1), n + 1)


def _daughter_rows(ring, nb, n, start, length, first, last, other, k_max):
    """Ring and neighbour rows of a daughter: ``first``, the mother's vertices from slot
    start + 1 on, ``last``; its closing edge last -> first borders ``other``."""
    slots = jnp.arange(k_max)
    src = (start + slots) % n
    d_ring = jnp.where(slots == 0, first, jnp.where(slots == length - 1, last, ring[src]))
    d_nb = jnp.where(slots == length - 1, other, nb[src])
    used = slots < length
    return jnp.where(used, d_ring, first), jnp.where(used, d_nb, -1)


def _divide_one(mesh: Mesh, s0, params: TissueParams, c, active, centroid, axis, s0_new):
    """Divide cell ``c`` if ``active`` (its centroid and long axis given): the new mesh and
    reference areas, the daughter slot, whether it was done, and the three overflow
    conditions (each only when ``active``)."""
    k_max = mesh.k_max
    ring, nb, n = mesh.cell_vertices[c], mesh.cell_neighbours[c], mesh.cell_sides[c]
    slots = jnp.arange(k_max)
    used = slots < n
    nxt = jnp.where(slots + 1 < n, slots + 1, 0)
    # Vertices relative to the centroid (minimum image), and edge vectors to the next vertex.
    rel = mesh.minimum_image(mesh.vertices[ring] - centroid)
    edge = rel[nxt] - rel
    side = jnp.sum(rel * axis, axis=-1)
    pos = side >= 0
    enter = used & ~pos & pos[nxt]  # edge a: from the negative to the positive side
    leave = used & pos & ~pos[nxt]  # edge b: back to the negative side
    simple = active & (jnp.sum(enter) == 1) & (jnp.sum(leave) == 1)
    i = jnp.argmax(enter).astype(jnp.int32)
    j = jnp.argmax(leave).astype(jnp.int32)

    def cut_point(k):
        # The new vertex is kept t1_new_length from the edge's ends (at the middle of a
        # shorter edge): a cut through or next to a vertex (a regular cell cut along a
        # symmetry axis) would make an edge that is singular (length 0) or flipped by the
        # next T1 pass, or, on the boundary, where no T1 acts, turned inside out by the noise.
        t = side[k] / (side[k] - side[nxt[k]])
        length = jnp.sqrt(jnp.sum(edge[k] ** 2))
        margin = jnp.minimum(params.t1_new_length / jnp.maximum(length, 1e-12), 0.5)
        return mesh.vertices[ring[k]] + jnp.clip(t, margin, 1.0 - margin) * edge[k]

    n1 = (j - i) % n + 2
    n2 = (i - j) % n + 2
    nb_a, nb_b = nb[i], nb[j]
    d, cell_ok = _first_free(mesh.cell_alive)
    va, va_ok = _first_free(mesh.vertex_alive)
    vb, vb_ok = _first_free(mesh.vertex_alive, va)
    sides_a = jnp.where(nb_a >= 0, mesh.cell_sides[jnp.maximum(nb_a, 0)] + 1, 0)
    sides_b = jnp.where(nb_b >= 0, mesh.cell_sides[jnp.maximum(nb_b, 0)] + 1, 0)
    same = (nb_a == nb_b) & (nb_a >= 0)
    sides_ok = ((n1 <= k_max) & (n2 <= k_max) & (sides_a + same <= k_max)
                & (sides_b + same <= k_max))
    ok = simple & cell_ok & va_ok & vb_ok & sides_ok

    def apply(_):
        va_pos, vb_pos = cut_point(i), cut_point(j)
        v_i, v_i1, v_j, v_j1 = ring[i], ring[nxt[i]], ring[j], ring[nxt[j]]
        r1, b1 = _daughter_rows(ring, nb, n, i, n1, va, vb, d, k_max)
        r2, b2 = _daughter_rows(ring, nb, n, j, n2, vb, va, c, k_max)
        # A new vertex on a boundary edge between pinned vertices stays on the fixed boundary.
        pin_a = (nb_a < 0) & mesh.pinned[v_i] & mesh.pinned[v_i1]
        pin_b = (nb_b < 0) & mesh.pinned[v_j] & mesh.pinned[v_j1]
        m = eqx.tree_at(
            lambda m: (m.vertices, m.vertex_alive, m.pinned, m.cell_vertices,
                       m.cell_neighbours, m.cell_sides, m.cell_alive),
            mesh,
            (mesh.vertices.at[va].set(va_pos).at[vb].set(vb_pos),
             mesh.vertex_alive.at[va].set(True).at[vb].set(True),
             mesh.pinned.at[va].set(pin_a).at[vb].set(pin_b),
             mesh.cell_vertices.at[c].set(r1).at[d].set(r2),
             mesh.cell_neighbours.at[c].set(b1).at[d].set(b2),
             mesh.cell_sides.at[c].set(n1).at[d].set(n2),
             mesh.cell_alive.at[d].set(True)))
        # Cells across the mother's old edges that now belong to the second daughter.
        m = _repoint_neighbours(m, d, c, n2)
        for cell, a, b, new, left, right in ((nb_a, v_i1, v_i, va, c, d),
                                             (nb_b, v_j1, v_j, vb, d, c)):
            safe = jnp.maximum(cell, 0)
            r, q, s = _insert_vertex(m, safe, a, b, new, left, right)
            keep = cell < 0
            m = eqx.tree_at(
                lambda m: (m.cell_vertices, m.cell_neighbours, m.cell_sides), m,
                (m.cell_vertices.at[safe].set(jnp.where(keep, m.cell_vertices[safe], r)),
                 m.cell_neighbours.at[safe].set(jnp.where(keep, m.cell_neighbours[safe], q)),
                 m.cell_sides.at[safe].set(jnp.where(keep, m.cell_sides[safe], s))))
        return m, s0.at[c].set(s0_new).at[d].set(s0_new)

    new_mesh, new_s0 = jax.lax.cond(ok, apply, lambda _: (mesh, s0), None)
    return (new_mesh, new_s0, jnp.where(ok, d, -1), ok,
            simple & ~cell_ok, simple & ~(va_ok & vb_ok), simple & ~sides_ok)


def _repoint_neighbours(mesh: Mesh, d, c, n2):
    """In the cells across the middle edges of daughter ``d`` (slots 1..n2-3, taken over from
    mother ``c``), point the matching edge at ``d`` instead of ``c``."""
    k_max = mesh.k_max
    slots = jnp.arange(k_max)
    ring, nb = mesh.cell_vertices[d], mesh.cell_neighbours[d]
    nxt = jnp.where(slots + 1 < n2, slots + 1, 0)
    middle = (slots >= 1) & (slots <= n2 - 3) & (nb >= 0)
    cells = jnp.maximum(nb, 0)
    rings = mesh.cell_vertices[cells]  # (K, K)
    sides = mesh.cell_sides[cells]
    match = ((rings == ring[nxt][:, None]) & (jnp.roll(rings, -1, axis=1) == ring[:, None])
             & (slots[None, :] < sides[:, None])
             & (mesh.cell_neighbours[cells] == c) & middle[:, None])
    k = jnp.argmax(match, axis=1)
    hit = jnp.any(match, axis=1)
    rows = jnp.where(hit, cells, mesh.cell_neighbours.shape[0])  # out of range: dropped
    return eqx.tree_at(lambda m: m.cell_neighbours, mesh,
                       mesh.cell_neighbours.at[rows, k].set(d, mode="drop"))


def divide_cells(mesh: Mesh, s0: Float[Array, " C"], params: TissueParams,
                 max_divisions: int = 8) -> tuple[Mesh, Float[Array, " C"], Divisions]:
    """Divide every alive cell whose area exceeds ``params.division_area`` (jittable); with
    ``params.division_trigger == "reference"``, every cell whose reference area in ``s0``
    reaches it.

    Candidates are taken in slot order, at most ``max_divisions`` (static) per call; further
    candidates keep their area and divide in a later call. A cell whose cut line crosses its
    boundary more than twice (strongly non-convex) waits as well. A new vertex is kept at
    least ``params.t1_new_length`` from the ends of its edge (so a cut next to a vertex
    misses the centroid by up to that much). Divisions that do not fit
    the capacities are not done and set the overflow flags of the returned :class:`Divisions`.

    Args:
        mesh: the tissue.
        s0: (C,) reference area of each cell slot (area units).
        params: ``division_area``, ``division_trigger`` and ``S0`` (the daughters'
            reference area) are used.
        max_divisions: the most divisions done in one call (static).

    Returns:
        The new mesh, the new reference areas and the record of the divisions.
    """
    areas = cell_areas(mesh)
    centroids = cell_centroids(mesh)
    axis = cell_shape(mesh).long_axis
    if params.division_trigger == "reference":
        candidate = mesh.cell_alive & (s0 >= params.division_area)
    else:
        candidate = mesh.cell_alive & (areas > params.division_area)
    s0_new = jnp.asarray(params.S0, s0.dtype)
    none = jnp.full((max_divisions,), -1, jnp.int32)
    false = jnp.zeros((), bool)

    def body(k, carry):
        m, s, todo, mothers, daughters, count, of_c, of_v, of_s = carry
        c = jnp.argmax(todo).astype(jnp.int32)
        m, s, d, done, oc, ov, os = _divide_one(m, s, params, c, todo[c], centroids[c], axis[c],
                                                s0_new)
        mothers = mothers.at[k].set(jnp.where(done, c, -1))
        daughters = daughters.at[k].set(d)
        return (m, s, todo.at[c].set(False), mothers, daughters, count + done,
                of_c | oc, of_v | ov, of_s | os)

    init = (mesh, s0, candidate, none, none, jnp.zeros((), jnp.int32), false, false, false)
    m, s, _, mothers, daughters, count, of_c, of_v, of_s = jax.lax.fori_loop(
        0, max_divisions, body, init)
    # Compact the record: the done divisions first, in the order they were done.
    order = jnp.argsort(mothers < 0, stable=True)
    return m, s, Divisions(mothers[order], daughters[order], count, of_c, of_v, of_s)


def proliferate(mesh: Mesh, s0: Float[Array, " C"], params: TissueParams,
                max_divisions: int = 8) -> tuple[Mesh, Float[Array, " C"], Divisions]:
    """One step of proliferation: grow the reference areas, then divide (jittable)."""
    s0 = grow_reference_areas(s0, mesh, params)
    return divide_cells(mesh, s0, params, max_divisions)
