"""Power spectrum of the stochastic lone cell (paper Fig. 2b), beside its linear-noise spectrum.

An ensemble of independent lanes (seeds) of the lone-cell auto-repressor (no T) is run with the
exact delayed SSA (or the slow-scale SSA, :mod:`jaxtissue.ssa.slow_scale`), X / omega is
recorded every ``dt``, the first ``t_drop`` is discarded, and the Welch spectra
(:func:`jaxtissue.analysis.welch`) are averaged over lanes. The ensemble is split into
``groups`` independent sub-ensembles; the fundamental omega_1 (the dominant peak) of each
group's spectrum gives the statistical uncertainty of omega_1 (standard error of the group mean).

The exact SSA's lanes are split over the devices JAX sees (:mod:`jaxtissue.devices`) and, in a
group of processes (:func:`jaxtissue.devices.init_processes`), over the processes, whose
counts are gathered before the spectra: every lane keeps its own random stream, so the result
is the same, bit for bit, on any number of devices and processes.
"""

from __future__ import annotations

from pathlib import Path
from typing import NamedTuple

import jax
import numpy as np

from . import devices as dv
from .analysis import find_peaks, lna_spectrum, welch
from .bifurcation import steady_state_summary
from .cost import phase
from .errors import ParameterError
from .params import KineticParams, as_float64
from .validation import check_nonnegative, check_option, check_positive, check_positive_int, plain
from .kinetics import lna_params
from .ssa.driver import simulate
from .ssa.engine import init_state, lane_axes
from .ssa.network import AUTOREPRESSOR_SPECIES, autorepressor, autorepressor_counts
from .ssa.slow_scale import simulate_slow_scale

SSA_METHODS = ("exact", "slow-scale")

# Jitted: evaluated eagerly, its bisection for x* cost ~1.2 s per call, which was half the
# time of a whole slow-scale spectrum.
_lna_spectrum = jax.jit(lna_spectrum)


class SpectrumResult(NamedTuple):
    """Ensemble spectrum of the lone cell.

    Attributes:
        omega: (F,) angular frequencies (rad per time unit).
        power: (F,) Welch spectrum of X / omega_size, averaged over all lanes.
        power_lna: (F,) linear-noise spectrum at the same frequencies (of :func:`lna_params`).
        power_slow: (F,) Welch spectrum of the total protein (X + 2 XD + 2 D1) / omega_size
            divided by g^2 (g = 1 + 4 c x*): the slow variable the LNA describes. The monomer
            X also carries the fast dimerisation noise (correlation time ~1/(kmd + 4 kpd x*)),
            which sampling at ``dt`` aliases into a flat floor under ``power``.
        peaks: (P,) peak frequencies of ``power``, ascending: prominent and significant against
            the spread of the lanes.
        omega1_groups: (G,) fundamental (dominant peak) of each independent group's spectrum.
        omega1: mean of ``omega1_groups``; omega1_err: its standard error.
        lna_peak: frequency of the LNA spectrum's maximum.
        events: total events simulated.
        lane_power: (seeds, F) each lane's Welch spectrum.
        resolved: whether the ensemble resolves the fundamental (:func:`spectrum_peaks`).
        note: why not (empty where it does).
    """

    omega: np.ndarray
    power: np.ndarray
    power_lna: np.ndarray
    power_slow: np.ndarray
    peaks: np.ndarray
    omega1_groups: np.ndarray
    omega1: float
    omega1_err: float
    lna_peak: float
    events: int
    lane_power: np.ndarray
    resolved: bool = True
    note: str = ""


