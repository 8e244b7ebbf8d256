"""Tests of the fixed-step delay solver: closed forms, orders, the diffrax reference, gradients,
jit/vmap, resumability and bad input."""

import json

import diffrax
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from numpy.polynomial import Polynomial

from jaxtissue import dde, kinetics, lattice, params
from jaxtissue.errors import ParameterError, SolverError


def negative_feedback(t, y, y_delayed, args):
    return -y_delayed


def lone_cell(t, x, x_delayed, p):
    return kinetics.cell_rhs(t, x, x_delayed, p)


def closed_form_negative_feedback(t_end):
    """x' = -x(t-1), x = 1 for t <= 0: polynomial pieces on [k, k+1], integrated by hand."""
    pieces = [Polynomial([1.0])]  # the history on [-1, 0]
    for k in range(int(np.ceil(t_end))):
        prev = pieces[-1](Polynomial([-1.0, 1.0]))  # x(t - 1) as a polynomial in t
        start = pieces[-1](k) if k else 1.0
        integral = prev.integ()
        pieces.append(Polynomial([start + integral(k)]) - integral)
    return lambda t: np.array([pieces[min(int(np.floor(s)), len(pieces) - 2) + 1](s) if s > 0
                               else 1.0 for s in np.atleast_1d(t)])


def test_closed_form_piecewise_polynomials():
    exact = closed_form_negative_feedback(5.0)
    ts = np.linspace(0.0, 5.0, 21)
    np.testing.assert_allclose(exact([1.0, 2.0, 3.0]), [0.0, -0.5, -1 / 6], atol=1e-14)
    with jax.enable_x64(True):
        for method, dt, tol in [("euler", 1e-3, 2e-3), ("rk4", 0.05, 1e-9)]:
            sol = dde.solve(negative_feedback, 1.0, 1.0, t1=5.0, dt=dt, method=method, ts=ts)
            np.testing.assert_allclose(sol.ts, ts, atol=1e-12)
            np.testing.assert_allclose(sol.ys, exact(ts), atol=tol)
        # The reference solver passes the same closed form.
        ys = dde.solve_reference(negative_feedback, 1.0, 1.0, t1=5.0, ts=ts, rtol=1e-12,
                                 atol=1e-12).ys
        np.testing.assert_allclose(ys, exact(ts), atol=1e-10)


def test_euler_error_is_first_order_on_closed_form():
    exact = closed_form_negative_feedback(4.0)
    with jax.enable_x64(True):
        errs = [abs(float(dde.solve(negative_feedback, 1.0, 1.0, t1=4.0, dt=dt,
                                    method="euler").ys[0])
                    - exact(4.0)[0]) for dt in (0.02, 0.01, 0.005)]
    slope = np.polyfit(np.log([0.02, 0.01, 0.005]), np.log(errs), 1)[0]
    assert abs(slope - 1.0) < 0.1, (slope, errs)


def lone_history(t):
    return 10.0 + 5.0 * jnp.cos(0.5 * t)


ORDER_TS = np.arange(0.0, 18.01, 2.0)


@pytest.fixture(scope="module")
def lone_reference():
    """Oscillating lone cell (Fig. 3 numbers, no T), non-constant history, t in [0, 18]."""
    with jax.enable_x64(True):
        p = params.preset("fig3")
        return dde.solve_reference(lone_cell, lone_history, 6.0, p, t1=18.0, ts=ORDER_TS,
                                   rtol=1e-12, atol=1e-12).ys


@pytest.mark.parametrize("method,dts,order,slack", [("euler", (0.02, 0.01, 0.005), 1, 0.1),
                                                    ("rk4", (0.2, 0.1, 0.05), 4, 0.3)])
def test_convergence_order_against_reference(method, dts, order, slack, lone_reference):
    """Measured slopes: 1.00 (Euler), 4.11 (RK4); RK4 ends at 5e-7 (dt = 0.05)."""
    with jax.enable_x64(True):
        p, history, ts, ref = params.preset("fig3"), lone_history, ORDER_TS, lone_reference
        errs = [np.max(np.abs(np.asarray(dde.solve(lone_cell, history, 6.0, p, t1=18.0, dt=dt,
                                                   method=method, ts=ts).ys) - ref))
                for dt in dts]
    slope = np.polyfit(np.log(dts), np.log(errs), 1)[0]
    assert abs(slope - order) < slack, (slope, errs)


