"""Topology of the mesh: validation (host) and T1 intercalation (jitted, fixed-size arrays)."""

from __future__ import annotations

import dataclasses
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Bool, Float, Int

from ..errors import ParameterError
from .geometry import cell_areas, edge_lengths, edge_vectors, self_intersecting
from .mesh import Mesh, ring_neighbours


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
    used = np.arange(k_max) < sides[:, None]

    def first(bad_per_cell, message):
        if np.any(bad_per_cell):
            c = int(np.flatnonzero(bad_per_cell)[0])
            raise ParameterError(message(c))

    first(~alive & (sides != 0), lambda c: f"cell {c} is dead but has {sides[c]} sides (must be 0)")
    first(alive & ((sides < 3) | (sides > k_max)),
          lambda c: f"cell {c} has {sides[c]} sides, must be 3..k_max={k_max}")
    live = used & alive[:, None]
    out_of_range = live & ((ring < 0) | (ring >= n_v))
    first(out_of_range.any(axis=1), lambda c: f"cell {c}: vertex index "
          f"{ring[c][out_of_range[c]][0]} out of range 0..{n_v - 1}")
    dead_vertex = live & ~v_alive[np.clip(ring, 0, n_v - 1)]
    first(dead_vertex.any(axis=1),
          lambda c: f"cell {c}: vertex {ring[c][dead_vertex[c]][0]} is not alive")
    open_ring = alive[:, None] & ~used & (ring != ring[:, :1])
    first(open_ring.any(axis=1), lambda c: f"cell {c}: ring is not closed (padding slots must "
          f"repeat its first vertex {ring[c, 0]}, got {ring[c, sides[c]:].tolist()})")
    # Repeated vertices: sort each ring with distinct negative stand-ins for the padding.
    sorted_rings = np.sort(np.where(used, ring, -1 - np.arange(k_max)), axis=1)
    repeat = (sorted_rings[:, 1:] == sorted_rings[:, :-1]) & (sorted_rings[:, 1:] >= 0)
    first(alive & repeat.any(axis=1), lambda c: f"cell {c} is not a simple closed polygon: "
          f"vertex {sorted_rings[c, 1:][repeat[c]][0]} appears twice in its ring")
    first(np.asarray(self_intersecting(mesh)) & alive,
          lambda c: f"cell {c} is self-intersecting (its ring is not a simple polygon)")
    area = np.asarray(cell_areas(mesh), dtype=float)
    first(alive & (area <= 0), lambda c: f"cell {c} has non-positive area {area[c]:.6g} "
          "(clockwise or degenerate ring; rings must be counter-clockwise)")
    expected, twin = ring_neighbours(ring, np.where(alive, sides, 0), n_v)
    if np.any(twin >= 0):
        c, k = np.argwhere(twin >= 0)[0]
        raise ParameterError(f"cells {twin[c, k]} and {c} both use edge {ring[c, k]}->"
                             f"{ring[c, (k + 1) % sides[c]]} in the same orientation "
                             "(overlapping cells)")
    if np.any(nbrs != expected):
        c, k = np.argwhere(nbrs != expected)[0]
        raise ParameterError(f"cell {c}: neighbour of edge slot {k} is {nbrs[c, k]}, "
                             f"but the rings imply {expected[c, k]}")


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


class T1Result(NamedTuple):
    """Outcome of one T1 pass.

    Attributes:
        mesh: the mesh after the swaps.
        count: () int32, number of T1 transitions performed.
        overflow: () int32, a cell that needed more than K_max sides for a pending T1
            (that T1 was not performed), or -1. The host grows K_max and repeats.
        merged: () int32, short edges at the open boundary removed by merging their
            vertices (:func:`boundary_merge_pass`).
    """

    mesh: Mesh
    count: Int[Array, ""]
    overflow: Int[Array, ""]
    merged: Int[Array, ""] = 0


def _slot_of(ring: Int[Array, "C K"], cell: Int[Array, "C K"], vertex: Int[Array, "C K"]):
    """For every (c, k): the slot of ``vertex[c, k]`` in the ring of ``cell[c, k]``."""
    return jnp.argmax(ring[cell] == vertex[..., None], axis=-1).astype(jnp.int32)


