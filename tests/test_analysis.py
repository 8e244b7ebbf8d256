"""Tests of jaxtissue.analysis against signals with known spectra and phases.

Stochastic checks use fixed seeds; each states its false-alarm rate (the chance that a correct
implementation fails with a fresh seed).
"""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy.signal import welch as scipy_welch

import jaxtissue as jt
from jaxtissue import analysis as an
from jaxtissue import patterns as pt


def test_welch_matches_scipy_and_parseval():
    rng = np.random.default_rng(1)
    x = rng.normal(size=(2, 3, 1001)).astype(np.float32) + 5.0
    dt, seg = 0.1, 12.8
    omega, power = jax.jit(lambda v: an.welch(v, dt, seg))(x)
    f, ref = scipy_welch(x, fs=1 / dt, window="hann", nperseg=128, noverlap=64,
                         detrend="constant", scaling="density")
    np.testing.assert_allclose(np.asarray(omega), 2 * np.pi * f, rtol=1e-6)
    np.testing.assert_allclose(np.asarray(power) * 2 * np.pi, ref, rtol=1e-4)
    # Parseval, exact per segment: one segment -> sum power d omega = window-weighted variance.
    one = x[0, 0, :128].astype(float)
    om1, p1 = an.welch(one, dt, seg)
    w = 0.5 - 0.5 * np.cos(2 * np.pi * np.arange(128) / 128)
    d = one - one.mean()
    np.testing.assert_allclose(float(jnp.sum(p1)) * float(om1[1]),
                               np.sum(w**2 * d**2) / np.sum(w**2), rtol=1e-5)


def test_welch_vmap_axis_and_average():
    rng = np.random.default_rng(2)
    x = rng.normal(size=(4, 600))
    _, batched = an.welch(x, 0.5, 32.0)
    _, mapped = jax.vmap(lambda v: an.welch(v, 0.5, 32.0))(jnp.asarray(x))
    _, moved = an.welch(x.T, 0.5, 32.0, axis=0)
    _, mean = an.welch(x, 0.5, 32.0, average=True)
    np.testing.assert_allclose(np.asarray(mapped), np.asarray(batched), rtol=1e-6)
    np.testing.assert_allclose(np.asarray(moved), np.asarray(batched), rtol=1e-6)
    np.testing.assert_allclose(np.asarray(mean), np.asarray(batched).mean(0), rtol=1e-6)


def test_white_noise_flat_at_the_right_level():
    # Variance s^2 sampled at dt: one-sided angular density s^2 dt / pi on [0, pi/dt].
    # 64 lanes x 15 segments ~ 900 averages: per-bin relative sd ~ 0.035, so a 20% bound is
    # > 5 sd; false-alarm rate over the 63 inner bins < 1e-5.
    s, dt = 2.0, 0.25
    x = s * jax.random.normal(jax.random.PRNGKey(0), (64, 1024))
    omega, power = an.welch(x, dt, 32.0, average=True)
    inner = np.asarray(power)[1:-1]
    np.testing.assert_allclose(inner, s**2 * dt / np.pi, rtol=0.2)
    assert abs(inner.mean() / (s**2 * dt / np.pi) - 1) < 0.03  # mean of 63 bins: sd ~ 0.005


def test_ar1_lorentzian():
    # AR(1) x_n = a x_{n-1} + e_n (the exactly sampled Ornstein-Uhlenbeck process):
    # P(omega) = sigma_e^2 dt / (pi |1 - a e^{-i omega dt}|^2). Same error budget as above.
    dt, k, a_len = 0.1, 0.5, 64.0
    a = np.exp(-k * dt)
    e = jax.random.normal(jax.random.PRNGKey(3), (64, 4096))
    x = jax.lax.scan(lambda c, en: (a * c + en, a * c + en), jnp.zeros(64), e.T)[1].T
    omega, power = an.welch(x, dt, a_len, average=True)
    # Bins 0-1 feel the per-segment mean removal through the Hann main lobe; the Nyquist bin
    # holds half the density by the one-sided convention (it covers half a bin).
    om = np.asarray(omega)[2:-1]
    want = dt / (np.pi * np.abs(1 - a * np.exp(-1j * om * dt)) ** 2)
    ratio = np.asarray(power)[2:-1] / want
    assert np.all(np.abs(np.log(ratio)) < 0.2)
    assert abs(ratio.mean() - 1) < 0.03


