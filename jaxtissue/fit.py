"""Likelihood fits of the delay and the rates to stationary stochastic traces.

A trace is the protein of one cell, ``x = X / omega`` (the monomer count over the system
size, as a stochastic run reports it in ``fields.nc``), sampled every ``dt`` after its
transient. About the steady state its fluctuations are, to leading order in ``1 / omega``, a
stationary Gaussian process made of three independent parts (docs/model.md section 13):

- the linear-noise spectrum of the slow variable (:func:`jaxtissue.linear_noise.mode_noise_spectrum`
  on the spatial mode ``mu``; ``mu = 0``: a lone cell, with its own T loop where N > 0);
- the fast equilibrium of the monomers with the dimers: given the total protein, X scatters
  with variance ``omega x* 4 delta x* / (1 + 4 delta x*)`` and forgets it within
  ``1 / (kmd (1 + 4 delta x*))``, far below any sampling interval, so in a sampled trace it is
  white with variance ``x* (4 delta x*) / ((1 + 4 delta x*) omega)`` (option ``fast_noise``);
- white measurement noise of variance ``noise`` (concentration^2), a parameter like the others;

and the linear-noise part is driven, besides the shot noise of the slow reactions, by the
switching of the single promoter and of the T sites (white on the slow scale, and not shrinking
with omega: :func:`switching_noise`, option ``switching``).

The sampled process has the discrete spectrum ``f(l) = (pi / dt) sum_j S(|l / dt + 2 pi j /
dt|) + fast + noise`` (the folding of every frequency above Nyquist onto the band: aliasing),
and the Whittle log-likelihood of the periodograms ``I_k = |sum_m x_m e^{-i l_k m}|^2 / n`` at
the Fourier frequencies ``l_k = 2 pi k / n``, 0 < k <= n / 2, is

    log L = - sum_traces sum_k w_k (log f(l_k) + I_k / f(l_k))

(w_k = 1, and 1/2 at Nyquist where ``I_k / f`` is chi^2 with one degree of freedom, not two).
The images ``|j| <= images`` are summed; beyond them ``S ~ C / w^2`` with ``C`` the limit of
``w^2 S`` (the slow noise over ``pi g^2``), and ``sum_{|j| > J} 1 / (w + j W)^2`` is a sum of
two trigamma functions. The mean of the trace (k = 0) is not used.

:func:`log_likelihood` is a pure JAX function of a :class:`~jaxtissue.KineticParams` (jit,
vmap, grad in every kinetic parameter, tau and omega); :func:`fit` maximises it in the
logarithms of the free parameters and returns a :class:`FitResult` (estimates, standard errors
from the observed information, correlations, a profile of tau). The maximiser is a damped
quasi-Newton iteration on the host around three compiled functions (log-likelihood, its
autodiff gradient, the spectrum) of every parameter at once, with the free ones chosen by a
mask: one compilation serves any choice of free parameters, the profile and later fits of data
of a similar size. (An optimistix BFGS loop compiles the likelihood's gradient into its own loop,
which took two minutes on the 2-core CPU here, against ~1 s of host steps; the exact
second-order autodiff Hessian took four.)
:func:`synthetic_traces` draws data from the model: exact Gaussian samples of the same
spectrum, or the delayed SSA. Computations run in float64 (inside ``jax.enable_x64(True)``).
"""

from __future__ import annotations

import dataclasses
import functools
import math
import statistics
from collections.abc import Sequence
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, ArrayLike, Float

from .bifurcation import lone_cell_rightmost_root, mode_rightmost_roots
from .errors import ParameterError
from .kinetics import lna_params, steady_state
from .linear_noise import mode_noise_spectrum, project_modes, spatial_modes
from .neighbours import Neighbours
from .params import OPTION_FIELDS, KineticParams
from .validation import check_finite, check_positive, check_positive_int, plain
from .ssa import autorepressor, autorepressor_counts, init_state, simulate
from .ssa.slow_scale import simulate_slow_scale

# Images of the continuous spectrum summed exactly on each side of the band; beyond them the
# 1 / w^2 tail in closed form. What is left falls like images^-2.7 (the 1 / w^3 part of S): at
# the model's rates below 1e-5 of f for dt <= 0.25 and 1e-4 for dt <= 2 (tests/test_fit.py
# compares with 400 images), far below the scatter of any periodogram.
IMAGES = 8
# A trace needs this many samples: a handful of Fourier frequencies, each carrying two
# degrees of freedom.
MIN_SAMPLES = 8
# Fisher information whose smallest eigenvalue, with the parameters scaled to unit variance,
# is below this is singular: a combination of the free parameters the data fix ~3000x worse
# than the best (and near the accuracy of the differenced Hessian).
RCOND = 1e-7
# A likelihood-ratio profile interval at 95 % is where 2 (max - profile) <= 3.8415.
CHI2_95 = 3.841458820694124

KINETIC = tuple(f.name for f in dataclasses.fields(KineticParams)
                if f.name not in OPTION_FIELDS)
DERIVED = ("delta", "eps", "sigma")
# What a free name can be: a kinetic field (N is a count, fixed), a ratio, the measurement
# noise variance.
FREE_NAMES = tuple(n for n in KINETIC if n != "N") + DERIVED + ("noise",)
# Parameters that enter the reduced model only through one ratio: at most one of each group
# can be free.
RATIOS = (("delta", "kpd/kmd", ("kpd", "kmd", "delta")),
          ("eps", "kp1/km1", ("kp1", "km1", "eps")),
          ("sigma", "kp2/km2", ("kp2", "km2", "sigma")))
# Parameters of the T loop, absent from the spectrum of a cell without T.
T_LOOP = ("A_T", "B_T", "kp2", "km2", "sigma", "alpha", "rho")


# --- data: periodograms of traces ------------------------------------------------------------

class Periodograms(NamedTuple):
    """The traces as the Whittle likelihood uses them: one entry per Fourier frequency of each
    distinct trace length, with the periodograms of the traces of that length summed.

    Attributes:
        dt: sampling interval (time units).
        omega: (F,) angular frequencies ``2 pi k / (n dt)``, 0 < k <= n / 2, per length n.
        weight: (F,) the number of traces of that length, halved at Nyquist.
        power: (F,) the sum over those traces of ``w_k I_k``, ``I_k = |sum_m x_m e^{-2 pi i k
            m / n}|^2 / n`` (concentration^2; its expectation is the discrete spectrum f).
        tail: (F,) ``sum_{|j| > images} 1 / (omega + 2 pi j / dt)^2``: the images beyond those
            summed, in units of the 1 / w^2 tail of S.
        images: images summed exactly on each side (static).
        lengths: (R,) the samples of each trace, in the order given.
        means: (R,) each trace's mean (not used by the likelihood).
        mu: (F,) the spatial mode of each entry (<= 0), for the traces of a tissue projected
            on its modes (:func:`tissue_periodograms`); None for independent lone cells.
    """

    dt: float
    omega: np.ndarray
    weight: np.ndarray
    power: np.ndarray
    tail: np.ndarray
    images: int
    lengths: np.ndarray
    means: np.ndarray
    mu: np.ndarray | None = None

    @property
    def bins(self) -> float:
        """Degrees of freedom / 2 of the data: the sum of the weights."""
        return float(self.weight.sum())


def alias_tail(omega: np.ndarray, dt: float, images: int) -> np.ndarray:
    """``sum_{|j| > images} 1 / (omega + j W)^2`` with ``W = 2 pi / dt``, for 0 <= omega <= W / 2
    (host): ``(psi'(J + 1 + omega / W) + psi'(J + 1 - omega / W)) / W^2``."""
    w_s = 2.0 * np.pi / dt
    u = np.asarray(omega, float) / w_s
    with jax.enable_x64(True):
        psi1 = np.asarray(jax.scipy.special.polygamma(1, jnp.stack(
            [images + 1 + u, images + 1 - u]).astype(jnp.float64)))
    return psi1.sum(axis=0) / w_s**2


