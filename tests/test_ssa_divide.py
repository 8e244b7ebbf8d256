"""Cell division of the SSA state, dead lanes, lane growth, and the errors of going back in time.

Statistical checks are z-scores of totals against Binomial(n, 1/2) (|z| <= 3: a false alarm
with probability 0.27% each under the CLT) and DSMTS z/y scores of standardised per-lane
splits (|z| <= 3, |y| <= 5, see test_ssa.py); with the 8 checks below a correct implementation
fails a given seed with probability < 2.5%. Seeds are fixed, so the suite is deterministic.
"""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxtissue as jt
from jaxtissue import ParameterError
from jaxtissue.ssa import (Gene, Network, Reaction, advance, autorepressor, divide, grow_lanes,
                           init_state, simulate)
from jaxtissue.ssa.queue import pending_times

P = jt.preset("fig4")
NET = autorepressor(P)
N = P.N
n_lanes = 600


def varied_state(lanes, seed):
    """Auto-repressor lanes in varied states: random free molecules, promoter bound or not, 0..N
    bound T operators and 0..60 production events in flight; then a short run mixes them."""
    rng = np.random.default_rng(seed)
    d1 = rng.integers(0, 2, lanes)
    d1t = rng.integers(0, N + 1, lanes)
    counts = np.stack([rng.integers(0, 40, lanes), rng.integers(0, 20, lanes), 1 - d1, d1,
                       rng.integers(0, 30, lanes), N - d1t, d1t], axis=1)
    n = rng.integers(0, 61, lanes)
    pending = np.sort(rng.uniform(0.0, P.tau, (lanes, 60)), axis=1)
    pending[np.arange(60)[None, :] >= n[:, None]] = np.inf
    st = init_state(NET, counts, jax.random.key(seed), capacity=128,
                    pending={"production": pending})
    return jax.jit(lambda s: advance(NET, s, 0.002))(st)


def lanes_of(state, idx):
    """The lanes ``idx`` of a state, as numpy arrays (lane axis 0, or 1 for per-channel fields)."""
    return {f: np.take(np.asarray(getattr(state, f)), idx,
                       1 if f in ("queue", "head", "tail", "overflow") else 0)
            for f in ("t", "counts", "rng", "queue", "head", "tail", "events", "overflow",
                      "negative")}


def assert_same(a, b):
    for f in a:
        np.testing.assert_array_equal(a[f], b[f], err_msg=f)


def units(counts):
    """X units (Y = X + 2 XD + 2 D1 + D1T) and T of (L, S) counts."""
    X, XD, D0, D1, T, D0T, D1T = np.asarray(counts).T
    return X + 2 * XD + 2 * D1 + D1T, T


@pytest.fixture(scope="module")
def divided():
    """600 mothers (lanes 0..599, varied states) dividing into lanes 600..1199 (grown dead)."""
    before = grow_lanes(varied_state(n_lanes, 5), 2 * n_lanes)
    mother, daughter = jnp.arange(n_lanes), jnp.arange(n_lanes, 2 * n_lanes)
    after = jax.jit(divide)(NET, before, mother, daughter, jax.random.key(6))
    return before, after


def test_divide_copies_genes_and_conserves_molecules_and_events(divided):
    before, after = divided
    m, c = np.asarray(after.counts[:n_lanes]), np.asarray(after.counts[n_lanes:])
    b = np.asarray(before.counts[:n_lanes])
    assert len(np.unique(b[:, 3])) == 2 and len(np.unique(b[:, 6])) > 5    # states do vary
    for cell in (m, c):
        np.testing.assert_array_equal(cell[:, 2] + cell[:, 3], 1)            # D0 + D1
        np.testing.assert_array_equal(cell[:, 5] + cell[:, 6], N)            # D0T + D1T
    for species in (0, 1, 3, 4, 6):                                          # X XD D1 T D1T
        np.testing.assert_array_equal(m[:, species] + c[:, species], b[:, species])
    for got_m, got_c, want in zip(units(m), units(c), units(b)):
        np.testing.assert_array_equal(got_m + got_c, want)
    queued = pending_times(before.queue[0], before.head[0], before.tail[0])
    split = pending_times(after.queue[0], after.head[0], after.tail[0])
    assert sum(len(x) for x in queued[:n_lanes]) > 10 * n_lanes
    for i in range(n_lanes):
        a, d = split[i], split[n_lanes + i]
        assert np.all(np.diff(a) >= 0) and np.all(np.diff(d) >= 0)           # FIFO kept
        np.testing.assert_array_equal(np.sort(np.concatenate([a, d])), queued[i])
    t = np.asarray(after.t)
    np.testing.assert_array_equal(t[:n_lanes], np.asarray(before.t[:n_lanes]))
    np.testing.assert_array_equal(t[n_lanes:], t[:n_lanes])
    np.testing.assert_array_equal(np.asarray(after.events[n_lanes:]), 0)
    np.testing.assert_array_equal(np.asarray(after.events[:n_lanes]),
                                  np.asarray(before.events[:n_lanes]))
    assert len({tuple(r) for r in np.asarray(after.rng)}) == 2 * n_lanes    # fresh streams


