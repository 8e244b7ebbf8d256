"""Cost of the coupled tissue on the 1560-cell stripe, part by part, and its headline runs.

Prints four tables in one run (jaxtissue only: no other tool simulates this coupled model):
1. cost per mechanics step dt = 0.05 of each part of the coupled step (kinetics, transport,
   mechanics with and without the step guard, T1, division, recording), deterministic (Euler,
   dt = 0.005) and stochastic, each a jitted scan of the part alone, divided by its steps;
2. fig3a as printed (1560 cells, Euler dt = 0.005, moving tissue, a frame per time unit):
   wall time of ``run_coupled`` to ``--t1`` after its compilation, and t = 340 projected;
3. stochastic events/s at 1560 lanes: the coupled step (SSA + transport + mechanics + T1),
   the coupled step on a frozen tissue, and the engine alone on the same lanes, network (a
   jit argument in every case) and windows, from the same start;
4. fig3b and fig4 as printed: expected SSA events per cell and time unit at the uniform
   steady state with the exact and the slow-scale SSA, and what t = 340 would take at the
   measured events/s (slow-scale: the coupled slow-scale step timed on fig3b's numbers).

The first line gives the precision (float32, JAX's default), the cores this process may use
(``taskset -c 1`` pins it to one), XLA_FLAGS and the load average: quote it with the numbers.

    python benchmarks/coupled_bench.py [--quick]
"""

from __future__ import annotations

import argparse
import os
import time

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

import jaxtissue as jt
from jaxtissue import coupled as cp
from jaxtissue import dde, ssa
from jaxtissue.coupled.run import _frame, check_frame
from jaxtissue.kinetics import tissue_rhs
from jaxtissue.tissue import mechanics_step, neighbour_table, proliferate, stripe, t1_pass
from jaxtissue.ssa.slow_scale import default_y_max
from jaxtissue.cost import event_rate
from jaxtissue.workflows.scenarios import setup

from _record import Tables, add_json_option
from _timing import best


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
    demo = setup("small")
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
    out.append(("mechanics (Eq. 2 with noise), step guard on", sec / steps))
    off = tp.replace(step_guard=False)
    sec = best(scan(lambda m: mechanics_step(m, off, key), mesh, steps))
    out.append(("mechanics (Eq. 2 with noise), step guard off", sec / steps))
    sec = best(scan(lambda m: t1_pass(m, tp.t1_threshold, tp.t1_new_length).mesh, mesh,
                    steps))
    out.append(("T1 pass", sec / steps))
    tpd = tp.replace(division=True, division_trigger="reference")
    big = stripe(rows, cols, cell_capacity=2 * rows * cols,
                 vertex_capacity=2 * cols * (rows + 1) + 2 * rows * cols)
    s0 = jnp.where(big.cell_alive, tp.S0, 0.0)
    sec = best(scan(lambda c: proliferate(c[0], c[1], tpd, 8)[:2], (big, s0), steps))
    out.append(("growth and division (none due)", sec / steps))
    on, guard_off = cp.CoupledModel.build(kp3, tp, det), cp.CoupledModel.build(kp3, off, det)
    for full, name in ((None, "cheap check"), (st, "full topology check")):
        per_frame = []
        for _ in range(3):
            t = time.perf_counter()
            check_frame(_frame(st, on), full)
            per_frame.append(time.perf_counter() - t)
        out.append((f"one frame recorded alone + {name} (host)", min(per_frame[1:])))
    sec = best(lambda: cp.run_chunk(on, st, key, steps)[0])
    out.append(("full step, deterministic", sec / steps))
    sec = best(lambda: cp.run_chunk(guard_off, st, key, steps)[0])
    out.append(("full step, deterministic, step guard off", sec / steps))
    demo_model = cp.CoupledModel.build(demo.kinetic, tp, sto, network=net)
    sec = best(lambda: cp.run_chunk(demo_model, ss, key, steps)[0], repeats=1)
    out.append(("full step, stochastic (demo numbers)", sec / steps))
    return out


def fig3a(t1):
    """Table 2: seconds of a compiled fig3a run to t1 (a t = 10 run compiles first: its chunk
    of 10 frames is the timed run's when t1 is a multiple of 10)."""
    s = setup("fig3a", t1=t1)
    mesh = stripe(s.rows, s.cols)
    cycle = cp.lone_cycle(s.kinetic)
    cp.run_coupled(mesh, s.kinetic, s.tissue, s.coupling, jax.random.key(0), t1=10.0,
                   cycle=cycle, progress=False)
    t = time.perf_counter()
    run = cp.run_coupled(mesh, s.kinetic, s.tissue, s.coupling, jax.random.key(0), t1=s.t1,
                         cycle=cycle, progress=False)
    return time.perf_counter() - t, len(run.frames)


