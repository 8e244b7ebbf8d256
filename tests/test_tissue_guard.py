"""The step guard (strong noise keeps every cell valid; at the default noise it changes
nothing) and the run's check of the mesh (a broken tissue stops with a TissueError)."""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxtissue.cli import main
from jaxtissue.errors import ParameterError, TissueError
from jaxtissue.params import TissueParams
from jaxtissue.tissue import (check_topology, from_polygons, guard_displacements, invalid_cells,
                              init_state, run_chunk, run_tissue, shortest_incident_edges,
                              stripe)
from jaxtissue.tissue.mechanics import _exact_guard, _surely_harmless


def test_guard_shortens_long_moves_and_unfolds_an_inverting_step():
    # A unit square and a thin rectangle (0.2 high) on top of it.
    pos = np.array([[0, 0], [1, 0], [1, 1], [0, 1], [1, 1.2], [0, 1.2]], float)
    mesh = from_polygons(pos, [[0, 1, 2, 3], [3, 2, 4, 5]])
    np.testing.assert_allclose(shortest_incident_edges(mesh), [1, 1, 0.2, 0.2, 0.2, 0.2],
                               rtol=1e-6)
    # Vertex 0 moves 0.3 (capped to 0.25 * 1); vertex 4 moves 0.1 down (0.05 allowed).
    d = jnp.zeros((6, 2)).at[0].set([0.3, 0.0]).at[4].set([0.0, -0.1])
    moved, count = guard_displacements(mesh, d, 0.25)
    step = np.asarray(moved.vertices - mesh.vertices)
    np.testing.assert_allclose(step[0], [0.25, 0.0], rtol=1e-6)
    np.testing.assert_allclose(step[4], [0.0, -0.05], rtol=1e-6)
    assert int(count) == 2
    # Moves within the limit are applied exactly, bit for bit.
    small = jnp.zeros((6, 2)).at[1].set([0.01, 0.02])
    moved, count = guard_displacements(mesh, small, 0.25)
    np.testing.assert_array_equal(moved.vertices, mesh.vertices + small)
    assert int(count) == 0
    # A move within the limit that still folds a cell: vertex 5 of a flat sliver (height 0.02
    # against edges of 1) crossing the opposite edge. The guard halves it until the cell is
    # valid.
    flat = np.array([[0, 0], [1, 0], [0.5, 0.02]], float)
    tri = from_polygons(flat, [[0, 1, 2]])
    down = jnp.zeros((3, 2)).at[2].set([0.0, -0.03])
    assert bool(invalid_cells(dataclasses.replace(tri, vertices=tri.vertices + down))[0])
    moved, count = guard_displacements(tri, down, 0.25)
    check_topology(moved)
    assert int(count) == 1
    assert -0.03 < float(moved.vertices[2, 1] - 0.02) < 0  # it moved down, less far


def _valid_jittered_patch(seed, jitter):
    mesh = stripe(6, 8, "free")
    rng = np.random.default_rng(seed)
    while True:
        pos = np.asarray(mesh.vertices) + jitter * rng.standard_normal(mesh.vertices.shape)
        moved = dataclasses.replace(mesh, vertices=jnp.asarray(pos, mesh.vertices.dtype))
        if not bool(jnp.any(invalid_cells(moved))):
            return moved


def test_the_cheap_test_never_skips_a_step_the_exact_guard_would_change():
    # The guard skips its exact part (cap + halving) when a per-cell test says it has nothing
    # to do. Reference: the exact part itself, and the validity of vertices + d. Patches with
    # concave cells, moves from far below to far above the cell sizes, and a cap below the
    # clearance bound (limit 0.1) cover every outcome; the patch with concave cells is always
    # left to the exact guard.
    harmless = jax.jit(jax.vmap(_surely_harmless, in_axes=(None, 0, None)))
    exact = jax.jit(jax.vmap(_exact_guard, in_axes=(None, 0, 0, None)))
    guard = jax.jit(jax.vmap(guard_displacements, in_axes=(None, 0, None)))
    skipped = 0
    for seed, (jitter, limit) in enumerate([(0.05, 0.25), (0.05, 0.1), (0.3, 0.25)]):
        mesh = _valid_jittered_patch(seed, jitter)
        rng = np.random.default_rng(100 + seed)
        scales = np.repeat(np.geomspace(1e-3, 1.0, 16), 4)
        d = scales[:, None, None] * rng.standard_normal((len(scales), *mesh.vertices.shape))
        d = jnp.asarray(d, mesh.vertices.dtype)
        size2 = jnp.sum(d * d, axis=-1)
        ok = np.asarray(harmless(mesh, size2, limit))
        ref, ref_count = exact(mesh, d, jnp.sqrt(size2), limit)
        plain = mesh.vertices + d
        broken = jax.vmap(lambda v: invalid_cells(dataclasses.replace(mesh, vertices=v)))(plain)
        assert not np.any(np.asarray(ref_count)[ok])
        assert not np.any(np.asarray(broken)[ok])
        np.testing.assert_array_equal(np.asarray(ref.vertices)[ok], np.asarray(plain)[ok])
        got, count = guard(mesh, d, limit)
        np.testing.assert_array_equal(got.vertices, ref.vertices)
        np.testing.assert_array_equal(count, ref_count)
        skipped += int(ok.sum())
        assert not ok.all()
    assert skipped > 0


