"""Periodic orbits of one cell and the stability of the synchronous tissue orbit (docs/model.md,
section 11: the master stability function).

The orbit is a fixed point of the one-period map of the project's fixed-step delay solver
(:mod:`jaxtissue.dde`, RK4, ``tau = m dt``). The discretised state is x at the m + 1 grid times
``-tau + k dt`` (k = 0..m) and theta(0); theta's past never enters Eqs. 10-11. The period T is a
continuous unknown: the solver runs a fixed number of steps past T and the state at T is read
off the grid by cubic Lagrange interpolation (error O(dt^4), the order of RK4 itself). The RK4
midpoints of the start's history come from the same cubic interpolant of the m + 1 values.

Newton shooting works on a desingularised form: ``x_k = x* (1 + a v_k)`` with the shape v
normalised to unit root-mean-square and the relative amplitude a an unknown. The residual is
divided by a, so it stays O(1) as the amplitude shrinks; the steady state (a = 0) is then no
solution unless the parameters sit on the Hopf point, and Newton cannot fall onto it, which is
what makes the orbit findable just above Hopf. A phase condition ``dx/dt(0) = 0`` (t = 0 at an
extremum of x) fixes the time origin. Every Jacobian is ``jax.jacfwd`` of the residual.

Floquet multipliers of a spatial mode kappa = alpha mu (mu <= 0, an eigenvalue of the operator
``theta -> sum_j L_ij (theta_j - theta_i)``) are the eigenvalues of the linearised one-period
map of the one-cell equations with ``+ kappa dtheta`` added to the theta equation. The
linearised map integrates the orbit and its tangent together with the same RK4 (the RK4 of the
variational equation is exactly the linearisation of the RK4 step), so at kappa = 0 it is the
Jacobian of the discrete period map. Its dense matrix (side m + 2) comes from ``jax.vmap`` over a
basis; :func:`floquet_multipliers` can also use ARPACK's Arnoldi on the matrix-free product.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, ArrayLike, Float

from . import dde, kinetics
from .bifurcation import continue_curve, laplacian_modes, linearise, rightmost_root
from .errors import ParameterError, SolverError
from .kinetics import tissue_rhs
from .neighbours import Neighbours
from .params import OPTION_FIELDS, KineticParams, as_float64, stable_step_bound
from .validation import check_positive_int

# scipy is imported by the Floquet solver alone: at the top it would add ~0.4 s to
# `import jaxtissue` (which imports this module) and to every command line.

# Default grid: steps of the solver per delay interval (dt = tau / STEPS_PER_DELAY).
STEPS_PER_DELAY = 120
# Delay intervals the guessing simulation runs before its tail is read.
SETTLE_DELAYS = 60


def _lagrange(phi):
    """Cubic Lagrange weights on the nodes -1, 0, 1, 2 at position phi (stacked on axis 0)."""
    return jnp.stack([-phi * (phi - 1) * (phi - 2) / 6, (phi + 1) * (phi - 1) * (phi - 2) / 2,
                      -(phi + 1) * phi * (phi - 2) / 2, (phi + 1) * phi * (phi - 1) / 6])


def _interp(series, pos):
    """``series`` (uniform grid, index = position) at the real positions ``pos`` (cubic)."""
    i = jnp.clip(jnp.floor(pos).astype(jnp.int32), 1, series.shape[0] - 3)
    w = _lagrange(pos - i)
    return sum(w[k] * series[i - 1 + k] for k in range(4))


def _history(nodes, theta0, dt: float, tau: float, extra=()):
    """The history function of the solver: x by cubic interpolation of the m + 1 nodes on
    [-tau, 0], theta constant (only theta(0) matters); ``extra`` pairs ride along likewise."""
    def fn(t):
        pos = (t + tau) / dt
        out = (_interp(nodes, pos), theta0)
        for n, th in extra:
            out = out + (_interp(n, pos), th)
        return out

    return fn


def _orbit_field(t, y, y_delayed, params):
    """Eqs. 10-11 of one cell with no exchange (the synchronous tissue)."""
    del t
    return kinetics.cell_kinetics(params, y, y_delayed, jnp.zeros_like(y[0]))


def _variational_field(t, y, y_delayed, args):
    """The orbit (x, theta) and a perturbation (dx, dtheta) of spatial mode kappa together."""
    del t
    params, kappa = args
    x, th, dx, dth = y

    def f(a, b, c, d):
        return kinetics.cell_kinetics(params, (a, b), (c, d), jnp.zeros_like(a))

    (fx, fth), (dfx, dfth) = jax.jvp(f, (x, th, y_delayed[0], y_delayed[1]),
                                     (dx, dth, y_delayed[2], y_delayed[3]))
    return fx, fth, dfx, dfth + kappa * dth


def _run(field, history, args, n_steps: int, dt: float, tau: float):
    """The solver's values on the grid t = k dt, k = 0..n_steps (each leaf (n_steps + 1,))."""
    sol = dde.solve(field, history, tau, args, t1=n_steps * dt, dt=dt, save_every=dt,
                    method="rk4", throw=False)
    return sol.ys