def test_tissue_agrees_with_reference():
    """Both prefactors' right-hand sides are checked in test_kinetics; here the solver."""
    with jax.enable_x64(True):
        p = params.preset("fig3", prefactor="paper", B_T=0.5, alpha=0.3)
        nb = lattice.hex_neighbours(4, 5)
        phase = jnp.asarray(np.random.default_rng(3).uniform(0, 2 * np.pi, 20))

        def history(t):
            return 12.0 + 4.0 * jnp.sin(0.5 * t + phase), 3.0 + jnp.cos(t + phase)

        ts = np.arange(0.0, 12.01, 1.0)
        # Tsit5 (5th order, 4th-order dense output) compiles faster than the default Dopri8.
        rx, rth = dde.solve_reference(kinetics.tissue_rhs, history, 6.0, (p, nb), t1=12.0,
                                      ts=ts, rtol=1e-11, atol=1e-11, solver=diffrax.Tsit5()).ys
        sol = dde.solve(kinetics.tissue_rhs, history, 6.0, (p, nb), t1=12.0, dt=0.02, ts=ts)
        np.testing.assert_allclose(sol.ys[0], rx, rtol=1e-7)
        np.testing.assert_allclose(sol.ys[1], rth, rtol=1e-7)


def test_gradient_matches_finite_differences():
    with jax.enable_x64(True):
        base = params.preset("fig3")
        ts = np.arange(0.0, 12.01, 0.5)

        def loss(ab):
            p = base.replace(A=ab[0], B=ab[1])
            x = dde.solve(lone_cell, 5.0, 6.0, p, t1=12.0, dt=0.05, ts=ts).ys
            return jnp.mean(x**2)

        ab = jnp.array([500.0, 5.0])
        g = jax.jit(jax.grad(loss))(ab)
        value = jax.jit(loss)
        for i, h in enumerate((1e-3, 1e-5)):
            e = jnp.zeros(2).at[i].set(h)
            fd = (value(ab + e) - value(ab - e)) / (2 * h)
            np.testing.assert_allclose(g[i], fd, rtol=1e-6)


def test_jit_and_vmap_over_parameters_and_histories():
    p = params.preset("fig3")
    ts = np.linspace(0.0, 18.0, 10)
    As = jnp.array([20.0, 200.0, 500.0])
    x0s = jnp.array([0.0, 5.0, 30.0])

    def run(A, x0):
        return dde.solve(lone_cell, x0, 6.0, p.replace(A=A), t1=18.0, dt=0.05, ts=ts).ys

    batched = jax.jit(jax.vmap(run))(As, x0s)
    single = jax.jit(run)
    for i in range(3):
        np.testing.assert_allclose(batched[i], single(As[i], x0s[i]), rtol=2e-5, atol=1e-5)
    # vmap over history functions (one phase per lane), Euler.
    phases = jnp.array([0.0, 1.0, 2.0])

    def run_phase(phi):
        return dde.solve(lone_cell, lambda t: 10 + 5 * jnp.sin(t + phi), 6.0, p, t1=18.0, dt=0.05,
                         method="euler", ts=ts).ys

    batched = jax.vmap(run_phase)(phases)
    single = jax.jit(run_phase)
    for i in range(3):
        np.testing.assert_allclose(batched[i], single(phases[i]), rtol=2e-5, atol=1e-5)


def test_a_failed_solve_raises_under_jit_and_vmap_unless_throw_is_false():
    # A = NaN is not validated under tracing (the values are traced), so the solve itself must
    # say it failed: eqx.error_if on the final status, as diffrax does.
    p = params.preset("fig2b")

    def run(A, throw=True):
        return dde.solve(lone_cell, 1.0, 6.0, p.replace(A=A), t1=6.0, dt=0.05, throw=throw).ys

    good = jax.jit(run)(20.0)
    np.testing.assert_allclose(good, run(20.0), rtol=1e-6)  # a success is returned unchanged
    with pytest.raises(Exception, match="became NaN or infinite"):
        jax.block_until_ready(jax.jit(run)(jnp.nan))
    with pytest.raises(Exception, match="became NaN or infinite"):
        jax.block_until_ready(jax.jit(jax.vmap(run))(jnp.array([20.0, jnp.nan])))
    assert np.isnan(jax.jit(lambda a: run(a, throw=False))(jnp.nan)).all()
    # Outside jit the concrete failure names its time and cell.
    with pytest.raises(SolverError, match=r"non-finite .* at t = 0.05 in cell 0"):
        dde.solve(lambda t, y, y_delayed, args: y * y, 1e30, 6.0, t1=6.0, dt=0.05)


