"""Cost of the coupled tissue on the 1560-cell stripe, part by part, and its headline runs.

Prints four tables (jaxtissue only: no other tool simulates this coupled model):
1. cost per mechanics step dt = 0.05 of each part of the coupled step (kinetics, transport,
   mechanics, T1, division, recording), deterministic (Euler, dt = 0.005) and stochastic,
   each a jitted scan of the part alone, divided by its steps;
2. fig3a as printed to t = 340 (1560 cells, Euler dt = 0.005, moving tissue, a frame per time
   unit): wall time of ``run_coupled`` with and without its compilation;
3. stochastic events/s at 1560 cells: the coupled step (SSA + transport + mechanics + T1)
   against the engine alone on the same lanes and windows, from the same start;
4. fig3b and fig4 as printed: expected SSA events per cell and time unit at the uniform
   steady state, and what t = 340 would take at the measured events/s.

Precision float32 (JAX's default); threads: XLA's default on this machine (state it with the
numbers; run under ``taskset -c 0`` to pin to one core).

    python benchmarks/coupled_bench.py [--quick]
"""

from __future__ import annotations

import argparse
import os
import time

import jax
import jax.numpy as jnp
import numpy as np

import jaxtissue as jt
from jaxtissue import coupled as cp
from jaxtissue import dde, ssa
from jaxtissue.coupled.run import _frame, check_frame
from jaxtissue.kinetics import tissue_rhs
from jaxtissue.tissue import mechanics_step, neighbour_table, proliferate, stripe, t1_pass
from jaxtissue.workflows.scenarios import SCENARIOS, event_rate, setup


def best(fn, repeats=3):
    """Fastest of ``repeats`` timed calls after one untimed (compiling) call, seconds."""
    jax.block_until_ready(fn())
    out = []
    for _ in range(repeats):
        t = time.perf_counter()
        jax.block_until_ready(fn())
        out.append(time.perf_counter() - t)
    return min(out)


def scan(body, carry, n):
    """A timed call of a jitted scan of ``body`` over ``n`` steps from ``carry`` (compiled
    once: the function is built here, outside the timed lambda)."""
    fn = jax.jit(lambda c: jax.lax.scan(lambda c, _: (body(c), None), c, None, length=n)[0])
    return lambda: fn(carry)


def parts(rows, cols, steps):
    """Table 1: ms per mechanics step of each part."""
    out = []
    mesh = stripe(rows, cols)
    tp = jt.TissueParams()
    kp3 = jt.preset("fig3")
    det = cp.Coupling()
    st = cp.init_state(mesh, kp3, tp, det, jax.random.key(0))
    args = (mesh.cell_alive, (kp3, neighbour_table(mesh)))
    f = dde.masked(tissue_rhs)
    sec = best(scan(lambda k: dde.advance(f, k, 10, args), st.kinetics, steps))
    out.append(("kinetics, deterministic (10 Euler steps)", sec / steps))
    demo = setup("demo")
    sto = cp.Coupling(kinetics="stochastic")
    ss = cp.init_state(mesh, demo.kinetic, tp, sto, jax.random.key(0))
    net = cp.network_of(demo.kinetic, sto)
    windows = jnp.arange(1, steps + 1) * tp.dt
    run_ssa = jax.jit(lambda s: jax.lax.scan(lambda s, t: (ssa.advance(net, s, t), None), s,
                                             windows)[0])
    sec = best(lambda: run_ssa(ss.kinetics), repeats=1)
    out.append(("kinetics, stochastic (demo numbers, exact SSA)", sec / steps))
    T = ss.kinetics.counts[:, 4]
    sec = best(scan(lambda T: cp.transport(mesh, T, 0.05, 0.05).T, T, steps))
    out.append(("transport of T (Eq. 12, conservative)", sec / steps))
    key = jax.random.key(1)
    sec = best(scan(lambda m: mechanics_step(m, tp, key), mesh, steps))
    out.append(("mechanics (Eq. 2 with noise)", sec / steps))
    sec = best(scan(lambda m: t1_pass(m, tp.t1_threshold, tp.t1_new_length).mesh, mesh,
                    steps))
    out.append(("T1 pass", sec / steps))
    tpd = tp.replace(division=True, division_trigger="reference")
    big = stripe(rows, cols, cell_capacity=2 * rows * cols,
                 vertex_capacity=2 * cols * (rows + 1) + 2 * rows * cols)
    s0 = jnp.where(big.cell_alive, tp.S0, 0.0)
    sec = best(scan(lambda c: proliferate(c[0], c[1], tpd, 8)[:2], (big, s0), steps))
    out.append(("growth and division (none due)", sec / steps))
    per_frame = []
    for _ in range(3):
        t = time.perf_counter()
        check_frame(_frame(st, kp3, tp, det, 0.05), st)
        per_frame.append(time.perf_counter() - t)
    out.append(("recording + check of one frame (host, per frame)", min(per_frame[1:])))
    sec = best(lambda: cp.run_chunk(st, kp3, tp, det, None, key, steps)[0])
    out.append(("full step, deterministic", sec / steps))
    sec = best(lambda: cp.run_chunk(ss, demo.kinetic, tp, sto, net, key, steps)[0], repeats=1)
    out.append(("full step, stochastic (demo numbers)", sec / steps))
    return out


