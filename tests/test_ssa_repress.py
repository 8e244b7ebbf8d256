"""The repressive signal in the stochastic engines (docs/model.md section 10): thinned delayed
completions, reaction 10 as the loss of T, the slow-scale network and the coupled tissue.

Each statistical check below is a z (or t) score against an independent value: a closed form,
the master equation solved numerically, a second method, or the deterministic limit. The
seeds are fixed; each check's false-alarm rate is stated with it.
"""

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import scipy.sparse as sp
import scipy.sparse.linalg as spl

import jaxtissue as jt
from jaxtissue.errors import ParameterError
from jaxtissue.ssa import (Network, Reaction, advance_grid, autorepressor, autorepressor_counts,
                           init_state, simulate, simulate_slow_scale, slow_scale_network)
from jaxtissue.ssa.engine import _Events


# --- the thinning itself, against the closed form ---

A, B, Q = 20.0, 1.0, 0.05


def held_network(q=Q):
    """A delayed birth (tau = 1) thinned by a signal S that no reaction changes, and
    degradation; ``K`` counts the completions that were kept."""
    return Network(("X", "S", "K"), [
        Reaction("birth", {}, {"X": 1, "K": 1}, A, delay=1.0, thinning=("S", q)),
        Reaction("death", {"X": 1}, {}, B)])