def events_rate(rows, cols, steps, name="small", ssa_method="exact"):
    """Table 3: events/s of the coupled step (moving and frozen tissue) against the engine
    alone, same start, lanes, windows and network."""
    sc = setup(name, overrides={"ssa": ssa_method})
    tp = jt.TissueParams()
    sto = cp.Coupling(kinetics="stochastic", ssa=ssa_method)
    frozen = cp.Coupling(kinetics="stochastic", ssa=ssa_method, mechanics=False)
    mesh = stripe(rows, cols)
    st = cp.init_state(mesh, sc.kinetic, tp, sto, jax.random.key(0))
    y_max = (default_y_max(sc.kinetic, np.asarray(st.kinetics.counts[:, 0]))
             if sto.slow_scale else None)
    net = cp.network_of(sc.kinetic, sto, y_max)
    windows = jnp.arange(1, steps + 1) * tp.dt
    alone = eqx.filter_jit(lambda n, s: jax.lax.scan(lambda s, t: (ssa.advance(n, s, t), None),
                                                     s, windows)[0])

    def events(a, b):
        return int(((np.asarray(b.events).astype(np.int64) - np.asarray(a.events)) % 2**32).sum())

    still = cp.CoupledModel.build(sc.kinetic, tp, frozen, network=net, y_max=y_max)
    moving = cp.CoupledModel.build(sc.kinetic, tp, sto, network=net, y_max=y_max)
    fns = {"engine alone": lambda: alone(net, st.kinetics),
           "coupled, frozen tissue": lambda: cp.run_chunk(still, st, jax.random.key(1),
                                                          steps)[0].kinetics,
           "coupled step": lambda: cp.run_chunk(moving, st, jax.random.key(1), steps)[0].kinetics}
    for fn in fns.values():
        jax.block_until_ready(fn())
    secs = {k: [] for k in fns}
    # Interleaved, so that a change of the machine's load falls on all three alike.
    for _ in range(3):
        for k, fn in fns.items():
            t = time.perf_counter()
            jax.block_until_ready(fn())
            secs[k].append(time.perf_counter() - t)
    return {k: (events(st.kinetics, fns[k]()), min(v)) for k, v in secs.items()}


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rows", type=int, default=24)
    ap.add_argument("--cols", type=int, default=65)
    ap.add_argument("--steps", type=int, default=40, help="mechanics steps per timed scan")
    ap.add_argument("--t1", type=float, default=340.0, help="end time of the fig3a run")
    ap.add_argument("--quick", action="store_true", help="t1 = 40 for fig3a")
    add_json_option(ap)
    a = ap.parse_args()
    tables = Tables(a.json)
    tables.table("parts", f"cost per mechanics step dt = 0.05, {a.rows * a.cols} cells",
                 ["part", "ms per step"])
    tables.table("events", f"stochastic events/s, {a.rows * a.cols} lanes, 20 windows of 0.05",
                 ["numbers", "SSA", "what", "events", "s", "M events/s", "/ engine alone"])
    tables.table("runs", "whole runs", ["run", "t1", "seconds", "what"])
    cores = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count()
    print(f"jax {jax.__version__}, {jax.devices()[0]}, float32, {cores} of {os.cpu_count()} "
          f"cores, XLA_FLAGS={os.environ.get('XLA_FLAGS', '(default)')}, load "
          f"{os.getloadavg()[0]:.1f}, {time.strftime('%Y-%m-%d %H:%M UTC', time.gmtime())}")
    print(f"\n1. cost per mechanics step dt = 0.05, {a.rows * a.cols} cells")
    for name, sec in parts(a.rows, a.cols, a.steps):
        print(f"  {name:52s} {sec * 1e3:9.3f} ms")
        tables.row("parts", name, round(sec * 1e3, 4))
    t1 = 40.0 if a.quick else a.t1
    sec, n = fig3a(t1)
    print(f"\n2. fig3a to t = {t1:g}: {sec:.1f} s compiled ({n} frames); t = 340 projected "
          f"{sec * 340 / t1:.0f} s (target <= 10 s)")
    tables.row("runs", "fig3a, deterministic, 1560 cells", t1, round(sec, 2),
               f"compiled; {n} frames")
    for name, method in (("small", "exact"), ("fig3b", "slow-scale")):
        rate = events_rate(a.rows, a.cols, 20, name, method)
        print(f"\n3. stochastic events/s, {a.rows * a.cols} lanes, 20 windows of 0.05 ({name} "
              f"numbers, {method} SSA)")
        for what, (ev, sec) in rate.items():
            print(f"  {what:24s} {ev:12d} events {sec:8.3f} s {ev / sec / 1e6:8.2f} M events/s")
        (ea, sa) = rate["engine alone"]
        for what, (ev, sec) in rate.items():
            tables.row("events", name, method, what, ev, round(sec, 4),
                       round(ev / sec / 1e6, 2), round((ev / sec) / (ea / sa), 3))
        for what in ("coupled, frozen tissue", "coupled step"):
            ec, sc = rate[what]
            print(f"  {what} / alone: {(ec / sc) / (ea / sa):.2f} (target >= 0.8)")
        ec, sc = rate["coupled step"]
        if method == "exact":
            exact_rate = ec / sc
        if method == "slow-scale":
            slow_rate, slow_step = ec / sc, sc / 20
    print(f"\n4. the printed numbers at t = 340: exact SSA at {exact_rate / 1e6:.1f} M events/s "
          f"(coupled), slow-scale at {slow_rate / 1e6:.1f} M events/s (coupled, fig3b) or at "
          f"least {slow_step * 1e3:.0f} ms per step")
    for name in ("fig3b", "fig4"):
        s = setup(name)
        cells = s.rows * s.cols
        x = float(jt.steady_state(s.kinetic).x)
        for method, per_s in (("exact", exact_rate), ("slow-scale", slow_rate)):
            r = event_rate(s.kinetic, method == "slow-scale")
            total = r * cells * s.t1
            wall = max(total / per_s, slow_step * s.t1 / float(s.tissue.dt))
            print(f"  {name} {method:10s}: {r:9.3g} events per cell and time unit at x* = "
                  f"{x:.1f}; {total:.2g} events on {cells} cells, ~{wall:.0f} s")
            tables.row("runs", f"{name}, {method} SSA (projected)", s.t1, round(wall),
                       f"{total:.2g} events")
    tables.write()


if __name__ == "__main__":
    # A benchmark owns its process: the setting the command uses (one pinned core, no
    # intra-op threads), before the first jax array.
    import jaxtissue

    jaxtissue.configure_cpu()
    main()
