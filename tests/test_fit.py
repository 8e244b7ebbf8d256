"""Fits of the delay and rates to stochastic traces (jaxtissue.fit, ``jaxtissue fit``).

References, each independent of the code under test: the sampled Ornstein-Uhlenbeck process
(the model without repression, K = 0: an AR(1) sequence with a closed-form spectrum), direct
quadrature of the continuous spectrum for the autocovariance, central finite differences for
the gradient, the exact delayed SSA for the recovery of known parameters, and exact Gaussian
samples of the model's spectrum for the coverage of the intervals.

Statistical tests state their false-alarm rate; seeds are fixed, so the suite is
deterministic. The default tests share one compilation of the fit (traces of 1000 samples,
dt = 0.5, fast noise on); a test with other sizes pays its own.
"""

import json
import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxtissue as jt
from jaxtissue import ParameterError
from jaxtissue import fit as F
from jaxtissue.cli import main

DT = 0.5
SAMPLES = 1000
# fig2b (A = 20, B = 5, tau = 6: below any Hopf point) at omega = 10, ~33 monomers per cell,
# with the dimerisation 10x slower than the paper's (same delta = 0.2): the SSA then spends 10x
# fewer events on it, and it still relaxes at kmd (1 + 4 delta x*) ~ 360 >> B.
TRUTH = jt.preset("fig2b", omega=10.0, kpd=20.0, kmd=100.0)
FREE = ("tau", "A", "B")


def _binomial_region(n: int, p: float, alpha: float) -> tuple[int, int]:
    """Smallest and largest counts accepted by a two-sided exact binomial test of level alpha
    (alpha / 2 in each tail)."""
    pmf = [math.comb(n, k) * p**k * (1 - p) ** (n - k) for k in range(n + 1)]
    lo = next(k for k in range(n + 1) if sum(pmf[:k + 1]) > alpha / 2)
    hi = next(k for k in range(n, -1, -1) if sum(pmf[k:]) > alpha / 2)
    return lo, hi


# --- the aliased spectrum against closed forms -----------------------------------------------

def _ou(dt):
    """The model without repression (kp1 = 0, so K = 0: no delayed feedback) is the OU process
    g dx = -B x dt + noise, rate k = B / g, variance v = x* / (omega g): sampled every dt it is
    AR(1) with phi = exp(-k dt) and f(l) = v (1 - phi^2) / (1 - 2 phi cos l + phi^2)."""
    p = jt.preset("fig2b", kp1=0.0, omega=10.0)
    x = float(p.A / p.B)
    g = 1 + 4 * float(p.delta) * x
    k, v = float(p.B) / g, x / (float(p.omega) * g)
    phi = np.exp(-k * dt)
    return p, k, v, phi, lambda lam: v * (1 - phi**2) / (1 - 2 * phi * np.cos(lam) + phi**2)


@pytest.mark.parametrize("dt", [0.05, 0.5, 3.0])
def test_folded_spectrum_is_the_sampled_ou_spectrum(dt):
    p, k, _, _, exact = _ou(dt)
    lam = np.linspace(0.01, np.pi, 64)
    with jax.enable_x64(True):
        f = np.asarray(F.sampled_spectrum(p, lam / dt, dt, fast_noise=False))
        unfolded = np.pi / dt * np.asarray(jt.mode_noise_spectrum(p, jnp.zeros(1), lam / dt)[0])
    # Truncating at 8 images leaves ~images^-2.7 of the 1/w^4 part of the tail.
    np.testing.assert_allclose(f, exact(lam), rtol=2e-4)
    if k * dt > 0.5:
        # Without the images the spectrum near Nyquist is far off: aliasing matters here.
        assert np.abs(unfolded / exact(lam) - 1).max() > 0.3


