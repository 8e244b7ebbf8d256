"""The mechanics-only run: long runs with division stay valid, capacity growth changes
nothing, the records agree with the meshes, vmap over keys, and the ``tissue`` command."""

import dataclasses
import json

import equinox as eqx
import jax
import numpy as np
import pytest
from PIL import Image

from jaxtissue.cli import main
from jaxtissue.errors import CapacityError, ParameterError, SolverError, TissueError
from jaxtissue.io import read_csv
from jaxtissue.params import TissueParams
from jaxtissue.results import NONFINITE, Result, save_times
from jaxtissue.tissue import (TissueRun, check_topology, init_state, run_chunk, run_tissue,
                              stripe)
from jaxtissue.tissue import run as run_module
from jaxtissue.tissue.run import SIDE_COLUMNS

# A free stripe with weak contractility grows when its reference areas grow (with the default
# kappa = 1 the perimeter term wins and cells shrink; a pinned stripe or a torus keeps its
# total area, so there cells divide only while their area exceeds division_area).
GROWING = TissueParams(division=True, boundary="free", kappa=0.05, growth_rate=0.5, noise=0.05)


def check_records(run, n0):
    """The topology table against the recorded meshes, and the division list against both."""
    topo = run.topology
    for k, frame in enumerate(run.frames):
        report = check_topology(frame.mesh)  # valid rings, neighbours, V - E + F
        assert topo["cells"][k] == report.faces
        for n in range(3, 9):
            assert topo[f"sides_{n}"][k] == report.sides.get(n, 0)
        assert topo["sides_more"][k] == sum(v for n, v in report.sides.items() if n > 8)
    assert np.all(sum(topo[c] for c in SIDE_COLUMNS) == topo["cells"])
    # Every division adds one cell; the cumulative counts agree with the per-step records.
    np.testing.assert_array_equal(topo["cells"] - n0, topo["divisions"])
    assert len(run.divisions) == topo["divisions"][-1]
    assert topo["t1_events"][-1] == run.t1_per_step.sum()
    if len(run.divisions):
        daughters = run.divisions[:, 2]
        assert len(set(daughters.tolist())) == len(daughters)  # each slot filled once
        assert np.all(np.asarray(run.state.mesh.cell_alive)[run.divisions[:, 1:]])


def test_long_run_with_division_keeps_a_valid_topology():
    # On a torus (no boundary edges, which T1 leaves alone) with a division area below the
    # cells' area: all cells divide, most daughters divide again, and the crowding drives T1s.
    params = GROWING.replace(boundary="periodic", division_area=0.45 * GROWING.S0)
    mesh = stripe(4, 6, "periodic", cell_capacity=120, vertex_capacity=260)
    run = run_tissue(mesh, params, jax.random.key(1), t1=400 * params.dt,
                     save_every=50 * params.dt)
    check_records(run, 24)
    assert run.topology["divisions"][-1] > 24  # daughters divided too
    assert run.topology["t1_events"][-1] > 0
    # Daughters start from S0 and grow: no reference area exceeds S0 + growth over the run.
    s0 = np.asarray(run.state.target_area)[np.asarray(run.state.mesh.cell_alive)]
    assert np.all(s0 >= params.S0 - 1e-6)
    assert np.all(s0 <= params.S0 + 400 * params.dt * params.growth_rate + 1e-4)


# Short runs in which some cells divide. The tests below share the array shapes and
# the parameters (static for the jitted chunk), so that they share its compilation.
QUICK = GROWING.replace(division_area=1.05 * GROWING.S0, growth_rate=1.0)
GROWN = dict(cell_capacity=48, vertex_capacity=60 + 48)  # 4 x 6 stripe: 60 vertices


