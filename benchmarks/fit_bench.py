"""Cost of a likelihood fit of tau, A, B against the cost of simulating its data.

The data: ``--traces`` lone cells (default 100) of ``--samples`` samples (default 2000) every
``--dt`` (0.5), at fig2b (A = 20, B = 5, tau = 6), omega = 10 with dimerisation 10x slower
than the paper's (kpd = 20, kmd = 100; the same delta, so the same spectrum), drawn by the
exact delayed SSA. Timed (wall clock, one process):

- the SSA simulation of those traces (once: it is the dominant cost, and has no compilation
  to speak of next to it);
- exact Gaussian samples of the same size from the model's spectrum (a second call);
- the first fit (compiles the three operators of jaxtissue.fit for this data size), a second
  fit of other data of the same size (nothing compiled), and that fit with the 21-point
  profile of tau; the best of ``--repeats`` calls for the last two.

Run: ``.venv/bin/python benchmarks/fit_bench.py [--traces 100] [--samples 2000] [--dt 0.5]
[--repeats 3] [--json FILE]``.
"""

from __future__ import annotations

import argparse
import time

import jax

import jaxtissue as jt
from jaxtissue import fit as F

from _record import Tables, add_json_option


def timed(fn):
    t0 = time.perf_counter()
    out = fn()
    return out, time.perf_counter() - t0


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--traces", type=int, default=100)
    ap.add_argument("--samples", type=int, default=2000)
    ap.add_argument("--dt", type=float, default=0.5)
    ap.add_argument("--repeats", type=int, default=3)
    add_json_option(ap)
    args = ap.parse_args()
    truth = jt.preset("fig2b", omega=10.0, kpd=20.0, kmd=100.0)
    start = truth.replace(tau=5.0, A=25.0, B=4.0)
    free = ("tau", "A", "B")
    n, m, dt = args.traces, args.samples, args.dt
    tables = Tables(args.json)
    key = "fit"
    tables.table(key, f"fit of tau, A, B to {n} traces of {m} samples (dt = {dt}) against "
                 "simulating them", ["step", "seconds", "notes"])
    print(f"{'step':<44} {'seconds':>9}  notes")

    def row(step, seconds, notes=""):
        tables.row(key, step, round(seconds, 3), notes)
        print(f"{step:<44} {seconds:9.3f}  {notes}", flush=True)

    ssa, t_ssa = timed(lambda: F.synthetic_traces(truth, dt, m, n, jax.random.key(0),
                                                  method="ssa", burn=60.0))
    row("exact SSA of the data", t_ssa, f"{n} lanes to t = {60 + dt * m:g}")
    F.synthetic_traces(truth, dt, m, n, jax.random.key(1))
    gauss, t_gauss = timed(lambda: F.synthetic_traces(truth, dt, m, n, jax.random.key(2)))
    row("Gaussian samples of the same size", t_gauss, "circulant embedding, compiled")
    first, t_first = timed(lambda: F.fit(ssa, dt, start, free=free, profile=None))
    row("first fit (compiles)", t_first, f"{first.steps} quasi-Newton steps, {first.status}")
    warm = min(timed(lambda: F.fit(gauss, dt, start, free=free, profile=None))[1]
               for _ in range(args.repeats))
    row("fit, compiled", warm, f"best of {args.repeats}")
    prof = min(timed(lambda: F.fit(gauss, dt, start, free=free, profile=21))[1]
               for _ in range(args.repeats))
    row("fit with the 21-point tau profile", prof, f"best of {args.repeats}")
    row("SSA / compiled fit", t_ssa / warm, "ratio")
    est = ", ".join(f"{nm} = {v:.4g} +- {e:.2g}" for nm, v, e in
                    zip(first.names, first.estimates, first.errors))
    print(f"estimates from the SSA data: {est}")
    tables.write()


if __name__ == "__main__":
    main()
