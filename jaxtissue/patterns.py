"""Spatial patterns of per-cell fields on the tissue: synchrony, phase densities (the paper's
Fig. 5), correlation lengths, wavelengths and spiral cores.

Conventions: fields are frames first, ``(T, C)`` for T frames of C cell slots (a single frame
``(C,)`` is one frame); cell centres are ``(C, 2)`` (fixed) or ``(T, C, 2)`` (moving cells), in
the tissue's length unit (the side of the initial hexagon). An optional ``alive`` mask, (C,)
or (T, C), restricts every statistic to the alive cells: the values of dead slots (garbage,
NaN) are never read. A periodic ``box`` is ``(Lx, Ly)`` with ``None``, 0 or inf for an axis
that is not periodic; separations along a periodic axis are minimum images. Boxes, bin counts
and grid sizes are static (host values); everything else may be traced, so every function is
pure JAX and works under ``jit`` (pass the static arguments as static).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from functools import partial
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, ArrayLike, Bool, Float, Int, Real

from ._typing import Count
from .analysis import (MAX_DRIFT, MIN_CELLS, MIN_PERIODS, PEAK_FACTOR, REASONS, null_order,
                       order_parameters, window_phases)
from .errors import ParameterError
from .validation import check_positive, check_positive_int
from .tissue.mesh import Mesh

Box = tuple[float | None, float | None]


# --- input checks (host, static shapes) ---


def _frames(name: str, x, trailing: tuple[int, ...] = ()) -> Array:
    """``x`` as floats (T, C, *trailing), a missing frame axis added; ParameterError if not."""
    x = jnp.asarray(x)
    if not jnp.issubdtype(x.dtype, jnp.floating):
        x = x.astype(float)
    core = x.ndim - len(trailing)
    if core not in (1, 2) or x.shape[core:] != trailing:
        want = ", ".join(["T", "C"] + [str(t) for t in trailing])
        raise ParameterError(f"{name} must have shape ({want}) or ({want[3:]}), got {x.shape}")
    return x if core == 2 else x[None]


def _alive(alive, shape: tuple[int, int]) -> Array:
    """The mask as (T, C) bool for fields of ``shape``; all alive when None."""
    if alive is None:
        return jnp.ones(shape, bool)
    a = jnp.asarray(alive)
    if a.shape not in (shape, shape[1:]):
        raise ParameterError(f"alive must have shape {shape} or {shape[1:]}, got {a.shape}")
    return jnp.broadcast_to(a.astype(bool), shape)


def _centres(centres, shape: tuple[int, int]) -> Array:
    """Centres as (T, C, 2) or (1, C, 2) (fixed cells) matching fields of ``shape``."""
    c = _frames("centres", centres, (2,))
    if c.shape[1] != shape[1] or c.shape[0] not in (1, shape[0]):
        raise ParameterError(f"centres must have shape ({shape[1]}, 2) or {shape + (2,)}, "
                             f"got {jnp.shape(centres)}")
    return c


def _box(box) -> Box:
    """A periodic box as a static pair of periods, None for a non-periodic axis."""
    if box is None:
        return (None, None)
    if isinstance(box, jax.core.Tracer):
        raise ParameterError("box must be a concrete (Lx, Ly) pair (it is static), got a tracer")
    if len(box) != 2:
        raise ParameterError(f"box must be (Lx, Ly), got {box!r}")
    out = []
    for axis, length in zip("xy", box):
        if length is None:
            out.append(None)
            continue
        value = float(length)
        if math.isnan(value) or value < 0:
            raise ParameterError(f"box period along {axis} must be > 0, or None/0/inf for a "
                                 f"non-periodic axis, got {length!r}")
        out.append(value if 0 < value < math.inf else None)
    return tuple(out)


def periodic_box(mesh: Mesh) -> Box:
    """The ``box`` argument of this module for a concrete mesh: its periods, None if open."""
    lengths = np.asarray(mesh.box, dtype=float)
    return tuple(float(lengths[a]) if mesh.periodic[a] else None for a in range(2))


def _minimum_image(d: Float[Array, "*N 2"], box: Box) -> Float[Array, "*N 2"]:
    """Separations reduced to their minimum image along the periodic axes of ``box``."""
    axes = [d[..., a] if L is None else d[..., a] - L * jnp.round(d[..., a] / L)
            for a, L in enumerate(box)]
    return jnp.stack(axes, axis=-1)


def _removed_mean(x: Float[Array, "T C"], alive: Bool[Array, "T C"]) -> Float[Array, "T C"]:
    """Each frame minus its mean over alive cells; 0 in dead slots."""
    n = jnp.maximum(jnp.sum(alive, axis=-1, keepdims=True), 1)
    mean = jnp.sum(jnp.where(alive, x, 0.0), axis=-1, keepdims=True) / n
    return jnp.where(alive, x - mean, 0.0)


# --- phases: synchrony and densities ---


def order_parameter_series(phi: Float[ArrayLike, "..."],
                           alive: Bool[ArrayLike, "*_T _C"] | None = None
                           ) -> tuple[Float[Array, " T"], Float[Array, " T"]]:
    """Kuramoto order parameters of every frame over its alive cells.

    Args:
        phi: (T, C) phases (radians), frames first (the transpose of
            :func:`jaxtissue.analysis.phases` of (C, T) signals).
        alive: optional (T, C) or (C,) bool mask of the cells counted.

    Returns:
        (R1, R2), each (T,): ``|<e^{i phi}>|`` and ``|<e^{2 i phi}>|`` (NaN in a frame with
        no alive cell). R1 ~ 1: synchronised; R1 ~ 0 with R2 ~ 1: two anti-phase clusters;
        independent random phases give R1 of order 1/sqrt(C).
    """
    phi = jnp.asarray(phi)
    if phi.ndim != 2:
        raise ParameterError(f"phi must have shape (T, C), got {phi.shape}")
    return order_parameters(phi, axis=-1, alive=_alive(alive, phi.shape))


# Frames a stationary window must hold at least.
MIN_WINDOW_FRAMES = 16
# Relaxation times of the uniform state skipped before the window, when a rate is given.
SETTLE_TIMES = 5.0


class OrderSummary(NamedTuple):
    """Synchrony of a run's cells over a stationary window (:func:`order_summary`).

    Attributes:
        R1, R2: Kuramoto order parameters averaged over the middle half of the window (the
            FFT filter's edges left out); NaN where not defined (see ``reason``).
        R1_series, R2_series: (T,) per frame; NaN outside the window and where not defined.
        phi: (T, C) phases of every frame and cell slot; NaN likewise.
        null, null_sd: mean and standard deviation of R1 (and R2) for this many independent
            phases (:func:`jaxtissue.analysis.null_order`).
        cells: cells counted (the fewest alive in a frame of the window).
        window: (start, end) times of the window.
        omega: angular frequency of the window's oscillatory peak.
        peak_ratio: its power over the spectrum's continuum.
        drift: the change of the amplitude across the window (factor >= 1).
        reason: why R1 and R2 are not defined; empty where they are.
    """
    R1: float
    R2: float
    R1_series: np.ndarray
    R2_series: np.ndarray
    phi: np.ndarray
    null: float
    null_sd: float
    cells: int
    window: tuple[float, float]
    omega: float
    peak_ratio: float
    drift: float
    reason: str

    def record(self) -> dict:
        """The scalar fields as plain numbers (for run.json)."""
        return {"R1": self.R1, "R2": self.R2, "null": self.null, "null_sd": self.null_sd,
                "cells": self.cells, "window": list(self.window), "omega": self.omega,
                "peak_ratio": self.peak_ratio, "drift": self.drift,
                "defined": not self.reason, "reason": self.reason,
                "peak_factor": PEAK_FACTOR, "max_drift": MAX_DRIFT}


def order_summary(t: Float[ArrayLike, " _T"], x: Float[ArrayLike, "_T _C"],
                  alive: Bool[ArrayLike, "*_T _C"] | None = None, *, start: float | None = None,
                  relaxation_rate: float | None = None, peak_factor: float = PEAK_FACTOR,
                  max_drift: float = MAX_DRIFT, min_cells: int = MIN_CELLS) -> OrderSummary:
    """Order parameters of frames ``x`` (T, C) at evenly spaced times ``t`` over a stationary
    window (docs/model.md section 6): the phases come from the window only
    (:func:`jaxtissue.analysis.window_phases`: detrended, band-passed around the cells' common
    oscillatory peak), so a common rise or relaxation before it cannot read as synchrony.

    The window runs from ``start`` (default: the middle of the run; with
    ``relaxation_rate`` r > 0, the rate of the slowest relaxation of the uniform state, at
    least :data:`SETTLE_TIMES` / r after the first frame) to the last frame. R1 and R2 are
    NaN, with the reason, when the window holds fewer than :data:`MIN_WINDOW_FRAMES` frames,
    fewer than ``min_cells`` alive cells, no oscillatory peak, or an amplitude that changes by
    more than ``max_drift`` (a transient). Host code (numpy out)."""
    t = np.asarray(t, float)
    x = np.asarray(x, float)
    if x.ndim != 2 or t.shape != x.shape[:1]:
        raise ParameterError(f"x must have shape (T, C) with T = t.size = {t.size}, "
                             f"got {x.shape}")
    a = np.asarray(_alive(alive, x.shape))
    t0 = t[0] + 0.5 * (t[-1] - t[0]) if start is None else float(start)
    if relaxation_rate is not None and relaxation_rate > 0:
        t0 = max(t0, t[0] + SETTLE_TIMES / relaxation_rate)
    inside = t >= t0 - 1e-9 * max(1.0, abs(t0))
    nan = np.full(t.size, np.nan)
    cells = int(a[inside].sum(axis=1).min()) if inside.any() else int(a[-1].sum())
    null, null_sd = (float(v) for v in null_order(max(cells, 1)))
    window = (float(t[inside][0]), float(t[-1])) if inside.any() else (float(t0), float(t[-1]))

    def undefined(reason, omega=np.nan, ratio=np.nan, drift=np.nan):
        return OrderSummary(np.nan, np.nan, nan, nan.copy(), np.full(x.shape, np.nan), null,
                            null_sd, cells, window, float(omega), float(ratio), float(drift),
                            reason)

    n = int(inside.sum())
    if n < MIN_WINDOW_FRAMES:
        return undefined(f"the window from t = {t0:g} to {t[-1]:g} holds {n} frames (at "
                         f"least {MIN_WINDOW_FRAMES} needed): run longer")
    if cells < min_cells:
        return undefined(REASONS[3].format(cells=cells, min_cells=min_cells))
    xw, aw = x[inside], a[inside]
    # A slot dead at some frame of the window carries its nearest alive value there, so that
    # the filter sees no step; it is left out of every frame where it is dead.
    filled = np.where(aw, xw, np.nan)
    first = np.argmax(aw, axis=0)
    filled = np.where(np.isnan(filled), xw[first, np.arange(x.shape[1])][None, :], filled)
    dt = float(t[1] - t[0])
    wp = window_phases(jnp.asarray(filled.T), dt, peak_factor, max_drift)
    osc, code = wp.oscillation, int(wp.code)
    drift = float(wp.drift)
    steady = aw.all(axis=0)
    if code == 2 and min_cells <= steady.sum() < steady.size:
        # Cells born in the window hold a constant before their birth, which reads as a
        # growing amplitude: the drift is that of the cells alive throughout.
        drift = float(window_phases(jnp.asarray(filled[:, steady].T), dt, peak_factor,
                                    max_drift).drift)
        if drift <= max_drift:
            wp = window_phases(jnp.asarray(filled.T), dt, peak_factor, np.inf)
            code = int(wp.code)
    info = dict(omega=float(osc.omega), ratio=float(osc.ratio), drift=drift)
    if code:
        return undefined(REASONS[code].format(factor=peak_factor, ratio=info["ratio"],
                                              periods=MIN_PERIODS, drift=info["drift"],
                                              max_drift=max_drift), **info)
    phi = np.full(x.shape, np.nan)
    phi[inside] = np.asarray(wp.phi).T
    r1w, r2w = (np.asarray(r) for r in order_parameter_series(phi[inside], aw))
    R1, R2 = nan.copy(), nan.copy()
    R1[inside], R2[inside] = r1w, r2w
    # Within a period of either end of the window the band-pass filter wraps the other end
    # around: the frames there are not defined (the summary below is the middle half).
    edge = min(n // 2, int(np.ceil(2 * np.pi / max(info["omega"], 1e-300) / dt)))
    inner = np.flatnonzero(inside)
    for r in (R1, R2):
        r[inner[:edge]] = r[inner[len(inner) - edge:]] = np.nan
    mid = slice(n // 4, n - n // 4)
    return OrderSummary(float(r1w[mid].mean()), float(r2w[mid].mean()), R1, R2, phi, null,
                        null_sd, cells, window, info["omega"], info["ratio"], info["drift"], "")


def _check_bins(name: str, bins) -> int:
    return check_positive_int(name, bins)


def phase_distribution(phi: Real[ArrayLike, "*_T _C"], bins: Count = 36,
                       alive: Bool[ArrayLike, "*_T _C"] | None = None
                       ) -> tuple[Float[Array, " E"], Float[Array, "T B"]]:
    """Density of the cell phases in every frame (the paper's Fig. 5, one column per frame).

    Phases are wrapped into (-pi, pi] and counted in ``bins`` equal bins ``(e_k, e_{k+1}]``.

    Args:
        phi: (T, C) or (C,) phases (radians).
        bins: number of bins (static).
        alive: optional (T, C) or (C,) mask of the cells counted.

    Returns:
        (edges, density): edges (E,) = (bins + 1,) from -pi to pi; density (T, B) = (T, bins)
        per radian (T = 1 for (C,) phases), so that ``density.sum(-1) * (2 pi / bins) = 1``
        (0 in a frame with no alive cell).
    """
    bins = _check_bins("bins", bins)
    phi = _frames("phi", phi)
    mask = _alive(alive, phi.shape)
    width = 2.0 * np.pi / bins
    wrapped = np.pi - jnp.remainder(np.pi - phi, 2.0 * np.pi)  # in (-pi, pi]
    index = jnp.clip(jnp.ceil((wrapped + np.pi) / width).astype(jnp.int32) - 1, 0, bins - 1)
    frame = jnp.broadcast_to(jnp.arange(phi.shape[0])[:, None], phi.shape)
    counts = jnp.zeros((phi.shape[0], bins), phi.dtype).at[frame, index].add(
        mask.astype(phi.dtype))
    n = jnp.maximum(jnp.sum(mask, axis=-1, keepdims=True), 1)
    edges = jnp.linspace(-np.pi, np.pi, bins + 1, dtype=phi.dtype)
    return edges, counts / (n * width)


# --- spatial structure ---


def spatial_correlation(x: Real[ArrayLike, "*_T _C"], centres: Real[ArrayLike, "*_T _C 2"],
                        box: Sequence[float | None] | None = None, bins: Count = 32,
                        r_max: float | None = None, alive: Bool[ArrayLike, "*_T _C"] | None = None
                        ) -> tuple[Float[Array, " B"], Float[Array, " B"]]:
    """Pair correlation of a field against separation, normalised so that C(0) = 1.

    Each frame's field has its mean over alive cells removed and is divided by its standard
    deviation (frames with no variance are left out); then
    ``C(r) = sum_t sum_{i != j, |r_ij| in bin} z_i z_j / (number of those pairs)``, pooling the
    pairs of all frames (for fixed cells and mask, the mean of the frames' curves). Separations
    are minimum images along the periodic axes of ``box``.

    Args:
        x: (T, C) or (C,) field.
        centres: (C, 2) or (T, C, 2) cell centres (length units).
        box: periodic box (Lx, Ly), None/0/inf for an open axis (static).
        bins: number of radial bins of width ``r_max / bins`` (static).
        r_max: largest separation (length units); default half the shortest side of the
            tissue: the period of a periodic axis, the extent of the alive centres of an open
            one (in the first frame).
        alive: optional (T, C) or (C,) mask of the cells counted.

    Returns:
        (r, c): bin centres (bins,) and C(r) (bins,); NaN in a bin holding no pair.
    """
    bins = _check_bins("bins", bins)
    box = _box(box)
    x = _frames("x", x)
    mask = _alive(alive, x.shape)
    pos = _centres(centres, x.shape)
    if r_max is None:
        first = jnp.where(mask[0][:, None], pos[0], jnp.nan)
        extent = jnp.nanmax(first, axis=0) - jnp.nanmin(first, axis=0)
        r_max = 0.5 * jnp.min(jnp.stack([extent[a] if L is None else jnp.asarray(L, x.dtype)
                                         for a, L in enumerate(box)]))
    else:
        check_positive("r_max", r_max)
    return _correlation(x, mask, pos, r_max / bins, box, bins)


@partial(jax.jit, static_argnames=("box", "bins"))
def _correlation(x, mask, pos, width, box: Box, bins: int):
    """The pooled pair correlation of :func:`spatial_correlation` (checked inputs)."""
    z = _removed_mean(x, mask)
    var = jnp.sum(z * z, axis=-1) / jnp.maximum(jnp.sum(mask, axis=-1), 1)
    usable = var > 0
    z = z / jnp.sqrt(jnp.where(usable, var, 1.0))[:, None]
    not_self = ~jnp.eye(x.shape[1], dtype=bool)

    def frame(carry, t):
        p = jnp.where(mask[t][:, None], pos[t % pos.shape[0]], 0.0)
        d = _minimum_image(p[:, None, :] - p[None, :, :], box)
        r = jnp.sqrt(jnp.sum(d * d, axis=-1))
        index = jnp.floor(r / width).astype(jnp.int32)
        pair = mask[t][:, None] & mask[t][None, :] & not_self & (index < bins) & usable[t]
        index = jnp.where(pair, index, bins).ravel()
        num = jax.ops.segment_sum((z[t][:, None] * z[t][None, :]).ravel(), index, bins + 1)
        cnt = jax.ops.segment_sum(pair.ravel().astype(x.dtype), index, bins + 1)
        return (carry[0] + num[:bins], carry[1] + cnt[:bins]), None

    zeros = jnp.zeros(bins, x.dtype)
    (num, cnt), _ = jax.lax.scan(frame, (zeros, zeros), jnp.arange(x.shape[0]))
    r = (jnp.arange(bins, dtype=x.dtype) + 0.5) * width
    return r, jnp.where(cnt > 0, num / jnp.where(cnt > 0, cnt, 1.0), jnp.nan)


def correlation_length(r: Float[ArrayLike, " _B"], c: Float[ArrayLike, " _B"]) -> Float[Array, ""]:
    """Separation where a correlation curve first drops below 1/e (length units).

    Linear interpolation between the last sample above 1/e and the first below it; before the
    first sample the curve is taken as C(0) = 1 (the normalisation of
    :func:`spatial_correlation`). NaN samples (empty bins) are skipped. Returns inf when the
    curve never drops below 1/e within the samples (the length exceeds ``r[-1]``).
    """
    r, c = jnp.asarray(r), jnp.asarray(c)
    if r.ndim != 1 or r.shape != c.shape:
        raise ParameterError(f"r and c must be 1-D of the same length, got shapes {r.shape} "
                             f"and {c.shape}")
    level = np.exp(-1.0)
    finite = jnp.isfinite(c)
    below = finite & (c < level)
    k = jnp.argmax(below)
    slots = jnp.arange(r.shape[0])
    prev = jnp.max(jnp.where(finite & (slots < k), slots, -1))
    r0 = jnp.where(prev >= 0, r[jnp.maximum(prev, 0)], 0.0)
    c0 = jnp.where(prev >= 0, c[jnp.maximum(prev, 0)], 1.0)
    crossing = r0 + (c0 - level) / (c0 - c[k]) * (r[k] - r0)
    return jnp.where(jnp.any(below), crossing, jnp.inf)


def _wavenumbers(length: float | None, lambda_min: float, n_k: int) -> np.ndarray:
    """The k grid of one axis: the allowed 2 pi n / L of a periodic one, else 2 n_k + 1 points."""
    k_max = 2.0 * np.pi / lambda_min
    if length is not None:
        n = int(length // lambda_min)
        return 2.0 * np.pi * np.arange(-n, n + 1) / length
    return np.linspace(-k_max, k_max, 2 * n_k + 1)


def dominant_wavelength(x: Real[ArrayLike, "*_T _C"], centres: Real[ArrayLike, "*_T _C 2"],
                        box: Sequence[float | None] | None = None,
                        alive: Bool[ArrayLike, "*_T _C"] | None = None, lambda_min: float = 3.0,
                        n_k: Count = 128) -> Float[Array, ""]:
    """Wavelength of the strongest spatial Fourier mode of a field (length units).

    The structure factor ``S(k) = <|sum_i (x_i - <x>) e^{-i k.r_i}|^2>``, averaged over frames
    (sum over alive cells, mean over them removed per frame), is maximised over wavevectors
    with ``0 < |k| <= 2 pi / lambda_min``: along a periodic axis of length L only the allowed
    ``k = 2 pi n / L``; along an open axis a grid of ``2 n_k + 1`` points on which the peak is
    refined by a parabola through log S at it and its two neighbours. Returns ``2 pi / |k|``.

    Args:
        x: (T, C) or (C,) field.
        centres: (C, 2) or (T, C, 2) cell centres.
        box: periodic box (Lx, Ly), None/0/inf for an open axis (static).
        alive: optional (T, C) or (C,) mask of the cells counted.
        lambda_min: shortest wavelength considered (static); the default 3 is the Nyquist
            limit of unit hexagons (rows 1.5 apart); scale it with the cell size.
        n_k: grid points per half open axis (static): the resolution in k is
            ``2 pi / (lambda_min n_k)``, which should be well below 2 pi / (tissue extent).
    """
    check_positive("lambda_min", lambda_min)
    n_k = _check_bins("n_k", n_k)
    box = _box(box)
    x = _frames("x", x)
    mask = _alive(alive, x.shape)
    pos = _centres(centres, x.shape)
    kx, ky = (_wavenumbers(L, lambda_min, n_k) for L in box)
    return _strongest_mode(x, mask, pos, kx, ky, 2.0 * np.pi / lambda_min,
                           tuple(L is not None for L in box))


@partial(jax.jit, static_argnames=("k_max", "periodic"))
def _strongest_mode(x, mask, pos, kx, ky, k_max: float, periodic: tuple[bool, bool]):
    """The wavelength of :func:`dominant_wavelength` on the grid kx x ky (checked inputs)."""
    kx, ky = jnp.asarray(kx, x.dtype), jnp.asarray(ky, x.dtype)
    z = _removed_mean(x, mask)

    def frame(total, t):
        p = jnp.where(mask[t][:, None], pos[t % pos.shape[0]], 0.0)
        # e^{-i k.r} = e^{-i kx x} e^{-i ky y}: the 2-D sum is one (Kx, C) x (C, Ky) product.
        ex = jnp.exp(-1j * kx[:, None] * p[None, :, 0])
        ey = jnp.exp(-1j * ky[:, None] * p[None, :, 1])
        amplitude = ex @ (z[t][:, None] * ey.T)
        return total + jnp.abs(amplitude) ** 2, None

    s0 = jnp.zeros((kx.shape[0], ky.shape[0]), x.dtype)
    s, _ = jax.lax.scan(frame, s0, jnp.arange(x.shape[0]))
    k2 = kx[:, None] ** 2 + ky[None, :] ** 2
    in_band = (k2 > 0) & (k2 <= k_max ** 2 * (1 + 1e-6))
    s = jnp.where(in_band, s / x.shape[0], 0.0)
    ix, iy = jnp.unravel_index(jnp.argmax(s), s.shape)
    log_s = jnp.log(s + jnp.finfo(s.dtype).tiny)

    def refine(k, i, along):
        """The peak's k along one open axis, from a parabola through log S at i - 1, i, i + 1."""
        n = k.shape[0]
        lo, hi = jnp.maximum(i - 1, 0), jnp.minimum(i + 1, n - 1)
        pick = (lambda j: log_s[j, iy]) if along == 0 else (lambda j: log_s[ix, j])
        a, b, c = pick(lo), pick(i), pick(hi)
        curve = a - 2.0 * b + c
        inner = (i > 0) & (i < n - 1) & (curve < 0)
        shift = jnp.clip(0.5 * (a - c) / jnp.where(inner, curve, -1.0), -1.0, 1.0)
        return k[i] + jnp.where(inner, shift, 0.0) * (k[1] - k[0])

    peak_x = kx[ix] if periodic[0] else refine(kx, ix, 0)
    peak_y = ky[iy] if periodic[1] else refine(ky, iy, 1)
    return 2.0 * np.pi / jnp.sqrt(peak_x ** 2 + peak_y ** 2)


# --- spiral cores ---


def _wrapped(d):
    """Phase differences wrapped into [-pi, pi)."""
    return jnp.remainder(d + np.pi, 2.0 * np.pi) - np.pi


@jax.jit
def _winding_one(phi: Float[Array, " C"], mesh: Mesh) -> Int[Array, " V"]:
    n_v = mesh.vertices.shape[0]
    ring, sides = mesh.cell_vertices, mesh.cell_sides
    slots = jnp.arange(mesh.k_max)
    used = mesh.edge_mask & mesh.cell_alive[:, None]
    # Cell c's interior lies left of its CCW edges, so turning CCW about the vertex in slot k
    # one leaves c across the edge that ends there (slot k - 1): the next cell of the vertex's
    # ring. Every cell at a vertex contributes its one step, so summing the steps of all
    # incidences closes the loop, for any number of cells at the vertex, without sorting.
    incoming = jnp.where(slots == 0, sides[:, None] - 1, slots - 1)
    nxt = jnp.take_along_axis(mesh.cell_neighbours, jnp.maximum(incoming, 0), axis=1)
    cells = jnp.clip(nxt, 0, phi.shape[0] - 1)
    open_step = (nxt < 0) | ~mesh.cell_alive[cells]
    safe_phi = jnp.where(mesh.cell_alive, phi, 0.0)
    step = jnp.where(used & ~open_step, _wrapped(safe_phi[cells] - safe_phi[:, None]), 0.0)
    vertex = jnp.where(used, ring, n_v)
    total = jax.ops.segment_sum(step.ravel(), vertex.ravel(), n_v + 1)[:n_v]
    is_open = jax.ops.segment_max((used & open_step).ravel().astype(jnp.int32), vertex.ravel(),
                                  n_v + 1)[:n_v] > 0
    closed = mesh.vertex_alive & ~is_open
    return jnp.where(closed, jnp.round(total / (2.0 * np.pi)), 0).astype(jnp.int32)


def winding_numbers(phi: Float[ArrayLike, "*_T _C"], mesh: Mesh) -> Int[Array, "*T V"]:
    """Topological charge of the cell phases around every vertex (spiral cores).

    For each vertex, the wrapped phase differences (into [-pi, pi)) between consecutive cells
    sharing it, counter-clockwise, are summed and divided by 2 pi: +1 for a core about which
    the phase increases counter-clockwise, -1 for the reverse. The order comes from the
    mesh's rings (no geometry), so it holds across periodic seams and for vertices shared by
    any number of cells (3, or 4 and more after T1 transitions). Dead vertices and vertices
    whose ring of alive cells is not closed (open or pinned boundaries) get 0.

    Args:
        phi: (C,) or (T, C) phases (radians) of the mesh's cell slots; dead slots are ignored.
        mesh: the tissue (one mesh for every frame; for a moving tissue ``vmap`` over frames
            and stacked meshes).

    Returns:
        (V,) or (T, V) int32 winding numbers.
    """
    phi = jnp.asarray(phi)
    n_c = mesh.cell_sides.shape[0]
    if phi.ndim not in (1, 2) or phi.shape[-1] != n_c:
        raise ParameterError(f"phi must have shape ({n_c},) or (T, {n_c}) for a mesh of "
                             f"{n_c} cell slots, got {phi.shape}")
    if phi.ndim == 1:
        return _winding_one(phi, mesh)
    return jax.vmap(_winding_one, in_axes=(0, None))(phi, mesh)


def count_cores(winding: Int[ArrayLike, "*T V"]) -> tuple[Int[Array, "*T"], Int[Array, "*T"]]:
    """(n_plus, n_minus): the number of vertices of positive and of negative winding (per
    frame for (T, V) input)."""
    w = jnp.asarray(winding)
    if w.ndim not in (1, 2):
        raise ParameterError(f"winding must have shape (V,) or (T, V), got {w.shape}")
    return jnp.sum(w > 0, axis=-1), jnp.sum(w < 0, axis=-1)