def _at_period(x_series, theta_series, period, dt: float, m: int, n_steps: int):
    """(x at T - tau + k dt, k = 0..m; theta(T)) from the grid series; NaN where T leaves
    the range the run covers (T/dt must lie in [1, n_steps - 2])."""
    u = period / dt
    ok = (u >= 1.0) & (u <= n_steps - 2)
    x_new = _interp(x_series, u + jnp.arange(m + 1))
    th_new = _interp(theta_series, u)
    return jnp.where(ok, x_new, jnp.nan), jnp.where(ok, th_new, jnp.nan)


def _period_map(params, nodes, theta0, period, dt: float, tau: float, m: int, n_steps: int):
    """One period of the discretised orbit map: (nodes, theta0) -> (nodes at T, theta(T)),
    and the grid series it ran through (x from -tau, theta from 0)."""
    x, th = _run(_orbit_field, _history(nodes, theta0, dt, tau), params, n_steps, dt, tau)
    x_series = jnp.concatenate([nodes[:-1], x])
    return (*_at_period(x_series, th, period, dt, m, n_steps), x_series, th)


def _variational_map(params, kappa, nodes, theta0, period, dnodes, dtheta0, dt: float,
                     tau: float, m: int, n_steps: int):
    """The linearised one-period map of mode kappa applied to (dnodes (m+1,), dtheta0)."""
    hist = _history(nodes, theta0, dt, tau, extra=((dnodes, dtheta0),))
    _, _, dx, dth = _run(_variational_field, hist, (params, kappa), n_steps, dt, tau)
    dx_series = jnp.concatenate([dnodes[:-1], dx])
    return _at_period(dx_series, dth, period, dt, m, n_steps)


class _Setup(NamedTuple):
    """What fixes the shapes of one orbit problem (all static)."""

    m: int
    dt: float
    tau: float
    n_steps: int
    with_theta: bool


def _steady(params, lone: bool):
    y = kinetics.steady_state(params, lone=lone)
    return y.x, y.theta


def _unpack(z, setup: _Setup):
    m = setup.m
    v = z[:m + 1]
    w = z[m + 1] if setup.with_theta else jnp.zeros((), z.dtype)
    return v, w, z[-2] * setup.tau, z[-1]


def _residual(z, params, setup: _Setup, lone: bool):
    """The scaled shooting residual of z = (v (m+1), [w], T/tau, a); zero on the orbit."""
    v, w, period, a = _unpack(z, setup)
    x_star, th_star = _steady(params, lone)
    # An exactly zero amplitude is no orbit; keep the division finite there.
    a_safe = jnp.where(jnp.abs(a) < 1e-300, 1e-300, a)
    nodes = x_star * (1.0 + a * v)
    theta0 = th_star * (1.0 + a * w)
    x_new, th_new, _, _ = _period_map(params, nodes, theta0, period, setup.dt, setup.tau,
                                      setup.m, setup.n_steps)
    rows = [(x_new - nodes) / (x_star * a_safe)]
    if setup.with_theta:
        rows.append(((th_new - theta0) / (th_star * a_safe))[None])
    slope = _orbit_field(None, (nodes[-1], theta0), (nodes[0], theta0), params)[0]
    rows.append((slope * setup.tau / (x_star * a_safe))[None])
    rows.append(jnp.mean(v**2)[None] - 1.0)
    return jnp.concatenate(rows)


class PeriodicOrbit(NamedTuple):
    """A periodic orbit of one cell (the synchronous orbit of the uniform tissue) on the
    solver's grid, float64.

    Attributes:
        period: T, time units.
        dt: the solver's step (tau / m).
        tau: the delay.
        t_grid: (S,) grid times -tau + k dt, covering [-tau, T + 2 dt] at least.
        x_grid, theta_grid: (S,) the orbit there (theta_grid on t < 0 repeats theta(0)).
        x_star, theta_star: the steady state it surrounds.
        amplitude: max - min of x over one period.
        residual: max-norm of the scaled shooting residual at the solution (dimensionless).
        iterations: Newton iterations used.
        lone: True for the lone cell (no T: theta = 0), False for the cell with its T loop.
    """

    period: float
    dt: float
    tau: float
    t_grid: np.ndarray
    x_grid: np.ndarray
    theta_grid: np.ndarray
    x_star: float
    theta_star: float
    amplitude: float
    residual: float
    iterations: int
    lone: bool

    @property
    def m(self) -> int:
        """Steps per delay, tau/dt."""
        return int(round(self.tau / self.dt))

    @property
    def history(self) -> np.ndarray:
        """(m+1,) x at -tau + k dt, k = 0..m: the discretised state (with theta(0))."""
        return self.x_grid[:self.m + 1]

    @property
    def theta0(self) -> float:
        """theta at t = 0."""
        return float(self.theta_grid[self.m])

    @property
    def ts(self) -> np.ndarray:
        """(n,) grid times k dt in [0, T): one period."""
        return self.t_grid[(self.t_grid >= -1e-12) & (self.t_grid < self.period - 1e-12)]

    @property
    def x(self) -> np.ndarray:
        """(n,) x over one period, at :attr:`ts`."""
        return self.at(self.ts)[0]

    @property
    def theta(self) -> np.ndarray:
        """(n,) theta over one period, at :attr:`ts`."""
        return self.at(self.ts)[1]

    def at(self, t) -> tuple[np.ndarray, np.ndarray]:
        """(x, theta) of the periodic orbit at any times t (cubic interpolation of the grid,
        the same interpolant the shooting uses; numpy)."""
        s = np.mod(np.asarray(t, dtype=float), self.period)
        pos = (s + self.tau) / self.dt
        with jax.enable_x64(True):
            x = _interp(jnp.asarray(self.x_grid), jnp.asarray(pos))
            th = _interp(jnp.asarray(self.theta_grid), jnp.asarray(pos))
            return np.asarray(x), np.asarray(th)


