"""Mechanics of the vertex model (Eqs. 1-2) against closed forms and finite differences."""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxtissue import ParameterError, TissueParams
from jaxtissue.tissue import (cell_perimeters, energy, forces, from_polygons, mechanics_step,
                              run_tissue, stripe, tissue_step)


def _with(mesh, pos):
    return dataclasses.replace(mesh, vertices=jnp.asarray(pos, mesh.vertices.dtype))


def _jiggled(mesh, seed, scale=0.1):
    rng = np.random.default_rng(seed)
    return _with(mesh, np.asarray(mesh.vertices) + rng.normal(0, scale, mesh.vertices.shape))


def _stepped(mesh, p, key, n_steps, target_area=None):
    """The mesh after n_steps of tissue_step one jitted call at a time (no scan, no chunks)."""
    step = jax.jit(tissue_step)
    for t in range(n_steps):
        mesh = step(mesh, p, jax.random.fold_in(key, t), target_area)[0].mesh
    return mesh


def _hexagon(side, centre=(0.3, -0.2)):
    ang = np.deg2rad(30 + 60 * np.arange(6))
    pts = np.asarray(centre) + side * np.stack([np.cos(ang), np.sin(ang)], axis=1)
    return from_polygons(pts, [list(range(6))])


@pytest.mark.parametrize("side", [0.5, 1.0, 1.7])
def test_regular_hexagon_energy_and_force_closed_form(side):
    p = TissueParams(kappa=1.3, eta=0.7, S0=2.0)
    mesh = _hexagon(side)
    area = 3 * np.sqrt(3) / 2 * side ** 2
    e_exact = 0.5 * (p.kappa * (6 * side) ** 2 + p.eta * (area - p.S0) ** 2)
    np.testing.assert_allclose(energy(mesh, p), e_exact, rtol=1e-5)
    # Moving all six vertices radially by d changes the side by d, so each vertex feels a
    # radial force of magnitude (1/6) dE/dside, pointing inwards when dE/dside > 0.
    de_dside = p.kappa * 36 * side + p.eta * (area - p.S0) * 3 * np.sqrt(3) * side
    radial = (np.asarray(mesh.vertices) - [0.3, -0.2]) / side
    np.testing.assert_allclose(forces(mesh, p), -de_dside / 6 * radial, rtol=1e-4, atol=1e-5)


def test_forces_equal_finite_differences_of_the_energy():
    with jax.enable_x64(True):
        base = stripe(4, 5, "periodic")
        mesh = _jiggled(_with(base, np.asarray(base.vertices, np.float64)), 0)
        p = TissueParams(kappa=0.8, eta=1.4)
        target = jnp.linspace(2.0, 3.0, 20)
        f = np.asarray(jax.jit(forces)(mesh, p, target))
        e = jax.jit(lambda v: energy(_with(mesh, v), p, target))
        h = 1e-6
        for i, j in [(0, 0), (5, 1), (17, 0), (33, 1), (39, 0)]:
            d = np.zeros(mesh.vertices.shape)
            d[i, j] = h
            fd = (e(mesh.vertices + d) - e(mesh.vertices - d)) / (2 * h)
            np.testing.assert_allclose(-f[i, j], fd, rtol=1e-6, atol=1e-7)


@pytest.mark.parametrize("boundary", ["pinned", "periodic"])
def test_zero_force_in_the_interior_of_the_regular_lattice(boundary):
    mesh = stripe(4, 5, boundary)
    f = np.linalg.norm(np.asarray(forces(mesh, TissueParams())), axis=1)
    inner = ~np.asarray(mesh.pinned)
    np.testing.assert_allclose(f[inner], 0.0, atol=2e-4)
    if boundary == "pinned":
        assert f[~inner].min() > 1.0  # the boundary is held against the perimeter tension
    moved = mechanics_step(mesh, TissueParams(noise=0.0), jax.random.key(0))
    np.testing.assert_array_equal(moved.vertices, mesh.vertices)  # all below F0


@pytest.mark.parametrize("F0", [0.0, 0.3])
def test_energy_non_increasing_without_noise(F0):
    with jax.enable_x64(True):
        base = stripe(4, 5, "pinned")
        mesh = _jiggled(_with(base, np.asarray(base.vertices, np.float64)), 1, 0.15)
        p = TissueParams(noise=0.0, F0=F0)
        step = jax.jit(mechanics_step)
        energies = [float(energy(mesh, p))]
        for t in range(60):
            mesh = step(mesh, p, jax.random.key(t))
            energies.append(float(energy(mesh, p)))
        assert np.all(np.diff(energies) <= 1e-12)
        assert energies[-1] < energies[0] - 1.0


def test_threshold_vertices_below_F0_do_not_move():
    mesh = _jiggled(stripe(4, 5, "free"), 2)
    f = np.asarray(forces(mesh, TissueParams()))
    size = np.linalg.norm(f, axis=1)
    F0 = float(np.median(size))
    # The bare Euler step of Eq. 2: at the free boundary of this jiggled stripe dt F reaches
    # half an edge, where the step guard (tests/test_tissue_guard.py) would shorten it.
    p = TissueParams(noise=0.0, F0=F0, step_guard=False)
    new = np.asarray(mechanics_step(mesh, p, jax.random.key(0)).vertices)
    old = np.asarray(mesh.vertices)
    still = size <= F0
    assert 0 < still.sum() < len(still)
    np.testing.assert_array_equal(new[still], old[still])
    np.testing.assert_allclose(new[~still], old[~still] + p.dt * f[~still], rtol=1e-5, atol=1e-6)


