"""Short edges at the open boundary: the T1 without a fourth cell, the merge of the two
vertices of other boundary edges, and a free growing patch that stays valid."""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxtissue.params import TissueParams
from jaxtissue.tissue import check_topology, from_polygons, run_tissue, stripe, t1_pass

t1 = jax.jit(t1_pass)


def _squeeze(mesh, a, b, factor=0.05):
    pos = np.asarray(mesh.vertices).copy()
    mid = 0.5 * (pos[a] + pos[b])
    pos[a], pos[b] = mid + factor * (pos[a] - mid), mid + factor * (pos[b] - mid)
    return dataclasses.replace(mesh, vertices=jnp.asarray(pos, mesh.vertices.dtype)), mid


def _ring(mesh, c):
    return np.asarray(mesh.cell_vertices[c, :int(mesh.cell_sides[c])]).tolist()


def _cyclic_equal(x, y):
    return len(x) == len(y) and any(x[i:] + x[:i] == y for i in range(len(x)))


def test_boundary_t1_makes_the_two_side_cells_neighbours():
    # 3 x 2 unit squares; the bottom edge (1,0)-(2,0) of the middle cell 1 has each end shared
    # with one other cell (0 at (1,0), 2 at (2,0)): the T1 without Q. Cell 1 becomes a
    # triangle, cells 0 and 2 get 5 sides and a shared vertical edge below it.
    pos = [(i, j) for j in range(3) for i in range(4)]
    vid = lambda i, j: j * 4 + i  # noqa: E731
    cells = [[vid(i, j), vid(i + 1, j), vid(i + 1, j + 1), vid(i, j + 1)]
             for j in range(2) for i in range(3)]
    mesh = from_polygons(np.array(pos, float), cells)
    squeezed, mid = _squeeze(mesh, 1, 2)
    out = t1(squeezed, 0.1, 0.15)
    assert int(out.count) == 1 and int(out.merged) == 0
    new = out.mesh
    report = check_topology(new)
    assert report.vertices == 12 and report.edges == 17  # V and E unchanged
    np.testing.assert_array_equal(np.asarray(new.cell_sides[:3]), [5, 3, 5])
    assert 2 in np.asarray(new.cell_neighbours[0]).tolist()
    v = np.asarray(new.vertices, float)
    # The new edge is perpendicular to the old one, t1_new_length long, about its midpoint;
    # the end left in cell 1 moved into the tissue, the other out of it.
    np.testing.assert_allclose(v[1], mid + [0, 0.075], atol=1e-6)
    np.testing.assert_allclose(v[2], mid - [0, 0.075], atol=1e-6)
    assert _cyclic_equal(_ring(new, 1), [1, 6, 5])


def test_short_boundary_edge_of_a_free_stripe_is_merged():
    # Cell 2's boundary edge 7 -> 2: vertex 2 belongs to cell 2 only, so no T1 applies; the
    # two vertices merge at the midpoint (vertex 7 stays, 2 is freed) and cell 2 loses a side.
    mesh = stripe(4, 6, "free")
    ring = _ring(mesh, 2)
    squeezed, mid = _squeeze(mesh, 7, 2)
    out = t1(squeezed, 0.1, 0.15)
    assert int(out.merged) == 1 and int(out.count) == 0
    before, after = check_topology(mesh), check_topology(out.mesh)
    assert (after.vertices, after.edges, after.faces) == (before.vertices - 1,
                                                         before.edges - 1, before.faces)
    assert _cyclic_equal(_ring(out.mesh, 2), [v for v in ring if v != 2])
    assert not bool(out.mesh.vertex_alive[2])
    np.testing.assert_allclose(np.asarray(out.mesh.vertices[7], float), mid, atol=1e-6)
    for c in range(24):
        if c != 2:
            assert _ring(out.mesh, c) == _ring(mesh, c)


def test_short_edge_with_one_end_on_the_boundary_is_merged():
    # Edge 13 -> 7 between cells 1 and 2, vertex 7 on the boundary: both cells lose a side,
    # and cell 7, which held 13, holds 7 instead.
    mesh = stripe(4, 6, "free")
    squeezed, _ = _squeeze(mesh, 13, 7)
    out = t1(squeezed, 0.1, 0.15)
    assert int(out.merged) == 1 and int(out.count) == 0
    check_topology(out.mesh)
    merged_into, gone = (7, 13) if bool(out.mesh.vertex_alive[7]) else (13, 7)
    sides = np.asarray(out.mesh.cell_sides)
    assert sides[1] == sides[2] == 5 and sides[7] == 6
    for c in (1, 2, 7):
        old = _ring(mesh, c)
        new = _ring(out.mesh, c)
        want = ([v for v in old if v != gone] if c in (1, 2)
                else [merged_into if v == gone else v for v in old])
        assert _cyclic_equal(new, want), (c, new, want)


def _free_growing_patch(n_steps):
    p = TissueParams(division=True, boundary="free", kappa=0.05)
    mesh = stripe(8, 12, "free", cell_capacity=192, vertex_capacity=232 + 384)
    return run_tissue(mesh, p, jax.random.key(0), t1=n_steps * p.dt,
                      save_every=100 * p.dt)  # checked every chunk


def test_free_growing_patch_stays_valid():
    run = _free_growing_patch(3000)
    assert run.topology["cells"][-1] > 96
    assert run.topology["edge_merges"][-1] > 0


@pytest.mark.slow
def test_free_growing_patch_stays_valid_for_ten_thousand_steps():
    run = _free_growing_patch(10_000)
    assert run.topology["cells"][-1] > 2 * 96
