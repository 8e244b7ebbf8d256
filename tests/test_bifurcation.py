"""Tests of jaxtissue.bifurcation: continuation, characteristic roots, the Hopf curve, tissue modes.

Independent references: closed forms (circle, b*tau = pi/2, the neutral curve of docs/model.md
section 4 with x* from numpy's cubic roots), Lambert W roots of scalar DDEs, implicit-function
derivatives, and the numbers of docs/model.md section 8.
"""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy.special import lambertw

import jaxtissue as jt
from jaxtissue import bifurcation as bf

FIG2A = jt.preset("fig2a").replace(eps=0.1, delta=0.2)


def cubic_root(a, b, K):
    """The positive real root x of b x (1 + K x^2) = a (numpy polynomial roots)."""
    r = np.roots([K, 0.0, 1.0, -a / b])
    r = r[np.abs(r.imag) < 1e-9].real
    return float(r[r > 0][0])


@pytest.fixture(scope="module", params=["derived", "paper"])
def hopf(request):
    return request.param, bf.lone_cell_hopf_curve(FIG2A.replace(prefactor=request.param))


def test_hopf_curve_matches_closed_form(hopf):
    prefactor, curve = hopf
    p = FIG2A.replace(prefactor=prefactor)
    x = np.array([cubic_root(a, b, p.K) for a, b in zip(curve.tau_A, curve.tau_B)])
    with jax.enable_x64(True):
        ta, tb, om = (np.asarray(v) for v in bf.lone_cell_neutral_curve(p, x))
    for got, want in ((curve.tau_A, ta), (curve.tau_B, tb), (curve.omega, om)):
        np.testing.assert_allclose(got, want, rtol=1e-8)
    # The whole U: x* runs monotonically from just above 1/sqrt(K) (left arm) to large x*, and
    # both ends lie on the box (left arm at tau*B = 100, right arm at tau*A = 1e5).
    assert np.all(np.diff(x) > 0) and x[0] > 1 / np.sqrt(p.K)
    assert curve.ends == ("bound", "bound")
    np.testing.assert_allclose([curve.tau_B[0], curve.tau_A[-1]], [100.0, 1e5], rtol=1e-12)
    # The points sample the bottom of the U: the lowest lies just above the closed form's minimum.
    xs = np.linspace(x[0], x[-1], 200001)
    with jax.enable_x64(True):
        tb_min = float(jnp.min(bf.lone_cell_neutral_curve(p, xs)[1]))
    assert 0 <= curve.tau_B.min() / tb_min - 1 < 1e-3
    assert len(curve.tau_A) > 40 and np.all(np.abs(np.diff(np.log(curve.tau_A))) < 0.2)


@pytest.mark.parametrize("prefactor", ["derived", "paper"])
def test_paper_points_classified(prefactor):
    p = FIG2A.replace(prefactor=prefactor)
    with jax.enable_x64(True):
        roots = jax.jit(jax.vmap(lambda a: bf.lone_cell_rightmost_root(
            p.replace(A=a / p.tau, B=30.0 / p.tau))))(jnp.array([3000.0, 120.0]))
    inside, outside = np.asarray(roots)
    assert inside.real > 1e-3 and abs(inside.imag) > 0.1  # oscillatory
    assert outside.real < -1e-3  # stable
    # The root is a root of g lambda + B + p e^{-lambda tau} with docs/model.md's g and p.
    for z, ta in zip((inside, outside), (3000.0, 120.0)):
        A, B = ta / p.tau, 30.0 / p.tau
        x = cubic_root(A, B, p.K)
        g, pp = 1 + 4 * p.c * x, 2 * A * p.K * x / (1 + p.K * x**2) ** 2
        assert abs(g * z + B + pp * np.exp(-z * p.tau)) < 1e-9


@pytest.mark.parametrize("a,b,tau", [(0.0, 1.3, 2.0), (0.5, 2.0, 1.0), (1.0, 0.2, 3.0),
                                     (0.0, 0.1, 1.0), (-0.2, 1.0, 6.0)])
def test_rightmost_root_lambert(a, b, tau):
    # x' = -a x - b x(t - tau): lambda = -a + W_0(-b tau e^{a tau}) / tau is the rightmost root.
    want = -a + complex(lambertw(-b * tau * np.exp(a * tau), 0)) / tau
    with jax.enable_x64(True):
        got = jax.jit(bf.rightmost_root)(jnp.full((1, 1), -a), jnp.full((1, 1), -b), tau)
    assert abs(complex(got) - want) < 1e-10 * (1 + abs(want))


