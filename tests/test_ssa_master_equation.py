"""The auto-repressor's SSA against the exact master equation, where its rates matter.

The balance A<D0> = B<X> holds whatever the dimerisation, repression and T-site rates are, so it
cannot see a wrong one. Here the lone cell, with its production made instantaneous (the master
equation of a delayed process has no finite state), runs reactions 1-6, 8 and 9 with the rates
that ``ssa.autorepressor`` computes (omega scaling, propensity convention), and the stationary
means of X, XD, D1 and D1T are compared with those of the master equation solved on a truncated
state space (small counts: A omega = 6, B = 1). Time averages over each lane are independent
samples: the z score over 64 lanes is a t statistic with 63 degrees of freedom, so each |z| < 4
fails with probability 1.7e-4, the 8 checks with 0.14%; the seeds are fixed. The same run is
more than 8 standard errors away from the master equation with kpd, kp1 or kp2 doubled, or with
the other propensity convention: the test sees the rates it is meant to check.
"""

import jax
import numpy as np
import pytest

import jaxtissue as jt
from jaxtissue.ssa import Network, Reaction, advance_grid, autorepressor, autorepressor_counts

# A = 3, omega = 2, B = 1: a few molecules; the fast rates are O(1), so that every reaction
# shapes the stationary law; N = 2 T sites, A_T = 0 (no T is made, the sites still bind X).
PARAMS = jt.KineticParams(A=3.0, B=1.0, tau=1.0, kpd=1.0, kmd=2.0, kp1=2.0, km1=1.0, kp2=1.0,
                          km2=1.0, A_T=0.0, N=2, omega=2.0)
MEANS = ("X", "XD", "D1", "D1T")


def master_equation_means(p, y_max=30):
    """Stationary means of X, XD, D1, D1T from the master equation (numpy, dense solve).

    States (X, XD, D1, D1T) with one promoter and N sites; the total protein X + 2 XD + 2 D1 +
    D1T is at most ``y_max`` (the mass at the edge is ~2e-8 at y_max = 30). Propensities as in
    docs/model.md section 2, the rates scaled by omega as in its section 1."""
    w, n_sites = float(p.omega), int(p.N)
    pair = 0.5 if p.propensity == "combinatorial" else 1.0
    shape = (y_max + 1, y_max // 2 + 1, 2, n_sites + 1)
    states = np.indices(shape).reshape(4, -1).T
    states = states[states @ np.array([1, 2, 2, 1]) <= y_max]
    x, d, b, k = states.T
    code = np.full(np.prod(shape), -1)
    code[np.ravel_multi_index(states.T, shape)] = np.arange(len(states))
    moves = [((-2, 1, 0, 0), pair * p.kpd / w * x * (x - 1)), ((2, -1, 0, 0), p.kmd * d),
             ((-1, 0, 0, 0), p.B * x), ((1, 0, 0, 0), p.A * w * (1 - b)),
             ((0, -1, 1, 0), p.kp1 / w * (1 - b) * d), ((0, 1, -1, 0), p.km1 * b),
             ((-1, 0, 0, 1), p.kp2 / w * (n_sites - k) * x), ((1, 0, 0, -1), p.km2 * k)]
    n = len(states)
    generator_t = np.zeros((n, n))          # Q^T: d pi / dt = Q^T pi
    for step, rate in moves:
        to = states + np.array(step)
        inside = np.all((to >= 0) & (to < np.array(shape)), axis=1) & (rate > 0)
        target = np.full(n, -1)
        target[inside] = code[np.ravel_multi_index(to[inside].T, shape)]
        i = np.flatnonzero(target >= 0)     # moves out of the truncation are dropped
        np.add.at(generator_t, (target[i], i), rate[i])
        np.add.at(generator_t, (i, i), -rate[i])
    generator_t[0] = 1.0                    # one balance equation becomes the normalisation
    pi = np.linalg.solve(generator_t, np.eye(1, n)[0])
    return states.T.astype(float) @ pi


def instantaneous_autorepressor(p):
    """Reactions 1-6, 8, 9 of ``ssa.autorepressor(p)``, its rates, production without delay."""
    net = autorepressor(p, with_T=True)
    rate = dict(zip(net.names, np.asarray(net.rates, float)))
    spec = [("dimerisation", {"X": 2}, {"XD": 1}), ("dissociation", {"XD": 1}, {"X": 2}),
            ("degradation", {"X": 1}, {}), ("production", {"D0": 1}, {"D0": 1, "X": 1}),
            ("repression", {"D0": 1, "XD": 1}, {"D1": 1}),
            ("derepression", {"D1": 1}, {"D0": 1, "XD": 1}),
            ("T operator binding", {"D0T": 1, "X": 1}, {"D1T": 1}),
            ("T operator unbinding", {"D1T": 1}, {"D0T": 1, "X": 1})]
    return Network(net.species, [Reaction(name, r, s, rate[name]) for name, r, s in spec],
                   convention=net.convention, genes=net.genes)


def test_the_master_equation_has_the_closed_form_without_dimers():
    # With kpd = 0 the network left (0 <-> X, D0T + X <-> D1T) has deficiency zero: its law is
    # a product of Poisson(A omega / B) for X and Binomial(N, s / (1 + s)) for D1T, with
    # s = (A omega / B) (kp2 / omega) / km2 (Anderson, Craciun & Kurtz 2010).
    p = PARAMS.replace(kpd=0.0)
    s = float(p.A * p.kp2 / (p.B * p.km2))
    np.testing.assert_allclose(master_equation_means(p), [6.0, 0.0, 0.0, 2 * s / (1 + s)],
                               atol=1e-9)


@pytest.mark.parametrize("propensity,seed", [("mass_action", 5), ("combinatorial", 6)])
def test_stationary_means_equal_the_master_equation(propensity, seed):
    p = PARAMS.replace(propensity=propensity)
    net = instantaneous_autorepressor(p)
    lanes = 64
    start = jt.ssa.init_state(net, autorepressor_counts(p), jax.random.key(seed), lanes=lanes)
    times = np.arange(20.0, 220.0, 0.5)    # from 20 relaxation times 1/B on
    _, counts = jax.jit(lambda s: advance_grid(net, s, times))(start)
    columns = [net.index(name) for name in MEANS]
    per_lane = np.asarray(counts)[:, :, columns].mean(axis=0)            # (lanes, 4)
    mean, error = per_lane.mean(axis=0), per_lane.std(axis=0, ddof=1) / np.sqrt(lanes)
    z = (mean - master_equation_means(p)) / error
    assert np.all(np.abs(z) < 4), dict(zip(MEANS, z))
    other = "combinatorial" if propensity == "mass_action" else "mass_action"
    for wrong in (p.replace(kpd=2 * p.kpd), p.replace(kp1=2 * p.kp1), p.replace(kp2=2 * p.kp2),
                  p.replace(propensity=other)):
        assert np.max(np.abs(mean - master_equation_means(wrong)) / error) > 8
