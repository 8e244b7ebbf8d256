"""Slow-scale SSA against the exact delayed SSA, side by side on the same machine.

1. The Fig. 2b spectrum (lone cell, A = 20, B = 5, tau = 6, kp1 = 100, kpd = 200,
   km1 = kmd = 1000; 200 seeds, t = 0..800): events, wall time, omega_1 with its seed-group
   uncertainty, and the level of the spectrum, with each engine.
2. The error of the reduction as the time-scale separation shrinks: every fast rate (kpd, kmd,
   kp1, km1, kp2, km2) multiplied by 1, 0.1, 0.01, so that delta, eps, sigma and the fast law
   stay the same while kmd = km1 = km2 = 1000, 100, 10 approach the slow rate B = 5. Stationary
   mean and variance of Y and X from both engines, with two-sample z scores over lanes.

Run: ``/path/to/python benchmarks/slow_scale_bench.py [--seeds 200] [--t1 800] [--lanes 96]``.
"""

from __future__ import annotations

import argparse
import math
import os
import time

import jax
import numpy as np

import jaxtissue as jt
from jaxtissue.ssa.network import AUTOREPRESSOR_SPECIES
from jaxtissue.ssa.slow_scale import slow_variable

from _record import Tables, add_json_option


def spectrum_side_by_side(seeds: int, t1: float, tables: Tables) -> None:
    p = jt.preset("fig2b")
    rows = {}
    # The workflow's engine-independent set-up (steady state, linear-noise spectrum: ~15-20 s
    # of compilation on a loaded 2-core machine) is paid here once, so that each engine's
    # first call below pays only its own compilation.
    jt.lone_cell_spectrum(p, jax.random.key(0), seeds=2, t1=360.0, groups=1)
    walls = {"exact": [], "slow-scale": []}
    # Each engine twice, interleaved (exact, slow, exact, slow): the first call of each
    # compiles, the second is compiled; interleaving puts a change of the machine's load on
    # both engines alike. The ratio quoted is that of the compiled calls.
    for _ in range(2):
        for ssa in walls:
            t = time.perf_counter()
            res = jt.lone_cell_spectrum(p, jax.random.key(2026), seeds=seeds, t1=t1, ssa=ssa)
            walls[ssa].append(time.perf_counter() - t)
            rows[ssa] = (res, walls[ssa])
    ex, sl = rows["exact"][0], rows["slow-scale"][0]
    print(f"\nFig. 2b spectrum, {seeds} seeds, t = 0..{t1:g} (wall: first call, including the "
          f"engine's compilation, and second call, compiled; load {os.getloadavg()[0]:.1f})")
    tables.table("spectrum", f"Fig. 2b spectrum, {seeds} seeds, t = 0..{t1:g}",
                 ["engine", "events", "wall, first call (s)", "wall, compiled (s)",
                  "omega_1 (4 groups)", "peaks"])
    print("| engine | events | wall first (s) | wall second (s) | omega_1 (4 groups) | peaks |")
    print("| --- | --- | --- | --- | --- | --- |")
    for ssa, (res, wall) in rows.items():
        print(f"| {ssa} | {res.events:.4g} | {wall[0]:.2f} | {wall[1]:.2f} | "
              f"{res.omega1:.4f} +- {res.omega1_err:.4f} | "
              + ", ".join(f"{w:.3f}" for w in res.peaks) + " |")
        tables.row("spectrum", ssa, f"{res.events:.3g}", round(wall[0], 2), round(wall[1], 2),
                   f"{res.omega1:.4f} +- {res.omega1_err:.4f}",
                   ", ".join(f"{w:.3f}" for w in res.peaks))
    w_ex, w_sl = rows["exact"][1], rows["slow-scale"][1]
    z = (ex.omega1 - sl.omega1) / math.hypot(ex.omega1_err, sl.omega1_err)
    band = (ex.omega > 0.1) & (ex.omega < 3.0)
    level = np.exp(np.mean(np.log(sl.power[band] / ex.power[band])))
    level_slow = np.exp(np.mean(np.log(sl.power_slow[band] / ex.power_slow[band])))
    print(f"events ratio {ex.events / sl.events:.1f}x; wall ratio {w_ex[1] / w_sl[1]:.1f}x "
          f"(compiled calls; target >= 30x), {w_ex[0] / w_sl[0]:.1f}x (first calls); omega_1 "
          f"difference z = {z:.2f}; spectrum level slow/exact over 0.1 < omega < 3: "
          f"X {level:.3f}, total protein {level_slow:.3f}")


