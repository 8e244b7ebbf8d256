"""Growth and division: the cut, the daughters, the topology, capacity overflow and growth."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxtissue.params import TissueParams
from jaxtissue.tissue import (cell_areas, cell_centroids, check_topology, from_polygons, grow_mesh,
                              stripe)
from jaxtissue.tissue.proliferation import (divide_cells, grow_reference_areas,
                                            proliferate)

DIVIDE = TissueParams(division=True)
MAX = 8
divide = jax.jit(divide_cells, static_argnums=3)


def elongated_cell(angle=0.3, offset=(0.3, 0.1)):
    """A hexagon 4 long and 1.6 wide, rotated by ``angle``: its long axis is at ``angle`` and
    its centroid at ``offset`` (both by symmetry, independent of the geometry code)."""
    rot = np.array([[np.cos(angle), -np.sin(angle)], [np.sin(angle), np.cos(angle)]])
    ring = np.array([[2, 0], [1, 0.8], [-1, 0.8], [-2, 0], [-1, -0.8], [1, -0.8]], float)
    return from_polygons(ring @ rot.T + np.asarray(offset), [list(range(6))],
                              cell_capacity=3, vertex_capacity=10)


def shoelace(p):
    x, y = p[:, 0], p[:, 1]
    return 0.5 * np.sum(x * np.roll(y, -1) - np.roll(x, -1) * y)


def ring_coords(mesh, c):
    ring = np.asarray(mesh.cell_vertices[c, :int(mesh.cell_sides[c])])
    return np.asarray(mesh.vertices, float)[ring]


def test_cut_through_centroid_perpendicular_to_long_axis():
    angle, offset = 0.3, np.array([0.3, 0.1])
    mesh = elongated_cell(angle, tuple(offset))
    params = DIVIDE.replace(division_area=4.0)  # the cell's area is 4.8
    s0 = jnp.full(3, 1.0)
    new, s0_new, rec = divide(mesh, s0, params, MAX)
    assert int(rec.count) == 1 and not bool(rec.overflow)
    assert rec.mother[0] == 0 and rec.daughter[0] == 1 and np.all(rec.mother[1:] == -1)
    check_topology(new)
    # The two new vertices (slots 6, 7) lie on the line through the centroid perpendicular
    # to the long axis (angle), on the two long sides of the cell.
    axis = np.array([np.cos(angle), np.sin(angle)])
    cut = np.asarray(new.vertices[6:8], float) - offset
    np.testing.assert_allclose(cut @ axis, 0.0, atol=1e-5)
    np.testing.assert_allclose(np.abs(cut @ np.array([-axis[1], axis[0]])), 0.8, atol=1e-5)
    # Daughters: simple CCW polygons of half the area each (the cell is symmetric), summing
    # to the mother's area, each with the reference area S0.
    a0 = shoelace(ring_coords(mesh, 0))
    a = [shoelace(ring_coords(new, c)) for c in (0, 1)]
    assert min(a) > 0
    np.testing.assert_allclose(a, [a0 / 2, a0 / 2], rtol=1e-5)
    np.testing.assert_allclose(s0_new[:2], params.S0, rtol=1e-6)
    assert float(s0_new[2]) == 1.0
    # The mother keeps the daughter on the positive side of the long axis.
    cm = np.asarray(cell_centroids(new), float)[:2] - offset
    assert cm[0] @ axis > 0 > cm[1] @ axis


def test_off_centre_cut_of_an_asymmetric_cell():
    """A cell whose cut through the centroid splits it into unequal parts, with areas that
    follow from the centroid's closed form."""
    # A 4 x 1 rectangle with a triangle (base 1, height 2) on its right, symmetric about y = 0:
    # the long axis is x; area 5, centroid x = (4 * 2 + 1 * 14/3) / 5.
    ring = np.array([[0, -0.5], [4, -0.5], [6, 0], [4, 0.5], [0, 0.5]], float)
    mesh = from_polygons(ring, [[0, 1, 2, 3, 4]], cell_capacity=2, vertex_capacity=7)
    area = 5.0
    xc = (4 * 2 + 14 / 3) / area
    new, _, rec = divide(mesh, jnp.ones(2), DIVIDE.replace(division_area=1.0), MAX)
    assert int(rec.count) == 1
    check_topology(new)
    a = sorted(shoelace(ring_coords(new, c)) for c in (0, 1))
    # Left part: rectangle [0, xc] x [0, 1]; right part: the rest.
    np.testing.assert_allclose(a, sorted([xc, area - xc]), rtol=1e-5)
    np.testing.assert_allclose(np.asarray(new.vertices[5:7, 0], float), xc, rtol=1e-5)


@pytest.mark.parametrize("boundary", ["pinned", "periodic", "free"])
def test_every_cell_of_a_stripe_divides_validly(boundary):
    mesh = stripe(4, 5, boundary, cell_capacity=40, vertex_capacity=120)
    areas = np.asarray(cell_areas(mesh), float)
    params = DIVIDE.replace(division_area=0.9 * areas[0])
    new, s0, rec = divide(mesh, jnp.full(40, 1.0), params, 20)
    assert int(rec.count) == 20 and not bool(rec.overflow)
    report = check_topology(new)  # rings, neighbour lists, V - E + F
    assert report.faces == 40
    new_areas = np.asarray(cell_areas(new), float)
    pairs = np.stack([rec.mother, rec.daughter], axis=1)
    np.testing.assert_array_equal(pairs[:, 0], np.arange(20))
    np.testing.assert_array_equal(np.sort(pairs[:, 1]), np.arange(20, 40))
    np.testing.assert_allclose(new_areas[pairs[:, 0]] + new_areas[pairs[:, 1]],
                               areas[pairs[:, 0]], rtol=1e-5)
    assert np.all(new_areas > 0)
    # A new vertex stays pinned iff it lies on an outer edge of the stripe: the zigzag edges
    # of the outer rows are the only edges with points within 0.5 of the stripe's top or bottom.
    y = np.asarray(mesh.vertices[:, 1], float)
    n_old = int(mesh.vertex_alive.sum())
    y_new = np.asarray(new.vertices[n_old:n_old + 40, 1], float)
    outer = (y_new < y.min() + 0.5) | (y_new > y.max() - 0.5)
    want = outer if boundary == "pinned" else np.zeros(40, bool)
    np.testing.assert_array_equal(np.asarray(new.pinned[n_old:n_old + 40]), want)
    np.testing.assert_array_equal(new.pinned[:n_old], mesh.pinned[:n_old])


