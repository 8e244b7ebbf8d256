"""T1 intercalation: hand-built swaps, conflicts, capacity, and topology after noisy runs."""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxtissue import CapacityError, TissueParams
from jaxtissue.tissue import (check_topology, edge_lengths, grow_mesh, neighbour_table,
                              run_tissue, shared_edge_slots, stripe, t1_pass)

t1 = jax.jit(t1_pass)


def _squeeze(mesh, edges, factor=0.05):
    """Shrink edges (cell, slot) about their midpoints by ``factor``."""
    pos = np.asarray(mesh.vertices).copy()
    ring = np.asarray(mesh.cell_vertices)
    for c, k in edges:
        a, b = ring[c, k], ring[c, (k + 1) % int(mesh.cell_sides[c])]
        mid = 0.5 * (pos[a] + pos[b])
        pos[a], pos[b] = mid + factor * (pos[a] - mid), mid + factor * (pos[b] - mid)
    return dataclasses.replace(mesh, vertices=jnp.asarray(pos, mesh.vertices.dtype))


def _cells_around(mesh, c, k):
    nb = np.asarray(mesh.cell_neighbours)
    n = int(mesh.cell_sides[c])
    return c, nb[c, k], nb[c, (k - 1) % n], nb[c, (k + 1) % n]  # P, Q, R, S


def _nbr_sets(mesh):
    nb = neighbour_table(mesh)
    idx, w = np.asarray(nb.idx), np.asarray(nb.weight)
    return [set(idx[i][w[i] > 0].tolist()) for i in range(idx.shape[0])]


def test_one_forced_t1_on_a_patch():
    mesh = stripe(4, 5, "pinned")
    c, k = 6, 0
    p_, q_, r_, s_ = _cells_around(mesh, c, k)
    ring = np.asarray(mesh.cell_vertices)
    a, b = ring[c, k], ring[c, k + 1]
    old = np.asarray(mesh.vertices)
    squeezed = _squeeze(mesh, [(c, k)])
    out = t1(squeezed, 0.1, 0.15)
    assert int(out.count) == 1 and int(out.overflow) == -1
    report = check_topology(out.mesh)
    assert report.sides == {5: 2, 6: 16, 7: 2}
    sides = np.asarray(out.mesh.cell_sides)
    np.testing.assert_array_equal(sides[[p_, q_, r_, s_]], [5, 5, 7, 7])
    new = np.asarray(out.mesh.vertices)
    d_old, d_new = old[b] - old[a], new[b] - new[a]
    np.testing.assert_allclose(np.linalg.norm(d_new), 0.15, rtol=1e-5)
    np.testing.assert_allclose(d_new @ d_old, 0.0, atol=1e-6)  # perpendicular
    np.testing.assert_allclose(0.5 * (new[a] + new[b]), 0.5 * (old[a] + old[b]), atol=1e-6)
    # a moved into P (to the left of the old edge a -> b, P's interior side).
    to_a = new[a] - 0.5 * (old[a] + old[b])
    assert d_old[0] * to_a[1] - d_old[1] * to_a[0] > 0
    before, after = _nbr_sets(squeezed), _nbr_sets(out.mesh)
    assert q_ in before[p_] and q_ not in after[p_] and p_ not in after[q_]
    assert s_ not in before[r_] and s_ in after[r_] and r_ in after[s_]
    changed = [i for i in range(len(before)) if before[i] != after[i]]
    assert sorted(changed) == sorted([p_, q_, r_, s_])
    w = np.asarray(edge_lengths(out.mesh))
    slot = list(np.asarray(out.mesh.cell_neighbours)[r_]).index(s_)
    np.testing.assert_allclose(w[r_, slot], 0.15, rtol=1e-5)  # L_RS is the new edge


def _assert_shared_edge_slots(mesh):
    ring, nbrs = np.asarray(mesh.cell_vertices), np.asarray(mesh.cell_neighbours)
    sides = np.asarray(mesh.cell_sides)
    slots = np.asarray(jax.jit(shared_edge_slots)(mesh))
    for c in range(ring.shape[0]):
        for k in range(sides[c]):
            n, j = nbrs[c, k], slots[c, k]
            if n < 0:
                assert j == -1
                continue
            assert nbrs[n, j] == c
            assert (ring[n, j], ring[n, (j + 1) % sides[n]]) == (ring[c, (k + 1) % sides[c]],
                                                                 ring[c, k])


def test_shared_edge_slots_before_and_after_a_t1():
    mesh = _squeeze(stripe(4, 5, "pinned"), [(6, 0)])
    _assert_shared_edge_slots(mesh)
    _assert_shared_edge_slots(t1(mesh, 0.1, 0.15).mesh)