def dominant_peak(omega, power, half_width: int = 4, skip: int = 2) -> float:
    """Frequency of a spectrum's dominant peak: the vertex of a parabola fitted (least squares)
    to log power over ``half_width`` bins either side of the largest value above the lowest
    ``skip`` bins (which feel the mean removal). Fitting several bins, rather than three,
    keeps the estimate stable on a broad, noisy peak."""
    w = np.asarray(omega, float)
    y = np.log(np.asarray(power, float))
    i = skip + int(np.argmax(y[skip:-1]))
    sl = slice(max(i - half_width, 1), min(i + half_width + 1, y.size))
    c2, c1, _ = np.polyfit(w[sl], y[sl], 2)
    return float(-c1 / (2 * c2)) if c2 < 0 else float(w[i])


def check_spectrum_options(*, seeds: int, t1: float, t_drop: float, dt: float, segment: float,
                           groups: int) -> None:
    """Validate the ensemble's sizes and times (ParameterError naming the argument and a plain
    number)."""
    for name, value in (("`t1`", t1), ("`dt`", dt), ("`segment`", segment)):
        check_positive(name, value)
    check_nonnegative("`t_drop`", t_drop)
    check_positive_int("`seeds`", seeds)
    check_positive_int("`groups`", groups)
    if seeds % groups:
        raise ParameterError(f"`groups` must be a positive divisor of `seeds`={seeds}, got "
                             f"{plain(groups)}")
    if not t_drop < t1:
        raise ParameterError(f"`t_drop` must be below `t1`={plain(t1)}, got {plain(t_drop)}")
    if not segment < t1 - t_drop:
        raise ParameterError(f"`segment` must be shorter than the recorded span `t1` - `t_drop` "
                             f"= {t1 - t_drop:g}, got {plain(segment)}")
    if segment < 4 * dt:
        raise ParameterError(f"`segment` must hold at least 4 samples of `dt`={plain(dt)}, got "
                             f"{plain(segment)}")


def memory_need(params: KineticParams, *, seeds: int, t1: float, t_drop: float, dt: float,
                segment: float) -> float:
    """Bytes the ensemble needs: the recorded counts (int32, then float64 copies of X and of
    the total protein), each lane's queue and its Welch spectrum."""
    species = len(autorepressor(params, with_T=False).species)
    samples = int((t1 - t_drop) / dt) + 1
    capacity = 1.5 * float(params.A) * float(params.omega) * float(params.tau) + 16
    freqs = int(segment / dt) // 2 + 1
    return seeds * (samples * (12 * species + 16) + 8 * capacity + 8 * freqs)