def test_sinusoid_in_noise_peak_and_harmonics():
    dt, w1 = 0.2, 0.7
    t = np.arange(8192) * dt
    key = jax.random.PRNGKey(4)
    x = np.cos(w1 * t) + 0.1 * np.cos(3 * w1 * t + 1.0) + 0.5 * np.asarray(
        jax.random.normal(key, t.shape))
    omega, power = an.welch(x, dt, 204.8)
    peaks = an.find_peaks(np.asarray(omega), np.asarray(power), min_prominence=1.0)
    # Bin spacing 2 pi / 204.8 = 0.031; parabolic refinement puts peaks within a tenth of it.
    np.testing.assert_allclose(peaks, [w1, 3 * w1], atol=0.003)


def test_find_peaks_parabolic_refinement_and_prominence():
    w = np.linspace(0, 10, 101)  # spacing 0.1
    centres = np.array([2.537, 6.012])
    logp = -2 * ((w[:, None] - centres) ** 2).min(axis=1) / 0.3**2
    power = 10.0 ** np.maximum(logp, -6) + 1e-8 * (1 + np.sin(37 * w)) ** 2
    # A Gaussian in power is a parabola in log power: refinement is exact.
    np.testing.assert_allclose(an.find_peaks(w, power), centres, atol=1e-9)
    assert an.find_peaks(w, power, max_peaks=1).size == 1
    with pytest.raises(jt.ParameterError, match="power"):
        an.find_peaks(w, -power)
    with pytest.raises(jt.ParameterError, match="min_prominence"):
        an.find_peaks(w, power, min_prominence=-1)


def test_lna_spectrum_poisson_limit_and_peak():
    # Without feedback (eps = 0) and without dimers (delta = 0, g = 1) the cell is a delayed
    # birth-death process with a Poisson stationary law: the spectrum is the Lorentzian
    # 2 B x / (pi Omega (w^2 + B^2)) whatever the delay, and integrates to A / (B Omega).
    p = jt.preset("fig2b").replace(eps=0.0, delta=0.0, omega=4.0)
    # Integral over [0, inf) with omega = B tan(u), Gauss-Legendre in u on [0, pi/2].
    u, wts = np.polynomial.legendre.leggauss(64)
    u = (u + 1) * np.pi / 4
    om = p.B * np.tan(u)
    with jax.enable_x64(True):
        # vmap over parameter sets (A = 20, 40).
        s = np.asarray(jax.jit(jax.vmap(lambda A: an.lna_spectrum(p.replace(A=A), om)))(
            jnp.array([20.0, 40.0])))
    total = np.sum(wts * np.pi / 4 * s[0] * p.B / np.cos(u) ** 2)
    assert abs(total / (p.A / (p.B * p.omega)) - 1) < 1e-6
    want = 2 * p.B * (np.array([20.0, 40.0])[:, None] / p.B) / (np.pi * p.omega * (om**2 + p.B**2))
    np.testing.assert_allclose(s, want, rtol=1e-10)
    # Fig. 2b parameters: peaks near odd multiples of a fundamental below pi/tau. Forward
    # derivative with respect to A (through the steady state) against central differences.
    q = jt.preset("fig2b")
    with jax.enable_x64(True):
        om = jnp.linspace(0.01, 4.0, 800)
        fn = jax.jit(lambda A: jax.jvp(lambda a: an.lna_spectrum(q.replace(A=a), om), (A,),
                                       (jnp.ones(()),)))
        (s, ds), (s_hi, _), (s_lo, _) = (fn(jnp.asarray(a)) for a in (q.A, q.A + 1e-4,
                                                                        q.A - 1e-4))
    np.testing.assert_allclose(np.asarray(ds), (np.asarray(s_hi) - np.asarray(s_lo)) / 2e-4,
                               rtol=1e-5)
    peaks = an.find_peaks(np.asarray(om), np.asarray(s), min_prominence=0.1)
    assert 0.40 < peaks[0] < np.pi / q.tau
    np.testing.assert_allclose(peaks[1:3] / peaks[0], [3, 5], rtol=0.05)