def test_images_converge():
    # The truncated fold against 400 images, on the delayed model with T and without.
    with jax.enable_x64(True):
        for p in (jt.preset("fig2b", omega=10.0), jt.preset("fig3", B_T=0.1, omega=10.0)):
            for dt in (0.25, 2.0):
                w = np.linspace(0.001, np.pi / dt, 200)
                ref = np.asarray(F.sampled_spectrum(p, w, dt, images=400, fast_noise=False))
                f = np.asarray(F.sampled_spectrum(p, w, dt, fast_noise=False))
                assert np.abs(f / ref - 1).max() < (1e-5 if dt < 1 else 2e-4), (p, dt)


def test_autocovariance_matches_quadrature_of_the_continuous_spectrum():
    # Sampling does not change the autocovariance: c_h = integral_0^inf S(w) cos(w h dt) dw,
    # here by a dense trapezoid rule to W = 400 plus the C / w^2 tail beyond (in closed form
    # with the sine integral), against the inverse transform of the folded spectrum. Checks
    # the fold, the tail and the normalisation together.
    from scipy.special import sici

    p = jt.preset("fig2b", omega=10.0)
    lags = 6
    c = F.autocovariance(p, DT, lags, fast_noise=False, switching=False)
    with jax.enable_x64(True):
        w_max = 400.0
        w = np.linspace(0.0, w_max, 800001)
        s = np.asarray(jt.mode_noise_spectrum(p, jnp.zeros(1), jnp.asarray(w))[0])
    tail_c = s[-1] * w_max**2
    ref = []
    for h in range(lags):
        a = h * DT
        # integral_W^inf cos(a w) / w^2 dw = cos(a W) / W - a (pi / 2 - Si(a W))
        tail = 1.0 / w_max if h == 0 else (np.cos(a * w_max) / w_max
                                            - a * (np.pi / 2 - sici(a * w_max)[0]))
        ref.append(np.trapezoid(s * np.cos(w * a), w) + tail_c * tail)
    np.testing.assert_allclose(c, ref, rtol=0, atol=2e-6 * ref[0])


def test_periodograms_of_a_simulated_ou_process_follow_the_folded_spectrum():
    # 400 AR(1) traces drawn directly (numpy) at k dt = 1.2. Each mean periodogram ordinate
    # over R traces is a mean of R unit exponentials times f, so z_k = sqrt(R) (mean / f - 1)
    # is ~N(0, 1) and sum z_k^2 ~ chi^2 with one degree per ordinate. Accept below the
    # 99.9 % point (false alarm 0.1 %); the unfolded spectrum must fail the same test.
    dt, R, n = 3.5, 400, 128
    p, _, v, phi, exact = _ou(dt)
    rng = np.random.default_rng(7)
    x = np.empty((R, n))
    x[:, 0] = rng.normal(0.0, np.sqrt(v), R)
    e = rng.normal(0.0, np.sqrt(v * (1 - phi**2)), (R, n))
    for m in range(1, n):
        x[:, m] = phi * x[:, m - 1] + e[:, m]
    data = F.periodograms(x, dt)
    inner = data.weight == R                            # Nyquist has one degree of freedom
    mean = data.power[inner] / R
    with jax.enable_x64(True):
        f = np.asarray(F.sampled_spectrum(p, data.omega[inner], dt, fast_noise=False))
        unfolded = np.pi / dt * np.asarray(
            jt.mode_noise_spectrum(p, jnp.zeros(1), data.omega[inner])[0])
    np.testing.assert_allclose(f, exact(data.omega[inner] * dt), rtol=2e-4)
    chi2_999 = inner.sum() + 3.09 * np.sqrt(2 * inner.sum()) + 5   # Wilson-Hilferty, ~99.9 %
    for model, fits in ((f, True), (unfolded, False)):
        stat = float(np.sum(R * (mean / model - 1) ** 2))
        assert (stat < chi2_999) == fits, (stat, chi2_999)


# --- the likelihood: gradient, jit, vmap -------------------------------------------------------

