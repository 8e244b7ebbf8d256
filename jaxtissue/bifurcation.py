"""Bifurcation analysis: pseudo-arclength continuation, characteristic roots of delay equations,
the single-cell Hopf neutral curve (Fig. 2a) and the linear stability of the coupled tissue.

Everything that is a derivative comes from JAX autodiff: the continuation's Jacobian is
``jax.jacfwd`` of the defining function, and the linearisation of Eqs. 10-11 about a steady state
is ``jax.jacfwd`` of their right-hand side. Nothing is hand-derived, so the same code serves other
models: :func:`continue_curve` takes any ``F: R^{n+1} -> R^n``, :func:`hopf_system` any
characteristic function, :func:`rightmost_root` any linear system with one constant delay.

Continuation and root finding run in float64 (``jax.enable_x64`` is entered here, never set
globally): the neutral curve is checked against its closed form to 1e-8 relative.

Conventions (docs/model.md sections 3-4, 8): a linear DDE ``y'(t) = J0 y(t) + J1 y(t - tau)`` has the
characteristic function ``Delta(lambda) = det(lambda I - J0 - J1 exp(-lambda tau))``; for the lone
cell ``J0 = -B/g``, ``J1 = -p/g``, i.e. the roots of ``g lambda = -B - p exp(-lambda tau)``.
"""

from __future__ import annotations

from functools import partial
from collections.abc import Callable, Sequence
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, ArrayLike, Complex, Float, Inexact

from . import kinetics
from .errors import ParameterError
from .neighbours import Neighbours, laplacian
from .params import KineticParams, as_float64
from .validation import check_nonnegative, check_positive

# Most points a continuation traces in each direction from its start.
MAX_POINTS = 2000
# Chebyshev nodes of the generator's discretisation: roots with |lambda| tau < N_NODES are resolved.
N_NODES = 32
# tau*A samples of the rightmost-root table that finds the Hopf curve's start.
_START_SAMPLES = 64

# ---------------------------------------------------------------------------------------------
# Generic pseudo-arclength continuation
# ---------------------------------------------------------------------------------------------


class Curve(NamedTuple):
    """A continued solution curve of ``F(u) = 0``.

    Attributes:
        points: (P, n+1) points on the curve, ordered from one end to the other.
        ends: why the first and the last point ended the curve: ``"bound"`` (landed exactly on
            a bound of the box), ``"max_points"`` or ``"min_step"`` (step control gave up).
    """

    points: np.ndarray
    ends: tuple[str, str]


class _Corrector(NamedTuple):
    """Host-side Newton corrector around one jitted ``u -> (F(u), jacfwd(F)(u))``."""

    f_and_jac: Callable
    tol: float
    max_iter: int

    def solve(self, v, c, d):
        """Newton on the bordered system ``[F(v); c . v - d] = 0``.

        The last row is the pseudo-arclength condition (c = tangent, d = c . u + h) or a bound
        (c = unit vector, d = the bound). Returns (v, converged, iterations, jacobian at v).
        """
        for it in range(1, self.max_iter + 1):
            f, jac = (np.asarray(a) for a in self.f_and_jac(v))
            dv = np.linalg.solve(np.vstack([jac, c]), -np.append(f, c @ v - d))
            v = v + dv
            if not np.all(np.isfinite(v)):
                break
            if np.linalg.norm(dv) <= self.tol * (1.0 + np.linalg.norm(v)):
                f, jac = (np.asarray(a) for a in self.f_and_jac(v))
                return v, bool(np.linalg.norm(f) <= np.sqrt(self.tol)), it, jac
        return v, False, self.max_iter, None


def _tangent(jac: np.ndarray, t_prev: np.ndarray) -> np.ndarray:
    """Unit null vector of the n x (n+1) Jacobian, oriented along ``t_prev``."""
    t = np.linalg.solve(np.vstack([jac, t_prev]), np.eye(jac.shape[1])[-1])
    return t / np.linalg.norm(t)