def _array_list(traces, ndim: int, forms: str, one: str) -> list[np.ndarray]:
    """``traces`` as a list of float arrays of ``ndim`` dimensions: an array of ``ndim`` (one
    item) or ``ndim + 1`` dimensions (items along the first), or a sequence of arrays;
    ParameterError otherwise (``forms``: the accepted forms in words; ``one``: an item)."""
    if isinstance(traces, (np.ndarray, jax.Array)):
        arr = np.asarray(traces, float)
        if arr.ndim == ndim:
            arr = arr[None]
        if arr.ndim != ndim + 1:
            raise ParameterError(f"traces must be {forms}, got an array of shape {arr.shape}")
        out = list(arr)
    else:
        try:
            out = [np.asarray(t, float) for t in traces]
        except (TypeError, ValueError) as err:
            raise ParameterError(f"traces must be arrays of numbers: {err}") from err
    if not out:
        raise ParameterError(f"traces is empty: give at least one {one}")
    return out


def _as_traces(traces) -> list[np.ndarray]:
    """A list of 1-D float arrays, checked: finite, long enough (ParameterError names the
    trace and the sample)."""
    out = _array_list(traces, 1, "one trace (n,), a (traces, n) array or a list of 1-D traces",
                      "trace")
    for i, t in enumerate(out):
        if t.ndim != 1:
            raise ParameterError(f"traces[{i}] must be 1-D (samples), got shape {t.shape}")
        if t.size < MIN_SAMPLES:
            raise ParameterError(f"traces[{i}] has {t.size} samples; a trace needs at least "
                                 f"{MIN_SAMPLES}")
        bad = ~np.isfinite(t)
        if bad.any():
            k = int(np.argmax(bad))
            raise ParameterError(f"traces[{i}] has {plain(t[k])} at sample {k} (every sample "
                                 "must be a finite number)")
    return out


def _check_images(images) -> int:
    if isinstance(images, (bool, np.bool_)) or not isinstance(images, (int, np.integer)) \
            or images < 0:
        raise ParameterError(f"images must be an integer >= 0, got {plain(images)}")
    return int(images)


def _collect(series: Sequence[np.ndarray], labels: np.ndarray, dt: float, images: int,
             label_mu: np.ndarray | None, means: np.ndarray) -> Periodograms:
    """The Periodograms of zero-mean ``series`` (their means given apart), those of equal
    length and label summed (labels: the mode bin of each series, with mode value
    ``label_mu[label]``; all 0 for lone cells), entries ordered by length, then label."""
    lengths = np.array([t.size for t in series])
    omega, weight, power, mu = [], [], [], []
    for n in np.unique(lengths):
        for label in np.unique(labels[lengths == n]):
            group = np.stack([series[i] for i in
                              np.flatnonzero((lengths == n) & (labels == label))])
            spec = np.abs(np.fft.rfft(group, axis=1)[:, 1:]) ** 2 / n
            w = np.ones(spec.shape[1])
            if n % 2 == 0:
                w[-1] = 0.5
            omega.append(2.0 * np.pi * np.arange(1, spec.shape[1] + 1) / (n * dt))
            weight.append(w * group.shape[0])
            power.append(w * spec.sum(axis=0))
            if label_mu is not None:
                mu.append(np.full(spec.shape[1], float(label_mu[label])))
    omega = np.concatenate(omega)
    return Periodograms(dt=dt, omega=omega, weight=np.concatenate(weight),
                        power=np.concatenate(power), tail=alias_tail(omega, dt, images),
                        images=images, lengths=lengths, means=np.asarray(means, float),
                        mu=None if label_mu is None else np.concatenate(mu))


def periodograms(traces, dt: float, images: int = IMAGES) -> Periodograms:
    """The :class:`Periodograms` of ``traces`` (host, numpy).

    Args:
        traces: one trace (n,), a (R, n) array, or a sequence of 1-D traces of any lengths
            (at least :data:`MIN_SAMPLES` each), all sampled every ``dt``. Each is one
            stationary record of x (concentration), independent of the others.
        dt: sampling interval (> 0, time units).
        images: images of the continuous spectrum summed exactly (>= 0).
    """
    check_positive("dt", dt)
    images = _check_images(images)
    series = _as_traces(traces)
    means = np.array([t.mean() for t in series])
    return _collect([t - m for t, m in zip(series, means)], np.zeros(len(series), int),
                    float(dt), images, None, means)


def _as_recordings(traces, cells: int) -> list[np.ndarray]:
    """The recordings of a tissue as a list of (n, C) float arrays, checked."""
    out = _array_list(traces, 2, "(samples, cells), (recordings, samples, cells) or a list of "
                      "(samples, cells) arrays for a tissue", "recording")
    for r, x in enumerate(out):
        if x.ndim != 2 or x.shape[1] != cells:
            raise ParameterError(f"recording {r} of the traces has shape {x.shape}; it must be "
                                 f"(samples, cells) with the {cells} cells of nbrs")
        if x.shape[0] < MIN_SAMPLES:
            raise ParameterError(f"recording {r} has {x.shape[0]} samples; a trace needs at "
                                 f"least {MIN_SAMPLES}")
        bad = ~np.isfinite(x)
        if bad.any():
            t, c = np.argwhere(bad)[0]
            raise ParameterError(f"recording {r} has {plain(x[t, c])} at sample {t} of cell "
                                 f"{c} (every sample must be a finite number)")
    return out


def tissue_periodograms(traces, nbrs: Neighbours, dt: float, images: int = IMAGES, *,
                        decimals: int = 6) -> Periodograms:
    """The :class:`Periodograms` of the cells of a static tissue, projected on its spatial
    modes (host, numpy).

    For cells coupled through the symmetric neighbour table ``nbrs`` the linear-noise
    fluctuations of the C cells form a C-variate stationary process whose cross-spectral
    matrix is ``F(w) = V diag(f(mu_k, w)) V^T`` (V the orthonormal eigenvectors of the
    coupling, :func:`jaxtissue.linear_noise.spatial_modes`): the cross-spectra of neighbours
    and of every other pair are all in it. So the multivariate Whittle likelihood
    ``- sum_w (log det F + tr F^{-1} I)``, with ``I`` the cross-periodogram matrix, is the sum
    over modes of the univariate one of each mode's projection ``a_k = v_k . dx``. Modes of one
    degenerate eigenvalue share a spectrum, so their periodograms are summed (one entry per
    bin and frequency, weight the bin's size).

    Args:
        traces: the x of every cell over time: (n, C), (R, n, C) for R independent recordings
            of the same tissue, or a list of (n_r, C) arrays (lengths may differ), sampled
            every ``dt``, stationary (transient dropped). Cell c is row c of ``nbrs``.
        nbrs: the tissue's neighbour table (weights L_ij, symmetric), fixed over the records.
        dt, images: as for :func:`periodograms`.
        decimals: mode values equal to this many places form one bin.

    Returns:
        Periodograms with ``mu`` set (``lengths`` and ``means``: one entry per recording and
        mode).
    """
    check_positive("dt", dt)
    images = _check_images(images)
    cells = int(np.asarray(nbrs.idx).shape[0])
    if cells < 2:
        raise ParameterError(f"nbrs has {cells} cell; a tissue fit needs at least 2")
    recordings = _as_recordings(traces, cells)
    modes = spatial_modes(nbrs, decimals)
    series, labels, means = [], [], []
    for x in recordings:
        a = project_modes(x, modes)
        series += list(a.T)
        labels.append(modes.bin)
        means.append(x.mean(axis=0) @ modes.vectors)
    return _collect(series, np.concatenate(labels), float(dt), images, modes.bin_mu,
                    np.concatenate(means))


# --- the model's spectrum of a sampled trace -----------------------------------------------

def _model_params(params: KineticParams) -> KineticParams:
    """The reduced model's parameters for the SSA's propensity (kpd/2 for combinatorial)."""
    return lna_params(params)