def _setup(params: KineticParams, lone: bool, steps_per_delay: int, periods: float) -> _Setup:
    m = check_positive_int("steps_per_delay", steps_per_delay, 4)
    tau = float(params.tau)
    # Whole delay intervals, so that nearby parameters share one compilation.
    n_steps = m * max(2, math.ceil(periods))
    with_theta = (not lone) and float(params.N) * float(params.A_T) > 0
    return _Setup(m, tau / m, tau, n_steps, with_theta)


def _model(params: KineticParams, lone: bool) -> KineticParams:
    # The lone cell makes no T: with N = 0 and theta(0) = 0 theta stays exactly 0.
    return as_float64(params.replace(N=0) if lone else params)


_JITS: dict = {}


def _cached(key, build):
    """One jitted function per problem shape (a module-level cache: compiled once per shape)."""
    if key not in _JITS:
        _JITS[key] = build()
    return _JITS[key]


def _rightmost(params: KineticParams, lone: bool) -> complex:
    """Rightmost characteristic root of the steady state (lone cell, or cell with T loop)."""
    def root(p):
        J0, J1, _ = linearise(p, lone)
        return rightmost_root(J0, J1, p.tau)

    return complex(_cached(("root", lone), lambda: jax.jit(root))(params))


def _steady_host(params: KineticParams, lone: bool) -> tuple[float, float]:
    y = _cached(("steady", lone), lambda: jax.jit(lambda p: _steady(p, lone)))(params)
    return float(y[0]), float(y[1])


def _guess(params: KineticParams, setup: _Setup, lone: bool, settle: int, root: complex):
    """A start for Newton from a simulation of the cell from x = 1.5 x*: its tail's last
    maximum and its period; the linear eigenfunction where the tail shows no oscillation."""
    m, dt, tau = setup.m, setup.dt, setup.tau
    x_star, th_star = _steady_host(params, lone)
    n_run = settle * m
    sim = _cached(("sim", m, dt, tau, n_run), lambda: jax.jit(
        lambda p, y0: _run(_orbit_field, y0, p, n_run, dt, tau)))
    x, _ = (np.asarray(a) for a in sim(params, (jnp.asarray(1.5 * x_star),
                                                jnp.asarray(th_star))))
    t = np.arange(n_run + 1) * dt
    tail = t >= 0.6 * t[-1]
    centred = x[tail] - x[tail].mean()
    up = np.flatnonzero((centred[:-1] < 0) & (centred[1:] >= 0))
    if up.size >= 3 and np.ptp(x[tail]) > 1e-8 * x_star:
        period = float(np.mean(np.diff(t[tail][up])[-2:]))
        start = np.flatnonzero(tail)[0]
        # The last interior maximum with a full delay of data before it.
        peaks = start + 1 + np.flatnonzero((x[tail][1:-1] >= x[tail][:-2])
                                           & (x[tail][1:-1] >= x[tail][2:]))
        peaks = peaks[peaks >= m]
        k = int(peaks[-1])
        nodes = x[k - m:k + 1]
    else:
        omega = abs(root.imag)
        period = 2 * np.pi / omega
        nodes = x_star * (1.0 + 0.05 * np.cos(omega * (np.arange(m + 1) - m) * dt))
    dev = nodes / x_star - 1.0
    a = float(np.sqrt(np.mean(dev**2)))
    v = dev / a
    z = [v]
    if setup.with_theta:
        z.append([0.0])
    z.append([period / tau, a])
    return np.concatenate(z)


def _compiled(setup: _Setup, lone: bool):
    """Jitted (residual, residual and Jacobian) of one problem shape, cached."""
    res = lambda z, p: _residual(z, p, setup, lone)  # noqa: E731
    return _cached(("newton", setup, lone), lambda: (
        jax.jit(res), jax.jit(lambda z, p: (res(z, p), jax.jacfwd(res)(z, p)))))


