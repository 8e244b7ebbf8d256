"""Linear-noise spectra per spatial mode (jaxtissue.linear_noise) against independent results:
the lone cell's closed form, a Lyapunov equation where there is no delay, a direct simulation
of the linear delay equation with noise, a numpy evaluation of the transfer matrix, and the
stochastic tissue (slow-scale SSA on a static stripe) at large omega."""

import types

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import scipy.linalg

import jaxtissue as jt
from jaxtissue import coupled as cp
from jaxtissue import linear_noise as ln
from jaxtissue.params import as_float64
from jaxtissue.errors import ParameterError
from jaxtissue.tissue import stripe

# Below Hopf on every mode, with the T loop carrying almost all of the X production (the
# uniform mode's variance is ~1.7 times that of the fast-exchanging modes) and transport fast
# enough (alpha |mu| up to 12 against B_T = 2) that the modes differ; found by a scan for the
# fastest decorrelation (rightmost root -0.41), which makes the stochastic test affordable.
TISSUE = dict(N=1, A=20.0, A_T=100.0, B_T=2.0, alpha=1.5, kpd=200.0, kp1=1000.0)
# A delay that matters: p/B = 0.32, rightmost root -0.14 +- 0.37i, and a T loop.
DELAYED = dict(N=1, A_T=50.0, B_T=1.0, alpha=0.5)


def _p(**kw):
    return as_float64(jt.preset("fig4", **kw))


def _hand_jacobians(p, kappa):
    """J0 + kappa E and J1 of Eqs. 10-11 at the uniform state, written out by hand, and g."""
    ss = jt.steady_state(p)
    x = float(ss.x)
    g = 1.0 + 4.0 * float(p.c) * x
    K, sig = float(p.K), float(p.sigma)
    gain = 2.0 * float(p.A) * K * x / (1.0 + K * x * x) ** 2
    slope = float(p.N) * float(p.A_T) * sig / (1.0 + sig * x) ** 2
    j0 = np.array([[-float(p.B) / g, float(p.B_T) / g], [slope, -float(p.B_T) + kappa]])
    j1 = np.array([[-gain / g, 0.0], [0.0, 0.0]])
    return j0, j1, g, x, float(ss.theta)


def _reaction_noise(p, x, theta):
    """sum_r rate_r nu_r nu_r^T / Omega over the slow reactions of (y, theta), from the list."""
    reactions = [  # (rate at the steady state, jump of (y, theta))
        (float(p.A) / (1.0 + float(p.K) * x * x), (1, 0)),                  # delayed production
        (float(p.B) * x, (-1, 0)),                                            # degradation
        (float(p.N) * float(p.A_T) * float(p.sigma) * x / (1 + float(p.sigma) * x), (0, 1)),
        (float(p.B_T) * theta, (1, -1)),                                      # conversion T -> X
    ]
    return sum(r * np.outer(nu, nu) for r, nu in reactions) / float(p.omega)


def test_without_T_every_mode_has_the_lone_cell_spectrum():
    w = np.linspace(0.0, 4.0, 41)
    mu = np.array([0.0, -1.0, -9.0])
    with jax.enable_x64(True):
        for kw in (dict(N=0, A_T=0.0), dict(N=1, A_T=0.0)):
            p = _p(**kw, omega=7.0)
            s = np.asarray(jax.jit(ln.mode_noise_spectrum)(p, mu, w))
            lone = np.asarray(jax.jit(jt.lna_spectrum)(p, w))
            np.testing.assert_allclose(s, np.broadcast_to(lone, s.shape), rtol=1e-12)


def test_noise_covariance_is_the_reaction_lists():
    with jax.enable_x64(True):
        for kw in (TISSUE, DELAYED):
            p = _p(**kw, omega=3.0)
            _, _, _, x, theta = _hand_jacobians(p, 0.0)
            q = np.asarray(ln.slow_noise_covariance(p, [0.0, -2.0], transport_noise=True))
            ref = _reaction_noise(p, x, theta)
            np.testing.assert_allclose(q[0], ref, rtol=1e-12)
            hop = ref + np.diag([0.0, 2.0 * float(p.alpha) * 2.0 * theta / 3.0])
            np.testing.assert_allclose(q[1], hop, rtol=1e-12)