def shared_edge_slots(mesh: Mesh) -> Int[Array, "C K"]:
    """(C, K) the slot of edge k of cell c in the ring of its neighbour (-1 without one).

    Edge k of c runs a -> b; in the neighbour n = ``cell_neighbours[c, k]`` the same edge runs
    b -> a, i.e. it is the edge slot of n whose first vertex is b.
    """
    ring, nbrs = mesh.cell_vertices, mesh.cell_neighbours
    k = jnp.arange(ring.shape[1])
    nxt = jnp.where(k + 1 < mesh.cell_sides[:, None], k + 1, 0)
    b = jnp.take_along_axis(ring, nxt, axis=1)
    return jnp.where(nbrs >= 0, _slot_of(ring, jnp.maximum(nbrs, 0), b), -1)


class _Edges(NamedTuple):
    """Every half-edge (c, k) as a T1 candidate: its vertices a -> b, the cells around it
    (P = c, Q across it, R at a, S at b; clipped to valid indices), the slot of b in P, the
    edge vector (minimum image) and length, and whether it is flipped this pass."""

    a: Int[Array, "C K"]
    b: Int[Array, "C K"]
    roles: Int[Array, "4 C K"]
    nxt: Int[Array, "C K"]
    vec: Float[Array, "C K 2"]
    length: Float[Array, "C K"]
    cand: Bool[Array, "C K"]


def t1_pass(mesh: Mesh, threshold, new_length) -> T1Result:
    """One pass of T1 transitions on every inner edge shorter than ``threshold`` (jittable).

    For an edge a->b of cell P, shared with Q, where a is also a vertex of R and b of S:
    P loses b, Q loses a, R gains b and S gains a, so R and S become neighbours (side counts
    n-1, n-1, n+1, n+1); a and b move to the ends of a new edge of length ``new_length``,
    perpendicular to the old one about its midpoint (a on P's side). A cell takes part in at
    most one T1 per pass: among candidates sharing a cell the one with the smallest
    (cell, slot) index of its P half-edge wins, the others wait for the next pass. Skipped:
    edges with a pinned or boundary vertex, edges of triangles (P or Q with 3 sides), T1s
    that would leave one of the four cells non-simple or clockwise, and edges whose R or S
    already has K_max sides (reported in ``overflow``). Short edges at the open boundary,
    where a T1 has not the four cells it needs, are then merged (:func:`boundary_merge_pass`).
    """
    vec = edge_vectors(mesh)
    length = edge_lengths(mesh, vec)
    # Most passes have no short edge at all: only then is the full search worth its gathers
    # (under vmap both branches run).
    zero = jnp.zeros((), jnp.int32)
    return jax.lax.cond(jnp.any(mesh.edge_mask & (length < threshold)), _search_and_flip,
                        lambda m, *_: T1Result(m, zero, jnp.full((), -1, jnp.int32), zero),
                        mesh, vec, length, threshold, new_length)


def _half_edge_cells(mesh: Mesh):
    """Every half-edge (c, k) of the rings: its slot ``k`` (K,), ``cell`` c, the slots ``nxt``
    of its end vertex, its vertices ``a -> b`` and the cells ``q`` across it, ``r`` at ``a``
    and ``s`` at ``b`` (-1 at the boundary), each (C, K); shared by the T1 search and the
    boundary merges."""
    ring, nbrs, sides = mesh.cell_vertices, mesh.cell_neighbours, mesh.cell_sides
    n_cells, k_max = ring.shape
    k = jnp.arange(k_max, dtype=jnp.int32)
    n = sides[:, None]
    cell = jnp.broadcast_to(jnp.arange(n_cells, dtype=jnp.int32)[:, None], ring.shape)
    nxt = jnp.where(k + 1 < n, k + 1, 0)
    prv = jnp.where(k == 0, n - 1, k - 1)
    b = jnp.take_along_axis(ring, nxt, axis=1)
    r = jnp.take_along_axis(nbrs, jnp.maximum(prv, 0), axis=1)
    s = jnp.take_along_axis(nbrs, nxt, axis=1)
    return k, cell, nxt, ring, b, nbrs, r, s