def _newton(z, params, setup, lone, tol, max_iter):
    """Damped Newton on the shooting residual (host loop); returns (z, |r|_inf, iterations)."""
    res, res_jac = _compiled(setup, lone)
    r, J = (np.asarray(a) for a in res_jac(jnp.asarray(z), params))
    for it in range(1, max_iter + 1):
        if not np.all(np.isfinite(J)) or not np.all(np.isfinite(r)):
            break
        dz = np.linalg.lstsq(J, -r, rcond=None)[0]
        norm = np.linalg.norm(r)
        lam = 1.0
        # Backtracking keeps a far start from jumping off the branch.
        while lam > 1e-3:
            trial = z + lam * dz
            r_trial = np.asarray(res(jnp.asarray(trial), params))
            if np.all(np.isfinite(r_trial)) and np.linalg.norm(r_trial) < (1 - 1e-4 * lam) * norm:
                break
            lam *= 0.5
        z = trial
        if np.max(np.abs(lam * dz)) <= tol * (1.0 + np.max(np.abs(z))):
            r = r_trial
            return z, float(np.max(np.abs(r))), it
        r, J = (np.asarray(a) for a in res_jac(jnp.asarray(z), params))
    return z, float("nan"), max_iter


def _orbit_from(z, params, setup: _Setup, lone: bool, residual: float, iterations: int
                ) -> PeriodicOrbit:
    v, w, period, a = (np.asarray(q) for q in _unpack(jnp.asarray(z), setup))
    x_star, th_star = _steady_host(params, lone)
    nodes = jnp.asarray(x_star * (1.0 + a * v))
    theta0 = jnp.asarray(th_star * (1.0 + a * w))
    run = _cached(("map", setup), lambda: jax.jit(lambda p, n, th0, T: _period_map(
        p, n, th0, T, setup.dt, setup.tau, setup.m, setup.n_steps)))
    _, _, x_series, th = run(params, nodes, theta0, jnp.asarray(period))
    x_series, th = np.asarray(x_series), np.asarray(th)
    theta_series = np.concatenate([np.full(setup.m, th[0]), th])
    t = (np.arange(x_series.size) - setup.m) * setup.dt
    one = (t >= 0) & (t < float(period))
    return PeriodicOrbit(float(period), setup.dt, setup.tau, t, x_series, theta_series, x_star,
                         th_star, float(np.ptp(x_series[one])), residual, iterations, lone)


def _solve(params: KineticParams, lone: bool, steps_per_delay: int, settle: int, tol: float,
           max_iter: int):
    """Newton shooting from a simulation (see :func:`periodic_orbit`): (z, setup, params)."""
    check_positive_int("settle", settle, 4)
    p = _model(params, lone)
    root = _rightmost(p, lone)
    if not root.real > 0:
        raise ParameterError(
            f"no periodic orbit to find: the {'lone cell' if lone else 'uniform tissue'}'s "
            f"steady state is stable at A={float(p.A)!r}, B={float(p.B)!r}, "
            f"tau={float(p.tau)!r} (rightmost root Re = {root.real:.3g})")
    # Room for periods up to about (onset period + 2.9 tau): the period of delayed negative
    # feedback lies between 2 tau and 4 tau at onset and grows slowly above it.
    setup = _setup(p, lone, steps_per_delay, 2 * np.pi / abs(root.imag) / float(p.tau) + 3)
    z, residual, iterations = _newton(_guess(p, setup, lone, settle, root), p, setup, lone,
                                      tol, max_iter)
    period = float(z[-2]) * setup.tau
    if not np.isfinite(residual) or residual > 1e-6 or not abs(z[-1]) > 1e-12:
        raise SolverError(f"periodic orbit: Newton shooting did not converge at A={float(p.A)!r}"
                          f" (residual {residual:.3g}, relative amplitude {float(z[-1]):.3g}, "
                          f"period {period:.6g}); try a larger settle or steps_per_delay",
                          period, -1)
    if z[-1] < 0:  # (a, v) and (-a, -v) are the same orbit
        z = np.concatenate([-z[:-2], z[-2:] * np.array([1.0, -1.0])])
    return z, setup, p, residual, iterations


def periodic_orbit(params: KineticParams, *, lone: bool = False,
                   steps_per_delay: int = STEPS_PER_DELAY, settle: int = SETTLE_DELAYS,
                   tol: float = 1e-11, max_iter: int = 40) -> PeriodicOrbit:
    """The periodic orbit of one cell by Newton shooting on the solver's one-period map.

    The start is a simulation of the cell from x = 1.5 x* over ``settle`` delays: the last
    maximum of its tail (the shape over one delay) and its mean period; where the tail shows
    no oscillation, the linear eigenfunction at the rightmost root. Newton works on the
    amplitude-scaled residual (module docstring), so a start far from the orbit's amplitude
    still converges, as it does just above Hopf where the simulation has not settled.

    Args:
        params: kinetic parameters (float64 is used whatever their dtype).
        lone: the lone cell (no T, theta = 0; the limit cycle of the random-phase start) instead
            of the cell with its own T loop (the synchronous orbit of the uniform tissue).
        steps_per_delay: m, the solver's steps per delay (dt = tau / m); the orbit's error is
            O(dt^4) (RK4 and the cubic interpolation at T).
        settle: delay intervals of the simulation that starts Newton (>= 4).
        tol: Newton's tolerance on the step (relative, max-norm).
        max_iter: most Newton iterations.

    Returns:
        A :class:`PeriodicOrbit` (t = 0 at an extremum of x, normally a maximum).

    Raises ParameterError where the steady state is linearly stable (the rightmost
    characteristic root has Re <= 0: no Hopf-born orbit is looked for) and SolverError where
    Newton does not converge.
    """
    with jax.enable_x64(True):
        z, setup, p, residual, iterations = _solve(params, lone, steps_per_delay, settle, tol,
                                                   max_iter)
        return _orbit_from(z, p, setup, lone, residual, iterations)