def continue_curve(F: Callable[[Float[Array, " n1"]], Float[Array, " n"]],
                   u0: Float[ArrayLike, " n1"] | Sequence[float],
                   lower: Float[ArrayLike, " n1"] | Sequence[float],
                   upper: Float[ArrayLike, " n1"] | Sequence[float], *, fix: int | None = None, step: float = 0.02,
                   min_step: float = 1e-7, max_step: float = 0.1, max_points: int = MAX_POINTS,
                   tol: float = 1e-12, max_iter: int = 12) -> Curve:
    """Pseudo-arclength continuation of the curve ``F(u) = 0`` through ``u0``, inside a box.

    Predictor: a step ``h`` along the unit tangent (the null vector of ``jacfwd(F)``); corrector:
    Newton on ``F(v) = 0`` plus ``t . (v - u) = h``. The step grows by 1.5 after a corrector that
    needed <= 3 iterations and halves after a failure or a tangent turning by more than ~25
    degrees (which guards against jumping between branches). The curve is traced in both
    directions from ``u0`` until it leaves the box ``lower <= u <= upper``; its last point is
    then put exactly on the bound it crossed. Runs in float64. The loop is on the host (it is
    sequential and adaptive); F and its Jacobian are one jitted function, compiled once.

    Args:
        F: the defining function R^{n+1} -> R^n (traceable by JAX).
        u0: (n+1,) a point near the curve.
        lower, upper: (n+1,) the box; use +-inf for unbounded components.
        fix: if given, the start is corrected with ``u[fix]`` held at ``u0[fix]``; otherwise u0
            is projected onto the curve orthogonally to the tangent.
        step, min_step, max_step: initial, smallest and largest arclength step in u's units.
        max_points: most points per direction.
        tol: Newton tolerance on the step, relative to |u|.

    Returns:
        A :class:`Curve` whose points run from one end to the other.
    """
    with jax.enable_x64(True):
        def f_and_jac(v):
            f = jnp.asarray(F(v), dtype=jnp.float64)
            return f, jax.jacfwd(lambda w: jnp.asarray(F(w), dtype=jnp.float64))(v)

        newton = _Corrector(jax.jit(f_and_jac), tol, max_iter)
        u0 = np.asarray(u0, dtype=float)
        lo = np.asarray(lower, dtype=float)
        hi = np.asarray(upper, dtype=float)
        # A first tangent from the SVD: the right singular vector of the null space.
        t0 = np.linalg.svd(np.asarray(newton.f_and_jac(u0)[1]))[2][-1]
        if fix is None:
            c, d = t0, t0 @ u0
        else:
            c = np.eye(u0.shape[0])[fix]
            d = u0[fix]
        start, ok, _, jac = newton.solve(u0, c, d)
        if not ok:
            raise ParameterError(f"continuation start u0={u0.tolist()} does not converge onto "
                                 "the curve F(u) = 0")
        if np.any(start < lo) or np.any(start > hi):
            raise ParameterError(f"continuation start {start.tolist()} lies outside the box "
                                 f"lower={lo.tolist()}, upper={hi.tolist()}")
        t_start = _tangent(jac, t0)
        (back, end_a), (fwd, end_b) = (
            _trace(newton, start, sign * t_start, lo, hi, step, min_step, max_step, max_points)
            for sign in (-1.0, 1.0))
        points = np.concatenate([np.asarray(back[::-1]), np.asarray(fwd[1:])], axis=0)
        return Curve(points, (end_a, end_b))


def _trace(newton: _Corrector, u, t, lo, hi, h, min_step, max_step, max_points):
    """One direction of :func:`continue_curve`; returns (points list, how it ended)."""
    pts = [u]
    while len(pts) < max_points:
        v, ok, it, jac = newton.solve(u + h * t, t, t @ u + h)
        if ok:
            t_new = _tangent(jac, t)
            ok = float(t_new @ t) > 0.9
        if not ok:
            h *= 0.5
            if h < min_step:
                return pts, "min_step"
            continue
        outside = np.flatnonzero((v < lo) | (v > hi))
        if outside.size:
            # Land on the bound that the chord u -> v crosses first.
            frac, i, bound = min(
                ((b - u[i]) / (v[i] - u[i]), i, b)
                for i, b in ((i, lo[i] if v[i] < lo[i] else hi[i]) for i in outside))
            w, ok, _, _ = newton.solve(u + frac * (v - u), np.eye(u.shape[0])[i], bound)
            if not ok:
                h *= 0.5
                if h < min_step:
                    return pts, "min_step"
                continue
            pts.append(w)
            return pts, "bound"
        pts.append(v)
        u, t = v, t_new
        if it <= 3:
            h = min(h * 1.5, max_step)
    return pts, "max_points"


