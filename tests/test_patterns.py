"""Tests of jaxtissue.patterns on planted fields whose answers are known.

Stochastic checks use fixed seeds; each states its false-alarm rate (the chance that a correct
implementation fails with a fresh seed).
"""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxtissue as jt
from jaxtissue import patterns as pt
from jaxtissue.errors import ParameterError
from jaxtissue.tissue import cell_centroids, from_polygons


def hex_patch(rows, cols, cell_capacity=None):
    """An open (nowhere periodic) patch of unit hexagons in the layout of ``hex_centres``."""
    r, q = np.divmod(np.arange(rows * cols), cols)
    ix = (2 * q + r % 2)[:, None] + np.array([1, 0, -1, -1, 0, 1])
    iy = (3 * r)[:, None] + np.array([1, 2, 1, -1, -2, -1])
    keys, ring = np.unique(np.stack([iy.ravel(), ix.ravel()], 1), axis=0, return_inverse=True)
    pos = np.stack([keys[:, 1] * np.sqrt(3) / 2, keys[:, 0] / 2], 1)
    return from_polygons(pos, ring.reshape(-1, 6), cell_capacity=cell_capacity)


def square_patch(n):
    """n x n unit squares: every inner vertex is shared by four cells."""
    pos = np.array([[i, j] for j in range(n + 1) for i in range(n + 1)], float)
    cells = [[j * (n + 1) + i, j * (n + 1) + i + 1, (j + 1) * (n + 1) + i + 1,
              (j + 1) * (n + 1) + i] for j in range(n) for i in range(n)]
    return from_polygons(pos, cells, k_max=6)


def vortex(centres, r0, sign=1):
    """Phase angle(r - r0) about r0: a +1 (sign=1) or -1 (sign=-1) core in the open plane."""
    return sign * np.arctan2(centres[:, 1] - r0[1], centres[:, 0] - r0[0])


# --- order parameters and phase densities ---


def test_order_parameters_of_synchrony_and_two_clusters():
    t = np.linspace(0.0, 20.0, 50)[:, None]
    cells = np.arange(300)
    sync = 2.0 * t + 0.7 + 0.0 * cells
    r1, r2 = pt.order_parameter_series(sync)
    np.testing.assert_allclose(r1, 1.0, atol=1e-6)
    np.testing.assert_allclose(r2, 1.0, atol=1e-6)
    # Equal halves half a period apart: <e^{i phi}> = 0 exactly, <e^{2 i phi}> has modulus 1.
    clusters = sync + np.pi * (cells % 2)
    r1, r2 = jax.jit(pt.order_parameter_series)(clusters)
    np.testing.assert_allclose(r1, 0.0, atol=1e-5)
    np.testing.assert_allclose(r2, 1.0, atol=1e-5)
    # Unequal clusters 2:1 -> R1 = 1/3 exactly.
    r1, _ = pt.order_parameter_series(sync + np.pi * (cells % 3 == 0))
    np.testing.assert_allclose(r1, 1.0 / 3.0, atol=1e-5)


def test_order_parameter_of_random_phases_scales_as_one_over_sqrt_c():
    # For C independent uniform phases C R1^2 = |sum e^{i phi}|^2 / C has mean exactly 1 and is
    # close to exponential (sd 1). Over T = 400 frames its mean has sd 0.05: |mean - 1| < 0.3
    # is 6 sd (false-alarm rate < 1e-6, Gamma tail); a single frame exceeds a = 16 with
    # probability e^-16, so max < 16 over 400 frames fails with probability < 5e-5. The mean
    # of R1 (Rayleigh: sqrt(pi / 4C), relative sd 0.52 per frame, 0.026 over 400 frames)
    # within 30% is > 10 sd.
    n_cells, n_frames = 500, 400
    phi = jax.random.uniform(jax.random.PRNGKey(11), (n_frames, n_cells), minval=-np.pi,
                             maxval=np.pi)
    r1, _ = pt.order_parameter_series(phi)
    stat = n_cells * np.asarray(r1) ** 2
    assert abs(stat.mean() - 1.0) < 0.3
    assert stat.max() < 16.0
    assert np.sqrt(np.pi / (4 * n_cells)) * 0.7 < np.asarray(r1).mean() < \
        np.sqrt(np.pi / (4 * n_cells)) * 1.3


