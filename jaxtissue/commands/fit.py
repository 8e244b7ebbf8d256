"""``jaxtissue fit``: likelihood fit of the delay and rates to stationary traces of x."""

from __future__ import annotations

import argparse
from pathlib import Path

import jax
import numpy as np

from ..cli import (add_out_option, add_preset_option, add_set_option, options_record,
                   parse_assignments)
from ..errors import ParameterError
from ..fit import fit, periodograms, sampled_spectrum, tissue_periodograms
from ..io import prepare_out_dir, provenance, read_csv, read_fields, static_neighbours, write_json
from ..linear_noise import project_modes, spatial_modes
from ..params import OPTION_FIELDS, preset
from ..validation import plain
from ..plotting import save_figure

# matplotlib.pyplot is imported by the figures alone: at the top it would add ~1 s to
# `jaxtissue --help` and to every command line, which import every command module.

NAME = "fit"
HELP = ("fit tau, A, B (or other parameters) to stationary traces of x (a CSV with columns t, "
        "cell, value, or a run's fields.nc) by the Whittle likelihood of the linear-noise "
        "spectrum; writes fit.json and fit.png")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.epilog = ("A CSV holds one row per sample: t (time), cell (any label; one trace "
                     "per cell) and value (x = X / omega, concentration). From a fields.nc the "
                     "variable x of every cell is one trace, and the run's kinetic parameters "
                     "are the start values (--set overrides). Every trace must be sampled "
                     "every DT without gaps. fit.json has the estimates, standard errors, "
                     "95 % intervals, the correlation matrix, the log-likelihood, the status, "
                     "the tau profile, the options and versions; fit.png the data's mean "
                     "periodogram against the fitted spectrum, and the tau profile. The fit "
                     "treats the traces as independent lone cells (docs/model.md section 13); "
                     "with --tissue, the cells of a fields.nc are fitted together through their "
                     "neighbour table (which fixes alpha), and fit.png shows each mode's "
                     "variance and the neighbours' co-spectrum against the fit.")
    parser.add_argument("traces", type=Path, help="a CSV file (t, cell, value) or a fields.nc")
    parser.add_argument("--dt", type=float, default=None,
                        help="sampling interval (default: the spacing of the times in the "
                        "file; given, it must agree with them)")
    parser.add_argument("--free", default="tau,A,B",
                        help="comma-separated parameters to fit (default tau,A,B; also e.g. "
                        "omega, delta, eps, noise)")
    add_preset_option(parser, default="fig2b")
    add_set_option(parser, "model parameter or start value (e.g. --set tau=5 --set omega=10)")
    parser.add_argument("--noise", type=float, default=0.0,
                        help="measurement noise variance: its start value when 'noise' is "
                        "free, else its fixed value (default 0)")
    parser.add_argument("--t-drop", type=float, default=0.0,
                        help="drop the samples before this time (a transient; default 0)")
    parser.add_argument("--no-fast-noise", dest="fast_noise", action="store_false",
                        help="leave out the white noise of the monomer-dimer equilibrium "
                        "(for data that are not monomer counts)")
    parser.add_argument("--no-switching", dest="switching", action="store_false",
                        help="leave out the noise of the promoter's and T sites' switching "
                        "(for data of the slow-scale SSA, which averages it out)")
    parser.add_argument("--tissue", action="store_true",
                        help="fit the cells of a fields.nc together, through the cross-spectra "
                        "of neighbours (the tissue must not change over the frames used; the "
                        "transport's form is read from the file)")
    parser.add_argument("--profile", type=int, default=21,
                        help="points of the tau profile (default 21; 0: none)")
    add_out_option(parser, "fit_results")