class OrbitBranch(NamedTuple):
    """A branch of periodic orbits continued in one parameter.

    Attributes:
        name: the parameter (a :class:`~jaxtissue.params.KineticParams` field).
        values: (P,) its values along the branch, in the order continued.
        period: (P,) the period T there.
        amplitude: (P,) root-mean-square of x - x* over the delay interval before the
            maximum at t = 0 (x units; -> 0 at the Hopf point).
        ends: how each end stopped (:class:`~jaxtissue.bifurcation.Curve`): ``"bound"`` at the
            parameter box or at the smallest amplitude (the approach to Hopf).
        points: (P, n+1) the continuation's unknowns (shape, [theta], T/tau, a, ln value).
    """

    name: str
    values: np.ndarray
    period: np.ndarray
    amplitude: np.ndarray
    ends: tuple[str, str]
    points: np.ndarray


def continue_orbit(params: KineticParams, name: str, bounds: tuple[float, float], *,
                   lone: bool = False, steps_per_delay: int = STEPS_PER_DELAY,
                   min_amplitude: float = 1e-3, step: float = 0.05, max_step: float = 0.2,
                   max_points: int = 400) -> OrbitBranch:
    """Continue the periodic orbit of :func:`periodic_orbit` in the parameter ``name``.

    Pseudo-arclength continuation (:func:`jaxtissue.bifurcation.continue_curve`) of the
    shooting residual with ``ln(name)`` as the extra unknown, from the orbit at ``params``
    (which must lie in ``bounds``). The branch ends at the box ``bounds`` or where the relative
    amplitude a = rms(x/x* - 1) falls to ``min_amplitude``, next to the Hopf point (the
    amplitude-scaled residual stays regular there, so the approach is not singular); the
    period must stay below the room the start's grid gives it (the run's length), past which
    the corrector fails and the branch ends with ``"min_step"``.
    """
    if not hasattr(params, name) or name in OPTION_FIELDS + ("tau", "N"):
        raise ParameterError(f"name must be a continuous rate of KineticParams other than tau, "
                             f"got {name!r}")
    lo, hi = (float(b) for b in bounds)
    value = float(getattr(params, name))
    if not (0 < lo < hi) or not lo <= value <= hi:
        raise ParameterError(f"bounds must be 0 < lo < hi around {name}={value!r}, got "
                             f"{tuple(bounds)!r}")
    if not 0 < min_amplitude < 1:
        raise ParameterError(f"min_amplitude must be in (0, 1), got {min_amplitude!r}")
    with jax.enable_x64(True):
        z, setup, p, _, _ = _solve(params, lone, steps_per_delay, SETTLE_DELAYS, 1e-11, 40)

        def F(u):
            q = p.replace(**{name: jnp.exp(u[-1])})
            return _residual(u[:-1], q, setup, lone)

        n = z.size
        lower = np.full(n + 1, -np.inf)
        upper = np.full(n + 1, np.inf)
        lower[-3], upper[-3] = 2 * setup.dt / setup.tau, (setup.n_steps - 2) * setup.dt / setup.tau
        lower[-2] = min_amplitude
        lower[-1], upper[-1] = np.log(lo), np.log(hi)
        curve = continue_curve(F, np.append(z, np.log(value)), lower, upper, fix=n, step=step,
                               max_step=max_step, max_points=max_points, tol=1e-10)
        pts = curve.points
        values = np.exp(pts[:, -1])
        x_star = np.asarray(jax.jit(jax.vmap(lambda v: _steady(p.replace(**{name: v}), lone)[0]))(
            jnp.asarray(values)))
    return OrbitBranch(name, values, pts[:, -3] * setup.tau, pts[:, -2] * x_star, curve.ends,
                       pts)


# ---------------------------------------------------------------------------------------------
# Floquet multipliers of the synchronous orbit, per spatial mode
# ---------------------------------------------------------------------------------------------


def _orbit_setup(orbit: PeriodicOrbit) -> _Setup:
    m = orbit.m
    return _Setup(m, orbit.dt, orbit.tau, orbit.x_grid.size - m - 1, not orbit.lone)