def test_divide_shares_free_molecules_events_and_bound_copies_with_probability_half(divided):
    before, after = divided
    b = np.asarray(before.counts[:n_lanes])
    c = np.asarray(after.counts[n_lanes:])
    for species in (0, 1, 4, 6):             # X, XD, T free; D1T: each bound site independently
        n, k = b[:, species], c[:, species]
        z = (k.sum() - n.sum() / 2) / np.sqrt(n.sum() / 4)
        assert abs(z) <= 3, (NET.species[species], z)
    # Per lane, X to the daughter is Binomial(X, 1/2): its standardised split has mean 0 and
    # variance 1 (a deterministic or a correlated split fails the variance score).
    n, k = b[:, 0], c[:, 0]
    use = n > 0
    split = (k[use] - n[use] / 2) / np.sqrt(n[use] / 4)
    jt_z = np.sqrt(use.sum()) * split.mean()
    jt_y = np.sqrt(use.sum() / 2) * (split.var(ddof=1) - 1)
    assert abs(jt_z) <= 3 and abs(jt_y) <= 5, (jt_z, jt_y)
    # A bound promoter goes to the daughter with probability 1/2.
    bound = b[:, 3] == 1
    z = (c[bound, 3].sum() - bound.sum() / 2) / np.sqrt(bound.sum() / 4)
    assert abs(z) <= 3, z
    # Each queued event goes to the daughter with probability 1/2.
    m = np.asarray(before.tail[0] - before.head[0])[:n_lanes]
    k = np.asarray(after.tail[0] - after.head[0])[n_lanes:]
    z = (k.sum() - m.sum() / 2) / np.sqrt(m.sum() / 4)
    assert abs(z) <= 3, z


def test_divided_lanes_go_on_and_vmap_over_keys_equals_separate_divisions(divided):
    _, after = divided
    done = jax.jit(lambda s: advance(NET, s, 0.004))(after)
    assert not np.asarray(done.overflow).any() and not np.asarray(done.negative).any()
    assert np.mean(np.asarray(done.events - after.events)[n_lanes:] > 0) > 0.9
    small = varied_state(4, 8)
    keys = jax.random.split(jax.random.key(9), 3)
    one = lambda k: divide(NET, small, jnp.array([0, 1]), jnp.array([2, 3]), k)
    batch = jax.vmap(one)(keys)
    for i in range(3):
        jax.tree_util.tree_map(lambda a, b: np.testing.assert_array_equal(a[i], b),
                               batch, one(keys[i]))


def test_divide_padding_touches_no_lane():
    st = varied_state(8, 11)
    pad = jnp.full(3, -1, jnp.int32)
    same = jax.jit(divide)(NET, st, pad, pad, jax.random.key(1))
    jax.tree_util.tree_map(np.testing.assert_array_equal, same, st)
    # Valid pairs between padding: only lanes 1 and 4 change; the last lane (what -1 would
    # index) and every other lane stay bitwise as they were.
    mother, daughter = jnp.array([-1, 1, -1]), jnp.array([-1, 4, -1])
    out = jax.jit(divide)(NET, st, mother, daughter, jax.random.key(1))
    others = np.array([0, 2, 3, 5, 6, 7])
    assert_same(lanes_of(out, others), lanes_of(st, others))
    assert not np.array_equal(np.asarray(out.counts[4]), np.asarray(st.counts[4]))


# --- genes, dead lanes, growing ---

BIRTH = Network(("X", "G0", "G1"), [
    Reaction("birth", {}, {"X": 1}, 30.0),          # zeroth order: fires in any lane but a dead one
    Reaction("made", {"G0": 1}, {"G0": 1, "X": 1}, 20.0, delay=0.5),
    Reaction("bind", {"G0": 1, "X": 1}, {"G1": 1}, 0.5),
    Reaction("unbind", {"G1": 1}, {"G0": 1, "X": 1}, 2.0),
    Reaction("death", {"X": 1}, {}, 1.0)], genes=[Gene("G0", "G1")])


@pytest.mark.parametrize("lanes", [1, 5])
def test_dead_lanes_draw_nothing_and_never_change(lanes):
    st = grow_lanes(init_state(BIRTH, [3, 2, 0], jax.random.key(2), lanes=lanes), lanes + 3)
    dead = np.arange(lanes, lanes + 3)
    after = jax.jit(lambda s: advance(BIRTH, s, 2.0))(st)
    rec = simulate(BIRTH, after, ts=np.linspace(2.5, 6.0, 8), chunk=3)
    alone = simulate(BIRTH, init_state(BIRTH, [0, 0, 0], jax.random.key(2)), ts=[1.0, 2.0])
    for s in (after, rec.state):
        np.testing.assert_array_equal(np.asarray(s.counts)[dead], 0)
        np.testing.assert_array_equal(np.asarray(s.events)[dead], 0)
        np.testing.assert_array_equal(np.asarray(s.rng)[dead], 0)
        assert np.all(np.asarray(s.events)[:lanes] > 0)
    np.testing.assert_array_equal(rec.counts[:, dead], 0)
    np.testing.assert_array_equal(rec.events[dead], 0)
    np.testing.assert_array_equal(np.asarray(after.t), 2.0)       # dead clocks follow along
    np.testing.assert_array_equal(alone.counts, 0)
    # The one-lane loop: a dead lane (here with a live stream) draws nothing either.
    start = init_state(BIRTH, [0, 0, 0], jax.random.key(3))
    one = jax.jit(lambda s: advance(BIRTH, s, 1.0))(start)
    assert int(one.events[0]) == 0 and float(one.t[0]) == 1.0
    np.testing.assert_array_equal(np.asarray(one.rng), np.asarray(start.rng))