def test_phase_distribution_peaks_at_the_planted_phase_and_integrates_to_one():
    bins = 36
    rng = np.random.default_rng(2)
    # Phases 0.05 rad around phi0 = 3.1 cross pi: the wrapped ones land in the first bins.
    for phi0 in (-2.0, 0.4, 3.1):
        phi = phi0 + 0.05 * rng.normal(size=(5, 400))
        edges, density = pt.phase_distribution(phi, bins=bins)
        edges, density = np.asarray(edges), np.asarray(density)
        width = 2 * np.pi / bins
        np.testing.assert_allclose(edges, np.linspace(-np.pi, np.pi, bins + 1), atol=1e-6)
        np.testing.assert_allclose(density.sum(axis=1) * width, 1.0, rtol=1e-6)
        peak = np.argmax(density, axis=1)
        assert np.all((edges[peak] < phi0) & (phi0 <= edges[peak + 1]))
    # Uniform phases (with whole turns added): the same counts as numpy's histogram.
    phi = rng.uniform(-np.pi, np.pi, size=(3, 1000))
    _, density = pt.phase_distribution(phi + 2 * np.pi * rng.integers(-3, 3, phi.shape), bins)
    for row, frame in zip(np.asarray(density), phi):
        ref, _ = np.histogram(frame, bins=bins, range=(-np.pi, np.pi), density=True)
        np.testing.assert_allclose(row, ref, rtol=1e-4, atol=1e-6)


def test_dead_cells_carry_garbage_and_change_nothing():
    rng = np.random.default_rng(4)
    n_frames, n_cells = 6, 120
    centres = jt.hex_centres(10, 12)
    phi = rng.uniform(-np.pi, np.pi, (n_frames, n_cells))
    field = np.cos(centres[:, 0] / 2.0)[None] + 0.1 * rng.normal(size=(n_frames, n_cells))
    alive = rng.random(n_cells) > 0.3
    dirty_phi = np.where(alive, phi, np.nan)
    dirty_field = np.where(alive, field, 1e6 * rng.normal(size=field.shape))
    dirty_centres = np.where(alive[:, None], centres, np.nan)
    keep = np.flatnonzero(alive)
    for got, ref in [
        (pt.order_parameter_series(dirty_phi, alive), pt.order_parameter_series(phi[:, keep])),
        (pt.phase_distribution(dirty_phi, 12, alive), pt.phase_distribution(phi[:, keep], 12)),
        (pt.spatial_correlation(dirty_field, dirty_centres, bins=10, r_max=8.0, alive=alive),
         pt.spatial_correlation(field[:, keep], centres[keep], bins=10, r_max=8.0)),
        ((pt.dominant_wavelength(dirty_field, dirty_centres, alive=alive, n_k=32),),
         (pt.dominant_wavelength(field[:, keep], centres[keep], n_k=32),)),
    ]:
        for a, b in zip(got, ref):
            np.testing.assert_allclose(np.asarray(a), np.asarray(b), rtol=1e-5, atol=1e-6)
    # A mask changing per frame equals the frame-by-frame subsets.
    moving = rng.random((n_frames, n_cells)) > 0.5
    r1, r2 = pt.order_parameter_series(np.where(moving, phi, np.inf), moving)
    _, dens = pt.phase_distribution(np.where(moving, phi, np.nan), 12, moving)
    for t in range(n_frames):
        sel = phi[t][moving[t]]
        np.testing.assert_allclose(r1[t], np.abs(np.mean(np.exp(1j * sel))), atol=1e-5)
        np.testing.assert_allclose(r2[t], np.abs(np.mean(np.exp(2j * sel))), atol=1e-5)
        np.testing.assert_allclose(dens[t], pt.phase_distribution(sel, 12)[1][0], atol=1e-5)


# --- spatial correlation and wavelength ---


def brute_correlation(x, centres, box, edges):
    """The pooled pair correlation of standardised frames, by explicit pairs in numpy."""
    num = np.zeros(len(edges) - 1)
    cnt = np.zeros(len(edges) - 1)
    for frame in np.atleast_2d(x):
        z = (frame - frame.mean()) / frame.std()
        d = centres[:, None] - centres[None]
        for a, period in enumerate(box):
            if period:
                d[..., a] -= period * np.round(d[..., a] / period)
        r = np.hypot(d[..., 0], d[..., 1])
        off = ~np.eye(len(frame), dtype=bool)
        num += np.histogram(r[off], edges, weights=np.outer(z, z)[off])[0]
        cnt += np.histogram(r[off], edges)[0]
    with np.errstate(invalid="ignore"):
        return num / cnt


