"""The delay solver with a delay that is not a multiple of the step, or is traced: its order of
accuracy against closed-form and adaptive solutions, its derivative in tau against finite
differences, a fit of tau by gradient descent, and the range of the delay checked."""

import jax
import jax.numpy as jnp
import numpy as np
import optax
import pytest

from jaxtissue import dde
from jaxtissue.errors import ParameterError, SolverError


def _linear(t, y, yd, args):
    return args * yd


def _real_root(a, tau):
    """The real root of lambda = a exp(-lambda tau) (a < 0, tau < 1 / (e |a|)), by Newton."""
    assert tau * abs(a) < np.exp(-1.0)
    lam = a
    for _ in range(50):
        g = lam - a * np.exp(-lam * tau)
        lam -= g / (1 + a * tau * np.exp(-lam * tau))
    return lam


def _order(errors, steps):
    errors, steps = np.asarray(errors), np.asarray(steps)
    return np.log(errors[:-1] / errors[1:]) / np.log(steps[:-1] / steps[1:])


def _steps(tau, t1, ms, theta=0.5):
    """Steps with tau / dt = m + theta (the delayed point at the same place of its step for
    every step size, so that the error constant is the same), and the end times on them."""
    dts = tau / (np.asarray(ms) + theta)
    return dts, np.round(t1 / dts) * dts


def test_order_four_on_a_smooth_solution():
    # y' = -y(t - tau) with the history exp(lambda t), lambda its real characteristic root:
    # the solution is exp(lambda t) for all t, smooth across t0; every delayed value is
    # interpolated (tau / dt = m + 1/2).
    a, tau = -1.0, 0.3
    lam = _real_root(a, tau)
    dts, t1s = _steps(tau, 3.0, (4, 9, 19))
    with jax.enable_x64(True):
        errors = [abs(float(dde.solve_interpolated(_linear, lambda t: jnp.exp(lam * t), tau,
                                                   jnp.asarray(a), t1=t1, dt=dt,
                                                   tau_max=1.0).ys[-1])
                      - np.exp(lam * t1)) for dt, t1 in zip(dts, t1s)]
    order = _order(errors, dts)
    assert np.all((order > 3.7) & (order < 4.4)), (errors, order)


def _hill(t, y, yd, args):
    return 2.0 * yd / (1.0 + yd ** 4) - y


def test_order_two_where_the_kink_at_t0_falls_inside_a_step():
    # A constant history: y' jumps at t0, so y(t - tau) has a kink at t0 + tau, inside a
    # step. The global error against diffrax's method of steps (rtol 1e-12, which steps onto
    # the breakpoints) falls like dt^2.
    tau = 1.37
    dts, t1s = _steps(tau, 6.0, (20, 41, 83))
    with jax.enable_x64(True):
        order_t = np.argsort(t1s)
        ref = np.empty(len(t1s))
        ref[order_t] = dde.solve_reference(_hill, 0.5, tau, t1=t1s.max(), rtol=1e-12, atol=1e-14,
                                           ts=t1s[order_t]).ys
        errors = [abs(float(dde.solve_interpolated(_hill, 0.5, tau, t1=t1, dt=dt,
                                                   tau_max=2.0).ys[-1])
                      - r) for dt, t1, r in zip(dts, t1s, ref)]
    order = _order(errors, dts)
    assert np.all((order > 1.8) & (order < 2.3)), (errors, order)


def test_on_a_delay_that_is_a_multiple_of_dt_it_agrees_with_solve():
    with jax.enable_x64(True):
        fixed = dde.solve(_hill, 0.5, 1.5, t1=8.0, dt=0.01, ts=np.linspace(0, 8, 9))
        interp = dde.solve_interpolated(_hill, 0.5, 1.5, t1=8.0, dt=0.01, tau_max=2.0,
                                        ts=np.linspace(0, 8, 9))
    np.testing.assert_allclose(interp.ys, fixed.ys, rtol=0, atol=1e-9)
    np.testing.assert_allclose(interp.ts, fixed.ts)


def test_the_derivative_in_tau_equals_central_differences():
    def end(tau, dt=0.01):
        return dde.solve_interpolated(_hill, lambda t: 0.5 + 0.1 * jnp.sin(t), tau, t1=6.0, dt=dt,
                                      tau_max=3.0, ts=np.array([3.0, 6.0])).ys

    with jax.enable_x64(True):
        # Off the grid: at tau = k dt the history's slope at t0 (which differs from f there)
        # is met exactly at a grid point, and the discrete solution has a kink in tau.
        for tau in (1.234, 2.0037):
            grad = np.asarray(jax.jacfwd(end)(jnp.asarray(tau)))
            rev = np.asarray(jax.jacrev(end)(jnp.asarray(tau)))
            h = 1e-5
            fd = (np.asarray(end(tau + h)) - np.asarray(end(tau - h))) / (2 * h)
            np.testing.assert_allclose(grad, fd, rtol=1e-5, atol=1e-8)
            np.testing.assert_allclose(rev, grad, rtol=1e-10)
            assert np.all(np.abs(grad) > 1e-3)      # the delay matters here


def test_gradient_descent_recovers_the_delay_from_a_trajectory():
    # A noiseless trajectory at tau = 1.7; least squares in tau from 1.3 with Adam.
    times = np.linspace(0.0, 12.0, 61)

    def traj(tau):
        return dde.solve_interpolated(_hill, 0.5, tau, t1=12.0, dt=0.02, tau_max=3.0, ts=times).ys

    with jax.enable_x64(True):
        data = traj(jnp.asarray(1.7))
        loss = jax.jit(jax.value_and_grad(lambda tau: jnp.mean((traj(tau) - data) ** 2)))
        opt = optax.adam(0.02)
        tau = jnp.asarray(1.3)
        state = opt.init(tau)
        for _ in range(300):
            _, g = loss(tau)
            update, state = opt.update(g, state)
            tau = tau + update
    assert abs(float(tau) - 1.7) < 1e-3, float(tau)


def test_a_delay_outside_the_ring_is_refused_or_reported():
    with pytest.raises(ParameterError, match=r"tau must lie in \[dt, tau_max\] = \[0.1, 2.0\], "
                                             r"got 2.5"):
        dde.solve_interpolated(_hill, 0.5, 2.5, t1=5.0, dt=0.1, tau_max=2.0)
    with pytest.raises(ParameterError, match="tau must lie in"):
        dde.solve_interpolated(_hill, 0.5, 0.05, t1=5.0, dt=0.1, tau_max=2.0)
    with pytest.raises(ParameterError, match="tau_max must be >= dt"):
        dde.solve_interpolated(_hill, 0.5, 0.1, t1=5.0, dt=0.1, tau_max=0.05)
    # Traced, nothing can be raised inside: the status says it, and error() names it.
    sol = jax.jit(lambda tau: dde.solve_interpolated(_hill, 0.5, tau, t1=5.0, dt=0.1, tau_max=2.0,
                                                     throw=False))(2.5)
    assert int(sol.status.code) == dde.DELAY_RANGE
    err = sol.status.error()
    assert isinstance(err, SolverError) and "raise tau_max" in str(err)
    ok = jax.jit(lambda tau: dde.solve_interpolated(_hill, 0.5, tau, t1=5.0, dt=0.1, tau_max=2.0,
                                                    throw=False))(1.5)
    assert ok.status.ok
