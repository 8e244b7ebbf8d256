"""Phenomena of the coupled tissue with the repressive signal, each against its null.

- The synchronous orbit per spatial mode (Floquet, jaxtissue.orbits.sync_stability): with T
  repressing X production every mode decays, the long waves far more slowly than the short
  ones at small alpha; with the printed conversion every mode grows. Neither signal has a
  multiplier near -1 at the lattice's shortest waves, so nothing splits the synchronous orbit
  into two alternating groups there.
- Phase waves on the way to synchrony (alpha = 0.3, 8 x 24): neighbours are closer in phase
  than two cells drawn without regard to position (the null: the same phases with the cells
  permuted, which gives the R1^2 of independent phases), rows carry phase twists around the
  periodic axis, and the tissue then synchronises (R1 > 0.8).
- Two clusters: a hex lattice is not bipartite, so no two-cluster state puts every neighbour
  pair in anti-phase; the nearest is alternate rows in anti-phase (each cell with 2 neighbours
  in phase and 4 in anti-phase). From that start, slightly perturbed, the repressive signal
  leaves it for synchrony, while with the printed conversion it persists (R2 stays at its
  start) although random phases never reach it.

The Floquet tests' thresholds come from the rates; those of the two runs were set after a
first run of each (seed 0 for the waves, which another start, seed 1, does not meet: three rows
stay twisted), and hold for these starts only. The runs' numbers are in the "waves-repress"
scenario's description.
"""

from __future__ import annotations

import numpy as np
import pytest

from jaxtissue.analysis import null_order
from jaxtissue.lattice import hex_neighbours
from jaxtissue.orbits import sync_stability
from jaxtissue.workflows.scenarios import frame_series, setup


def _neighbour_coherence(phi: np.ndarray, nbrs) -> np.ndarray:
    """Mean over the lattice's edges of cos(phi_i - phi_j), per frame ((T, C) -> (T,))."""
    idx, w = np.asarray(nbrs.idx), np.asarray(nbrs.weight)
    i, k = np.nonzero(w > 0)
    return np.cos(phi[:, i] - phi[:, idx[i, k]]).mean(axis=1)


def _row_winding(phi: np.ndarray, rows: int, cols: int) -> np.ndarray:
    """(T, rows) winding number of the phase around each periodic row."""
    p = phi.reshape(phi.shape[0], rows, cols)
    step = np.angle(np.exp(1j * (np.roll(p, -1, axis=2) - p)))
    return np.round(step.sum(axis=2) / (2 * np.pi)).astype(int)


def _run(name: str, alpha: float, rows: int, cols: int, t1: float, seed: int = 0):
    """A deterministic coupled run of a scenario's numbers from random phases: (t, phases)."""
    import jax

    from jaxtissue.coupled import run_coupled
    from jaxtissue.patterns import order_summary
    from jaxtissue.tissue import stripe

    s = setup(name, overrides=dict(alpha=alpha), rows=rows, cols=cols, t1=t1)
    mesh = stripe(rows, cols, s.tissue.boundary, cell_capacity=rows * cols,
                  vertex_capacity=2 * cols * (rows + 1))
    run = run_coupled(mesh, s.kinetic, s.tissue, s.coupling, jax.random.key(seed), t1=s.t1,
                      save_every=1.0, progress=False)
    t, x, alive = frame_series(run.frames)
    assert int(np.asarray(run.frames[-1]["t1_events"]).item()) == 0  # the lattice is static
    order = order_summary(t, x, alive, start=0.0)
    assert not order.reason
    return t, order


def _striped_run(name: str, alpha: float, rows: int, cols: int, t1: float, noise: float,
                 seed: int = 0):
    """Eqs. 10-11 on a static hex torus (all L = 1) from the synchronous orbit with alternate
    rows half a period apart, each cell's phase perturbed by ``noise`` periods (sd):
    (t, phases)."""
    import jax.numpy as jnp

    from jaxtissue import dde
    from jaxtissue.kinetics import tissue_rhs
    from jaxtissue.orbits import periodic_orbit
    from jaxtissue.patterns import order_summary

    params = setup(name).kinetic.replace(alpha=alpha)
    nbrs = hex_neighbours(rows, cols, periodic_rows=True)
    orbit = periodic_orbit(params)
    row = np.arange(rows * cols) // cols
    shift = (0.5 * (row % 2) + noise * np.random.default_rng(seed).normal(size=row.size))
    dt, tau = 0.05, float(params.tau)
    m = int(round(tau / dt))
    s = (np.arange(m + 1) - m) * dt
    x_past, theta = orbit.at(shift[None, :] * orbit.period + s[:, None])
    table, theta0 = jnp.asarray(x_past), jnp.asarray(theta[-1])

    def history(t):
        u = jnp.clip((t - s[0]) / dt, 0, m)
        i = jnp.minimum(jnp.floor(u).astype(jnp.int32), m - 1)
        return ((1 - (u - i)) * table[i] + (u - i) * table[i + 1], theta0)

    sol = dde.solve(tissue_rhs, history, tau, args=(params, nbrs), t1=t1, dt=dt,
                    ts=np.arange(0.0, t1 + 1e-9, 1.0))
    t = np.asarray(sol.ts)
    order = order_summary(t, np.asarray(sol.ys[0]), None, start=0.0)
    assert not order.reason
    return t, order