# ---------------------------------------------------------------------------------------------
# Characteristic functions and roots of linear DDEs with one delay
# ---------------------------------------------------------------------------------------------


def characteristic(lam: Complex[Array, ""], J0: Inexact[Array, "m m"], J1: Inexact[Array, "m m"],
                   tau: Float[ArrayLike, ""]) -> Complex[Array, ""]:
    """``det(lambda I - J0 - J1 exp(-lambda tau))`` of ``y' = J0 y(t) + J1 y(t - tau)``."""
    m = J0.shape[0]
    return jnp.linalg.det(lam * jnp.eye(m) - J0 - J1 * jnp.exp(-lam * tau))


def _cheb(n: int) -> tuple[np.ndarray, np.ndarray]:
    """Chebyshev points cos(j pi / n), j = 0..n, on [-1, 1] and their differentiation matrix."""
    x = np.cos(np.pi * np.arange(n + 1) / n)
    c = np.ones(n + 1)
    c[0] = c[-1] = 2.0
    c *= (-1.0) ** np.arange(n + 1)
    dx = x[:, None] - x[None, :] + np.eye(n + 1)
    d = (c[:, None] / c[None, :]) / dx
    d -= np.diag(d.sum(axis=1))
    return x, d


def generator_matrix(J0: Float[Array, "m m"], J1: Float[Array, "m m"], tau: Float[ArrayLike, ""],
                     n_nodes: int = N_NODES) -> Float[Array, "mM mM"]:
    """Pseudospectral discretisation of the DDE's infinitesimal generator (Breda, Maset &
    Vermiglio, SIAM J. Sci. Comput. 27 (2005) 482).

    The state is the history on ``[-tau, 0]`` at ``n_nodes + 1`` Chebyshev points
    ``theta_j = tau (cos(j pi / n) - 1) / 2`` (``theta_0 = 0``, ``theta_n = -tau``); rows j >= 1
    differentiate it, row 0 is the DDE itself. Its eigenvalues converge spectrally to the
    characteristic roots of smallest modulus, which include the rightmost ones.
    """
    m = J0.shape[0]
    _, d = _cheb(n_nodes)
    dmat = jnp.kron(jnp.asarray(d[1:]) * (2.0 / tau), jnp.eye(m))
    first = jnp.zeros((m, m * (n_nodes + 1)), dtype=dmat.dtype)
    first = first.at[:, :m].set(J0).at[:, -m:].add(J1)
    return jnp.concatenate([first, dmat], axis=0)


def rightmost_root(J0: Float[Array, "m m"], J1: Float[Array, "m m"], tau: Float[ArrayLike, ""],
                   n_nodes: int = N_NODES, n_candidates: int = 6,
                   newton_steps: int = 8) -> Complex[Array, ""]:
    """The characteristic root of ``y' = J0 y + J1 y(t - tau)`` with the largest real part.

    Candidates are the ``n_candidates`` rightmost eigenvalues of :func:`generator_matrix`
    restricted to ``|lambda| tau < n_nodes`` (beyond that the discretisation is not resolved),
    each refined by Newton on :func:`characteristic` (derivative by autodiff). The refined root
    with the largest real part is returned; ``newton_steps=0`` returns the rightmost resolved
    eigenvalue itself (cheaper to compile, spectrally accurate for roots with |lambda| tau small
    against n_nodes). A root with |lambda| tau >= n_nodes is not seen: raise n_nodes for
    strongly unstable, fast oscillations. Runs under jit and vmap (CPU: ``eig`` is a LAPACK
    call). Use float64 inputs (``jax.enable_x64``) for tight roots.
    """
    lam = jnp.linalg.eigvals(generator_matrix(J0, J1, tau, n_nodes))
    resolved = jnp.abs(lam) * tau < n_nodes
    score = jnp.where(resolved, lam.real, -jnp.inf)
    if newton_steps == 0:
        return lam[jnp.argmax(score)]
    cand = lam[jnp.argsort(-score)[:n_candidates]]
    delta = lambda z: characteristic(z, J0.astype(z.dtype), J1.astype(z.dtype), tau)  # noqa: E731
    d_delta = jax.grad(delta, holomorphic=True)

    def refine(z):
        def step(_, z):
            return z - delta(z) / d_delta(z)

        z_new = jax.lax.fori_loop(0, newton_steps, step, z)
        # Keep the eigenvalue if Newton wandered off (a spurious or badly resolved candidate).
        good = jnp.isfinite(z_new) & (jnp.abs(z_new - z) < 0.1 * (1.0 + jnp.abs(z)))
        return jnp.where(good, z_new, z)

    roots = jax.vmap(refine)(cand)
    return roots[jnp.argmax(roots.real)]


