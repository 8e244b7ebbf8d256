"""The delayed SSA: exact distributions (DSMTS-style statistical tests), queues, streams, errors.

Statistical tests follow DSMTS (Evans et al., "The SBML discrete stochastic models test suite",
Bioinformatics 24 (2008) 285): for n independent runs, z = sqrt(n) (mean - mu) / sigma must lie in
[-3, 3] and y = sqrt(n/2) (S^2 / sigma^2 - 1) in [-5, 5]. Under the CLT each z check fails with
probability 0.27% and each y check with < 1e-6 for near-normal counts, so with the checks below
(about 40 in all) a correct engine fails a given seed with probability < 15%; the seeds are fixed,
so the suite is deterministic. Expected means and variances come from closed forms, or (for the
dimerisation 003-01) from the master equation solved with scipy.linalg.expm.
"""

import dataclasses

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest
import scipy.linalg

import jaxtissue as jt
from jaxtissue import CapacityError, ParameterError, SolverError
from jaxtissue.results import NONFINITE, SUCCESS, Result
from jaxtissue.ssa import (Network, Reaction, advance, autorepressor, autorepressor_counts,
                           divide, init_state, simulate)
from jaxtissue.ssa.driver import grow_capacity
from jaxtissue.ssa.queue import pending_times


def dsmts_check(samples, mu, var, label=""):
    """Assert the DSMTS z and y scores of ``samples`` (T, n) against means/variances (T,)."""
    samples = np.asarray(samples, float)
    n = samples.shape[1]
    mu, var = np.asarray(mu, float), np.asarray(var, float)
    z = np.sqrt(n) * (samples.mean(1) - mu) / np.sqrt(var)
    y = np.sqrt(n / 2) * (samples.var(1, ddof=1) / var - 1)
    assert np.all(np.abs(z) <= 3), f"{label} z = {z}"
    assert np.all(np.abs(y) <= 5), f"{label} y = {y}"


# --- non-delayed DSMTS models ---

def test_dsmts_001_01_birth_death():
    lam, mu, x0 = 0.1, 0.11, 100
    net = Network(("X",), [Reaction("birth", {"X": 1}, {"X": 2}, lam),
                           Reaction("death", {"X": 1}, {}, mu)])
    ts = np.array([5.0, 20.0, 50.0])
    rec = simulate(net, init_state(net, [x0], jax.random.key(11), lanes=3000), ts=ts, chunk=3)
    r = lam - mu
    mean = x0 * np.exp(r * ts)
    var = x0 * (lam + mu) / r * np.exp(r * ts) * (np.exp(r * ts) - 1)
    dsmts_check(rec.counts[:, :, 0], mean, var, "001-01")


def test_dsmts_002_01_immigration_death():
    net = Network(("X",), [Reaction("immigration", {}, {"X": 1}, 1.0),
                           Reaction("death", {"X": 1}, {}, 0.1)])
    ts = np.array([2.0, 10.0, 40.0])
    rec = simulate(net, init_state(net, [0], jax.random.key(12), lanes=3000), ts=ts, chunk=3)
    mean = 10 * (1 - np.exp(-0.1 * ts))
    dsmts_check(rec.counts[:, :, 0], mean, mean, "002-01")


