"""Fits of the transport alpha and the T loop (A_T, B_T) to the cells of a static tissue.

Tables (docs/model.md section 13):

- ``coverage``: exact Gaussian samples of the tissue's cross-spectral matrix (6 x 8 stripe,
  one recording of 2000 samples every 0.5 per set): fraction of sets whose 95 % Wald
  intervals of alpha, A_T, B_T hold the truth, with the exact binomial acceptance region at
  false alarm 1 %.
- ``slow``: the same at a point that decorrelates 2.3x more slowly (rightmost root -0.031),
  with records of 1000 samples: the mean z of each estimate over the sets measures the bias of
  Whittle's approximation (which errs by about the correlation time over the record length).
- ``ssa``: recordings of the stochastic tissue (slow-scale SSA, or the exact SSA with
  ``--exact``; T moving by hopping, or by Eq. 12 rounded per edge) on the static 6 x 8 stripe: estimates with standard errors and z = (estimate -
  truth) / se, fitted with the neighbour table (all cells together) and, for comparison, as
  independent lone cells (which cannot see alpha, and whose T loop the transport biases).

The truth is fig4's cell with A = 20, A_T = 30, B_T = 1, alpha = 0.3, N = 1, kpd = 200,
kp1 = 300 (rightmost root -0.072 on every mode); the stochastic tissue moves T once per
mechanics step (TissueParams.dt), which the fit takes into account (``transport_dt``; with
hopping also the exchange's own noise, ``transport_noise``). Eq. 12 rounded moves nothing
across an edge whose counts differ by less than 1 / (dt alpha L) = 67 molecules here (the
T counts are ~165 per cell at omega = 20, their spread ~13), so that
tissue's cells barely exchange T, and its fit says so.

Run: ``.venv/bin/python benchmarks/fit_tissue.py [--part coverage ssa slow] [--sets 100]
[--seeds 4] [--omega 20 100] [--exact] [--transport hopping conservative] [--json FILE]``.
"""

from __future__ import annotations

import argparse
import math
import time
import types

import jax
import numpy as np

import jaxtissue as jt
from jaxtissue import coupled as cp
from jaxtissue import fit as F
from jaxtissue.tissue import stripe
from jaxtissue.workflows.sweep import stochastic_frames

from _record import Tables, add_json_option
from fit_recovery import _row, binomial_region
from fit_recovery import _table as recovery_table

DT, SAMPLES, BURN = 0.5, 2000, 100.0
ROWS, COLS = 6, 8
CELL = dict(N=1, A=20.0, A_T=30.0, B_T=1.0, alpha=0.3, kpd=200.0, kp1=300.0)
FREE = ("alpha", "A_T", "B_T")
# Images of the fold (3 move the estimates by < 1e-3 of their errors against the default 8).
IMAGES = 3


def truth(omega: float):
    return jt.preset("fig4", **CELL, omega=omega)


# The fits run in float64 (fit enables it); the SSA's counts are integers, its times float32.
PRECISION = "float64 (likelihood and fits); the SSA's clocks float32"


def _table(tables: Tables, key: str, title: str, cols: list[str]) -> None:
    print(title)
    recovery_table(tables, key, title, cols, precision=PRECISION)


def coverage(tables: Tables, sets: int) -> None:
    key = "coverage"
    _table(tables, key, f"coverage of 95 % Wald intervals: Gaussian tissues ({ROWS} x {COLS} "
           f"stripe, one recording of {SAMPLES} samples, dt = {DT}), omega = 20",
           ["parameter", "sets", "covered", "fraction", "accepted at 1 %", "median se (log)"])
    p = truth(20.0)
    nbrs = jt.hex_neighbours(ROWS, COLS)
    x = F.synthetic_tissue_traces(p, nbrs, DT, SAMPLES, sets, jax.random.key(21),
                                  switching=False)
    values = np.array([float(getattr(p, n)) for n in FREE])
    hits, se = np.zeros(len(FREE), int), []
    for i in range(sets):
        r = F.fit(x[i], DT, p, free=FREE, nbrs=nbrs, switching=False, profile=None,
                  images=IMAGES)
        hits += [lo <= v <= hi for (lo, hi), v in zip(map(r.interval, FREE), values)]
        se.append(r.log_errors)
    lo, hi = binomial_region(sets, 0.95, 0.01)
    for name, h, s in zip(FREE, hits, np.median(se, axis=0)):
        _row(tables, key, [name, sets, int(h), round(h / sets, 3), f"{lo}..{hi}",
                           round(float(s), 3)])