def _check_kappa(kappa) -> np.ndarray:
    k = np.atleast_1d(np.asarray(kappa, dtype=float))
    if k.ndim != 1 or k.size == 0 or not np.all(np.isfinite(k)) or np.any(k > 0):
        raise ParameterError(f"kappa must be finite values <= 0 (alpha times a Laplacian "
                             f"eigenvalue), got {np.asarray(kappa).tolist()!r}")
    return k


def _apply(setup: _Setup, p, kappa, nodes, theta0, period, e):
    """The linearised one-period map of mode kappa applied to e = (dx nodes (m+1,), dtheta0)."""
    dx, dth = _variational_map(p, kappa, nodes, theta0, period, e[:-1], e[-1], setup.dt,
                               setup.tau, setup.m, setup.n_steps)
    return jnp.concatenate([dx, dth[None]])


def _dense(setup: _Setup, p, kappa, nodes, theta0, period):
    eye = jnp.eye(setup.m + 2, dtype=nodes.dtype)
    return jax.vmap(lambda e: _apply(setup, p, kappa, nodes, theta0, period, e),
                    out_axes=1)(eye)


def _orbit_args(orbit: PeriodicOrbit, params: KineticParams):
    p = params.replace(N=0) if orbit.lone else params
    return p, jnp.asarray(orbit.history), jnp.asarray(orbit.theta0), jnp.asarray(orbit.period)


def monodromy(orbit: PeriodicOrbit, params: KineticParams, kappa: Float[ArrayLike, ""]
              ) -> Float[Array, "n n"]:
    """Dense matrix (n = m + 2) of the linearised one-period map of spatial mode ``kappa``.

    Columns are the images of the unit perturbations of (x at -tau + k dt, k = 0..m; theta(0)).
    Its eigenvalues are the Floquet multipliers of the discretised orbit: their error is that
    of the orbit, O(dt^4). Pure in ``params`` and ``kappa`` (jit, vmap); ``orbit`` is data of
    concrete shape. Call inside ``jax.enable_x64(True)`` for float64.
    """
    p, nodes, theta0, period = _orbit_args(orbit, params)
    return _dense(_orbit_setup(orbit), p, kappa, nodes, theta0, period)


def floquet_multipliers(orbit: PeriodicOrbit, params: KineticParams, kappa: float, *,
                        method: str = "dense", count: int = 6) -> np.ndarray:
    """The ``count`` Floquet multipliers of largest modulus of mode ``kappa`` (<= 0), sorted
    by decreasing modulus (complex, host).

    ``method``: ``"dense"`` (eigenvalues of :func:`monodromy`, side m + 2) or ``"arnoldi"``
    (ARPACK's implicitly restarted Arnoldi on the matrix-free product, tolerance 1e-12).
    """
    kappa = float(_check_kappa(kappa)[0])
    check_positive_int("count", count)
    if method not in ("dense", "arnoldi"):
        raise ParameterError(f"method must be one of ('dense', 'arnoldi'), got {method!r}")
    s = _orbit_setup(orbit)
    with jax.enable_x64(True):
        p, nodes, theta0, period = _orbit_args(orbit, as_float64(params))
        k = jnp.asarray(kappa)
        if method == "dense":
            dense = _cached(("dense", s), lambda: jax.jit(
                lambda *a: _dense(s, *a)))
            mu = np.linalg.eigvals(np.asarray(dense(p, k, nodes, theta0, period)))
        else:
            from scipy.sparse.linalg import LinearOperator, eigs

            mv = _cached(("apply", s), lambda: jax.jit(lambda *a: _apply(s, *a)))
            n = s.m + 2
            op = LinearOperator((n, n), dtype=float, matvec=lambda v: np.asarray(
                mv(p, k, nodes, theta0, period, jnp.asarray(np.real(np.ravel(v))))))
            mu = eigs(op, k=min(count, n - 2), which="LM", tol=1e-12, v0=np.ones(n),
                      return_eigenvectors=False)
    return mu[np.argsort(-np.abs(mu), kind="stable")][:count]


class SyncStability(NamedTuple):
    """Stability of the synchronous orbit of the uniform tissue, per spatial mode.

    kappa = alpha mu, mu <= 0 an eigenvalue of ``theta -> sum_j L_ij (theta_j - theta_i)``.

    Attributes:
        kappa: (k,) the modes asked for (<= 0).
        growth: (k,) Lambda(kappa) = ln|leading| / period, per unit time (< 0: the mode decays).
        leading: (k,) complex, the multiplier of largest modulus, the phase mode excluded at
            kappa = 0.
        neutral: (k,) complex, at kappa = 0 the phase mode's multiplier (the one closest to 1,
            exactly 1 for the exact orbit); NaN at kappa < 0, where there is none.
        multipliers: (k, r) complex, the r multipliers of largest modulus, decreasing.
        period: the orbit's period T.
        orbit: the :class:`PeriodicOrbit`.
        mode_kappa: (q,) kappa of the distinct modes of the lattice or mesh given (else empty),
            ascending in |kappa|, the uniform mode (0) first.
        mode_growth: (q,) Lambda at those modes (the uniform mode's is its non-trivial one).
    """

    kappa: np.ndarray
    growth: np.ndarray
    leading: np.ndarray
    neutral: np.ndarray
    multipliers: np.ndarray
    period: float
    orbit: PeriodicOrbit
    mode_kappa: np.ndarray
    mode_growth: np.ndarray

    @property
    def max_mode_growth(self) -> float:
        """Largest Lambda over the lattice's non-uniform modes (< 0: synchrony is stable);
        NaN without modes."""
        rest = self.mode_growth[self.mode_kappa < 0]
        return float(rest.max()) if rest.size else float("nan")