def test_capacity_growth_gives_the_same_run_as_enough_capacity():
    params = QUICK
    key = jax.random.key(3)
    small = run_tissue(stripe(4, 6, "free"), params, key, t1=24 * params.dt,
                       save_every=12 * params.dt)
    grown = small.state.mesh
    assert grown.cell_sides.shape[0] == GROWN["cell_capacity"]  # it had to grow (doubled)
    assert grown.vertices.shape[0] == GROWN["vertex_capacity"]
    assert small.topology["divisions"][-1] > 0
    big = stripe(4, 6, "free", cell_capacity=grown.cell_sides.shape[0],
                 vertex_capacity=grown.vertices.shape[0], k_max=grown.k_max)
    ref = run_tissue(big, params, key, t1=24 * params.dt, save_every=12 * params.dt)
    for a, b in zip(jax.tree.leaves(small.state), jax.tree.leaves(ref.state)):
        np.testing.assert_allclose(np.asarray(a, float), np.asarray(b, float), atol=1e-5)
    np.testing.assert_array_equal(small.divisions, ref.divisions)
    check_records(small, 24)
    with pytest.raises(CapacityError, match="capacity 24"):
        run_tissue(stripe(4, 6, "free"), params, key, t1=60 * params.dt,
                   save_every=30 * params.dt, grow=False)


def test_interrupted_run_resumes_from_its_checkpoint(tmp_path, monkeypatch):

    key, path = jax.random.key(3), tmp_path / "tissue.npz"
    ref = run_tissue(stripe(4, 6, "free"), QUICK, key, t1=24 * QUICK.dt, save_every=6 * QUICK.dt)
    real, calls = run_module.run_chunk, []

    def killed_on_third_call(*args, **kwargs):
        calls.append(1)
        if len(calls) == 3:
            raise KeyboardInterrupt
        return real(*args, **kwargs)

    monkeypatch.setattr(run_module, "run_chunk", killed_on_third_call)
    with pytest.raises(KeyboardInterrupt):
        run_tissue(stripe(4, 6, "free"), QUICK, key, t1=24 * QUICK.dt, save_every=6 * QUICK.dt,
                   checkpoint=path, checkpoint_every=0)
    monkeypatch.setattr(run_module, "run_chunk", real)
    with np.load(path) as saved:
        assert 0 < json.loads(str(saved["meta"]))["chunks_done"] < 4
    res = run_tissue(stripe(4, 6, "free"), QUICK, key, t1=24 * QUICK.dt, save_every=6 * QUICK.dt,
                     checkpoint=path)
    assert ref.topology["divisions"][-1] > 0          # cells divided, the arrays grew
    assert ref.state.mesh.cell_sides.shape[0] > 24
    for a, b in zip(jax.tree.leaves(ref.state), jax.tree.leaves(res.state)):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    assert len(res.frames) == len(ref.frames) == 5
    for fa, fb in zip(ref.frames, res.frames):
        assert fa.t == fb.t
        np.testing.assert_array_equal(fa.values, fb.values)
        for a, b in zip(jax.tree.leaves(fa.mesh), jax.tree.leaves(fb.mesh)):
            np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    for name in ref.topology:
        np.testing.assert_array_equal(ref.topology[name], res.topology[name])
    np.testing.assert_array_equal(ref.divisions, res.divisions)
    np.testing.assert_array_equal(ref.t1_per_step, res.t1_per_step)
    with pytest.raises(ParameterError, match="belongs to another run"):
        run_tissue(stripe(4, 6, "free"), QUICK, jax.random.key(4), t1=24 * QUICK.dt,
                   save_every=6 * QUICK.dt, checkpoint=path)


def test_run_chunk_under_vmap_over_keys():
    mesh = stripe(4, 6, "free", **GROWN)
    params = QUICK
    state = init_state(mesh, params)
    keys = jax.random.split(jax.random.key(5), 2)
    batched = jax.vmap(lambda k: run_chunk(state, params, k, 12))(keys)
    for i in range(2):
        want = run_chunk(state, params, keys[i], 12)
        for a, b in zip(jax.tree.leaves(want), jax.tree.leaves(batched)):
            np.testing.assert_allclose(np.asarray(a, float), np.asarray(b[i], float), atol=1e-5)
    # Different keys, different runs.
    assert not np.allclose(batched[0].mesh.vertices[0], batched[0].mesh.vertices[1])