def slow_point(tables: Tables, sets: int) -> None:
    """Where Whittle's approximation errs: a point whose slowest mode decorrelates 2.3x more
    slowly (kp1 = 1000, A_T = 20, B_T = 0.5: rightmost root -0.031), Gaussian sets of one
    recording of 1000 samples drawn from the model itself: the mean z of each estimate (0
    without bias, standard error 1 / sqrt(sets)) and the coverage."""
    key = "slow"
    _table(tables, key, f"bias of the Whittle approximation at slow decorrelation: Gaussian "
           f"tissues ({ROWS} x {COLS}, one recording of 1000 samples, dt = {DT}), kp1 = 1000, "
           f"A_T = 20, B_T = 0.5, alpha = 0.3, omega = 20 (rightmost root -0.031)",
           ["parameter", "sets", "mean z", "its standard error", "covered", "fraction"])
    p = jt.preset("fig4", **{**CELL, "kp1": 1000.0, "A_T": 20.0, "B_T": 0.5}, omega=20.0)
    nbrs = jt.hex_neighbours(ROWS, COLS)
    x = F.synthetic_tissue_traces(p, nbrs, DT, 1000, sets, jax.random.key(22),
                                  switching=False)
    values = np.array([float(getattr(p, n)) for n in FREE])
    z, hits = [], np.zeros(len(FREE), int)
    for i in range(sets):
        r = F.fit(x[i], DT, p, free=FREE, nbrs=nbrs, switching=False, profile=None,
                  images=IMAGES)
        z.append((np.log(r.estimates) - np.log(values)) / r.log_errors)
        hits += [lo <= v <= hi for (lo, hi), v in zip(map(r.interval, FREE), values)]
    for name, m, h in zip(FREE, np.mean(z, axis=0), hits):
        _row(tables, key, [name, sets, round(float(m), 2), round(1 / math.sqrt(sets), 2),
                           int(h), round(h / sets, 3)])


def stochastic_tissue(p, seeds: int, ssa: str, transport: str) -> tuple[np.ndarray, float]:
    """(seeds, SAMPLES, C) recordings of x after BURN, and the seconds they took."""
    setup = types.SimpleNamespace(
        coupling=cp.Coupling(kinetics="stochastic", ssa=ssa, mechanics=False,
                             transport=transport),
        tissue=jt.TissueParams())
    t0 = time.perf_counter()
    x = stochastic_frames(setup, [p], stripe(ROWS, COLS), list(range(seeds)),
                          BURN + SAMPLES * DT, DT, SAMPLES)[0]
    return x, time.perf_counter() - t0


def ssa_recovery(tables: Tables, seeds: int, omegas, exact: bool, transports) -> None:
    key = "ssa"
    ssa = "exact" if exact else "slow-scale"
    cols = ["transport", "omega", "X* (molecules)", "fit"]
    for n in FREE:
        cols += [f"{n} est", "z"]
    cols += ["loglik", "status", "SSA s", "fit s"]
    _table(tables, key, f"recovery from the stochastic tissue ({ssa} SSA, {ROWS} x {COLS} "
           f"static stripe, {seeds} recordings of {SAMPLES} samples every {DT} after "
           f"t = {BURN:g}); truth alpha = {CELL['alpha']:g}, A_T = {CELL['A_T']:g}, B_T = "
           f"{CELL['B_T']:g}", cols)
    step = float(jt.TissueParams().dt)
    options = dict(switching=exact, fast_noise=exact, profile=None, throw=False, images=IMAGES)
    nbrs = jt.hex_neighbours(ROWS, COLS)
    for transport, omega in ((t, o) for t in transports for o in omegas):
        p = truth(omega)
        x, sim = stochastic_tissue(p, seeds, ssa, transport)
        values = np.array([float(getattr(p, n)) for n in FREE])
        x_star = round(float(jt.steady_state(p).x) * omega, 1)
        t0 = time.perf_counter()
        r = F.fit(x, DT, p, free=FREE, nbrs=nbrs, transport_dt=step,
                  transport_noise=transport == "hopping", **options)
        z = (r.estimates - values) / r.errors
        row = [transport, omega, x_star, "tissue (all cells)"]
        for e, s, zz in zip(r.estimates, r.errors, z):
            row += [f"{e:.4g} +- {s:.2g}", round(float(zz), 2)]
        _row(tables, key, row + [round(r.loglik, 1), r.status, round(sim, 1),
                                 round(time.perf_counter() - t0, 1)])
        # The same cells as independent lone cells: alpha cannot enter; A_T and B_T only.
        t0 = time.perf_counter()
        lone = F.fit(x.transpose(0, 2, 1).reshape(-1, SAMPLES), DT, p, free=FREE[1:],
                     **options)
        z = (lone.estimates - values[1:]) / lone.errors
        row = [transport, omega, x_star, "lone cells", "-", "-"]
        for e, s, zz in zip(lone.estimates, lone.errors, z):
            row += [f"{e:.4g} +- {s:.2g}", round(float(zz), 2)]
        _row(tables, key, row + ["-", lone.status, "-", round(time.perf_counter() - t0, 1)])


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--part", nargs="+", default=["coverage", "ssa", "slow"],
                    choices=["coverage", "ssa", "slow"])
    ap.add_argument("--sets", type=int, default=100)
    ap.add_argument("--seeds", type=int, default=4, help="recordings of the stochastic tissue")
    ap.add_argument("--omega", type=float, nargs="+", default=[20.0, 100.0])
    ap.add_argument("--exact", action="store_true", help="the exact SSA (else slow-scale)")
    ap.add_argument("--transport", nargs="+", default=["hopping", "conservative"],
                    choices=["hopping", "conservative", "paper"],
                    help="how T moves in the stochastic tissue (Coupling.transport)")
    add_json_option(ap)
    args = ap.parse_args()
    jt.configure_cpu()
    tables = Tables(args.json)
    if "coverage" in args.part:
        coverage(tables, args.sets)
    if "ssa" in args.part:
        ssa_recovery(tables, args.seeds, args.omega, args.exact, args.transport)
    if "slow" in args.part:
        slow_point(tables, args.sets // 4)
    tables.write()


if __name__ == "__main__":
    main()