def test_only_large_cells_divide_and_at_most_max_divisions():
    mesh = stripe(4, 5, "pinned", cell_capacity=40, vertex_capacity=120)
    area = float(cell_areas(mesh)[0])
    new, _, rec = divide(mesh, jnp.ones(40), DIVIDE.replace(division_area=area * 1.01), MAX)
    assert int(rec.count) == 0 and np.all(rec.mother == -1)
    np.testing.assert_array_equal(new.cell_vertices, mesh.cell_vertices)
    new, _, rec = divide(mesh, jnp.ones(40), DIVIDE.replace(division_area=area * 0.9), MAX)
    assert int(rec.count) == MAX and int(new.cell_alive.sum()) == 20 + MAX
    np.testing.assert_array_equal(rec.mother, np.arange(MAX))  # in slot order


def test_capacity_overflow_flags_and_growth_repeats_the_same_division():
    mesh = stripe(4, 5, "pinned")  # exact capacity: no free slot
    params = DIVIDE.replace(division_area=0.9 * float(cell_areas(mesh)[0]))
    s0 = jnp.ones(20)
    same, _, rec = divide(mesh, s0, params, MAX)
    assert bool(rec.overflow_cells) and bool(rec.overflow_vertices) and int(rec.count) == 0
    np.testing.assert_array_equal(same.cell_vertices, mesh.cell_vertices)
    big = grow_mesh(mesh, cells=20 + MAX, vertices=int(mesh.vertices.shape[0]) + 2 * MAX)
    new, _, rec = divide(big, jnp.ones(20 + MAX), params, MAX)
    assert int(rec.count) == MAX and not bool(rec.overflow)
    ref = stripe(4, 5, "pinned", cell_capacity=20 + MAX, vertex_capacity=big.vertices.shape[0])
    want, _, _ = divide(ref, jnp.ones(20 + MAX), params, MAX)
    for a, b in zip(jax.tree.leaves(new), jax.tree.leaves(want)):
        np.testing.assert_array_equal(a, b)
    # Ring capacity: a hexagon cut next to a 6-sided neighbour needs 7 slots.
    tight = stripe(4, 5, "pinned", k_max=6, cell_capacity=20 + MAX,
                   vertex_capacity=big.vertices.shape[0])
    _, _, rec = divide(tight, jnp.ones(20 + MAX), params, MAX)
    assert bool(rec.overflow_sides)


def test_growth_of_reference_areas_is_linear():
    mesh = stripe(4, 5, "pinned", cell_capacity=24)
    s0 = jnp.where(mesh.cell_alive, DIVIDE.S0, 0.0)
    step = jax.jit(grow_reference_areas)
    for _ in range(10):
        s0 = step(s0, mesh, DIVIDE)
    want = DIVIDE.S0 + 10 * DIVIDE.dt * DIVIDE.growth_rate
    np.testing.assert_allclose(s0[:20], want, rtol=1e-6)
    np.testing.assert_array_equal(s0[20:], 0.0)


def test_vmap_over_meshes_equals_separate_calls():
    # Sheared meshes, so that no cut passes through a vertex: there the side of a vertex on
    # the cut line is set by rounding, which differs between the batched and the single call.
    mesh = stripe(4, 5, "free", cell_capacity=26, vertex_capacity=90)
    params = DIVIDE.replace(division_area=1.2 * float(cell_areas(mesh)[0]))
    # (x, y) -> (a x + b y, c y): area scaled by a c, the x period by a.
    small = affine(mesh, 1.1, 0.2, 1.0)   # area x 1.1: no cell divides
    large = affine(mesh, 1.0, 0.35, 1.3)  # area x 1.3: every cell is a candidate
    batch = jax.tree.map(lambda a, b: jnp.stack([a, b]), small, large)
    s0 = jnp.ones((2, 26))
    out = jax.jit(jax.vmap(lambda m, s: proliferate(m, s, params, 4)))(batch, s0)
    single = jax.jit(proliferate, static_argnums=3)
    for k, m in enumerate((small, large)):
        want = single(m, s0[k], params, 4)
        for a, b in zip(jax.tree.leaves(want), jax.tree.leaves(out)):
            np.testing.assert_allclose(np.asarray(a, float), np.asarray(b[k], float), atol=1e-5)
    assert int(out[2].count[0]) == 0 and int(out[2].count[1]) == 4


def affine(mesh, a, b, c):
    import equinox as eqx

    v = mesh.vertices
    moved = jnp.stack([a * v[:, 0] + b * v[:, 1], c * v[:, 1]], axis=1)
    return eqx.tree_at(lambda m: (m.vertices, m.box), mesh,
                       (moved, mesh.box * jnp.array([a, c])))