def test_a_delay_outside_the_ring_raises_under_jit():
    p = params.preset("fig2b")

    def run(tau):
        return dde.solve_interpolated(lone_cell, 1.0, tau, p, t1=6.0, dt=0.05, tau_max=7.0).ys

    assert np.isfinite(jax.jit(run)(6.5)).all()
    with pytest.raises(Exception, match="outside \\[dt, tau_max\\]"):
        jax.block_until_ready(jax.jit(run)(9.0))


@pytest.mark.parametrize("method", ["euler", "rk4"])
def test_advance_in_pieces_equals_one_solve(method):
    p = params.preset("fig3", B_T=0.2)
    nb = lattice.hex_neighbours(4, 5)
    hist = (jnp.linspace(0.0, 20.0, 20), jnp.zeros(20))
    # 7 steps per call does not divide m = 6/0.05 = 120: calls straddle the delay intervals.
    calls, per_call = 30, 7
    t1 = calls * per_call * 0.05
    sol = dde.solve(kinetics.tissue_rhs, hist, 6.0, (p, nb), t1=t1, dt=0.05, method=method)
    state = dde.init(hist, 6.0, 0.05, method)
    step = jax.jit(lambda s, a: jax.lax.scan(
        lambda s, _: (dde.advance(kinetics.tissue_rhs, s, per_call, a), None), s, None,
        length=calls)[0])
    state = step(state, (p, nb))
    assert int(state.n) == calls * per_call
    for a, b in zip(state.y, sol.state.y):
        np.testing.assert_allclose(a, b, rtol=1e-6)
    np.testing.assert_allclose(sol.ys[0][0], sol.state.y[0], rtol=0)


def test_advance_with_args_changing_between_calls():
    """B switches every 0.5 time units: resumed advance == one solve with B(t) in the field."""
    p = params.preset("fig3")
    Bs = jnp.array([5.0, 2.0, 8.0, 4.0, 6.0, 3.0])

    def field_of_t(t, x, xd, _):
        k = jnp.clip(jnp.floor(t / 0.5 + 1e-6).astype(int), 0, 5)
        return kinetics.cell_rhs(t, x, xd, p.replace(B=Bs[k]))

    ref = dde.solve(field_of_t, 3.0, 1.0, t1=3.0, dt=0.01, method="euler").ys[0]
    q = params.preset("fig3", tau=1.0)

    def body(state, B):
        return dde.advance(lone_cell, state, 50, q.replace(B=B)), None

    state, _ = jax.jit(lambda s: jax.lax.scan(body, s, Bs))(dde.init(3.0, 1.0, 0.01, "euler"))
    np.testing.assert_allclose(state.y, ref, rtol=1e-6)


def test_solve_chunked_equals_solve():
    p = params.preset("fig3")
    ts = np.arange(0.0, 30.01, 0.5)
    a = dde.solve(lone_cell, 4.0, 6.0, p, t1=30.0, dt=0.05, ts=ts)
    b = dde.solve_chunked(lone_cell, 4.0, 6.0, p, t1=30.0, dt=0.05, ts=ts, chunk=240,
                          progress=False)
    np.testing.assert_allclose(b.ts, a.ts)
    np.testing.assert_allclose(b.ys, a.ys, rtol=1e-6)


