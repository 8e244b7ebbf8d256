"""``jaxtissue fit``: likelihood fit of the delay and rates to stationary traces of x."""

from __future__ import annotations

import argparse
from pathlib import Path

from ..cli import add_out_option, add_preset_option, add_set_option, options_record, \
    parse_assignments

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
                     "treats the traces as independent lone cells (docs/model.md section 13).")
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
    parser.add_argument("--profile", type=int, default=21,
                        help="points of the tau profile (default 21; 0: none)")
    add_out_option(parser, "fit_results")


def run(args: argparse.Namespace) -> int:
    from ..errors import ParameterError
    from ..fit import fit, periodograms
    from ..io import prepare_out_dir, provenance, write_json
    from ..params import plain, preset

    out = prepare_out_dir(args.out)
    if args.profile < 0 or args.profile in (1, 2):
        raise ParameterError(f"--profile must be 0 (none) or at least 3 points, got "
                             f"{args.profile}")
    traces, labels, step, start = read_traces(args.traces, args.t_drop)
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
    data = periodograms(traces, dt)
    result = fit(data, dt, params0, free=args.free, noise=args.noise,
                 fast_noise=args.fast_noise, switching=args.switching,
                 profile=args.profile or None, throw=False)
    record = {"command": NAME, **result.record(), "cells": labels,
              "samples": [int(n) for n in data.lengths], "options": options_record(args),
              "provenance": provenance()}
    write_json(out / "fit.json", record)
    plot_fit(out / "fit.png", data, result)
    for name in result.names:
        lo, hi = result.interval(name)
        print(f"{name} = {result.estimate(name):.6g} +- {result.error(name):.3g} "
              f"(95% {lo:.6g} .. {hi:.6g})")
    print(f"log-likelihood {result.loglik:.6g}; {len(traces)} traces, dt = {dt:g}; "
          f"status {result.status}")
    if result.status != "success" or result.message != "converged":
        print(f"warning: {result.message}")
    print(f"wrote {out / 'fit.json'} and {out / 'fit.png'}")
    return 0 if result.status == "success" else 1


def read_traces(path: Path, t_drop: float = 0.0):
    """(traces, cell labels, sampling interval, kinetic start values) from a CSV with columns
    t, cell, value or from a fields.nc (its x per cell, its kinetic.* attributes)."""
    import numpy as np

    from ..errors import ParameterError
    from ..io import read_csv, read_fields
    from ..params import OPTION_FIELDS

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
        for key, value in ds.attrs.items():
            name = key.partition("kinetic.")[2]
            if name and name not in OPTION_FIELDS:
                start[name] = float(value)
            elif name:
                start[name] = str(value)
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
    for label, t, d in steps:
        off = np.abs(d - step) > 1e-6 * max(step, 1e-300)
        if step <= 0 or off.any():
            k = int(np.argmax(off)) if off.any() else 0
            raise ParameterError(f"{path}: cell {label} is not sampled every {step:g} (the step "
                                 f"from t = {t[k]:g} is {d[k]:g}); traces need one interval "
                                 "and no gaps")
    return [v for _, v in series], labels, step, start


def _is_number(text) -> bool:
    try:
        float(text)
    except (TypeError, ValueError):
        return False
    return True


def plot_fit(path: Path, data, result) -> Path:
    """fit.png: the mean periodogram of the traces of the commonest length against the fitted
    discrete spectrum, and the profile log-likelihood of tau."""
    import jax
    import matplotlib.pyplot as plt
    import numpy as np

    from ..fit import sampled_spectrum
    from ..plotting import save_figure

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
    ax.set_xlabel(r"angular frequency $\omega$")
    ax.set_ylabel(r"$f(\omega\,dt)$ (concentration$^2$)")
    ax.legend(fontsize=8)
    ax.grid(alpha=0.3)
    if result.profile is not None:
        ax = axes[0, 1]
        prof = result.profile
        ax.plot(prof.tau, prof.loglik - result.loglik, "o-", ms=3)
        ax.axhline(-0.5 * 3.841458820694124, color="grey", ls="--", lw=1,
                   label="95% (likelihood ratio)")
        for edge in prof.interval:
            if np.isfinite(edge):
                ax.axvline(edge, color="grey", ls=":", lw=1)
        ax.set_xlabel(r"$\tau$")
        ax.set_ylabel("profile log-likelihood - maximum")
        ax.legend(fontsize=8)
        ax.grid(alpha=0.3)
    text = ", ".join(f"{nm} = {v:.4g} +- {e:.2g}" for nm, v, e in
                     zip(result.names, result.estimates, result.errors))
    fig.suptitle(text, fontsize=9)
    return save_figure(fig, path)