def hopf_system(char_fn: Callable[[Complex[Array, ""], Float[Array, " q"]], Complex[Array, ""]]
                ) -> Callable[[Float[Array, " q1"]], Float[Array, " 2"]]:
    """The Hopf conditions ``Re, Im Delta(i omega; q) = 0`` as a map ``u = (q, omega) -> R^2``.

    ``char_fn(lambda, q)`` is the characteristic function at the parameters q (two of them for a
    curve: ``u`` has q's entries then omega). The result goes to :func:`continue_curve`.
    """

    def F(u):
        d = char_fn(1j * u[-1], u[:-1])
        return jnp.stack([d.real, d.imag])

    return F


# ---------------------------------------------------------------------------------------------
# The model: right-hand side of Eqs. 10-11 for one cell and its linearisation
# ---------------------------------------------------------------------------------------------


def _cell_rhs(params: KineticParams, y, y_tau, coupling):
    """Eqs. 10-11 of one cell as a stacked vector y = (x, theta), for autodiff Jacobians."""
    return jnp.stack(kinetics.cell_kinetics(params, (y[0], y[1]), (y_tau[0], y_tau[1]), coupling))


def _lone_cell_rhs(params: KineticParams, y, y_tau):
    """Eq. 10 of a lone cell (theta = 0): y = (x,)."""
    return kinetics.cell_rhs(None, y, y_tau, params)


def linearise(params: KineticParams, lone: bool = False
              ) -> tuple[Float[Array, "m m"], Float[Array, "m m"], Float[Array, "m m"]]:
    """Jacobians of Eqs. 10-11 at the uniform steady state, by autodiff of the right-hand side.

    Returns (J0, J1, Jc): derivatives of dy/dt with respect to y(t), y(t - tau) and the coupling
    sum, times the unit vector of theta (so Jc is 2x2): a spatial mode with Laplacian
    eigenvalue ``-mu`` has the matrices ``J0 - alpha mu Jc`` and ``J1`` (the coupling is
    ``alpha sum_j L_ij (theta_j - theta_i)``). For ``lone=True`` the matrices
    are the 1x1 ones of the x equation alone (theta = 0) and Jc is zero.
    """
    y = jnp.stack(kinetics.steady_state(params, lone))
    if lone:
        f = lambda a, b: _lone_cell_rhs(params, a, b)  # noqa: E731
        y1 = y[:1]
        return jax.jacfwd(f, 0)(y1, y1), jax.jacfwd(f, 1)(y1, y1), jnp.zeros((1, 1), y.dtype)
    zero = jnp.zeros((), y.dtype)
    f = lambda a, b, s: _cell_rhs(params, a, b, s)  # noqa: E731
    jc = jax.jacfwd(f, 2)(y, y, zero)
    return jax.jacfwd(f, 0)(y, y, zero), jax.jacfwd(f, 1)(y, y, zero), jnp.outer(jc, jnp.eye(2)[1])


# ---------------------------------------------------------------------------------------------
# The lone cell: characteristic function, rightmost root, neutral curve (Fig. 2a)
# ---------------------------------------------------------------------------------------------


def lone_cell_characteristic(lam: Complex[Array, ""], params: KineticParams) -> Complex[Array, ""]:
    """Characteristic function of the lone cell (theta = 0) linearised about x*.

    Equals ``(g lambda + B + p exp(-lambda tau)) / g`` of docs/model.md section 4; computed from the
    right-hand side by autodiff.
    """
    J0, J1, _ = linearise(params, lone=True)
    return characteristic(lam, J0, J1, params.tau)