def test_dsmts_003_01_dimerisation_against_master_equation():
    # 2P -> P2 (k1 = 0.001, propensity k1 P (P-1)/2), P2 -> 2P (k2 = 0.01); P = 100, P2 = 0.
    k1, k2, p0 = 0.001, 0.01, 100
    net = Network(("P", "P2"), [Reaction("dimerisation", {"P": 2}, {"P2": 1}, k1),
                                Reaction("dissociation", {"P2": 1}, {"P": 2}, k2)],
                  convention="combinatorial")
    ts = np.array([5.0, 20.0, 50.0])
    rec = simulate(net, init_state(net, [p0, 0], jax.random.key(13), lanes=3000), ts=ts, chunk=3)
    # Master equation on the states P2 = 0..50 (P = 100 - 2 P2), an independent method.
    d = np.arange(p0 // 2 + 1)
    p = p0 - 2 * d
    up = k1 * p * (p - 1) / 2
    down = k2 * d
    Q = np.diag(-(up + down)) + np.diag(up[:-1], -1) + np.diag(down[1:], 1)
    start = np.zeros(d.size)
    start[0] = 1
    for i, t in enumerate(ts):
        prob = scipy.linalg.expm(Q * t) @ start
        for name, values, col in (("P", p, 0), ("P2", d, 1)):
            m = prob @ values
            v = prob @ values ** 2 - m ** 2
            dsmts_check(rec.counts[i:i + 1, :, col], [m], [v], f"003-01 {name} t={t}")


# --- delayed channels ---

def test_delayed_production_is_poisson():
    A, B, tau = 10.0, 1.0, 1.5
    net = Network(("X",), [Reaction("production", {}, {"X": 1}, A, delay=tau),
                           Reaction("degradation", {"X": 1}, {}, B)])
    ts = np.array([1.0, 1.49, 2.0, 3.0, 8.0])
    rec = simulate(net, init_state(net, [0], jax.random.key(21), lanes=3000), ts=ts, chunk=5)
    x = rec.counts[:, :, 0]
    assert np.all(x[:2] == 0)       # nothing completes before tau
    mean = A / B * (1 - np.exp(-B * (ts[2:] - tau)))
    dsmts_check(x[2:], mean, mean, "delayed production")


def test_prefilled_queue_gives_a_start_under_way():
    # Production initiated at rate A during (-tau, 0] completes during (0, tau]: with those
    # events pre-filled, births form a Poisson process of rate A from t = 0 on, so from an empty
    # start X(t) ~ Poisson((A/B)(1 - exp(-B t))) at every t, before tau too (M/M/inf).
    A, B, tau, lanes = 10.0, 1.0, 1.5, 3000
    net = Network(("X",), [Reaction("production", {}, {"X": 1}, A, delay=tau),
                           Reaction("degradation", {"X": 1}, {}, B)])
    rng = np.random.default_rng(5)
    n = rng.poisson(A * tau, lanes)
    pending = np.full((lanes, n.max()), np.inf)
    for lane, k in enumerate(n):
        pending[lane, :k] = np.sort(rng.uniform(0.0, tau, k))
    state = init_state(net, [0], jax.random.key(23), lanes=lanes, capacity=4,
                       pending={"production": pending})
    assert state.capacity >= n.max()  # grown to hold the pre-filled events
    ts = np.array([0.3, 1.0, 1.49, 2.0, 4.0])
    x = simulate(net, state, ts=ts, chunk=5).counts[:, :, 0]
    mean = A / B * (1 - np.exp(-B * ts))
    dsmts_check(x, mean, mean, "pre-filled delayed production")


@pytest.mark.parametrize("pending, fragment", [
    ({"nothing": [0.5]}, "unknown reaction 'nothing'"),
    ({"degradation": [0.5]}, "'degradation' has no delay"),
    ({"production": [0.9, 0.5]}, "must be increasing"),
    ({"production": [np.inf, 0.5]}, "padded at the end with inf"),
    ({"production": [2.0]}, "outside [t0, t0 + delay] = [0, 1.5]: 2.0"),
    ({"production": [[0.5]] * 3}, "must have shape (n,) or (2, n)"),
])
def test_prefilled_queue_bad_input(pending, fragment):
    net = Network(("X",), [Reaction("production", {}, {"X": 1}, 1.0, delay=1.5),
                           Reaction("degradation", {"X": 1}, {}, 1.0)])
    with pytest.raises(ParameterError) as info:
        init_state(net, [0], jax.random.key(0), lanes=2, pending=pending)
    assert fragment in str(info.value)


def test_consuming_channel_holds_molecules_for_tau_and_grid_is_exact():
    # S -> Y with delay tau, consuming, at constant rate k: the molecules in transit,
    # M - S - Y, are Poisson(k min(t, tau)); Y is Poisson(k max(t - tau, 0)).
    k, tau, M = 5.0, 2.0, 100000
    net = Network(("S", "Y"), [Reaction("transit", {"S": 1}, {"Y": 1}, k, delay=tau,
                                        consuming=True,
                                        propensity=lambda x, rate: rate * (x["S"] > 0))])
    ts = np.array([0.5, 2.0, 3.0, 6.0])
    rec = simulate(net, init_state(net, [M, 0], jax.random.key(22), lanes=3000), ts=ts, chunk=4)
    S, Y = rec.counts[:, :, 0], rec.counts[:, :, 1]
    transit = M - S - Y
    dsmts_check(transit, k * np.minimum(ts, tau), k * np.minimum(ts, tau), "in transit")
    assert np.all(Y[:2] == 0)
    dsmts_check(Y[2:], k * (ts[2:] - tau), k * (ts[2:] - tau), "completed")
    # Exact-grid rule at the final time: pending completions are those initiated in
    # (t - tau, t), i.e. due in [t, t + tau), and the queue holds exactly the molecules in transit.
    st = rec.state
    pend = pending_times(st.queue[0], st.head[0], st.tail[0])
    t = float(st.t[0])
    assert t == ts[-1]
    assert all(np.all((p >= t) & (p < t + tau + 1e-5)) for p in pend)
    assert np.array_equal([len(p) for p in pend], transit[-1])
    assert all(np.all(np.diff(p) >= 0) for p in pend)          # FIFO order


def test_lone_autorepressor_balance_A_D0_equals_B_X():
    # At stationarity total protein is made at rate A<D0> and lost at rate B<X>.
    p = jt.preset("fig2b")
    net = autorepressor(p)
    st = init_state(net, autorepressor_counts(p, X=4), jax.random.key(31), lanes=48, capacity=256)
    ts = np.arange(20.0, 60.0, 0.1)
    rec = simulate(net, st, ts=ts)
    X, D0 = rec.counts[:, :, 0], rec.counts[:, :, 2]
    d = (p.A * D0 - p.B * X).mean(axis=0)           # one independent value per lane
    z = np.sqrt(d.size) * d.mean() / d.std(ddof=1)
    assert abs(z) < 3, z
    # The promoter conserves D0 + D1 = 1, and T stays untouched without reactions 7-10.
    assert np.all(rec.counts[:, :, 2] + rec.counts[:, :, 3] == 1)
    assert np.all(rec.counts[:, :, 4:] == [0, 0, 0])


def _reduced_dde_no_history(p, ts, dt=1e-3):
    """Heun integration of Eq. 10 (theta = 0, prefactor c = delta) with no production before
    tau (the SSA starts with an empty queue): an independent reference for the SSA mean."""
    n = int(round(ts[-1] / dt)) + 1
    lag = int(round(p.tau / dt))
    x = np.zeros(n)
    prod = lambda i: p.A / (1 + p.K * x[i - lag] ** 2) if i >= lag else 0.0
    f = lambda i, xi: (prod(i) - p.B * xi) / (1 + 4 * p.c * xi)
    for i in range(n - 1):
        k1 = f(i, x[i])
        k2 = f(i + 1, x[i] + dt * k1)       # x[i + 1 - lag] is known since lag >= 1
        x[i + 1] = x[i] + dt / 2 * (k1 + k2)
    return np.interp(ts, np.arange(n) * dt, x)


def test_mean_converges_to_dde_as_omega_grows():
    # At omega = 16 the mean of X/omega follows the reduced DDE within 3 standard errors plus
    # 2% (the quasi-steady-state error of the fast reactions, rates ~1000 vs B = 5). The
    # single promoter's switching noise does not shrink with omega, hence the 24 lanes.
    p = jt.preset("fig2b", omega=16.0)
    ts = np.array([6.5, 7.0, 8.0, 10.0, 14.0])
    ref = _reduced_dde_no_history(p, ts)
    net = autorepressor(p)
    lanes = 24
    rec = simulate(net, init_state(net, autorepressor_counts(p), jax.random.key(41), lanes=lanes,
                                   capacity=2048), ts=ts, chunk=5)
    x = rec.counts[:, :, 0] / p.omega
    se = x.std(1, ddof=1) / np.sqrt(lanes)
    assert np.all(np.abs(x.mean(1) - ref) <= 3 * se + 0.02 * ref), (x.mean(1), ref, se)
    # The transient is resolved: X/omega rises from 0 at tau to ~4 and falls back.
    assert ref[0] > 2 and ref[3] > ref[4] + 0.5


# --- queues: no event lost ---

def _burst_network(rate=50.0, tau=1.0):
    return Network(("X",), [Reaction("production", {}, {"X": 1}, rate, delay=tau),
                            Reaction("degradation", {"X": 1}, {}, 1.0)])


def test_queue_growth_repeats_the_chunk_exactly():
    net = _burst_network(rate=12.0)
    ts = np.array([0.5, 1.0, 1.5, 3.0])
    key = jax.random.key(51)
    big = simulate(net, init_state(net, [0], key, lanes=8, capacity=64), ts=ts, chunk=2)
    small = simulate(net, init_state(net, [0], key, lanes=8, capacity=16), ts=ts, chunk=2)
    assert small.state.capacity == 32       # ~12 pending on average: it overflowed 16 once
    np.testing.assert_array_equal(small.counts, big.counts)
    np.testing.assert_array_equal(small.events, big.events)


def test_queue_overflow_raises_with_lane_and_capacity():
    net = _burst_network()
    st = init_state(net, [0], jax.random.key(52), lanes=4, capacity=8)
    # ~50 initiations per lane before the first completion at t = 1: every lane overflows.
    with pytest.raises(CapacityError, match=r"lane 0, delayed channel 0 \('production'\), "
                       r"t = 0\.\d+: the queue buffer is full \(capacity 8, needs at least 9\)"):
        simulate(net, st, ts=np.array([1.0]), grow=False)


def test_tuning_and_chunking_do_not_change_trajectories():
    # With T (A_T small so the counts stay small) and a queue that crosses the head block.
    p = jt.preset("fig2b", N=1, A_T=5.0)
    net = autorepressor(p)
    st = init_state(net, autorepressor_counts(p, X=3), jax.random.key(53), lanes=6, capacity=256)
    a = jax.jit(lambda s: advance(net, s, 6.5))(st)
    assert np.asarray(a.head).max() > 8 and np.asarray(a.tail - a.head).max() > 4   # 2+ windows
    # Tiny windows and tail blocks (lanes stall at nearly every delayed event), and large ones.
    for tuning in (dict(block=2, inner=5, tail=1), dict(block=16, inner=40, tail=40)):
        b = jax.jit(lambda s: advance(net, s, 6.5, **tuning))(st)
        for f in ("t", "counts", "rng", "head", "tail", "events"):
            np.testing.assert_array_equal(getattr(a, f), getattr(b, f), err_msg=f"{f} {tuning}")
        np.testing.assert_array_equal(a.queue[..., :-1], b.queue[..., :-1])  # not the scratch slot


def test_divide_splits_molecules_and_queued_events_binomially():
    # 400 parents with 100 X and ~50 pending completions each; children in lanes 400..799.
    net = Network(("X", "Y"), [Reaction("production", {}, {"X": 1}, 50.0, delay=1.0),
                               Reaction("idle", {"Y": 1}, {}, 0.0)])
    n = 400
    st = init_state(net, np.tile([100, 0], (2 * n, 1)), jax.random.key(71), capacity=128)
    st = jax.jit(lambda s: advance(net, s, 0.99))(st)
    before = pending_times(st.queue[0], st.head[0], st.tail[0])
    parent, child = jnp.arange(n), jnp.arange(n, 2 * n)
    out = jax.jit(divide)(net, st, parent, child, jax.random.key(72))
    counts, t = np.asarray(out.counts), np.asarray(out.t)
    np.testing.assert_array_equal(counts[:n] + counts[n:], np.asarray(st.counts[:n]))
    np.testing.assert_array_equal(t[n:], t[:n])
    after = pending_times(out.queue[0], out.head[0], out.tail[0])
    for i in range(n):
        a, b = after[i], after[n + i]
        assert np.all(np.diff(a) >= 0) and np.all(np.diff(b) >= 0)          # FIFO kept
        np.testing.assert_array_equal(np.sort(np.concatenate([a, b])), before[i])
    # Binomial(100, 1/2) molecules and Binomial(m, 1/2) events to the child (DSMTS scores).
    dsmts_check(counts[n:, :1].T, [50.0], [25.0], "divided X")
    m = np.array([len(b) for b in before[:n]])
    got = np.array([len(a) for a in after[n:]])
    z = (got - m / 2).sum() / np.sqrt((m / 4).sum())
    assert abs(z) < 3, z
    # Both daughters go on: every queued event completes by t = 2 and no lane is flagged.
    done = jax.jit(lambda s: advance(net, s, 2.0))(out)
    x_gain = np.asarray(done.counts[:, 0]) - counts[:, 0]
    assert np.all(x_gain >= np.array([len(a) for a in after]))
    assert not np.asarray(done.overflow).any() and not np.asarray(done.negative).any()


# --- random streams, jit, vmap ---

def test_same_key_same_result_and_vmap_over_keys_equals_separate_runs():
    net = _burst_network(rate=5.0)
    run = jax.jit(lambda key: advance(net, init_state(net, [0], key, lanes=3), 4.0).counts)
    keys = jax.random.split(jax.random.key(61), 4)
    separate = np.stack([np.asarray(run(k)) for k in keys])
    np.testing.assert_array_equal(np.asarray(jax.vmap(run)(keys)), separate)
    np.testing.assert_array_equal(np.asarray(run(keys[0])), separate[0])
    assert not np.array_equal(separate[0], separate[1])


def test_uniforms_pass_moment_and_serial_correlation_checks():
    from jaxtissue.ssa.rng import next_uniform, seed_lanes

    s = seed_lanes(jax.random.key(62), 1000).T

    def body(s, _):
        s, u = next_uniform(s, jnp.float32)
        return s, u

    _, u = jax.lax.scan(body, s, None, length=200)
    u = np.asarray(u, float)                        # (200, 1000)
    n = u.size
    assert abs(np.sqrt(n) * (u.mean() - 0.5) / np.sqrt(1 / 12)) < 4     # p ~ 6e-5
    assert u.min() > 0 and u.max() <= 1
    lag1 = np.mean((u[1:] - 0.5) * (u[:-1] - 0.5)) / (1 / 12)
    assert abs(lag1) * np.sqrt(n) < 4
    across = np.mean((u[:, 1:] - 0.5) * (u[:, :-1] - 0.5)) / (1 / 12)     # neighbouring lanes
    assert abs(across) * np.sqrt(n) < 4


def test_counts_never_negative_and_user_propensity_error():
    net = Network(("X",), [Reaction("death", {"X": 1}, {}, 1.0),
                           Reaction("bad", {"X": 1}, {}, 1.0, propensity=lambda x, k: k + 0 * x["X"])])
    with pytest.raises(ParameterError, match=r"lane \d+ went negative \(X = -1\)"):
        simulate(net, init_state(net, [2], jax.random.key(63), lanes=4), ts=np.array([20.0]))
    p = jt.preset("fig4")
    net = autorepressor(p)
    rec = simulate(net, init_state(net, autorepressor_counts(p, X=5), jax.random.key(64),
                                   lanes=4), ts=np.linspace(0.01, 0.05, 5))
    assert rec.counts.min() >= 0
    assert np.all(rec.counts[:, :, 5] + rec.counts[:, :, 6] == p.N)   # T operators conserved


# --- bad input ---

@pytest.mark.parametrize("build, fragment", [
    (lambda: Reaction("r", {"X": 1}, {}, -1.0), "rate of reaction 'r' must be >= 0"),
    (lambda: Reaction("r", {}, {"X": 1}, 1.0, delay=0.0), "delay of reaction 'r' must be > 0"),
    (lambda: Reaction("r", {}, {"X": 1}, 1.0, delay=-2.0), "delay of reaction 'r' must be > 0"),
    (lambda: Reaction("r", {"X": 1.5}, {}, 1.0), "coefficient of 'X' must be a positive integer"),
    (lambda: Network(("X",), [Reaction("r", {"Y": 1}, {}, 1.0)]),
     "reactants of reaction 'r' name species 'Y', which is not in species"),
    (lambda: Network(("X", "X"), [Reaction("r", {"X": 1}, {}, 1.0)]), "species names must be unique"),
    (lambda: Network(("X",), [Reaction("r", {"X": 1}, {}, 1.0, delay=1.0)]),
     "non-consuming but its net change removes X"),
    (lambda: init_state(_burst_network(), [1.5], jax.random.key(0)),
     "counts must be a non-negative integer"),
    (lambda: init_state(_burst_network(), [-1], jax.random.key(0)), "counts must be >= 0"),
    (lambda: init_state(_burst_network(), [1, 2], jax.random.key(0)),
     r"counts must have shape \(S,\) or \(L, S\) with S = 1"),
    (lambda: simulate(_burst_network(), init_state(_burst_network(), [0], jax.random.key(0)),
                      ts=[1.0, 3.0, 2.0], t1=3.0),
     "ts must be strictly increasing, got 3.0 then 2.0"),
    (lambda: advance(_burst_network(), init_state(_burst_network(), [0], jax.random.key(0)), 1.0,
                     block=0), "block must be a positive integer, got 0"),
    (lambda: advance(_burst_network(), init_state(_burst_network(), [0], jax.random.key(0)), 1.0,
                     tail=2.5), "tail must be a positive integer, got 2.5"),
])
def test_bad_input_names_what_is_wrong(build, fragment):
    with pytest.raises(ParameterError, match=fragment):
        build()


def _reference_lane(net, counts, words, t_ends):
    """A plain per-event delay-rejection SSA of one lane (Python loop over events, list
    queues), drawing from the same xoshiro128+ stream as the engine, in float32 like it.

    It follows the engine's documented arithmetic: times relative to each call's start t0,
    completion times stored absolute (t0 + (t + delay)) and read back relative, two draws per
    decision (u1 for the waiting time, u2 for the reaction), a reaction j where
    cum[j-1] < u2 a0 <= cum[j]."""
    f32 = np.float32
    words = [np.uint32(w) for w in words]

    def uniform():
        s0, s1, s2, s3 = words
        out = np.uint32((int(s0) + int(s3)) & 0xFFFFFFFF)
        t = np.uint32(s1 << np.uint32(9))
        s2 ^= s0
        s3 ^= s1
        s1 ^= s2
        s0 ^= s3
        s2 ^= t
        s3 = np.uint32((s3 << np.uint32(11)) | (s3 >> np.uint32(21)))
        words[:] = [s0, s1, s2, s3]
        return f32((out >> np.uint32(8)) + 1) * f32(2.0 ** -24)

    x = np.array(counts, np.int64)
    queues = [[] for _ in range(net.n_channels)]
    delays = np.asarray(net.delays, f32)
    rates = np.asarray(net.rates, f32)
    t0, out = f32(0.0), []
    for t_end in t_ends:
        s, s_end = f32(0.0), f32(f32(t_end) - t0)
        while s_end > 0:                # a lane already at t_end is left as it is
            fronts = [f32(q[0] - t0) if q else f32(np.inf) for q in queues]
            k = int(np.argmin(fronts)) if queues else 0
            t_comp = fronts[k] if queues else f32(np.inf)
            a = []
            for r, reactants in enumerate(net.reactants):
                v = rates[r]
                for sp, nu in reactants:
                    for m in range(nu):
                        v = f32(v * f32(max(x[sp] - m, 0)))
                a.append(v)
            cum = np.cumsum(np.array(a, f32), dtype=f32)
            u1, u2 = uniform(), uniform()
            expo = f32(-np.asarray(jnp.log(jnp.float32(u1))))
            t_react = f32(s + f32(expo / cum[-1])) if cum[-1] > 0 else f32(np.inf)
            if t_comp < min(t_react, s_end):
                x += net.change_late[k]
                queues[k].pop(0)
                s = t_comp
            elif t_react < s_end:
                j = int(np.sum(cum[:-1] < f32(u2 * cum[-1])))
                x += net.change_now[j]
                if net.channel[j] >= 0:
                    c = net.channel[j]
                    queues[c].append(f32(t0 + f32(t_react + delays[c])))
                s = t_react
            else:
                break
        t0 = max(t0, f32(t_end))
        out.append(x.copy())
    return np.array(out), [np.array(q, f32) for q in queues], np.array(words, np.uint32)


def test_engine_equals_a_plain_per_event_reference():
    # A second implementation of the same method: the batched engine (windows, tail blocks,
    # pipelined decisions) must make exactly the per-event loop's choices, lane by lane.
    p = jt.preset("fig2b", N=1, A_T=5.0)
    net = autorepressor(p)
    st = init_state(net, autorepressor_counts(p, X=3), jax.random.key(61), lanes=3, capacity=256)
    t_ends = [1.5, 4.0, 7.25]
    step = jax.jit(lambda s, t: advance(net, s, t, block=2, tail=2, inner=7))
    got, s = [], st
    for t in t_ends:
        s = step(s, t)
        got.append(np.asarray(s.counts))
    got = np.stack(got, axis=1)
    pend = pending_times(s.queue[0], s.head[0], s.tail[0])
    assert not np.asarray(s.overflow).any()
    assert int(np.asarray(s.events).min()) > 300 and min(len(q) for q in pend) > 3
    for lane in range(3):
        counts, queues, words = _reference_lane(net, np.asarray(st.counts[lane]),
                                                np.asarray(st.rng[lane]), t_ends)
        np.testing.assert_array_equal(got[lane], counts, err_msg=f"lane {lane}")
        np.testing.assert_array_equal(pend[lane], queues[0], err_msg=f"lane {lane} queue")
        np.testing.assert_array_equal(np.asarray(s.rng[lane]), words, err_msg=f"lane {lane}")


def _lane(state, i):
    """Lane i of a state, as a state of one lane."""
    lane_axis = dict(queue=1, head=1, tail=1, overflow=1)
    return type(state)(**{f: jnp.take(getattr(state, f), jnp.array([i]), axis=lane_axis.get(f, 0))
                          for f in ("t", "counts", "rng", "queue", "head", "tail", "events",
                                    "overflow", "negative")})


def test_one_lane_loop_equals_the_reference_and_the_batch():
    # A lone lane runs its own loop (engine._one_lane: rings updated in place, the whole grid in
    # one loop). It must make the per-event reference's choices and leave every field of the
    # state as the batched loop leaves that lane, through a grid with a repeated time.
    p = jt.preset("fig2b", N=1, A_T=5.0)
    net = autorepressor(p)
    st = init_state(net, autorepressor_counts(p, X=3), jax.random.key(61), lanes=3, capacity=256)
    t_ends = [1.5, 4.0, 4.0, 7.25]
    batch, batch_counts = jax.jit(lambda s: jt.ssa.advance_grid(
        net, s, jnp.asarray(t_ends)))(st)
    for lane in range(3):
        one = _lane(st, lane)
        grid_state, grid_counts = jt.ssa.advance_grid(net, one, jnp.asarray(t_ends))
        stepped = one
        for t in t_ends:
            stepped = jax.jit(lambda s, t: advance(net, s, t))(stepped, t)
        ref_counts, ref_queues, ref_words = _reference_lane(
            net, np.asarray(one.counts[0]), np.asarray(one.rng[0]), t_ends)
        np.testing.assert_array_equal(np.asarray(grid_counts)[:, 0], ref_counts, f"lane {lane}")
        np.testing.assert_array_equal(np.asarray(grid_state.rng[0]), ref_words)
        np.testing.assert_array_equal(pending_times(grid_state.queue[0], grid_state.head[0],
                                                    grid_state.tail[0])[0], ref_queues[0])
        np.testing.assert_array_equal(np.asarray(grid_counts), np.asarray(batch_counts)[:, lane:lane + 1])
        for got in (grid_state, stepped):
            for f in ("t", "counts", "rng", "head", "tail", "events", "overflow", "negative"):
                np.testing.assert_array_equal(getattr(got, f), getattr(_lane(batch, lane), f),
                                              err_msg=f"lane {lane} {f}")
            np.testing.assert_array_equal(got.queue[..., :-1], _lane(batch, lane).queue[..., :-1])


@pytest.mark.parametrize("case", ["no delays", "dimerisation", "consuming", "float64", "chain"])
def test_one_lane_loop_equals_the_batch_on_other_networks(case):
    # Networks without delayed channels, with a second-order reaction, with a consuming
    # channel in a ring of 100 (not a power of 2), in float64, and a chain of 14 species whose
    # event words are too wide to pack the counter changes (the select fallback).
    import contextlib

    chain = tuple(f"S{i}" for i in range(14))

    x64 = jax.enable_x64(True) if case == "float64" else contextlib.nullcontext()
    with x64:
        net, x0, capacity, ts = {
            "no delays": (Network(("X",), [Reaction("b", {"X": 1}, {"X": 2}, 0.1),
                                           Reaction("d", {"X": 1}, {}, 0.11)]),
                          [100], 8, [1.0, 5.0, 20.0]),
            "dimerisation": (Network(("P", "P2"), [Reaction("f", {"P": 2}, {"P2": 1}, 0.001),
                                                   Reaction("r", {"P2": 1}, {"P": 2}, 0.01)]),
                             [100, 0], 8, [1.0, 5.0, 20.0]),
            "consuming": (Network(("X", "Y"), [Reaction("c", {"X": 1}, {"Y": 1}, 0.5, delay=2.0,
                                                        consuming=True)]),
                          [50, 0], 100, [0.5, 1.0, 3.0, 10.0]),
            "float64": (_burst_network(rate=10.0), [0], 64, [1.0, 2.5, 7.0]),
            "chain": (Network(chain, [Reaction("in", {}, {"S0": 1}, 5.0, delay=0.5)] + [
                Reaction(f"r{i}", {chain[i]: 1}, {chain[i + 1]: 1}, 1.0) for i in range(13)] + [
                Reaction("out", {"S13": 1}, {}, 1.0)]), [3] * 14, 64, [1.0, 3.0, 6.0]),
        }[case]
        if case == "chain":
            assert not jt.ssa.engine._Events(net).packed
        st = init_state(net, x0, jax.random.key(5), lanes=3, capacity=capacity)
        batch, batch_counts = jt.ssa.advance_grid(net, st, jnp.asarray(ts))
        assert int(np.asarray(batch.events).min()) > 20
        for lane in range(3):
            alone, counts = jt.ssa.advance_grid(net, _lane(st, lane), jnp.asarray(ts))
            np.testing.assert_array_equal(counts, np.asarray(batch_counts)[:, lane:lane + 1])
            for f in ("t", "counts", "rng", "head", "tail", "events", "overflow", "negative"):
                np.testing.assert_array_equal(getattr(alone, f), getattr(_lane(batch, lane), f),
                                              err_msg=f"{case} lane {lane} {f}")
            np.testing.assert_array_equal(alone.queue[..., :-1], _lane(batch, lane).queue[..., :-1])


def test_one_lane_loop_wraps_small_rings_and_grows_them():
    # Capacity 16 with ~12 pending: the ring wraps ~90 times by t = 120 and overflows now and
    # then; simulate grows it and repeats the chunk. One lane alone must give exactly what the
    # same lane gives in a batch with a large queue, and the overflow error names lane 0.
    net = _burst_network(rate=12.0)
    st = init_state(net, [0], jax.random.key(54), lanes=2, capacity=256)
    ts = np.linspace(2.0, 120.0, 60)
    batch = simulate(net, st, ts=ts, chunk=20)
    small = grow_capacity(_lane(st, 0), 16)
    alone = simulate(net, small, ts=ts, chunk=20)
    assert alone.state.capacity > 16
    np.testing.assert_array_equal(alone.counts, batch.counts[:, :1])
    np.testing.assert_array_equal(alone.events, batch.events[:1])
    with pytest.raises(CapacityError, match=r"lane 0, .* full \(capacity 16, needs at least 17\)"):
        simulate(net, small, ts=ts, chunk=20, grow=False)


def test_one_lane_stops_on_a_negative_count_and_vmaps_over_keys():
    net = Network(("X",), [Reaction("death", {"X": 1}, {}, 1.0),
                           Reaction("bad", {"X": 1}, {}, 1.0, propensity=lambda x, k: k + 0 * x["X"])])
    with pytest.raises(ParameterError, match=r"lane 0 went negative \(X = -1\)"):
        simulate(net, init_state(net, [2], jax.random.key(63)), ts=np.array([5.0, 20.0]))
    net = _burst_network(rate=5.0)
    run = jax.jit(lambda key: jt.ssa.advance_grid(
        net, init_state(net, [0], key, lanes=1), jnp.array([1.5, 4.0]))[1])
    keys = jax.random.split(jax.random.key(65), 4)
    separate = np.stack([np.asarray(run(k)) for k in keys])
    np.testing.assert_array_equal(np.asarray(jax.vmap(run)(keys)), separate)
    assert not np.array_equal(separate[0], separate[1])


@pytest.mark.parametrize("delayed", [True, False])
def test_narrowing_the_batch_does_not_change_trajectories(delayed):
    # 600 lanes with very different event rates: the batch narrows to 300 and then 150 lanes
    # as lanes finish; every lane must end exactly where a full-width run leaves it.
    if delayed:
        p = jt.preset("fig2b", N=1, A_T=5.0)
        net = autorepressor(p)
        counts = np.stack([autorepressor_counts(p, X=x) for x in np.arange(600) % 40])
    else:
        net = Network(("X",), [Reaction("birth", {"X": 1}, {"X": 2}, 0.1),
                               Reaction("death", {"X": 1}, {}, 0.11)])
        counts = (np.arange(600) % 200)[:, None]
    st = init_state(net, counts, jax.random.key(71), capacity=256)
    full = jax.jit(lambda s, t: advance(net, s, t, compact=False))
    narrow = jax.jit(lambda s, t: advance(net, s, t))
    a, b = st, st
    for t in (0.5, 6.5):
        a, b = full(a, t), narrow(b, t)
    events = np.asarray(a.events)
    assert events.max() > 1.5 * np.median(events) + 1     # lanes finish far apart
    for f in ("t", "counts", "rng", "head", "tail", "events", "overflow", "negative"):
        np.testing.assert_array_equal(getattr(a, f), getattr(b, f), err_msg=f)
    np.testing.assert_array_equal(a.queue[..., :-1], b.queue[..., :-1])


# --- times and result (the convention of jaxtissue.results) ---

def test_save_every_gives_exactly_the_counts_of_the_same_ts():
    net = _burst_network(rate=12.0)
    st = init_state(net, [0], jax.random.key(81), lanes=8, capacity=16)
    given = simulate(net, st, ts=0.5 * np.arange(11), chunk=3)
    every = simulate(net, st, save_every=0.5, t1=5.0, chunk=3)
    np.testing.assert_array_equal(every.ts, given.ts)
    np.testing.assert_array_equal(every.counts, given.counts)
    np.testing.assert_array_equal(every.events, given.events)
    # The start is the state's clock: a continued run saves from there.
    more = simulate(net, every.state, save_every=1.0, t1=8.0)
    np.testing.assert_array_equal(more.ts, [5.0, 6.0, 7.0, 8.0])
    np.testing.assert_array_equal(more.counts,
                                  simulate(net, given.state, ts=[5.0, 6.0, 7.0, 8.0]).counts)


def test_the_run_ends_at_t1_past_the_last_saved_time():
    net = _burst_network(rate=12.0)
    st = init_state(net, [0], jax.random.key(82), lanes=4, capacity=16)
    short = simulate(net, st, ts=[1.0, 2.0], t1=3.0)
    full = simulate(net, st, ts=[1.0, 2.0, 3.0])
    np.testing.assert_array_equal(short.ts, [1.0, 2.0])
    np.testing.assert_array_equal(short.counts, full.counts[:2])
    np.testing.assert_array_equal(short.events, full.events)
    np.testing.assert_array_equal(np.asarray(short.state.t), np.full(4, 3.0))


def test_times_are_keyword_only_and_exclusive():
    net = _burst_network()
    st = init_state(net, [0], jax.random.key(0), lanes=2)
    with pytest.raises(TypeError):
        simulate(net, st, np.array([1.0, 2.0]))
    with pytest.raises(ParameterError, match="save_every or ts, not both"):
        simulate(net, st, ts=[1.0, 2.0], save_every=1.0, t1=2.0)
    with pytest.raises(ParameterError, match="save_every \\(or ts\\) is needed"):
        simulate(net, st, t1=2.0)


def test_result_is_a_result_with_ts_first_and_status_last():
    net = _burst_network(rate=5.0)
    rec = simulate(net, init_state(net, [0], jax.random.key(83), lanes=2), ts=[1.0, 2.0])
    assert isinstance(rec, Result) and isinstance(rec, jt.ssa.SSARun)
    names = [f.name for f in dataclasses.fields(rec)]
    assert names == ["ts", "counts", "events", "state", "status"]
    assert rec.ok and int(rec.status.code) == SUCCESS and rec.check() is rec


def test_a_non_finite_propensity_is_reported_in_the_status():
    # A NaN rate set after the network's checks: the engine draws no reaction for that lane
    # and goes on, so only the status tells.
    net = Network(("X",), [Reaction("birth", {}, {"X": 1}, 2.0),
                           Reaction("death", {"X": 1}, {}, 0.5)])
    bad = eqx.tree_at(lambda n: n.rates, net, jnp.array([[2.0, 0.5], [2.0, 0.5], [np.nan, 0.5]]))
    st = init_state(bad, [3], jax.random.key(84), lanes=3)
    rec = simulate(bad, st, ts=[1.0, 2.0, 3.0], chunk=2)
    assert not rec.ok and int(rec.status.code) == NONFINITE
    assert int(rec.status.cell) == 2 and float(rec.status.t) == 1.0
    with pytest.raises(SolverError, match="non-finite .* at t = 1 in cell 2"):
        rec.check()
    # A user propensity that is NaN at X = 0: lane 0 reaches 0 between 1 and 2 and stays.
    nan_at_0 = Network(("X",), [
        Reaction("birth", {}, {"X": 1}, 1.0,
                 propensity=lambda x, k: k * jnp.where(x["X"] > 0, 1.0, jnp.nan)),
        Reaction("death", {"X": 1}, {}, 1.0)])
    rec = simulate(nan_at_0, init_state(nan_at_0, [2], jax.random.key(1), lanes=3),
                   ts=[1.0, 2.0, 3.0, 4.0, 5.0])
    first = np.argmax(rec.counts[:, :, 0] == 0, axis=0)
    lane = int(np.argmin(np.where((rec.counts[:, :, 0] == 0).any(0), first, 99)))
    assert int(rec.status.cell) == lane and float(rec.status.t) == rec.ts[first[lane]]