def separation_table(lanes: int, t1: float, tables: Tables) -> None:
    base = jt.preset("fig2b")
    ts = np.arange(40.0, t1, 0.25)
    ix = AUTOREPRESSOR_SPECIES.index("X")
    print(f"\nError of the reduction against the time-scale separation ({lanes} lanes, t = 40.."
          f"{t1:g}; per-lane time means and variances; z = two-sample score over lanes)")
    tables.table("separation", f"error of the reduction against the time-scale separation "
                 f"({lanes} lanes, t = 40..{t1:g})",
                 ["kmd = km1 = km2", "quantity", "exact", "slow-scale", "z",
                  "events exact / slow"])
    print("| kmd = km1 = km2 | quantity | exact | slow-scale | z | events exact / slow |")
    print("| --- | --- | --- | --- | --- | --- |")
    for scale in (1.0, 0.1, 0.01):
        p = base.replace(**{k: getattr(base, k) * scale
                            for k in ("kpd", "kmd", "kp1", "km1", "kp2", "km2")})
        start = jt.ssa.autorepressor_counts(p, X=4)
        net = jt.ssa.autorepressor(p)
        exact = jt.ssa.simulate(net, jt.ssa.init_state(net, start, jax.random.key(7), lanes=lanes,
                                               capacity=256), ts=ts)
        slow = jt.ssa.simulate_slow_scale(p, start, jax.random.key(8), lanes, ts=ts, capacity=256)
        ratio = exact.events.sum() / slow.events.sum()
        for name, f in (("Y", slow_variable), ("X", lambda c: c[..., ix])):
            e, s = (f(r.counts).astype(float) for r in (exact, slow))
            for what, fe, fs in (("mean", e.mean(0), s.mean(0)),     # per lane
                                 ("var", e.var(0, ddof=1), s.var(0, ddof=1))):
                z = (fe.mean() - fs.mean()) / math.sqrt(fe.var(ddof=1) / lanes
                                                         + fs.var(ddof=1) / lanes)
                print(f"| {p.kmd:g} | {what} {name} | {fe.mean():.3f} | {fs.mean():.3f} | "
                      f"{z:+.1f} | {ratio:.0f} |")
                tables.row("separation", f"{p.kmd:g}", f"{what} {name}", round(fe.mean(), 3),
                           round(fs.mean(), 3), f"{z:+.1f}", f"{ratio:.0f}x")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--seeds", type=int, default=200)
    ap.add_argument("--t1", type=float, default=800.0)
    ap.add_argument("--lanes", type=int, default=96)
    ap.add_argument("--t1-separation", type=float, default=400.0)
    ap.add_argument("--skip-spectrum", action="store_true")
    ap.add_argument("--skip-separation", action="store_true")
    add_json_option(ap)
    args = ap.parse_args()
    tables = Tables(args.json)
    print(f"jax {jax.__version__}, {jax.devices()[0].platform}")
    if not args.skip_spectrum:
        spectrum_side_by_side(args.seeds, args.t1, tables)
    if not args.skip_separation:
        separation_table(args.lanes, args.t1_separation, tables)
    tables.write()


if __name__ == "__main__":
    # A benchmark owns its process: the setting the command uses (one pinned core, no
    # intra-op threads), before the first jax array.
    import jaxtissue

    jaxtissue.configure_cpu()
    main()