def test_spatial_correlation_equals_the_pair_sum_with_minimum_images():
    rows, cols = 8, 10
    centres = jt.hex_centres(rows, cols)
    box = (np.sqrt(3) * cols, 1.5 * rows)
    rng = np.random.default_rng(7)
    smooth = np.cos(2 * np.pi * centres[:, 0] / (box[0] / 2)) + np.sin(
        2 * np.pi * centres[:, 1] / box[1])
    x = smooth + 0.5 * rng.normal(size=(3, rows * cols))
    edges = np.linspace(0.0, 5.9, 13)  # no edge on a lattice distance
    for b in (box, (box[0], None), None):
        r, c = pt.spatial_correlation(x, centres, box=b, bins=12, r_max=5.9)
        np.testing.assert_allclose(r, 0.5 * (edges[1:] + edges[:-1]), atol=1e-6)
        np.testing.assert_allclose(c, brute_correlation(x, centres, b or (None, None), edges),
                                   atol=2e-5)
    # Cells moved together, by whole and part periods, keep their minimum-image separations.
    moving = centres[None] + np.array([[0.0, 0.0], [box[0], -box[1]], [3.3, 1.1]])[:, None]
    _, c_moving = pt.spatial_correlation(x, moving, box=box, bins=12, r_max=5.9)
    np.testing.assert_allclose(c_moving, brute_correlation(x, centres, box, edges), atol=2e-5)
    # The comparison can tell the boxes apart: ignoring the periods changes the curve.
    _, c_open = pt.spatial_correlation(x, centres, bins=12, r_max=5.9)
    _, c_torus = pt.spatial_correlation(x, centres, box=box, bins=12, r_max=5.9)
    assert np.nanmax(np.abs(np.asarray(c_open) - np.asarray(c_torus))) > 0.01


def test_correlation_length_of_a_field_with_exponential_correlation():
    # Gaussian fields with covariance exp(-r / xi) by construction (Cholesky). The estimate is
    # biased low by the per-frame mean removal, about 2 pi xi^2 / (cell area x C) ~ 2%, and
    # varies by ~2% between seeds: 10% covers both (> 4 sd).
    xi = 2.0
    centres = jt.hex_centres(24, 24)
    d = np.linalg.norm(centres[:, None] - centres[None], axis=-1)
    chol = np.linalg.cholesky(np.exp(-d / xi) + 1e-9 * np.eye(len(centres)))
    x = (chol @ np.random.default_rng(3).normal(size=(len(centres), 60))).T
    r, c = pt.spatial_correlation(x, centres, bins=24, r_max=12.0)
    assert abs(float(pt.correlation_length(r, c)) / xi - 1.0) < 0.10
    # The curve itself follows exp(-r / xi) wherever the bins hold pairs.
    ok = np.isfinite(np.asarray(c))
    np.testing.assert_allclose(np.asarray(c)[ok][:6], np.exp(-np.asarray(r)[ok][:6] / xi),
                               atol=0.08)


def test_correlation_length_interpolates_skips_empty_bins_and_reports_no_crossing():
    r = np.linspace(0.05, 10.0, 200)
    xi = 1.7
    np.testing.assert_allclose(pt.correlation_length(r, np.exp(-r / xi)), xi, rtol=1e-3)
    # Linear between the samples around 1/e, NaN bins skipped: 1 at r = 1, 0 at r = 3.
    c = np.array([1.0, np.nan, 0.0, np.nan])
    np.testing.assert_allclose(pt.correlation_length(np.array([1.0, 2.0, 3.0, 4.0]), c),
                               1.0 + 2.0 * (1.0 - np.exp(-1.0)), rtol=1e-6)
    # Below 1/e at the first sample: from C(0) = 1.
    np.testing.assert_allclose(pt.correlation_length(np.array([2.0]), np.array([0.0])),
                               2.0 * (1.0 - np.exp(-1.0)), rtol=1e-6)
    assert np.isinf(pt.correlation_length(r, 0.5 + 0.0 * r))


@pytest.mark.parametrize("wavelength", [8.0, 13.0])
def test_dominant_wavelength_of_plane_waves(wavelength):
    centres = jt.hex_centres(24, 65)
    for angle in (0.0, np.pi / 2, 0.6):
        k = 2 * np.pi / wavelength * np.array([np.cos(angle), np.sin(angle)])
        x = np.cos(centres @ k + 0.4)
        lam = float(pt.dominant_wavelength(x, centres))
        assert abs(lam / wavelength - 1.0) < 0.02, (angle, lam)