def test_gradient_matches_central_differences_in_every_parameter():
    # A cell with a weak T loop (A_T = 20, so the delayed feedback keeps its gain) on the
    # spatial mode mu = -1, so that every kinetic parameter enters (alpha through the mode,
    # the T loop through theta, km1 and km2 also through the switching noise); rho enters
    # only with signal="repress" and must come out as zero here.
    with jax.enable_x64(True):
        p = F._to64(jt.preset("fig2a", tau=3.0, N=1, A_T=20.0, B_T=0.5, omega=5.0))
        rng = np.random.default_rng(3)
        x_star = float(jt.steady_state(p).x)
        data = F.periodograms(x_star + 0.3 * rng.standard_normal((3, 128)), 0.5)
        s2 = jnp.asarray(0.01)

        def ll(params, noise):
            return F.log_likelihood(params, data, noise=noise, mu=-1.0)

        value = jax.jit(ll)
        level = abs(float(value(p, s2)))
        g_p, g_n = jax.jit(jax.grad(ll, argnums=(0, 1)))(p, s2)
        names = [n for n in F.KINETIC if n != "N"]
        for name in names + ["noise"]:
            v = float(s2) if name == "noise" else float(getattr(p, name))
            h = 1e-5 * v
            if name == "noise":
                up, down = value(p, s2 + h), value(p, s2 - h)
                ad = float(g_n)
            else:
                up = value(p.replace(**{name: v + h}), s2)
                down = value(p.replace(**{name: v - h}), s2)
                ad = float(getattr(g_p, name))
            fd = float(up - down) / (2 * h)
            # Central differences err by ~h^2 (1e-10 relative) and by the rounding of the
            # log-likelihood over 2h (~1e-11 |log L| / 1e-5).
            assert abs(ad - fd) * v <= 1e-6 * abs(fd * v) + 1e-9 * level, (name, ad, fd)
            if name == "rho":
                assert ad == 0.0
            else:
                assert abs(ad) * v > 1e-3, (name, ad)      # it does enter
        # Under vmap over the delay, the same values as one at a time.
        taus = jnp.asarray([5.0, 6.0, 7.0])
        batch = jax.jit(jax.vmap(lambda t: ll(p.replace(tau=t), s2)))(taus)
        np.testing.assert_allclose(batch, [value(p.replace(tau=t), s2) for t in taus],
                                   rtol=1e-12)


# --- recovery from the exact SSA, coverage of the intervals -----------------------------------

@pytest.fixture(scope="module")
def ssa_traces():
    """16 lone cells of the exact delayed SSA at TRUTH, 1000 samples every 0.5 after 60."""
    return F.synthetic_traces(TRUTH, DT, SAMPLES, 16, jax.random.key(2024), method="ssa",
                              burn=60.0)


def test_fit_recovers_the_delay_from_exact_ssa(ssa_traces):
    # Three estimates within 3 standard errors of the truth: each z check fails with
    # probability 0.27 % under the asymptotic normal law, all three with < 0.8 %.
    r = F.fit(ssa_traces, DT, TRUTH.replace(tau=4.5, A=28.0, B=4.0), free=FREE, profile=41)
    assert r.status == "success", r.message
    truth = np.array([6.0, 20.0, 5.0])
    z = (r.estimates - truth) / r.errors
    assert np.all(np.abs(z) < 3), (r.estimates, r.errors)
    assert r.errors[0] < 0.03 * 6.0                     # the delay is determined to ~1.5 %
    assert r.growth_rate < 0
    # The profile interval of tau holds the estimate and, at this size, about the Wald one.
    lo, hi = r.profile.interval
    wald = r.interval("tau")
    assert lo < r.estimate("tau") < hi
    assert abs(lo - wald[0]) < 0.2 * (wald[1] - wald[0])
    assert abs(hi - wald[1]) < 0.2 * (wald[1] - wald[0])
    assert np.argmax(r.profile.loglik) in (19, 20, 21)
    assert abs(r.correlation[1, 2]) < 1 and np.allclose(np.diag(r.correlation), 1)


