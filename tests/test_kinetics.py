"""Tests of the reduced model (Eqs. 10-11) against independent numpy evaluations and roots."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxtissue import ParameterError, kinetics, lattice, neighbours, params


def _numpy_cell(x, xd, p):
    K = p.kp1 / p.km1 * p.kpd / p.kmd
    c = p.kpd / p.kmd if p.prefactor == "derived" else p.kp1 / p.km1
    return (p.A / (1 + K * xd**2) - p.B * x) / (1 + 4 * c * x)


def _numpy_tissue(x, theta, xd, p, idx, w):
    K = p.kp1 / p.km1 * p.kpd / p.kmd
    c = p.kpd / p.kmd if p.prefactor == "derived" else p.kp1 / p.km1
    sigma = p.kp2 / p.km2
    flux = np.zeros_like(theta)
    for i in range(len(theta)):  # explicit loop: independent of the vectorised gathers
        for k in range(idx.shape[1]):
            flux[i] += w[i, k] * (theta[idx[i, k]] - theta[i])
    if p.signal == "repress":
        dx = (p.A / (1 + K * xd**2) / (1 + p.rho * theta) - p.B * x) / (1 + 4 * c * x)
    else:
        dx = (p.A / (1 + K * xd**2) + p.B_T * theta - p.B * x) / (1 + 4 * c * x)
    dth = p.N * p.A_T * sigma * x / (1 + sigma * x) - p.B_T * theta + p.alpha * flux
    return dx, dth


@pytest.mark.parametrize("prefactor", ["derived", "paper"])
def test_cell_rhs_matches_numpy(prefactor):
    p = params.preset("fig3", prefactor=prefactor)
    rng = np.random.default_rng(0)
    x, xd = rng.uniform(0, 40, 50), rng.uniform(0, 40, 50)
    got = jax.jit(kinetics.cell_rhs)(0.0, jnp.asarray(x), jnp.asarray(xd), p)
    np.testing.assert_allclose(got, _numpy_cell(x, xd, p), rtol=2e-6)


@pytest.mark.parametrize("prefactor, signal", [("derived", "convert"), ("paper", "convert"),
                                               ("derived", "repress")])
def test_tissue_rhs_matches_numpy_with_random_weights(prefactor, signal):
    p = params.preset("fig3", prefactor=prefactor, B_T=0.3, alpha=0.7, signal=signal, rho=0.4)
    nb = lattice.hex_neighbours(4, 5)
    rng = np.random.default_rng(1)
    w = np.asarray(nb.weight) * rng.uniform(0.2, 1.5, nb.weight.shape)  # keeps padding at 0
    nb = neighbours.Neighbours(nb.idx, jnp.asarray(w))
    x, th, xd = (rng.uniform(0, 40, 20) for _ in range(3))
    dx, dth = jax.jit(kinetics.tissue_rhs)(0.0, (jnp.asarray(x), jnp.asarray(th)),
                                           (jnp.asarray(xd), None), (p, nb))
    ex, eth = _numpy_tissue(x, th, xd, p, np.asarray(nb.idx), w)
    np.testing.assert_allclose(dx, ex, rtol=2e-6)
    np.testing.assert_allclose(dth, eth, rtol=2e-5, atol=1e-3)


def test_neighbour_sum_is_the_laplacian_under_jit_and_vmap():
    nb = lattice.hex_neighbours(6, 7)
    f = np.random.default_rng(2).normal(size=(3, 42))
    got = jax.jit(jax.vmap(neighbours.neighbour_sum, in_axes=(0, None)))(jnp.asarray(f), nb)
    np.testing.assert_allclose(got, f @ neighbours.laplacian(nb).T, atol=1e-5)


def test_cell_rhs_gradient_is_the_linearisation():
    """d/dx(t - tau) of the lone-cell field is -p / g at the steady state (docs/model.md section 4)."""
    with jax.enable_x64(True):
        p = params.preset("fig2a")
        x, _ = kinetics.steady_state(p, lone=True)
        x = float(x)
        dfd = jax.grad(kinetics.cell_rhs, argnums=2)(0.0, x, x, p)
        g = 1 + 4 * p.c * x
        slope = 2 * p.A * p.K * x / (1 + p.K * x**2) ** 2
        np.testing.assert_allclose(dfd, -slope / g, rtol=1e-12)
        dfx = jax.grad(kinetics.cell_rhs, argnums=1)(0.0, x, x, p)
        np.testing.assert_allclose(dfx, -p.B / g, rtol=1e-12)  # f = 0 there: only -B/g left


@pytest.mark.parametrize("preset,prefactor", [("fig2a", "derived"), ("fig2b", "paper"),
                                              ("fig3", "derived")])
def test_lone_cell_steady_state_is_the_cubic_root(preset, prefactor):
    with jax.enable_x64(True):
        p = params.preset(preset, prefactor=prefactor)
        x, theta = kinetics.steady_state(p, lone=True)
        roots = np.roots([p.B * p.K, 0.0, p.B, -p.A])  # B x (1 + K x^2) = A
        real = roots[np.abs(roots.imag) < 1e-9].real
        assert real.size == 1
        np.testing.assert_allclose(float(x), real[0], rtol=1e-13)
        assert float(theta) == 0.0


def test_uniform_tissue_steady_state_is_a_root_of_the_quartic():
    with jax.enable_x64(True):
        p = params.preset("fig3", B_T=0.01)
        x, theta = (float(v) for v in kinetics.steady_state(p))
        s, K, T = p.sigma, p.K, p.N * p.A_T * p.sigma
        # A (1 + s x) + T x (1 + K x^2) - B x (1 + K x^2)(1 + s x) = 0, multiplied out.
        P = np.polynomial.Polynomial
        poly = p.A * P([1, s]) + T * P([0, 1, 0, K]) - p.B * P([0, 1]) * P([1, 0, K]) * P([1, s])
        roots = poly.roots()
        real = roots[(np.abs(roots.imag) < 1e-9) & (roots.real > 0)].real
        assert np.min(np.abs(real - x)) < 1e-10 * x
        # docs/model.md section 8: x* ~ 90.7 for the Fig. 3 numbers, whatever B_T is.
        assert abs(x - 90.7) < 0.05
        y = (jnp.full(3, x), jnp.full(3, theta))
        nb = neighbours.Neighbours(jnp.array([[1], [2], [0]]), jnp.ones((3, 1)))
        dx, dth = kinetics.tissue_rhs(0.0, y, y, (p, nb))
        np.testing.assert_allclose(np.asarray(dx), 0.0, atol=1e-10)
        np.testing.assert_allclose(np.asarray(dth), 0.0, atol=1e-9)


def test_steady_state_grad_and_vmap():
    with jax.enable_x64(True):
        p = params.preset("fig2a")

        def x_of(A):
            return kinetics.steady_state(p.replace(A=A), lone=True).x

        A = 500.0
        x = float(x_of(A))
        # Implicit derivative of B x (1 + K x^2) = A.
        np.testing.assert_allclose(jax.grad(x_of)(A), 1 / (p.B * (1 + 3 * p.K * x**2)),
                                   rtol=1e-10)
        As = jnp.array([20.0, 120.0, 500.0])
        batched = jax.vmap(x_of)(As)
        np.testing.assert_allclose(batched, [float(x_of(a)) for a in As], rtol=1e-14)
        np.testing.assert_allclose(jax.jit(x_of)(A), x, rtol=1e-14)


def test_steady_state_bad_input():
    with pytest.raises(ParameterError, match="B_T"):
        kinetics.steady_state(params.preset("fig3", B_T=0.0))
    with pytest.raises(ParameterError, match="B must"):
        kinetics.steady_state(params.preset("fig2b", B=0.0), lone=True)


def test_tissue_without_T_is_a_set_of_lone_cells():
    """N = 0 and theta = 0: each cell of the tissue follows the lone-cell equation (jit, vmap)."""
    p = params.preset("fig2b")
    nb = lattice.hex_neighbours(3, 4)
    x, xd = (jnp.asarray(np.random.default_rng(4).uniform(0, 10, (5, 12))) for _ in range(2))
    tissue = jax.vmap(lambda a, b: kinetics.tissue_rhs(0.0, (a, jnp.zeros(12)), (b, None),
                                                       (p, nb)))(x, xd)
    np.testing.assert_allclose(tissue[0], jax.jit(kinetics.cell_rhs)(0.0, x, xd, p), rtol=1e-6)
    np.testing.assert_allclose(tissue[1], 0.0, atol=0)


@pytest.mark.parametrize("signal", ["convert", "repress"])
def test_uniform_steady_state_is_a_root_of_the_tissue_rhs(signal):
    # The uniform state found by bisection on x alone zeroes both equations of the tissue
    # right-hand side, and the repressive signal lowers x* (a brentq root of the explicit
    # balance as the independent reference).
    from scipy.optimize import brentq

    p = params.preset("fig4", N=2, A_T=5.0, B_T=0.5, signal=signal, rho=0.3)
    with jax.enable_x64(True):
        x, th = kinetics.steady_state(p)
        nb = lattice.hex_neighbours(3, 4)
        ones = jnp.ones(12)
        dx, dth = kinetics.tissue_rhs(0.0, (x * ones, th * ones), (x * ones, None), (p, nb))
    np.testing.assert_allclose(np.asarray(dx), 0.0, atol=1e-10)
    np.testing.assert_allclose(np.asarray(dth), 0.0, atol=1e-10)
    K, sigma = p.kp1 / p.km1 * p.kpd / p.kmd, p.kp2 / p.km2
    act = lambda v: p.N * p.A_T * sigma * v / (1 + sigma * v)
    if signal == "repress":
        balance = lambda v: p.A / (1 + K * v**2) / (1 + p.rho * act(v) / p.B_T) - p.B * v
    else:
        balance = lambda v: p.A / (1 + K * v**2) + act(v) - p.B * v
    np.testing.assert_allclose(float(x), brentq(balance, 0.0, 100.0, xtol=1e-14), rtol=1e-10)


def test_signal_and_rho_are_validated():
    with pytest.raises(ParameterError, match="signal"):
        params.preset("fig4", signal="inhibit")
    with pytest.raises(ParameterError, match="rho"):
        params.preset("fig4", rho=-1.0)
