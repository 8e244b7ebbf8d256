"""The coupled tissue: transport of T, the deterministic and stochastic steps on the moving
mesh, against independent results (the static-lattice delay solver, exact integer bookkeeping,
the deterministic limit of large omega)."""

import importlib

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxtissue as jt
from jaxtissue import coupled as cp
from jaxtissue import dde
from jaxtissue.coupled.run import run_coupled
from jaxtissue.tissue import run_tissue, stripe
from jaxtissue.tissue.geometry import edge_lengths

# The module, not the function of the same name that the package exports.
coupled_step = importlib.import_module("jaxtissue.coupled.step")
coupled_run = importlib.import_module("jaxtissue.coupled.run")


def _moving_mesh(seed=0):
    """A small stripe after a noisy mechanics run, so its cells are irregular polygons."""
    p = jt.TissueParams(noise=0.3)
    return run_tissue(stripe(6, 8), p, jax.random.key(seed), t1=200 * p.dt,
                      save_every=200 * p.dt).state.mesh


def _reference_fluxes(mesh, T, alpha, dt):
    """Per-cell summed flux of Eq. 12 in float64 from both sides of every edge, numpy."""
    nb = np.asarray(mesh.cell_neighbours)
    L = np.asarray(edge_lengths(mesh), float)
    sides = np.asarray(mesh.cell_sides)
    T = np.asarray(T, float)
    total = np.zeros(T.size)
    for c in range(T.size):
        for k in range(sides[c]):
            j = nb[c, k]
            if j >= 0:
                total[c] += dt * alpha * L[c, k] * (T[j] - T[c])
    return total


def test_conservative_transport_conserves_exactly_and_matches_eq12():
    mesh = _moving_mesh()
    T = jax.random.randint(jax.random.key(1), (mesh.cell_alive.shape[0],), 0, 5000)
    out = cp.transport(mesh, T, 0.5, 0.05, "conservative")
    assert int(out.T.sum()) == int(T.sum()) and int(out.drift) == 0
    assert not bool(out.negative)
    # Per-edge rounding toward zero: each cell's change is within (its number of edges) of the
    # unrounded Eq. 12 flux, and on the same side of zero as each of its edge fluxes' sum.
    exact = _reference_fluxes(mesh, T, 0.5, 0.05)
    change = np.asarray(out.T - T, float)
    sides = np.asarray(mesh.cell_sides)
    assert np.all(np.abs(change - exact) < sides + 1e-3)
    assert np.corrcoef(change, exact)[0, 1] > 0.99


def test_paper_transport_is_eq12_as_printed_and_reports_its_drift():
    mesh = _moving_mesh()
    T = jax.random.randint(jax.random.key(2), (mesh.cell_alive.shape[0],), 0, 5000)
    out = cp.transport(mesh, T, 0.5, 0.05, "paper")
    exact = _reference_fluxes(mesh, T, 0.5, 0.05)
    # Away from integers (float32 rounding of the flux), the change is trunc(flux) exactly.
    clear = np.abs(exact - np.round(exact)) > 1e-2
    np.testing.assert_array_equal(np.asarray(out.T - T)[clear], np.trunc(exact)[clear])
    # The reported drift is the change of the total, the sum of the per-cell roundings.
    assert int(out.drift) == int(out.T.sum() - T.sum())
    assert abs(int(out.drift) - (np.trunc(exact) - exact).sum()) < 1e-2 * T.size
    assert int(out.drift) != 0


def test_each_edge_is_owned_once_with_one_length():
    mesh = _moving_mesh()
    j, flux = cp.edge_fluxes(mesh, jnp.ones(mesh.cell_alive.shape[0], jnp.int32), 1.0, 1.0)
    c = np.arange(j.shape[0])[:, None]
    owned = np.asarray(j) != c
    nb = np.asarray(mesh.cell_neighbours)
    inner = (nb >= 0) & np.asarray(mesh.edge_mask)
    assert owned.sum() * 2 == inner.sum()          # every shared edge exactly once


def _frozen():
    return jt.TissueParams(noise=0.0, F0=1e6)