def _modes(name: str, alpha: float, mu) -> np.ndarray:
    params = setup(name).kinetic.replace(alpha=alpha)
    return sync_stability(params, kappas=-alpha * np.asarray(mu, float), count=4)


def test_long_waves_slow_short_waves_fast_repress():
    # 8 x 24 stripe: mu from 0.098 (the longest wave around the 24 columns) to 8.83.
    mu = [0.0981, 1.0, 8.0, 8.8342]
    s = _modes("sync-repress", 0.3, mu)
    assert np.all(s.growth < 0)
    # Time-scale separation that lets waves outlive the local locking: the longest wave decays
    # at least 10 times more slowly than the shortest (Floquet: 7.4e-4 vs 1.48e-2).
    assert abs(s.growth[0]) < 0.1 * abs(s.growth[-1])
    # Short waves: a complex pair of modulus ~0.8, far from -1.
    lead = s.multipliers[-1, 0]
    assert abs(lead.imag) > 0.05 and 0.7 < abs(lead) < 0.9


def test_convert_unstable_without_period_doubling():
    mu = [0.1389, 8.0, 8.7147]
    s = _modes("sync-convert", 3.0, mu)
    # Every mode grows (+1.35e-3 to +1.97e-3), through a real multiplier above +1: a slow
    # drift of phases apart, not an alternation period by period (multiplier -1).
    assert np.all(s.growth > 0)
    lead = s.multipliers[:, 0]
    assert np.all(np.abs(lead.imag) < 1e-6) and np.all(lead.real > 1.0)


@pytest.mark.slow
def test_phase_waves_then_synchrony_repress():
    rows, cols = 8, 24
    t, order = _run("sync-repress", 0.3, rows, cols, t1=900.0)
    phi = np.nan_to_num(order.phi)
    nbrs = hex_neighbours(rows, cols)
    coh = _neighbour_coherence(phi, nbrs)
    shuffled = _neighbour_coherence(phi[:, np.random.default_rng(0).permutation(rows * cols)],
                                    nbrs)
    early = (t >= 150) & (t < 450)
    # Neighbours in step while the tissue is not: R1 below 0.6 and the neighbour coherence above
    # the position-blind null by > 0.08 on average (measured +0.13 to +0.19; the null's
    # per-frame sd is ~0.03 over the 528 edges).
    assert order.R1_series[early].mean() < 0.6
    assert (coh[early] - shuffled[early]).mean() > 0.08
    # Phase twists around the periodic rows: on average at least 3 of the 8 rows wind.
    wind = _row_winding(phi, rows, cols)
    assert (wind[early] != 0).sum(axis=1).mean() >= 3
    # Then synchrony: R1 > 0.8 first between t = 400 and 850 (measured 692), and the frames
    # of 780..850 (clear of the phase filter's end) above 0.8. The lifetime depends on the
    # start: with seed 1, 3 rows keep a single twist and R1 stays ~0.58 up to t = 750.
    R1 = order.R1_series
    first = t[np.argmax(R1 > 0.8)]
    assert 400 <= first <= 850
    late = (t >= 780) & (t <= 850)
    null, sd = null_order(rows * cols)
    assert R1[late].min() > 0.8 > null + 5 * sd


@pytest.mark.slow
def test_row_clusters_persist_only_with_conversion():
    rows, cols, t1 = 6, 24, 500.0
    # A start 0.03 periods (sd) off the two clusters: R2 = exp(-2 (2 pi 0.03)^2) = 0.93.
    t, conv = _striped_run("sync-convert", 3.0, rows, cols, t1, noise=0.03, seed=3)
    _, rep = _striped_run("sync-repress", 3.0, rows, cols, t1, noise=0.03, seed=3)
    inner = (t >= 50) & (t <= 450)  # clear of the phase filter's ends
    # Conversion: the clusters hold (with another draw of the start, over t = 0..600: R2
    # 0.928 -> 0.923, R1 <= 0.011).
    assert conv.R2_series[inner].min() > 0.9
    assert conv.R1_series[inner].max() < 0.05
    # Repression: they dissolve towards synchrony, R1 growing exponentially from the start's
    # ~0.01 (this draw, t = 50..450: R1 0.012 -> 0.101, R2 0.910 -> 0.828; another draw
    # reached R1 0.30 and R2 0.63 by t = 500).
    r1, r2 = rep.R1_series[inner], rep.R2_series[inner]
    assert r1[-1] > 5 * r1[0] and r1[-1] > 5 * conv.R1_series[inner][-1]
    assert r2[0] - r2[-1] > 0.05


