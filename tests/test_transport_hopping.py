"""Hopping transport of T: exact conservation, the multinomial law of the moves against its
moments, the deterministic limit of large counts, the step bound, and reproducibility.

Statistical checks are chi-square or z tests on fixed seeds, each with a false-alarm rate of
1e-3 (stated where it is made)."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy import stats

import jaxtissue as jt
from jaxtissue import coupled as cp
from jaxtissue.coupled.run import run_coupled
from jaxtissue.errors import ParameterError
from jaxtissue.tissue import check_topology, stripe
from jaxtissue.tissue.geometry import edge_lengths

DT = 0.05
FALSE_ALARM = 1e-3


@pytest.fixture(scope="module")
def mesh():
    """A 4 x 6 stripe with 6 dead slots and its vertices moved at random by up to 0.15:
    irregular polygons, so every edge has its own length."""
    import equinox as eqx

    m = stripe(4, 6, cell_capacity=30)
    shift = jax.random.uniform(jax.random.key(0), m.vertices.shape, minval=-0.15, maxval=0.15)
    m = eqx.tree_at(lambda m: m.vertices, m, m.vertices + shift)
    check_topology(m)
    return m


def _slots(mesh):
    """Host arrays: neighbour (C, K), the slot is a shared edge (C, K), its length (C, K)."""
    nb = np.asarray(mesh.cell_neighbours)
    shared = (nb >= 0) & np.asarray(mesh.edge_mask) & np.asarray(mesh.cell_alive)[:, None]
    return nb, shared, np.where(shared, np.asarray(edge_lengths(mesh), float), 0.0)


def _alpha(mesh, worst):
    """The alpha at which the cell with the longest shared perimeter leaves with ``worst``."""
    _, _, L = _slots(mesh)
    return worst / (DT * L.sum(axis=1).max())


def _slot_law(mesh, T, alpha):
    """The law of one hopping step's moves, float64 numpy, over the shared edge slots (c, k):
    their mean T_c p_ck and covariance (each cell's multinomial: T_c (p_ck delta_kl -
    p_ck p_cl) within a cell, 0 between cells), and the matrices that turn the slots' moves
    into each cell's change (C, S) and into each edge's net count from its lower-index cell
    (E, S). Returns ``(cs, ks), mean, cov, change, net``."""
    nb, shared, L = _slots(mesh)
    p = DT * alpha * L
    T = np.asarray(T, float)
    cs, ks = np.nonzero(shared)
    mean = T[cs] * p[cs, ks]
    cov = np.where(cs[:, None] == cs[None, :], -np.outer(mean, p[cs, ks]), 0.0) + np.diag(mean)
    s = np.arange(cs.size)
    change = np.zeros((T.size, cs.size))
    change[cs, s] -= 1
    change[nb[cs, ks], s] += 1
    slot = {(int(c), int(nb[c, k])): i for i, (c, k) in enumerate(zip(cs, ks))}
    net = np.zeros((cs.size // 2, cs.size))
    for e, (i, r) in enumerate((i, slot[(j, c)]) for (c, j), i in slot.items() if c < j):
        net[e, i], net[e, r] = 1.0, -1.0
    return (cs, ks), mean, cov, change, net


def _chi2_ok(z):
    """sum z^2 of independent standard normal z below the chi-square quantile of its size at
    1 - FALSE_ALARM; also returns (sum z^2, size)."""
    z = np.asarray(z, float)
    return (z ** 2).sum() < stats.chi2.ppf(1 - FALSE_ALARM, z.size), ((z ** 2).sum(), z.size)


def _mean_ok(x, mean, cov):
    """Is the sample mean of the draws x (n, d) that of a law of this mean and covariance? The
    deviation whitened on the range of cov (singular where a total is conserved) and tested
    by :func:`_chi2_ok` on its rank."""
    w, v = np.linalg.eigh(cov)
    keep = w > 1e-9 * w.max()
    return _chi2_ok(v[:, keep].T @ (x.mean(axis=0) - mean) / np.sqrt(w[keep] / x.shape[0]))


def _variance_ok(x, var, mu4):
    """Are the sample variances of the draws x (n, d) those of laws with variances ``var`` and
    fourth central moments ``mu4``? z of each by its standard error, by :func:`_chi2_ok` (the
    components here are correlated by at most ~0.02, which leaves the chi-square as it is)."""
    n = x.shape[0]
    return _chi2_ok((x.var(axis=0, ddof=1) - var)
                    / np.sqrt((mu4 - var ** 2 * (n - 3) / (n - 1)) / n))


def _binomial_mu4(t, q):
    v = t * q * (1 - q)
    return v * (1 + 3 * (t - 2) * q * (1 - q))


def test_hopping_conserves_every_molecule_over_ten_thousand_steps(mesh):
    # 5000 molecules start in one cell. The walk of one molecule has a symmetric transition
    # matrix, so once it has mixed (in about 100 steps here) the counts are Multinomial(5000, 1/24)
    # over the alive cells: a chi-square test of the last step's counts (false alarm 1e-3),
    # which a drift of the molecules to one side would fail.
    alpha = _alpha(mesh, 0.8)
    alive = np.asarray(mesh.cell_alive)
    T0 = jnp.zeros(alive.size, jnp.int32).at[0].set(5000)

    def one(T, key):
        out = cp.transport(mesh, T, alpha, DT, "hopping", key)
        return out.T, (out.T.sum(), out.T.min(), out.drift, out.negative)

    keys = jax.random.split(jax.random.key(1), 10_000)
    T, (total, least, drift, negative) = jax.jit(lambda T: jax.lax.scan(one, T, keys))(T0)
    T = np.asarray(T)
    assert T.dtype == np.int32
    assert np.all(np.asarray(total) == 5000) and int(np.asarray(least).min()) >= 0
    assert not np.asarray(drift).any() and not np.asarray(negative).any()
    assert np.all(T[~alive] == 0)
    share = 5000 / alive.sum()
    chi2 = ((T[alive] - share) ** 2 / share).sum()
    assert chi2 < stats.chi2.ppf(1 - FALSE_ALARM, alive.sum() - 1), chi2


ZERO_RATES_KP = dict(N=2, A_T=5.0, alpha=2.0, B_T=1.0, A=20.0)


def _zero_rates_run(mode, **options):
    """The exact stochastic tissue on a moving 4 x 6 stripe to t = 50 (1000 steps) with every
    reaction rate 0 (the start's queued productions still complete), so T moves only by the
    transport ``mode``."""
    import equinox as eqx

    kp = jt.preset("fig4", **ZERO_RATES_KP)
    c = cp.Coupling(kinetics="stochastic", transport=mode)
    net = cp.network_of(kp, c)
    net = eqx.tree_at(lambda n: n.rates, net, jnp.zeros_like(net.rates))
    return run_coupled(stripe(4, 6), kp, jt.TissueParams(noise=0.2), c, jax.random.key(4), t1=50.0,
                       save_every=10.0, network=net, progress=False, **options)


@pytest.fixture(scope="module")
def hopping_run():
    return _zero_rates_run("hopping")


def test_hopping_in_the_coupled_tissue_loses_no_molecule_and_keeps_the_mechanics_stream(
        hopping_run):
    # The total stays at every frame, and the random force is that of the conservative run
    # with the same key (hopping draws from a stream of its own).
    T = [int(f["T_total"]) for f in hopping_run.frames]
    assert T[0] > 30 and T == [T[0]] * len(T)
    iT = hopping_run.species.index("T")
    first, last = (hopping_run.frames[i]["counts"][:, iT] for i in (0, -1))
    assert not np.array_equal(first, last) and last.min() >= 0
    assert int(hopping_run.frames[-1]["T_drift"]) == 0
    assert not bool(hopping_run.frames[-1]["negative"])
    conservative = _zero_rates_run("conservative")
    np.testing.assert_array_equal(np.asarray(hopping_run.state.tissue.mesh.vertices),
                                  np.asarray(conservative.state.tissue.mesh.vertices))


def test_an_interrupted_hopping_run_resumes_to_the_uninterrupted_one(hopping_run, tmp_path,
                                                                     monkeypatch):
    # One frame per jitted call against the fixture's five: the hops of a step depend on the
    # step only, not on the chunks or on a resume from the checkpoint.
    import importlib

    coupled_run = importlib.import_module("jaxtissue.coupled.run")
    path = tmp_path / "run.npz"
    real, seen = coupled_run._frames_chunk, []

    def chunk(*args, **kwargs):
        seen.append(1)
        if len(seen) == 3:
            raise KeyboardInterrupt
        return real(*args, **kwargs)

    monkeypatch.setattr(coupled_run, "_frames_chunk", chunk)
    with pytest.raises(KeyboardInterrupt):
        _zero_rates_run("hopping", checkpoint=path, checkpoint_every=0, max_frames_per_chunk=1)
    monkeypatch.setattr(coupled_run, "_frames_chunk", real)
    again = _zero_rates_run("hopping", checkpoint=path, max_frames_per_chunk=1)
    assert len(again.frames) == len(hopping_run.frames) == 6
    for x, y in zip(jax.tree.leaves(again.state), jax.tree.leaves(hopping_run.state)):
        np.testing.assert_array_equal(np.asarray(x), np.asarray(y))
    for fa, fb in zip(again.frames, hopping_run.frames):
        np.testing.assert_array_equal(fa["counts"], fb["counts"])


@pytest.fixture(scope="module")
def small_counts(mesh):
    """20000 draws of one step's moves (n, C, K) at counts 0..6 with the worst cell leaving
    with 0.8: every difference is below 1 / (dt alpha L) ~ 7, so the rounded Eq. 12 moves
    nothing there."""
    alpha = _alpha(mesh, 0.8)
    T = jnp.where(mesh.cell_alive,
                  jax.random.randint(jax.random.key(2), mesh.cell_alive.shape, 0, 7), 0)
    keys = jax.random.split(jax.random.key(3), 20_000)
    moves = jax.jit(jax.vmap(lambda k: cp.edge_hops(mesh, T, alpha, DT, k)[1]))(keys)
    return T, alpha, np.asarray(moves, float)


def test_the_mean_moves_are_the_unrounded_flux_at_small_counts(mesh, small_counts):
    # Chi-square tests of the mean over the draws, each whitened by its exact covariance
    # (false alarm 1e-3 each): of the slots' moves (mean T_c p_ck), of each edge's net count
    # (T_i p_ij - T_j p_ji) and of each cell's change, Eq. 12's flux before its rounding.
    T, alpha, m = small_counts
    nb, shared, L = _slots(mesh)
    Tn = np.asarray(T, float)
    assert (np.abs(Tn[np.where(shared, nb, 0)] - Tn[:, None]) * DT * alpha * L).max() < 1
    assert np.array_equal(np.asarray(cp.transport(mesh, T, alpha, DT).T), np.asarray(T))
    assert np.all(m.sum(axis=2) <= Tn) and np.all(m[:, ~shared] == 0)
    (cs, ks), mean, cov, change, net = _slot_law(mesh, T, alpha)
    x = m[:, cs, ks]
    for name, a in (("slots", np.eye(cs.size)), ("edges", net), ("cells", change)):
        ok, got = _mean_ok(x @ a.T, a @ mean, a @ cov @ a.T)
        assert ok, (name, got)
    flux = change @ mean
    assert np.abs(flux).max() > 0.5                 # what the rounding throws away
    # Against Eq. 12 summed per cell with the lengths of its own ring (the hops into it use
    # the neighbours' rings: the same lengths to float32 rounding).
    exact = np.zeros(Tn.size)
    for c, k in zip(*np.nonzero(shared)):
        exact[c] += DT * alpha * L[c, k] * (Tn[nb[c, k]] - Tn[c])
    np.testing.assert_allclose(flux, exact, rtol=1e-6, atol=1e-12)


def test_the_moves_have_the_multinomial_variances(mesh, small_counts):
    # Chi-square tests of the sample variances (false alarm 1e-3 each): each slot's
    # T p (1 - p); each cell's outflow T P (1 - P), P = sum_k p_k (one multinomial per cell:
    # independent binomials per slot would give T sum_k p_k (1 - p_k), ~0.5 T more at
    # P = 0.8); each edge's net count T_i p_ij q_ij + T_j p_ji q_ji.
    T, alpha, m = small_counts
    (cs, ks), mean, cov, change, net = _slot_law(mesh, T, alpha)
    Tn = np.asarray(T, float)
    p = mean / np.maximum(Tn[cs], 1)
    seen = Tn[cs] > 0
    ok, got = _variance_ok(m[:, cs, ks][:, seen], np.diag(cov)[seen],
                           _binomial_mu4(Tn[cs], p)[seen])
    assert ok, ("slots", got)
    full = Tn > 0
    P = np.bincount(cs, p, minlength=Tn.size)[full]
    ok, got = _variance_ok(m.sum(axis=2)[:, full], Tn[full] * P * (1 - P),
                           _binomial_mu4(Tn[full], P))
    assert ok, ("outflows", got)
    var = np.einsum("es,st,et->e", net, cov, net)
    side = [np.nonzero(row > 0)[0][0] for row in net], [np.nonzero(row < 0)[0][0] for row in net]
    mu4 = sum(_binomial_mu4(Tn[cs[i]], p[i]) for i in side) + 6 * np.prod(
        [Tn[cs[i]] * p[i] * (1 - p[i]) for i in side], axis=0)
    seen = var > 0
    ok, got = _variance_ok(m[:, cs, ks] @ net[seen].T, var[seen], mu4[seen])
    assert ok, ("edges", got)


def test_at_large_counts_the_step_approaches_the_deterministic_flux(mesh):
    # Counts n b_i (b_i in [1, 2]) at n = 1e2, 1e4, 1e6, 64 draws each. The squared distance
    # of a step's change from Eq. 12's unrounded flux, over its expectation sum_i var_i (of
    # order n, while the squared flux is of order n^2), has mean 1 at every n: a z-test of
    # its mean over the draws (false alarm 1e-3 each). So the relative error falls as
    # 1 / sqrt(n); measured: rel * sqrt(n) = 4.4, 4.3, 4.2.
    alpha = _alpha(mesh, 0.8)
    alive = np.asarray(mesh.cell_alive)
    b = np.where(alive, np.random.default_rng(5).uniform(1.0, 2.0, alive.size), 0.0)
    steps = jax.jit(jax.vmap(lambda T, k: cp.transport(mesh, T, alpha, DT, "hopping", k).T - T,
                             (None, 0)))
    scaled = []
    for i, n in enumerate((1e2, 1e4, 1e6)):
        T = jnp.asarray(np.round(n * b).astype(np.int32))
        change = np.asarray(steps(T, jax.random.split(jax.random.key(10 + i), 64)), float)
        _, mean, cov, change_of, _ = _slot_law(mesh, T, alpha)
        mean, var = change_of @ mean, np.diag(change_of @ cov @ change_of.T)
        ratio = ((change - mean) ** 2).sum(axis=1) / var.sum()
        z = (ratio.mean() - 1) / (ratio.std(ddof=1) / np.sqrt(ratio.size))
        assert abs(z) < stats.norm.isf(FALSE_ALARM / 2), (n, ratio.mean(), z)
        rel = np.sqrt(((change - mean) ** 2).sum(axis=1).mean()) / np.linalg.norm(mean)
        scaled.append(rel * np.sqrt(n))
    # The same constant to what 64 draws resolve (each ratio's mean within ~5%).
    assert max(scaled) / min(scaled) < 1.25, scaled


def test_a_step_past_its_bound_is_refused_with_alpha_dt_and_the_value():
    # A hexagon of unit edges: dt alpha sum_j L_ij = 0.05 * 3.5 * 6 = 1.05.
    kp = jt.preset("fig4", N=2, A_T=5.0, alpha=3.5, B_T=1.0)
    c = cp.Coupling(kinetics="stochastic", transport="hopping")
    with pytest.raises(ParameterError, match=r"alpha=3\.5 .*dt=0\.05.* = 1\.05 must be <= 1"):
        run_coupled(stripe(3, 4), kp, jt.TissueParams(), c, jax.random.key(0), t1=1.0,
                    progress=False)
    assert cp.check_transport_step(stripe(3, 4), 3.3, DT) == pytest.approx(0.99, rel=1e-6)


def test_the_sweep_refuses_a_hopping_point_past_the_bound_before_running():
    from jaxtissue.workflows import sweep as sw
    from jaxtissue.workflows.scenarios import setup

    st = setup("fig3a-audited", rows=4, cols=6, kinetics="stochastic",
               overrides={"mechanics": False, "ssa": "slow-scale", "transport": "hopping"})
    points = [st.kinetic.replace(alpha=a) for a in (0.5, 4.0)]
    with pytest.raises(ParameterError, match="alpha=4 is too large"):
        sw.stochastic_frames(st, points, sw.static_lattice(4, 6)[3], [0], 1.0, 0.5, 1)


def test_hopping_is_an_option_of_the_coupling_and_of_the_command_line(tmp_path, capsys):
    from jaxtissue.cli import main
    from jaxtissue.workflows.scenarios import setup

    assert "hopping" in cp.TRANSPORT
    assert setup("small", overrides={"transport": "hopping"}).coupling.transport == "hopping"
    with pytest.raises(ParameterError, match="'hopping'"):
        cp.Coupling(transport="hop")
    code = main(["run", "small", "--set", "transport=hopping", "--set", "alpha=4",
                 "--out", str(tmp_path / "out")])
    err = capsys.readouterr().err
    assert code == 2 and err.count("\n") == 1 and "alpha=4" in err and "dt=0.05" in err, err


def test_same_key_same_hops_and_hopping_needs_a_key(mesh):
    alpha = _alpha(mesh, 0.8)
    T = jnp.where(mesh.cell_alive, 500, 0)
    hop = jax.jit(lambda key: cp.transport(mesh, T, alpha, DT, "hopping", key).T)
    a, b, other = (hop(jax.random.key(s)) for s in (7, 7, 8))
    np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    assert not np.array_equal(np.asarray(a), np.asarray(other))
    with pytest.raises(ValueError, match="needs a key"):
        cp.transport(mesh, T, alpha, DT, "hopping")