def _fast_variance(p: KineticParams, x) -> Float[Array, ""]:
    d = 4.0 * p.delta * x
    return x * d / ((1.0 + d) * p.omega)


def fast_variance(params: KineticParams) -> Float[Array, ""]:
    """Variance of the monomer concentration given the total protein (concentration^2):
    ``x* 4 delta x* / ((1 + 4 delta x*) omega)``, the Gaussian limit of the fast equilibrium
    law of X and XD (docs/model.md section 9: X and XD Poisson-like, conditioned on
    X + 2 XD). White in any trace sampled slower than ``1 / (kmd (1 + 4 delta x*))``."""
    p = _model_params(params)
    return _fast_variance(p, steady_state(p).x)


def _switching(p: KineticParams, x, theta):
    """The (2, 2) white covariance of the genes' switching (see :func:`switching_noise`)."""
    k = p.K * x**2
    rate = p.A / (1.0 + p.rho * theta) if p.signal == "repress" else p.A
    promoter = 2.0 * rate**2 * k / ((1.0 + k) ** 2 * p.km1 * (1.0 + k))
    s = p.sigma * x
    sites = 2.0 * p.A_T**2 * p.N * s / ((1.0 + s) ** 2 * p.km2 * (1.0 + s))
    zero = jnp.zeros_like(promoter)
    return jnp.stack([jnp.stack([promoter, zero]), jnp.stack([zero, sites])])


def switching_noise(params: KineticParams) -> Float[Array, "2 2"]:
    """White noise of (y, theta) per unit time from the switching of the single promoter and
    of the N T-operator sites (concentration^2 per unit time; diagonal).

    The promoter is free with probability ``p0 = 1 / (1 + K x*^2)`` and switches at the total
    rate ``r = km1 (1 + K x*^2)``, so the production ``A D0`` fluctuates by
    ``A^2 p0 (1 - p0)`` with correlation time ``1 / r``: on the slow scale a white noise of
    intensity ``2 A^2 p0 (1 - p0) / r`` (``A / (1 + rho theta*)`` with the repressive signal).
    Likewise each site is occupied with probability ``q = sigma x* / (1 + sigma x*)`` and
    switches at ``km2 (1 + sigma x*)``: ``2 A_T^2 N q (1 - q) / (km2 (1 + sigma x*))`` on theta.
    Unlike the shot noise of the slow reactions (``~ 1 / omega``) this does not shrink with
    omega, because there is one promoter whatever the system size: relative to the shot noise
    it is ``A omega (1 - p0) / r``, 3 % at fig2b with omega = 10 but 24 % at A = 100.
    """
    p = _model_params(params)
    ss = steady_state(p)
    return _switching(p, ss.x, ss.theta)


def fold(spectrum, omega: Float[ArrayLike, " F"], dt: Any, c_tail: Any, *,
         images: int = IMAGES, tail: Float[ArrayLike, " F"] | None = None
         ) -> Float[Array, " F"]:
    """The discrete spectrum of a process with one-sided continuous spectrum ``spectrum``
    (a function of angular frequencies >= 0) sampled every ``dt``, at ``omega`` in [0, pi / dt]:
    ``(pi / dt) (sum_{|j| <= images} S(|omega + j W|) + c_tail tail)``, ``W = 2 pi / dt``, with
    ``c_tail`` the limit of ``w^2 S(w)`` and ``tail`` from :func:`alias_tail` (computed when
    not given, which needs a concrete ``dt``). Normalisation as in :func:`sampled_spectrum`."""
    omega = jnp.asarray(omega)
    if tail is None:
        tail = alias_tail(np.asarray(omega), float(dt), images)
    shifts = (2.0 * jnp.pi / dt) * jnp.arange(-images, images + 1, dtype=omega.dtype)
    grid = jnp.abs(omega[None, :] + shifts[:, None])
    s = spectrum(grid.ravel()).reshape(grid.shape).sum(axis=0)
    return (jnp.pi / dt) * (s + c_tail * jnp.asarray(tail))


def _entry_spectrum(p: KineticParams, mu, omega, **options):
    """:func:`~jaxtissue.linear_noise.mode_noise_spectrum` at pairs (mu[i], omega[i])."""
    return jax.vmap(lambda m, w: mode_noise_spectrum(p, m[None], w[None], **options)[0, 0])(
        mu, omega)


def sampled_spectrum(params: KineticParams, omega: Float[ArrayLike, " F"], dt: Any, *,
                     noise: Any = 0.0, mu: Any = 0.0, fast_noise: bool = True,
                     switching: bool = True, images: int = IMAGES,
                     tail: Float[ArrayLike, " F"] | None = None,
                     transport_dt: float | None = None,
                     transport_noise: bool = False) -> Float[Array, " F"]:
    """Discrete spectrum ``f`` of x sampled every ``dt`` at angular frequencies ``omega`` in
    [0, pi / dt]: ``E I_k = f`` for the periodogram of :class:`Periodograms` (concentration^2
    per unit of ``l = omega dt``; ``(1 / 2 pi) integral_{-pi}^{pi} f dl`` is the variance).

    ``(pi / dt) sum_{|j| <= images} S(|omega + 2 pi j / dt|)`` plus ``C tail`` for the images
    beyond (:func:`fold`; ``C`` is the limit of ``w^2 S``, the x noise over ``pi g^2``) plus
    the white parts: the fast equilibrium (:func:`fast_variance`, with ``fast_noise``) and
    ``noise``. ``S`` is :func:`~jaxtissue.linear_noise.mode_noise_spectrum` on mode ``mu``
    (<= 0; 0: a lone cell; an array of omega's shape: the mode of each frequency, as in
    :func:`tissue_periodograms`), driven by the slow reactions' noise and, with
    ``switching``, by that of the genes (:func:`switching_noise`). ``transport_dt`` and
    ``transport_noise``: how T moves between cells (:func:`jaxtissue.linear_noise.mode_rate`,
    :func:`~jaxtissue.linear_noise.slow_noise_covariance`; default the continuous transport
    of Eq. 11). The white parts are those of one cell, and also of each orthonormal mode,
    since every cell's are independent. Pure JAX in ``params``, ``noise``, ``mu`` and ``dt``
    (jit, vmap, grad; ``tail`` must then be given).
    """
    p = _model_params(params)
    omega = jnp.asarray(omega)
    ss = steady_state(p)
    x = ss.x
    g = 1.0 + 4.0 * p.c * x
    extra = _switching(p, x, ss.theta) if switching else None
    # The x entry of the slow noise covariance is 2 B x* / omega for either signal
    # (docs/model.md section 12); at high frequency H ~ 1 / (i w), whatever the mode.
    q_x = 2.0 * p.B * x / p.omega + (extra[0, 0] if switching else 0.0)
    c_tail = q_x / (jnp.pi * g**2)
    options = dict(extra_noise=extra, transport_dt=transport_dt,
                   transport_noise=transport_noise)
    if jnp.ndim(mu) == 0:
        mu_arr = jnp.reshape(jnp.asarray(mu, omega.dtype), (1,))
        spectrum = lambda w: mode_noise_spectrum(p, mu_arr, w, **options)[0]  # noqa: E731
    else:
        # One mode per frequency: the images of entry i all have mode mu[i].
        per_image = jnp.tile(jnp.broadcast_to(jnp.asarray(mu, omega.dtype), omega.shape),
                             2 * images + 1)
        spectrum = lambda w: _entry_spectrum(p, per_image, w, **options)  # noqa: E731
    f = fold(spectrum, omega, dt, c_tail, images=images, tail=tail)
    if fast_noise:
        f = f + _fast_variance(p, x)
    return f + noise


def _data_mu(data: Periodograms, mu):
    """The mode of the likelihood: the data's own modes for a tissue (then ``mu`` must be
    left at 0), else ``mu``."""
    if data.mu is None:
        return mu
    if np.ndim(mu) != 0 or float(mu) != 0.0:
        raise ParameterError("mu must be left at 0 for the periodograms of a tissue: each "
                             "entry has its own mode (data.mu)")
    return jnp.asarray(data.mu)


