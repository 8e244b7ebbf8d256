"""Periodic orbits by Newton shooting and the stability of the synchronous orbit per spatial
mode (docs/model.md section 11), checked against direct runs, a second eigen-solver, the Hopf
normal form and long simulations."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxtissue as jt
from jaxtissue import dde, orbits
from jaxtissue.bifurcation import lone_cell_rightmost_root
from jaxtissue.cli import main
from jaxtissue.coupled import start
from jaxtissue.io import read_csv

# A coarse grid keeps the compilations small; every comparison below uses the same grid on
# both sides, or is far above its O(dt^4) error.
M = 60
# Fig. 3 kinetics with the T loop weakened (the fig3a-audited scenario): the tissue oscillates.
AUDITED = dict(A=500.0, A_T=4.0)


@pytest.fixture(scope="module")
def audited():
    p = jt.KineticParams(**AUDITED)
    return p, jt.periodic_orbit(p, steps_per_delay=M)


def _hopf_A(b=5.0, tau=6.0):
    """A at the lone cell's Hopf point, by bisection on the sign of the rightmost root."""
    with jax.enable_x64(True):
        root = jax.jit(lambda a: lone_cell_rightmost_root(
            jt.KineticParams(A=a, B=jnp.float64(b), tau=jnp.float64(tau))).real)
        lo, hi = 20.0, 500.0
        for _ in range(50):
            mid = 0.5 * (lo + hi)
            lo, hi = (mid, hi) if float(root(jnp.float64(mid))) < 0 else (lo, mid)
        freq = abs(complex(jax.jit(lone_cell_rightmost_root)(
            jt.KineticParams(A=jnp.float64(hi))).imag))
    return 0.5 * (lo + hi), freq


def _crossing_period(t, x, level, count):
    """Mean spacing of the last ``count`` upward crossings of ``level`` (linear in between)."""
    c = x - level
    i = np.flatnonzero((c[:-1] < 0) & (c[1:] >= 0))
    times = t[i] - c[i] * (t[i + 1] - t[i]) / (c[i + 1] - c[i])
    return float(np.mean(np.diff(times[-count - 1:])))


def _lone_table():
    """One cell without neighbours: the uniform tissue's one-cell equations."""
    return jt.Neighbours(jnp.zeros((1, 1), jnp.int32), jnp.zeros((1, 1)))


def test_neutral_multiplier_jit_and_arnoldi(audited):
    p, orbit = audited
    assert orbit.residual < 1e-9
    mu0 = jt.floquet_multipliers(orbit, p, 0.0)
    # The phase mode of the uniform tissue: multiplier 1.
    assert np.min(np.abs(mu0 - 1.0)) < 1e-6
    # Dense matrix under jit against ARPACK's Arnoldi on the matrix-free product.
    with jax.enable_x64(True):
        dense = jax.jit(lambda k: orbits.monodromy(orbit, jt.params.as_float64(p), k))(-0.2)
        mu_jit = np.linalg.eigvals(np.asarray(dense))
    mu_jit = mu_jit[np.argsort(-np.abs(mu_jit))][:4]
    mu_arn = jt.floquet_multipliers(orbit, p, -0.2, method="arnoldi", count=4)
    np.testing.assert_allclose(np.abs(mu_jit), np.abs(mu_arn), rtol=1e-8)
    res = jt.sync_stability(p, [-0.2, 0.0], orbit=orbit)
    assert abs(res.neutral[1] - 1) < 1e-6 and np.isnan(res.neutral[0])
    # At kappa = 0 the leading reported multiplier is the largest non-trivial one.
    np.testing.assert_allclose(abs(res.leading[1]), np.sort(np.abs(mu0))[-2], rtol=1e-12)
    np.testing.assert_allclose(res.growth[0], np.log(np.abs(mu_arn[0])) / orbit.period,
                               rtol=1e-8)