def test_thinned_birth_with_a_fixed_signal_is_poisson_and_the_drops_are_binomial():
    # Births start as a Poisson process of rate A; each completes tau later and is kept with
    # probability p = 1/(1 + q S), independently. The kept completions are then a Poisson
    # process of rate A p, so X(t) is exactly Poisson with mean A p / B once t > tau + 20/B,
    # and, given n completions, the kept count is Binomial(n, p).
    # Lanes are independent samples (one snapshot each at t = 25). Each |z| < 4 fails with
    # probability 6.3e-5 under the null (normal limit), the 9 checks together with 6e-4.
    signal = np.array([0, 10, 40])
    lanes = 3 * 1500
    counts = np.stack([np.zeros(lanes, int), np.repeat(signal, lanes // 3),
                       np.zeros(lanes, int)], axis=1)
    net = held_network()
    state = init_state(net, counts, jax.random.key(7), capacity=128)
    rec = simulate(net, state, ts=[25.0])
    X = np.asarray(rec.counts[-1, :, 0]).reshape(3, -1)
    kept = np.asarray(rec.counts[-1, :, 2]).reshape(3, -1).sum(axis=1)
    done = np.asarray(rec.state.head[0]).reshape(3, -1).sum(axis=1)
    started = np.asarray(rec.state.tail[0]).reshape(3, -1).sum(axis=1)
    n = X.shape[1]
    for i, S in enumerate(signal):
        p = 1.0 / (1.0 + Q * S)
        mu = A * p / B
        z_mean = (X[i].mean() - mu) / math.sqrt(mu / n)
        # Variance of the sample variance of a Poisson(mu) law: (mu + 2 mu^2) / n.
        z_var = (X[i].var(ddof=1) - mu) / math.sqrt((mu + 2 * mu * mu) / n)
        z_kept = (kept[i] - done[i] * p) / math.sqrt(done[i] * p * (1 - p)) if p < 1 else 0.0
        assert abs(z_mean) < 4 and abs(z_var) < 4, (S, X[i].mean(), X[i].var(ddof=1), mu)
        if p == 1.0:
            assert kept[i] == done[i]
        else:
            assert abs(z_kept) < 4, (S, kept[i], done[i], p)
        if S > 0:
            # The unthinned mean A / B is many standard errors away: the test can fail.
            assert abs(X[i].mean() - A / B) / math.sqrt(mu / n) > 20
    # Every birth is accounted for: completed (kept or dropped) or still queued; each lane's
    # event counter holds its births and completions.
    births = started
    assert np.all(done <= started) and np.all(started - done < 30 * n)
    events = np.asarray(rec.events).reshape(3, -1).sum(axis=1)
    deaths = events - births - done
    np.testing.assert_array_equal(X.sum(axis=1), kept - deaths)


def test_per_lane_thinning_factors_and_the_one_lane_loop_agree_with_the_batch():
    # A lane's trajectory depends only on its own state, rates and thinning factor: lanes of a
    # batch with per-lane factors run alone (the one-lane loop, with its scalar thinning)
    # give the same trajectory, event for event, and a lane with factor 0 never drops.
    q = np.array([0.0, 0.05, 0.2, 1.0])
    net = held_network(q)
    assert net.thinning.shape == (4, 1)
    start = init_state(net, np.tile([0, 10, 0], (4, 1)), jax.random.key(2), capacity=128)
    times = jnp.asarray([2.0, 5.0, 9.0])
    batch, counts = jax.jit(lambda s: advance_grid(net, s, times))(start)
    for i in range(4):
        lane_state = type(start)(
            t=start.t[i:i + 1], counts=start.counts[i:i + 1], rng=start.rng[i:i + 1],
            queue=start.queue[:, i:i + 1], head=start.head[:, i:i + 1],
            tail=start.tail[:, i:i + 1], events=start.events[i:i + 1],
            overflow=start.overflow[:, i:i + 1], negative=start.negative[i:i + 1])
        alone_net = held_network(float(q[i]))
        alone, alone_counts = advance_grid(alone_net, lane_state, times)
        np.testing.assert_array_equal(alone_counts[:, 0], np.asarray(counts)[:, i])
        assert int(alone.events[0]) == int(batch.events[i])
        assert int(alone.head[0, 0]) == int(batch.head[0, i])
    final = np.asarray(batch.counts)
    done = np.asarray(batch.head[0])
    assert final[0, 2] == done[0]                       # q = 0: every completion kept
    assert np.all(final[1:, 2] < done[1:])              # the others dropped some


def test_thinning_leaves_the_convert_networks_tables_unchanged():
    # Without a thinned channel the event indices, words and packing are those of the plain
    # method, so the default path's trajectories stay as they were (pinned by test_ssa*.py).
    plain = autorepressor(jt.preset("fig4"))
    repress = autorepressor(jt.preset("fig4", signal="repress"))
    ev, ev_r = _Events(plain), _Events(repress)
    assert plain.thinning is None and ev.DROP == {}
    assert ev.NOTHING == plain.n_reactions + plain.n_channels
    assert repress.thinned_by == (repress.index("T"),)
    assert ev_r.DROP == {0: repress.n_reactions + 1} and ev_r.packed
    # The dropped completion changes no count, adds one event and pops channel 0.
    column = ev_r.table[:, ev_r.DROP[0]]
    assert not column[:repress.n_species].any() and column[ev_r.EVENTS] == 1
    assert column[ev_r.POPS] == 1 and column[ev_r.PUSHES] == 0


def test_the_repress_networks_have_the_model_reactions():
    p = jt.preset("fig4", signal="repress", rho=0.3, omega=4.0, B_T=0.7)
    net = autorepressor(p)
    assert net.names[-1] == "T loss" and "T conversion" not in net.names
    r = net.names.index("T loss")
    assert net.change_now[r] == tuple(-(s == "T") for s in net.species)
    np.testing.assert_allclose(float(net.rates[r]), 0.7)
    np.testing.assert_allclose(float(net.thinning[0]), 0.3 / 4.0)
    slow = slow_scale_network(p, 64)
    r = slow.names.index("T loss")
    assert slow.change_now[r] == (0, -1, 0)
    assert slow.thinned_by == (slow.species.index("T"),)
    np.testing.assert_allclose(float(slow.thinning[0]), 0.3 / 4.0)
    assert autorepressor(p.replace(signal="convert")).names[-1] == "T conversion"


def test_thinning_is_checked_where_it_is_declared():
    with pytest.raises(ParameterError, match="thinning of reaction 'a' needs a non-consuming"):
        Reaction("a", {}, {"X": 1}, 1.0, thinning=("S", 0.1))
    with pytest.raises(ParameterError, match="thinning of reaction 'a' needs a non-consuming"):
        Reaction("a", {"X": 1}, {"Y": 1}, 1.0, delay=1.0, consuming=True, thinning=("S", 0.1))
    with pytest.raises(ParameterError, match="thinning factor of reaction 'a' must be >= 0"):
        Reaction("a", {}, {"X": 1}, 1.0, delay=1.0, thinning=("S", -0.1))
    with pytest.raises(ParameterError, match="names species 'S', which is not in species"):
        Network(("X",), [Reaction("a", {}, {"X": 1}, 1.0, delay=1.0, thinning=("S", 0.1))])
    net = held_network(np.array([0.1, 0.2, 0.3]))
    with pytest.raises(ParameterError, match=r"thinning has shape \(3, 1\).*state has 5 lanes"):
        jt.ssa.advance(net, init_state(net, [0, 1, 0], jax.random.key(0), lanes=5), 1.0)


# --- the T loop against the master equation, in both signals ---

# Small counts (A omega = 4 or 6, B = 1), fast rates O(1) so that each shapes the law; N = 1 T
# site. The production is made instantaneous (the master equation of a delayed process has no
# finite state): under "repress" its propensity is A omega D0 / (1 + q T), q the thinning
# factor the network carries. For "repress", rho T / omega ~ 2 cuts the production by ~2/3,
# and weak repression by the dimer (kp1, kpd small) lets rho move X (the autorepression
# would otherwise buffer it).
ME_PARAMS = {
    "convert": jt.KineticParams(A=2.0, B=1.0, tau=1.0, kpd=0.5, kmd=2.0, kp1=2.0, km1=1.0,
                                kp2=1.0, km2=1.0, A_T=1.0, B_T=1.0, N=1, omega=2.0),
    "repress": jt.KineticParams(A=3.0, B=1.0, tau=1.0, kpd=0.2, kmd=2.0, kp1=0.2, km1=1.0,
                                kp2=1.0, km2=1.0, A_T=2.0, B_T=1.0, N=1, omega=2.0, rho=2.0,
                                signal="repress"),
}
ME_NAMES = ("X", "XD", "D1", "D1T", "T", "var T")


def master_equation_stats(p, y_max=24, t_max=16):
    """Stationary means of X, XD, D1, D1T, T and the variance of T from the master equation
    of reactions 1-3, 5-10 and an instantaneous production (scipy sparse solve).

    States (X, XD, D1, D1T, T) with X + 2 XD + 2 D1 + D1T <= ``y_max`` and T <= ``t_max``
    (relative changes below 1e-4 against y_max = 32, t_max = 18 at ``ME_PARAMS``); moves out
    of the truncation are dropped. Written
    from docs/model.md sections 1, 2 and 10, not from the network."""
    w, n_sites = float(p.omega), int(p.N)
    pair = 0.5 if p.propensity == "combinatorial" else 1.0
    q = float(p.rho) / w if p.signal == "repress" else 0.0
    shape = (y_max + 1, y_max // 2 + 1, 2, n_sites + 1, t_max + 1)
    states = np.indices(shape).reshape(5, -1).T
    states = states[states[:, :4] @ np.array([1, 2, 2, 1]) <= y_max]
    x, d, b, k, T = states.T.astype(float)
    code = np.full(np.prod(shape), -1)
    code[np.ravel_multi_index(states.T, shape)] = np.arange(len(states))
    to_x = 1 if p.signal == "convert" else 0          # reaction 10: T -> X, or T -> 0
    moves = [((-2, 1, 0, 0, 0), pair * p.kpd / w * x * (x - 1)), ((2, -1, 0, 0, 0), p.kmd * d),
             ((-1, 0, 0, 0, 0), p.B * x), ((1, 0, 0, 0, 0), p.A * w * (1 - b) / (1 + q * T)),
             ((0, -1, 1, 0, 0), p.kp1 / w * (1 - b) * d), ((0, 1, -1, 0, 0), p.km1 * b),
             ((0, 0, 0, 0, 1), p.A_T * w * k),
             ((-1, 0, 0, 1, 0), p.kp2 / w * (n_sites - k) * x), ((1, 0, 0, -1, 0), p.km2 * k),
             ((to_x, 0, 0, 0, -1), p.B_T * T)]
    n = len(states)
    rows, cols, vals = [], [], []
    for step, rate in moves:
        rate = np.broadcast_to(np.asarray(rate, float), (n,))
        to = states + np.array(step)
        inside = np.all((to >= 0) & (to < np.array(shape)), axis=1) & (rate > 0)
        target = np.full(n, -1)
        target[inside] = code[np.ravel_multi_index(to[inside].T, shape)]
        i = np.flatnonzero(target >= 0)
        rows += [target[i], i]
        cols += [i, i]
        vals += [rate[i], -rate[i]]
    rows, cols, vals = (np.concatenate(a) for a in (rows, cols, vals))
    # Q^T pi = 0 with its first equation replaced by pi_0 = 1 (kept sparse), then normalised.
    keep = rows != 0
    generator_t = sp.csc_matrix((np.append(vals[keep], 1.0), (np.append(rows[keep], 0),
                                                               np.append(cols[keep], 0))),
                                shape=(n, n))
    pi = spl.spsolve(generator_t, np.eye(1, n)[0], permc_spec="MMD_AT_PLUS_A")
    pi = pi / pi.sum()
    means = states.T.astype(float) @ pi
    return np.append(means, ((states[:, 4] - means[4]) ** 2) @ pi)


def instantaneous_network(p):
    """``ssa.autorepressor(p)`` with its rates, stoichiometry and thinning factor, its
    production made instantaneous (the thinning becomes a factor 1/(1 + q T) of its
    propensity)."""
    net = autorepressor(p, with_T=True)
    rates = np.asarray(net.rates, float)
    reactions = []
    for r, name in enumerate(net.names):
        reac = {net.species[s]: nu for s, nu in net.reactants[r]}
        change = np.array(net.change_now[r])
        c = net.channel[r]
        propensity = None
        if c >= 0:
            change = change + np.array(net.change_late[c])
            if net.thinned_by[c] >= 0:
                q, s = float(np.asarray(net.thinning)[c]), net.species[net.thinned_by[c]]
                propensity = (lambda x, rate, q=q, s=s: rate * x["D0"] / (1 + q * x[s]))
        prod = dict(reac)
        for i, dv in enumerate(change):
            if dv:
                prod[net.species[i]] = prod.get(net.species[i], 0) + int(dv)
        prod = {s: v for s, v in prod.items() if v}
        reactions.append(Reaction(name, reac, prod, rates[r], propensity=propensity))
    return Network(net.species, reactions, convention=net.convention, genes=net.genes)


@pytest.mark.parametrize("signal,seed", [("convert", 11), ("repress", 12)])
def test_the_T_loop_equals_the_master_equation(signal, seed):
    # Per-lane time averages over t in [20, 420) are independent samples (one per lane): each z
    # over 256 lanes is a t statistic with 255 degrees of freedom; |z| < 4.5 fails with
    # probability ~1e-5, the 6 checks with ~6e-5. The last statistic is the mean of
    # (T - <T>)^2 around the master equation's mean: an unbiased check of T's variance.
    # Power, from the master equation: a 10% change moves a statistic by (relative to its
    # value, convert / repress) A_T: T +11% / +8%; B_T: T -9% / -7%; kp2: D1T +4.5% / +3%;
    # km2: D1T -4.5% / -3.4%; rho (repress only): X -2.5%, XD -4.2%. The standard errors are
    # 0.25-1% of the values (X: 0.25%), so each change is at least ~5 standard errors away;
    # the test asserts it (max |z| > 5 against the master equation of the wrong rates).
    p = ME_PARAMS[signal]
    net = instantaneous_network(p)
    lanes = 256
    start = init_state(net, autorepressor_counts(p, X=4), jax.random.key(seed), lanes=lanes)
    times = np.arange(20.0, 420.0, 0.5)               # from 20 relaxation times 1/B on
    _, counts = jax.jit(lambda s: advance_grid(net, s, times))(start)
    c = np.asarray(counts, float)
    expected = master_equation_stats(p)

    def z_scores(ref):
        cols = [c[:, :, net.index(n)] for n in ME_NAMES[:5]]
        per_lane = np.stack([v.mean(axis=0) for v in cols] +
                            [((cols[4] - ref[4]) ** 2).mean(axis=0)], axis=1)
        err = per_lane.std(axis=0, ddof=1) / math.sqrt(lanes)
        return (per_lane.mean(axis=0) - ref) / err

    z = z_scores(expected)
    assert np.all(np.abs(z) < 4.5), dict(zip(ME_NAMES, np.round(z, 2)))
    wrong = ["A_T", "B_T", "kp2", "km2"] + (["rho"] if signal == "repress" else [])
    for name in wrong:
        off = z_scores(master_equation_stats(p.replace(**{name: 1.1 * getattr(p, name)})))
        assert np.max(np.abs(off)) > 5, (name, dict(zip(ME_NAMES, np.round(off, 2))))


# --- the slow-scale network against the exact one ---

def two_sample_z(a, b):
    return (a.mean() - b.mean()) / math.sqrt(a.var(ddof=1) / a.size + b.var(ddof=1) / b.size)


def test_slow_scale_with_repress_equals_the_exact_engine():
    # Lone cells with the T loop (N = 2 sites, fig2b's fast rates, 1000x the slow ones) and a
    # signal strong enough to matter (rho theta ~ 0.5). Per-lane time means and variances of
    # X and T over t in [20, 120) are one independent pair per lane; each two-sample |z| <= 3.5
    # fails with probability 4.7e-4 under the null, the 4 checks with 1.9e-3. Against the same
    # exact run, the convert signal's slow-scale run is far off: the checks see the signal.
    p = jt.preset("fig2b", N=2, A_T=5.0, B_T=1.0, signal="repress", rho=0.3)
    lanes, ts = 64, np.arange(20.0, 120.0, 0.25)
    start = autorepressor_counts(p, X=4)
    net = autorepressor(p)
    exact = simulate(net, init_state(net, start, jax.random.key(41), lanes=lanes, capacity=256),
                     ts=ts)
    slow = simulate_slow_scale(p, start, jax.random.key(42), lanes, ts=ts, capacity=256)
    other = simulate_slow_scale(p.replace(signal="convert"), start, jax.random.key(43), lanes, ts=ts,
                                capacity=256)
    species = jt.ssa.network.AUTOREPRESSOR_SPECIES
    far = 0.0
    for name in ("X", "T"):
        i = species.index(name)
        e, s, o = (r.counts[:, :, i].astype(float) for r in (exact, slow, other))
        for what in (np.mean, np.var):
            z = two_sample_z(what(e, axis=0), what(s, axis=0))
            assert abs(z) <= 3.5, (name, what.__name__, z)
            far = max(far, abs(two_sample_z(what(e, axis=0), what(o, axis=0))))
    assert far > 10, far
    assert exact.events.sum() > 30 * slow.events.sum()


# --- the coupled tissue ---

def test_a_lane_at_another_system_size_is_the_network_of_that_size():
    # The coupled tissue's volume="area" scales each lane's network by its area: rates and the
    # thinning factor rho / omega_i must be those of the network built at omega_i.
    from jaxtissue.ssa.network import at_system_size

    p = jt.preset("fig4", signal="repress", rho=0.3, omega=2.0)
    scale = np.array([1.0, 0.5, 1.7])
    net = at_system_size(autorepressor(p), scale)
    for i, s in enumerate(scale):
        alone = autorepressor(p.replace(omega=2.0 * s))
        np.testing.assert_allclose(np.asarray(net.rates[i]), np.asarray(alone.rates), rtol=1e-6)
        np.testing.assert_allclose(np.asarray(net.thinning[i]), np.asarray(alone.thinning),
                                   rtol=1e-6)


def test_stochastic_repress_tissue_follows_the_deterministic_one_at_large_omega():
    # The exact stochastic tissue with the repressive signal (12 cells, omega = 10, below
    # Hopf, T loop and transport on) against the deterministic tissue from the same
    # random-phase history, as tests/test_coupled.py does for the convert signal: the cell- and
    # time-averaged X/omega after t = 10 agree within 3 standard errors (4 batch means) plus
    # the finite-size bias ~1/omega of the feedback's curvature. rho = 0.5 cuts x* by a
    # quarter, so a signal not applied (theta ignored) or applied twice is outside the
    # tolerance.
    from jaxtissue import coupled as cp
    from jaxtissue.coupled.run import run_coupled
    from jaxtissue.tissue import stripe

    kp = jt.preset("fig4", N=1, A_T=5.0, alpha=0.5, B_T=1.0, omega=10.0, signal="repress",
                   rho=0.5)
    args = (stripe(3, 4), kp, jt.TissueParams())
    stoch = run_coupled(*args, cp.Coupling(kinetics="stochastic"), jax.random.key(0), t1=30.0,
                        save_every=0.5, progress=False)
    det = run_coupled(*args, cp.Coupling(), jax.random.key(0), t1=30.0, save_every=0.5,
                      progress=False)
    settled = lambda run, what="x": np.array([np.mean(f[what][f["alive"]])
                                              for f in run.frames])[20:]
    xs, xd = settled(stoch), settled(det)
    blocks = xs[: xs.size // 4 * 4].reshape(4, -1).mean(axis=1)
    x_star, theta_star = (float(v) for v in jt.steady_state(kp))
    tol = 3 * blocks.std(ddof=1) / 2.0 + 1.0 / float(kp.omega)
    assert abs(xs.mean() - xd.mean()) < tol, (xs.mean(), xd.mean(), tol)
    assert abs(xd[-1] - x_star) < 0.05 * x_star            # the deterministic tissue settled
    # The signal matters at this tolerance: without it (rho = 0) or twice as strong, the
    # deterministic steady state moves by more than the tolerance (x* = 3.29, 2.41, 2.01 at
    # rho = 0, 0.5, 1).
    for rho in (0.0, 1.0):
        assert abs(float(jt.steady_state(kp.replace(rho=rho)).x) - x_star) > tol, (rho, tol)
    assert stoch.events.sum() > 1e6                          # the SSA did run