def fig3a(t1):
    s = setup("fig3a", t1=t1)
    mesh = stripe(s.rows, s.cols)
    cycle = cp.lone_cycle(s.kinetic)
    t = time.perf_counter()
    cp.run_coupled(mesh, s.kinetic, s.tissue, s.coupling, jax.random.key(0), 1.0, cycle=cycle,
                   progress=False)
    first = time.perf_counter() - t
    t = time.perf_counter()
    run = cp.run_coupled(mesh, s.kinetic, s.tissue, s.coupling, jax.random.key(0), s.t1,
                         cycle=cycle, progress=False)
    sec = time.perf_counter() - t
    return first, sec, len(run.frames)


def events_rate(rows, cols, steps):
    """Table 3: events/s of the coupled step against the engine alone (same start)."""
    demo = setup("demo")
    tp = jt.TissueParams()
    sto = cp.Coupling(kinetics="stochastic")
    mesh = stripe(rows, cols)
    st = cp.init_state(mesh, demo.kinetic, tp, sto, jax.random.key(0))
    net = cp.network_of(demo.kinetic, sto)
    windows = jnp.arange(1, steps + 1) * tp.dt
    alone = jax.jit(lambda s: jax.lax.scan(lambda s, t: (ssa.advance(net, s, t), None), s,
                                           windows)[0])

    def events(a, b):
        return int(((np.asarray(b.events).astype(np.int64) - np.asarray(a.events)) % 2**32).sum())

    out = {}
    for name, fn in (("engine alone", lambda: alone(st.kinetics)),
                     ("coupled step", lambda: cp.run_chunk(st, demo.kinetic, tp, sto, net,
                                                           jax.random.key(1), steps)[0].kinetics)):
        jax.block_until_ready(fn())
        secs = []
        for _ in range(3):
            t = time.perf_counter()
            end = jax.block_until_ready(fn())
            secs.append(time.perf_counter() - t)
        out[name] = (events(st.kinetics, end), min(secs))
    return out


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rows", type=int, default=24)
    ap.add_argument("--cols", type=int, default=65)
    ap.add_argument("--steps", type=int, default=40, help="mechanics steps per timed scan")
    ap.add_argument("--t1", type=float, default=340.0, help="end time of the fig3a run")
    ap.add_argument("--quick", action="store_true", help="t1 = 34 for fig3a")
    a = ap.parse_args()
    print(f"jax {jax.__version__}, {jax.devices()[0]}, float32, {os.cpu_count()} cores, "
          f"XLA_FLAGS={os.environ.get('XLA_FLAGS', '(default)')}, "
          f"{time.strftime('%Y-%m-%d %H:%M UTC', time.gmtime())}")
    print(f"\n1. cost per mechanics step dt = 0.05, {a.rows * a.cols} cells")
    for name, sec in parts(a.rows, a.cols, a.steps):
        print(f"  {name:52s} {sec * 1e3:9.3f} ms")
    t1 = 34.0 if a.quick else a.t1
    first, sec, n = fig3a(t1)
    print(f"\n2. fig3a to t = {t1:g}: {sec:.1f} s ({n} frames; a t = 1 run with compilation "
          f"took {first:.1f} s); target <= 10 s for t = 340")
    rate = events_rate(a.rows, a.cols, 20)
    print(f"\n3. stochastic events/s, {a.rows * a.cols} lanes, 20 windows of 0.05 (demo numbers)")
    for name, (ev, s) in rate.items():
        print(f"  {name:20s} {ev:12d} events {s:8.3f} s {ev / s / 1e6:8.2f} M events/s")
    (ea, sa), (ec, sc) = rate["engine alone"], rate["coupled step"]
    print(f"  coupled / alone: {(ec / sc) / (ea / sa):.2f} (target >= 0.8)")
    measured = ea / sa
    print(f"\n4. the printed numbers, exact SSA at {measured / 1e6:.1f} M events/s")
    for name in ("fig3b", "fig4"):
        s = setup(name)
        r = event_rate(s.kinetic)
        total = r * s.rows * s.cols * s.t1
        print(f"  {name}: {r:.3g} events per cell and time unit at x* = "
              f"{float(jt.steady_state(s.kinetic).x):.1f}; t = {s.t1:g} on {s.rows * s.cols} "
              f"cells: {total:.2g} events, ~{total / measured / 3600:.1f} h")


if __name__ == "__main__":
    main()