def test_no_t1_on_long_edges_or_at_the_pinned_boundary():
    mesh = stripe(4, 5, "pinned")
    out = t1(mesh, 0.1, 0.15)
    assert int(out.count) == 0
    np.testing.assert_array_equal(out.mesh.cell_vertices, mesh.cell_vertices)
    ring, pin = np.asarray(mesh.cell_vertices), np.asarray(mesh.pinned)
    k = next(k for k in range(6) if pin[ring[1, k]] != pin[ring[1, (k + 1) % 6]])
    assert int(t1(_squeeze(mesh, [(1, k)]), 0.1, 0.15).count) == 0


def test_conflicting_t1s_one_per_cell_per_pass_smallest_index_first():
    mesh = stripe(6, 6, "periodic")
    # Cell 14 owns (has the lower index across) its edges 1 and 5: both are candidates of
    # cell 14, with keys 14 K + 1 < 14 K + 5; the edge of cell 27 is far from both.
    squeezed = _squeeze(mesh, [(14, 1), (14, 5), (27, 1)])
    first = t1(squeezed, 0.1, 0.15)
    assert int(first.count) == 2
    check_topology(first.mesh)
    sides = np.asarray(first.mesh.cell_sides)
    assert np.count_nonzero(sides != 6) == 8  # two disjoint sets of four cells
    p_, q_, r_, s_ = _cells_around(mesh, 14, 1)  # the winner at cell 14
    np.testing.assert_array_equal(sides[[p_, q_, r_, s_]], [5, 5, 7, 7])
    second = t1(first.mesh, 0.1, 0.15)
    assert int(second.count) == 1  # the waiting edge of cell 14 flips in the next pass
    check_topology(second.mesh)
    assert int(t1(second.mesh, 0.1, 0.15).count) == 0


def test_t1_under_jit_and_vmap():
    mesh = stripe(4, 5, "pinned")
    forced = _squeeze(mesh, [(6, 0)])
    batch = jax.tree.map(lambda x, y: jnp.stack([x, y]), forced, mesh)
    out = jax.vmap(t1_pass, in_axes=(0, None, None))(batch, 0.1, 0.15)
    np.testing.assert_array_equal(out.count, [1, 0])
    single = t1(forced, 0.1, 0.15).mesh
    np.testing.assert_array_equal(out.mesh.cell_vertices[0], single.cell_vertices)
    np.testing.assert_array_equal(out.mesh.cell_vertices[1], mesh.cell_vertices)


def test_side_count_overflow_is_flagged_then_grown_or_raised():
    mesh = _squeeze(stripe(4, 5, "pinned", k_max=6), [(6, 0)])
    p_, q_, r_, s_ = _cells_around(mesh, 6, 0)
    out = t1(mesh, 0.1, 0.15)
    assert int(out.count) == 0 and int(out.overflow) in (r_, s_)
    np.testing.assert_array_equal(out.mesh.cell_vertices, mesh.cell_vertices)
    frozen = TissueParams(noise=0.0, F0=1e9)  # nothing moves: the T1 is the only change
    with pytest.raises(CapacityError,
                       match=rf"cell {int(out.overflow)}: the k_max buffer is full \(capacity 6"):
        run_tissue(mesh, frozen, jax.random.key(0), t1=3 * frozen.dt, grow=False)
    grown = run_tissue(mesh, frozen, jax.random.key(0), t1=3 * frozen.dt)
    assert grown.state.mesh.k_max == 8 and grown.t1_per_step.tolist() == [1, 0, 0]
    direct = run_tissue(grow_mesh(mesh, k_max=8), frozen, jax.random.key(0), t1=3 * frozen.dt)
    np.testing.assert_array_equal(grown.state.mesh.cell_vertices, direct.state.mesh.cell_vertices)
    check_topology(grown.state.mesh)


# A soft tissue (small kappa) with strong noise, a small dt and a raised T1 threshold: many
# T1s while the cells stay simple (this seed and length keep every cell valid).
NOISY = dict(kappa=0.002, noise=0.5, dt=0.02, t1_threshold=0.3, t1_new_length=0.45)


def _noisy_run(boundary, n_steps, seed):
    mesh = stripe(6, 6, boundary)
    p = TissueParams(boundary=boundary, **NOISY)
    reports = []
    res = run_tissue(mesh, p, jax.random.key(seed), t1=n_steps * p.dt, save_every=500 * p.dt,
                     on_chunk=lambda state: reports.append(check_topology(state.mesh)))
    assert len(reports) == n_steps // 500
    return res, reports


@pytest.mark.parametrize("boundary", ["periodic", "pinned"])
def test_topology_stays_valid_in_a_long_noisy_run(boundary):
    res, reports = _noisy_run(boundary, 2000, 0)
    assert res.t1_per_step.sum() >= 20
    assert all(r.faces == 36 and r.euler == 0 for r in reports)
    assert any(set(r.sides) != {6} for r in reports)  # T1s changed the side counts


@pytest.mark.slow
@pytest.mark.parametrize("boundary", ["periodic", "pinned", "free"])
def test_topology_stays_valid_in_a_longer_noisy_run(boundary):
    res, reports = _noisy_run(boundary, 4000, 0)
    assert res.t1_per_step.sum() >= 50