def test_solve_chunked_resumes_from_its_checkpoint(tmp_path, monkeypatch):
    p = params.preset("fig3")
    ts = np.arange(0.0, 30.01, 0.5)
    kw = dict(ts=ts, chunk=120, progress=False)
    ref = dde.solve_chunked(lone_cell, 4.0, 6.0, p, t1=30.0, dt=0.05, **kw)
    path = tmp_path / "dde.npz"
    real_chunk, calls = dde._chunk, []

    def failing_chunk(*args):
        calls.append(1)
        if len(calls) == 3:                           # killed during the third of 5 chunks
            raise KeyboardInterrupt
        return real_chunk(*args)

    monkeypatch.setattr(dde, "_chunk", failing_chunk)
    with pytest.raises(KeyboardInterrupt):
        dde.solve_chunked(lone_cell, 4.0, 6.0, p, t1=30.0, dt=0.05, checkpoint=path,
                          checkpoint_every=0, **kw)
    monkeypatch.setattr(dde, "_chunk", real_chunk)
    with np.load(path) as saved:
        assert json.loads(str(saved["meta"]))["chunks_done"] == 2
    resumed = dde.solve_chunked(lone_cell, 4.0, 6.0, p, t1=30.0, dt=0.05, checkpoint=path, **kw)
    np.testing.assert_array_equal(resumed.ys, ref.ys)
    np.testing.assert_array_equal(resumed.state.past, ref.state.past)
    assert int(resumed.state.n) == int(ref.state.n)
    with pytest.raises(ParameterError, match="belongs to another run"):
        dde.solve_chunked(lone_cell, 5.0, 6.0, p, t1=30.0, dt=0.05, checkpoint=path, **kw)


@pytest.mark.parametrize("kwargs,match", [
    (dict(tau=0.0), "tau must be > 0"),
    (dict(tau=-1.0), "tau must be > 0"),
    (dict(dt=0.0), "dt must be > 0"),
    (dict(dt=0.03), "tau/dt must be a positive integer"),
    (dict(dt=2.0), "tau/dt must be a positive integer"),
    (dict(method="heun"), "method must be one of"),
    (dict(ts=[0.0, 2.5]), r"ts must lie in \[t0, t1\]"),
    (dict(ts=[-0.1, 1.0]), r"ts must lie in \[t0, t1\]"),
    (dict(ts=[1.0, 0.5]), "strictly increasing"),
    (dict(ts=[0.5, 0.5]), "strictly increasing"),
    (dict(ts=[0.505]), "ts must be on the grid"),
    (dict(t1=2.005), "t1 must be on the grid"),
    (dict(history=jnp.zeros(3)), "history has shapes"),
    (dict(save_every=0.025), "save_every must be a positive multiple of the step 0.01"),
    (dict(save_every=0.5, ts=[1.0]), "give save_every or ts, not both"),
])
def test_bad_input(kwargs, match):
    args = dict(f=lambda t, y, yd, a: -yd[:2] + 0 * y[:2], history=jnp.zeros(2), t1=2.0,
                dt=0.01, tau=1.0)
    args.update(kwargs)
    with pytest.raises(ParameterError, match=match):
        dde.solve(**args)


def test_save_every_saves_exactly_what_the_same_times_do():
    p = params.preset("fig3")
    times = np.arange(0.0, 6.01, 0.25)
    for solve, kw in ((dde.solve, {}), (dde.solve_chunked, dict(chunk=50, progress=False)),
                      (dde.solve_interpolated, dict(tau_max=2.0))):
        by_ts = solve(lone_cell, 4.0, 1.5, p, t1=6.0, dt=0.05, ts=times, **kw)
        by_every = solve(lone_cell, 4.0, 1.5, p, t1=6.0, dt=0.05, save_every=0.25, **kw)
        np.testing.assert_array_equal(by_every.ts, by_ts.ts)
        np.testing.assert_array_equal(by_every.ys, by_ts.ys)
        # Without t1, the run ends at the last saved time.
        no_end = solve(lone_cell, 4.0, 1.5, p, dt=0.05, ts=times, **kw)
        np.testing.assert_array_equal(no_end.ys, by_ts.ys)


def test_the_old_positional_times_are_refused():
    # solve(f, history, t1, dt, tau) would otherwise be read as tau = t1, args = dt.
    for solve in (dde.solve, dde.solve_chunked):
        with pytest.raises(TypeError):
            solve(negative_feedback, 1.0, 10.0, 0.1, 1.0)
        with pytest.raises(TypeError):
            solve(negative_feedback, 1.0, 10.0, 0.1)
    with pytest.raises(TypeError):
        dde.solve_interpolated(negative_feedback, 1.0, 10.0, 0.1, 1.0, tau_max=2.0)