def run(args: argparse.Namespace) -> int:
    out = prepare_out_dir(args.out)
    if args.profile < 0 or args.profile in (1, 2):
        raise ParameterError(f"--profile must be 0 (none) or at least 3 points, got "
                             f"{args.profile}")
    tissue = read_tissue(args.traces, args.t_drop) if args.tissue else None
    if tissue is None:
        traces, labels, step, start = read_traces(args.traces, args.t_drop)
    else:
        traces, labels, step, start, nbrs, transport = tissue
    dt = step if args.dt is None else args.dt
    if args.dt is not None:
        if not args.dt > 0:
            raise ParameterError(f"--dt must be > 0, got {plain(args.dt)}")
        if abs(step - args.dt) > 1e-6 * max(abs(step), abs(args.dt)):
            raise ParameterError(f"--dt {plain(args.dt)} differs from the sampling interval "
                                 f"{plain(step)} of {args.traces}")
    sets = parse_assignments(args.set)
    params0 = preset(args.preset, **{**start, **sets}) if start else \
        preset(args.preset, **sets)
    if tissue is None:
        data = periodograms(traces, dt)
        options = {}
    else:
        data = tissue_periodograms(traces, nbrs, dt)
        options = transport
    result = fit(data, dt, params0, free=args.free, noise=args.noise,
                 fast_noise=args.fast_noise, switching=args.switching,
                 profile=args.profile or None, throw=False, **options)
    record = {"command": NAME, **result.record(), "cells": labels,
              "samples": [int(n) for n in np.unique(data.lengths)],
              "options": options_record(args), "provenance": provenance()}
    write_json(out / "fit.json", record)
    if tissue is None:
        plot_fit(out / "fit.png", data, result)
    else:
        plot_tissue_fit(out / "fit.png", traces, nbrs, dt, result)
    for name in result.names:
        lo, hi = result.interval(name)
        print(f"{name} = {result.estimate(name):.6g} +- {result.error(name):.3g} "
              f"(95% {lo:.6g} .. {hi:.6g})")
    print(f"log-likelihood {result.loglik:.6g}; {len(labels)} "
          f"{'cells together' if tissue else 'traces'}, dt = {dt:g}; status {result.status}")
    if result.status != "success" or result.message != "converged":
        print(f"warning: {result.message}")
    print(f"wrote {out / 'fit.json'} and {out / 'fit.png'}")
    return 0 if result.status == "success" else 1


def read_traces(path: Path, t_drop: float = 0.0):
    """(traces, cell labels, sampling interval, kinetic start values) from a CSV with columns
    t, cell, value or from a fields.nc (its x per cell, its kinetic.* attributes)."""
    if not path.is_file():
        raise ParameterError(f"no such traces file: {path}")
    start: dict = {}
    if path.suffix == ".nc":
        ds = read_fields(path)
        if "x" not in ds:
            raise ParameterError(f"{path} has no variable x")
        times = np.asarray(ds["time"], float)
        values = np.asarray(ds["x"], float)
        keep = times >= t_drop
        times, values = times[keep], values[keep]
        columns = [values[:, c] for c in range(values.shape[1])
                   if np.isfinite(values[:, c]).all()]
        if not columns:
            raise ParameterError(f"{path}: no cell is alive in every frame from t = {t_drop:g}")
        labels = [str(c) for c in range(values.shape[1]) if np.isfinite(values[:, c]).all()]
        series = [(times, c) for c in columns]
        start = _start_values(ds)
    else:
        try:
            table = read_csv(path)
        except (OSError, UnicodeDecodeError, IndexError) as err:
            raise ParameterError(f"{path} is not a readable CSV: {err}") from err
        missing = [c for c in ("t", "cell", "value") if c not in table]
        if missing:
            raise ParameterError(f"{path} lacks the column(s) {', '.join(missing)} (needs t, "
                                 "cell, value)")
        for name in ("t", "value"):
            if table[name].dtype == object:
                bad = next(v for v in table[name] if not _is_number(v))
                raise ParameterError(f"{path}: column {name} holds {bad!r}, not a number")
        cells = table["cell"]
        # Numeric labels are read as floats: 3.0 is cell "3".
        cells = (np.array([f"{c:g}" for c in cells]) if cells.dtype != object
                 else cells.astype(str))
        labels, series = [], []
        for label in dict.fromkeys(cells):
            rows = cells == label
            t, v = table["t"][rows], table["value"][rows]
            order = np.argsort(t, kind="stable")
            t, v = t[order], v[order]
            keep = t >= t_drop
            labels.append(label)
            series.append((t[keep], v[keep]))
    steps = []
    for label, (t, v) in zip(labels, series):
        bad = ~np.isfinite(v)
        if bad.any():
            k = int(np.argmax(bad))
            raise ParameterError(f"{path}: cell {label} has value {v[k]} at t = {t[k]:g} (every "
                                 "sample must be a finite number)")
        if t.size >= 2:
            d = np.diff(t)
            steps.append((label, t, d))
    if not steps:
        raise ParameterError(f"{path}: no trace has two samples")
    step = float(np.median(steps[0][2]))
    for label, t, _ in steps:
        _check_interval(path, f"cell {label}", t, step)
    return [v for _, v in series], labels, step, start


