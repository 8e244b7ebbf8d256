"""The sweep's dataset (sweep.nc) and its figure (sweep.png)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from ...analysis import null_order
from ...io import provenance
from ..scenarios import _fields
from .regimes import (AMPLITUDE_REST, CORES_SPIRAL, LOCAL_WAVES, NULL_SDS, R1_SYNC, R2_CLUSTERS,
                      REGIMES, SPREAD_DEATH)

# xarray and matplotlib are imported by the dataset and the figure alone: at the top they
# would add ~2 s to every command line (the sweep command imports this package to parse).


def _dataset(axes, seeds, shape, results, regime, base, s, t1, dt, window, wall, todo,
             stoch, method, n_stoch, stoch_run):
    import xarray as xr

    dims = tuple(a.name for a in axes) + (("seed",) if seeds > 1 else ())
    coords = {a.name: a.values for a in axes}
    if seeds > 1:
        coords["seed"] = np.arange(seeds)
    data = {k: (dims, v.reshape(shape)) for k, v in results.items()}
    data["regime"] = (dims, regime.reshape(shape).astype(np.int8))
    with np.errstate(invalid="ignore"):   # an infinite correlation length has no spread
        for k, v in stoch.items():
            data[f"stoch_{k}"] = (dims[:len(axes)], v.mean(axis=-1))
            data[f"stoch_{k}_std"] = (dims[:len(axes)], v.std(axis=-1, ddof=1) if n_stoch > 1
                                      else np.full(v.shape[:-1], np.nan))
    attrs = {"scenario": s.name, "regime_names": json.dumps(list(REGIMES)),
             "thresholds": json.dumps({
                 "AMPLITUDE_REST": AMPLITUDE_REST, "SPREAD_DEATH": SPREAD_DEATH,
                 "R1_SYNC": R1_SYNC, "NULL_SDS": NULL_SDS, "R2_CLUSTERS": R2_CLUSTERS,
                 "LOCAL_WAVES": LOCAL_WAVES, "CORES_SPIRAL": CORES_SPIRAL}),
             "R1_null": float(null_order(s.rows * s.cols)[0]),
             "R1_null_sd": float(null_order(s.rows * s.cols)[1]),
             "rows": s.rows, "cols": s.cols, "boundary": s.tissue.boundary, "t1": t1,
             "dt": dt, "window": window, "method": "rk4", "lattice": "static",
             "base": json.dumps(_fields(base)), "wall_time_s": wall,
             "batches_run": len(todo), "stochastic_seeds": n_stoch,
             "stochastic_points_run": stoch_run, "ssa": method or "",
             **{k: json.dumps(v) if not isinstance(v, (str, int, float))
                                          else v for k, v in provenance().items()}}
    return xr.Dataset(data, coords=coords, attrs=attrs)


def regime_names(ds) -> list[str]:
    """The class names of a sweep Dataset's ``regime`` codes."""
    return json.loads(ds.attrs["regime_names"])


def plot_sweep(ds, path: str | Path) -> Path:
    """Maps of max_real, amplitude, period_over_tau, R1, R2, wavelength, cores and regime (the
    first seed; for three parameters, at the middle value of the third); the scenario's own
    values of the swept parameters are marked with a white star where they are in range."""
    import matplotlib.pyplot as plt
    from matplotlib.colors import ListedColormap

    if "seed" in ds.dims:
        ds = ds.isel(seed=0)
    dims = [d for d in ds.dims]
    if len(dims) == 3:
        ds = ds.isel({dims[2]: ds.sizes[dims[2]] // 2})
        dims = dims[:2]
    base = json.loads(ds.attrs["base"])
    names = ["max_real", "amplitude", "period_over_tau", "R1", "R2", "wavelength", "cores",
             "regime"]
    fig, axs = plt.subplots(2, 4, figsize=(16, 7), constrained_layout=True)
    labels = regime_names(ds)
    colours = ListedColormap(["#bbbbbb", "#7f3b08", "#1b7837", "#2166ac", "#b2182b", "#e08214",
                              "#ffffff"][:len(labels)])
    for ax, name in zip(axs.ravel(), names):
        v = np.asarray(ds[name], float)
        if len(dims) == 1:
            x = ds[dims[0]].values
            ax.plot(x, v, "o-")
            if name == "regime":
                ax.set_yticks(range(len(labels)), labels, fontsize=7)
            ax.set_xlabel(dims[0])
            if _is_log(x):
                ax.set_xscale("log")
            mark = base.get(dims[0])
            if mark is not None and x.min() <= mark <= x.max():
                ax.axvline(mark, color="k", ls=":")
        else:
            x, y = ds[dims[0]].values, ds[dims[1]].values
            kw = dict(cmap=colours, vmin=-0.5, vmax=len(labels) - 0.5) if name == "regime" \
                else dict(cmap="RdBu_r" if name == "max_real" else "viridis")
            if name == "max_real":
                lim = np.nanmax(np.abs(v)) or 1.0
                kw.update(vmin=-lim, vmax=lim)
            im = ax.pcolormesh(_edges(y), _edges(x), v, shading="flat", **kw)
            cb = fig.colorbar(im, ax=ax)
            if name == "regime":
                cb.set_ticks(range(len(labels)), labels=labels, fontsize=7)
            if name == "max_real" and np.nanmin(v) < 0 < np.nanmax(v):
                ax.contour(y, x, v, levels=[0.0], colors="k", linewidths=1)
            ax.set_xlabel(dims[1])
            ax.set_ylabel(dims[0])
            if _is_log(y):
                ax.set_xscale("log")
            if _is_log(x):
                ax.set_yscale("log")
            mx, my = base.get(dims[1]), base.get(dims[0])
            if mx is not None and my is not None and y.min() <= mx <= y.max() \
                    and x.min() <= my <= x.max():
                ax.plot([mx], [my], "*", color="w", mec="k", ms=14)
        ax.set_title(name)
    fig.suptitle(f"{ds.attrs['scenario']}: static {ds.attrs['rows']} x {ds.attrs['cols']} "
                 f"lattice, t1 = {ds.attrs['t1']:g} (star: the scenario's values)")
    fig.savefig(path, dpi=90)
    plt.close(fig)
    return Path(path)


def _is_log(v) -> bool:
    v = np.asarray(v, float)
    return v.size > 2 and v.min() > 0 and np.allclose(np.diff(np.log(v)), np.log(v[1] / v[0]))


def _edges(v) -> np.ndarray:
    """Cell edges around grid values (geometric midpoints on a log axis)."""
    v = np.asarray(v, float)
    if v.size == 1:
        return np.array([v[0] * 0.9, v[0] * 1.1]) if v[0] else np.array([-0.5, 0.5])
    f = np.log if _is_log(v) else (lambda a: a)
    g = np.exp if _is_log(v) else (lambda a: a)
    u = f(v)
    mid = 0.5 * (u[1:] + u[:-1])
    return g(np.concatenate([[2 * u[0] - mid[0]], mid, [2 * u[-1] - mid[-1]]]))