def lone_cell_rightmost_root(params: KineticParams, n_nodes: int = N_NODES,
                             newton_steps: int = 8) -> Complex[Array, ""]:
    """Rightmost characteristic root of the lone cell (theta = 0): Re > 0 means it oscillates
    (a Hopf-born limit cycle; Im is the angular frequency at onset). Works under jit and vmap;
    call inside ``jax.enable_x64(True)`` for float64."""
    J0, J1, _ = linearise(params, lone=True)
    return rightmost_root(J0, J1, params.tau, n_nodes, newton_steps=newton_steps)


def _at_tau_ab(params: KineticParams, log_ta, log_tb) -> KineticParams:
    """Parameters with tau*A = exp(log_ta), tau*B = exp(log_tb), tau unchanged."""
    return params.replace(A=jnp.exp(log_ta) / params.tau, B=jnp.exp(log_tb) / params.tau)


def lone_cell_neutral_curve(params: KineticParams, x_star: Float[ArrayLike, " P"]
                            ) -> tuple[Float[Array, " P"], Float[Array, " P"], Float[Array, " P"]]:
    """Closed form of the lone cell's neutral curve, parametrised by the steady state x*.

    From ``g i W = -b - P e^{-i W}`` (lambda = i omega, W = omega tau, b = tau B, P = tau p) with
    ``B x (1 + K x^2) = A``: ``P / b = r = 2 K x^2 / (1 + K x^2)``, so ``cos W = -1/r`` with W in
    (pi/2, pi) (the first crossing; r in (1, 2) needs x* > 1/sqrt(K)), ``P = g W / sin W``,
    ``tau B = g W / (r sin W)``, ``tau A = tau B x (1 + K x^2)``, g = 1 + 4 c x.

    Returns (tau_A, tau_B, omega) with omega = W / params.tau.
    """
    x = jnp.asarray(x_star)
    K = params.K
    r = 2.0 * K * x**2 / (1.0 + K * x**2)
    W = jnp.arccos(-1.0 / r)
    g = 1.0 + 4.0 * params.c * x
    tau_b = g * W / (r * jnp.sin(W))
    return tau_b * x * (1.0 + K * x**2), tau_b, W / params.tau


class HopfCurve(NamedTuple):
    """The lone cell's neutral curve in the (tau*A, tau*B) plane.

    Attributes:
        tau_A, tau_B: (P,) the curve, from one end of the U to the other.
        omega: (P,) angular frequency at onset, at the parameters' tau (omega*tau is the
            tau-independent invariant).
        ends: how each end stopped (see :class:`Curve`).
    """

    tau_A: np.ndarray
    tau_B: np.ndarray
    omega: np.ndarray
    ends: tuple[str, str]


def lone_cell_hopf_curve(params: KineticParams, tau_A_range: tuple[float, float] = (10.0, 1e5),
                         tau_B_range: tuple[float, float] = (1.0, 100.0),
                         step: float = 0.05, max_step: float = 0.1) -> HopfCurve:
    """Continue the lone cell's Hopf curve (docs/model.md section 4) across a box of (tau A, tau B).

    The unknowns are ``(ln tau A, ln tau B, omega)``: tau*A spans decades along the U, and
    arclength in the logarithms spaces the points evenly on the log-scaled plot. Only eps,
    delta, the prefactor option and tau of ``params`` matter (A and B are the curve's
    coordinates; the curve in (tau A, tau B) does not depend on tau, omega scales as 1/tau).
    The start is found without the closed form: the rightmost root is tabulated along tau*A
    at one tau*B, and its first change to Re > 0 is corrected onto the curve.

    Raises ParameterError if the box contains no Hopf point.
    """
    for name, (a, b) in (("tau_A_range", tau_A_range), ("tau_B_range", tau_B_range)):
        check_positive(name, np.asarray([a, b]))
        if not a < b:
            raise ParameterError(f"{name} must be increasing, got {(a, b)!r}")
    with jax.enable_x64(True):
        p = as_float64(params)

        def char_fn(lam, q):
            return lone_cell_characteristic(lam, _at_tau_ab(p, q[0], q[1]))

        lo = np.log([tau_A_range[0], tau_B_range[0]])
        hi = np.log([tau_A_range[1], tau_B_range[1]])
        u0 = _hopf_start(p, lo, hi)
        curve = continue_curve(hopf_system(char_fn), u0, np.r_[lo, 0.0], np.r_[hi, np.inf],
                               fix=1, step=step, max_step=max_step)
    pts = curve.points
    ends = curve.ends
    if pts[0, 0] > pts[-1, 0]:  # read the U from its left arm to its right one
        pts, ends = pts[::-1], ends[::-1]
    return HopfCurve(np.exp(pts[:, 0]), np.exp(pts[:, 1]), pts[:, 2], ends)


