"""The slow-scale SSA: its fast law against the fast subsystem's master equation and the exact
engine, its tables under jit/vmap/grad, and the reduced process against the exact engine.

Statistical tests: two-sample z scores z = (m1 - m2) / sqrt(se1^2 + se2^2) over independent
lanes must satisfy |z| <= 3 (two-sided false alarm 0.27% each under the CLT) and chi-square
(G) tests of histograms must have p >= 1e-3. About 20 such checks in the default suite (14
more with --runslow): a correct implementation fails a given seed with probability < 6%
(< 10% with the slow ones); seeds are fixed, so the suite is deterministic.
"""

import json
import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import scipy.linalg
import scipy.special
import scipy.stats

import jaxtissue as jt
from jaxtissue import ParameterError
from jaxtissue.ssa import autorepressor, init_state, simulate
from jaxtissue.ssa.network import AUTOREPRESSOR_SPECIES
from jaxtissue.ssa.slow_scale import (SLOW_SPECIES, fast_law, sample_fast_state,
                                      simulate_slow_scale, slow_scale_network, slow_variable)

FAST = ("dimerisation", "dissociation", "repression", "derepression", "T operator binding",
        "T operator unbinding")
IDX = {s: i for i, s in enumerate(AUTOREPRESSOR_SPECIES)}