def test_deterministic_coupled_run_on_a_frozen_tissue_equals_the_static_lattice_dde():
    kp, tp = jt.preset("fig3"), _frozen()
    c = cp.Coupling(method="euler", dt=0.005)
    mesh = stripe(4, 6)
    state = cp.init_state(mesh, kp, tp, c, jax.random.key(0))
    new, rec = cp.run_chunk(cp.CoupledModel.build(kp, tp, c), state, jax.random.key(1), 120)
    ref = dde.advance(jt.tissue_rhs, state.kinetics, 1200, (kp, jt.hex_neighbours(4, 6)))
    assert int(rec.t1.sum()) == 0
    np.testing.assert_allclose(np.asarray(new.tissue.mesh.vertices),
                               np.asarray(mesh.vertices))
    x, x_ref = np.asarray(new.kinetics.y[0]), np.asarray(ref.y[0])
    # Rounding only: the mesh's edge lengths are 1 to float32 rounding, and the neighbour
    # sums run in another order; 1200 steps of an oscillating field.
    np.testing.assert_allclose(x, x_ref, rtol=2e-4)
    assert np.ptp(x) > 1.0                          # the random phases are still there


def test_dead_cells_are_inert_and_reach_no_living_cell():
    kp, tp = jt.preset("fig3"), _frozen()
    c = cp.Coupling()
    mesh = stripe(4, 6, cell_capacity=30)           # six dead slots
    state = cp.init_state(mesh, kp, tp, c, jax.random.key(0))
    garbage = state.kinetics.y[0].at[24:].set(1e6)
    state = eqx_set(state, garbage)
    new, _ = cp.run_chunk(cp.CoupledModel.build(kp, tp, c), state, jax.random.key(1), 40)
    np.testing.assert_array_equal(np.asarray(new.kinetics.y[0][24:]), 1e6)
    clean, _ = cp.run_chunk(cp.CoupledModel.build(kp, tp, c),
                            cp.init_state(stripe(4, 6), kp, tp, c, jax.random.key(0)),
                            jax.random.key(1), 40)
    np.testing.assert_allclose(np.asarray(new.kinetics.y[0][:24]),
                               np.asarray(clean.kinetics.y[0]), rtol=1e-6)


def eqx_set(state, x):
    import equinox as eqx

    return eqx.tree_at(lambda s: s.kinetics.y, state, (x, state.kinetics.y[1]))


def test_same_key_same_run_and_chunking_does_not_change_it():
    kp, tp = jt.preset("fig3"), jt.TissueParams(noise=0.2)
    c = cp.Coupling()
    a = run_coupled(stripe(4, 6), kp, tp, c, jax.random.key(5), t1=4.0, save_every=1.0)
    b = run_coupled(stripe(4, 6), kp, tp, c, jax.random.key(5), t1=4.0, save_every=0.5)
    for x, y in zip(jax.tree.leaves(a.state), jax.tree.leaves(b.state)):
        np.testing.assert_array_equal(np.asarray(x), np.asarray(y))
    other = run_coupled(stripe(4, 6), kp, tp, c, jax.random.key(6), t1=4.0, save_every=1.0)
    assert not np.array_equal(np.asarray(other.state.kinetics.y[0]),
                              np.asarray(a.state.kinetics.y[0]))


def test_a_new_parameter_value_does_not_compile_the_chunk_again(monkeypatch):
    traces = []
    real = coupled_step.step

    def counting(*args, **kwargs):
        traces.append(1)
        return real(*args, **kwargs)

    monkeypatch.setattr(coupled_step, "step", counting)
    c = cp.Coupling()
    state = cp.init_state(stripe(3, 4), jt.preset("fig3"), jt.TissueParams(), c,
                          jax.random.key(0))
    for A, noise in ((500.0, 0.01), (400.0, 0.02), (300.0, 0.05)):
        model = cp.CoupledModel.build(jt.preset("fig3", A=A), jt.TissueParams(noise=noise), c)
        cp.run_chunk(model, state, jax.random.key(1), 3)
    assert len(traces) == 1


