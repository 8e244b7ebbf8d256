"""Recovery of known parameters from the exact delayed SSA, and coverage of the intervals.

Three tables (docs/model.md section 13):

- ``recovery``: lone cells at A = 100, B = 5 (Hopf between tau = 6 and 7) for tau = 2 .. 12,
  omega = 10, the exact SSA, 16 traces of 1000 samples every 0.5; estimates of tau, A, B with
  their standard errors and z = (estimate - truth) / se, and the growth rate at the truth.
  Below Hopf |z| < 3 is expected; near and above it the linear-noise approximation fails and
  the z scores measure that bias.
- ``omega``: the same at fig2b (A = 20, tau = 6, far below any Hopf point) for system sizes
  omega = 1 .. 30: where the linear-noise approximation stops holding at small omega.
- ``hopf``: A = 100, tau = 4 and 6 (relaxation rates 0.031 and 0.0037) at omega = 1 .. 30:
  the bias near the Hopf point and how it fades as omega grows.
- ``coverage``: fraction of data sets whose 95 % intervals hold the truth, for exact Gaussian
  samples of the model's spectrum in sets of 4 and of 8 traces (Wald intervals of tau, A, B,
  and profile-likelihood intervals of tau on the first ``--profile-sets`` sets of 4) and for
  exact-SSA sets of 8 traces, with the exact binomial acceptance region at false alarm 1 %.

Every SSA run uses dimerisation 10x slower than the paper's (kpd = 20, kmd = 100; same delta),
which leaves the reduced model and its spectrum unchanged and costs 10x fewer events.

Run: ``.venv/bin/python benchmarks/fit_recovery.py [--part recovery omega hopf coverage]
[--traces 16] [--sets 400] [--ssa-sets 40] [--profile-sets 100] [--json FILE]``.
"""

from __future__ import annotations

import argparse
import math
import time

import jax
import numpy as np

import jaxtissue as jt
from jaxtissue import fit as F

from _record import Tables, add_json_option

DT, SAMPLES = 0.5, 1000
FAST = dict(kpd=20.0, kmd=100.0)
FREE = ("tau", "A", "B")


def binomial_region(n: int, p: float, alpha: float) -> tuple[int, int]:
    """The counts an exact two-sided binomial test of level alpha accepts."""
    pmf = [math.comb(n, k) * p**k * (1 - p) ** (n - k) for k in range(n + 1)]
    lo = next(k for k in range(n + 1) if sum(pmf[:k + 1]) > alpha / 2)
    hi = next(k for k in range(n, -1, -1) if sum(pmf[k:]) > alpha / 2)
    return lo, hi


def recover(truth, traces: int, seed: int):
    """Fit tau, A, B to ``traces`` exact-SSA traces at ``truth``; (result, z, seconds)."""
    t0 = time.perf_counter()
    x = F.synthetic_traces(truth, DT, SAMPLES, traces, jax.random.key(seed), method="ssa",
                           burn=max(60.0, 10.0 * float(truth.tau)))
    sim = time.perf_counter() - t0
    r = F.fit(x, DT, truth, free=FREE, profile=None, throw=False)
    z = (r.estimates - np.array([float(truth.tau), float(truth.A), float(truth.B)])) / r.errors
    return r, z, sim


def row_values(r, z):
    out = []
    for i in range(3):
        out += [f"{r.estimates[i]:.4g} +- {r.errors[i]:.2g}", round(float(z[i]), 2)]
    return out


def _table(tables: Tables, key: str, title: str, cols: list[str], **settings: str) -> None:
    """Open a table of the JSON record (``settings`` as for Tables.table) and print its
    header."""
    tables.table(key, title, cols, **settings)
    print(" | ".join(cols))


def _row(tables: Tables, key: str, values: list) -> None:
    """Add a row to the record and print it as it comes."""
    tables.row(key, *values)
    print(" | ".join(str(v) for v in values), flush=True)


def recovery(tables: Tables, traces: int) -> None:
    key = "recovery"
    cols = ["tau", "Re lambda at truth", "tau est", "z", "A est", "z", "B est", "z",
            "Re lambda at est", "status", "SSA s"]
    _table(tables, key, f"recovery across the Hopf point: A = 100, B = 5, omega = 10, "
           f"{traces} exact-SSA traces of {SAMPLES} samples, dt = {DT}", cols)
    for tau in (2.0, 4.0, 6.0, 8.0, 12.0):
        truth = jt.preset("fig2b", A=100.0, tau=tau, omega=10.0, **FAST)
        r, z, sim = recover(truth, traces, int(10 * tau))
        values = [tau, round(F.growth_rate(truth), 4), *row_values(r, z),
                  round(r.growth_rate, 4), r.status, round(sim, 1)]
        _row(tables, key, values)