def log_likelihood(params: KineticParams, data: Periodograms, *, noise: Any = 0.0,
                   mu: Any = 0.0, fast_noise: bool = True, switching: bool = True,
                   transport_dt: float | None = None,
                   transport_noise: bool = False) -> Float[Array, ""]:
    """Whittle log-likelihood of the traces in ``data`` (:func:`periodograms`, or
    :func:`tissue_periodograms`: then each entry has its mode and ``mu`` stays 0) under the
    model at ``params`` (up to a constant that does not depend on the parameters):
    ``- sum w (log f + I / f)`` over every trace and Fourier frequency, ``f`` from
    :func:`sampled_spectrum` (options as there). Pure JAX in ``params`` and ``noise``
    (measurement noise variance, concentration^2): jit, vmap and grad in every kinetic
    parameter, tau and omega; call inside ``jax.enable_x64(True)`` for float64."""
    f = sampled_spectrum(params, data.omega, data.dt, noise=noise, mu=_data_mu(data, mu),
                         fast_noise=fast_noise, switching=switching, images=data.images,
                         tail=data.tail, transport_dt=transport_dt,
                         transport_noise=transport_noise)
    return -jnp.sum(data.weight * jnp.log(f) + data.power / f)


# --- free parameters -------------------------------------------------------------------------

def _value(params: KineticParams, noise: float, name: str) -> float:
    if name == "noise":
        return float(noise)
    return float(np.asarray(getattr(params, name)))


def _has_t(params: KineticParams) -> bool:
    return bool(np.asarray(params.N) > 0 and np.asarray(params.A_T) > 0)


def check_free(free: Sequence[str], params: KineticParams, noise: float, mu) -> tuple:
    """The free names as a tuple, or ParameterError for a name that is unknown, fixed by
    nature (N), absent from the spectrum at these options (``mu``: the mode, or the modes of
    a tissue's data), a second one of a ratio, or whose start value cannot be fitted in
    logarithms (<= 0)."""
    if isinstance(free, str):
        free = tuple(s.strip() for s in free.split(",") if s.strip())
    free = tuple(free)
    if not free:
        raise ParameterError("free must name at least one parameter")
    for name in free:
        if name == "N":
            raise ParameterError("N (the number of T operator sites) is an integer count and "
                                 "cannot be fitted; set it instead")
        if name not in FREE_NAMES:
            raise ParameterError(f"unknown free parameter {name!r} (known: "
                                 f"{', '.join(FREE_NAMES)})")
    twice = sorted({n for n in free if free.count(n) > 1})
    if twice:
        raise ParameterError(f"free names {', '.join(twice)} more than once")
    for ratio, text, members in RATIOS:
        chosen = [n for n in free if n in members]
        if len(chosen) > 1:
            raise ParameterError(
                f"free parameters {', '.join(chosen)} are not identifiable separately: the "
                f"reduced model (and so the spectrum) depends on them only through {ratio} = "
                f"{text}; free one of them (or {ratio}) and fix the others")
    absent = []
    if not _has_t(params):
        absent += [(n, f"the cell makes no T (N = {plain(params.N)}, A_T = {plain(params.A_T)})")
                   for n in free if n in T_LOOP]
    if params.signal != "repress" and "rho" in free:
        absent.append(("rho", "signal is 'convert' (rho acts only with signal='repress')"))
    if np.all(np.asarray(mu) == 0) and "alpha" in free:
        absent.append(("alpha", "mu = 0 (a lone cell, or the uniform mode, exchanges nothing)"))
    if absent:
        name, why = absent[0]
        raise ParameterError(f"free parameter {name} does not enter the spectrum: {why}")
    for name in free:
        value = _value(params, noise, name)
        if not value > 0:
            raise ParameterError(f"free parameter {name} starts at {plain(value)}; it is fitted "
                                 "in logarithms, so its start value must be > 0")
    return free


# The coordinates of the compiled operators: every fittable field (N is a count) and the
# noise; a ratio is fitted through its forward rate, the reverse one fixed.
COORDS = tuple(n for n in KINETIC if n != "N") + ("noise",)
ALIAS = {"delta": "kpd", "eps": "kp1", "sigma": "kp2"}


def _coordinate(name: str) -> int:
    return COORDS.index(ALIAS.get(name, name))


def _assemble(base: KineticParams, values, mask, theta):
    """(params, noise) with coordinate i at ``exp(theta[i])`` where ``mask[i]``, else
    ``values[i]``."""
    v = jnp.where(mask, jnp.exp(theta), values)
    p = base.replace(**{n: v[i] for i, n in enumerate(COORDS[:-1])})
    return p, v[-1]


def _direction(names: Sequence[str], vector: np.ndarray) -> str:
    """A flat direction of the likelihood in the log-parameters as text: the logarithms that
    move and by how much, and the product of powers they leave undetermined."""
    v = np.asarray(vector, float)
    v = v / v[np.argmax(np.abs(v))]
    moved = [(n, c) for n, c in zip(names, v) if abs(c) >= 0.05]
    logs = ", ".join(f"log {n}" for n, _ in moved)
    steps = ", ".join(f"{c:.3g}" for _, c in moved)
    product = " ".join(n if abs(c - 1) < 5e-4 else f"{n}^{c:.3g}" for n, c in moved)
    return f"{logs} move by {steps} times a common step (so it cannot fix {product})"


def _scaled_eigen(info: np.ndarray):
    """Eigenvalues (ascending) and vectors of the information scaled to unit diagonal, and
    the scale; NaN-free input assumed."""
    d = np.sqrt(np.abs(np.diag(info)))
    d = np.where(d > 0, d, 1.0)
    lam, vec = np.linalg.eigh(info / np.outer(d, d))
    return lam, vec, d


def _flat(names, info) -> str | None:
    """The text of the worst-determined combination when the information is singular (its
    scaled smallest eigenvalue below RCOND of the largest, or not positive), else None."""
    if not np.all(np.isfinite(info)):
        return "the information matrix is not finite"
    lam, vec, d = _scaled_eigen(info)
    if lam[0] > RCOND * max(lam[-1], 1e-300):
        return None
    return _direction(names, vec[:, 0] / d)


# --- the fit ---------------------------------------------------------------------------------

class Profile(NamedTuple):
    """Profile log-likelihood of tau: at each grid value, the maximum over the other free
    parameters.

    Attributes:
        tau: (G,) grid of delays, ascending.
        loglik: (G,) profile log-likelihood (same constant as :attr:`FitResult.loglik`).
        interval: (lower, upper): from the first to the last grid point where
            ``2 (loglik_max - loglik) <= chi^2_1(level)``, by linear interpolation (so it holds
            every secondary maximum that passes); NaN on a side the grid does not reach.
        level: the interval's coverage (0.95).
    """

    tau: np.ndarray
    loglik: np.ndarray
    interval: tuple[float, float]
    level: float