def test_tissue_command_writes_consistent_files(tmp_path):
    sets = dict(division="true", boundary="free", kappa=QUICK.kappa, noise=QUICK.noise,
                growth_rate=QUICK.growth_rate, division_area=repr(float(QUICK.division_area)))
    argv = ["tissue", "--t1", "1.2", "--rows", "4", "--cols", "6", "--frames", "2", "--seed", "3",
            "--out", str(tmp_path)]
    for name, value in sets.items():
        argv += ["--set", f"{name}={value}"]
    assert main(argv) == 0
    topo = read_csv(tmp_path / "topology.csv")
    assert list(topo) == ["t", "cells", *SIDE_COLUMNS, "t1_events", "divisions", "guarded",
                          "edge_merges"]
    np.testing.assert_allclose(topo["t"], [0.0, 0.6, 1.2])
    np.testing.assert_array_equal(sum(topo[c] for c in SIDE_COLUMNS), topo["cells"])
    np.testing.assert_array_equal(topo["cells"] - 24, topo["divisions"])
    assert np.all(np.diff(topo["t1_events"]) >= 0)
    # The same run through the library (the command gives each cell room to divide once):
    # the table's last row describes its final mesh.
    run = run_tissue(stripe(4, 6, "free", **GROWN), QUICK, jax.random.key(3), t1=24 * QUICK.dt,
                     save_every=12 * QUICK.dt)
    report = check_topology(run.state.mesh)
    assert topo["cells"][-1] == report.faces > 24
    for n in range(3, 9):
        assert topo[f"sides_{n}"][-1] == report.sides.get(n, 0)
    assert topo["t1_events"][-1] == run.t1_per_step.sum()
    with Image.open(tmp_path / "tissue.gif") as gif:
        assert gif.n_frames == 3
    with Image.open(tmp_path / "tissue.png") as png:
        assert png.size[0] > 500


def test_tissue_command_resumes_from_its_checkpoint(tmp_path):
    argv = ["tissue", "--t1", "0.6", "--rows", "4", "--cols", "6", "--frames", "2",
            "--checkpoint", str(tmp_path / "run.npz")]
    assert main(argv + ["--out", str(tmp_path / "a")]) == 0
    assert main(argv + ["--out", str(tmp_path / "b")]) == 0
    assert ((tmp_path / "a" / "topology.csv").read_text()
            == (tmp_path / "b" / "topology.csv").read_text())
    assert main(argv + ["--seed", "1", "--out", str(tmp_path / "c")]) == 2


def test_tissue_command_rejects_bad_values(tmp_path, capsys):
    assert main(["tissue", "--t1", "1", "--set", "kappa=-1", "--out", str(tmp_path)]) == 2
    assert "kappa" in capsys.readouterr().err
    assert main(["tissue", "--t1", "0", "--out", str(tmp_path)]) == 2
    assert "--t1" in capsys.readouterr().err
    assert main(["tissue", "--t1", "1", "--set", "boundary=round", "--out", str(tmp_path)]) == 2
    assert "boundary" in capsys.readouterr().err


def test_new_float_parameter_values_do_not_recompile_the_chunk(monkeypatch):
    # The scan body is traced once per compilation; a second trace means a recompile.
    monkeypatch.setattr(run_module, "step",
                        eqx.debug.assert_max_traces(run_module.step, max_traces=1))
    mesh = stripe(3, 7, "free")
    state = init_state(mesh, QUICK)
    runs = [run_chunk(state, QUICK.replace(**change), jax.random.key(0), 3)[0]
            for change in ({}, {"noise": 0.5}, {"kappa": 1.3, "dt": 0.04},
                           {"step_guard": False, "t1_threshold": 0.05, "growth_rate": 0.7})]
    # The values did reach the compiled chunk.
    assert not np.array_equal(runs[0].mesh.vertices, runs[1].mesh.vertices)
    assert not np.array_equal(runs[1].mesh.vertices, runs[2].mesh.vertices)