def test_phases_of_a_sinusoid_and_order_parameters():
    dt, w = 0.1, 2 * np.pi / 5.0
    t = np.arange(1000) * dt  # exactly 20 periods
    ph = np.asarray(jax.jit(lambda v: an.phases(v, dt))(np.cos(w * t + 0.3)))
    # Exact but for the detrending: the least-squares line of a sinusoid over whole periods
    # has a small slope (-3 sin(0.3) / (pi w T) here), whose removal shifts the phase by less
    # than 1e-2 at the ends and 2e-3 inside.
    err = np.abs(np.angle(np.exp(1j * (ph - w * t - 0.3))))
    assert err.max() < 1e-2 and err[100:-100].max() < 2e-3
    # Phase-locked cells with small jitter, and two anti-phase clusters, in noise.
    key1, key2, key3 = jax.random.split(jax.random.PRNGKey(5), 3)
    phi0 = 0.1 * np.asarray(jax.random.normal(key1, (50, 1)))
    noise = 0.2 * np.asarray(jax.random.normal(key2, (50, t.size)))
    locked = np.cos(w * t + phi0) + noise
    clusters = np.cos(w * t + phi0 + np.pi * (np.arange(50) % 2)[:, None]) + noise
    ph_l = jax.vmap(lambda v: an.phases(v, dt, band=(0.5 * w, 1.5 * w)))(jnp.asarray(locked))
    r1, r2 = (np.asarray(v)[100:-100] for v in an.order_parameters(ph_l))
    assert r1.min() > 0.95 and r2.min() > 0.8
    ph_fn = jax.jit(lambda v: an.phases(v, dt))
    r1, r2 = jax.jit(an.order_parameters)(ph_fn(clusters))
    r1, r2 = np.asarray(r1)[100:-100], np.asarray(r2)[100:-100]
    assert r1.max() < 0.1 and r2.min() > 0.8
    # Independent random phases: E R1 = sqrt(pi / (4 C)) = 0.13 for C = 50, sd 0.065 (Rayleigh);
    # the 0.4 bound is > 4 sd (false-alarm rate < 1e-4).
    rnd = np.cos(w * t + 2 * np.pi * np.asarray(jax.random.uniform(key3, (50, 1)))) + noise
    r1, _ = an.order_parameters(ph_fn(rnd))
    assert np.asarray(r1)[100:-100].mean() < 0.4


def test_phases_use_one_band_for_all_cells():
    # Cell 1's own largest peak is at 3 w, but the ensemble's is at w: both are filtered
    # around w, so cell 1's phase advances at w.
    dt, w = 0.1, 2 * np.pi / 5.0
    t = np.arange(1000) * dt
    x = np.stack([2.0 * np.cos(w * t), 0.3 * np.cos(w * t + 1.0) + np.cos(3 * w * t)])
    ph = np.unwrap(np.asarray(jax.jit(lambda v: an.phases(v, dt))(x)), axis=-1)
    # (1e-5: the detrending line shifts the phase by ~1e-3 at most, see above)
    np.testing.assert_allclose(np.polyfit(t[100:-100], ph[1, 100:-100], 1)[0], w, rtol=1e-5)