class FitResult(NamedTuple):
    """Result of :func:`fit`.

    Attributes:
        names: (P,) the free parameters, in the order of the arrays below.
        estimates: (P,) maximum-likelihood values.
        errors: (P,) standard errors, ``estimate * log_errors`` (delta method); NaN when the
            information is singular.
        log_errors: (P,) standard errors of the logarithms, from the inverse of the observed
            information (minus the Hessian of the log-likelihood in the log-parameters:
            central differences of its autodiff gradient).
        correlation: (P, P) correlation matrix of the estimates (of their logarithms).
        covariance: (P, P) covariance of the logarithms.
        loglik: the maximised log-likelihood (up to the data's constant).
        status: ``"success"``; ``"max_steps"`` (the optimiser stopped before converging);
            ``"singular"`` (the information at the maximum is singular or not positive
            definite: a combination of the parameters is not determined, see ``message``);
            ``"failed"`` (the optimiser failed otherwise, e.g. a non-finite likelihood).
        message: what the status means here, and warnings (strong correlations, an estimate
            at which the steady state is unstable).
        steps: optimiser steps taken.
        params: the kinetic parameters at the estimate (fixed ones as given).
        noise: the measurement noise variance at the estimate (or as given, when fixed).
        growth_rate: real part of the rightmost characteristic root at the estimate; the
            linear-noise spectrum describes a stationary process only where it is < 0.
        profile: :class:`Profile` of tau, or None (tau fixed, or not asked for).
        traces, bins: number of traces, and of periodogram ordinates (weights summed).
        dt: sampling interval; mu: the spatial mode (a float), or for a tissue the distinct
            mode values of its data (an array, descending); fast_noise, switching: whether
            the fast equilibrium noise and the genes' switching noise were in the model.
        transport_dt, transport_noise: the transport's form (see :func:`sampled_spectrum`).
    """

    names: tuple
    estimates: np.ndarray
    errors: np.ndarray
    log_errors: np.ndarray
    correlation: np.ndarray
    covariance: np.ndarray
    loglik: float
    status: str
    message: str
    steps: int
    params: KineticParams
    noise: float
    growth_rate: float
    profile: Profile | None
    traces: int
    bins: float
    dt: float
    mu: float | np.ndarray
    fast_noise: bool
    switching: bool
    transport_dt: float | None = None
    transport_noise: bool = False

    def _index(self, name: str) -> int:
        if name not in self.names:
            raise ParameterError(f"{name!r} was not fitted (free: {', '.join(self.names)})")
        return self.names.index(name)

    def estimate(self, name: str) -> float:
        """The estimate of free parameter ``name``."""
        return float(self.estimates[self._index(name)])

    def error(self, name: str) -> float:
        """The standard error of free parameter ``name``."""
        return float(self.errors[self._index(name)])

    def interval(self, name: str, level: float = 0.95) -> tuple[float, float]:
        """Wald interval of ``name`` at ``level``, taken on its logarithm (so it stays positive):
        ``estimate * exp(-+ z se_log)``."""
        if not 0 < level < 1:
            raise ParameterError(f"level must be in (0, 1), got {plain(level)}")
        i = self._index(name)
        z = statistics.NormalDist().inv_cdf(0.5 + 0.5 * level)
        return (float(self.estimates[i] * np.exp(-z * self.log_errors[i])),
                float(self.estimates[i] * np.exp(z * self.log_errors[i])))

    def record(self) -> dict:
        """The result as JSON-ready values (for fit.json)."""
        out = {"free": list(self.names),
               "estimates": dict(zip(self.names, self.estimates.tolist())),
               "errors": dict(zip(self.names, self.errors.tolist())),
               "log_errors": dict(zip(self.names, self.log_errors.tolist())),
               "intervals_95": {n: list(self.interval(n)) for n in self.names},
               "correlation": self.correlation.tolist(), "loglik": self.loglik,
               "status": self.status, "message": self.message, "steps": self.steps,
               "noise": self.noise, "growth_rate": self.growth_rate, "traces": self.traces,
               "bins": self.bins, "dt": self.dt, "mu": np.asarray(self.mu).tolist(),
               "fast_noise": self.fast_noise, "switching": self.switching,
               "transport_dt": self.transport_dt, "transport_noise": self.transport_noise,
               "params": {f.name: (getattr(self.params, f.name) if f.name in
                                   OPTION_FIELDS
                                   else float(np.asarray(getattr(self.params, f.name))))
                          for f in dataclasses.fields(self.params)}}
        if self.profile is not None:
            out["profile"] = {"tau": self.profile.tau.tolist(),
                              "loglik": self.profile.loglik.tolist(),
                              "interval": list(self.profile.interval),
                              "level": self.profile.level}
        return out


@jax.jit
def _lone_root(p: KineticParams):
    return lone_cell_rightmost_root(p)


@jax.jit
def _mode_roots(p: KineticParams, mu):
    return mode_rightmost_roots(p, -mu)


def growth_rate(params: KineticParams, mu=0.0) -> float:
    """Real part of the rightmost characteristic root of the steady state on mode ``mu``, or
    the largest over an array of modes (< 0: stable, where the linear-noise spectrum is that
    of a stationary process)."""
    p = _model_params(params)
    with jax.enable_x64(True):
        p = _to64(p)
        if not _has_t(p):
            return float(np.real(_lone_root(p)))
        modes = jnp.atleast_1d(jnp.asarray(mu, jnp.float64))
        return float(np.real(np.asarray(_mode_roots(p, modes))).max())


def _to64(params: KineticParams) -> KineticParams:
    return jax.tree_util.tree_map(lambda v: jnp.asarray(v, jnp.float64), params)


class _Arrays(NamedTuple):
    """The periodogram arrays as the compiled operators take them, padded (weight 0) to a
    power of two so that data sets of similar sizes share one compilation."""
    omega: Any
    weight: Any
    power: Any
    tail: Any
    mu: Any      # the mode of each entry (zeros for lone cells, where the operators use args)


def _arrays(data: Periodograms, power=None) -> _Arrays:
    size = max(64, 1 << int(np.ceil(np.log2(data.omega.size))))
    pad = size - data.omega.size

    def padded(a, fill):
        return jnp.asarray(np.concatenate([a, np.full(pad, fill)]), jnp.float64)

    mu = np.zeros(data.omega.size) if data.mu is None else data.mu
    return _Arrays(padded(data.omega, data.omega[-1]), padded(data.weight, 0.0),
                   padded(data.power if power is None else power, 0.0),
                   padded(data.tail, data.tail[-1]), padded(mu, 0.0))


class _Operators(NamedTuple):
    """Compiled functions of the log-coordinates ``theta`` (:data:`COORDS`) and ``args =
    (base, values, mask, arrays, dt, mu)``: coordinate i is ``exp(theta[i])`` where
    ``mask[i]`` (free), else ``values[i]`` (fixed, any value >= 0)."""
    loglik: Any      # (theta, args) -> log-likelihood
    grad: Any        # (theta, args) -> its gradient (autodiff; 0 on fixed coordinates)
    spectrum: Any    # (theta, args) -> f at arrays.omega


class _Model(NamedTuple):
    """The static options of the spectrum: one compilation of the operators per value."""
    images: int
    fast_noise: bool
    switching: bool
    tissue: bool                  # each entry has its own mode (arrays.mu), else args' mu
    transport_dt: float | None
    transport_noise: bool


# One compilation per _Model and padded data size serves every set of free parameters, every
# profile point and every later fit of the same size.
@functools.lru_cache(maxsize=16)
def _operators(model: _Model) -> _Operators:
    def spectrum(theta, args):
        base, values, mask, arrays, dt, mu = args
        p, s2 = _assemble(base, values, mask, theta)
        return sampled_spectrum(p, arrays.omega, dt, noise=s2,
                                mu=arrays.mu if model.tissue else mu,
                                fast_noise=model.fast_noise, switching=model.switching,
                                images=model.images, tail=arrays.tail,
                                transport_dt=model.transport_dt,
                                transport_noise=model.transport_noise)

    def loglik(theta, args):
        arrays = args[3]
        f = spectrum(theta, args)
        return -jnp.sum(arrays.weight * jnp.log(f) + arrays.power / f)

    return _Operators(jax.jit(loglik), jax.jit(jax.grad(loglik)), jax.jit(spectrum))


# Step in the log-parameters of the central differences of the gradient: the error is ~h^2
# times the third derivative, largest along tau (the phase w tau of the delay runs to ~40 rad
# at Nyquist), ~1e-6 relative there at this step; rounding adds ~1e-10.
HESSIAN_STEP = 1e-5
# Convergence of the profile's inner maximisations (largest log-parameter step).
PROFILE_XTOL = 1e-5
# Least half-width of the default profile grid in log tau.
PROFILE_SPAN = 0.2