def _search_and_flip(mesh: Mesh, vec, length, threshold, new_length) -> T1Result:
    """Find the candidate edges of :func:`t1_pass` and flip them (when there are any)."""
    sides, k_max = mesh.cell_sides, mesh.k_max
    _, cell, nxt, a, b, q, r, s = _half_edge_cells(mesh)
    qc, rc, sc = (jnp.maximum(x, 0) for x in (q, r, s))
    short = _flippable(mesh, a, b, q, r, s, length, threshold)
    room = (sides[rc] < k_max) & (sides[sc] < k_max)
    full = jnp.where(sides[rc] >= k_max, rc, sc)
    overflow = jnp.max(jnp.where(short & ~room, full, -1)).astype(jnp.int32)
    # At the boundary (no Q) Q's part of the swap is P's own (the same op twice).
    q_role = jnp.where(q >= 0, qc, cell)
    edges = _Edges(a, b, jnp.stack([cell, q_role, rc, sc]), nxt, vec, length, short & room)
    new_mesh, count = jax.lax.cond(jnp.any(edges.cand), _flip,
                                   lambda m, *_: (m, jnp.zeros((), jnp.int32)),
                                   mesh, edges, new_length)
    merged = boundary_merge_pass(new_mesh, threshold)
    return T1Result(merged.mesh, count, overflow, merged.count)


def _cells_at(mesh: Mesh) -> Int[Array, " V"]:
    """(V,) the number of alive cells whose ring holds each vertex."""
    n_v = mesh.vertices.shape[0]
    ring = jnp.where(mesh.edge_mask & mesh.cell_alive[:, None], mesh.cell_vertices, n_v)
    return jnp.zeros(n_v, jnp.int32).at[ring.ravel()].add(1, mode="drop")


def _flippable(mesh: Mesh, a, b, q, r, s, length, threshold) -> Bool[Array, "C K"]:
    """(C, K) the half-edges a -> b that a T1 can flip this pass (see :func:`t1_pass`).

    Inner edges once (from the lower-numbered cell), between four distinct cells, both ends
    three-fold vertices inside the tissue; boundary edges (no Q) whose ends are each shared
    by P and one other cell (R at a, S at b, distinct): their T1 is the same swap without Q,
    which pushes b out and makes R and S neighbours. Other ends (a vertex where a merge left
    four edges, or one shared by P alone) have not the cells the swap rewires.
    """
    n_cells = mesh.cell_vertices.shape[0]
    cell = jnp.arange(n_cells, dtype=jnp.int32)[:, None]
    sides = mesh.cell_sides
    deg = _cells_at(mesh)
    inner = ((q > cell) & (r != q) & (s != q) & (deg[a] == 3) & (deg[b] == 3)
             & (sides[jnp.maximum(q, 0)] > 3))
    outer = (q < 0) & (deg[a] == 2) & (deg[b] == 2)
    return (mesh.edge_mask & mesh.cell_alive[:, None] & (inner | outer) & (r >= 0) & (s >= 0)
            & (r != s) & (r != cell) & (s != cell) & ~mesh.pinned[a] & ~mesh.pinned[b]
            & (length < threshold) & (sides[:, None] > 3))


def _flip(mesh: Mesh, edges: _Edges, new_length) -> tuple[Mesh, Int[Array, ""]]:
    """Resolve conflicts among the candidates, apply the winners, undo the invalid ones."""
    ring, roles = mesh.cell_vertices, edges.roles
    n_cells, k_max = ring.shape
    # Conflicts: a candidate wins iff it has the smallest key at all four of its cells.
    no_key = n_cells * k_max
    key = jnp.where(edges.cand, roles[0] * k_max + jnp.arange(k_max), no_key)
    best = jnp.full(n_cells, no_key, jnp.int32).at[roles.ravel()].min(
        jnp.broadcast_to(key, roles.shape).ravel())
    accepted = edges.cand & jnp.all(best[roles] == key, axis=0)
    trial = _swap(mesh, edges, accepted, new_length)
    # Where the cells around the edge are strongly sheared, the perpendicular edge can leave
    # one of the four cells non-simple or clockwise: such a T1 is undone (the edge waits).
    # T1s share no cell and no vertex, so undoing one restores its cells and vertices only.
    good = (cell_areas(trial) > 0) & ~self_intersecting(trial)
    undo = accepted & ~jnp.all(good[roles], axis=0)
    n_v = mesh.vertices.shape[0]
    undo_cell = jnp.zeros(n_cells + 1, bool).at[
        jnp.where(undo, roles, n_cells).ravel()].set(True)[:n_cells]
    undo_vertex = jnp.zeros(n_v + 1, bool).at[
        jnp.where(undo, jnp.stack([edges.a, edges.b]), n_v).ravel()].set(True)[:n_v]
    final = dataclasses.replace(
        trial, vertices=jnp.where(undo_vertex[:, None], mesh.vertices, trial.vertices),
        cell_vertices=jnp.where(undo_cell[:, None], ring, trial.cell_vertices),
        cell_sides=jnp.where(undo_cell, mesh.cell_sides, trial.cell_sides),
        cell_neighbours=jnp.where(undo_cell[:, None], mesh.cell_neighbours,
                                  trial.cell_neighbours))
    return final, jnp.sum(accepted & ~undo, dtype=jnp.int32)