def hopf_curve_memory() -> float:
    """Bytes that :func:`lone_cell_hopf_curve` holds at most, for the check before a run.

    The continuation keeps up to ``MAX_POINTS`` points per direction, each a float64 array of 3
    (~140 bytes with its numpy header), and a caller's table of them (4 Python floats per point,
    ~32 bytes each); the start tabulates ``_START_SAMPLES`` generator matrices of side
    ``N_NODES + 1``, whose complex eigen-decomposition needs about four such matrices each.
    """
    points = 2 * MAX_POINTS * (140 + 4 * 32)
    start = _START_SAMPLES * 4 * 16 * (N_NODES + 1) ** 2
    return float(points + start)


def _hopf_start(p: KineticParams, lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    """(ln tau A, ln tau B, omega) near the first stable -> oscillatory change along tau A.

    Rows of constant tau*B are tried from the middle of the box outwards.
    """
    log_ta = jnp.linspace(lo[0], hi[0], _START_SAMPLES)
    root_at = jax.jit(jax.vmap(lambda a, b: lone_cell_rightmost_root(_at_tau_ab(p, a, b),
                                                                     newton_steps=0),
                               in_axes=(0, None)))
    rows = np.linspace(lo[1], hi[1], 9)
    for log_tb in rows[np.argsort(np.abs(rows - rows.mean()), kind="stable")]:
        roots = np.asarray(root_at(log_ta, log_tb))
        up = np.flatnonzero((roots.real[:-1] < 0) & (roots.real[1:] >= 0))
        if up.size:
            i = up[0]
            # Linear interpolation of Re(root) to zero, frequency from the oscillatory side.
            s = roots.real[i] / (roots.real[i] - roots.real[i + 1])
            a = float(log_ta[i] + s * (log_ta[i + 1] - log_ta[i]))
            return np.array([a, log_tb, abs(roots.imag[i + 1])])
    box = np.exp(np.stack([lo, hi], axis=1))
    raise ParameterError(
        f"no Hopf point of the lone cell for eps={float(p.eps)!r}, delta={float(p.delta)!r}, "
        f"prefactor={p.prefactor!r} in the box tau*A in [{box[0, 0]:g}, {box[0, 1]:g}], "
        f"tau*B in [{box[1, 0]:g}, {box[1, 1]:g}]")


# ---------------------------------------------------------------------------------------------
# The coupled tissue: stability of the uniform state, mode by mode (docs/model.md section 8)
# ---------------------------------------------------------------------------------------------


def mode_rightmost_roots(params: KineticParams, mu: Float[ArrayLike, " k"],
                         n_nodes: int = N_NODES) -> Complex[Array, " k"]:
    """Rightmost characteristic root of each spatial mode of the uniform tissue state.

    The Jacobian of Eqs. 10-11 on a tissue is ``I (x) J0 + M (x) alpha Jc`` with M the weighted
    neighbour Laplacian (theta couples only through theta), so each eigenvector of M with
    eigenvalue ``-mu`` (mu >= 0) gives the 2x2 system ``J0 - alpha mu Jc``, ``J1``. ``mu = 0`` is
    the uniform mode. Works under jit and vmap.
    """
    J0, J1, Jc = linearise(params)
    mu = jnp.asarray(mu)
    return jax.vmap(lambda m: rightmost_root(J0 - params.alpha * m * Jc, J1, params.tau,
                                             n_nodes))(mu)


def laplacian_modes(nbrs: Neighbours, decimals: int = 9) -> np.ndarray:
    """The distinct values mu_k >= 0 (eigenvalues -mu_k of :func:`jaxtissue.neighbours.laplacian`), ascending.

    Eigenvalues equal to ``decimals`` places are merged: degenerate modes have the same roots.
    """
    mu = -np.linalg.eigvalsh(laplacian(nbrs))
    return np.unique(np.round(np.clip(mu, 0.0, None), decimals))


class TissueStability(NamedTuple):
    """Rightmost roots of the tissue's uniform steady state, per B_T value and spatial mode.

    Attributes:
        B_T: (n,) the B_T values.
        mu: (k,) the distinct Laplacian mode values (0 = uniform mode).
        x_star, theta_star: (n,) the uniform steady state at each B_T.
        roots: (n, k) complex, rightmost root of each mode.
        lone_root: (n,) complex, rightmost root of the lone cell (theta = 0) at the same A, B, tau.
    """

    B_T: np.ndarray
    mu: np.ndarray
    x_star: np.ndarray
    theta_star: np.ndarray
    roots: np.ndarray
    lone_root: np.ndarray

    @property
    def max_real(self) -> np.ndarray:
        """(n,) the largest real part over all modes: < 0 means the uniform state is stable."""
        return self.roots.real.max(axis=1)


def tissue_stability(params: KineticParams, B_T: Float[ArrayLike, " n"] | Sequence[float],
                     modes: Neighbours | Float[ArrayLike, " k"] | Sequence[float],
                     n_nodes: int = N_NODES) -> TissueStability:
    """Tabulate the stability of the uniform tissue state against B_T, mode by mode (float64).

    Args:
        params: the kinetic parameters (their B_T is replaced by each value of ``B_T``).
        B_T: (n,) positive conversion rates of T into X.
        modes: the tissue's neighbour table (weights L_ij), e.g. ``hex_neighbours()``, whose
            distinct Laplacian modes are used; or the mode values mu >= 0 themselves.
    """
    b_t = np.atleast_1d(np.asarray(B_T, dtype=float))
    check_positive("B_T", b_t)
    if isinstance(modes, Neighbours):
        mu = laplacian_modes(modes)
    else:
        mu = np.atleast_1d(np.asarray(modes, dtype=float))
        check_nonnegative("mu", mu)
    with jax.enable_x64(True):
        p = as_float64(params)

        @jax.jit
        @jax.vmap
        def one(bt):
            q = p.replace(B_T=bt)
            y = kinetics.steady_state(q)
            return y, mode_rightmost_roots(q, mu, n_nodes), lone_cell_rightmost_root(q, n_nodes)

        y, roots, lone = one(jnp.asarray(b_t))
    return TissueStability(b_t, mu, np.asarray(y.x), np.asarray(y.theta), np.asarray(roots),
                           np.asarray(lone))


def steady_state_summary(params: KineticParams, lone: bool = False) -> dict[str, float]:
    """x*, theta*, p/B and g at the uniform steady state (docs/model.md sections 4 and 8).

    ``p = 2 A K x* / (1 + K x*^2)^2`` is the gain of the delayed feedback; since the x
    equation's numerator vanishes at the steady state, ``J0_xx = -B/g`` and ``J1_xx = -p/g``.
    """
    with jax.enable_x64(True):
        x, theta, p_over_b, g = (float(v) for v in _summary(as_float64(params), lone))
    return {"x_star": x, "theta_star": theta, "p_over_B": p_over_b, "g": g}


@partial(jax.jit, static_argnames="lone")
def _summary(p: KineticParams, lone: bool):
    # Jitted: run eagerly, the steady state's bisection took seconds of dispatch per call.
    J0, J1, _ = linearise(p, lone)
    y = kinetics.steady_state(p, lone)
    return y.x, y.theta, J1[0, 0] / J0[0, 0], -p.B / J0[0, 0]


__all__ = [
    "Curve", "HopfCurve", "MAX_POINTS", "N_NODES", "TissueStability", "characteristic",
    "continue_curve", "generator_matrix", "hopf_curve_memory", "hopf_system", "laplacian_modes", "linearise", "lone_cell_characteristic",
    "lone_cell_hopf_curve", "lone_cell_neutral_curve", "lone_cell_rightmost_root",
    "steady_state_summary", "mode_rightmost_roots", "rightmost_root", "tissue_stability",
]
