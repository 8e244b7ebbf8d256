"""The tissue as padded index arrays: vertices, cells as CCW vertex rings, neighbours.

A :class:`Mesh` is an immutable equinox Module whose fields are all arrays (pytree leaves)
except the periodicity flags, so it passes through ``jit``, ``vmap`` and ``grad``. Capacities
(number of vertex slots V, cell slots C, ring length K_max) are array shapes, hence static:
division fills free slots (alive masks) and T1 transitions change ring contents, never shapes.

Ring convention: cell c's vertices are ``cell_vertices[c, :cell_sides[c]]``, counter-clockwise;
the padding slots repeat the ring's first vertex, so the closing edge is slot ``n - 1`` and the
padding edges have zero length (formulas over all K slots need the mask only where a zero
length would be singular). Edge slot k of a cell runs from vertex slot k to slot (k+1) mod n,
and ``cell_neighbours[c, k]`` is the cell on the other side of that edge (-1: a boundary edge
or a padding slot).
"""

from __future__ import annotations

import equinox as eqx
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Bool, Float, Int

from ..errors import ParameterError

DEFAULT_K_MAX = 10


class Mesh(eqx.Module):
    """A vertex-model tissue in fixed-capacity arrays (V vertex slots, C cell slots, K_max).

    Attributes:
        vertices: (V, 2) float, vertex positions (length unit: the side of the initial
            hexagon). Along periodic axes positions need not lie in the box: every difference
            is taken as the minimum image.
        cell_vertices: (C, K) int32, each cell's vertex ring, counter-clockwise, padded with
            the ring's first vertex; all zeros for a dead slot.
        cell_sides: (C,) int32, the number of sides n_c (0 for a dead slot); slot k of cell c
            is used iff k < n_c.
        cell_neighbours: (C, K) int32, the cell across edge k (vertex slot k -> slot k+1);
            -1 for a boundary edge and for padding.
        cell_alive: (C,) bool, which cell slots hold a cell.
        vertex_alive: (V,) bool, which vertex slots hold a vertex.
        pinned: (V,) bool, vertices held fixed by the mechanics (the pinned boundary).
        box: (2,) float, the period along x and y; used only along the periodic axes.
        periodic: (bool, bool), static: whether x and y are periodic.
    """

    # Device arrays, or host arrays in the recorded frames that are drawn and read back from
    # files. The axes are documentation only (a leading _): __check_init__ checks that they
    # agree, with messages that name the field.
    vertices: Float[Array | np.ndarray, "_V 2"]
    cell_vertices: Int[Array | np.ndarray, "_C _K"]
    cell_sides: Int[Array | np.ndarray, " _C"]
    cell_neighbours: Int[Array | np.ndarray, "_C _K"]
    cell_alive: Bool[Array | np.ndarray, " _C"]
    vertex_alive: Bool[Array | np.ndarray, " _V"]
    pinned: Bool[Array | np.ndarray, " _V"]
    box: Float[Array | np.ndarray, " 2"]
    periodic: tuple[bool, bool] = eqx.field(static=True, default=(False, False))

    def __check_init__(self):
        # Static shape checks only: they hold for traced values too.
        c_shape = self.cell_vertices.shape
        if self.cell_neighbours.shape != c_shape:
            raise ParameterError(f"cell_neighbours has shape {self.cell_neighbours.shape}, "
                                 f"cell_vertices {c_shape}: they must match")
        if self.vertices.shape[-1] != 2:
            raise ParameterError(f"vertices must have shape (V, 2), got {self.vertices.shape}")
        for name in ("cell_sides", "cell_alive"):
            if getattr(self, name).shape != c_shape[:-1]:
                raise ParameterError(f"{name} must have shape {c_shape[:-1]}, "
                                     f"got {getattr(self, name).shape}")
        for name in ("vertex_alive", "pinned"):
            if getattr(self, name).shape != self.vertices.shape[:-1]:
                raise ParameterError(f"{name} must have shape {self.vertices.shape[:-1]}, "
                                     f"got {getattr(self, name).shape}")

    @property
    def slots(self) -> tuple[int, int]:
        """(cell slots, vertex slots): the sizes of the cell and vertex axes."""
        return self.cell_alive.shape[0], self.vertices.shape[0]

    @property
    def k_max(self) -> int:
        """Ring capacity K_max (the most sides a cell can have)."""
        return self.cell_vertices.shape[-1]

    @property
    def edge_mask(self) -> Bool[Array, "C K"]:
        """(C, K) bool, which ring slots (and edge slots) are used."""
        return jnp.arange(self.k_max) < self.cell_sides[..., None]

    def minimum_image(self, d: Float[Array, "*N 2"]) -> Float[Array, "*N 2"]:
        """Difference vectors reduced to the minimum image along the periodic axes."""
        return jnp.stack([self.wrap(d[..., 0], 0), self.wrap(d[..., 1], 1)], axis=-1)

    def wrap(self, d: Float[Array, "*N"], axis: int) -> Float[Array, "*N"]:
        """Differences of one coordinate (``axis`` 0 = x, 1 = y, static) as minimum images."""
        # The axes are static, so a non-periodic axis costs nothing and carries no NaN gradient.
        if not self.periodic[axis]:
            return d
        return d - self.box[..., axis] * jnp.round(d / self.box[..., axis])


