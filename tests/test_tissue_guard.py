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
                              run_steps, run_tissue, shortest_incident_edges, stripe)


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


def test_guard_never_acts_at_the_default_noise():
    # The default stripe and parameters: the same run bit for bit with the guard on and off.
    mesh = stripe()
    p = TissueParams()
    key = jax.random.key(7)
    on, info = run_steps(mesh, p, key, 0, 200)
    off, info_off = run_steps(mesh, p.replace(step_guard=False), key, 0, 200)
    assert int(info.guarded.sum()) == 0 and int(info_off.guarded.sum()) == 0
    np.testing.assert_array_equal(on.vertices, off.vertices)


def _strong_noise_run(noise, n_steps, chunk):
    mesh = stripe()
    p = TissueParams(noise=noise)
    bad = []
    run = run_tissue(mesh, p, jax.random.key(11), n_steps, chunk=chunk,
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
        run_tissue(mesh, p, key, 200, chunk=50)
    step = err.value.step
    assert 0 <= step < 50
    # The step named is the first one after which the mesh is invalid (same key, same run).
    if step > 0:
        check_topology(run_tissue(mesh, p, key, step, chunk=50).state.mesh)
    broken = run_tissue(mesh, p, key, step + 1, chunk=50, check=False).state.mesh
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