def _hessian(ops: _Operators, theta, args, index) -> np.ndarray:
    """Hessian of the log-likelihood in the log-coordinates ``index``: central differences of
    its autodiff gradient (error ~1e-6 relative; exact second-order autodiff through the
    steady-state root and the linearisation takes minutes to compile on a CPU), symmetrised."""
    theta = np.asarray(theta)
    cols = []
    for j in index:
        step = np.zeros_like(theta)
        step[j] = HESSIAN_STEP
        up = np.asarray(ops.grad(jnp.asarray(theta + step), args))[index]
        down = np.asarray(ops.grad(jnp.asarray(theta - step), args))[index]
        cols.append((up - down) / (2.0 * HESSIAN_STEP))
    h = np.stack(cols, axis=1)
    return 0.5 * (h + h.T)


class _Ascent(NamedTuple):
    theta: np.ndarray
    value: float
    hessian: np.ndarray
    status: str
    steps: int


def _maximise(ops: _Operators, theta, args, index, max_steps: int, xtol: float,
              final_hessian: bool = True) -> _Ascent:
    """Maximise the log-likelihood over the log-coordinates ``index`` from ``theta`` (host):
    quasi-Newton steps, damped Levenberg-Marquardt style (the damping shrinks after a step
    that gains and grows until one does), on the Hessian of :func:`_hessian` at the start,
    updated by BFGS after each step and computed afresh when no step gains, until a step moves
    no coordinate by more than ``xtol``. Every evaluation is one of the compiled operators, so
    nothing is compiled here. ``final_hessian``: return the Hessian at the maximum by
    :func:`_hessian` (else the updated one)."""
    theta = np.array(theta, float)
    value = float(ops.loglik(jnp.asarray(theta), args))
    if not np.isfinite(value):
        return _Ascent(theta, value, np.full((len(index),) * 2, np.nan), "failed", 0)
    grad = np.asarray(ops.grad(jnp.asarray(theta), args))[index]
    hess, fresh = _hessian(ops, theta, args, index), True
    damping = 1e-3
    for step in range(1, max_steps + 1):
        while True:
            scale = np.maximum(np.abs(np.diag(hess)), 1e-12 * max(np.abs(hess).max(), 1e-300))
            system = -hess + damping * np.diag(scale)
            try:
                np.linalg.cholesky(system)
                move = np.linalg.solve(system, grad)
            except np.linalg.LinAlgError:
                move = None
            if move is not None:
                trial = theta.copy()
                trial[index] += move
                new = float(ops.loglik(jnp.asarray(trial), args))
                if np.isfinite(new) and new >= value - 1e-13 * abs(value):
                    break
            damping *= 10.0
            if damping > 1e2 and not fresh:
                hess, fresh, damping = _hessian(ops, theta, args, index), True, 1e-3
            elif damping > 1e16:
                return _Ascent(theta, value, hess, "failed", step)
        new_grad = np.asarray(ops.grad(jnp.asarray(trial), args))[index]
        # BFGS on the curvature of -log L: B += y y' / y's - B s s' B / s'B s.
        curv, change = -hess, grad - new_grad
        if change @ move > 0:
            bs = curv @ move
            curv = (curv + np.outer(change, change) / (change @ move)
                    - np.outer(bs, bs) / (move @ bs))
            hess, fresh = -curv, False
        theta, value, grad = trial, new, new_grad
        damping = max(damping / 10.0, 1e-12)
        if np.max(np.abs(move)) <= xtol:
            if final_hessian:
                hess = _hessian(ops, theta, args, index)
            return _Ascent(theta, value, hess, "success", step)
    return _Ascent(theta, value, _hessian(ops, theta, args, index), "max_steps", max_steps)