@pytest.mark.parametrize("shape", ["sliver", "chevron"])
def test_the_cheap_test_sees_moves_that_fold_a_thin_or_concave_cell(shape):
    # sliver: a triangle 0.02 high on a base of 1; its apex moving down 0.03 (within the cap,
    # 0.25 x its shortest edge) crosses the base. chevron: a concave quadrilateral whose notch
    # vertex, 0.2 below the roof, crosses it moving up 0.3 (cap 0.32); being concave, it is
    # always left to the exact guard.
    if shape == "sliver":
        pos, ring, v, far = [[0, 0], [1, 0], [0.5, 0.02]], [[0, 1, 2]], 2, [0.0, -0.03]
    else:
        pos, ring, v, far = [[0, 0], [1, 0.8], [2, 0], [1, 1]], [[0, 1, 2, 3]], 1, [0.0, 0.3]
    cell = from_polygons(np.asarray(pos, float), ring)
    for move, breaks in ((far, True), ([0.0, 0.001], False)):
        d = jnp.zeros_like(cell.vertices).at[v].set(jnp.asarray(move, cell.vertices.dtype))
        moved = dataclasses.replace(cell, vertices=cell.vertices + d)
        assert bool(invalid_cells(moved)[0]) == breaks
        harmless = bool(_surely_harmless(cell, jnp.sum(d * d, axis=-1), 0.25))
        assert harmless == (shape == "sliver" and not breaks)
        got, count = guard_displacements(cell, d, 0.25)
        check_topology(got)
        assert int(count) == int(breaks)


def test_guard_never_acts_at_the_default_noise():
    # The default stripe and parameters: the same run bit for bit with the guard on and off.
    mesh = stripe()
    p = TissueParams()
    key = jax.random.key(7)
    on, rec = run_chunk(init_state(mesh, p), p, key, 200)
    off, rec_off = run_chunk(init_state(mesh, p), p.replace(step_guard=False), key, 200)
    assert int(rec.guarded.sum()) == 0 and int(rec_off.guarded.sum()) == 0
    np.testing.assert_array_equal(on.mesh.vertices, off.mesh.vertices)


def _strong_noise_run(noise, n_steps, chunk):
    mesh = stripe()
    p = TissueParams(noise=noise)
    bad = []
    run = run_tissue(mesh, p, jax.random.key(11), t1=n_steps * p.dt, save_every=chunk * p.dt,
                     on_chunk=lambda s: bad.append(int(invalid_cells(s.mesh).sum())))
    return run, bad


def test_strong_noise_keeps_every_cell_valid():
    # noise 3 at kappa = 1: the unguarded step breaks a cell within a few steps (below); with
    # the guard the mesh passes check_topology after every chunk (run_tissue's check) and no
    # cell is ever inverted or non-simple.
    run, bad = _strong_noise_run(3.0, 600, 50)
    assert bad == [0] * 12
    guarded = run.topology["guarded"]
    assert guarded[0] == 0 and np.all(np.diff(guarded) > 0)  # it acted in every chunk
    assert guarded[-1] == int(run.state.guarded)


@pytest.mark.slow
@pytest.mark.parametrize("noise", [1.0, 2.0, 3.0])
def test_strong_noise_long_runs_keep_every_cell_valid(noise):
    run, bad = _strong_noise_run(noise, 10_000, 500)
    assert bad == [0] * 20
    assert run.topology["guarded"][-1] > 0


def test_a_broken_tissue_stops_the_run_at_the_step_that_broke_it():
    p = TissueParams(noise=3.0, step_guard=False)
    mesh, key = stripe(), jax.random.key(0)
    with pytest.raises(TissueError, match=r"broke in step \d+ .*cell \d+") as err:
        run_tissue(mesh, p, key, t1=200 * p.dt, save_every=50 * p.dt)
    step = err.value.step
    assert 0 <= step < 50
    # The step named is the first one after which the mesh is invalid (same key, same run).
    if step > 0:
        check_topology(run_tissue(mesh, p, key, t1=step * p.dt, save_every=50 * p.dt).state.mesh)
    broken = run_tissue(mesh, p, key, t1=(step + 1) * p.dt, save_every=50 * p.dt,
                        check=False).state.mesh
    with pytest.raises(ParameterError, match="cell"):
        check_topology(broken)
    np.testing.assert_allclose(err.value.t, (step + 1) * p.dt)


def test_tissue_command_reports_a_broken_tissue(tmp_path, capsys):
    argv = ["tissue", "--t1", "2", "--rows", "8", "--cols", "12", "--frames", "2",
            "--set", "noise=3", "--set", "step_guard=false", "--out", str(tmp_path)]
    assert main(argv) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1
    assert err.startswith("jaxtissue tissue: error: the tissue broke in step ")
    assert "cell" in err