def test_without_delayed_feedback_the_variances_solve_the_lyapunov_equation():
    # kp1 = 0: no repression, so no delayed term, and each mode is an Ornstein-Uhlenbeck
    # process dz = A z dt + G^-1 dW with A, G written out by hand: P solves A P + P A^T + Q' = 0.
    p_kw = dict(TISSUE, kp1=0.0)
    with jax.enable_x64(True):
        p = _p(**p_kw, omega=5.0)
        mu = np.array([0.0, -1.5, -8.0])
        var = np.asarray(ln.mode_variance(p, mu))
        w = np.linspace(0.0, 400.0, 400001)
        sm = np.asarray(ln.mode_spectral_matrix(p, mu, w))
        for k, m in enumerate(mu):
            j0, _, g, x, theta = _hand_jacobians(p, float(p.alpha) * m)
            gi = np.diag([1.0 / g, 1.0])
            P = scipy.linalg.solve_continuous_lyapunov(j0, -gi @ _reaction_noise(p, x, theta) @ gi)
            np.testing.assert_allclose(var[k], P[0, 0], rtol=1e-8)
            # theta's variance and the x-theta covariance from the matrix (tails ~ 1/w^2).
            tail = sm[k, -1].real * w[-1]
            integral = np.trapezoid(sm[k].real, w, axis=0) + tail
            np.testing.assert_allclose(integral, P, rtol=2e-4, atol=1e-6 * P[1, 1])


def test_spectral_matrix_equals_an_independent_numpy_transfer_matrix():
    w = np.linspace(0.0, 3.0, 31)
    mu = np.array([0.0, -2.0, -7.0])
    with jax.enable_x64(True):
        p = _p(**DELAYED, omega=10.0)
        sm = np.asarray(ln.mode_spectral_matrix(p, mu, w, transport_noise=True))
        for k, m in enumerate(mu):
            j0, j1, g, x, theta = _hand_jacobians(p, float(p.alpha) * m)
            gi = np.diag([1.0 / g, 1.0])
            q = _reaction_noise(p, x, theta) + np.diag([0, 2 * float(p.alpha) * -m * theta / 10])
            for f, wf in enumerate(w):
                h = np.linalg.inv(1j * wf * np.eye(2) - j0 - j1 * np.exp(-1j * wf * float(p.tau)))
                ref = h @ gi @ q @ gi @ h.conj().T / np.pi
                np.testing.assert_allclose(sm[k, f], ref, rtol=1e-10, atol=1e-14)
        am = ln.most_amplified(p, mu, w, transport_noise=True)
        s = sm[..., 0, 0].real
        k, f = np.unravel_index(np.argmax(s), s.shape)
        assert int(am.mode) == k and float(am.omega) == w[f] and float(am.mu) == mu[k]
        np.testing.assert_allclose(np.asarray(am.peak_power), s.max(axis=1), rtol=1e-12)