def fit(traces, dt: float | None, params0: KineticParams, free: Sequence[str] = ("tau", "A", "B"),
        *, noise: float = 0.0, mu: float = 0.0, nbrs: Neighbours | None = None,
        fast_noise: bool = True, switching: bool = True, transport_dt: float | None = None,
        transport_noise: bool = False,
        profile: int | Sequence[float] | None = 21, max_steps: int = 100, xtol: float = 1e-8,
        images: int = IMAGES, throw: bool = True) -> FitResult:
    """Maximum-likelihood estimates of the ``free`` parameters from stationary traces.

    Args:
        traces: stationary traces of x (see :func:`periodograms`), with ``nbrs`` the cells of
            a tissue over time (see :func:`tissue_periodograms`), or their
            :class:`Periodograms` (then ``dt`` may be None, and must agree if given).
        dt: sampling interval (> 0).
        params0: the kinetic parameters: start values of the free ones, values of the rest.
        free: names to fit (any of :data:`FREE_NAMES`: the kinetic rates, tau, omega, the
            ratios delta, eps, sigma, and ``noise``), fitted in logarithms. Refused with a
            ParameterError: an unknown name, N, two of a ratio (kpd and kmd: only kpd/kmd
            enters), a parameter absent from the spectrum (the T loop without T, alpha on
            mu = 0, rho with the convert signal), and a set whose expected information at the
            start is singular (the message names the combination the spectrum cannot fix).
        noise: measurement noise variance (concentration^2): the start value when
            ``"noise"`` is free (> 0 then), else its fixed value (>= 0).
        mu: spatial mode (<= 0) whose spectrum the traces have; 0: lone cells. Left at 0
            for a tissue, whose modes come from ``nbrs``.
        nbrs: the neighbour table of a static tissue whose cells the traces are: the cells
            are fitted together, through the cross-spectra of all pairs (the multivariate
            Whittle likelihood, exact on the spatial modes), which is what fixes ``alpha`` and
            sharpens the T loop's parameters.
        fast_noise: include the white noise of the monomers' fast equilibrium with the dimers
            (True for traces of X; False for a variable without it).
        switching: include the noise of the switching of the promoter and the T sites
            (:func:`switching_noise`; True for the stochastic model's traces).
        transport_dt, transport_noise: how T moves between cells (see
            :func:`sampled_spectrum`): ``transport_dt`` for the jumps of Eq. 12 once per
            mechanics step, as the stochastic tissue applies them (``TissueParams.dt``).
        profile: grid of the tau profile: a number of points (spanning the estimate times
            ``exp(+-s)``, s the larger of 4 standard errors of log tau and 0.2, wide enough to
            show the secondary maxima that few traces leave), the tau values themselves, or
            None for no profile.
        max_steps, xtol: the maximiser's limits: quasi-Newton steps, and the largest change
            of a log-parameter in the last step at convergence.
        images: images of the spectrum summed exactly when folding (see :func:`periodograms`).
        throw: raise a ParameterError when the status is not ``"success"`` (default); else
            return the result with its status and message.

    Returns:
        :class:`FitResult`. The first fit of a kind compiles for a while (tens of seconds on
        a CPU); later fits with the same free names, options and a similar data size do not.
    """
    if isinstance(traces, Periodograms):
        if nbrs is not None:
            raise ParameterError("nbrs is for traces; periodograms already hold their modes "
                                 "(tissue_periodograms)")
        data = traces
    elif nbrs is not None:
        data = tissue_periodograms(traces, nbrs, dt, images)
    else:
        data = periodograms(traces, dt, images)
    if isinstance(traces, Periodograms) and dt is not None and float(dt) != data.dt:
        raise ParameterError(f"dt={plain(dt)} differs from the periodograms' dt={plain(data.dt)}")
    if not isinstance(params0, KineticParams):
        raise ParameterError(f"params0 must be KineticParams, got {type(params0).__name__}")
    check_finite("noise", noise)
    if noise < 0:
        raise ParameterError(f"noise must be >= 0 (a variance), got {plain(noise)}")
    check_finite("mu", mu)
    if mu > 0:
        raise ParameterError(f"mu must be <= 0 (a mode of the neighbour Laplacian), got "
                             f"{plain(mu)}")
    tissue = data.mu is not None
    if tissue and mu != 0:
        raise ParameterError(f"mu={plain(mu)}: leave mu at 0 for a tissue, whose modes come "
                             "from its neighbour table")
    modes = np.unique(data.mu)[::-1] if tissue else float(mu)
    if transport_dt is not None:
        check_positive("transport_dt", transport_dt)
        transport_dt = float(transport_dt)
    free = check_free(free, params0, noise, modes)
    max_steps = check_positive_int("max_steps", max_steps)
    check_positive("xtol", xtol)

    index = [_coordinate(n) for n in free]
    P = len(free)
    # A ratio's estimate is its forward rate over the fixed reverse one.
    divisor = np.array([_value(params0, noise, {"kpd": "kmd", "kp1": "km1", "kp2": "km2"}[
        ALIAS[n]]) if n in ALIAS else 1.0 for n in free])

    with jax.enable_x64(True):
        ops = _operators(_Model(data.images, bool(fast_noise), bool(switching), tissue,
                                transport_dt, bool(transport_noise)))
        base = _to64(params0)
        values = np.array([_value(params0, noise, n) for n in COORDS])
        mask = np.zeros(len(COORDS), bool)
        mask[index] = True
        theta0 = np.log(np.where(values > 0, values, 1.0))

        def args(arrays, mask=mask, values=values):
            return (base, jnp.asarray(values), jnp.asarray(mask), arrays,
                    jnp.asarray(data.dt), jnp.asarray(float(mu)))

        arrays = _arrays(data)
        # The expected information at the start: minus the Hessian of the log-likelihood of
        # data whose periodograms equal their expectation there.
        f0 = np.asarray(ops.spectrum(jnp.asarray(theta0), args(arrays)))[:data.omega.size]
        if not np.all(np.isfinite(f0) & (f0 > 0)):
            raise ParameterError(f"the spectrum is not finite and positive at the start values "
                                 f"of {', '.join(free)}: {params0!r}")
        expected = -_hessian(ops, theta0, args(_arrays(data, data.weight * f0)), index)
        flat = _flat(free, expected)
        if flat is not None:
            raise ParameterError(
                f"free parameters {', '.join(free)} are not identifiable together from the "
                f"spectrum: at the start values it stays the same to first order when {flat}; "
                "fix one of them or free fewer")

        ascent = _maximise(ops, theta0, args(arrays), index, max_steps, xtol)
        theta, value, info, steps = ascent.theta, ascent.value, -ascent.hessian, ascent.steps
        status, notes = ascent.status, []
        if status == "max_steps":
            notes.append(f"the maximiser stopped after {max_steps} steps before converging "
                         "(raise max_steps or start closer)")
        elif status == "failed":
            notes.append("the maximiser found no step that raises the log-likelihood (it is "
                         "not finite near the start, or the start is far off)")
        flat = _flat(free, info)
        p_hat, s2_hat = _assemble(base, jnp.asarray(values), jnp.asarray(mask),
                                  jnp.asarray(theta))
        estimates = np.exp(theta[index]) / divisor
        if flat is None:
            lam, vec, d = _scaled_eigen(info)
            cov = (vec / lam) @ vec.T / np.outer(d, d)
            log_err = np.sqrt(np.diag(cov))
            corr = cov / np.outer(log_err, log_err)
        else:
            if status == "success":
                status = "singular"
            notes.append(f"the information at the estimate is singular: the log-likelihood "
                         f"stays the same to second order when {flat}; no standard errors")
            cov = np.full((P, P), np.nan)
            log_err = np.full(P, np.nan)
            corr = np.full((P, P), np.nan)
        for i in range(P):
            for j in range(i + 1, P):
                if abs(corr[i, j]) > 0.99:
                    notes.append(f"{free[i]} and {free[j]} are {corr[i, j]:+.3f} correlated: "
                                 "the data fix mainly a combination of them")
        p_hat = jax.tree_util.tree_map(lambda v: np.asarray(v).item(), p_hat)
        rate = growth_rate(p_hat, modes)
        if rate >= 0:
            notes.append(f"at the estimate the steady state is unstable (rightmost root "
                         f"Re = {rate:.3g} >= 0): the linear-noise spectrum there is not that of "
                         "a stationary process (docs/model.md section 13)")
        prof = None
        if profile is not None and "tau" in free and status in ("success", "singular"):
            tau_err = log_err[free.index("tau")]
            prof = _profile(ops, args, arrays, values, mask, theta, tau_err, profile, value,
                            max_steps, xtol)
        s2_hat = float(s2_hat)
    result = FitResult(names=free, estimates=estimates, errors=estimates * log_err,
                       log_errors=log_err, correlation=corr, covariance=cov, loglik=value,
                       status=status, message="; ".join(notes) or "converged",
                       steps=steps, params=p_hat, noise=s2_hat, growth_rate=rate, profile=prof,
                       traces=int(data.lengths.size), bins=data.bins, dt=data.dt,
                       mu=modes, fast_noise=bool(fast_noise), switching=bool(switching),
                       transport_dt=transport_dt, transport_noise=bool(transport_noise))
    if throw and status != "success":
        raise ParameterError(f"fit of {', '.join(free)} did not succeed ({status}): "
                             f"{result.message}")
    return result


def _profile(ops: _Operators, args, arrays, values, mask, theta, tau_err, grid, best,
             max_steps, xtol) -> Profile:
    """Profile of tau around the estimate: the other free parameters re-maximised at each
    grid value (tau fixed there), walking outwards from the estimate, each start the
    previous solution."""
    k = COORDS.index("tau")
    tau_hat = float(np.exp(theta[k]))
    if np.ndim(grid) == 0:
        n = check_positive_int("profile", grid, least=3)
        spread = max(4.0 * float(tau_err), PROFILE_SPAN) if np.isfinite(tau_err) else \
            PROFILE_SPAN
        taus = tau_hat * np.exp(np.linspace(-spread, spread, n))
    else:
        taus = np.sort(np.asarray(grid, float))
        check_positive("profile", taus)
    held = mask.copy()
    held[k] = False
    index = list(np.flatnonzero(held))
    values = values.copy()
    out = np.empty(taus.size)
    centre = int(np.searchsorted(taus, tau_hat))
    for order in (range(centre, taus.size), range(centre - 1, -1, -1)):
        start = theta
        for i in order:
            values[k] = taus[i]
            a = args(arrays, held, values)
            if index:
                # A log-parameter off by 1e-5 changes the log-likelihood by ~1e-10 of its
                # curvature: far below the 1.92 that the interval is read at.
                ascent = _maximise(ops, start, a, index, max_steps, max(xtol, PROFILE_XTOL),
                                   final_hessian=False)
                start, out[i] = ascent.theta, ascent.value
            else:
                out[i] = float(ops.loglik(jnp.asarray(start), a))
    drop = 2.0 * (max(best, out.max()) - out)
    inside = drop <= CHI2_95
    lower = upper = float("nan")
    if inside.any():
        first, last = int(np.argmax(inside)), int(inside.size - 1 - np.argmax(inside[::-1]))
        if first > 0:
            lower = float(np.interp(CHI2_95, [drop[first], drop[first - 1]],
                                    [taus[first], taus[first - 1]]))
        if last < taus.size - 1:
            upper = float(np.interp(CHI2_95, [drop[last], drop[last + 1]],
                                    [taus[last], taus[last + 1]]))
    return Profile(tau=taus, loglik=out, interval=(lower, upper), level=0.95)


# --- synthetic data --------------------------------------------------------------------------

METHODS = ("gaussian", "ssa", "slow-scale")


@functools.lru_cache(maxsize=8)
def _spectrum_fn(images: int, fast_noise: bool, switching: bool,
                 transport_dt: float | None = None, transport_noise: bool = False):
    """:func:`sampled_spectrum` compiled, a function of (params, omega, dt, tail, mu, noise)."""
    return jax.jit(lambda p, w, dt, tail, mu, s2: sampled_spectrum(
        p, w, dt, noise=s2, mu=mu, fast_noise=fast_noise, switching=switching, images=images,
        tail=tail, transport_dt=transport_dt, transport_noise=transport_noise))