@pytest.mark.parametrize("lanes", [1, 6])
def test_grown_state_runs_the_original_lanes_unchanged(lanes):
    st = varied_state(lanes, 21)
    grown = grow_lanes(st, lanes + 5)
    assert grown.n_lanes == lanes + 5 and grown.capacity == st.capacity
    np.testing.assert_array_equal(np.asarray(grown.t)[lanes:], float(np.max(np.asarray(st.t))))
    np.testing.assert_array_equal(np.asarray(grown.tail - grown.head)[:, lanes:], 0)
    times = np.linspace(0.003, 0.006, 4)
    want, got = simulate(NET, st, ts=times, chunk=2), simulate(NET, grown, ts=times, chunk=2)
    np.testing.assert_array_equal(got.counts[:, :lanes], want.counts)
    np.testing.assert_array_equal(got.events[:lanes], want.events)
    assert_same(lanes_of(got.state, np.arange(lanes)), lanes_of(want.state, np.arange(lanes)))
    with pytest.raises(ParameterError, match="lanes must be an integer >= the state's"):
        grow_lanes(st, lanes - 1)


def test_genes_are_validated():
    rx = [Reaction("bind", {"G0": 1, "X": 1}, {"G1": 1}, 1.0)]
    with pytest.raises(ParameterError, match="names species 'G2'"):
        Network(("X", "G0", "G1"), rx, genes=[Gene("G0", "G2")])
    with pytest.raises(ParameterError, match="species 'G1' is already in genes\\[0\\]"):
        Network(("X", "G0", "G1"), rx, genes=[("G0", "G1"), ("X", "G1")])
    with pytest.raises(ParameterError, match="'bind' changes the number of copies by -2"):
        Network(("X", "G0", "G1"), rx, genes=[Gene("G0", "X")])
    with pytest.raises(ParameterError, match="'made' at completion changes the number"):
        Network(("X", "G0", "G1"), [Reaction("made", {"G0": 1}, {"G0": 2}, 1.0, delay=1.0)],
                genes=[Gene("G0", "G1")])
    with pytest.raises(ParameterError, match="genes must be a sequence"):
        Network(("X", "G0", "G1"), rx, genes=Gene("G0", "G1"))
    assert NET.genes == (Gene("D0", "D1"), Gene("D0T", "D1T"))
    assert jt.ssa.divide is divide and not hasattr(jt, "divide")


# --- errors ---

def test_duplicate_reaction_names_are_refused():
    with pytest.raises(ParameterError, match="reaction names must be unique.*'death' 2 times"):
        Network(("X",), [Reaction("death", {"X": 1}, {}, 1.0),
                         Reaction("birth", {}, {"X": 1}, 1.0),
                         Reaction("death", {"X": 2}, {}, 1.0)])


@pytest.mark.parametrize("lanes", [1, 4])
def test_advance_to_the_past_is_an_error_and_to_now_a_no_op(lanes):
    st = jax.jit(lambda s: advance(BIRTH, s, 1.0))(
        init_state(BIRTH, [3, 1, 0], jax.random.key(4), lanes=lanes))
    with pytest.raises(ParameterError, match="t_end = 0.5 .* is before the clock 1 there"):
        advance(BIRTH, st, 0.5)
    with pytest.raises(Exception, match="t_end is before the clock of a lane"):
        jax.block_until_ready(jax.jit(lambda s: advance(BIRTH, s, 0.5))(st))
    with pytest.raises(Exception, match="times is before the clock of a lane"):
        jax.block_until_ready(jax.jit(
            lambda s: jt.ssa.advance_grid(BIRTH, s, jnp.array([1.5, 1.2]))[0])(st))
    per_lane = jnp.where(jnp.arange(lanes) == lanes - 1, 0.9, 2.0)
    with pytest.raises(ParameterError, match=f"\\(entry {lanes - 1}\\) is before the clock"):
        advance(BIRTH, st, per_lane)
    every = np.arange(lanes)
    for same in (advance(BIRTH, st, 1.0), jax.jit(lambda s: advance(BIRTH, s, s.t))(st)):
        got, want = lanes_of(same, every), lanes_of(st, every)
        # The ring's last slot is scratch (what lanes that do not push write): not state.
        got["queue"], want["queue"] = got["queue"][..., :-1], want["queue"][..., :-1]
        assert_same(got, want)