def _split_neutral(mu: np.ndarray, kappa: float) -> tuple[complex, complex]:
    """(leading, neutral) of multipliers sorted by decreasing modulus."""
    if kappa != 0:
        return complex(mu[0]), complex(np.nan, np.nan)
    i = int(np.argmin(np.abs(mu - 1.0)))
    rest = np.delete(mu, i)
    return complex(rest[0]), complex(mu[i])


def _check_step(orbit: PeriodicOrbit, params: KineticParams, kappas: np.ndarray) -> None:
    """ParameterError where the orbit's RK4 step is unstable on the stiffest mode: theta's
    perturbation decays at B_T - kappa there, and a step past RK4's bound would turn that
    decay into a spurious growth."""
    fastest = float(params.B_T) - float(np.min(kappas, initial=0.0))
    bound = stable_step_bound(np.array([-fastest]), "rk4")
    if orbit.dt > bound:
        need = int(np.ceil(float(orbit.tau) / bound))
        raise ParameterError(
            f"kappa down to {float(np.min(kappas)):g} needs an RK4 step below {bound:.3g} (theta's "
            f"perturbation decays at B_T - kappa = {fastest:g}), but the orbit's step is "
            f"{orbit.dt:g}: use steps_per_delay >= {need}")


def sync_stability(params: KineticParams,
                   kappas: Float[ArrayLike, " _k"] | Sequence[float] | None = None, *,
                   modes: Neighbours | Float[ArrayLike, " _q"] | Sequence[float] | None = None,
                   orbit: PeriodicOrbit | None = None, steps_per_delay: int = STEPS_PER_DELAY,
                   method: str = "dense", count: int = 6, points: int = 31) -> SyncStability:
    """The master stability function Lambda(kappa) of the uniform tissue's synchronous orbit.

    Args:
        params: kinetic parameters, with the T loop (the orbit is :func:`periodic_orbit` with
            ``lone=False``); ``alpha`` sets the range and the lattice's kappa.
        kappas: (k,) values of kappa = alpha mu <= 0 (default: ``points`` values evenly spaced
            on [-9 alpha, 0], the range of a hexagonal lattice with L_ij = 1).
        modes: a neighbour table (its distinct Laplacian modes,
            :func:`jaxtissue.bifurcation.laplacian_modes`) or the values mu >= 0 of those modes
            (eigenvalues -mu), giving ``mode_kappa = -alpha mu``.
        orbit: the synchronous orbit, if already found (with the same params).
        steps_per_delay, method, count: the grid of the orbit, and how the multipliers are
            found (:func:`floquet_multipliers`).

    Returns:
        A :class:`SyncStability`.
    """
    alpha = float(params.alpha)
    if kappas is None:
        check_positive_int("points", points, 2)
        kappas = np.linspace(-9.0 * alpha, 0.0, points)
    kappas = _check_kappa(kappas)
    if modes is None:
        mode_kappa = np.zeros(0)
    else:
        mu = laplacian_modes(modes) if isinstance(modes, Neighbours) else np.atleast_1d(
            np.asarray(modes, dtype=float))
        if mu.ndim != 1 or not np.all(np.isfinite(mu)) or np.any(mu < 0):
            raise ParameterError(f"modes must be Laplacian mode values mu >= 0, got "
                                 f"{np.asarray(modes).tolist()!r}")
        mode_kappa = -alpha * np.sort(mu)
    if orbit is None:
        orbit = periodic_orbit(params, steps_per_delay=steps_per_delay)
    elif orbit.lone:
        raise ParameterError("orbit must be the synchronous orbit with the T loop (lone=False), "
                             "got a lone-cell orbit")

    _check_step(orbit, params, np.concatenate([kappas, mode_kappa]))

    def table(ks):
        rows = [floquet_multipliers(orbit, params, k, method=method, count=count) for k in ks]
        split = [_split_neutral(mu, k) for mu, k in zip(rows, ks)]
        lead = np.array([s[0] for s in split])
        return (np.log(np.abs(lead)) / orbit.period, lead, np.array([s[1] for s in split]),
                np.array(rows))

    growth, lead, neutral, mults = table(kappas)
    mode_growth = table(mode_kappa)[0] if mode_kappa.size else np.zeros(0)
    return SyncStability(kappas, growth, lead, neutral, mults, orbit.period, orbit, mode_kappa,
                         mode_growth)