def test_rightmost_root_vmap_and_system():
    bs = np.array([0.3, 1.0, 2.5])
    tau = 1.5
    with jax.enable_x64(True):
        got = jax.jit(jax.vmap(lambda b: bf.rightmost_root(jnp.zeros((1, 1)),
                                                           -b * jnp.ones((1, 1)), tau)))(bs)
        # A decoupled 2x2 system has the rightmost root of its two scalar equations.
        J1 = jnp.diag(jnp.array([-0.3, -2.5]))
        two = jax.jit(bf.rightmost_root)(jnp.zeros((2, 2)), J1, tau)
    want = lambertw(-bs * tau, 0) / tau
    np.testing.assert_allclose(np.asarray(got), want, atol=1e-10)
    assert abs(complex(two) - want.real.max() - 1j * abs(want[np.argmax(want.real)].imag)) < 1e-9


def test_characteristic_holomorphic_grad():
    # d/dlambda det(lambda - a - b e^{-lambda tau}) = 1 + b tau e^{-lambda tau}.
    a, b, tau, z = -0.4, -1.2, 2.0, 0.3 + 0.7j
    with jax.enable_x64(True):
        d = jax.jit(jax.grad(lambda l: bf.characteristic(l, jnp.full((1, 1), a),
                                                         jnp.full((1, 1), b), tau),
                             holomorphic=True))(jnp.complex128(z))
    assert abs(complex(d) - (1 + b * tau * np.exp(-z * tau))) < 1e-12


def test_continue_curve_circle():
    # Upper half of the unit circle, from one bound (y = 0) to the other.
    F = lambda u: jnp.atleast_1d(u[0] ** 2 + u[1] ** 2 - 1.0)  # noqa: E731
    curve = bf.continue_curve(F, np.array([0.3, 0.9]), [-2.0, 0.0], [2.0, 2.0], max_step=0.1)
    pts = curve.points
    np.testing.assert_allclose(np.hypot(pts[:, 0], pts[:, 1]), 1.0, atol=1e-12)
    assert curve.ends == ("bound", "bound")
    np.testing.assert_allclose(sorted([pts[0, 0], pts[-1, 0]]), [-1.0, 1.0], atol=1e-12)
    np.testing.assert_allclose([pts[0, 1], pts[-1, 1]], 0.0, atol=1e-14)
    angle = np.unwrap(np.arctan2(pts[:, 1], pts[:, 0]))
    assert np.all(np.diff(angle) > 0) or np.all(np.diff(angle) < 0)  # in order along the curve


def test_hopf_system_generic_scalar_dde():
    # x' = -b x(t - tau) loses stability at b tau = pi/2 with omega = pi / (2 tau).
    def char_fn(lam, q):
        b, tau = q[0], q[1]
        return bf.characteristic(lam, jnp.zeros((1, 1)), -b * jnp.ones((1, 1)), tau)

    curve = bf.continue_curve(bf.hopf_system(char_fn), np.array([1.5, 1.0, 1.6]),
                              [0.5, 0.5, 0.0], [3.0, 3.0, 10.0], fix=1)
    b, tau, om = curve.points.T
    np.testing.assert_allclose(b * tau, np.pi / 2, rtol=1e-12)
    np.testing.assert_allclose(om, np.pi / (2 * tau), rtol=1e-12)
    assert curve.ends == ("bound", "bound")
    np.testing.assert_allclose([b.max(), tau.max()], [3.0, 3.0], rtol=1e-12)


def test_hopf_curve_bad_input():
    with pytest.raises(jt.ParameterError, match="tau_A_range"):
        bf.lone_cell_hopf_curve(FIG2A, tau_A_range=(1e4, 10.0))
    with pytest.raises(jt.ParameterError, match="tau_B_range"):
        bf.lone_cell_hopf_curve(FIG2A, tau_B_range=(-1.0, 10.0))
    with pytest.raises(jt.ParameterError, match="no Hopf point"):
        bf.lone_cell_hopf_curve(FIG2A, tau_B_range=(1.0, 5.0))


def test_tissue_stability_bad_input():
    with pytest.raises(jt.ParameterError, match="B_T"):
        bf.tissue_stability(jt.preset("fig3"), [0.1, -1.0], np.array([0.0]))


def test_continue_curve_stop_reasons_and_bad_start():
    F = lambda u: jnp.atleast_1d(u[0] ** 2 + u[1] ** 2 - 1.0)  # noqa: E731
    curve = bf.continue_curve(F, np.array([0.0, 1.0]), [-2.0, -2.0], [2.0, 2.0], max_points=4)
    assert curve.ends == ("max_points", "max_points") and curve.points.shape == (7, 2)
    with pytest.raises(jt.ParameterError, match="outside the box"):
        bf.continue_curve(F, np.array([0.0, 1.0]), [-2.0, -2.0], [2.0, 0.5])
