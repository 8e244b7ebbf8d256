"""Mechanics of the vertex model: the energy of Eq. 1, forces by ``jax.grad``, the threshold
overdamped step of Eq. 2 with a random force, and T1 after every step. The host driver (chunks,
progress, capacity growth) is :func:`jaxtissue.tissue.run_tissue`.

The jitted pieces are pure and shape-static; randomness comes from a JAX key, folded with the
global step index so that a run does not depend on how it is cut into chunks.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
from jaxtyping import Array, Bool, Float, Int, PRNGKeyArray, Scalar

from ..params import TissueParams
from .geometry import (_local_rings, areas_and_perimeters, cell_areas, edge_lengths,
                       self_intersecting)
from .mesh import Mesh
from .topology import T1Result, t1_pass


def energy(mesh: Mesh, params: TissueParams,
           target_area: Float[Array, " C"] | None = None) -> Scalar:
    """Eq. 1: ``E = 1/2 sum_alive_cells (kappa L^2 + eta (S - S0)^2)``.

    ``target_area`` (C,) overrides the reference area S0 per cell (growing cells).
    """
    s0 = params.S0 if target_area is None else target_area
    area, perimeter = areas_and_perimeters(mesh)
    per_cell = params.kappa * perimeter ** 2 + params.eta * (area - s0) ** 2
    return 0.5 * jnp.sum(jnp.where(mesh.cell_alive, per_cell, 0.0))


def forces(mesh: Mesh, params: TissueParams,
           target_area: Float[Array, " C"] | None = None) -> Float[Array, "V 2"]:
    """(V, 2) deterministic forces ``-dE/dR`` on every vertex, by ``jax.grad`` of :func:`energy`."""
    def e(v):
        return energy(dataclasses.replace(mesh, vertices=v), params, target_area)

    return -jax.grad(e)(mesh.vertices)


def mechanics_step(mesh: Mesh, params: TissueParams, key: PRNGKeyArray,
                   target_area: Float[Array, " C"] | None = None) -> Mesh:
    """One explicit Euler step of Eq. 2, ``R += dt F H(|F| - F0)``, ``F = -dE/dR + F_st``.

    F_st is Gaussian with standard deviation ``params.noise`` per component, drawn from
    ``key`` for every vertex. Pinned and dead vertices do not move. With
    ``params.step_guard`` on, displacements are limited as :func:`guard_displacements` says.
    """
    return _guarded_step(mesh, params, key, target_area)[0]


def _guarded_step(mesh, params, key, target_area):
    """:func:`mechanics_step` and the number of vertices whose displacement the guard reduced."""
    f = forces(mesh, params, target_area)
    f = f + params.noise * jax.random.normal(key, f.shape, f.dtype)
    moving = ((jnp.sum(f * f, axis=-1) > params.F0 ** 2) & mesh.vertex_alive & ~mesh.pinned)
    d = jnp.where(moving[:, None], params.dt * f, 0.0)
    return guard_displacements(mesh, d, params.step_limit, params.step_guard)


def shortest_incident_edges(mesh: Mesh) -> Float[Array, " V"]:
    """(V,) length of the shortest edge at each vertex (inf for a dead vertex)."""
    length = edge_lengths(mesh)
    ring, mask = mesh.cell_vertices, mesh.edge_mask
    n_v = mesh.vertices.shape[0]
    k = jnp.arange(mesh.k_max)
    nxt = jnp.take_along_axis(ring, jnp.where(k + 1 < mesh.cell_sides[:, None], k + 1, 0),
                              axis=1)
    out = jnp.full(n_v, jnp.inf, length.dtype)
    for ends in (ring, nxt):
        out = out.at[jnp.where(mask, ends, n_v).ravel()].min(length.ravel(), mode="drop")
    return out


def invalid_cells(mesh: Mesh) -> Bool[Array, " C"]:
    """(C,) alive cells that are inverted (signed area <= 0) or not simple polygons."""
    return mesh.cell_alive & ((cell_areas(mesh) <= 0) | self_intersecting(mesh))


# Halvings of a bad cell's displacements before its vertices are held still for the step;
# holding a cell still can break a neighbour, which is then held still too, a few rings out.
_HALVINGS = 4
_HOLDS = 4
# Share of the clearance bound a vertex may use in the cheap test: half of it is the exact
# bound (see _surely_harmless), the rest is a margin for rounding in the moved positions.
_CLEARANCE_SHARE = 0.45


def _surely_harmless(mesh: Mesh, size2: Float[Array, " V"], limit) -> Bool[Array, ""]:
    """Whether moves of squared lengths ``size2`` (V,) leave the guard nothing to do.

    Two per-cell tests over data gathered along the rings (no scatter, no edge pairs):
    - the length cap does not bind: every vertex of a cell moves at most ``limit`` times the
      cell's shortest edge (a vertex's shortest incident edge belongs to one of its cells);
    - no cell can break: the cell is strictly convex and every vertex moves less than half of
      h = min_k dist(v_k, line(v_(k-1), v_(k+1))). For a convex ring every edge not incident
      to v_k lies beyond that line, so h bounds the distance from any vertex to any edge not
      incident to it; moves below h/2 keep every such distance positive along the whole
      move, so no edge can cross another and the (continuous, nonzero) area keeps its sign.
    A False (a concave cell, a long move) only means the exact guard must run.
    """
    r = _local_rings(mesh)
    mask, k = mesh.edge_mask, jnp.arange(mesh.k_max)
    ex, ey = jnp.roll(r.x, -1, axis=1) - r.x, jnp.roll(r.y, -1, axis=1) - r.y
    # The edge into slot k; into slot 0 it is the closing edge, v_(n-1) -> v_0 = -x_(n-1)
    # (rings are relative to their first vertex).
    last = jnp.maximum(mesh.cell_sides - 1, 0)[:, None]
    px = jnp.where(k == 0, -jnp.take_along_axis(r.x, last, axis=1), jnp.roll(ex, 1, axis=1))
    py = jnp.where(k == 0, -jnp.take_along_axis(r.y, last, axis=1), jnp.roll(ey, 1, axis=1))
    cross = px * ey - py * ex
    chord2 = (px + ex) ** 2 + (py + ey) ** 2
    reach2 = jnp.max(jnp.where(mask, size2[mesh.cell_vertices], 0.0), axis=1, keepdims=True)
    capped = reach2 <= limit ** 2 * (ex * ex + ey * ey)
    clear = (cross > 0) & (reach2 * chord2 < _CLEARANCE_SHARE ** 2 * cross * cross)
    return jnp.all(~mask | (capped & clear))


def guard_displacements(mesh: Mesh, d: Float[Array, "V 2"], limit, enabled=True
                        ) -> tuple[Mesh, Int[Array, ""]]:
    """Move the vertices of a valid ``mesh`` by ``d`` (V, 2) without breaking a cell.

    An explicit step is only valid while a vertex moves little against the cells around it;
    a large force (strong noise, the unbalanced tension on a new vertex) can fold a cell in
    one step. So: a displacement longer than ``limit`` times the vertex's shortest incident
    edge is shortened to that length; then, while a cell would be inverted or not simple,
    the displacements of its vertices are halved (at most 4 times, then set to 0, which
    restores the cell; a neighbour this breaks is held in turn, up to 4 cells away). Where
    the guard does nothing the result is ``vertices + d`` exactly.

    A cheap test runs first (per cell: convex, and every move short against the cell's
    edges and its clearance); the exact guard (scatter of the edge lengths, the check of
    every pair of edges) runs under ``lax.cond`` only when that test fails somewhere. At the
    default noise it never fails, so the guard costs a few element-wise passes over the
    rings. Under ``vmap`` the condition is per batch and both branches run.

    ``enabled`` (a bool, traced or not) False: ``vertices + d`` as it is. It is a value, not
    a branch, so that a run with the guard off is the same program as one with it on: where
    the guard does nothing both give the same bits.

    Returns the moved mesh and the number of vertices whose displacement was reduced.
    """
    size2 = jnp.sum(d * d, axis=-1)

    def untouched():
        return dataclasses.replace(mesh, vertices=mesh.vertices + d), jnp.zeros((), jnp.int32)

    def exact():
        return _exact_guard(mesh, d, jnp.sqrt(size2), limit)

    skip = ~jnp.asarray(enabled) | _surely_harmless(mesh, size2, limit)
    return jax.lax.cond(skip, untouched, exact)


def _exact_guard(mesh, d, size, limit):
    """:func:`guard_displacements` with the guard on: the cap, then halve and hold."""
    cap = limit * shortest_incident_edges(mesh)
    scale = jnp.where(size > cap, cap / jnp.where(size > cap, size, 1.0), 1.0)
    n_v = mesh.vertices.shape[0]

    def moved(scale):
        step = jnp.where((scale < 1)[:, None], scale[:, None] * d, d)
        return dataclasses.replace(mesh, vertices=mesh.vertices + step)

    def cond(carry):
        _, bad, it = carry
        return jnp.any(bad) & (it < _HALVINGS + _HOLDS)

    def body(carry):
        scale, bad, it = carry
        ring = jnp.where(mesh.edge_mask & bad[:, None], mesh.cell_vertices, n_v)
        hit = jnp.zeros(n_v, bool).at[ring.ravel()].set(True, mode="drop")
        scale = jnp.where(hit, jnp.where(it < _HALVINGS, 0.5 * scale, 0.0), scale)
        return scale, invalid_cells(moved(scale)), it + 1

    scale, _, _ = jax.lax.while_loop(
        cond, body, (scale, invalid_cells(moved(scale)), jnp.zeros((), jnp.int32)))
    return moved(scale), jnp.sum((scale < 1) & (size > 0), dtype=jnp.int32)


def tissue_step(mesh: Mesh, params: TissueParams, key: PRNGKeyArray,
                target_area: Float[Array, " C"] | None = None
                ) -> tuple[T1Result, Int[Array, ""]]:
    """One mechanics step followed by one T1 pass (with its merges at the open boundary).

    Returns the T1 pass's :class:`~jaxtissue.tissue.T1Result` (the new mesh, the T1 count,
    the overflow flag, the boundary merges) and the number of vertices whose displacement the
    step guard reduced. The scan over steps, with proliferation, is
    :func:`jaxtissue.tissue.run_chunk`.
    """
    mesh, guarded = _guarded_step(mesh, params, key, target_area)
    return t1_pass(mesh, params.t1_threshold, params.t1_new_length), guarded