def test_pinned_vertices_never_move():
    mesh = _jiggled(stripe(4, 5, "pinned"), 3)
    new = mechanics_step(mesh, TissueParams(noise=1.0, F0=0.0), jax.random.key(1))
    pin = np.asarray(mesh.pinned)
    np.testing.assert_array_equal(np.asarray(new.vertices)[pin], np.asarray(mesh.vertices)[pin])
    assert np.all(np.asarray(new.vertices)[~pin] != np.asarray(mesh.vertices)[~pin])


def test_random_force_statistics_and_reproducibility():
    # On the regular torus the deterministic force vanishes, so a step moves every vertex by
    # dt * noise * xi with xi standard normal. z-tests on the mean and variance of the
    # 2 V = 2 * 2 * 4 * 5 components * 64 keys = 5120 draws: false alarm ~1e-4 each (|z| < 3.9).
    mesh = stripe(4, 5, "periodic")
    p = TissueParams(noise=0.37, F0=0.0, dt=0.05)
    keys = jax.random.split(jax.random.key(42), 64)
    moved = jax.vmap(lambda k: mechanics_step(mesh, p, k).vertices)(keys)
    xi = ((np.asarray(moved) - np.asarray(mesh.vertices)) / (p.dt * p.noise)).ravel()
    n = xi.size
    assert abs(xi.mean()) * np.sqrt(n) < 3.9
    assert abs(xi.var() - 1) / np.sqrt(2 / n) < 3.9
    again = mechanics_step(mesh, p, keys[3]).vertices
    np.testing.assert_allclose(again, moved[3], rtol=1e-6, atol=1e-6)  # vmap = loop
    np.testing.assert_array_equal(mechanics_step(mesh, p, keys[3]).vertices, again)  # same key
    assert not np.array_equal(moved[3], moved[4])


def test_jit_vmap_grad_of_the_energy():
    base = stripe(4, 5)
    m1, m2 = _jiggled(base, 4), _jiggled(base, 5)
    p = TissueParams()
    np.testing.assert_allclose(jax.jit(energy)(m1, p), energy(m1, p), rtol=1e-6)
    batch = jax.tree.map(lambda a, b: jnp.stack([a, b]), m1, m2)
    np.testing.assert_allclose(jax.vmap(energy, in_axes=(0, None))(batch, p)[1],
                               energy(m2, p), rtol=1e-6)
    np.testing.assert_allclose(jax.vmap(forces, in_axes=(0, None))(batch, p)[0],
                               forces(m1, p), rtol=1e-5, atol=1e-5)
    # dE/dkappa = 1/2 sum L^2 (the energy is linear in kappa).
    g = jax.grad(lambda k: energy(m1, dataclasses.replace(p, kappa=k)))(1.0)
    np.testing.assert_allclose(g, 0.5 * np.sum(np.asarray(cell_perimeters(m1)) ** 2), rtol=1e-5)


def test_chunked_runs_are_reproducible_and_chunk_independent():
    mesh = stripe(4, 5, "periodic")
    p = TissueParams(noise=0.2, boundary="periodic")
    key = jax.random.key(7)
    a = run_tissue(mesh, p, key, t1=30 * p.dt, save_every=10 * p.dt)
    b = run_tissue(mesh, p, key, t1=30 * p.dt, save_every=30 * p.dt)
    np.testing.assert_array_equal(a.state.mesh.vertices, b.state.mesh.vertices)
    assert a.t1_per_step.shape == (30,)
    np.testing.assert_array_equal(_stepped(mesh, p, key, 30).vertices, a.state.mesh.vertices)
    d = run_tissue(mesh, p, jax.random.key(8), t1=30 * p.dt, save_every=30 * p.dt)
    assert not np.array_equal(d.state.mesh.vertices, a.state.mesh.vertices)


def test_run_tissue_per_cell_target_area_equals_single_steps():
    mesh = stripe(4, 5, "periodic")
    p = TissueParams(noise=0.1, boundary="periodic")
    target = np.linspace(2.0, 3.0, mesh.cell_alive.shape[0]).astype(np.float32)
    key = jax.random.key(2)
    res = run_tissue(mesh, p, key, t1=12 * p.dt, save_every=5 * p.dt, target_area=target)
    ref = _stepped(mesh, p, key, 12, jnp.asarray(target))
    np.testing.assert_array_equal(res.state.mesh.vertices, ref.vertices)
    plain = run_tissue(mesh, p, key, t1=12 * p.dt, save_every=5 * p.dt)
    assert not np.array_equal(plain.state.mesh.vertices, ref.vertices)
    with pytest.raises(ParameterError, match="target_area must have shape"):
        run_tissue(mesh, p, key, t1=2 * p.dt, target_area=target[:-1])
    with pytest.raises(ParameterError, match="target_area must be > 0"):
        run_tissue(mesh, p, key, t1=2 * p.dt, target_area=-target)


def test_tissue_step_under_vmap_over_keys_equals_a_loop():
    mesh = stripe(4, 5, "periodic")
    p = TissueParams(noise=0.3, boundary="periodic")
    keys = jax.random.split(jax.random.key(3), 3)
    batch, guarded = jax.vmap(tissue_step, in_axes=(None, None, 0))(mesh, p, keys)
    step = jax.jit(tissue_step)
    for i in range(3):
        one, one_guarded = step(mesh, p, keys[i])
        np.testing.assert_allclose(batch.mesh.vertices[i], one.mesh.vertices, rtol=1e-6,
                                   atol=1e-6)
        assert int(batch.count[i]) == int(one.count)
        assert int(guarded[i]) == int(one_guarded)