def _swap(mesh: Mesh, edges: _Edges, accepted: Bool[Array, "C K"], new_length) -> Mesh:
    """The mesh with the accepted T1s applied (no two of them share a cell)."""
    ring, nbrs, sides = mesh.cell_vertices, mesh.cell_neighbours, mesh.cell_sides
    n_cells = ring.shape[0]
    a, b, roles = edges.a, edges.b, edges.roles

    def scatter(values_per_role, fill):
        out = jnp.full(n_cells, fill, jnp.int32)
        for role, value in zip(roles, values_per_role):
            target = jnp.where(accepted, role, n_cells)  # not accepted: dropped
            out = out.at[target.ravel()].set(
                jnp.broadcast_to(value, ring.shape).ravel().astype(jnp.int32), mode="drop")
        return out

    # Per cell: op 0 none, 1 remove the vertex at slot, 2 insert a vertex before slot.
    op = scatter([1, 1, 2, 2], 0)
    boundary = roles[1] == roles[0]
    slot = scatter([edges.nxt, jnp.where(boundary, edges.nxt, _slot_of(ring, roles[1], a)),
                    _slot_of(ring, roles[2], a), _slot_of(ring, roles[3], b)], 0)
    new_ring, new_nbrs = _apply_ring_ops(ring, nbrs, sides, op, slot, scatter([0, 0, b, a], 0),
                                         scatter([0, 0, roles[3], roles[2]], -1))
    # The new edge: perpendicular to the old one about its midpoint, a towards P.
    mid = mesh.vertices[a] + 0.5 * edges.vec
    ok = edges.length[..., None] > 0
    unit = jnp.where(ok, edges.vec / jnp.where(ok, edges.length[..., None], 1.0),
                     jnp.array([1.0, 0.0], edges.vec.dtype))
    half = 0.5 * jnp.asarray(new_length, unit.dtype) * jnp.stack([-unit[..., 1], unit[..., 0]],
                                                                 axis=-1)
    n_v = mesh.vertices.shape[0]
    pos = mesh.vertices.at[jnp.where(accepted, a, n_v).ravel()].set(
        (mid + half).reshape(-1, 2), mode="drop")
    pos = pos.at[jnp.where(accepted, b, n_v).ravel()].set((mid - half).reshape(-1, 2),
                                                          mode="drop")
    return dataclasses.replace(mesh, vertices=pos, cell_vertices=new_ring,
                               cell_sides=(sides - (op == 1) + (op == 2)).astype(sides.dtype),
                               cell_neighbours=new_nbrs)


def _apply_ring_ops(ring, nbrs, sides, op, slot, new_vertex, new_nbr):
    """Rebuild every ring after removing or inserting one vertex (one gather per array).

    Removing slot j: the ring restarts after j (w_i = v_{j+1+i}); the merged edge
    v_{j-1} -> v_{j+1} keeps the neighbour of the removed vertex's outgoing edge j.
    Inserting u before slot j: the ring restarts at u (w_0 = u, w_i = v_{j+i-1}); the new edge
    u -> v_j gets ``new_nbr`` and v_{j-1} -> u keeps the old edge j-1's neighbour.
    """
    k_max = ring.shape[1]
    i = jnp.arange(k_max, dtype=jnp.int32)
    n = jnp.maximum(sides, 1)[:, None]
    j = slot[:, None]
    op = op[:, None]
    rm_v = jnp.where(i < n - 1, (j + 1 + i) % n, (j + 1) % n)
    rm_nb = jnp.where(i < n - 2, (j + 1 + i) % n, jnp.where(i == n - 2, j, -1))
    in_v = jnp.where((i >= 1) & (i <= n), (j + i - 1) % n, -1)
    in_nb = jnp.where((i >= 1) & (i <= n), (j + i - 1) % n, jnp.where(i == 0, -2, -1))
    src_v = jnp.select([op == 1, op == 2], [rm_v, in_v], i)
    src_nb = jnp.select([op == 1, op == 2], [rm_nb, in_nb], i)
    out_ring = jnp.where(src_v < 0, new_vertex[:, None],
                         jnp.take_along_axis(ring, jnp.maximum(src_v, 0), axis=1))
    out_nbrs = jnp.where(src_nb == -2, new_nbr[:, None],
                         jnp.where(src_nb < 0, -1,
                                   jnp.take_along_axis(nbrs, jnp.maximum(src_nb, 0), axis=1)))
    return out_ring.astype(ring.dtype), out_nbrs.astype(nbrs.dtype)