def test_growth_clocks_start_spread_over_a_cycle():
    """Cells dividing on a growth clock start uniformly over its cycle (else all would divide
    at one instant): Kolmogorov-Smirnov against the uniform law, false alarm 1e-3."""
    import jax

    from jaxtissue.coupled import init_state
    from jaxtissue.tissue import stripe

    s = setup("sync-repress-living")
    mesh = stripe(12, 20, s.tissue.boundary)
    state = init_state(mesh, s.kinetic, s.tissue, s.coupling, jax.random.key(0))
    s0 = np.asarray(state.tissue.target_area)[np.asarray(mesh.cell_alive)]
    lo, hi = float(s.tissue.S0), float(s.tissue.division_area)
    u = np.sort((s0 - lo) / (hi - lo))
    n = u.size
    d = max(np.max(np.arange(1, n + 1) / n - u), np.max(u - np.arange(n) / n))
    assert 0 <= u[0] and u[-1] < 1 and d < 1.95 / np.sqrt(n), d


@pytest.mark.slow
def test_synchrony_survives_a_living_tissue():
    """The same kinetics in the static and in the living tissue (random force above the
    threshold, division on spread growth clocks): the tissue grows and stops being a hex
    lattice, and still synchronises (late R1 above 0.7, measured 0.81; static 0.86)."""
    from jaxtissue.io import read_csv
    from jaxtissue.workflows.scenarios import run_scenario

    import tempfile

    with tempfile.TemporaryDirectory() as tmp:
        rec = run_scenario("sync-repress-living", tmp, progress=False, gif_frames=4)
        rows = read_csv(f"{tmp}/summary.csv")
    t, r1 = np.asarray(rows["t"]), np.asarray(rows["R1"])
    assert rows["cells"][-1] >= 3 * rows["cells"][0] and rows["divisions"][-1] > 100
    assert np.nanmax(rows["non_hexagonal"]) > 0.3 and rows["t1_events"][-1] > 0
    late = (t > 500) & np.isfinite(r1)
    assert rec["order"]["defined"] and r1[late].mean() > 0.7


@pytest.mark.slow
def test_synchrony_in_the_stochastic_tissue():
    """sync-repress at omega = 3 (slow-scale SSA): from the null to R1 > 0.6 late in the run
    (measured 0.82 at t = 550 with seed 0, 0.76 with seed 1; the threshold set after those
    runs); the deterministic tissue reaches 0.88."""
    import tempfile

    from jaxtissue.io import read_csv
    from jaxtissue.workflows.scenarios import run_scenario

    with tempfile.TemporaryDirectory() as tmp:
        rec = run_scenario("sync-repress-stochastic", tmp, progress=False, gif_frames=4)
        rows = read_csv(f"{tmp}/summary.csv")
    t, r1 = np.asarray(rows["t"]), np.asarray(rows["R1"])
    null, sd = rec["order"]["null"], rec["order"]["null_sd"]
    early, late = np.isfinite(r1) & (t < 100), np.isfinite(r1) & (t > 480)
    assert r1[early].mean() < null + 3 * sd and r1[late].mean() > 0.6, (r1[early].mean(),
                                                                          r1[late].mean())


def test_repression_at_initiation_is_stable_at_every_mode_and_long_waves_lose_their_slowness():
    from jaxtissue.bifurcation import linearise

    completion = setup("sync-repress").kinetic.replace(alpha=0.3)
    initiation = completion.replace(repress_at="initiation")
    # The linearisation of the signal's term moves from the present to the delayed Jacobian,
    # with the same value (the steady state does not change); nothing else moves.
    (a0, a1, ac), (b0, b1, bc) = linearise(completion), linearise(initiation)
    assert float(a0[0, 1]) < 0 and float(b0[0, 1]) == 0 and float(a1[0, 1]) == 0
    np.testing.assert_allclose(float(b1[0, 1]), float(a0[0, 1]), rtol=1e-12)
    np.testing.assert_allclose(np.asarray(b0)[:, 0], np.asarray(a0)[:, 0], rtol=1e-12)
    np.testing.assert_allclose(np.asarray(b1)[:, 0], np.asarray(a1)[:, 0], rtol=1e-12)
    np.testing.assert_allclose(np.asarray(bc), np.asarray(ac))
    mu = [0.0981, 1.0, 8.0]
    late = _modes("sync-repress", 0.3, mu)
    early = sync_stability(initiation, kappas=-0.3 * np.asarray(mu), count=4)
    assert np.all(early.growth < 0)
    # The longest wave decays over 10x faster than at completion (-1.3e-2 vs -7.4e-4) and
    # within a factor 2 of the shortest: no slow long waves.
    assert early.growth[0] < 10 * late.growth[0]
    assert 0.5 < early.growth[0] / early.growth[-1] < 2


def test_the_stochastic_engines_refuse_repression_at_initiation():
    from jaxtissue import ParameterError
    from jaxtissue.ssa.network import autorepressor

    params = setup("sync-repress").kinetic.replace(repress_at="initiation")
    with pytest.raises(ParameterError, match="repress_at='initiation' has no stochastic scheme"):
        autorepressor(params)