def test_frames_every_save_every_and_at_t1_equal_the_chunks_stepped_by_hand():
    # 30 steps saved every 12: chunks of 12, 12 and a last, shorter one of 6 steps.
    mesh, key, dt = stripe(4, 6, "free", **GROWN), jax.random.key(3), QUICK.dt
    run = run_tissue(mesh, QUICK, key, t1=30 * dt, save_every=12 * dt)
    assert isinstance(run, Result) and isinstance(run, TissueRun)
    assert [f.name for f in dataclasses.fields(TissueRun)] == [
        "ts", "frames", "topology", "divisions", "t1_per_step", "state", "status"]
    assert run.ok and int(run.status.code) == 0 and int(run.status.cell) == -1
    np.testing.assert_allclose(run.ts, np.array([0, 12, 24, 30]) * dt, rtol=1e-12)
    np.testing.assert_array_equal(run.ts, [f.t for f in run.frames])
    np.testing.assert_array_equal(run.ts, run.topology["t"])
    assert run.t1_per_step.shape == (30,)
    # The same steps by hand (the capacities sufficed: nothing grew on the way).
    assert run.state.mesh.cell_sides.shape[0] == GROWN["cell_capacity"]
    state = init_state(mesh, QUICK)
    hand = [state]
    for n in (12, 12, 6):
        state, _ = run_chunk(state, QUICK, key, n)
        hand.append(state)
    for frame, want in zip(run.frames, hand, strict=True):
        for a, b in zip(jax.tree.leaves(frame.mesh), jax.tree.leaves(want.mesh)):
            np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    np.testing.assert_array_equal(run.topology["cells"],
                                  [int(np.sum(s.mesh.cell_alive)) for s in hand])
    np.testing.assert_array_equal(run.topology["divisions"], [int(s.divisions) for s in hand])
    check_records(run, 24)


def test_time_arguments_off_the_step_grid_are_refused_by_name():
    mesh, dt = stripe(4, 6, "free"), QUICK.dt
    with pytest.raises(ParameterError, match="^t1 must be on the grid"):
        run_tissue(mesh, QUICK, jax.random.key(0), t1=2.5 * dt)
    with pytest.raises(ParameterError, match="^t1 must be finite and after the start"):
        run_tissue(mesh, QUICK, jax.random.key(0), t1=0.0)
    with pytest.raises(ParameterError, match="^save_every must be a positive multiple"):
        run_tissue(mesh, QUICK, jax.random.key(0), t1=4 * dt, save_every=1.5 * dt)
    # Only a driver that asks for it gets a shorter last interval.
    np.testing.assert_allclose(save_times(0.0, t1=2.5, save_every=1.0, partial=True)[0],
                               [0.0, 1.0, 2.0, 2.5])
    with pytest.raises(ParameterError, match="multiple of save_every"):
        save_times(0.0, t1=2.5, save_every=1.0)


def test_a_run_that_becomes_non_finite_reports_it_in_its_status():
    # A stiff perimeter without the step guard: the vertices overflow to inf within 4 steps.
    p = TissueParams(kappa=1e6, step_guard=False)
    mesh, key = stripe(4, 6, "free"), jax.random.key(0)
    run = run_tissue(mesh, p, key, t1=4 * p.dt, save_every=2 * p.dt, check=False)
    finite = [bool(np.all(np.isfinite(f.mesh.vertices[f.mesh.vertex_alive])))
              for f in run.frames]
    assert not all(finite)
    first = finite.index(False)
    assert not run.ok and int(run.status.code) == NONFINITE
    np.testing.assert_allclose(float(run.status.t), run.ts[first], rtol=1e-6)
    m, cell = run.frames[first].mesh, int(run.status.cell)
    ring = m.cell_vertices[cell, :m.cell_sides[cell]]
    assert m.cell_alive[cell] and not np.all(np.isfinite(m.vertices[ring]))
    with pytest.raises(SolverError, match=f"in cell {cell}"):
        run.check()
    with pytest.raises(TissueError, match="broke in step"):
        run_tissue(mesh, p, key, t1=4 * p.dt, save_every=2 * p.dt)