class MergeResult(NamedTuple):
    """Outcome of one :func:`boundary_merge_pass`: the mesh and the number of edges merged."""

    mesh: Mesh
    count: Int[Array, ""]


def boundary_merge_pass(mesh: Mesh, threshold) -> MergeResult:
    """Merge the two vertices of every short edge at the open boundary (jittable).

    A T1 needs four cells around an edge; an edge on the boundary (one cell) or with one end
    on it (no cell beyond that end) has fewer, and left alone the mechanics turn it inside out
    once it is short. Such an edge a -> b of cell P shorter than ``threshold`` is removed as
    vertex-model codes do (tyssue's edge collapse): b is merged into a, at the edge's midpoint.
    P loses a side, and so does Q across the edge (if any); the cells at b now meet at a.
    Skipped: edges with a pinned vertex, inner edges with both ends on the boundary (merging
    would pinch the tissue), edges of triangles. At most one merge per cell and per vertex in
    a pass (smallest (cell, slot) of P first); a merge that would leave a cell inverted or not
    simple is undone. Returns the mesh and the number of merges.
    """
    length = edge_lengths(mesh)
    return jax.lax.cond(jnp.any(mesh.edge_mask & (length < threshold)), _merge_short,
                        lambda m, *_: MergeResult(m, jnp.zeros((), jnp.int32)),
                        mesh, length, threshold)


def _merge_short(mesh: Mesh, length, threshold) -> MergeResult:
    ring, sides = mesh.cell_vertices, mesh.cell_sides
    n_cells, k_max = ring.shape
    n_v = mesh.vertices.shape[0]
    n = sides[:, None]
    k, cell, nxt, a, b, q, r, s = _half_edge_cells(mesh)
    qc = jnp.maximum(q, 0)
    open_edge = ((q < 0) | ((r < 0) != (s < 0))) & ~_flippable(mesh, a, b, q, r, s, length,
                                                                threshold)
    cand = (mesh.edge_mask & mesh.cell_alive[:, None] & open_edge & ((q < 0) | (q > cell))
            & ~mesh.pinned[a] & ~mesh.pinned[b] & (length < threshold)
            & (n > 3) & ((q < 0) | (sides[qc] > 3))
            & ((r < 0) | (s < 0) | (r != s)))
    # Claims: the (up to four) cells around the edge and its two vertices; a candidate wins
    # iff it holds the smallest key on every claim (missing cells claim a spare slot).
    no_key = n_cells * k_max
    key = jnp.where(cand, cell * k_max + k, no_key)
    cells = jnp.stack([cell, jnp.where(q >= 0, q, n_cells), jnp.where(r >= 0, r, n_cells),
                       jnp.where(s >= 0, s, n_cells)])
    verts = jnp.stack([a, b])
    best_c = jnp.full(n_cells + 1, no_key, jnp.int32).at[cells.ravel()].min(
        jnp.broadcast_to(key, cells.shape).ravel())
    best_v = jnp.full(n_v, no_key, jnp.int32).at[verts.ravel()].min(
        jnp.broadcast_to(key, verts.shape).ravel())
    win = cand & jnp.all(best_c[cells] == key, axis=0) & jnp.all(best_v[verts] == key, axis=0)
    # A cell with both vertices of two winners in its ring (a vertex shared by more than
    # three cells) is touched by both: the larger key waits.
    owner = jnp.full(n_v + 1, no_key, jnp.int32)
    for v in (a, b):
        owner = owner.at[jnp.where(win, v, n_v).ravel()].set(key.ravel(), mode="drop")
    ring_owner = jnp.where(mesh.edge_mask, owner[ring], no_key)
    lo = jnp.min(ring_owner, axis=1)
    hi = jnp.max(jnp.where(ring_owner < no_key, ring_owner, -1), axis=1)
    clash = jnp.full(no_key + 1, False).at[jnp.where((hi > lo) & (lo < no_key), hi,
                                                     no_key)].set(True)
    win = win & ~clash[key]
    return jax.lax.cond(jnp.any(win), _merge, lambda m, *_: MergeResult(
        m, jnp.zeros((), jnp.int32)), mesh, win, a, b, qc, nxt, key)