def test_bad_input():
    x = np.zeros(100)
    with pytest.raises(jt.ParameterError, match="segment_length"):
        an.welch(x, 0.1, 20.0)
    with pytest.raises(jt.ParameterError, match="overlap"):
        an.welch(x, 0.1, 2.0, overlap=1.0)
    with pytest.raises(jt.ParameterError, match="dt"):
        an.welch(x, 0.0, 2.0)
    with pytest.raises(jt.ParameterError, match="band"):
        an.phases(x, 0.1, band=(2.0, 1.0))


def _linear_sde(J0, J1, tau, noise, dt, n_intervals, lanes, key, stride):
    """Euler-Maruyama of y' = J0 y + J1 y(t - tau) + noise xi(t), zero history, by delay
    intervals (the inner scan reads the previous interval as its xs); every stride-th step."""
    m = int(round(tau / dt))

    def interval(prev, k):
        dw = jax.random.normal(k, (m, lanes)) * np.sqrt(dt)

        def step(y, inp):
            y_tau, w = inp
            y = y + dt * (J0 * y + J1 * y_tau) + noise * w
            return y, y

        _, new = jax.lax.scan(step, prev[-1], (prev, dw))
        return new, new[::stride]

    _, out = jax.lax.scan(interval, jnp.zeros((m, lanes)), jax.random.split(key, n_intervals))
    return out.reshape(-1, lanes).T


def test_lna_spectrum_against_simulated_linear_noise():
    # The LNA spectrum with its delay term against the Welch spectrum of a simulation of the
    # linearised Langevin equation g dy = (-B y - p y(t - tau)) dt + sqrt(2 B x*/Omega) dW.
    # 64 lanes x ~70 segments: per-bin sd ~ 2%, bound 15% (> 7 sd); Euler-Maruyama and the
    # aliasing of the sampled path bias the level by ~ +2%, within the 5% bound on the mean.
    from jaxtissue import bifurcation as bf

    p = jt.preset("fig2b")
    with jax.enable_x64(True):
        J0, J1, _ = bf.linearise(p, lone=True)
        x_star = jt.steady_state(p, lone=True).x
        noise = float(jnp.sqrt(2 * p.B * x_star / p.omega) * J0[0, 0] / -p.B)  # / g
    run = jax.jit(_linear_sde, static_argnums=(2, 3, 4, 5, 6, 8))
    y = run(float(J0[0, 0]), float(J1[0, 0]), float(p.tau), noise, 0.01, 400, 64,
            jax.random.PRNGKey(7), 10)[:, 1000:]
    omega, power = an.welch(y, 0.1, 64.0, average=True)
    om = np.asarray(omega)
    sel = (om > 0.15) & (om < 2.5)
    with jax.enable_x64(True):
        want = np.asarray(an.lna_spectrum(p, om[sel]))
    ratio = np.asarray(power)[sel] / want
    assert np.all(np.abs(ratio - 1) < 0.15) and abs(ratio.mean() - 1) < 0.05
    assert want.max() / want.min() > 3  # the compared band spans a range of levels


def _noisy_lanes(seed, lanes=20, segments=8):
    """Lanes of a Welch spectrum with peaks at 0.5, 1.5, 2.5 (heights 100, 10, 3 over a floor
    of 1): each lane's bin is the true value times a mean of ``segments`` exponentials, the
    law of an averaged periodogram."""
    w = np.arange(1, 401) * 0.01
    true = 1 + sum(h / (1 + ((w - c) / 0.05) ** 2) for c, h in [(0.5, 100), (1.5, 10), (2.5, 3)])
    rng = np.random.default_rng(seed)
    noise = rng.gamma(segments, 1 / segments, size=(lanes, w.size))
    return w, true * noise


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_find_peaks_keeps_only_peaks_significant_against_the_seed_spread(seed):
    w, lanes = _noisy_lanes(seed)
    mean = lanes.mean(0)
    se = lanes.std(0, ddof=1) / np.sqrt(lanes.shape[0])
    # Prominence alone (0.1 decade, as the spectrum workflow asks) lists noise bumps too.
    assert an.find_peaks(w, mean, min_prominence=0.1).size > 3
    # 4 standard errors: ~3e-5 false alarms per bin, ~0.01 over the 400 bins.
    found = an.find_peaks(w, mean, min_prominence=0.1, error=se)
    np.testing.assert_allclose(found, [0.5, 1.5, 2.5], atol=0.02)
    with pytest.raises(jt.ParameterError, match="error must be"):
        an.find_peaks(w, mean, error=-se)