def test_fit_without_the_fast_noise_is_rejected_by_the_data(ssa_traces):
    # The fast equilibrium's white noise is ~70 % of the variance of X / omega here: a model
    # without it has a log-likelihood thousands of units lower (not a close call).
    with_fast = F.fit(ssa_traces, DT, TRUTH, free=FREE, profile=None)
    p = TRUTH.replace(**dict(zip(FREE, with_fast.estimates)))
    data = F.periodograms(ssa_traces, DT)
    with jax.enable_x64(True):
        without = float(F.log_likelihood(F._to64(p), data, fast_noise=False))
    assert with_fast.loglik - without > 1000


def _tau_covered(x, sets: int, per: int) -> int:
    """How many of ``sets`` consecutive groups of ``per`` traces give a 95 % interval of tau
    that holds the truth (6)."""
    covered = 0
    for i in range(sets):
        r = F.fit(x[i * per:(i + 1) * per], DT, TRUTH, free=FREE, profile=None)
        lo, hi = r.interval("tau")
        covered += lo <= 6.0 <= hi
    return covered


def test_coverage_of_tau_intervals_on_gaussian_samples():
    # 100 data sets of 16 traces, drawn exactly from the model's spectrum. Under correct
    # standard errors the 95 % intervals of tau hold the truth in Binomial(100, 0.95) of them;
    # the exact two-sided acceptance region at false alarm 1 % is computed below. (With 4 or 8
    # traces per set the Wald intervals of tau cover 88.5 % and 92 %: at those sizes the
    # likelihood of tau has secondary maxima, benchmarks/fit_recovery.py and docs/model.md
    # section 13.)
    sets, per = 100, 16
    x = F.synthetic_traces(TRUTH, DT, SAMPLES, sets * per, jax.random.key(11))
    covered = _tau_covered(x, sets, per)
    lo, hi = _binomial_region(sets, 0.95, 0.01)
    assert lo <= covered <= hi, (covered, lo, hi)


def test_the_maximum_of_expected_data_is_the_truth():
    # Periodograms equal to their expectation (infinitely many traces): the likelihood's
    # maximum is the truth itself, from a start 30 % off, for four free parameters.
    data = F.periodograms(np.zeros((1, SAMPLES)) + np.arange(SAMPLES) % 3, DT)
    with jax.enable_x64(True):
        f = np.asarray(F.sampled_spectrum(F._to64(TRUTH), data.omega, DT))
    expected = data._replace(power=data.weight * f)
    start = TRUTH.replace(tau=4.5, A=26.0, B=3.8, omega=7.0)
    r = F.fit(expected, DT, start, free=FREE + ("omega",), profile=None)
    np.testing.assert_allclose(r.estimates, [6.0, 20.0, 5.0, 10.0], rtol=1e-6)


# --- identifiability and bad input -------------------------------------------------------------

def test_unidentifiable_sets_are_refused_by_name():
    x = np.ones((2, 64)) + np.arange(64) % 5
    with pytest.raises(ParameterError, match=r"only through delta = kpd/kmd"):
        F.fit(x, DT, TRUTH, free=("tau", "kpd", "kmd"))
    with pytest.raises(ParameterError, match=r"only through eps = kp1/km1"):
        F.fit(x, DT, TRUTH, free=("eps", "km1"))
    with pytest.raises(ParameterError, match=r"A_T does not enter the spectrum: the cell makes "
                                             r"no T \(N = 0"):
        F.fit(x, DT, TRUTH, free=("tau", "A_T"))
    with pytest.raises(ParameterError, match="alpha does not enter the spectrum: mu = 0"):
        F.fit(x, DT, jt.preset("fig3"), free=("alpha",))
    with pytest.raises(ParameterError, match="N .* is an integer count"):
        F.fit(x, DT, TRUTH, free=("N",))
    with pytest.raises(ParameterError, match="unknown free parameter 'taux'"):
        F.fit(x, DT, TRUTH, free=("taux",))
    with pytest.raises(ParameterError, match="noise starts at 0.0; .* must be > 0"):
        F.fit(x, DT, TRUTH, free=("tau", "noise"))


