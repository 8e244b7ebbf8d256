"""Linear-noise spectra of the uniform tissue state, one spatial mode at a time.

About the uniform steady state (x*, theta*) of Eqs. 10-11 the fluctuations of a tissue obey a
linear delay equation driven by the shot noise of the slow reactions (docs/model.md section
12). The coupling enters only through ``sum_j L_ij (theta_j - theta_i)``, so on each
eigenvector of that operator (eigenvalue mu <= 0) the tissue is one two-variable system
(x, theta) with the extra term ``alpha mu theta`` in the theta equation, and the noise of
different cells is independent, so each orthonormal mode gets the noise covariance of one
cell. This module gives, per mode, the spectral matrix of (x, theta), the spectrum of x and its
variance, the (mode, frequency) that the noise amplifies most, the modes of a lattice, and
what a measurement on the stochastic tissue should give (Welch spectra, sample variances).

Conventions (those of :mod:`jaxtissue.analysis`): frequencies are angular; spectra are
one-sided densities per unit angular frequency, so ``integral_0^inf S d omega`` is the
variance. ``x = X / omega_size`` (``params.omega``). The linearisation comes from
:func:`jaxtissue.bifurcation.linearise` (autodiff of the right-hand side). Functions on arrays
work under jit, vmap and grad; call them inside ``jax.enable_x64(True)`` for float64.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, ArrayLike, Complex, Float, Int

from .bifurcation import linearise
from .errors import ParameterError
from .kinetics import steady_state
from .neighbours import Neighbours, laplacian
from .params import KineticParams
from .validation import _concrete, check_finite, check_positive

# Frequency samples of mode_variance's Simpson rule below its split point (an odd number).
N_QUADRATURE = 32769
# Its split point, in multiples of the largest rate of the linear system.
QUADRATURE_SPAN = 10.0
# Gauss-Legendre nodes of the tail beyond the split point.
N_TAIL = 64


def _check_mu(mu) -> None:
    """Mode values are eigenvalues of a graph Laplacian with non-negative weights: <= 0."""
    check_finite("mu", mu)
    arr = _concrete(mu)
    if arr is not None and np.any(arr > 0):
        raise ParameterError(f"mu must be <= 0 (an eigenvalue of theta -> sum_j L_ij (theta_j - "
                             f"theta_i); laplacian_modes returns -mu), got {arr.tolist()!r}")


def _check_omega(omega) -> None:
    check_finite("omega", omega)
    arr = _concrete(omega)
    if arr is not None and np.any(arr < 0):
        raise ParameterError(f"omega must be >= 0 (one-sided spectra), got "
                             f"{arr.min().item()!r} among the frequencies")


def mode_rate(params: KineticParams, mu: Float[ArrayLike, "*M"] | Sequence[float],
              transport_dt: float | None = None) -> Float[Array, "*M"]:
    """The transport rate kappa of each mode in ``dtheta/dt = ... + kappa theta`` (per unit time).

    ``kappa = alpha mu`` for the continuous transport of Eq. 11. With ``transport_dt``, the
    transport is the jump ``theta -> theta + dt alpha sum_j L_ij (theta_j - theta_i)`` applied
    once per ``transport_dt`` (Eq. 12, between kinetic steps), which multiplies mode mu by
    ``1 + alpha mu dt`` per step: the rate with the same decay per step is
    ``log(1 + alpha mu dt) / dt`` (needs ``1 + alpha mu dt > 0``, else the jump overshoots).
    """
    mu = jnp.asarray(mu)
    _check_mu(mu)
    kappa = params.alpha * mu
    if transport_dt is None:
        return kappa
    check_positive("transport_dt", transport_dt)
    factor = 1.0 + kappa * transport_dt
    arr = _concrete(factor)
    if arr is not None and np.any(arr <= 0):
        raise ParameterError(f"transport_dt={transport_dt!r}: 1 + alpha mu dt must be > 0 on "
                             f"every mode, got {arr.min().item()!r} (the jump overshoots)")
    return jnp.log(factor) / transport_dt


def slow_noise_covariance(params: KineticParams, mu: Float[ArrayLike, " M"] | Sequence[float] | float = 0.0,
                          transport_noise: bool = False) -> Float[Array, "M 2 2"]:
    """Covariance per unit time of the shot noise of (y, theta) of one cell, per mode.

    ``y = x + 2 delta x^2`` is the total protein (the fast reactions in equilibrium). The slow
    reactions and their jumps in (Omega y, Omega theta) are: delayed production at
    ``A / (1 + K x^2)`` (+1, 0), degradation at ``B x`` (-1, 0), T production at
    ``N A_T sigma x / (1 + sigma x)`` (0, +1) and conversion at ``B_T theta`` (+1, -1), so
    ``Q = sum_r rate_r nu_r nu_r^T / Omega``. At the steady state the production of each
    species balances its loss, which gives ``Q = [[2 B x*, -B_T theta*], [-B_T theta*,
    2 B_T theta*]] / Omega``; the off-diagonal term is conversion, which removes one T and
    adds one X. With ``signal="repress"`` reaction 10 only removes T (0, -1) and T thins the
    completing production without changing T, so the off-diagonal term is 0. The delayed
    production's noise enters tau later, which leaves its spectrum
    unchanged. The transport of Eq. 12 is deterministic (no noise); ``transport_noise`` adds
    that of independent hopping of T between cells (the reaction-diffusion master equation),
    ``2 alpha |mu| theta* / Omega`` to the theta entry of mode mu. Units: concentration^2
    per unit time. Returns (M, 2, 2) for M modes.
    """
    mu = jnp.atleast_1d(jnp.asarray(mu))
    _check_mu(mu)
    ss = steady_state(params)
    bt = params.B_T * ss.theta
    off = jnp.zeros_like(bt) if params.signal == "repress" else -bt
    q = jnp.stack([jnp.stack([2.0 * params.B * ss.x, off]), jnp.stack([off, 2.0 * bt])])
    q = jnp.broadcast_to(q, mu.shape + (2, 2))
    if transport_noise:
        q = q.at[:, 1, 1].add(2.0 * params.alpha * jnp.abs(mu) * ss.theta)
    return q / params.omega


def mode_spectral_matrix(params: KineticParams, mu: Float[ArrayLike, " M"] | Sequence[float],
                         omega: Float[ArrayLike, " F"] | Sequence[float], *,
                         transport_noise: bool = False, transport_dt: float | None = None,
                         extra_noise: Float[ArrayLike, "2 2"] | None = None
                         ) -> Complex[Array, "M F 2 2"]:
    """One-sided spectral matrix of (x, theta) on each spatial mode of the uniform state.

    Per mode the fluctuation obeys ``G d(dz)/dt = G (J0 dz + J1 dz(t - tau) + kappa E dz) + xi``
    with ``G = diag(1 + 4 c x*, 1)`` (the x equation is one for the total protein y, whose
    change is ``G`` times that of x), J0 and J1 from :func:`~jaxtissue.bifurcation.linearise`,
    ``kappa`` from :func:`mode_rate`, ``E`` the projector on theta and xi the noise of
    :func:`slow_noise_covariance`. Hence, with ``H(i w) = (i w I - J0 - J1 e^{-i w tau} -
    kappa E)^{-1}``,

        S(w) = H G^{-1} Q G^{-1} H^* / pi

    (the two-sided density is ``1 / 2 pi``; one-sided doubles it). Units: concentration^2 per
    unit angular frequency. ``S[..., 0, 0]`` is the spectrum of x, ``S[..., 1, 1]`` that of
    theta, and ``Re S[..., 0, 1]`` their co-spectrum.

    Args:
        params: kinetic parameters at a uniform steady state that is stable on every mode
            used (the spectrum of an unstable mode is that of the linear system, not of the
            tissue).
        mu: (M,) mode values, eigenvalues <= 0 of ``theta -> sum_j L_ij (theta_j - theta_i)``.
        omega: (F,) angular frequencies >= 0 (radians per unit time).
        transport_noise, transport_dt: see :func:`slow_noise_covariance` and :func:`mode_rate`.
        extra_noise: a white-noise covariance per unit time of (y, theta) added to Q (in Q's
            units), for noise sources beyond the slow reactions (e.g. the switching of the
            single promoter, :func:`jaxtissue.fit.switching_noise`); default none.

    Returns:
        (M, F, 2, 2) complex Hermitian matrices.
    """
    mu = jnp.atleast_1d(jnp.asarray(mu))
    omega = jnp.atleast_1d(jnp.asarray(omega))
    _check_omega(omega)
    kappa = mode_rate(params, mu, transport_dt)
    J0, J1, Jc = linearise(params)
    g = 1.0 + 4.0 * params.c * steady_state(params).x
    gi = jnp.stack([1.0 / g, jnp.ones_like(g)])
    q = slow_noise_covariance(params, mu, transport_noise)
    if extra_noise is not None:
        q = q + jnp.asarray(extra_noise)
    q = q * gi[:, None] * gi[None, :]
    lam = 1j * omega
    m = (lam[None, :, None, None] * jnp.eye(2)
         - J0 - J1 * jnp.exp(-lam * params.tau)[None, :, None, None]
         - kappa[:, None, None, None] * Jc)
    # The closed-form inverse of a 2x2 matrix: cheaper than a batched LU and exact to rounding.
    a, b, c, d = m[..., 0, 0], m[..., 0, 1], m[..., 1, 0], m[..., 1, 1]
    h = jnp.stack([jnp.stack([d, -b], -1), jnp.stack([-c, a], -1)], -2) / (a * d - b * c)[
        ..., None, None]
    s = h @ q[:, None].astype(h.dtype) @ jnp.conj(jnp.swapaxes(h, -1, -2))
    return s / jnp.pi


def mode_noise_spectrum(params: KineticParams, mu: Float[ArrayLike, " M"] | Sequence[float],
                        omega: Float[ArrayLike, " F"] | Sequence[float], *,
                        transport_noise: bool = False, transport_dt: float | None = None,
                        extra_noise: Float[ArrayLike, "2 2"] | None = None
                        ) -> Float[Array, "M F"]:
    """Linear-noise spectrum S(mu, w) of x on each spatial mode of the uniform tissue state.

    The x entry of :func:`mode_spectral_matrix`: for a unit-norm mode vector v the projection
    ``sum_i v_i dx_i`` has this spectrum (concentration^2 per unit angular frequency, one-sided,
    so ``integral_0^inf S dw`` is its variance). Without T (N = 0 or A_T = 0) every mode has
    the lone cell's :func:`~jaxtissue.analysis.lna_spectrum`. Args as for
    :func:`mode_spectral_matrix`. Returns (M, F).
    """
    s = mode_spectral_matrix(params, mu, omega, transport_noise=transport_noise,
                             transport_dt=transport_dt, extra_noise=extra_noise)
    return s[..., 0, 0].real


def mode_variance(params: KineticParams, mu: Float[ArrayLike, " M"] | Sequence[float], *,
                  transport_noise: bool = False, transport_dt: float | None = None,
                  n_quadrature: int = N_QUADRATURE) -> Float[Array, " M"]:
    """Variance of x on each spatial mode (concentration^2): ``integral_0^inf S(mu, w) dw``.

    Two pieces: Simpson's rule with ``n_quadrature`` (static, odd) samples on ``[0, W]``, W =
    ``QUADRATURE_SPAN`` times the largest entry of J0, J1 and kappa (or 1/tau if larger); and
    the tail beyond W, where S falls like ``1 / w^2``, by Gauss-Legendre in ``u = 1 - W / w``
    (an integrand that stays finite at w = inf). The default spacing, ~0.005 at the model's
    rates, resolves spectral peaks down to half-widths of ~0.05 (the real part of the
    rightmost root); closer to a Hopf point, raise ``n_quadrature``.
    """
    if n_quadrature < 3 or n_quadrature % 2 == 0:
        raise ParameterError(f"n_quadrature must be an odd integer >= 3, got {n_quadrature!r}")
    mu = jnp.atleast_1d(jnp.asarray(mu))
    kappa = mode_rate(params, mu, transport_dt)
    J0, J1, _ = linearise(params)
    top = jnp.maximum(jnp.max(jnp.abs(J0)) + jnp.max(jnp.abs(J1)) + jnp.max(jnp.abs(kappa)),
                      1.0 / params.tau)
    # The grid is a numerical choice, not a function of the parameters: no gradient through it.
    w_max = jax.lax.stop_gradient(QUADRATURE_SPAN * top)
    options = dict(transport_noise=transport_noise, transport_dt=transport_dt)
    w = jnp.linspace(0.0, 1.0, n_quadrature) * w_max
    simpson = np.ones(n_quadrature)
    simpson[1:-1:2], simpson[2:-1:2] = 4.0, 2.0
    s = mode_noise_spectrum(params, mu, w, **options)
    body = s @ jnp.asarray(simpson / 3.0, s.dtype) * (w[1] - w[0])
    u, weight = np.polynomial.legendre.leggauss(N_TAIL)
    u = 0.5 * (u + 1.0)
    tail_w = w_max / (1.0 - jnp.asarray(u, w.dtype))
    tail = mode_noise_spectrum(params, mu, tail_w, **options) * tail_w**2 / w_max
    return body + tail @ jnp.asarray(0.5 * weight, s.dtype)


class Amplified(NamedTuple):
    """Where the noise of the uniform state is amplified most (see :func:`most_amplified`).

    Attributes:
        mode: () int, index into ``mu`` of the mode with the highest spectral peak.
        mu: () its mode value.
        omega: () angular frequency of the peak on the grid (radians per unit time).
        power: () S(mu, omega) there (concentration^2 per unit angular frequency).
        peak_omega: (M,) each mode's peak frequency on the grid.
        peak_power: (M,) each mode's peak value.
    """

    mode: Int[Array, ""]
    mu: Float[Array, ""]
    omega: Float[Array, ""]
    power: Float[Array, ""]
    peak_omega: Float[Array, " M"]
    peak_power: Float[Array, " M"]


def most_amplified(params: KineticParams, mu: Float[ArrayLike, " M"] | Sequence[float],
                   omega: Float[ArrayLike, " F"] | Sequence[float], **options) -> Amplified:
    """The spatial mode and frequency at which the linear-noise spectrum of x is highest.

    An argmax of :func:`mode_noise_spectrum` over the (M, F) grid of ``mu`` (e.g. a lattice's
    distinct modes, ``-laplacian_modes(nbrs)``) and ``omega`` (resolution: the grid's). A peak
    at omega = 0 means the mode's noise is amplified as a slow drift rather than an
    oscillation; a peak at mu != 0 means the noise builds a spatial pattern of that mode's
    wavelength. ``options`` go to :func:`mode_noise_spectrum`. Works under jit and vmap.
    """
    mu = jnp.atleast_1d(jnp.asarray(mu))
    omega = jnp.atleast_1d(jnp.asarray(omega))
    s = mode_noise_spectrum(params, mu, omega, **options)
    k = jnp.argmax(s, axis=1)
    peak = jnp.take_along_axis(s, k[:, None], axis=1)[:, 0]
    best = jnp.argmax(peak)
    return Amplified(best, mu[best], omega[k[best]], peak[best], omega[k], peak)


class SpatialModes(NamedTuple):
    """Eigen-decomposition of a lattice's coupling operator, with degenerate modes grouped.

    Attributes:
        mu: (C,) eigenvalues <= 0 of ``theta -> sum_j L_ij (theta_j - theta_i)``, descending
            (0, the uniform mode, first).
        vectors: (C, C) orthonormal eigenvectors as columns: ``vectors.T @ dx`` projects cell
            fluctuations dx (C,) onto the modes.
        bin: (C,) the bin of each mode: modes whose mu agree to ``decimals`` places.
        bin_mu: (B,) the mode value of each bin.
        bin_size: (B,) the number of modes in each bin (its degeneracy).
    """

    mu: np.ndarray
    vectors: np.ndarray
    bin: np.ndarray
    bin_mu: np.ndarray
    bin_size: np.ndarray


def spatial_modes(nbrs: Neighbours, decimals: int = 6) -> SpatialModes:
    """The spatial modes of a neighbour table (weights L_ij), for projections (host, numpy).

    Degenerate eigenvalues (equal to ``decimals`` places) share a bin: their eigenvectors are
    any orthonormal basis of one eigenspace, so only the bin's summed power is meaningful.
    """
    lap = laplacian(nbrs)
    if not np.allclose(lap, lap.T):
        raise ParameterError("nbrs must be symmetric (L_ij = L_ji) for orthonormal modes")
    mu, vec = np.linalg.eigh(lap)
    order = np.argsort(-mu, kind="stable")
    mu = np.minimum(mu[order], 0.0)
    vec = vec[:, order]
    bin_mu, inverse, size = np.unique(-np.round(mu, decimals), return_inverse=True,
                                      return_counts=True)
    return SpatialModes(mu, vec, inverse.ravel(), -bin_mu, size)


def project_modes(x: Float[ArrayLike, "... T C"], modes: SpatialModes
                  ) -> Float[np.ndarray, "... T C"]:
    """Fluctuations of cell signals (time along -2, cells along -1) on the modes (host, numpy).

    Each cell's time mean is removed, then ``a_k(t) = sum_i v_ik dx_i(t)`` with ``v_k`` the
    orthonormal eigenvector of mode k (column k of ``modes.vectors``): mode k's ``a_k`` has the
    spectrum ``S(modes.mu[k], w)`` of :func:`mode_noise_spectrum`.
    """
    x = np.asarray(x, float)
    return (x - x.mean(axis=-2, keepdims=True)) @ modes.vectors


def welch_expectation(params: KineticParams, mu: Float[ArrayLike, " M"] | Sequence[float], dt: float,
                      segment_length: float, periods: int = 20, per_bin: int = 32,
                      **options) -> tuple[np.ndarray, np.ndarray]:
    """What :func:`jaxtissue.analysis.welch` gives on average for a signal sampled every ``dt``
    whose spectrum is :func:`mode_noise_spectrum` (host code).

    With n samples per segment, Hann window w and the segment mean removed, the Fourier sum at
    bin k is ``sum_m u_km x_m`` with ``u_km = w_m e^{-i w_k m dt} - mean_n(w_n e^{-i w_k n dt})``,
    so its expected squared modulus is ``integral S_2(w) |U_k(w)|^2 dw`` over all w, with S_2 =
    S / 2 the two-sided density and ``U_k(w) = sum_m u_km e^{i w m dt}``: the window's
    leakage, the mean removal and the aliasing of frequencies above Nyquist are all in it.
    ``U_k`` has period ``2 pi / dt`` in w, so S_2 is folded onto one period (``periods``
    images on each side, and beyond them its ``1 / w^2`` tail summed in closed form) and the
    integral taken on ``per_bin`` points per Welch bin, where ``U_k`` is exact (a zero-padded
    FFT of u). ``options`` go to :func:`mode_noise_spectrum`.

    Returns:
        (omega (K,), power (M, K)) on welch's frequencies, in its normalisation.
    """
    check_positive("dt", dt)
    check_positive("segment_length", segment_length)
    n = int(round(segment_length / dt))
    if n < 4:
        raise ParameterError(f"segment_length must span at least 4 samples of dt={dt!r}, got "
                             f"{segment_length!r}")
    mu = np.atleast_1d(np.asarray(mu, float))
    win = 0.5 - 0.5 * np.cos(2.0 * np.pi * np.arange(n) / n)
    size = n * per_bin
    w_s = 2.0 * np.pi / dt
    grid = w_s * np.arange(size) / size
    images = grid[None, :] + w_s * np.arange(-periods, periods + 1)[:, None]
    s2 = 0.5 * np.asarray(mode_noise_spectrum(params, mu, np.abs(images).ravel(), **options))
    folded = s2.reshape(mu.size, *images.shape).sum(axis=1)
    # Beyond the last image S_2 ~ C / w^2: sum_{|j| > periods} C / (j w_s)^2, both sides.
    c = s2[:, -1:] * (grid[-1] + periods * w_s) ** 2
    folded = folded + 2.0 * c / (w_s**2 * (periods + 0.5))
    # U_k on the grid: the window's transform shifted by k bins, less c_k times the box's.
    wk = 2.0 * np.pi * np.fft.rfftfreq(n, dt)
    k = np.arange(wk.size)
    hann = size * np.fft.ifft(win, size)
    box = size * np.fft.ifft(np.ones(n), size)
    c_k = (win * np.exp(-2j * np.pi * np.outer(k, np.arange(n)) / n)).mean(axis=1)
    shift = (np.arange(size)[None, :] - per_bin * k[:, None]) % size
    kernel = np.abs(hann[shift] - c_k[:, None] * box[None, :]) ** 2      # (K, size)
    power = folded @ kernel.T * (w_s / size)
    scale = np.full(wk.size, 2.0)
    scale[0] = 1.0
    if n % 2 == 0:
        scale[-1] = 1.0
    return wk, power * scale * dt / (2.0 * np.pi * np.sum(win**2))

def sample_variance_prediction(params: KineticParams, mu: Float[ArrayLike, " M"] | Sequence[float],
                               window: float,
                               **options) -> tuple[np.ndarray, np.ndarray]:
    """Mean and standard deviation, under the linear noise, of one run's sample variance of a
    mode's projection over a window of length ``window`` with its time mean removed (host).

    Mean: the mode variance less the variance of the window's mean, ``pi S(mu, 0) / window``
    (``integral C dt = pi S(0)`` for the one-sided S). Standard deviation: for a Gaussian
    process the sample variance has variance ``(2 / window) integral C(t)^2 dt = (2 pi /
    window) integral_0^inf S^2 dw`` (Parseval), both to leading order in the correlation time
    over the window. ``options`` go to :func:`mode_noise_spectrum`. Returns two (M,) arrays.
    """
    check_positive("window", window)
    var = np.asarray(mode_variance(params, mu, **options))
    J0, J1, _ = linearise(params)
    # S^2 falls like 1 / w^4: ten times the largest rate is far enough.
    top = float(np.abs(J0).max() + np.abs(J1).max() + np.abs(params.alpha * np.asarray(mu)).max())
    w = np.linspace(0.0, QUADRATURE_SPAN * max(top, 1.0 / float(params.tau)), 40001)
    s = np.asarray(mode_noise_spectrum(params, mu, w, **options))
    spread = 2.0 * np.pi / window * np.trapezoid(s**2, w, axis=1)
    return var - np.pi * s[:, 0] / window, np.sqrt(spread)


__all__ = ["Amplified", "SpatialModes", "mode_noise_spectrum", "mode_rate",
           "mode_spectral_matrix", "mode_variance", "most_amplified", "project_modes",
           "sample_variance_prediction", "slow_noise_covariance", "spatial_modes",
           "welch_expectation"]