def fast_states(Y, N):
    """Every (XD, b, k) of the class Y, and the full counts of each."""
    states = [(d, b, k) for b in (0, 1) for k in range(N + 1) for d in range(Y // 2 + 1)
              if Y - 2 * d - 2 * b - k >= 0]
    counts = np.array([[Y - 2 * d - 2 * b - k, d, 1 - b, b, 0, N - k, k] for d, b, k in states])
    return states, counts


def master_equation_laws(params, Ys):
    """Stationary law of reactions 1, 2, 5, 6, 8, 9 on each class Y of ``Ys``: the null vector
    of their generator, built from the exact network's own propensities and stoichiometry."""
    net = autorepressor(params, with_T=True)
    N = int(params.N)
    classes = [fast_states(Y, N) for Y in Ys]
    # One propensity call for every state of every class (one compilation).
    a_all = np.asarray(net.propensities(jnp.asarray(
        np.concatenate([c for _, c in classes]).T, jnp.float32)), float)
    out, start = [], 0
    for states, counts in classes:
        a = a_all[:, start:start + len(states)]
        start += len(states)
        where = {tuple(c): i for i, c in enumerate(counts)}
        Q = np.zeros((len(states), len(states)))
        for r, name in enumerate(net.names):
            if name not in FAST:
                continue
            for i, c in enumerate(counts):
                if a[r, i] > 0:
                    j = where[tuple(c + np.asarray(net.change_now[r]))]
                    Q[i, j] += a[r, i]
                    Q[i, i] -= a[r, i]
        pi = scipy.linalg.null_space(Q.T)[:, 0]
        out.append((states, counts, pi / pi.sum()))
    return out


def law_probabilities(law, Y, states):
    """pi(XD, b, k | Y) from the tables: class probability times the dimer law."""
    cls = np.diff(np.asarray(law.class_cdf[Y], float), prepend=0.0)
    out = []
    for d, b, k in states:
        n = Y - 2 * b - k
        dim = np.diff(np.asarray(law.dimer_cdf[n], float), prepend=0.0)
        out.append(cls[b * (law.N + 1) + k] * dim[d])
    return np.array(out)


CASES = {
    "fig2b, mass action": dict(),
    "combinatorial": dict(propensity="combinatorial"),
    "omega = 3": dict(omega=3.0),
    "N = 3, T on": dict(N=3, kp2=300.0, km2=1000.0),
    "N = 2, combinatorial, omega = 2": dict(N=2, propensity="combinatorial", omega=2.0),
}


@pytest.mark.parametrize("case", list(CASES))
def test_fast_law_equals_the_master_equation(case):
    # A deterministic check of the product form against an independent method.
    p = jt.preset("fig2b", **CASES[case])
    law = fast_law(p, 16)
    for Y, (states, counts, pi) in enumerate(master_equation_laws(p, range(17))):
        np.testing.assert_allclose(law_probabilities(law, Y, states), pi, rtol=2e-5, atol=1e-7,
                                   err_msg=f"Y = {Y}")
        for name, values in (("mean_X", counts[:, IDX["X"]]), ("mean_D0", counts[:, IDX["D0"]]),
                             ("mean_D1T", counts[:, IDX["D1T"]])):
            np.testing.assert_allclose(float(getattr(law, name)[Y]), pi @ values, rtol=2e-5,
                                       atol=1e-6, err_msg=f"{name} at Y = {Y}")
        x = counts[:, IDX["X"]]
        np.testing.assert_allclose(float(law.var_X[Y]), pi @ x ** 2 - (pi @ x) ** 2, rtol=1e-4,
                                   atol=1e-5)


def g_test(observed, expected, min_expected=5.0):
    """p-value of the G test of counts against expected counts (bins under ``min_expected``
    pooled into one)."""
    observed, expected = np.asarray(observed, float), np.asarray(expected, float)
    expected = expected * observed.sum() / expected.sum()      # float32 tables sum to 1 - 1e-7
    small = expected < min_expected
    obs = np.append(observed[~small], observed[small].sum())
    exp = np.append(expected[~small], expected[small].sum())
    keep = exp > 0
    return scipy.stats.power_divergence(obs[keep], exp[keep], ddof=0,
                                        lambda_="log-likelihood").pvalue


def test_fast_law_equals_the_exact_engine_on_the_fast_subsystem():
    # Only the fast reactions (every slow rate 0), from X = Y: after 0.05 time units (~50
    # relaxation times of the slowest fast reaction) each lane is one independent draw of the
    # stationary law.
    p = jt.preset("fig2b", N=2, kp2=300.0)
    net = autorepressor(p.replace(A=0.0, B=0.0, A_T=0.0, B_T=0.0), with_T=True)
    Y = 14
    lanes = 3000
    start = np.array([Y, 0, 1, 0, 0, 2, 0])
    rec = simulate(net, init_state(net, start, jax.random.key(3), lanes=lanes), ts=[0.05])
    c = rec.counts[0]
    assert np.all(slow_variable(c) == Y)
    states, _ = fast_states(Y, 2)
    law = fast_law(p, Y)
    expected = law_probabilities(law, Y, states) * lanes
    index = {s: i for i, s in enumerate(states)}
    observed = np.bincount([index[(r[IDX["XD"]], r[IDX["D1"]], r[IDX["D1T"]])] for r in c],
                           minlength=len(states))
    assert g_test(observed, expected) >= 1e-3


def test_dimer_recursion_equals_direct_logsumexp_and_large_Y_stays_finite():
    p = jt.preset("fig2b")
    with jax.enable_x64(True):
        law = fast_law(p, 100_000, exact_below=64)
        n = np.array([5, 50, 500, 5000, 50_000, 100_000])
        delta = 0.2
        for m in n:
            d = np.arange(m // 2 + 1)
            logw = d * np.log(delta) - scipy.special.gammaln(m - 2 * d + 1) - \
                scipy.special.gammaln(d + 1)
            w = np.exp(logw - logw.max())
            mean_x = (m - 2 * d) @ w / w.sum()
            np.testing.assert_allclose(np.exp(-float(law.log_ratio[m])), mean_x, rtol=1e-9)
    law32 = fast_law(p, 100_000, exact_below=64)           # float32 tables
    assert np.all(np.isfinite(np.asarray(law32.mean_X)))
    np.testing.assert_allclose(np.asarray(law32.mean_X), np.asarray(law.mean_X), rtol=1e-4)


def test_fast_law_under_jit_vmap_and_grad():
    p = jt.preset("fig2b", N=2)

    def mean_x(kpd, kp1, kp2):
        law = fast_law(p.replace(kpd=kpd, kp1=kp1, kp2=kp2), 40)
        return law.mean_X[12] + law.mean_D0[12] + law.mean_D1T[12]

    with jax.enable_x64(True):
        args = (200.0, 100.0, 100.0)
        eager = mean_x(*args)
        np.testing.assert_allclose(jax.jit(mean_x)(*args), eager, rtol=1e-12)
        kpds = jnp.array([50.0, 200.0, 800.0])
        np.testing.assert_allclose(jax.vmap(mean_x, (0, None, None))(kpds, 100.0, 100.0),
                                   [mean_x(k, 100.0, 100.0) for k in kpds], rtol=1e-12)
        grad = jax.grad(mean_x, argnums=(0, 1, 2))(*args)
        for i in range(3):
            h = 1e-4 * args[i]
            up = list(args); up[i] += h
            dn = list(args); dn[i] -= h
            fd = (mean_x(*up) - mean_x(*dn)) / (2 * h)
            np.testing.assert_allclose(grad[i], fd, rtol=1e-6)


def test_sampling_draws_the_law_and_the_large_class_approximation_is_close():
    p = jt.preset("fig2b", N=2, kp2=300.0)
    Y = 20
    law = fast_law(p, 32)
    draws = 20000
    s = jax.jit(sample_fast_state)(law, jnp.full((draws,), Y), jax.random.key(5))
    assert np.all(np.asarray(s.X + 2 * s.XD + 2 * s.D1 + s.D1T) == Y)
    assert np.all(np.asarray(s.X) >= 0)
    states, _ = fast_states(Y, 2)
    index = {st: i for i, st in enumerate(states)}
    observed = np.bincount([index[t] for t in zip(np.asarray(s.XD), np.asarray(s.D1),
                                                  np.asarray(s.D1T))], minlength=len(states))
    assert g_test(observed, law_probabilities(law, Y, states) * draws) >= 1e-3
    # Large classes: the Cornish-Fisher (skewness-corrected normal) quantile of X, rounded.
    # Its law, computed here in float64 from the exact moments, against the exact law at
    # n = 1e5 (fig2b's delta): total-variation distance 1.6e-4 (the plain normal's is 6e-3).
    n, delta = 100_000, 0.2
    d = np.arange(n // 2 + 1)
    logw = d * np.log(delta) - scipy.special.gammaln(n - 2 * d + 1) - scipy.special.gammaln(d + 1)
    exact = np.exp(logw - scipy.special.logsumexp(logw))
    x = n - 2 * d
    mu, var = exact @ x, exact @ x ** 2.0 - (exact @ x) ** 2
    skew = exact @ (x - mu) ** 3.0 / var ** 1.5
    z = np.linspace(-9, 9, 400001)
    quantile = mu + np.sqrt(var) * (z + skew / 6 * (z ** 2 - 1))
    # d = round((n - X)/2): the bin of d is X in (n - 2d - 1, n - 2d + 1].
    cdf = np.interp(np.append(x + 1.0, x[-1] - 1.0), quantile, scipy.stats.norm.cdf(z))
    approx = -np.diff(cdf)
    tv = 0.5 * np.abs(exact - approx).sum()
    assert tv < 3e-4, tv
    # The sampler (float32) draws that law: a G test against the exact law (no repression and
    # no T sites, so that the class is n = Y).
    big = fast_law(p.replace(N=0, kp1=0.0), n, exact_below=64)
    s = jax.jit(sample_fast_state)(big, jnp.full((draws,), n), jax.random.key(6))
    counts = np.bincount(np.asarray(s.XD), minlength=d.size)
    assert g_test(counts, exact * draws) >= 1e-3


def test_sampling_and_the_slow_network_under_jit_and_vmap():
    p = jt.preset("fig2b", N=2, A_T=5.0)
    law = fast_law(p, 40)
    Y = jnp.array([[0, 1, 7, 40], [3, 12, 20, 33]])
    keys = jax.random.split(jax.random.key(2), 2)
    batched = jax.vmap(sample_fast_state, (None, 0, 0))(law, Y, keys)
    for i in range(2):
        one = sample_fast_state(law, Y[i], keys[i])
        for a, b in zip(batched, one):
            np.testing.assert_array_equal(a[i], b)
    # The slow network runs in the exact engine's jitted step, as the tissue would call it.
    net = slow_scale_network(p, 40, law=law)
    st = init_state(net, [6, 0, 0], jax.random.key(4), lanes=8, capacity=256)
    st = jax.jit(lambda s: jt.ssa.advance(net, s, 5.0))(st)
    assert np.all(np.asarray(st.t) == 5.0) and np.all(np.asarray(st.counts[:, 2]) == 0)
    with pytest.raises(Exception, match="y_max"):
        sample_fast_state(law, jnp.array([41]), jax.random.key(0))


def test_overflow_grows_the_table_and_gives_the_large_table_run():
    p = jt.preset("fig2b")
    ts = np.arange(5.0, 40.0, 0.5)
    start = jt.ssa.autorepressor_counts(p, X=4)
    small = simulate_slow_scale(p, start, jax.random.key(8), 16, ts=ts, y_max=16)
    large = simulate_slow_scale(p, start, jax.random.key(8), 16, ts=ts, y_max=small.y_max)
    assert small.y_max > 16 and small.Y.max() > 16
    np.testing.assert_array_equal(small.Y, large.Y)
    np.testing.assert_array_equal(small.counts, large.counts)
    assert np.all(slow_variable(small.counts) == small.Y)
    # With the run's table, no lane is flagged; a too-small table is flagged, not clipped.
    net = slow_scale_network(p, 6)
    rec = simulate(net, init_state(net, [4, 0, 0], jax.random.key(8), lanes=16, capacity=256),
                   ts=ts)
    assert rec.counts[-1, :, SLOW_SPECIES.index("overflow")].any()


def test_bad_input_names_what_is_wrong():
    p = jt.preset("fig2b")
    with pytest.raises(ParameterError, match="y_max"):
        fast_law(p, 0)
    with pytest.raises(ParameterError, match="start"):
        simulate_slow_scale(p, np.zeros((3, 5)), jax.random.key(0), 3, ts=[1.0])
    with pytest.raises(ParameterError, match="start"):
        simulate_slow_scale(p, {"Y": 3, "Z": 1}, jax.random.key(0), 1, ts=[1.0])
    with pytest.raises(ParameterError, match="N"):
        fast_law(p.replace(N=1.5), 8)
    with pytest.raises(ParameterError, match="lanes"):
        simulate_slow_scale(p, np.zeros((3, 7), int), jax.random.key(0), 4, ts=[1.0])


# --- the reduced process against the exact engine ---

def lane_stats(values):
    """Per-lane time means and variances (L,) of (T, L) samples: one independent pair per lane."""
    return values.mean(axis=0), values.var(axis=0, ddof=1)


def two_sample_z(a, b):
    return (a.mean() - b.mean()) / math.sqrt(a.var(ddof=1) / a.size + b.var(ddof=1) / b.size)


def run_both(p, lanes, ts, key, start_X=4, capacity=256):
    """Exact and slow-scale runs of the lone cell (or with T) from the same start."""
    start = jt.ssa.autorepressor_counts(p, X=start_X)
    net = autorepressor(p)
    exact = simulate(net, init_state(net, start, jax.random.key(key), lanes=lanes,
                                     capacity=capacity), ts=ts)
    slow = simulate_slow_scale(p, start, jax.random.key(key + 1), lanes, ts=ts, capacity=capacity)
    return exact, slow


def test_transient_mean_of_X_after_a_start_equals_the_exact_engine():
    # From X = 0 and an empty queue: nothing until tau, then X rises and overshoots.
    p = jt.preset("fig2b")
    ts = np.array([5.9, 6.3, 7.0, 8.0, 10.0, 13.0])
    exact, slow = run_both(p, 400, ts, 11, start_X=0)
    assert np.all(exact.counts[0, :, IDX["X"]] == 0) and np.all(slow.counts[0, :, IDX["X"]] == 0)
    for name in ("X", "XD", "D0"):
        for i in range(1, ts.size):
            z = two_sample_z(exact.counts[i, :, IDX[name]].astype(float),
                             slow.counts[i, :, IDX[name]].astype(float))
            assert abs(z) <= 3, (name, ts[i], z)
    # The slow-scale run makes far fewer events.
    assert exact.events.sum() > 30 * slow.events.sum()


def test_slow_scale_balance_A_D0_equals_B_X():
    # At stationarity total protein is made at rate A<D0> and lost at rate B<X>.
    p = jt.preset("fig2b")
    slow = simulate_slow_scale(p, jt.ssa.autorepressor_counts(p, X=4), jax.random.key(21), 100,
                               ts=np.arange(30.0, 400.0, 0.5))
    c = slow.counts.astype(float)
    d = (p.A * c[:, :, IDX["D0"]] - p.B * c[:, :, IDX["X"]]).mean(axis=0)
    z = math.sqrt(d.size) * d.mean() / d.std(ddof=1)
    assert abs(z) <= 3, z


STATIONARY = {
    "fig2b": dict(),
    "T on, N = 2": dict(N=2, A_T=5.0, B_T=1.0, kp2=100.0, km2=1000.0),
}


@pytest.mark.slow
@pytest.mark.parametrize("case", list(STATIONARY))
def test_stationary_mean_and_variance_equal_the_exact_engine(case):
    p = jt.preset("fig2b", **STATIONARY[case])
    exact, slow = run_both(p, 96, np.arange(40.0, 400.0, 0.25), 31)
    for name, f in (("Y", slow_variable), ("X", lambda c: c[..., IDX["X"]]),
                    ("T", lambda c: c[..., IDX["T"]])):
        if name == "T" and p.N == 0:
            continue
        for what, e, s in zip(("mean", "variance"), lane_stats(f(exact.counts).astype(float)),
                              lane_stats(f(slow.counts).astype(float))):
            z = two_sample_z(e, s)
            assert abs(z) <= 3, (case, name, what, e.mean(), s.mean(), z)


def separation_errors(scale, lanes, ts, key):
    """z scores of the slow-scale run against the exact one when every fast rate is multiplied
    by ``scale`` (delta, eps, sigma unchanged): mean and variance of Y and of X."""
    base = jt.preset("fig2b")
    p = base.replace(**{k: getattr(base, k) * scale for k in ("kpd", "kmd", "kp1", "km1",
                                                               "kp2", "km2")})
    exact, slow = run_both(p, lanes, ts, key)
    out = {}
    for name, f in (("Y", slow_variable), ("X", lambda c: c[..., IDX["X"]])):
        for what, e, s in zip(("mean", "var"), lane_stats(f(exact.counts).astype(float)),
                              lane_stats(f(slow.counts).astype(float))):
            out[f"{what} {name}"] = (e.mean(), s.mean(), two_sample_z(e, s))
    return out


def test_error_grows_as_the_time_scale_separation_shrinks():
    # kmd = km1 = 10 (every fast rate at 1% of fig2b's, the fast law unchanged): the fast
    # subsystem is no longer fast against B = 5 and its slow relaxation adds variance to Y
    # that the slow-scale process lacks (benchmarks/slow_scale_bench.py measured +19%, z = 9
    # there; +4%, z = 2.4, at kmd = 100; no resolved error at 1000).
    ts = np.arange(40.0, 300.0, 0.25)
    err = {s: separation_errors(s, 64, ts, 41)["var Y"] for s in (0.01, 0.1)}
    rel = {s: e / sl - 1 for s, (e, sl, _) in err.items()}
    assert err[0.01][2] > 5 and rel[0.01] > 0.1, err
    assert rel[0.1] < 0.08 and rel[0.1] < rel[0.01] / 2, err


def test_spectrum_command_with_the_slow_scale_ssa(tmp_path):
    from jaxtissue.cli import main
    from jaxtissue.io import read_csv
    code = main(["spectrum", "--ssa", "slow-scale", "--seeds", "16", "--t1", "300", "--t-drop",
                 "20", "--segment", "64", "--groups", "2", "--no-progress", "--out",
                 str(tmp_path)])
    assert code == 0
    peaks = json.loads((tmp_path / "peaks.json").read_text())
    assert peaks["ssa"] == "slow-scale" and 0.3 < peaks["omega1"] < 0.7
    # ~50 slow events per lane and time unit, where the exact engine makes ~6000.
    assert peaks["events"] < 16 * 300 * 100
    table = read_csv(tmp_path / "spectrum.csv")
    w = table["omega"]
    band = (w > 0.2) & (w < 1.6)
    slow = np.median(table["power_slow"][band] / table["power_lna"][band])
    mono = np.median(table["power"][band] / table["power_lna"][band])
    # X drawn afresh from the fast law at each sample carries the same white floor as the
    # exact engine's aliased dimerisation noise.
    assert 0.7 < slow < 1.5 and mono > slow + 0.2, (slow, mono)


@pytest.mark.slow
def test_spectrum_equals_the_exact_engines():
    p = jt.preset("fig2b")
    kw = dict(seeds=64, t1=500.0, segment=128.0, groups=4)
    exact = jt.lone_cell_spectrum(p, jax.random.key(51), **kw)
    slow = jt.lone_cell_spectrum(p, jax.random.key(52), ssa="slow-scale", **kw)
    z = (exact.omega1 - slow.omega1) / math.hypot(exact.omega1_err, slow.omega1_err)
    assert abs(z) <= 3, (exact.omega1, slow.omega1, z)
    # Level: per-lane band power, two-sample z over lanes.
    band = (exact.omega > 0.2) & (exact.omega < 3.0)
    z = two_sample_z(exact.lane_power[:, band].mean(1), slow.lane_power[:, band].mean(1))
    assert abs(z) <= 3, z