def test_a_singular_information_is_refused_with_the_combination():
    # A lone cell's spectrum depends on its parameters through five numbers (B/g, p/g, tau,
    # the level B x* / (omega g^2) and the fast noise x* (g - 1) / (g omega)): six free
    # parameters cannot all be determined. The flat direction is the rescaling of the
    # concentrations: x* -> x* / s with delta, eps -> s delta, s eps, A -> A / s and
    # omega -> omega / s leaves g, p, B and both noise levels unchanged (only the trace's mean,
    # which the likelihood does not use, would tell).
    # The switching noise breaks the symmetry, but only by ~1e-11 of the information (below
    # the accuracy of the differenced Hessian): still refused, along the same direction.
    x = F.synthetic_traces(TRUTH, DT, SAMPLES, 2, jax.random.key(5))
    free = ("tau", "A", "B", "omega", "delta", "eps")
    with pytest.raises(ParameterError, match=r"not identifiable together .* when log A, log "
                                             r"omega, log delta, log eps move by -[\d.]+, "
                                             r"-[\d.]+, [\d.]+, 1 times a common step"):
        F.fit(x, DT, TRUTH, free=free)


@pytest.mark.parametrize("traces,dt,needle", [
    ([np.r_[np.ones(20), np.nan, np.ones(9)]], DT, r"traces\[0\] has nan at sample 20"),
    ([np.ones(30), np.ones(5)], DT, r"traces\[1\] has 5 samples; a trace needs at least 8"),
    ([np.ones(30)], 0.0, "dt must be > 0, got 0.0"),
    ([np.ones(30)], -1.0, "dt must be > 0, got -1.0"),
    ([], DT, "traces is empty"),
    (np.ones((2, 3, 30)), DT, r"an array of shape \(2, 3, 30\)"),
])
def test_bad_traces_are_refused(traces, dt, needle):
    with pytest.raises(ParameterError, match=needle):
        F.periodograms(traces, dt)


# --- the command line ---------------------------------------------------------------------------

def _write_csv(path, traces, dt, t0=10.0):
    rows = ["t,cell,value"]
    for c, trace in enumerate(traces):
        rows += [f"{t0 + dt * m!r},c{c},{float(v)!r}" for m, v in enumerate(trace)]
    path.write_text("\n".join(rows) + "\n")
    return path


def test_fit_command_writes_json_and_plot_that_agree_with_fit(ssa_traces, tmp_path):
    csv = _write_csv(tmp_path / "traces.csv", ssa_traces[:4], DT)
    sets = ["--set", "tau=5", "--set", "A=25", "--set", "B=4", "--set", "omega=10",
            "--set", "kpd=20", "--set", "kmd=100"]
    code = main(["fit", str(csv), "--dt", str(DT), "--free", "tau,A,B", *sets,
                 "--profile", "9", "--out", str(tmp_path / "out")])
    assert code == 0
    record = json.loads((tmp_path / "out" / "fit.json").read_text())
    direct = F.fit(ssa_traces[:4], DT, TRUTH.replace(tau=5.0, A=25.0, B=4.0), free=FREE,
                   profile=9)
    for name in FREE:
        assert record["estimates"][name] == pytest.approx(direct.estimate(name), rel=1e-9)
        assert record["errors"][name] == pytest.approx(direct.error(name), rel=1e-6)
    assert record["status"] == "success" and record["cells"] == ["c0", "c1", "c2", "c3"]
    assert record["loglik"] == pytest.approx(direct.loglik, rel=1e-12)
    assert np.allclose(record["correlation"], direct.correlation, atol=1e-6)
    assert record["profile"]["tau"] == pytest.approx(list(direct.profile.tau), rel=1e-9)
    assert record["options"]["free"] == "tau,A,B" and record["provenance"]["jax"]
    png = (tmp_path / "out" / "fit.png").read_bytes()
    assert png[:8] == b"\x89PNG\r\n\x1a\n" and len(png) > 10_000