def test_dominant_wavelength_along_a_periodic_axis_and_with_moving_cells():
    mesh = jt.tissue.stripe(24, 65)
    box = pt.periodic_box(mesh)
    centres = jt.hex_centres(24, 65)
    for n in (5, 13):
        wavelength = box[0] / n
        x = np.cos(2 * np.pi * centres[:, 0] / wavelength)
        np.testing.assert_allclose(pt.dominant_wavelength(x, centres, box), wavelength,
                                   rtol=1e-5)
    # A wave carried along with the cells (T, C, 2), across the periodic seam.
    shifts = np.array([0.0, 7.3, 40.1])[:, None, None] * np.array([1.0, 0.0])
    moving = centres[None] + shifts
    x = np.cos(2 * np.pi * centres[:, 0] / 9.0 + 2 * np.pi * centres[:, 1] / 11.0)
    lam = float(pt.dominant_wavelength(np.broadcast_to(x, (3, x.size)), moving, (None, None)))
    assert abs(lam / (1 / np.hypot(1 / 9.0, 1 / 11.0)) - 1) < 0.02


# --- winding numbers ---


def test_one_core_in_an_open_hexagon_patch():
    mesh = hex_patch(10, 12)
    centres = np.asarray(cell_centroids(mesh))
    r0 = centres.mean(axis=0) + np.array([0.31, 0.17])
    vertices = np.asarray(mesh.vertices)
    # The core sits at the vertex whose triangle of cell centres holds r0: the nearest one.
    nearest = np.argmin(np.linalg.norm(vertices - r0, axis=1))
    for sign in (1, -1):
        w = np.asarray(pt.winding_numbers(vortex(centres, r0, sign), mesh))
        assert np.flatnonzero(w).tolist() == [nearest] and w[nearest] == sign
        assert [int(n) for n in pt.count_cores(w)] == ([1, 0] if sign > 0 else [0, 1])
    uniform = np.full(len(centres), 2.5)
    assert [int(n) for n in pt.count_cores(pt.winding_numbers(uniform, mesh))] == [0, 0]


def test_one_core_on_the_periodic_stripe():
    # angle(r - r0) jumps across the periodic seam; angle(zeta - zeta0) with
    # zeta = exp(2 pi i (x + i y) / Lx) is periodic in x with one simple zero, at r0.
    mesh = jt.tissue.stripe(12, 20)
    centres = np.asarray(cell_centroids(mesh))
    lx = float(mesh.box[0])
    zeta = np.exp(2j * np.pi * (centres[:, 0] + 1j * centres[:, 1]) / lx)
    for r0 in (np.array([7.3, 8.1]), np.array([0.2, 9.4])):  # the second next to the seam
        zeta0 = np.exp(2j * np.pi * (r0[0] + 1j * r0[1]) / lx)
        phi = np.angle(zeta - zeta0)
        assert [int(n) for n in pt.count_cores(pt.winding_numbers(phi, mesh))] == [1, 0]
        assert [int(n) for n in pt.count_cores(pt.winding_numbers(-phi, mesh))] == [0, 1]


def test_four_cell_vertices():
    mesh = square_patch(8)
    centres = np.asarray(cell_centroids(mesh))
    r0 = np.array([4.2, 3.9])
    w = np.asarray(pt.winding_numbers(vortex(centres, r0), mesh))
    assert np.flatnonzero(w).tolist() == [4 * 9 + 4] and w[4 * 9 + 4] == 1
    w = np.asarray(pt.winding_numbers(vortex(centres, r0, -1), mesh))
    assert np.flatnonzero(w).tolist() == [4 * 9 + 4] and w[4 * 9 + 4] == -1


def geometric_winding(phi, mesh):
    """Winding numbers with the cells at each vertex sorted by the angle of their centroids
    about it (minimum image): the geometric route, independent of the ring topology."""
    ring = np.asarray(mesh.cell_vertices)
    sides = np.asarray(mesh.cell_sides)
    centres = np.asarray(cell_centroids(mesh))
    vertices = np.asarray(mesh.vertices)
    box = np.asarray(mesh.box)
    out = np.zeros(len(vertices), dtype=int)
    for v in range(len(vertices)):
        cells = [c for c in range(len(sides)) if v in ring[c, :sides[c]]]
        d = centres[cells] - vertices[v]
        for a in range(2):
            if mesh.periodic[a]:
                d[:, a] -= box[a] * np.round(d[:, a] / box[a])
        order = np.array(cells)[np.argsort(np.arctan2(d[:, 1], d[:, 0]))]
        steps = np.angle(np.exp(1j * (phi[np.roll(order, -1)] - phi[order])))
        out[v] = int(np.round(steps.sum() / (2 * np.pi)))
    return out