def system_size(tables: Tables, traces: int) -> None:
    key = "omega"
    cols = ["omega", "X* (molecules)", "tau est", "z", "A est", "z", "B est", "z", "status",
            "SSA s"]
    _table(tables, key, f"system size: fig2b (A = 20, B = 5, tau = 6), {traces} exact-SSA traces "
           f"of {SAMPLES} samples, dt = {DT}", cols)
    for omega in (1.0, 3.0, 10.0, 30.0):
        truth = jt.preset("fig2b", omega=omega, **FAST)
        r, z, sim = recover(truth, traces, int(omega) + 100)
        x_star = float(jt.steady_state(truth).x) * omega
        values = [omega, round(x_star, 1), *row_values(r, z), r.status, round(sim, 1)]
        _row(tables, key, values)


def near_hopf(tables: Tables, traces: int) -> None:
    key = "hopf"
    cols = ["tau", "omega", "Re lambda", "X* (molecules)", "tau est", "z", "A est", "z",
            "B est", "z", "SSA s"]
    _table(tables, key, f"near the Hopf point against system size: A = 100, B = 5, {traces} "
           f"exact-SSA traces of {SAMPLES} samples, dt = {DT}", cols)
    for tau in (4.0, 6.0):
        for omega in (1.0, 3.0, 10.0, 30.0):
            truth = jt.preset("fig2b", A=100.0, tau=tau, omega=omega, **FAST)
            r, z, sim = recover(truth, traces, int(10 * tau + omega) + 200)
            x_star = float(jt.steady_state(truth).x) * omega
            values = [tau, omega, round(F.growth_rate(truth), 4), round(x_star, 1),
                      *row_values(r, z), round(sim, 1)]
            _row(tables, key, values)


def coverage(tables: Tables, sets: int, ssa_sets: int, profile_sets: int) -> None:
    key = "coverage"
    cols = ["data", "traces per set", "sets", "interval", "parameter", "covered", "fraction",
            "accepted at 1 %"]
    _table(tables, key, f"coverage of 95 % intervals: fig2b at omega = 10, traces of {SAMPLES} "
           f"samples, dt = {DT}", cols)
    truth = jt.preset("fig2b", omega=10.0, **FAST)
    values = np.array([6.0, 20.0, 5.0])

    def report(data, per, n, interval, name, hits):
        lo, hi = binomial_region(n, 0.95, 0.01)
        row = [data, per, n, interval, name, int(hits), round(hits / n, 3), f"{lo}..{hi}"]
        _row(tables, key, row)

    for per, seed in ((4, 12), (8, 14)):
        x = F.synthetic_traces(truth, DT, SAMPLES, sets * per, jax.random.key(seed))
        wald = np.zeros(3, int)
        prof, n_prof = 0, profile_sets if per == 4 else 0
        for i in range(sets):
            r = F.fit(x[i * per:(i + 1) * per], DT, truth, free=FREE,
                      profile=21 if i < n_prof else None)
            wald += [lo <= v <= hi for (lo, hi), v in zip(map(r.interval, FREE), values)]
            if i < n_prof:
                lo, hi = r.profile.interval
                prof += lo <= 6.0 <= hi
        for name, hits in zip(FREE, wald):
            report("Gaussian", per, sets, "Wald (log)", name, hits)
        if n_prof:
            report("Gaussian", per, n_prof, "profile", "tau", prof)
    per = 8
    x = F.synthetic_traces(truth, DT, SAMPLES, ssa_sets * per, jax.random.key(13), method="ssa",
                           burn=60.0)
    wald = np.zeros(3, int)
    for i in range(ssa_sets):
        r = F.fit(x[i * per:(i + 1) * per], DT, truth, free=FREE, profile=None)
        wald += [lo <= v <= hi for (lo, hi), v in zip(map(r.interval, FREE), values)]
    for name, hits in zip(FREE, wald):
        report("exact SSA", per, ssa_sets, "Wald (log)", name, hits)


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--part", nargs="+", default=["recovery", "omega", "hopf", "coverage"],
                    choices=["recovery", "omega", "hopf", "coverage"])
    ap.add_argument("--traces", type=int, default=16,
                    help="traces per recovery point (the omega table takes 4x as many)")
    ap.add_argument("--sets", type=int, default=400)
    ap.add_argument("--ssa-sets", type=int, default=40)
    ap.add_argument("--profile-sets", type=int, default=100)
    add_json_option(ap)
    args = ap.parse_args()
    tables = Tables(args.json)
    if "recovery" in args.part:
        recovery(tables, args.traces)
    if "omega" in args.part:
        system_size(tables, 4 * args.traces)
    if "hopf" in args.part:
        near_hopf(tables, args.traces)
    if "coverage" in args.part:
        coverage(tables, args.sets, args.ssa_sets, args.profile_sets)
    tables.write()


if __name__ == "__main__":
    main()