def test_fit_command_reads_fields_nc(ssa_traces, tmp_path):
    # A fields.nc as a run writes it (time, cell; its kinetic parameters as attributes) gives
    # the fit of the same traces from a CSV, the start values read from the file.
    import xarray as xr

    from jaxtissue.io import write_netcdf

    times = 60.0 + DT * np.arange(SAMPLES)
    attrs = {f"kinetic.{k}": float(getattr(TRUTH, k)) for k in F.KINETIC}
    attrs.update({"kinetic.prefactor": "derived", "kinetic.propensity": "mass_action",
                  "kinetic.signal": "convert"})
    ds = xr.Dataset({"x": (("time", "cell"), ssa_traces[:4].T)}, coords={"time": times},
                    attrs=attrs)
    write_netcdf(tmp_path / "fields.nc", ds)
    code = main(["fit", str(tmp_path / "fields.nc"), "--profile", "0",
                 "--out", str(tmp_path / "nc")])
    assert code == 0
    record = json.loads((tmp_path / "nc" / "fit.json").read_text())
    direct = F.fit(ssa_traces[:4], DT, TRUTH, free=FREE, profile=None)
    for name in FREE:
        assert record["estimates"][name] == pytest.approx(direct.estimate(name), rel=1e-9)
    assert record["dt"] == DT and "profile" not in record


@pytest.mark.parametrize("edit,argv,needle", [
    ("nan", [], "cell c1 has value nan at t = 12"),
    ("", ["--dt", "-1"], "--dt must be > 0, got -1.0"),
    ("", ["--dt", "0.3"], "--dt 0.3 differs from the sampling interval 0.5"),
    ("", ["--free", "tau,kpd,kmd"], "only through delta = kpd/kmd"),
    ("", ["--free", "tau,bogus"], "unknown free parameter 'bogus'"),
    ("gap", [], "cell c0 is not sampled every 0.5"),
    ("short", [], r"traces\[1\] has 3 samples"),
])
def test_fit_command_bad_input_is_one_line_exit_2(edit, argv, needle, tmp_path, capsys):
    traces = [np.linspace(3.0, 3.5, 40), np.linspace(3.0, 3.5, 40)]
    if edit == "nan":
        traces[1][4] = np.nan
    if edit == "short":
        traces[1] = traces[1][:3]
    csv = _write_csv(tmp_path / "t.csv", traces, DT)
    if edit == "gap":
        lines = csv.read_text().splitlines()
        csv.write_text("\n".join(lines[:6] + lines[7:]) + "\n")
    code = main(["fit", str(csv), *argv, "--out", str(tmp_path / "o")])
    err = capsys.readouterr().err
    assert code == 2
    assert err.count("\n") == 1 and err.startswith("jaxtissue fit: error: ")
    assert needle in err or __import__("re").search(needle, err), err


# --- slow: a grid of delays below and above Hopf, many data sets, long traces -----------------

GRID_A = 100.0          # the Hopf point of A = 100, B = 5 lies between tau = 6 and 7


@pytest.mark.slow
@pytest.mark.parametrize("tau", [2.0, 4.0, 6.0, 8.0, 12.0])
def test_recovery_across_the_hopf_point(tau):
    # Below Hopf (tau = 2, 4; Re lambda = -0.19, -0.031) the exact SSA's estimates lie within
    # 3 standard errors (false alarm < 0.8 % per point). At tau = 6 (Re lambda = -0.004) and
    # above (8, 12) the linear-noise approximation fails: the estimate is only required to
    # stay at a stable point next to the Hopf curve (the fit cannot describe a limit cycle),
    # and the bias is what benchmarks/fit_recovery.py tabulates.
    truth = jt.preset("fig2b", A=GRID_A, tau=tau, omega=10.0, kpd=20.0, kmd=100.0)
    x = F.synthetic_traces(truth, DT, SAMPLES, 16, jax.random.key(int(tau * 10)), method="ssa",
                           burn=max(60.0, 10 * tau))
    r = F.fit(x, DT, truth, free=FREE, profile=None, throw=False)
    z = (r.estimates - [tau, GRID_A, 5.0]) / r.errors
    if tau <= 4.0:
        assert r.status == "success" and np.all(np.abs(z) < 3), (r.estimates, r.errors)
    else:
        assert r.growth_rate < 0.0 or "unstable" in r.message