def test_interrupted_run_resumes_to_the_uninterrupted_result(tmp_path, monkeypatch):
    # The interrupted run has one frame per chunk, the reference all five in one chunk: the
    # frames per jitted call do not change the run either.
    kp, tp = jt.preset("fig3"), jt.TissueParams(noise=0.2)
    c = cp.Coupling()
    path = tmp_path / "run.npz"
    ref = run_coupled(stripe(4, 6), kp, tp, c, jax.random.key(2), t1=5.0)
    real, seen = coupled_run._frames_chunk, []

    def chunk(*args, **kwargs):
        seen.append(1)
        if len(seen) == 4:
            raise KeyboardInterrupt
        return real(*args, **kwargs)

    monkeypatch.setattr(coupled_run, "_frames_chunk", chunk)
    with pytest.raises(KeyboardInterrupt):
        run_coupled(stripe(4, 6), kp, tp, c, jax.random.key(2), t1=5.0, checkpoint=path,
                    checkpoint_every=0, max_frames_per_chunk=1)
    monkeypatch.setattr(coupled_run, "_frames_chunk", real)
    assert path.exists()
    again = run_coupled(stripe(4, 6), kp, tp, c, jax.random.key(2), t1=5.0, checkpoint=path,
                        max_frames_per_chunk=1)
    assert len(again.frames) == len(ref.frames) == 6
    for x, y in zip(jax.tree.leaves(again.state), jax.tree.leaves(ref.state)):
        np.testing.assert_array_equal(np.asarray(x), np.asarray(y))
    for fa, fb in zip(again.frames, ref.frames):
        np.testing.assert_array_equal(fa["x"], fb["x"])
        np.testing.assert_array_equal(fa["centroid"], fb["centroid"])


OMEGA_KP = dict(N=1, A_T=5.0, alpha=0.5, B_T=1.0, omega=10.0)


@pytest.fixture(scope="module")
def exact_tissue():
    """The exact stochastic tissue below Hopf with the T loop on, omega = 10, 12 cells."""
    kp = jt.preset("fig4", **OMEGA_KP)
    return run_coupled(stripe(3, 4), kp, jt.TissueParams(), cp.Coupling(kinetics="stochastic"),
                       jax.random.key(0), t1=30.0, save_every=0.5, progress=False)


def _settled(run, what=np.mean):
    """Per frame after t = 10: ``what`` of x over the cells."""
    return np.array([what(f["x"][f["alive"]]) for f in run.frames])[20:]