def test_growth_matches_direct_ring_runs(audited):
    p, orbit = audited
    n = 8
    res = jt.sync_stability(p, [-0.2], modes=orbits.ring_neighbours(n), orbit=orbit)
    mu = 2 * (1 - np.cos(2 * np.pi * np.arange(n // 2 + 1) / n))
    np.testing.assert_allclose(res.mode_kappa, -float(p.alpha) * mu, atol=1e-9)
    for k in (1, 4):
        direct = orbits.ring_growth(p, orbit, n, k, periods=8)
        np.testing.assert_allclose(direct.kappa, res.mode_kappa[k], atol=1e-9)
        assert abs(direct.growth - res.mode_growth[k]) <= 0.05 * abs(res.mode_growth[k])
    # Strong transport (alpha = 1, kappa = -4): where Lambda saturates in kappa. The orbit
    # does not depend on alpha.
    q = p.replace(alpha=1.0)
    direct = orbits.ring_growth(q, orbit, 4, 2, periods=8)
    lam = jt.sync_stability(q, [direct.kappa], orbit=orbit).growth[0]
    assert abs(direct.growth - lam) <= 0.05 * abs(lam)


def test_period_against_long_simulation(audited):
    p, orbit = audited
    with jax.enable_x64(True):
        q = jt.params.as_float64(p)
        y = jt.steady_state(q)
        # Half the orbit's step: the simulation is not the shooting's discretisation.
        dt = orbit.dt / 2
        t1 = 100 * float(p.tau)
        ts = np.arange(int(round(t1 / dt)) + 1) * dt
        sol = dde.solve(jt.tissue_rhs, (jnp.full(1, 1.5 * y.x), jnp.full(1, y.theta)),
                        float(p.tau), (q, _lone_table()), t1=t1, dt=dt, ts=ts)
    x = np.asarray(sol.ys[0][:, 0])
    period = _crossing_period(ts, x, float(np.mean(x[ts > t1 / 2])), 10)
    np.testing.assert_allclose(orbit.period, period, rtol=2e-5)
    # The orbit's samples over one period lie on the simulated cycle.
    assert abs(np.ptp(x[ts > t1 - 2 * period]) - orbit.amplitude) < 1e-3 * orbit.amplitude


def test_start_across_hopf():
    a_h, omega = _hopf_A()
    alive = np.ones(5, bool)
    small = {}
    for a in (0.9 * a_h, 0.999 * a_h, 1.001 * a_h, 1.004 * a_h, 500.0):
        p = jt.KineticParams(A=a)
        cycle = start.lone_cycle(p)
        # The batched callers' path: a simulation read by settled_cycle, then the start.
        x_star = float(jt.steady_state(p, lone=True).x)
        sim = dde.solve(jt.cell_rhs, 1.5 * x_star, 6.0, p, t1=60 * 6.0, dt=0.05,
                        ts=np.arange(7201) * 0.05)
        read = start.settled_cycle(np.asarray(sim.ts), np.asarray(sim.ys), x_star, 6.0)
        assert not read.exact
        x, theta = start.history_table(p, alive, jax.random.key(1), 0.05, read)
        assert x.shape == (121, 5) and np.all(np.isfinite(theta))
        if a < a_h:
            assert cycle.period is None
            assert np.all(np.abs(x / x_star - 1) < 10 * start.STEADY_NOISE)
            continue
        orbit = jt.periodic_orbit(p, lone=True, steps_per_delay=M)
        np.testing.assert_allclose(cycle.period, orbit.period, rtol=1e-6)
        # Each cell's history is the Newton orbit at some phase.
        grid = np.arange(0, orbit.period, 0.01)
        s = np.arange(121) * 0.05 - 6.0
        shifted = orbit.at(s[None, :] + grid[:, None])[0]          # (phases, 121)
        err = np.abs(shifted[:, :, None] - x[None, :, :]).max(axis=1)  # (phases, cells)
        assert np.all(err.min(axis=0) < 2e-3 * orbit.amplitude)
        if a < 1.01 * a_h:
            small[a] = orbit
    # Hopf normal form: period -> 2 pi / omega, amplitude ~ sqrt(A - A_H).
    (a1, o1), (a2, o2) = sorted(small.items())
    np.testing.assert_allclose(o1.period, 2 * np.pi / omega, rtol=2e-3)
    np.testing.assert_allclose(o2.amplitude / o1.amplitude, np.sqrt((a2 - a_h) / (a1 - a_h)),
                               rtol=0.05)


def test_bad_input(audited):
    p, orbit = audited
    with pytest.raises(jt.ParameterError, match="kappa"):
        jt.floquet_multipliers(orbit, p, 0.1)
    with pytest.raises(jt.ParameterError, match="kappa"):
        jt.sync_stability(p, [np.nan], orbit=orbit)
    with pytest.raises(jt.ParameterError, match="steady state is stable"):
        jt.periodic_orbit(jt.KineticParams(A=20.0), lone=True, steps_per_delay=M)
    with pytest.raises(jt.ParameterError, match="steps_per_delay"):
        jt.periodic_orbit(p, steps_per_delay=2)
    with pytest.raises(jt.ParameterError, match="bounds"):
        jt.continue_orbit(p, "A", (600.0, 1000.0))
    # A mode so stiff that the orbit's RK4 step would make its decay look like growth.
    stiff = -3.0 / orbit.dt
    with pytest.raises(jt.ParameterError, match="steps_per_delay >= "):
        jt.sync_stability(p, [stiff], orbit=orbit)


def test_cli_sync(tmp_path, audited):
    assert main(["stability", "--sync", "--set", "A_T=4", "--rows", "2", "--cols", "3",
                 "--points", "4", "--steps-per-delay", str(M), "--out", str(tmp_path)]) == 0
    table = read_csv(tmp_path / "sync_stability.csv")
    modes = read_csv(tmp_path / "sync_modes.csv")
    p, orbit = audited
    np.testing.assert_allclose(table["kappa"], np.linspace(-0.45, 0, 4), atol=1e-12)
    np.testing.assert_allclose(table["Lambda"], np.log(table["modulus"]) / orbit.period,
                               rtol=1e-10)
    mu = np.unique(np.round(-np.linalg.eigvalsh(jt.neighbours.laplacian(jt.hex_neighbours(2, 3))),
                            9))
    np.testing.assert_allclose(modes["mu"], np.clip(mu, 0, None), atol=1e-9)
    check = jt.sync_stability(p, modes["kappa"][1:2], orbit=orbit)
    np.testing.assert_allclose(modes["Lambda"][1], check.growth[0], rtol=1e-8)
    assert (tmp_path / "sync_stability.png").read_bytes()[:4] == b"\x89PNG"
    assert (tmp_path / "run.json").exists()
    # The printed fig3 numbers (A_T = 500) have a stable uniform state: no orbit, one line.
    assert main(["stability", "--sync", "--rows", "2", "--cols", "3", "--points", "2",
                 "--out", str(tmp_path)]) == 2


@pytest.mark.slow
def test_continuation_ends_at_hopf():
    a_h, _ = _hopf_A()
    branch = jt.continue_orbit(jt.KineticParams(A=300.0), "A", (50.0, 600.0), lone=True,
                               steps_per_delay=40)
    assert branch.ends == ("bound", "bound")
    end = int(np.argmin(branch.amplitude))
    # a = 1e-3 sits (1e-3)^2-close to Hopf in A, far below the check.
    np.testing.assert_allclose(branch.values[end], a_h, rtol=1e-3)
    np.testing.assert_allclose(branch.values.max(), 600.0, rtol=1e-12)
    mid = jt.periodic_orbit(jt.KineticParams(A=float(branch.values[len(branch.values) // 2])),
                            lone=True, steps_per_delay=40)
    np.testing.assert_allclose(branch.period[len(branch.values) // 2], mid.period, rtol=1e-8)
