"""Analysis of trajectories: power spectra (Welch, linear noise), peaks, phases, order parameters.

Conventions: frequencies are ANGULAR (omega = 2 pi f, in radians per unit time); a spectrum is
one-sided, so that ``integral_0^{omega_Nyquist} power d omega = variance`` of the signal.
Functions on arrays are pure JAX (jit, vmap) and batch over leading axes; :func:`find_peaks`
is host code (numpy), because the number of peaks is data-dependent.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, ArrayLike, Bool, Float, Int

from .bifurcation import characteristic, linearise
from .errors import ParameterError
from .kinetics import steady_state
from .params import KineticParams
from .validation import check_nonnegative, check_positive


def _segment_samples(dt: float, segment_length: float, n: int, overlap: float) -> tuple[int, int]:
    """(samples per segment, hop) of a Welch split, validated."""
    check_positive("dt", dt)
    check_positive("segment_length", segment_length)
    if not 0.0 <= overlap < 1.0:
        raise ParameterError(f"overlap must be in [0, 1), got {overlap!r}")
    m = int(round(segment_length / dt))
    if m < 4:
        raise ParameterError(f"segment_length must span at least 4 samples of dt={dt!r}, "
                             f"got {segment_length!r}")
    if m > n:
        raise ParameterError(f"segment_length={segment_length!r} ({m} samples) is longer than "
                             f"the signal ({n} samples)")
    return m, max(1, m - int(round(overlap * m)))


def check_finite_signal(name: str, x) -> None:
    """ParameterError naming the first NaN or infinite sample of a concrete array (a traced
    one is not checked: the check needs its values on the host)."""
    if isinstance(x, jax.core.Tracer):
        return
    bad = ~np.isfinite(np.asarray(x))
    if bad.any():
        where = tuple(int(i) for i in np.argwhere(bad)[0])
        raise ParameterError(f"{name} holds {int(bad.sum())} non-finite values, the first at "
                             f"index {where}: {np.asarray(x)[where]!r}")


def welch(x: Float[ArrayLike, "... T"], dt: float, segment_length: float, overlap: float = 0.5,
          axis: int = -1, average: bool = False
          ) -> tuple[Float[Array, " F"], Float[Array, "... F"]]:
    """Welch power spectrum in angular frequency.

    The signal is cut into segments of ``round(segment_length / dt)`` samples overlapping by
    ``overlap``; each has its mean removed, is multiplied by a periodic Hann window w and
    Fourier transformed; the periodograms are averaged over segments. Normalisation: one-sided
    density per unit angular frequency,
    ``power_k = c_k dt |sum_n w_n x_n e^{-2 pi i k n / M}|^2 / (2 pi sum_n w_n^2)`` with
    ``c_k = 2`` except at 0 and Nyquist (1), so that for each segment
    ``sum_k power_k d omega = sum_n w_n^2 x_n^2 / sum_n w_n^2`` (Parseval): the integral of the
    spectrum is the (window-weighted) variance. Same as ``scipy.signal.welch(...,
    scaling="density")`` divided by 2 pi. As a density estimate the 0 and Nyquist bins hold
    half the value (they cover half a bin), and the lowest bins feel the mean removal.

    Args:
        x: signals, time along ``axis``, any leading (lane, seed) axes.
        dt: sampling interval (time units).
        segment_length: segment duration (time units; static, rounded to whole samples).
        overlap: fraction of a segment shared with the next one, in [0, 1).
        axis: the time axis of x.
        average: also average over all other axes (an ensemble mean), returning shape (F,).

    Returns:
        (omega, power): omega (F,) = 2 pi k / (M dt), k = 0..M/2; power (..., F).
    """
    x = jnp.moveaxis(jnp.asarray(x), axis, -1)
    check_finite_signal("x", x)
    m, hop = _segment_samples(dt, segment_length, x.shape[-1], overlap)
    n_seg = 1 + (x.shape[-1] - m) // hop
    idx = np.arange(n_seg)[:, None] * hop + np.arange(m)[None, :]
    seg = x[..., idx]  # (..., S, M)
    seg = seg - seg.mean(axis=-1, keepdims=True)
    w = (0.5 - 0.5 * np.cos(2.0 * np.pi * np.arange(m) / m)).astype(seg.dtype)
    spec = jnp.abs(jnp.fft.rfft(seg * w, axis=-1)) ** 2
    scale = np.full(m // 2 + 1, 2.0)
    scale[0] = 1.0
    if m % 2 == 0:
        scale[-1] = 1.0
    power = spec.mean(axis=-2) * (scale * dt / (2.0 * np.pi * np.sum(w.astype(float) ** 2)))
    if average:
        power = power.reshape(-1, power.shape[-1]).mean(axis=0)
    omega = 2.0 * np.pi * np.fft.rfftfreq(m, dt)
    return jnp.asarray(omega, power.dtype), power.astype(seg.dtype)


def lna_spectrum(params: KineticParams, omega: Float[ArrayLike, "*F"]) -> Float[Array, "*F"]:
    """Linear-noise spectrum of the lone cell's monomer concentration x = X / omega_size.

    About the steady state x* (theta = 0, no T), the slow variable is the total protein
    ``x + 2 delta x^2`` (fast dimerisation and promoter binding in equilibrium, docs/model.md 3), so
    the fluctuation obeys ``g dx/dt = -B dx - p dx(t - tau) + xi(t)``, where xi is the shot noise
    of the two slow reactions that change it, delayed production (rate A/(1 + K x*^2) = B x*)
    and degradation (B x*): ``<xi(t) xi(t')> = 2 B x* / Omega delta(t - t')`` with Omega the
    system size ``params.omega``. Hence, in this module's normalisation (one-sided, per unit
    angular frequency, integral = variance of x),

        P(omega) = 2 B x* / (pi Omega |i omega g + B + p e^{-i omega tau}|^2).

    The noise of the fast reactions (dimerisation, promoter switching) is neglected: it is
    white at the frequencies that matter and small. For counts X multiply by Omega^2.
    Works under jit, vmap and grad; call inside ``jax.enable_x64(True)`` for float64.
    """
    x_star = steady_state(params, lone=True).x
    J0, J1, _ = linearise(params, lone=True)
    g = -params.B / J0[0, 0]
    omega = jnp.asarray(omega)
    d = jax.vmap(lambda w: g * characteristic(1j * w, J0, J1, params.tau))(omega.ravel())
    level = 2.0 * params.B * x_star / (jnp.pi * params.omega)
    return (level / jnp.abs(d) ** 2).reshape(omega.shape)


def find_peaks(omega: Float[ArrayLike, " F"], power: Float[ArrayLike, " F"],
               min_prominence: float = 0.5, log: bool = True, max_peaks: int | None = None,
               error: Float[ArrayLike, " F"] | None = None, k: float = 4.0) -> np.ndarray:
    """Frequencies of the peaks of a spectrum, ascending (host code, numpy).

    A peak is a strict local maximum whose prominence (its height above the higher of the two
    lowest points separating it from a higher peak or the ends, its local baseline) is at least
    ``min_prominence``, measured in decades of power when ``log`` (the default: harmonics are
    orders of magnitude below the fundamental) or in power units otherwise. With ``error``, the
    standard error of ``power`` per frequency (e.g. from independent seeds), a peak must also
    be significant: its prominence at least ``k`` standard errors of the difference between
    the peak and its baseline (errors combined in quadrature; in log units ``error / (power ln
    10)``). With independent Gaussian errors, ``k = 4`` lets a noise bump through with a
    probability of ~3e-5 per frequency. Each peak's frequency is refined by a parabola through
    the three samples around the maximum (of log10 power when ``log``).

    Args:
        omega: (F,) equally spaced frequencies.
        power: (F,) spectrum (positive when ``log``).
        min_prominence: least prominence (decades or power units).
        max_peaks: keep only the most prominent ones.
        error: optional (F,) standard error of ``power``.
        k: least prominence in standard errors (with ``error``).

    Returns:
        (P,) refined peak frequencies.
    """
    check_nonnegative("min_prominence", min_prominence)
    check_nonnegative("k", k)
    w = np.asarray(omega, dtype=float)
    y = np.asarray(power, dtype=float)
    if w.shape != y.shape or w.ndim != 1:
        raise ParameterError(f"omega and power must be 1-D of the same length, got shapes "
                             f"{w.shape} and {y.shape}")
    e = np.zeros_like(y) if error is None else np.asarray(error, dtype=float)
    if e.shape != y.shape or np.any(~np.isfinite(e)) or np.any(e < 0):
        raise ParameterError(f"error must be finite, >= 0 and of shape {y.shape}")
    if log:
        if np.any(y <= 0):
            raise ParameterError("power must be > 0 for log-scale peak finding")
        e = e / (y * np.log(10.0))
        y = np.log10(y)
    n = y.size
    found = []
    for i in range(1, n - 1):
        if not (y[i] > y[i - 1] and y[i] >= y[i + 1]):
            continue
        left = i
        left_min = i
        while left > 0 and y[left - 1] <= y[i]:
            left -= 1
            left_min = left if y[left] < y[left_min] else left_min
        right = i
        right_min = i
        while right < n - 1 and y[right + 1] <= y[i]:
            right += 1
            right_min = right if y[right] < y[right_min] else right_min
        base = left_min if y[left_min] > y[right_min] else right_min
        prominence = y[i] - y[base]
        if prominence >= min_prominence and prominence >= k * np.hypot(e[i], e[base]):
            a, b, c = y[i - 1], y[i], y[i + 1]
            denom = a - 2.0 * b + c
            shift = 0.5 * (a - c) / denom if denom != 0 else 0.0
            found.append((prominence, w[i] + shift * (w[i + 1] - w[i])))
    if max_peaks is not None:
        found = sorted(found, reverse=True)[:max_peaks]
    return np.sort(np.array([f for _, f in found], dtype=float))


# --- phases and order parameters over a stationary window ---

# An oscillation is a peak of the cells' mean periodogram at least this many times above the
# spectrum's continuum (the higher of the median powers over an octave on each side of it,
# outside the peak's Hann main lobe). Independent noise averaged over C >= 8 cells crosses it
# with a probability below ~1e-3 per spectrum; a relaxation (a spectrum falling from zero
# frequency) and white noise do not reach it.
PEAK_FACTOR = 4.0
# The window must hold at least this many periods of the peak (the peak's bin index).
MIN_PERIODS = 4
# The amplitude may change by at most this factor between the first and the last third of the
# window; a larger change is a decaying (or growing) transient, not a stationary state.
MAX_DRIFT = 2.0
# Fewer cells than this give no order parameter (R1 of C cells scatters by ~0.5 / sqrt(C)).
MIN_CELLS = 8

# Why an order parameter is not defined, by the code of :class:`Oscillation`.
REASONS = {
    0: "",
    1: "no oscillation in the window: the cells' spectrum has no peak {factor:g} times above "
       "its continuum (peak/continuum = {ratio:.3g}) with at least {periods} periods in the "
       "window",
    2: "not stationary: the amplitude changes by a factor {drift:.3g} (more than "
       "{max_drift:g}) across the window (a transient)",
    3: "too few cells: {cells} alive (at least {min_cells} needed)",
}


def detrend(x: Float[ArrayLike, "... T"]) -> Float[Array, "... T"]:
    """Each signal minus its least-squares straight line (mean and slope) along the last axis."""
    x = jnp.asarray(x)
    n = x.shape[-1]
    s = jnp.arange(n, dtype=x.dtype) - (n - 1) / 2.0
    mean = x.mean(axis=-1, keepdims=True)
    slope = jnp.sum((x - mean) * s, axis=-1, keepdims=True) / jnp.sum(s * s)
    return x - mean - slope * s


class Oscillation(NamedTuple):
    """The oscillatory peak of a group of signals (:func:`oscillation`); scalars.

    Attributes:
        omega: the peak's angular frequency (its bin's).
        band: (low, high) pass band, ``(0.5, 1.5) * omega`` widened by a quarter bin.
        ratio: the peak's power over the spectrum's continuum there.
        code: 0 where the peak is an oscillation (ratio >= ``peak_factor``, at least
            :data:`MIN_PERIODS` periods in the signal), else 1 (keys of :data:`REASONS`).
    """
    omega: Float[Array, ""]
    band: Float[Array, " 2"]
    ratio: Float[Array, ""]
    code: Int[Array, ""]


def oscillation(x: Float[ArrayLike, "... T"], dt: float, peak_factor: float = PEAK_FACTOR
                ) -> Oscillation:
    """The oscillatory peak of the mean periodogram of detrended signals (time last).

    Every signal is detrended (:func:`detrend`) and Hann-tapered; the periodograms are averaged
    over all leading axes. At each bin k >= :data:`MIN_PERIODS` that is a local maximum, the
    continuum is the higher of the median powers over bins ``[k/2, k-3]`` and ``[k+3, 2k]``
    (an octave each side, outside the taper's main lobe of +-2 bins). A trend or a relaxation (power falling away from zero
    frequency) and white noise give ratios near or below 1, a sustained oscillation ratios of
    hundreds. The peak is the tallest bin whose ratio reaches ``peak_factor`` (the highest
    ratio where none does, with code 1). Pure JAX (jit, vmap)."""
    check_positive("dt", dt)
    x = detrend(x)
    n = x.shape[-1]
    w = 0.5 - 0.5 * jnp.cos(2.0 * jnp.pi * jnp.arange(n) / n)
    p = jnp.abs(jnp.fft.rfft(x * w, axis=-1)) ** 2
    p = p.reshape(-1, p.shape[-1]).mean(axis=0)
    f = p.size
    k = np.arange(f)
    j = k[None, :]
    lo = np.minimum(k // 2, k - 3)[:, None]
    left = (j >= np.maximum(lo, 1)) & (j <= k[:, None] - 3)
    right = (j >= k[:, None] + 3) & (j <= 2 * k[:, None]) & (j < f)
    med = [jnp.nanmedian(jnp.where(m, p[None, :], jnp.nan), axis=1) for m in (left, right)]
    continuum = jnp.fmax(jnp.nan_to_num(med[0], nan=0.0), jnp.nan_to_num(med[1], nan=0.0))
    local = np.zeros(f, bool)
    local[MIN_PERIODS:f - 1] = True
    peak = jnp.asarray(local) & (p >= jnp.roll(p, 1)) & (p >= jnp.roll(p, -1))
    ratio = jnp.where(peak & (continuum > 0), p / jnp.where(continuum > 0, continuum, 1.0), 0.0)
    passed = ratio >= peak_factor
    # The tallest peak that stands out; with none, the most prominent one (for the report).
    best = jnp.where(jnp.any(passed), jnp.argmax(jnp.where(passed, p, -1.0)), jnp.argmax(ratio))
    d_omega = 2.0 * jnp.pi / (n * dt)
    omega = best * d_omega
    code = jnp.where(passed[best], 0, 1)
    # The band's edges sit a quarter bin outside (0.5, 1.5) omega, never on a bin, so that
    # rounding cannot decide whether an edge bin is kept.
    band = jnp.stack([0.5 * omega - 0.25 * d_omega, 1.5 * omega + 0.25 * d_omega])
    return Oscillation(omega, band, ratio[best], code)


def _analytic(x: Float[Array, "... T"], dt: float, band) -> Array:
    """The analytic signal of each detrended signal band-passed to ``band`` (one FFT step:
    bins outside the band and at negative frequencies zeroed, positive ones doubled)."""
    n = x.shape[-1]
    omega = 2.0 * jnp.pi * jnp.fft.fftfreq(n, dt)
    keep = (omega >= band[0]) & (omega <= band[1]) & (omega > 0)
    spec = jnp.fft.fft(detrend(x), axis=-1)
    return jnp.fft.ifft(jnp.where(keep, 2.0 * spec, 0.0), axis=-1)


def phases(x: Float[ArrayLike, "... T"], dt: float,
           band: tuple[float, float] | None = None,
           peak_factor: float = PEAK_FACTOR) -> Float[Array, "... T"]:
    """Oscillation phase of each signal (docs/model.md section 6), in radians in (-pi, pi].

    The detrended signal (:func:`detrend`) is band-pass filtered and turned into its analytic
    signal (the FFT Hilbert transform); the phase is its angle, so a pure sinusoid
    ``cos(omega t + phi0)`` gives ``omega t + phi0``. Phases describe the whole span of ``x``:
    give it a stationary window (:func:`order_summary` chooses one).

    Args:
        x: signals with time along the last axis (any leading cell/seed axes).
        dt: sampling interval (time units).
        band: (low, high) angular-frequency pass band. Default: ``(0.5, 1.5)`` times the
            oscillatory peak of the periodogram averaged over all signals
            (:func:`oscillation`), so every cell gets the same filter and phase differences are
            not distorted (under ``vmap`` each mapped slice is its own ensemble); where that
            spectrum has no oscillatory peak the phases are NaN (a constant, a trend or noise
            has no phase).
        peak_factor: least peak/continuum ratio of an oscillation (default band only).
    """
    check_positive("dt", dt)
    x = jnp.asarray(x)
    if band is None:
        osc = oscillation(x, dt, peak_factor)
        return jnp.where(osc.code == 0, jnp.angle(_analytic(x, dt, osc.band)), jnp.nan)
    lo, hi = band
    if not 0.0 <= lo < hi:
        raise ParameterError(f"band must be (low, high) with 0 <= low < high, got {band!r}")
    return jnp.angle(_analytic(x, dt, (lo, hi)))


def null_order(cells) -> tuple[float, float]:
    """(mean, standard deviation) of R1 (and of R2) for ``cells`` independent uniform phases:
    ``sqrt(pi / (4 C))`` and ``sqrt((4 - pi) / (4 C))`` (the Rayleigh law of |sum e^{i phi}|
    for large C)."""
    c = np.asarray(cells, float)
    with np.errstate(divide="ignore"):
        return np.sqrt(np.pi / (4.0 * c)), np.sqrt((4.0 - np.pi) / (4.0 * c))


class WindowPhases(NamedTuple):
    """Phases over a stationary window and what decides whether they mean anything
    (:func:`window_phases`).

    Attributes:
        phi: (..., W) phases of the window's samples (NaN where ``code != 0``).
        oscillation: the window's oscillatory peak (:class:`Oscillation`).
        drift: the factor by which the amplitude changes between the first and the last
            third of the window (median over signals; >= 1).
        code: 0 if defined, else the key of :data:`REASONS` (1: no oscillation, 2: a transient).
    """
    phi: Float[Array, "... W"]
    oscillation: Oscillation
    drift: Float[Array, ""]
    code: Int[Array, ""]


def window_phases(x: Float[ArrayLike, "... W"], dt: float, peak_factor: float = PEAK_FACTOR,
                  max_drift: float = MAX_DRIFT) -> WindowPhases:
    """Phases of signals over one window (time last), band-passed around their common
    oscillatory peak, with the checks that say whether they are defined: an oscillatory peak
    (:func:`oscillation`) and a stationary amplitude (the median over signals of the ratio of
    the detrended signal's root mean square over the last and the first third of the window
    may differ from 1 by at most a factor ``max_drift``). Pure JAX (jit, vmap)."""
    x = jnp.asarray(x)
    osc = oscillation(x, dt, peak_factor)
    z = _analytic(x, dt, osc.band)
    # The amplitude's drift from the detrended signal itself: the FFT filter's wrap-around
    # smears an envelope over the whole window.
    d = detrend(x).reshape(-1, x.shape[-1])
    third = max(1, x.shape[-1] // 3)
    first, last = (jnp.sqrt(jnp.mean(d[:, s] ** 2, axis=1))
                   for s in (slice(0, third), slice(-third, None)))
    log_ratio = jnp.median(jnp.log(last / first))
    drift = jnp.where(jnp.isfinite(log_ratio), jnp.exp(jnp.abs(log_ratio)), jnp.inf)
    code = jnp.where(osc.code != 0, 1, jnp.where(drift > max_drift, 2, 0))
    return WindowPhases(jnp.where(code == 0, jnp.angle(z), jnp.nan), osc, drift, code)


def order_parameters(phi: Float[ArrayLike, "..."], axis: int = 0,
                     alive: Bool[ArrayLike, "..."] | None = None
                     ) -> tuple[Float[Array, "..."], Float[Array, "..."]]:
    """Kuramoto order parameters over cells: ``R1 = |<e^{i phi}>|``, ``R2 = |<e^{2 i phi}>|``.

    R1 near 1: phase-locked (synchronised); R1 near 0 with R2 near 1: two anti-phase clusters.
    C independent phases give both ``sqrt(pi / (4 C))`` on average (:func:`null_order`). NaN
    phases (a signal without an oscillation, :func:`phases`) give NaN.

    Args:
        phi: phases (radians), cells along ``axis`` (e.g. (C, T) from :func:`phases`).
        axis: the cell axis averaged over.
        alive: optional bool mask broadcastable to ``phi``: the mean runs over alive cells only,
            and the phases of the others (dead slots, possibly NaN) are never read. Where no
            cell is alive both order parameters are NaN.
    """
    phi = jnp.asarray(phi)
    mask = jnp.ones(phi.shape, bool) if alive is None else jnp.broadcast_to(alive, phi.shape)
    n = jnp.sum(mask, axis=axis)
    # where() on the exponentials, not on the sum, so that a NaN phase of a dead slot stays out.
    z1 = jnp.sum(jnp.where(mask, jnp.exp(1j * phi), 0.0), axis=axis) / n
    z2 = jnp.sum(jnp.where(mask, jnp.exp(2j * phi), 0.0), axis=axis) / n
    return jnp.abs(z1), jnp.abs(z2)