def ring_neighbours(ring: np.ndarray, sides: np.ndarray, n_vertices: int
                    ) -> tuple[np.ndarray, np.ndarray]:
    """The neighbours implied by vertex rings (host, numpy, vectorised).

    Returns ``(nbrs, twin)``, both (C, K): the cell holding the reverse of each directed edge
    (-1 if none, and for padding), and, for a directed edge also used by a cell of lower
    (cell, slot) index (overlapping or wrongly oriented cells), the first such cell (else -1).
    """
    k_max = ring.shape[1]
    k = np.arange(k_max)
    used = k < sides[:, None]
    u = ring.astype(np.int64)
    v = np.take_along_axis(u, np.where(k + 1 < sides[:, None], k + 1, 0), axis=1)
    key = np.where(used, u * n_vertices + v, -1).ravel()
    order = np.argsort(key, kind="stable")
    flat = key[order]
    starts = np.r_[True, flat[1:] != flat[:-1]]
    run_start = np.maximum.accumulate(np.where(starts, np.arange(flat.size), 0))
    twin = np.empty(flat.size, dtype=np.int64)
    twin[order] = np.where(~starts & (flat >= 0), order[run_start] // k_max, -1)
    reverse = np.where(used, v * n_vertices + u, -2).ravel()
    pos = np.clip(np.searchsorted(flat, reverse), 0, flat.size - 1)
    nbrs = np.where(flat[pos] == reverse, order[pos] // k_max, -1)
    return nbrs.reshape(ring.shape), twin.reshape(ring.shape)


def grow_mesh(mesh: Mesh, *, k_max: int | None = None, cells: int | None = None,
              vertices: int | None = None) -> Mesh:
    """A copy with larger capacities (host function): new slots are padding / dead.

    Used by the host drivers when a chunk reports an overflow flag; the chunk is then re-run.
    """
    k_new = mesh.k_max if k_max is None else k_max
    c_old, v_old = mesh.cell_sides.shape[0], mesh.vertices.shape[0]
    c_new = c_old if cells is None else cells
    v_new = v_old if vertices is None else vertices
    for name, new, old in (("k_max", k_new, mesh.k_max), ("cells", c_new, c_old),
                           ("vertices", v_new, v_old)):
        if new < old:
            raise ParameterError(f"{name} can only grow: {new} < current {old}")
    ring = np.asarray(mesh.cell_vertices)
    ring = np.concatenate([ring, np.repeat(ring[:, :1], k_new - mesh.k_max, axis=1)], axis=1)
    nbrs = np.pad(np.asarray(mesh.cell_neighbours), ((0, 0), (0, k_new - mesh.k_max)),
                  constant_values=-1)

    def pad(a, n, value=0):
        a = np.asarray(a)
        return jnp.asarray(np.pad(a, [(0, n - a.shape[0])] + [(0, 0)] * (a.ndim - 1),
                                  constant_values=value))

    return Mesh(vertices=pad(mesh.vertices, v_new),
                cell_vertices=pad(ring, c_new), cell_sides=pad(mesh.cell_sides, c_new),
                cell_neighbours=pad(nbrs, c_new, -1), cell_alive=pad(mesh.cell_alive, c_new),
                vertex_alive=pad(mesh.vertex_alive, v_new), pinned=pad(mesh.pinned, v_new),
                box=mesh.box, periodic=mesh.periodic)