def _check_interval(path: Path, what: str, t, step: float) -> None:
    """ParameterError unless the times ``t`` are spaced ``step`` apart, without gaps."""
    d = np.diff(t)
    off = np.abs(d - step) > 1e-6 * max(step, 1e-300)
    if step <= 0 or off.any():
        k = int(np.argmax(off)) if off.any() else 0
        raise ParameterError(f"{path}: {what} is not sampled every {step:g} (the step from "
                             f"t = {t[k]:g} is {d[k]:g}); traces need one interval and no gaps")


def _start_values(ds) -> dict:
    """The kinetic parameters a fields.nc records (its ``kinetic.*`` attributes)."""
    start = {}
    for key, value in ds.attrs.items():
        name = key.partition("kinetic.")[2]
        if name:
            start[name] = str(value) if name in OPTION_FIELDS else float(value)
    return start


def read_tissue(path: Path, t_drop: float = 0.0):
    """(x (samples, cells), cell labels, sampling interval, kinetic start values, neighbour
    table, transport options of the fit) of the cells of a fields.nc from ``t_drop`` on."""
    if path.suffix != ".nc":
        raise ParameterError(f"--tissue needs a fields.nc (its mesh gives the neighbour table), "
                             f"got {path}")
    if not path.is_file():
        raise ParameterError(f"no such traces file: {path}")
    ds = read_fields(path)
    times = np.asarray(ds["time"], float)
    frames = np.flatnonzero(times >= t_drop)
    if frames.size < 2:
        raise ParameterError(f"{path}: fewer than two frames from t = {t_drop:g}")
    cells, nbrs = static_neighbours(ds, frames)
    x = np.asarray(ds["x"], float)[frames][:, cells]
    step = float(np.median(np.diff(times[frames])))
    _check_interval(path, "the tissue", times[frames], step)
    # The stochastic tissue moves T once per mechanics step (by hopping, with its own noise,
    # or by Eq. 12's rounded jumps); the deterministic one continuously.
    stochastic = ds.attrs.get("kinetics") == "stochastic"
    transport = {"transport_dt": float(ds.attrs["tissue.dt"]) if stochastic else None,
                 "transport_noise": stochastic and ds.attrs.get("coupling.transport")
                 == "hopping"}
    return x, [str(c) for c in cells], step, _start_values(ds), nbrs, transport


def _is_number(text) -> bool:
    try:
        float(text)
    except (TypeError, ValueError):
        return False
    return True