@pytest.mark.slow
def test_coverage_on_many_gaussian_sets_and_ssa_sets():
    # 400 Gaussian data sets of 16 traces (tau, A and B intervals; exact binomial region at
    # false alarm 1 % each) and 40 exact-SSA data sets of 16 traces (tau, false alarm 1 %).
    sets, per = 400, 16
    x = F.synthetic_traces(TRUTH, DT, SAMPLES, sets * per, jax.random.key(12))
    covered = np.zeros(3, int)
    for i in range(sets):
        r = F.fit(x[i * per:(i + 1) * per], DT, TRUTH, free=FREE, profile=None)
        covered += [lo <= t <= hi for (lo, hi), t in
                    zip((r.interval(n) for n in FREE), (6.0, 20.0, 5.0))]
    lo, hi = _binomial_region(sets, 0.95, 0.01)
    assert np.all((lo <= covered) & (covered <= hi)), (covered, lo, hi)
    sets = 40
    x = F.synthetic_traces(TRUTH, DT, SAMPLES, sets * per, jax.random.key(13), method="ssa",
                           burn=60.0)
    hits = _tau_covered(x, sets, per)
    lo, hi = _binomial_region(sets, 0.95, 0.01)
    assert lo <= hits <= hi, (hits, lo, hi)


@pytest.mark.slow
def test_estimates_approach_the_truth_as_traces_lengthen():
    # Prefixes of 2000, 8000 and 32000 samples of one Gaussian trace: every estimate within
    # 3 standard errors (false alarm < 2.4 % for the nine checks), the errors shrinking like
    # 1 / sqrt(length) between the two longest (by 2 +- 15 %: at 2000 samples the observed
    # information itself still scatters by tens of per cent).
    x = F.synthetic_traces(TRUTH, DT, 32000, 1, jax.random.key(22))
    errors = []
    for n in (2000, 8000, 32000):
        r = F.fit(x[:, :n], DT, TRUTH, free=FREE, profile=None)
        assert np.all(np.abs((r.estimates - [6.0, 20.0, 5.0]) / r.errors) < 3), (n, r)
        errors.append(r.errors)
    np.testing.assert_allclose(errors[1] / errors[2], 2.0, rtol=0.15)


@pytest.mark.slow
def test_hessian_by_gradient_differences_matches_second_order_autodiff():
    # The exact Hessian (jax.hessian through the steady-state root and the linearisation)
    # takes minutes to compile on a CPU, hence slow; the differences agree to 2e-6 (their
    # error is largest along tau, whose third derivative is large).
    x = F.synthetic_traces(TRUTH, DT, 256, 2, jax.random.key(4))
    data = F.periodograms(x, DT)
    with jax.enable_x64(True):
        ops = F._operators(data.images, True, True)
        values = np.array([F._value(TRUTH, 0.0, n) for n in F.COORDS])
        index = [F._coordinate(n) for n in FREE]
        mask = np.zeros(len(F.COORDS), bool)
        mask[index] = True
        args = (F._to64(TRUTH), jnp.asarray(values), jnp.asarray(mask), F._arrays(data),
                jnp.asarray(DT), jnp.asarray(0.0))
        theta = jnp.log(jnp.asarray(np.where(values > 0, values, 1.0)))
        diff = F._hessian(ops, np.asarray(theta), args, index)
        exact = np.asarray(jax.jit(jax.hessian(ops.loglik))(theta, args))[np.ix_(index, index)]
    np.testing.assert_allclose(diff, exact, rtol=2e-6, atol=2e-6 * np.abs(exact).max())