def autocovariance(params: KineticParams, dt: float, lags: int, *, noise: float = 0.0,
                   mu: float = 0.0, fast_noise: bool = True, switching: bool = True,
                   images: int = IMAGES, oversample: int = 8,
                   transport_dt: float | None = None,
                   transport_noise: bool = False) -> np.ndarray:
    """Autocovariance ``c_h = cov(x_m, x_{m+h})`` of the sampled trace, h = 0..lags-1 (host):
    the inverse Fourier transform of :func:`sampled_spectrum` on ``oversample * lags`` points
    of the band (its error is the autocovariance beyond that many lags, folded back)."""
    check_positive_int("lags", lags)
    size = 2 * oversample * max(lags, 16)
    omega = 2.0 * np.pi * np.arange(size // 2 + 1) / (size * dt)
    with jax.enable_x64(True):
        f = np.asarray(_spectrum_fn(images, bool(fast_noise), bool(switching), transport_dt,
                                    bool(transport_noise))(
            _to64(params), jnp.asarray(omega), jnp.asarray(float(dt)),
            jnp.asarray(alias_tail(omega, dt, images)), jnp.asarray(float(mu)),
            jnp.asarray(float(noise))))
    return np.fft.irfft(f, size)[:lags]


def _gaussian_samples(c: np.ndarray, count: int, key) -> np.ndarray:
    """``count`` exact zero-mean samples (count, len(c)) of the stationary Gaussian process
    with autocovariance ``c`` (circulant embedding)."""
    samples = c.size
    m = 2 * (samples - 1)
    eig = np.fft.fft(np.concatenate([c, c[-2:0:-1]])).real
    if eig.min() < -1e-8 * eig.max():
        raise ParameterError(f"the autocovariance over {samples} samples is not "
                             "embeddable (a negative circulant eigenvalue): the correlation "
                             "time is too long for the trace; use more samples")
    eig = np.maximum(eig, 0.0)
    pairs = -(-count // 2)
    z = np.asarray(jax.random.normal(key, (pairs, 2, m), jnp.float64)
                   if jax.config.read("jax_enable_x64") else
                   jax.random.normal(key, (pairs, 2, m)), float)
    y = np.fft.fft(np.sqrt(eig / m) * (z[:, 0] + 1j * z[:, 1]), axis=1)[:, :samples]
    return np.concatenate([y.real, y.imag])[:count]


def _steady_x(params: KineticParams) -> float:
    with jax.enable_x64(True):
        return float(steady_state(_model_params(_to64(params))).x)


def _check_noise(noise) -> None:
    check_finite("noise", noise)
    if noise < 0:
        raise ParameterError(f"noise must be >= 0 (a variance), got {plain(noise)}")


def synthetic_traces(params: KineticParams, dt: float, samples: int, count: int, key, *,
                     method: str = "gaussian", noise: float = 0.0, mu: float = 0.0,
                     fast_noise: bool = True, switching: bool = True,
                     burn: float | None = None,
                     progress: bool | None = False) -> np.ndarray:
    """``count`` independent stationary traces of x, ``samples`` samples every ``dt`` (host).

    Args:
        method: ``"gaussian"``: exact samples of the Gaussian process whose spectrum is
            :func:`sampled_spectrum` (circulant embedding of :func:`autocovariance`, about the
            steady state x*); ``"ssa"``: the exact delayed SSA of a lone cell
            (:func:`jaxtissue.ssa.simulate`, with T where N > 0), X / omega sampled after
            ``burn``; ``"slow-scale"``: the slow-scale SSA
            (:func:`jaxtissue.ssa.simulate_slow_scale`), whose promoter and sites are averaged
            over their fast law: its traces have no switching noise (fit them with
            ``switching=False``).
        noise: white measurement noise variance added to every sample.
        mu, fast_noise, switching: as for :func:`sampled_spectrum` (``"gaussian"`` only; the
            SSA is a lone cell with both noises by nature).
        burn: time simulated before the first sample (SSA; default 20 relaxation times of the
            steady state, at least 10 tau).
        progress: the SSA's progress bar.

    Returns:
        (count, samples) array.
    """
    check_positive("dt", dt)
    samples = check_positive_int("samples", samples, least=2)
    count = check_positive_int("count", count)
    if method not in METHODS:
        raise ParameterError(f"method must be one of {', '.join(map(repr, METHODS))}, got "
                             f"{method!r}")
    _check_noise(noise)
    key_data, key_noise = jax.random.split(key)
    p = params
    if method == "gaussian":
        c = autocovariance(p, dt, samples, mu=mu, fast_noise=fast_noise, switching=switching)
        x = _gaussian_samples(c, count, key_data) + _steady_x(p)
    else:
        lm = _model_params(p)
        with jax.enable_x64(True):
            ss = steady_state(_to64(lm))
        omega = float(p.omega)
        if burn is None:
            rate = abs(growth_rate(p))
            burn = max(10.0 * float(p.tau), 20.0 / max(rate, 1e-3))
        times = burn + dt * np.arange(samples)
        start = autorepressor_counts(p, X=round(float(ss.x) * omega),
                                     T=round(float(ss.theta) * omega))
        capacity = int(1.5 * float(p.A) * omega * float(p.tau)) + 16
        with_T = _has_t(p)
        if method == "ssa":
            net = autorepressor(p, with_T=with_T)
            rec = simulate(net, init_state(net, start, key_data, lanes=count, capacity=capacity),
                           ts=times, progress=progress)
        else:
            rec = simulate_slow_scale(p, start, key_data, count, ts=times, with_T=with_T,
                                      capacity=capacity, progress=progress)
        x = np.asarray(rec.counts[:, :, 0], float).T / omega
    if noise > 0:
        x = x + math.sqrt(noise) * np.asarray(jax.random.normal(key_noise, x.shape), float)
    return x


def synthetic_tissue_traces(params: KineticParams, nbrs: Neighbours, dt: float, samples: int,
                            count: int, key, *, noise: float = 0.0, fast_noise: bool = True,
                            switching: bool = True, transport_dt: float | None = None,
                            transport_noise: bool = False, decimals: int = 6) -> np.ndarray:
    """``count`` independent stationary recordings of every cell of a static tissue: exact
    samples (host) of the Gaussian process whose cross-spectral matrix is that of the linear
    noise, ``V diag(f(mu_k)) V^T`` (see :func:`tissue_periodograms`).

    Each mode's projection is drawn independently with its own spectrum
    (:func:`sampled_spectrum` on mode mu_k, options as there; ``noise`` is each cell's white
    measurement noise) and the cells are ``x* + V a``. For recordings of the stochastic tissue
    itself, run :func:`jaxtissue.coupled.run_coupled` (or ``jaxtissue run``) on a static mesh.

    Returns:
        (count, samples, C) array, cell c being row c of ``nbrs``.
    """
    check_positive("dt", dt)
    samples = check_positive_int("samples", samples, least=2)
    count = check_positive_int("count", count)
    _check_noise(noise)
    modes = spatial_modes(nbrs, decimals)
    keys = jax.random.split(key, modes.bin_mu.size)
    a = np.empty((count, samples, modes.mu.size))
    for b, mu in enumerate(modes.bin_mu):
        members = np.flatnonzero(modes.bin == b)
        c = autocovariance(params, dt, samples, noise=noise, mu=float(mu),
                           fast_noise=fast_noise, switching=switching,
                           transport_dt=transport_dt, transport_noise=transport_noise)
        draw = _gaussian_samples(c, count * members.size, keys[b])
        a[:, :, members] = draw.reshape(count, members.size, samples).transpose(0, 2, 1)
    return _steady_x(params) + a @ modes.vectors.T


__all__ = ["FREE_NAMES", "IMAGES", "FitResult", "Periodograms", "Profile", "alias_tail",
           "autocovariance", "check_free", "fast_variance", "fit", "fold", "growth_rate",
           "log_likelihood", "periodograms", "sampled_spectrum", "switching_noise",
           "synthetic_tissue_traces", "synthetic_traces", "tissue_periodograms"]