def test_random_phases_on_a_torus_are_neutral_and_match_the_geometric_order():
    mesh = jt.tissue.stripe(8, 10, boundary="periodic")
    phi = np.random.default_rng(5).uniform(-np.pi, np.pi, (3, 80))
    w = np.asarray(jax.jit(pt.winding_numbers)(phi, mesh))
    assert w.shape == (3, mesh.vertices.shape[0])
    for t in range(3):
        np.testing.assert_array_equal(w[t], geometric_winding(phi[t], mesh))
    n_plus, n_minus = (np.asarray(n) for n in pt.count_cores(w))
    # On a closed surface every cell-cell step is taken once each way: the charges cancel.
    np.testing.assert_array_equal(n_plus, n_minus)
    assert np.all(n_plus > 5)


def t1_stripe():
    """stripe(8, 10, "periodic") after two T1 transitions, one across the periodic seam."""
    import dataclasses

    from jaxtissue.tissue import t1_pass

    mesh = jt.tissue.stripe(8, 10, boundary="periodic")
    ring, pos = np.asarray(mesh.cell_vertices), np.asarray(mesh.vertices).copy()
    for c, k in ((9, 0), (44, 2)):  # cell 9 is in the last column
        a, b = ring[c, k], ring[c, k + 1]
        step = mesh.minimum_image(jnp.asarray(pos[b] - pos[a]))
        pos[b] = pos[a] + 0.05 * np.asarray(step)
    out = t1_pass(dataclasses.replace(mesh, vertices=jnp.asarray(pos, jnp.float32)), 0.1, 0.3)
    assert int(out.count) == 2
    return out.mesh


def test_after_t1_transitions_the_padded_rings_still_match_the_geometric_order():
    mesh = t1_stripe()
    assert set(np.asarray(mesh.cell_sides).tolist()) == {5, 6, 7}
    phi = np.random.default_rng(9).uniform(-np.pi, np.pi, 80)
    w = np.asarray(pt.winding_numbers(phi, mesh))
    np.testing.assert_array_equal(w, geometric_winding(phi, mesh))
    assert int(np.sum(w)) == 0


def test_boundary_and_dead_slots_give_no_charge():
    mesh = jt.tissue.stripe(6, 10, cell_capacity=70)
    phi = np.random.default_rng(6).uniform(-np.pi, np.pi, 70)
    w = np.asarray(pt.winding_numbers(phi, mesh))
    assert np.all(w[np.asarray(mesh.pinned)] == 0) and np.any(w != 0)
    garbage = phi.copy()
    garbage[60:] = np.nan
    np.testing.assert_array_equal(pt.winding_numbers(garbage, mesh), w)
    assert np.all(w[~np.asarray(mesh.vertex_alive)] == 0)


# --- jit, errors, figure ---


def test_under_jit_equal_to_eager():
    rng = np.random.default_rng(8)
    centres = jt.hex_centres(6, 8)
    x = rng.normal(size=(2, 48))
    alive = rng.random(48) > 0.2
    pairs = [
        (jax.jit(pt.order_parameter_series), pt.order_parameter_series, (x, alive)),
        (jax.jit(pt.phase_distribution, static_argnames="bins"),
         pt.phase_distribution, (x, 10, alive)),
        (jax.jit(pt.spatial_correlation, static_argnames=("box", "bins")),
         pt.spatial_correlation, (x, centres, (8 * np.sqrt(3), None), 8, 5.0, alive)),
        (jax.jit(pt.spatial_correlation, static_argnames=("box", "bins")),
         pt.spatial_correlation, (x, centres, None, 8, None, alive)),
        (jax.jit(pt.dominant_wavelength, static_argnames=("box", "lambda_min", "n_k")),
         pt.dominant_wavelength, (x, centres, (8 * np.sqrt(3), None), alive)),
        (jax.jit(pt.correlation_length), pt.correlation_length,
         (np.linspace(0.1, 3, 10), np.exp(-np.linspace(0.1, 3, 10)))),
        (jax.jit(pt.count_cores), pt.count_cores, (np.array([[0, 1, -1, 1]]),)),
    ]
    for jitted, eager, args in pairs:
        for a, b in zip(jax.tree.leaves(jitted(*args)), jax.tree.leaves(eager(*args))):
            np.testing.assert_allclose(np.asarray(a), np.asarray(b), rtol=1e-5, atol=1e-6)