def _merge(mesh: Mesh, win, a, b, qc, nxt, key) -> MergeResult:
    """Apply the winning merges (b into a), undo those that break a cell."""
    ring, nbrs, sides = mesh.cell_vertices, mesh.cell_neighbours, mesh.cell_sides
    n_cells, k_max = ring.shape
    n_v = mesh.vertices.shape[0]
    cell = jnp.broadcast_to(jnp.arange(n_cells, dtype=jnp.int32)[:, None], ring.shape)
    has_q = win & (mesh.cell_neighbours >= 0)
    # P drops b (its edge a -> b goes; a -> next keeps the neighbour of b -> next); Q, where
    # the edge runs b -> a, drops a (b -> next keeps a -> next's neighbour) and b is then
    # renamed a everywhere.
    op = jnp.zeros(n_cells, jnp.int32).at[jnp.where(win, cell, n_cells).ravel()].set(
        1, mode="drop").at[jnp.where(has_q, qc, n_cells).ravel()].set(1, mode="drop")
    slot = jnp.zeros(n_cells, jnp.int32).at[jnp.where(win, cell, n_cells).ravel()].set(
        nxt.ravel(), mode="drop").at[jnp.where(has_q, qc, n_cells).ravel()].set(
        _slot_of(ring, qc, a).ravel(), mode="drop")
    zeros = jnp.zeros(n_cells, jnp.int32)
    new_ring, new_nbrs = _apply_ring_ops(ring, nbrs, sides, op, slot, zeros, zeros - 1)
    rename = jnp.arange(n_v, dtype=ring.dtype).at[jnp.where(win, b, n_v).ravel()].set(
        a.ravel(), mode="drop")
    new_sides = (sides - op).astype(sides.dtype)
    used = jnp.arange(k_max) < new_sides[:, None]
    new_ring = rename[new_ring]
    new_ring = jnp.where(used, new_ring, new_ring[:, :1])
    vec = mesh.minimum_image(mesh.vertices[b] - mesh.vertices[a])
    mid = mesh.vertices[a] + 0.5 * vec
    pos = mesh.vertices.at[jnp.where(win, a, n_v).ravel()].set(mid.reshape(-1, 2), mode="drop")
    alive = mesh.vertex_alive.at[jnp.where(win, b, n_v).ravel()].set(False, mode="drop")
    trial = dataclasses.replace(mesh, vertices=pos, cell_vertices=new_ring,
                                cell_sides=new_sides,
                                cell_neighbours=jnp.where(used, new_nbrs, -1),
                                vertex_alive=alive)
    # Undo a merge that breaks one of the cells it touched (those with a or b in their ring:
    # no other merge touches them).
    no_key = n_cells * k_max
    owner = jnp.full(n_v + 1, no_key, jnp.int32)
    for v in (a, b):
        owner = owner.at[jnp.where(win, v, n_v).ravel()].set(key.ravel(), mode="drop")
    cell_owner = jnp.min(jnp.where(mesh.edge_mask, owner[ring], no_key), axis=1)
    bad = mesh.cell_alive & ((cell_areas(trial) <= 0) | self_intersecting(trial))
    undo_key = jnp.full(no_key + 1, False).at[jnp.where(bad, cell_owner, no_key)].set(True)
    undo_key = undo_key.at[no_key].set(False)
    undo_cell = undo_key[cell_owner]
    undo = win & undo_key[key]
    undo_vertex = jnp.zeros(n_v + 1, bool).at[
        jnp.where(undo, jnp.stack([a, b]), n_v).ravel()].set(True)[:n_v]
    final = dataclasses.replace(
        trial, vertices=jnp.where(undo_vertex[:, None], mesh.vertices, trial.vertices),
        vertex_alive=jnp.where(undo_vertex, mesh.vertex_alive, trial.vertex_alive),
        cell_vertices=jnp.where(undo_cell[:, None], ring, trial.cell_vertices),
        cell_sides=jnp.where(undo_cell, sides, trial.cell_sides),
        cell_neighbours=jnp.where(undo_cell[:, None], nbrs, trial.cell_neighbours))
    return MergeResult(final, jnp.sum(win & ~undo, dtype=jnp.int32))
