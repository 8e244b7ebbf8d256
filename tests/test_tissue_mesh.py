"""The mesh arrays, the stripe generator and the geometry functions against closed forms."""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxtissue import ParameterError, TissueParams, hex_centres, hex_neighbours
from jaxtissue.tissue import (areas_and_perimeters, cell_areas, cell_centroids, cell_perimeters,
                              cell_polygons, cell_shape, check_topology, edge_lengths, edge_vectors,
                              from_polygons, grow_mesh, neighbour_table, self_intersecting, stripe,
                              validate_mesh)

S0 = 3 * np.sqrt(3) / 2


def _nb_sets(nb):
    idx, w = np.asarray(nb.idx), np.asarray(nb.weight)
    return [set(idx[i][w[i] > 0].tolist()) for i in range(idx.shape[0])]


@pytest.mark.parametrize("rows,cols,boundary", [(24, 65, "pinned"), (5, 7, "free"),
                                                (6, 5, "periodic")])
def test_stripe_neighbours_equal_the_lattice_table(rows, cols, boundary):
    mesh = stripe(rows, cols, boundary)
    got = neighbour_table(mesh)
    want = hex_neighbours(rows, cols, periodic_rows=(boundary == "periodic"))
    assert _nb_sets(got) == _nb_sets(want)
    w = np.asarray(got.weight)
    np.testing.assert_allclose(w[w > 0], 1.0, rtol=1e-5)  # unit hexagons: every L_ij = 1
    idx = np.asarray(got.idx)
    assert np.all(idx[w == 0] == np.nonzero(w == 0)[0])  # padding points to the cell itself


@pytest.mark.parametrize("boundary", ["pinned", "free", "periodic"])
def test_stripe_geometry_and_counts(boundary):
    rows, cols = 6, 7
    mesh = stripe(rows, cols, boundary)
    report = check_topology(mesh)
    assert report.faces == rows * cols and report.sides == {6: rows * cols} and report.euler == 0
    # Vertices: 2 per cell on a torus, plus one extra row of 2*cols on a cylinder.
    assert report.vertices == 2 * rows * cols + (0 if boundary == "periodic" else 2 * cols)
    np.testing.assert_allclose(cell_areas(mesh), S0, rtol=1e-5)
    np.testing.assert_allclose(cell_perimeters(mesh), 6.0, rtol=1e-5)
    d = np.asarray(cell_centroids(mesh)) - hex_centres(rows, cols)
    d -= np.asarray(mesh.box) * np.round(d / np.asarray(mesh.box)) * np.asarray(mesh.periodic)
    np.testing.assert_allclose(d, 0.0, atol=1e-5)
    y = np.asarray(mesh.vertices)[:, 1]
    on_long_edges = (y < 0) | (y > 1.5 * (rows - 1))
    expected_pins = on_long_edges if boundary == "pinned" else np.zeros_like(on_long_edges)
    np.testing.assert_array_equal(mesh.pinned, expected_pins)
    assert np.asarray(mesh.pinned).sum() == (4 * cols if boundary == "pinned" else 0)


def test_default_stripe_is_the_papers():
    mesh = stripe()
    assert int(mesh.cell_alive.sum()) == 1560 and mesh.periodic == (True, False)
    np.testing.assert_allclose(mesh.box, [np.sqrt(3) * 65, 36.0], rtol=1e-6)


def _patch(points, cells, **kw):
    return from_polygons(np.asarray(points, float), cells, **kw)


def test_geometry_closed_forms_rectangle_and_triangle():
    a, b, phi = 3.0, 1.0, 0.4
    rot = np.array([[np.cos(phi), -np.sin(phi)], [np.sin(phi), np.cos(phi)]])
    rect = np.array([[0, 0], [a, 0], [a, b], [0, b]]) @ rot.T + [5.0, -2.0]
    tri = np.array([[10, 0], [13, 0], [10, 4]], float)
    mesh = _patch(np.vstack([rect, tri]), [[0, 1, 2, 3], [4, 5, 6]], cell_capacity=3)
    np.testing.assert_allclose(cell_areas(mesh), [a * b, 6.0, 0.0], rtol=1e-6, atol=1e-6)
    np.testing.assert_allclose(cell_perimeters(mesh), [2 * (a + b), 12.0, 0.0], rtol=1e-6)
    np.testing.assert_allclose(cell_centroids(mesh)[:2],
                               [rot @ [a / 2, b / 2] + [5, -2], [11, 4 / 3]], rtol=1e-6)
    shape = cell_shape(mesh)
    axis = np.asarray(shape.long_axis[0])
    assert abs(abs(axis @ rot[:, 0]) - 1) < 1e-5  # along the side of length a
    np.testing.assert_allclose(shape.aspect[0], a / b, rtol=1e-5)
    np.testing.assert_allclose(edge_lengths(mesh)[1, :3], [3.0, 5.0, 4.0], rtol=1e-6)
    np.testing.assert_allclose(cell_shape(stripe(3, 4)).aspect, 1.0, atol=1e-3)