# --- order parameters over a stationary window: the null cases and planted patterns ---


def _quasi_cycles(cells, t_end, key, common=0.0, dt=0.05, stride=20):
    """Frames (T, C) every stride * dt of ``cells`` independent noise-driven quasi-cycles, the
    linear delay SDE y' = -y - 0.8 y(t - 6) + xi (a peak near 0.45, relaxation rate ~0.03),
    plus ``common`` times the same equation's noise-free relaxation from a history of 1 (every
    cell's common start)."""
    y = _linear_sde(-1.0, -0.8, 6.0, 1.0, dt, int(round(t_end / 6.0)), cells, key, stride)
    m = int(round(6.0 / dt))
    d = np.ones(m + y.shape[1] * stride)
    for i in range(m, d.size):
        d[i] = d[i - 1] + dt * (-d[i - 1] - 0.8 * d[i - m])
    t = np.arange(y.shape[1]) * stride * dt
    return t, np.asarray(y).T + common * d[m::stride][:y.shape[1], None]


def test_independent_cells_relaxing_from_a_common_start_give_the_null():
    # 64 cells start together 100 noise amplitudes away from rest: over the whole run every
    # cell has the common relaxation's phase (R1 ~ 1); over the second half (after ~10
    # relaxation times) the cells are independent. R1 of 64 independent phases: null 0.111,
    # sd 0.058 per frame; the window's mean within 3 sd fails with probability < 3e-3.
    t, x = _quasi_cycles(64, 1200.0, jax.random.PRNGKey(3), common=100.0)
    old, _ = an.order_parameters(an.phases(jnp.asarray(x.T), float(t[1] - t[0])))
    assert np.asarray(old)[: t.size // 20].mean() > 0.9  # phases over the whole run: "synchrony"
    s = pt.order_summary(t, x)
    assert s.reason == "", s.reason
    null, sd = an.null_order(64)
    assert s.null == pytest.approx(null) and s.cells == 64
    assert abs(s.R1 - null) < 3 * sd and abs(s.R2 - null) < 3 * sd
    assert 0.3 < s.omega < 0.6                       # the quasi-cycles' peak, not the trend
    assert np.all(np.isnan(s.R1_series[t < s.window[0]]))


def test_a_common_trend_with_independent_oscillations_gives_the_null():
    # Every cell rises along the same exponential (50 noise amplitudes) while oscillating
    # with its own random phase and frequency jitter: the trend carries no phase.
    rng = np.random.default_rng(4)
    t = np.arange(0.0, 400.0, 0.5)
    w = 2 * np.pi / 12.0 * (1 + 0.03 * rng.normal(size=80))
    x = (50.0 * (1 - np.exp(-t / 150.0)))[:, None] + np.cos(
        w[None, :] * t[:, None] + rng.uniform(0, 2 * np.pi, 80)) + 0.3 * rng.normal(
        size=(t.size, 80))
    s = pt.order_summary(t, x)
    null, sd = an.null_order(80)
    assert s.reason == "" and abs(s.R1 - null) < 3 * sd, (s.R1, s.reason)
    np.testing.assert_allclose(s.omega, 2 * np.pi / 12.0, rtol=0.05)


def test_planted_synchrony_and_anti_phase_clusters():
    rng = np.random.default_rng(5)
    t = np.arange(0.0, 300.0, 0.5)
    w = 2 * np.pi / 10.0
    jitter = 0.1 * rng.normal(size=60)
    noise = 0.2 * rng.normal(size=(t.size, 60))
    sync = pt.order_summary(t, np.cos(w * t[:, None] + jitter) + noise)
    assert sync.reason == "" and sync.R1 > 0.95
    halves = np.pi * (np.arange(60) % 2)
    clusters = pt.order_summary(t, np.cos(w * t[:, None] + jitter + halves) + noise)
    assert clusters.reason == "" and clusters.R2 > 0.9 and clusters.R1 < 0.1


def test_cells_born_in_the_window_do_not_read_as_a_transient():
    """A dividing tissue: 40 cells synchronised from the start, 20 more born at t = 150 (in
    phase, as daughters are), dead slots before. The born cells' constant before birth is not
    an amplitude change; a real transient of the cells alive throughout still is."""
    rng = np.random.default_rng(8)
    t = np.arange(0.0, 300.0, 0.5)
    x = np.cos(2 * np.pi / 10.0 * t[:, None] + 0.1 * rng.normal(size=60)) \
        + 0.2 * rng.normal(size=(t.size, 60))
    alive = np.ones(x.shape, bool)
    alive[t < 150, 40:] = False
    s = pt.order_summary(t, np.where(alive, x, 0.0), alive, start=0.0)
    assert s.reason == "" and s.R1 > 0.95, s.reason
    decaying = np.where(alive, x * np.exp(-t / 60.0)[:, None], 0.0)
    assert pt.order_summary(t, decaying, alive, start=0.0).reason.startswith("not stationary")


def test_no_oscillation_is_not_defined():
    rng = np.random.default_rng(6)
    t = np.arange(0.0, 200.0, 0.5)
    cases = {
        # a decaying uniform tissue: the same damped oscillation in every cell, decaying
        # e-fold every 20 time units (a transient, not a stationary state)
        "not stationary": np.exp(-t / 20.0)[:, None] * np.cos(0.8 * t)[:, None]
        + 1e-6 * rng.normal(size=(t.size, 30)),
        # white noise and a pure relaxation: no peak above the continuum
        "no oscillation": rng.normal(size=(t.size, 30)),
        "no oscillation ": 5.0 + np.exp(-t / 30.0)[:, None] + 0.01 * rng.normal(
            size=(t.size, 30)),
        "too few cells": np.cos(0.8 * t)[:, None] + 0.0 * np.arange(4),
    }
    for reason, x in cases.items():
        s = pt.order_summary(t, x)
        assert np.isnan(s.R1) and np.isnan(s.R2) and s.reason.startswith(reason.strip()), \
            (reason, s.reason)
        assert np.all(np.isnan(s.R1_series))
    # A constant has no phase at all.
    r1, r2 = an.order_parameters(an.phases(jnp.full((10, 100), 3.0), 0.1))
    assert np.all(np.isnan(np.asarray(r1))) and np.all(np.isnan(np.asarray(r2)))
    # The window too short to hold a stationary state.
    s = pt.order_summary(t[:20], np.cos(0.8 * t[:20])[:, None] + 0 * np.arange(30))
    assert np.isnan(s.R1) and "frames" in s.reason


def test_window_phases_under_jit_and_vmap():
    t = np.arange(400) * 0.25
    x = np.cos(0.9 * t[None, :] + np.linspace(0, 1, 12)[:, None])
    batch = jnp.stack([jnp.asarray(x), jnp.asarray(x[::-1])])
    wp = jax.jit(jax.vmap(lambda v: an.window_phases(v, 0.25)))(batch)
    one = an.window_phases(jnp.asarray(x), 0.25)
    np.testing.assert_allclose(np.asarray(wp.phi[0]), np.asarray(one.phi), atol=1e-5)
    np.testing.assert_array_equal(np.asarray(wp.code), [0, 0])
    np.testing.assert_allclose(np.asarray(wp.oscillation.omega), 0.9, rtol=0.03)


def test_welch_refuses_a_signal_with_nan_naming_the_first():
    x = np.ones((3, 200))
    x[1, 57] = np.nan
    with pytest.raises(jt.ParameterError, match=r"index \(1, 57\)"):
        an.welch(x, 0.1, 5.0)