def test_under_vmap_equal_to_a_loop():
    rng = np.random.default_rng(10)
    centres = jt.hex_centres(6, 8)
    phi = rng.uniform(-np.pi, np.pi, (3, 4, 48))  # (seed, frame, cell)
    for fn in (pt.order_parameter_series, lambda p: pt.phase_distribution(p, 8),
               lambda p: pt.spatial_correlation(p, centres, None, 6, 4.0),
               lambda p: pt.dominant_wavelength(jnp.cos(p), centres, n_k=16)):
        batched = jax.vmap(fn)(phi)
        for i in range(3):
            for a, b in zip(jax.tree.leaves(batched), jax.tree.leaves(fn(phi[i]))):
                np.testing.assert_allclose(np.asarray(a)[i], np.asarray(b), rtol=1e-5,
                                           atol=1e-6)
    # Stacked meshes, one per frame of a tissue that went through T1s, each with its phases.
    meshes = [jt.tissue.stripe(8, 10, "periodic"), t1_stripe()]
    stacked = jax.tree.map(lambda *a: jnp.stack(a), *meshes)
    phases = rng.uniform(-np.pi, np.pi, (2, 80))
    w = jax.vmap(pt.winding_numbers)(phases, stacked)
    for t in range(2):
        np.testing.assert_array_equal(w[t], pt.winding_numbers(phases[t], meshes[t]))
    assert np.any(np.asarray(stacked.cell_sides[0]) != np.asarray(stacked.cell_sides[1]))


def test_bad_input_names_the_argument():
    centres = jt.hex_centres(4, 4)
    x = np.zeros((2, 16))
    cases = [
        (lambda: pt.order_parameter_series(np.zeros(16)), "phi"),
        (lambda: pt.order_parameter_series(x, np.ones(5, bool)), "alive"),
        (lambda: pt.phase_distribution(x, bins=0), "bins"),
        (lambda: pt.phase_distribution(x, bins=2.5), "bins"),
        (lambda: pt.spatial_correlation(x, centres[:5]), "centres"),
        (lambda: pt.spatial_correlation(x, centres, box=(-1.0, None)), "box"),
        (lambda: pt.spatial_correlation(x, centres, box=(3.0,)), "box"),
        (lambda: pt.spatial_correlation(x, centres, r_max=-2.0), "r_max"),
        (lambda: pt.spatial_correlation(np.zeros((2, 3, 16)), centres), "x"),
        (lambda: pt.dominant_wavelength(x, centres, lambda_min=0.0), "lambda_min"),
        (lambda: pt.dominant_wavelength(x, centres, n_k=0), "n_k"),
        (lambda: pt.correlation_length(np.zeros(3), np.zeros(4)), "r and c"),
        (lambda: pt.winding_numbers(np.zeros(15), jt.tissue.stripe(4, 4)), "phi"),
        (lambda: pt.count_cores(np.zeros((1, 2, 3), int)), "winding"),
    ]
    for call, name in cases:
        with pytest.raises(ParameterError, match=name):
            call()


def test_phase_distribution_figure_puts_the_phase_upwards(tmp_path):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.image as mpimg

    from jaxtissue.plotting import plot_phase_distribution

    times = np.arange(40) * 0.5
    rows = {}
    for phi0 in (np.pi / 2, -np.pi / 2):
        edges, density = pt.phase_distribution(np.full((40, 50), phi0), bins=24)
        path = plot_phase_distribution(tmp_path / f"p{phi0:+.1f}.png", times, edges, density,
                                       title="planted")
        image = mpimg.imread(path)[..., :3]
        # The one bright (yellow, viridis' top) row of cells: where the density is.
        bright = (image[..., 0] > 0.9) & (image[..., 1] > 0.8) & (image[..., 2] < 0.3)
        rows[phi0] = np.flatnonzero(bright.sum(axis=1) > 0.3 * image.shape[1]).mean()
    # Image rows count downwards, so the higher phase draws nearer the top.
    assert rows[np.pi / 2] < rows[-np.pi / 2]
    with pytest.raises(ParameterError, match="density"):
        plot_phase_distribution(tmp_path / "bad.png", times[:3], edges, density)