def ring_neighbours(n_cells: int) -> Neighbours:
    """A ring of ``n_cells`` cells, each with its two neighbours, all L_ij = 1; its Laplacian
    modes are ``mu_k = -2 (1 - cos(2 pi k / n_cells))``."""
    n = check_positive_int("n_cells", n_cells, 3)
    i = np.arange(n)
    return Neighbours(jnp.asarray(np.stack([(i - 1) % n, (i + 1) % n], 1), jnp.int32),
                      jnp.ones((n, 2)))


class DirectGrowth(NamedTuple):
    """A spatial mode's growth measured in a direct run of the tissue DDE (:func:`ring_growth`).

    Attributes:
        kappa: alpha mu_k of the mode.
        growth: ln|z| / T of the larger root z of the two-term recurrence fitted to the mode's
            projection, per unit time.
        roots: (2,) complex, the fitted recurrence's roots (the two leading multipliers).
        t, projection: (S,) the run's grid times and the projection of x on the mode.
    """

    kappa: float
    growth: float
    roots: np.ndarray
    t: np.ndarray
    projection: np.ndarray


def ring_growth(params: KineticParams, orbit: PeriodicOrbit, n_cells: int, k: int, *,
                periods: int = 8, skip: int = 2, eps: float = 1e-6,
                shape: str = "phase") -> DirectGrowth:
    """Growth of the spatial mode k of a ring of cells, from a direct run of Eqs. 10-11.

    Every cell starts on the synchronous ``orbit`` (found with the same ``params``) plus
    ``eps cos(2 pi k i / n_cells)`` (the Laplacian eigenvector) times a history shape:
    ``"phase"`` (default), the orbit's time derivative in x and theta scaled to unit maximum
    times x* (a small phase shift: at long waves this is nearly the leading Floquet vector, so
    the decaying ones carry little of the start), or ``"constant"`` (x raised by eps x*). The
    tissue runs ``periods`` periods with the orbit's step, and the projection P(t) of x on the
    eigenvector is fitted, over grid times t in [skip T, (periods - 2) T], by the recurrence
    ``P(t + 2T) = a P(t + T) + b P(t)`` (values off the grid by the same cubic interpolation as
    the shooting), whose roots are the two leading Floquet multipliers: the fit does not need
    the start to lie on the leading Floquet vector, nor the leading multiplier to be real.
    """
    n = check_positive_int("n_cells", n_cells, 3)
    if not 1 <= k <= n // 2:
        raise ParameterError(f"k must be in 1..{n // 2} (a non-uniform mode of the ring), "
                             f"got {k!r}")
    if orbit.lone:
        raise ParameterError("orbit must be the synchronous orbit with the T loop (lone=False)")
    check_positive_int("periods", periods, skip + 3)
    nbrs = ring_neighbours(n)
    e = np.cos(2 * np.pi * k * np.arange(n) / n)
    kappa = float(params.alpha) * -2.0 * (1.0 - np.cos(2 * np.pi * k / n))
    dt, tau, m, T = orbit.dt, orbit.tau, orbit.m, orbit.period
    n_steps = int(np.ceil(periods * T / dt)) + 3
    with jax.enable_x64(True):
        p = as_float64(params)
        if shape == "phase":
            slope_x = np.gradient(orbit.x_grid, dt)
            scale = eps * orbit.x_star / np.max(np.abs(slope_x))
            dx = scale * slope_x[:m + 1]
            dth = scale * np.gradient(orbit.theta_grid, dt)[m]
        elif shape == "constant":
            dx, dth = np.full(m + 1, eps * orbit.x_star), 0.0
        else:
            raise ParameterError(f"shape must be 'phase' or 'constant', got {shape!r}")
        nodes = jnp.asarray(orbit.history[:, None] + dx[:, None] * e[None, :])
        theta0 = jnp.asarray(orbit.theta0 + dth * e)

        def hist(t):
            return _interp(nodes, (t + tau) / dt), theta0

        sol = dde.solve(tissue_rhs, hist, tau, (p, nbrs), t1=n_steps * dt, dt=dt, save_every=dt,
                        method="rk4")
        proj = np.asarray(sol.ys[0]) @ e / (e @ e)
        t = np.arange(n_steps + 1) * dt
        use = np.flatnonzero((t >= skip * T) & (t <= (periods - 2) * T))
        series = jnp.asarray(proj)
        p1, p2 = (np.asarray(_interp(series, jnp.asarray(use + j * T / dt))) for j in (1, 2))
    a, b = np.linalg.lstsq(np.stack([p1, proj[use]], 1), p2, rcond=None)[0]
    roots = np.roots([1.0, -a, -b])
    roots = roots[np.argsort(-np.abs(roots))]
    return DirectGrowth(kappa, float(np.log(np.abs(roots[0])) / T), roots, t, proj)


__all__ = ["DirectGrowth", "OrbitBranch", "PeriodicOrbit", "STEPS_PER_DELAY", "SyncStability", "continue_orbit",
           "floquet_multipliers", "monodromy", "periodic_orbit", "ring_growth", "ring_neighbours", "sync_stability"]