def _lane_spectra(counts: np.ndarray, omega_size: float, dt: float, segment: float
                  ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(omega (F,), Welch spectra (L, F) of x = X / omega and of the total protein (X + 2 XD
    + 2 D1) / omega) of lanes' counts (L, T, S) sampled every ``dt``."""
    col = AUTOREPRESSOR_SPECIES.index
    c = np.asarray(counts).astype(float) / omega_size
    x = c[:, :, col("X")]
    total = x + 2 * c[:, :, col("XD")] + 2 * c[:, :, col("D1")]
    omega, power_x = welch(x, dt, segment)
    _, power_total = welch(total, dt, segment)
    return (np.asarray(omega, float), np.asarray(power_x, float),
            np.asarray(power_total, float))


def lone_cell_spectrum(params: KineticParams, key, seeds: int = 200, t1: float = 800.0,
                       t_drop: float = 100.0, dt: float = 0.25, segment: float = 256.0,
                       groups: int = 4, min_prominence: float = 0.1, peak_k: float = 4.0,
                       ssa: str = "exact", devices: int | None = None,
                       progress: bool | None = None, checkpoint=None) -> SpectrumResult:
    """Run ``seeds`` lone cells to ``t1`` and return their averaged spectrum and peaks.

    Args:
        params: kinetic parameters (T is ignored: the lone cell has no T); ``params.propensity``
            and ``params.omega`` select the dimerisation convention and system size.
        key: jax PRNG key of the ensemble.
        seeds: number of independent lanes (a multiple of ``groups``).
        t1, t_drop: end of the run and the initial transient dropped (time units).
        dt: sampling step of X; segment: Welch segment length (time units).
        groups: independent sub-ensembles for the uncertainty of omega_1.
        min_prominence: least prominence (decades) of the listed peaks (analysis.find_peaks).
        ssa: ``"exact"`` (every reaction, the default) or ``"slow-scale"`` (the fast
            dimerisation and repression replaced by their stationary law; X and XD drawn from
            it at each sample; see :mod:`jaxtissue.ssa.slow_scale` for where it is accurate).
        peak_k: a listed peak also stands ``peak_k`` standard errors of the lane mean above its
            local baseline (analysis.find_peaks with ``error``; not applied to a single lane).
        devices: local devices the exact SSA's lanes are split over (None: all); the
            slow-scale SSA runs on one device, in one process.
        progress: progress bar (see :func:`jaxtissue.ssa.simulate`).
        checkpoint: optional file from which an interrupted ensemble run resumes
            (see :func:`jaxtissue.ssa.simulate`); in a group of processes each keeps its own,
            named with ``.process<i>`` before the suffix.
    """
    check_spectrum_options(seeds=seeds, t1=t1, t_drop=t_drop, dt=dt, segment=segment,
                           groups=groups)
    check_option("`ssa`", ssa, SSA_METHODS)
    dv.check_devices(devices)
    if ssa != "exact" and jax.process_count() > 1:
        raise ParameterError(f"the {ssa} SSA runs in one process; {jax.process_count()} "
                             "processes need ssa='exact'")
    p = params
    # Pending productions never exceed A omega tau in expectation; start a little above.
    capacity = int(1.5 * float(p.A) * float(p.omega) * float(p.tau)) + 16
    start = autorepressor_counts(p, X=round(min(float(p.A / p.B), 10) * float(p.omega)))
    times = np.arange(t_drop, t1 + dt / 2, dt)
    if ssa == "exact":
        net = autorepressor(p, with_T=False)
        with phase("set-up"):
            state = init_state(net, start, key, lanes=seeds, capacity=capacity)
            share = dv.process_share(seeds)
            state = dv.take(state, share.start, share.stop, lane_axes(state))
        if checkpoint is not None and jax.process_count() > 1:
            path = Path(checkpoint)
            checkpoint = path.with_name(f"{path.stem}.process{jax.process_index()}{path.suffix}")
        rec = simulate(net, state, ts=times, checkpoint=checkpoint, devices=devices,
                       progress=progress if jax.process_index() == 0 else False)
        counts, lane_events = rec.counts.transpose(1, 0, 2), rec.events  # lanes first
    else:
        rec = simulate_slow_scale(p, start, key, seeds, ts=times, with_T=False,
                                  capacity=capacity, progress=progress, checkpoint=checkpoint)
        counts, lane_events = rec.counts.transpose(1, 0, 2), rec.events
    # Each process turns its own lanes into spectra and only those are gathered: the counts
    # (lanes x samples x species) are hundreds of times larger than the spectra.
    with phase("spectra"):
        omega, lanes_x, lanes_total = _lane_spectra(counts, float(p.omega), dt, segment)
    with phase("gather"):
        power, power_total = dv.gather(lanes_x), dv.gather(lanes_total)    # (seeds, F)
        lane_events = dv.gather(lane_events)
    # The slow variable of the reduced model: total protein, which fluctuates by g dx.
    with phase("linear-noise spectrum and peaks"):
        g = steady_state_summary(lna_params(p), lone=True)["g"]
        power_slow = power_total.mean(0) / g ** 2
        mean = power.mean(0)
        fine = np.linspace(omega[1], omega[-1], 20 * omega.size)
        with jax.enable_x64(True):
            lna_p = as_float64(lna_params(p))
            lna = np.asarray(_lna_spectrum(lna_p, omega), float)
            lna_fine = np.asarray(_lna_spectrum(lna_p, fine), float)
        pk = spectrum_peaks(omega, power, groups, min_prominence=min_prominence, peak_k=peak_k)
    return SpectrumResult(omega=omega, power=mean, power_lna=lna, power_slow=power_slow,
                          peaks=pk.peaks, omega1_groups=pk.omega1_groups, omega1=pk.omega1,
                          omega1_err=pk.omega1_err, lna_peak=float(fine[np.argmax(lna_fine)]),
                          events=int(lane_events.sum()), lane_power=power,
                          resolved=pk.resolved, note=pk.note)


# Fewer lanes than this give too noisy an estimate of the mean spectrum's standard error (a
# t law with under 15 degrees of freedom) to tell a peak from the lanes' scatter.
MIN_PEAK_SEEDS = 16
# omega_1 is resolved where its standard error over the groups is at most this fraction of it.
MAX_OMEGA1_SPREAD = 0.1


class Peaks(NamedTuple):
    """The peaks of an ensemble spectrum (:func:`spectrum_peaks`); see :class:`SpectrumResult`.
    ``resolved``: whether the ensemble resolves the fundamental; ``note``: why not."""
    peaks: np.ndarray
    omega1_groups: np.ndarray
    omega1: float
    omega1_err: float
    resolved: bool
    note: str


def spectrum_peaks(omega: np.ndarray, lanes: np.ndarray, groups: int, *,
                   min_prominence: float = 0.1, peak_k: float = 4.0) -> Peaks:
    """Peaks and the fundamental omega_1 of the mean of independent lanes' spectra (S, F).

    The peaks are those of :func:`jaxtissue.analysis.find_peaks`, significant against the
    lanes' standard error, and listed only with at least :data:`MIN_PEAK_SEEDS` lanes (fewer
    would mark their scatter as peaks). omega_1 is each group's :func:`dominant_peak`, their
    mean and standard error; it is *resolved* where that error is at most
    :data:`MAX_OMEGA1_SPREAD` of omega_1 and a listed peak lies within two bins of it;
    otherwise ``note`` says why and how many seeds would help (host code)."""
    omega, lanes = np.asarray(omega, float), np.asarray(lanes, float)
    seeds = lanes.shape[0]
    mean = lanes.mean(0)
    per_group = lanes.reshape(groups, seeds // groups, -1).mean(1)
    w1 = np.array([dominant_peak(omega, g) for g in per_group])
    ok = w1[np.isfinite(w1)]
    omega1 = float(ok.mean()) if ok.size else float("nan")
    err = float(ok.std(ddof=1) / np.sqrt(ok.size)) if ok.size > 1 else float("nan")
    if seeds < MIN_PEAK_SEEDS:
        return Peaks(np.zeros(0), w1, omega1, err, False,
                     f"peaks not resolved with {seeds} seeds: at least {MIN_PEAK_SEEDS} are "
                     "needed to tell a peak from the seeds' scatter")
    # The lanes are independent: their spread gives the standard error of the mean spectrum,
    # against which a peak must stand out (a 4-group spread has too few degrees of freedom).
    error = lanes.std(0, ddof=1) / np.sqrt(seeds)
    peaks = find_peaks(omega[1:], mean[1:], min_prominence=min_prominence, error=error[1:],
                       k=peak_k)
    bin_width = omega[1] - omega[0]
    near = peaks.size > 0 and np.min(np.abs(peaks - omega1)) <= 2 * bin_width
    spread = not (np.isfinite(err) and err <= MAX_OMEGA1_SPREAD * abs(omega1))
    if spread or not near:
        why = (f"the {groups} groups give {omega1:.3g} +- {err:.2g}, a spread above "
               f"{MAX_OMEGA1_SPREAD:.0%}" if spread else
               "no significant peak of the mean spectrum lies within two bins of it")
        return Peaks(peaks, w1, omega1, err, False,
                     f"omega_1 not resolved with {seeds} seeds ({why}): use more seeds")
    return Peaks(peaks, w1, omega1, err, True, "")
