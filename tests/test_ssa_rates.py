"""Per-lane rates: a network whose rates are (L, R) runs each lane with its own row."""

import equinox as eqx
import jax
import numpy as np
import pytest

import jaxtissue as jt
from jaxtissue import ParameterError
from jaxtissue.ssa import Network, Reaction, init_state, simulate


def delayed_network(birth, death=1.0):
    return Network(("X", "Y"), [Reaction("birth", {}, {"X": 1}, birth, delay=0.7),
                                Reaction("pair", {"X": 2}, {"Y": 1}, 0.05),
                                Reaction("death", {"X": 1}, {}, death),
                                Reaction("decay", {"Y": 1}, {}, 2.0)])


TIMES = np.linspace(0.5, 4.0, 8)


def same_record(a, b, lanes=slice(None)):
    np.testing.assert_array_equal(a.counts[:, lanes], b.counts[:, lanes])
    np.testing.assert_array_equal(a.events[lanes], b.events[lanes])


# 300 lanes: the batch is narrowed as lanes finish (to 150), which gathers the rates too.
@pytest.mark.parametrize("lanes", [1, 300])
def test_per_lane_rates_equal_to_the_shared_ones_give_the_same_trajectory(lanes):
    shared = delayed_network(20.0)
    tiled = eqx.tree_at(lambda n: n.rates, shared, np.tile(shared.rates, (lanes, 1)))
    assert tiled.rates.shape == (lanes, 4)
    st = init_state(shared, [3, 0], jax.random.key(1), lanes=lanes)
    want, got = simulate(shared, st, ts=TIMES, chunk=3), simulate(tiled, st, ts=TIMES, chunk=3)
    same_record(got, want)
    jax.tree_util.tree_map(np.testing.assert_array_equal, got.state, want.state)
    # Numpy rates closed over by jit (constants, not traced) take the same path.
    closed = jax.jit(lambda s: jt.ssa.advance(tiled, s, 1.0))(st)
    np.testing.assert_array_equal(closed.counts, jt.ssa.advance(shared, st, 1.0).counts)


def test_lanes_with_different_rates_match_separate_runs():
    # Lane i's stream depends only on the key and i: a shared-rate run of the same start is
    # what lane i would do alone with its row of rates.
    lanes = 300
    fast = np.arange(lanes) % 3 == 0
    birth, death = np.where(fast, 40.0, 5.0), np.where(fast, 2.0, 0.5)
    mixed = delayed_network(birth, death)
    assert mixed.rates.shape == (lanes, 4)
    st = init_state(mixed, [3, 0], jax.random.key(2), lanes=lanes)
    got = simulate(mixed, st, ts=TIMES, chunk=4)
    for which, b, d in ((fast, 40.0, 2.0), (~fast, 5.0, 0.5)):
        same_record(got, simulate(delayed_network(b, d), st, ts=TIMES, chunk=4), which)
    assert got.counts[-1, fast, 0].mean() > 2 * got.counts[-1, ~fast, 0].mean()
    # The auto-repressor with one system size per cell (volume-dependent omega).
    p = jt.replace_params(jt.preset("fig4"), omega=np.array([1.0, 2.0, 0.5]))
    net = jt.ssa.autorepressor(p)
    assert net.rates.shape == (3, 10)
    start = init_state(net, jt.ssa.autorepressor_counts(p, X=5), jax.random.key(3), lanes=3)
    rec = simulate(net, start, ts=[0.001, 0.002])
    for i, omega in enumerate([1.0, 2.0, 0.5]):
        alone = jt.ssa.autorepressor(jt.replace_params(jt.preset("fig4"), omega=omega))
        same_record(rec, simulate(alone, start, ts=[0.001, 0.002]), [i])


def test_per_lane_rates_must_match_the_lanes():
    mixed = delayed_network(np.array([1.0, 2.0, 3.0]))
    with pytest.raises(ParameterError, match=r"rates has shape \(3, 4\).*state has 5 lanes"):
        jt.ssa.advance(mixed, init_state(mixed, [0, 0], jax.random.key(0), lanes=5), 1.0)
    with pytest.raises(ParameterError, match="per-lane rates must all have one length L"):
        Network(("X",), [Reaction("a", {}, {"X": 1}, np.ones(3)),
                         Reaction("b", {"X": 1}, {}, np.ones(4))])
    with pytest.raises(ParameterError, match="delay of reaction 'a' must be a scalar"):
        Reaction("a", {}, {"X": 1}, 1.0, delay=np.ones(3))