def _stderr(series):
    """Standard error of a time average from 4 batch means (correlated frames)."""
    blocks = series[: series.size // 4 * 4].reshape(4, -1).mean(axis=1)
    return blocks.std(ddof=1) / 2.0


def test_stochastic_tissue_follows_the_deterministic_one_at_large_omega(exact_tissue):
    # The cell- and time-averaged X/omega against the deterministic tissue from the same
    # random-phase history. Tolerance: 3 standard errors of the stochastic mean plus the
    # finite-size bias, of relative size ~1 / (omega x*): the curvature of the feedback and of
    # dimerisation acting on fluctuations of relative variance 1 / (omega x*) (measured: -1.3%
    # at omega = 5 and +0.3% at omega = 20 on this stripe). The combinatorial convention
    # misread as mass action (delta halved) would move the mean by ~9% and fail.
    kp = jt.preset("fig4", **OMEGA_KP)
    det = run_coupled(stripe(3, 4), kp, jt.TissueParams(), cp.Coupling(), jax.random.key(0),
                      t1=30.0, save_every=0.5, progress=False)
    np.testing.assert_array_equal(exact_tissue.frames[0]["alive"], det.frames[0]["alive"])
    xs, xd = _settled(exact_tissue), _settled(det)
    x_star = float(jt.steady_state(kp).x)
    tol = 3 * _stderr(xs) + x_star / (float(kp.omega) * x_star)
    assert abs(xs.mean() - xd.mean()) < tol, (xs.mean(), xd.mean(), tol)
    assert exact_tissue.events.sum() > 1e6                   # the SSA did run
    assert abs(xd[-1] - x_star) < 0.05 * x_star     # the deterministic tissue has settled


def test_slow_scale_tissue_agrees_with_the_exact_tissue(exact_tissue):
    # Same parameters, transport of T on: the cell average of X/omega and its variance over
    # cells, time-averaged, within 3.5 combined standard errors (two-sided, false alarm ~5e-4
    # each); and far fewer events.
    kp = jt.preset("fig4", **OMEGA_KP)
    slow = run_coupled(stripe(3, 4), kp, jt.TissueParams(),
                       cp.Coupling(kinetics="stochastic", ssa="slow-scale"), jax.random.key(1),
                       t1=30.0, save_every=0.5, progress=False)
    assert slow.species == exact_tissue.species
    for what in (np.mean, np.var):
        a, b = _settled(exact_tissue, what), _settled(slow, what)
        err = np.hypot(_stderr(a), _stderr(b))
        assert abs(a.mean() - b.mean()) < 3.5 * err, (what.__name__, a.mean(), b.mean(), err)
    last = slow.frames[-1]["counts"]
    assert np.all(last[:, 2] + last[:, 3] == 1) and np.all(last[:, 5] + last[:, 6] == 1)
    assert slow.events.sum() * 20 < exact_tissue.events.sum()


def _pending(state):
    return int(np.asarray(state.kinetics.tail - state.kinetics.head).sum())


def test_transport_divisions_and_t1_lose_no_molecule_over_ten_thousand_steps():
    # The reactions switched off (every rate 0; the queued productions of the start still
    # complete): T moves only by transport, cells divide (reference-area clock on the pinned
    # stripe) and rearrange (noise), and every molecule is accounted for, exactly.
    import equinox as eqx

    kp = jt.preset("fig4", N=2, A_T=5.0, alpha=0.5, B_T=1.0, A=20.0)
    # A longer T1 threshold so that rearrangements happen in a small confined stripe.
    tp = jt.TissueParams(noise=0.2, division=True, division_trigger="reference",
                         growth_rate=jt.TissueParams().S0 / 200, t1_threshold=0.3,
                         t1_new_length=0.4)
    c = cp.Coupling(kinetics="stochastic", volume="fixed")
    net = cp.network_of(kp, c)
    net = eqx.tree_at(lambda n: n.rates, net, jnp.zeros_like(net.rates))
    # Room for the divisions from the start: growing would compile the chunk again.
    mesh = stripe(4, 6, cell_capacity=128, vertex_capacity=400)
    run = run_coupled(mesh, kp, tp, c, jax.random.key(4), t1=500.0, save_every=50.0,
                      network=net, progress=False)
    first, last = run.frames[0], run.frames[-1]
    assert int(last["divisions"]) >= 24 and int(last["t1_events"]) > 0
    assert int(last["alive"].sum()) == 24 + int(last["divisions"])
    T = [int(f["T_total"]) for f in run.frames]
    assert T[0] > 30 and T == [T[0]] * len(T)
    # X units Y = X + 2 XD + 2 D1 + D1T plus the productions still queued: constant (each
    # completion moves one from the queue to X); genes: each cell one promoter, N sites.
    def units(f):
        n = f["counts"][f["alive"]]
        return int((n[:, 0] + 2 * n[:, 1] + 2 * n[:, 3] + n[:, 6]).sum())

    start = cp.init_state(mesh, kp, tp, c, jax.random.split(jax.random.key(4))[0])
    assert units(last) + _pending(run.state) == units(first) + _pending(start)
    n = last["counts"][last["alive"]]
    assert np.all(n[:, 2] + n[:, 3] == 1) and np.all(n[:, 5] + n[:, 6] == 2)
    assert np.all(last["counts"][~last["alive"]] == 0) and np.all(n >= 0)
    assert int(last["T_drift"]) == 0


def test_fixed_volume_daughters_share_the_production_in_flight():
    # With no dimers (kpd = 0: c = 0, K = 0) and no T, Eq. 10 is linear and the tissue's total
    # amount S = sum_i x_i obeys dS/dt = A n(t - tau) - B S, n(s) the cells alive at s: a
    # division must keep S and keep the production in flight (each daughter half of it).
    # Copying x into both daughters (volume "area") doubles S, and halving only x without
    # sharing the production in flight overshoots the rate by the daughters' count.
    kp = jt.preset("fig3", kpd=0.0, N=0)
    tp = jt.TissueParams(noise=0.0, F0=1e6, division=True, division_trigger="reference",
                         growth_rate=jt.TissueParams().S0 / 3)
    c = cp.Coupling(volume="fixed", dt=0.005)
    mesh = stripe(3, 4, cell_capacity=64, vertex_capacity=160)
    state = cp.init_state(mesh, kp, tp, c, jax.random.key(0))
    steps, sub = 200, 10                                  # t = 10 > tau = 6
    new, rec = cp.run_chunk(cp.CoupledModel.build(kp, tp, c), state, jax.random.key(1), steps)
    born = np.asarray(rec.divisions.count)
    assert born.sum() >= 12
    alive_now = np.asarray(new.tissue.mesh.cell_alive)
    n_mech = 12 + np.concatenate([[0], np.cumsum(born)])  # cells alive during mech step k
    M, dt = int(round(float(kp.tau) / c.dt)), c.dt
    S = float(np.asarray(state.kinetics.y[0]).sum())
    for m in range(steps * sub):
        j = m - M
        cells = 12 if j < 0 else n_mech[j // sub]
        S = S + dt * (float(kp.A) * cells - float(kp.B) * S)
    total = float(np.asarray(new.kinetics.y[0])[alive_now].sum())
    np.testing.assert_allclose(total, S, rtol=2e-5)


def test_growing_the_queues_gives_the_run_of_large_queues():
    kp = jt.preset("fig4", **OMEGA_KP)
    c = cp.Coupling(kinetics="stochastic", ssa="slow-scale")
    runs = [run_coupled(stripe(3, 4), kp, jt.TissueParams(), c, jax.random.key(3), t1=2.0,
                        queue_capacity=q, progress=False) for q in (8, 4096)]
    small, large = (r.state.kinetics for r in runs)
    assert small.capacity < 4096 == large.capacity             # the small queues grew
    for name in ("t", "counts", "head", "tail", "events", "rng"):
        np.testing.assert_array_equal(np.asarray(getattr(small, name)),
                                      np.asarray(getattr(large, name)))
    np.testing.assert_array_equal(runs[0].frames[-1]["counts"], runs[1].frames[-1]["counts"])


SLOW_DIV_KP = dict(N=2, A_T=5.0, alpha=0.5, B_T=1.0)


def test_slow_scale_division_shares_Y_T_and_the_queue_and_loses_nothing():
    # 256 mothers with Y = 300, T = 41 and 12 queued productions each divide into 256 empty
    # lanes. Exact: every pair's Y and T sum to the mother's and every queued completion time
    # is in exactly one of the two queues. Statistical: the daughter's share of Y has mean 1/2
    # (z within 4 of the pairs' own spread: false alarm ~6e-5).
    from jaxtissue import ssa
    from jaxtissue.ssa import slow_scale

    kp = jt.preset("fig4", **SLOW_DIV_KP)
    tp = jt.TissueParams(division=True)
    c = cp.Coupling(kinetics="stochastic", ssa="slow-scale", volume="fixed")
    k, y_max = 256, 1024
    counts = np.zeros((2 * k, 3), np.int64)
    counts[:k] = (300, 41, 0)
    times = np.full((2 * k, 12), np.inf)
    # float32 values, as the queues hold them.
    times[:k] = np.sort(np.random.default_rng(0).uniform(0.1, 6.0, (k, 12)), axis=1).astype(np.float32)
    net = cp.network_of(kp, c, y_max)
    state = ssa.init_state(net, counts, jax.random.key(0), capacity=16,
                              pending={"production": times})
    mother, daughter = jnp.arange(k), jnp.arange(k, 2 * k)
    sharing = cp.CoupledModel.build(kp, tp, c, y_max=y_max).engine.sharing
    out = jax.jit(slow_scale.divide)(sharing, state, mother, daughter,
                                     jax.random.key(1))
    Y, T = np.asarray(out.counts[:, 0]), np.asarray(out.counts[:, 1])
    np.testing.assert_array_equal(Y[:k] + Y[k:], 300)
    np.testing.assert_array_equal(T[:k] + T[k:], 41)
    assert np.all(Y >= 0) and np.all(T >= 0)
    q, head, tail = (np.asarray(a) for a in (out.queue[0], out.head[0], out.tail[0]))
    cap = q.shape[1]
    for m in range(k):
        got = [q[lane, i % cap] for lane in (m, k + m) for i in range(head[lane], tail[lane])]
        np.testing.assert_array_equal(np.sort(got), times[m])
    share = Y[k:] / 300.0
    assert abs(share.mean() - 0.5) < 4 * share.std(ddof=1) / np.sqrt(k), share.mean()
    assert share.std() > 0


@pytest.mark.slow
def test_slow_scale_tissue_divides_and_loses_no_molecule():
    # As the exact test above, with the slow-scale kinetics: the reactions switched off, the
    # queued productions of the start still complete, cells divide twice over; Y + the queued
    # productions and T are constant, and the frames' drawn fast states keep one promoter
    # and N sites per cell.
    import equinox as eqx

    # A_T = 50 only widens the run's tables (to Y = 576) past the start's Y plus its queued
    # productions: the network's rates are all 0, its table-overflow reaction included.
    kp = jt.preset("fig4", **dict(SLOW_DIV_KP, A_T=50.0))
    tp = jt.TissueParams(noise=0.2, division=True, division_trigger="reference",
                         growth_rate=jt.TissueParams().S0 / 30)
    c = cp.Coupling(kinetics="stochastic", ssa="slow-scale", volume="fixed")
    net = cp.network_of(kp, c, 1024)
    net = eqx.tree_at(lambda n: n.rates, net, jnp.zeros_like(net.rates))
    mesh = stripe(4, 6, cell_capacity=128, vertex_capacity=400)
    run = run_coupled(mesh, kp, tp, c, jax.random.key(4), t1=70.0, save_every=5.0,
                      network=net, progress=False)
    first, last = run.frames[0], run.frames[-1]
    assert int(last["divisions"]) >= 40
    assert int(last["alive"].sum()) == 24 + int(last["divisions"])
    T = [int(f["T_total"]) for f in run.frames]
    assert T[0] > 30 and T == [T[0]] * len(T)
    start = cp.init_state(mesh, kp, tp, c, jax.random.split(jax.random.key(4))[0])
    units = [int(f["Y"][f["alive"]].sum()) for f in (first, last)]
    assert units[1] + _pending(run.state) == units[0] + _pending(start)
    n = last["counts"][last["alive"]]
    assert np.all(n[:, 0] + 2 * n[:, 1] + 2 * n[:, 3] + n[:, 6] == last["Y"][last["alive"]])
    assert np.all(n[:, 2] + n[:, 3] == 1) and np.all(n[:, 5] + n[:, 6] == 2)
    assert np.all(n >= 0) and np.all(last["counts"][~last["alive"]] == 0)


def test_slow_scale_division_needs_the_fixed_volume():
    with pytest.raises(jt.ParameterError, match="volume='fixed'"):
        cp.Coupling(kinetics="stochastic", ssa="slow-scale").check(
            jt.preset("fig4"), jt.TissueParams(division=True))


def test_the_options_name_one_engine_type_and_the_model_derives_its_parts_once():
    kp, tp = jt.preset("fig3", A=20.0), jt.TissueParams()
    det = cp.CoupledModel.build(kp, tp, cp.Coupling(dt=0.005))
    assert isinstance(det.engine, cp.Deterministic) and det.n_sub == 10
    assert det.engine.species == () and det.engine.tables == 0
    exact = cp.CoupledModel.build(kp, tp, cp.Coupling(kinetics="stochastic"))
    assert isinstance(exact.engine, cp.ExactSSA)
    assert exact.engine.species == tuple(exact.engine.network.species)
    slow = cp.CoupledModel.build(kp, tp, cp.Coupling(kinetics="stochastic", ssa="slow-scale"),
                                 y_max=40)
    assert isinstance(slow.engine, cp.SlowScaleSSA) and slow.engine.tables == 40
    # Growing the tables gives the model of a run that started with them.
    grown = slow.with_tables(80)
    fresh = cp.CoupledModel.build(kp, tp, slow.coupling, y_max=80)
    for a, b in zip(jax.tree.leaves(grown), jax.tree.leaves(fresh)):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    # Every engine type answers the whole interface (no abstract method left).
    for engine in (cp.Deterministic, cp.ExactSSA, cp.SlowScaleSSA):
        assert not getattr(engine, "__abstractmethods__", set()), engine
