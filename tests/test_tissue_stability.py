"""Linear stability of the coupled tissue (Eqs. 10-11 with T): docs/model.md section 8.

Independent checks: the per-mode reduction against the full tissue Jacobian on a small lattice
(autodiff of the whole right-hand side, no mode decomposition), the slow-mode asymptote
lambda ~ -B_T (1 - h'(x*) / (B + p)) for small B_T, and the section-8 numbers.
"""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxtissue as jt
from jaxtissue import bifurcation as bf

FIG3 = jt.preset("fig3")
B_T_VALUES = np.array([1e-4, 1e-3, 1e-2, 1e-1, 1.0])


def test_section8_uniform_state_and_every_mode_stable():
    # Mode values mu of any lattice with L_ij = 1 and <= 6 neighbours lie in [0, 12]
    # (Gershgorin), so a grid over [0, 12] covers every spatial mode of every such tissue.
    table = bf.tissue_stability(FIG3, B_T_VALUES, np.linspace(0.0, 12.0, 25))
    roots = table.roots
    # Uniform steady state: x* ~ 90.7, independent of B_T (the theta balance B_T theta = h(x)).
    np.testing.assert_allclose(table.x_star, 90.67, atol=0.01)
    A, B, K, s = FIG3.A, FIG3.B, FIG3.K, FIG3.sigma
    x = table.x_star[0]
    h = FIG3.N * FIG3.A_T * s * x / (1 + s * x)
    assert abs(A / (1 + K * x**2) + h - B * x) < 1e-9 * B * x
    np.testing.assert_allclose(table.theta_star * B_T_VALUES, h, rtol=1e-12)
    summary = bf.steady_state_summary(FIG3)
    assert abs(summary["p_over_B"] - 0.0133) < 5e-4
    # Every mode stable at every B_T; the slowest decay rate scales with B_T.
    assert np.all(roots.real < 0) and np.all(table.max_real < 0)
    pp = 2 * A * K * x / (1 + K * x**2) ** 2
    hp = FIG3.N * FIG3.A_T * s / (1 + s * x) ** 2
    slow = -B_T_VALUES[0] * (1 - hp / (B + pp))
    assert abs(roots[0, 0].real / slow - 1) < 1e-3 and abs(roots[0, 0].imag) < 1e-9
    # The lone cell (no T) at the same A, B, tau oscillates.
    assert np.all(table.lone_root.real > 0.01) and np.all(np.abs(table.lone_root.imag) > 0.3)


def _full_jacobians(params, nbrs):
    """J0, J1 of the whole tissue right-hand side (2C unknowns), by autodiff, no modes."""
    idx, w = jnp.asarray(nbrs.idx), jnp.asarray(nbrs.weight)

    def rhs(y, y_tau):
        coupling = params.alpha * jnp.sum(w * (y[1][idx] - y[1][:, None]), axis=1)
        return jax.vmap(lambda a, b, c: bf._cell_rhs(params, a, b, c), in_axes=(1, 1, 0),
                        out_axes=1)(y, y_tau, coupling)

    y0 = jnp.stack(jt.steady_state(params))
    c = idx.shape[0]
    ys = jnp.broadcast_to(y0[:, None], (2, c))
    flat = lambda f: f.reshape(2 * c, 2 * c)  # noqa: E731
    return (flat(jax.jacfwd(rhs, 0)(ys, ys)), flat(jax.jacfwd(rhs, 1)(ys, ys)))


@pytest.mark.parametrize("B_T", [0.05])
def test_modes_match_full_tissue_jacobian(B_T):
    nbrs = jt.hex_neighbours(rows=2, cols=3)
    # Make the neighbour sum strong enough to matter: alpha * mu comparable to B_T.
    p = FIG3.replace(B_T=B_T, alpha=0.5)
    with jax.enable_x64(True):
        J0, J1 = jax.jit(lambda: _full_jacobians(p, nbrs))()
        full = complex(jax.jit(bf.rightmost_root)(J0, J1, p.tau))
        modes = np.asarray(jax.jit(lambda m: bf.mode_rightmost_roots(p, m))(
            jnp.asarray(bf.laplacian_modes(nbrs))))
    best = modes[np.argmax(modes.real)]
    # Newton on the full determinant meets a cluster of nearly equal mode roots: 1e-7.
    assert abs(full - complex(best.real, np.sign(full.imag) * abs(best.imag))) < 1e-7
    # Spectrum of the neighbour Laplacian used for the modes is that of neighbours.laplacian.
    mu = np.sort(-np.linalg.eigvalsh(jt.neighbours.laplacian(nbrs)))
    assert set(np.round(mu, 9).clip(0)) == set(bf.laplacian_modes(nbrs))


@pytest.mark.slow
def test_section8_full_stripe():
    table = bf.tissue_stability(FIG3, np.geomspace(1e-4, 1.0, 5), jt.hex_neighbours())
    assert table.roots.shape[1] > 500 and np.all(table.max_real < 0)
    assert np.all(table.lone_root.real > 0)