def plot_fit(path: Path, data, result) -> Path:
    """fit.png: the mean periodogram of the traces of the commonest length against the fitted
    discrete spectrum, and the profile log-likelihood of tau."""
    import matplotlib.pyplot as plt
    n = np.bincount(data.lengths).argmax()
    omega = 2.0 * np.pi * np.arange(1, n // 2 + 1) / (n * data.dt)
    # periodograms() lays out the lengths in ascending order, each as one block.
    first = int(sum((m // 2) for m in np.unique(data.lengths) if m < n))
    block = slice(first, first + omega.size)
    mean = data.power[block] / data.weight[block]
    with jax.enable_x64(True):
        model = np.asarray(sampled_spectrum(result.params, omega, data.dt, noise=result.noise,
                                            mu=result.mu, fast_noise=result.fast_noise,
                                            switching=result.switching))
    fig, axes = plt.subplots(1, 2 if result.profile is not None else 1,
                             figsize=(10.0, 4.0) if result.profile is not None else (5.5, 4.0),
                             squeeze=False)
    ax = axes[0, 0]
    ax.semilogy(omega, mean, ".", ms=2, color="0.6", label=f"periodogram, mean of "
                f"{int(data.weight[block][0])} traces")
    width = max(1, omega.size // 100)
    blocks = omega.size // width
    ax.semilogy(omega[:blocks * width].reshape(blocks, width).mean(1),
                mean[:blocks * width].reshape(blocks, width).mean(1), "-", color="0.3", lw=1,
                label=f"means over {width} bins")
    ax.semilogy(omega, model, "r-", lw=2, label="fitted spectrum (aliased)")
    _label(ax, r"angular frequency $\omega$", r"$f(\omega\,dt)$ (concentration$^2$)")
    if result.profile is not None:
        ax = axes[0, 1]
        prof = result.profile
        ax.plot(prof.tau, prof.loglik - result.loglik, "o-", ms=3)
        ax.axhline(-0.5 * 3.841458820694124, color="grey", ls="--", lw=1,
                   label="95% (likelihood ratio)")
        for edge in prof.interval:
            if np.isfinite(edge):
                ax.axvline(edge, color="grey", ls=":", lw=1)
        _label(ax, r"$\tau$", "profile log-likelihood - maximum")
    fig.suptitle(_estimates_text(result), fontsize=9)
    return save_figure(fig, path)


def _label(ax, xlabel: str, ylabel: str) -> None:
    ax.set_xlabel(xlabel)
    ax.set_ylabel(ylabel)
    ax.legend(fontsize=8)
    ax.grid(alpha=0.3)


def _estimates_text(result) -> str:
    return ", ".join(f"{nm} = {v:.4g} +- {e:.2g}" for nm, v, e in
                     zip(result.names, result.estimates, result.errors))


def plot_tissue_fit(path: Path, x, nbrs, dt: float, result) -> Path:
    """fit.png of a tissue: each spatial mode's variance (data: sample variance of its
    projection; model: the integral of the fitted sampled spectrum) against its mode value,
    and the co-spectrum of neighbours (data: the mean over neighbour pairs of their
    cross-periodogram's real part, in frequency bands; model: its expectation, ``sum_k c_k
    f(mu_k)`` with ``c_k = v_k' A v_k / pairs``)."""
    import matplotlib.pyplot as plt
    x = np.asarray(x, float)
    n = x.shape[0]
    modes = spatial_modes(nbrs)
    a = project_modes(x, modes)
    omega = 2.0 * np.pi * np.arange(1, n // 2 + 1) / (n * dt)
    with jax.enable_x64(True):
        f = np.stack([np.asarray(sampled_spectrum(
            result.params, omega, dt, noise=result.noise, mu=float(m),
            fast_noise=result.fast_noise, switching=result.switching,
            transport_dt=result.transport_dt, transport_noise=result.transport_noise))
            for m in modes.bin_mu])
    # Variance of a series with its mean removed: the sum of its periodogram over the band.
    weight = np.ones(omega.size)
    if n % 2 == 0:
        weight[-1] = 0.5
    model_var = 2.0 * (f * weight).sum(axis=1) / n
    idx, w = np.asarray(nbrs.idx), np.asarray(nbrs.weight)
    rows, slots = np.nonzero(w > 0)
    adj = np.zeros((x.shape[1],) * 2)
    adj[rows, idx[rows, slots]] = 1.0
    coeff = np.einsum("ik,ij,jk->k", modes.vectors, adj, modes.vectors) / rows.size
    per_bin = np.array([coeff[modes.bin == b].sum() for b in range(modes.bin_mu.size)])
    X = np.fft.rfft(x - x.mean(axis=0), axis=0)[1:]
    cross = (X[:, rows] * X[:, idx[rows, slots]].conj()).real.mean(axis=1) / n
    bands = np.array_split(np.arange(omega.size), min(40, omega.size))
    fig, axes = plt.subplots(1, 2, figsize=(10.0, 4.0))
    ax = axes[0]
    ax.plot(-modes.mu, a.var(axis=0), ".", color="0.5", ms=4, label="data (each mode)")
    ax.plot(-modes.bin_mu, model_var, "r-", lw=2, label="fitted model")
    _label(ax, r"mode $-\mu$ (eigenvalue of the neighbour Laplacian)",
           "variance of the mode's projection")
    ax = axes[1]
    ax.plot([omega[b].mean() for b in bands], [cross[b].mean() for b in bands], "o",
            color="0.4", ms=3, label=f"data, mean over {rows.size} neighbour pairs")
    ax.plot(omega, per_bin @ f, "r-", lw=1.5, label="fitted model")
    ax.axhline(0.0, color="grey", lw=0.8)
    ax.set_xscale("log")
    _label(ax, r"angular frequency $\omega$", "co-spectrum of neighbours")
    fig.suptitle(f"{x.shape[1]} cells together: {_estimates_text(result)}", fontsize=9)
    return save_figure(fig, path)