def test_geometry_is_invariant_under_periodic_translation():
    mesh = stripe(6, 5, "periodic")
    rng = np.random.default_rng(0)
    pos = np.asarray(mesh.vertices) + rng.normal(0, 0.1, mesh.vertices.shape)
    mesh = dataclasses.replace(mesh, vertices=jnp.asarray(pos))
    box = np.asarray(mesh.box)
    moved = (pos + [0.37 * box[0], 0.61 * box[1]]) % box  # cells now straddle the box edges
    shifted = dataclasses.replace(mesh, vertices=jnp.asarray(moved))
    for f in (cell_areas, cell_perimeters, edge_lengths):
        np.testing.assert_allclose(f(shifted), f(mesh), rtol=1e-5, atol=1e-5)
    d = np.asarray(cell_centroids(shifted)) - np.asarray(cell_centroids(mesh))
    d -= [0.37 * box[0], 0.61 * box[1]]
    np.testing.assert_allclose(d - box * np.round(d / box), 0, atol=1e-4)


def _jiggled(mesh, seed, scale=0.1):
    pos = np.asarray(mesh.vertices) + np.random.default_rng(seed).normal(0, scale,
                                                                          mesh.vertices.shape)
    return dataclasses.replace(mesh, vertices=jnp.asarray(pos, mesh.vertices.dtype))


def test_jit_vmap_grad_of_geometry():
    base = stripe(4, 5)
    m1, m2 = _jiggled(base, 1), _jiggled(base, 2)
    batch = jax.tree.map(lambda a, b: jnp.stack([a, b]), m1, m2)
    for f in (cell_areas, cell_perimeters, cell_centroids, edge_lengths, edge_vectors,
              cell_polygons, self_intersecting, lambda m: cell_shape(m).aspect,
              lambda m: cell_shape(m).long_axis, lambda m: areas_and_perimeters(m)[0],
              lambda m: areas_and_perimeters(m)[1]):
        np.testing.assert_allclose(jax.jit(f)(m1), f(m1), rtol=1e-5, atol=1e-5)
        out = jax.vmap(f)(batch)
        np.testing.assert_allclose(out[1], f(m2), rtol=1e-5, atol=1e-5)
    # The energy's one-gather helper agrees with the two separate functions.
    area, perimeter = areas_and_perimeters(m1)
    np.testing.assert_allclose(area, cell_areas(m1), rtol=1e-6)
    np.testing.assert_allclose(perimeter, cell_perimeters(m1), rtol=1e-6)
    nb = jax.jit(neighbour_table)(m1)
    np.testing.assert_allclose(nb.weight, neighbour_table(m1).weight, rtol=1e-6)
    with jax.enable_x64(True):
        m = _jiggled(stripe(4, 5, "periodic"), 3)
        m = dataclasses.replace(m, vertices=jnp.asarray(m.vertices, jnp.float64))
        weights = jnp.linspace(0.5, 1.5, m.cell_sides.shape[0])

        @jax.jit
        def objective(v):
            mm = dataclasses.replace(m, vertices=v)
            area, perimeter = areas_and_perimeters(mm)  # padding edges: finite gradients
            return jnp.sum(weights * (cell_areas(mm) ** 2 + cell_perimeters(mm)
                                      + 0.3 * area * perimeter ** 2))

        g = np.asarray(jax.grad(objective)(m.vertices))
        h = 1e-6
        for i, j in [(0, 0), (7, 1), (30, 0), (39, 1)]:
            e = np.zeros(m.vertices.shape)
            e[i, j] = h
            fd = (objective(m.vertices + e) - objective(m.vertices - e)) / (2 * h)
            np.testing.assert_allclose(g[i, j], fd, rtol=1e-6, atol=1e-8)


def test_shared_edge_lengths_agree_from_both_sides():
    mesh = _jiggled(stripe(5, 6), 4)
    nb = neighbour_table(mesh)
    idx, w = np.asarray(nb.idx), np.asarray(nb.weight)
    pos, ring = np.asarray(mesh.vertices), np.asarray(mesh.cell_vertices)
    for i in range(idx.shape[0]):
        for k in range(6):
            if w[i, k] == 0:
                continue
            j = idx[i, k]
            back = [w[j, m] for m in range(6) if idx[j, m] == i and w[j, m] > 0]
            assert len(back) == 1 and np.isclose(back[0], w[i, k], rtol=1e-5)
            a, b = pos[ring[i, k]], pos[ring[i, (k + 1) % 6]]
            d = b - a
            d[0] -= mesh.box[0] * np.round(d[0] / mesh.box[0])
            assert np.isclose(np.hypot(*d), w[i, k], rtol=1e-5)