def _simulate_linear_sdde(j0, j1, tau, qp, dt, steps, lanes, key, every):
    """Euler-Maruyama of dz = (J0 z + J1 z(t - tau)) dt + dW, <dW dW^T> = Q' dt, z(t <= 0) = 0;
    z[0] every ``every`` steps, (lanes, steps // every)."""
    lag = int(round(tau / dt))
    chol = np.linalg.cholesky(qp) * np.sqrt(dt)
    a = jnp.asarray(np.eye(2) + dt * j0)
    b = jnp.asarray(dt * j1)
    c = jnp.asarray(chol)

    def block(carry, k):
        ring, i = carry

        def one(carry, kk):
            ring, i = carry
            z = ring[:, i % (lag + 1)]
            zd = ring[:, (i + 1) % (lag + 1)]          # the oldest entry: z(t - tau)
            new = z @ a.T + zd @ b.T + jax.random.normal(kk, z.shape) @ c.T
            return (ring.at[:, (i + 1) % (lag + 1)].set(new), i + 1), None

        (ring, i), _ = jax.lax.scan(one, (ring, i), jax.random.split(k, every))
        return (ring, i), ring[:, i % (lag + 1), 0]

    ring = jnp.zeros((lanes, lag + 1, 2))
    _, out = jax.jit(lambda r, ks: jax.lax.scan(block, (r, 0), ks))(
        ring, jax.random.split(key, steps // every))
    return np.asarray(out).T


def test_spectrum_and_variance_match_a_direct_simulation_of_the_linear_delay_equation():
    # The linear SDDE of one mode integrated in time (independent of the frequency domain):
    # its variance and its Welch spectrum in four bands. Error bars from 64 independent
    # lanes; |z| < 4 (two-sided false alarm 6e-5 each, 5 checks per mode), plus the Euler
    # bias of the variance, O(dt x rate) ~ 1%, allowed as 1.5% (dt = 0.01).
    dt, every, burn = 0.01, 10, 500
    lanes, steps = 64, 400_000
    with jax.enable_x64(True):
        p = _p(**DELAYED, omega=1.0)
        for m in (0.0, -6.0):
            j0, j1, g, x, theta = _hand_jacobians(p, float(p.alpha) * m)
            gi = np.diag([1.0 / g, 1.0])
            qp = gi @ _reaction_noise(p, x, theta) @ gi
            z = _simulate_linear_sdde(j0, j1, float(p.tau), qp, dt, steps, lanes,
                                      jax.random.key(11 + int(-m)), every)[:, burn:]
            var = z.var(axis=1)
            pred = float(ln.mode_variance(p, [m])[0])
            err = var.std(ddof=1) / np.sqrt(lanes)
            assert abs(var.mean() - pred) < 4 * err + 0.015 * pred, (m, var.mean(), pred, err)
            sample = dt * every
            om, pw = jt.welch(z, sample, 40.0, axis=-1)
            _, expect = ln.welch_expectation(p, [m], sample, 40.0)
            pw, om = np.asarray(pw), np.asarray(om)
            for lo, hi in ((0.05, 0.25), (0.25, 0.5), (0.5, 1.0), (1.0, 3.0)):
                band = (om >= lo) & (om < hi)
                meas = pw[:, band].mean(axis=1)
                ref = expect[0, band].mean()
                e = meas.std(ddof=1) / np.sqrt(lanes)
                assert abs(meas.mean() - ref) < 4 * e + 0.015 * ref, (m, lo, meas.mean(), ref, e)


def test_welch_expectation_integrates_to_the_variance():
    # Parseval for the Hann window: summed over welch's bins, the expected power is the
    # expected window-weighted variance of a segment, i.e. the variance less what the
    # segment mean removes; for a long segment that is nearly the whole variance.
    with jax.enable_x64(True):
        p = _p(**TISSUE, omega=1.0)
        mu = np.array([0.0, -4.0])
        # Sampled every 1.0 (aliasing folds most of the spectrum; Parseval holds all the same),
        # a segment of 1000: the mean removal takes ~pi S(0) / 1000 ~ 0.5 %.
        om, ex = ln.welch_expectation(p, mu, 1.0, 1000.0, per_bin=16)
        var = np.asarray(ln.mode_variance(p, mu))
        total = ex.sum(axis=1) * (om[1] - om[0])
        np.testing.assert_allclose(total, var, rtol=0.01)
        assert np.all(total < var)


def test_functions_work_under_jit_vmap_and_grad():
    w = jnp.linspace(0.0, 2.0, 9)
    mu = jnp.array([0.0, -3.0])
    with jax.enable_x64(True):
        p = _p(**TISSUE, omega=2.0)
        eager = ln.mode_noise_spectrum(p, mu, w)
        np.testing.assert_allclose(jax.jit(ln.mode_noise_spectrum)(p, mu, w), eager, rtol=1e-12)
        stacked = jax.tree.map(lambda *a: jnp.stack(a), p, p.replace(B_T=3.0))
        batch = jax.vmap(ln.mode_noise_spectrum, in_axes=(0, None, None))(stacked, mu, w)
        np.testing.assert_allclose(batch[0], eager, rtol=1e-12)
        np.testing.assert_allclose(batch[1], ln.mode_noise_spectrum(p.replace(B_T=3.0), mu, w),
                                   rtol=1e-12)
        am = jax.jit(ln.most_amplified)(p, mu, w)
        assert int(am.mode) == int(ln.most_amplified(p, mu, w).mode)

        @jax.jit
        def total(bt):
            return ln.mode_variance(p.replace(B_T=bt), mu, n_quadrature=4097).sum()

        h = 1e-5
        fd = (total(2.0 + h) - total(2.0 - h)) / (2 * h)
        np.testing.assert_allclose(jax.jit(jax.grad(total))(2.0), fd, rtol=1e-6)


def test_spatial_modes_diagonalise_the_coupling_and_group_degenerate_modes():
    nbrs = jt.hex_neighbours(4, 6)
    modes = ln.spatial_modes(nbrs)
    v = modes.vectors
    np.testing.assert_allclose(v.T @ v, np.eye(24), atol=1e-12)
    lap = jt.neighbours.laplacian(nbrs)
    np.testing.assert_allclose(v @ np.diag(modes.mu) @ v.T, lap, atol=1e-10)
    np.testing.assert_allclose(-modes.bin_mu, jt.laplacian_modes(nbrs), atol=1e-6)
    assert modes.bin_size.sum() == 24 and modes.mu[0] == 0.0 and modes.bin_size[0] == 1
    np.testing.assert_allclose(modes.mu, modes.bin_mu[modes.bin], atol=1e-6)
    # The uniform mode's projection is sqrt(C) times the cell mean.
    x = np.random.default_rng(0).normal(size=(50, 24))
    a = ln.project_modes(x, modes)
    np.testing.assert_allclose(np.abs(a[:, 0]), np.abs((x - x.mean(0)).mean(1)) * np.sqrt(24))


def test_bad_input_raises_parameter_errors_naming_it():
    p = jt.preset("fig4", **TISSUE)
    with pytest.raises(ParameterError, match="mu must be <= 0"):
        ln.mode_noise_spectrum(p, [1.0], [0.5])
    with pytest.raises(ParameterError, match="mu must be finite"):
        ln.mode_noise_spectrum(p, [np.nan], [0.5])
    with pytest.raises(ParameterError, match="omega must be >= 0"):
        ln.mode_noise_spectrum(p, [0.0], [-0.5, 1.0])
    with pytest.raises(ParameterError, match="transport_dt=0.2"):
        ln.mode_noise_spectrum(p, [-8.0], [0.5], transport_dt=0.2)
    with pytest.raises(ParameterError, match="transport_dt must be > 0"):
        ln.mode_rate(p, [-1.0], transport_dt=-1.0)
    with pytest.raises(ParameterError, match="n_quadrature"):
        ln.mode_variance(p, [0.0], n_quadrature=100)
    with pytest.raises(ParameterError, match="segment_length"):
        ln.welch_expectation(p, [0.0], 1.0, 2.0)


# --- the stochastic tissue ---


def _stochastic_modes(omega, rows, cols, seeds, t1, burn, save_dt=0.5):
    """Mode projections (S, T, C) of the slow-scale stochastic tissue on a static stripe."""
    from jaxtissue.workflows.sweep import stochastic_frames

    kp = jt.preset("fig4", **TISSUE, omega=omega)
    setup = types.SimpleNamespace(
        coupling=cp.Coupling(kinetics="stochastic", ssa="slow-scale", mechanics=False),
        tissue=jt.TissueParams())
    keep = int(round((t1 - burn) / save_dt))
    x = stochastic_frames(setup, [kp], stripe(rows, cols), list(seeds), t1, save_dt, keep)[0]
    modes = ln.spatial_modes(jt.hex_neighbours(rows, cols))
    return kp, modes, ln.project_modes(x, modes), keep * save_dt


def mode_power_table(kp, modes, a, window, transport_dt):
    """Per bin: (mu, modes, predicted and measured power summed over the bin's modes, z).

    Measured: each seed's sample variance of each mode's projection, averaged over seeds;
    predicted mean and standard error from :func:`ln.sample_variance_prediction` (modes and
    seeds independent)."""
    with jax.enable_x64(True):
        expect, sd = ln.sample_variance_prediction(as_float64(kp), modes.mu, window,
                                                   transport_dt=transport_dt)
    meas = (a**2).mean(axis=1).mean(axis=0)
    rows = []
    for b, mu in enumerate(modes.bin_mu):
        k = modes.bin == b
        pred, got = expect[k].sum(), meas[k].sum()
        err = np.sqrt((sd[k] ** 2).sum() / a.shape[0])
        rows.append((mu, int(k.sum()), pred, got, (got - pred) / err))
    return rows


def test_stochastic_tissue_mode_powers_follow_the_linear_noise_prediction():
    # 4 x 6 static stripe, omega = 20 (about 200 X monomers, 500 T per cell), 4 seeds to
    # t = 100, the first 20 dropped. Per mode bin the summed variance of the projected
    # fluctuations against the prediction: |z| < 3.5 per bin (two-sided false alarm 5e-4,
    # ~7e-3 over the 14 bins), and pooled over bins of one group (uniform mode; the others)
    # the mean relative error within 3.5 of its standard error. The uniform mode's power is
    # 1.7 times that of the rest: the prediction without the T loop's mode dependence (every
    # mode like the fast-exchanging ones) is rejected at many standard errors.
    kp, modes, a, window = _stochastic_modes(20.0, 4, 6, range(4), 100.0, 20.0)
    rows = mode_power_table(kp, modes, a, window, transport_dt=float(jt.TissueParams().dt))
    z = np.array([r[4] for r in rows])
    assert np.all(np.abs(z) < 3.5), rows
    pred = np.array([r[2] / r[1] for r in rows])
    assert pred[0] > 1.5 * pred[1:].max()


@pytest.mark.slow
def test_stochastic_tissue_mode_powers_at_omega_100():
    # As above at omega = 100 (~1000 X, 2500 T per cell): per bin |z| < 3.5, and the
    # non-uniform modes' summed power within 3.5 standard errors of the prediction (the
    # rounding of Eq. 12, which at omega = 1 raises it by ~19 %, is negligible here).
    kp, modes, a, window = _stochastic_modes(100.0, 4, 6, range(4), 100.0, 20.0)
    rows = mode_power_table(kp, modes, a, window, transport_dt=float(jt.TissueParams().dt))
    z = np.array([r[4] for r in rows])
    assert np.all(np.abs(z) < 3.5), rows
    assert abs(z[1:].sum() / np.sqrt(z.size - 1)) < 3.5, rows


def test_repressive_signal_variances_solve_the_lyapunov_equation():
    # signal="repress", kp1 = 0 (no delayed feedback): dx/dt = (A / (1 + rho theta) - B x) / g,
    # dtheta/dt = N A_T sigma x / (1 + sigma x) - B_T theta + kappa theta, written out by hand,
    # with the noise of production and degradation of X and of T's production and loss (no
    # conversion: no x-theta noise covariance).
    with jax.enable_x64(True):
        p = _p(**dict(TISSUE, kp1=0.0), omega=5.0, signal="repress", rho=0.3)
        mu = np.array([0.0, -1.5, -8.0])
        var = np.asarray(ln.mode_variance(p, mu))
        ss = jt.steady_state(p)
        x, th = float(ss.x), float(ss.theta)
    A, B, BT, rho = float(p.A), float(p.B), float(p.B_T), float(p.rho)
    sigma, c = float(p.kp2) / float(p.km2), float(p.kpd) / float(p.kmd)
    g = 1 + 4 * c * x
    q = np.diag([2 * B * x, 2 * BT * th]) / float(p.omega)
    gi = np.diag([1 / g, 1.0])
    for k, m in enumerate(mu):
        j = np.array([[-B / g, -A * rho / (1 + rho * th) ** 2 / g],
                      [float(p.N) * float(p.A_T) * sigma / (1 + sigma * x) ** 2,
                       -BT + float(p.alpha) * m]])
        P = scipy.linalg.solve_continuous_lyapunov(j, -gi @ q @ gi)
        np.testing.assert_allclose(var[k], P[0, 0], rtol=1e-8)