def test_grow_mesh_keeps_geometry_and_topology():
    mesh = _jiggled(stripe(4, 5), 5)
    big = grow_mesh(mesh, k_max=12, cells=30, vertices=70)
    assert big.cell_vertices.shape == (30, 12) and big.vertices.shape == (70, 2)
    check_topology(big)
    np.testing.assert_allclose(cell_areas(big)[:20], cell_areas(mesh), rtol=1e-6)
    np.testing.assert_allclose(cell_areas(big)[20:], 0.0)
    with pytest.raises(ParameterError, match="k_max can only grow"):
        grow_mesh(mesh, k_max=6)


# A 2 x 1 patch of unit squares and variants of it for the bad-input tests.
SQUARES = [[0, 0], [1, 0], [2, 0], [0, 1], [1, 1], [2, 1]]


@pytest.mark.parametrize("points,cells,match", [
    (SQUARES, [[0, 1, 4, 3], [1, 2, 5, 4]], None),
    (SQUARES, [[0, 1, 4, 3], [1, 4, 5, 2]], "cell 1 has non-positive area"),  # clockwise
    (SQUARES, [[0, 1, 4, 3], [1, 2, 5, 9]], "cell 1: vertex index 9 out of range"),
    (SQUARES, [[0, 1, 4, 3], [1, 2, 4, 5]], "cell 1 is self-intersecting"),  # a bow tie
    (SQUARES, [[0, 1, 4, 3], [1, 2, 5, 5]], "cell 1 is not a simple closed polygon"),
    (SQUARES, [[0, 1, 4, 3], [1, 2]], "cell 1 must have 3..k_max"),
    (SQUARES, [[0, 1, 4, 3], [0, 1, 4, 3]], "same orientation"),  # overlapping cells
])
def test_bad_polygons_are_rejected_naming_the_cell(points, cells, match):
    if match is None:
        assert check_topology(_patch(points, cells)).euler == 1
    else:
        with pytest.raises(ParameterError, match=match):
            _patch(points, cells)


def test_bad_raw_arrays_are_rejected_naming_the_cell():
    good = _patch(SQUARES, [[0, 1, 4, 3], [1, 2, 5, 4]], k_max=6)
    ring = np.asarray(good.cell_vertices).copy()
    ring[1, 5] = 2  # a padding slot that does not return to the first vertex: not closed
    with pytest.raises(ParameterError, match="cell 1: ring is not closed"):
        validate_mesh(dataclasses.replace(good, cell_vertices=jnp.asarray(ring)))
    nbrs = np.asarray(good.cell_neighbours).copy()
    nbrs[0, 1] = -1  # forget the shared edge on one side only
    with pytest.raises(ParameterError, match="cell 0: neighbour of edge slot 1 is -1"):
        validate_mesh(dataclasses.replace(good, cell_neighbours=jnp.asarray(nbrs)))
    with pytest.raises(ParameterError, match="cell_neighbours has shape"):
        dataclasses.replace(good, cell_neighbours=good.cell_neighbours[:, :3])


@pytest.mark.parametrize("name", ["kappa", "eta", "S0"])
@pytest.mark.parametrize("value", [0.0, -1.0])
def test_tissue_params_reject_non_positive(name, value):
    with pytest.raises(ParameterError, match=f"{name} must be > 0, got {value}"):
        TissueParams(**{name: value})


def test_tissue_params_defaults_and_other_checks():
    p = TissueParams()
    assert (p.kappa, p.eta, p.F0, p.noise, p.dt) == (1.0, 1.0, 0.02, 0.01, 0.05)
    np.testing.assert_allclose([p.S0, p.growth_rate, p.division_area],
                               [S0, 0.02 * S0, 2 * S0])
    assert p.boundary == "pinned" and p.division is False
    with pytest.raises(ParameterError, match="t1_new_length must be > t1_threshold"):
        p.replace(t1_new_length=0.05)
    with pytest.raises(ParameterError, match="boundary must be one of"):
        p.replace(boundary="open")
    with pytest.raises(ParameterError, match="noise must be >= 0"):
        p.replace(noise=-0.1)
    with pytest.raises(ParameterError, match="unknown parameter 'kapa'"):
        p.replace(kapa=2)
    with pytest.raises(ParameterError, match="boundary must be one of"):
        stripe(4, 5, "open")
