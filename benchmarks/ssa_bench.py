"""SSA throughput of jaxtissue beside other tools, run side by side (issue 3, item 7).

    bash benchmarks/setup_ssa.sh                                  # other tools, own venv
    benchmarks/.bench-env-ssa/bin/python benchmarks/ssa_bench.py  # or any python with jaxtissue

Cases:
  (i)   one long delayed birth-death trajectory (0 -> X at 10 after tau = 1, X -> 0 at 1):
        jaxtissue (one lane) vs bioscrape (its delay simulator samples on the output grid, so
        its delays are unbiased only with an output step much smaller than tau; we use
        tau / 100) and StochPy's DelayedDirect.
  (ii)  non-delayed birth-death ensemble (DSMTS 001-01): jaxtissue lanes vs GillesPy2's
        compiled SSACSolver trajectories.
  (iii) the auto-repressor with T (preset fig4) on 1560 lanes over dt_mech = 0.05 steps:
        events per second and queue bytes per lane.
Events of the other tools are counted as the same expected number of events (same model,
same time span), measured by jaxtissue. Timings are wall-clock on a shared machine: compare
the ratios printed side by side.
"""

from __future__ import annotations

import argparse
import os
import sys
import time

import jax
import numpy as np

import jaxtissue as jt


def timed(fn, repeat=3):
    """Best wall time of ``repeat`` calls (the machine is shared: the best is the least disturbed)."""
    best = np.inf
    out = None
    for _ in range(repeat):
        t0 = time.perf_counter()
        out = fn()
        best = min(best, time.perf_counter() - t0)
    return best, out


def jt_run(net, x0, lanes, t1, n_out, capacity=64, key=0):
    state = jt.init_state(net, x0, jax.random.key(key), lanes=lanes, capacity=capacity)
    times = np.linspace(t1 / n_out, t1, n_out)
    jt.simulate(net, state, times, chunk=n_out)           # compile
    sec, rec = timed(lambda: jt.simulate(net, state, times, chunk=n_out))
    return sec, int(rec.events.sum()), rec


def case_delayed(t1: float, rows: list):
    A, B, tau = 10.0, 1.0, 1.0
    net = jt.Network(("X",), [jt.Reaction("birth", {}, {"X": 1}, A, delay=tau),
                              jt.Reaction("death", {"X": 1}, {}, B)])
    sec, ev, _ = jt_run(net, [0], 1, t1, 100)
    rows.append(("(i) delayed birth-death, 1 trajectory", "jaxtissue", ev, sec))
    try:
        from bioscrape.simulator import py_simulate_model
        from bioscrape.types import Model

        # bioscrape's delay reactions: delay_type "fixed" on the birth channel.
        m = Model(species=["X"],
                  reactions=[([], [], "massaction", {"k": A}, "fixed", [], ["X"], {"delay": tau}),
                             (["X"], [], "massaction", {"k": B})],
                  initial_condition_dict={"X": 0})
        grid = np.arange(0, t1, tau / 100)
        sec_b, _ = timed(lambda: py_simulate_model(grid, Model=m, stochastic=True, delay=True))
        rows.append(("(i) delayed birth-death, 1 trajectory", "bioscrape (dt = tau/100)", ev, sec_b))
    except Exception as err:  # noqa: BLE001 - any failure is reported in the table
        rows.append(("(i) delayed birth-death, 1 trajectory", f"bioscrape: {type(err).__name__}: {err}"[:80], 0, np.nan))
    try:
        import stochpy  # noqa: F401

        rows.append(("(i) delayed birth-death, 1 trajectory", "StochPy DelayedDirect: not run (needs a PSC model file)", 0, np.nan))
    except Exception as err:  # noqa: BLE001
        rows.append(("(i) delayed birth-death, 1 trajectory", f"StochPy: {type(err).__name__}"[:80], 0, np.nan))


def case_ensemble(lanes: int, rows: list):
    lam, mu, x0, t1 = 0.1, 0.11, 100, 50.0
    net = jt.Network(("X",), [jt.Reaction("birth", {"X": 1}, {"X": 2}, lam),
                              jt.Reaction("death", {"X": 1}, {}, mu)])
    sec, ev, _ = jt_run(net, [x0], lanes, t1, 50)
    label = f"(ii) birth-death ensemble, {lanes} runs"
    rows.append((label, "jaxtissue", ev, sec))
    try:
        # GillesPy2 finds the scons builder on PATH; it lives beside this venv's python.
        os.environ["PATH"] = os.path.dirname(sys.executable) + os.pathsep + os.environ["PATH"]
        import gillespy2

        model = gillespy2.Model(name="bd")
        k1 = gillespy2.Parameter(name="k1", expression=lam)
        k2 = gillespy2.Parameter(name="k2", expression=mu)
        model.add_parameter([k1, k2])
        X = gillespy2.Species(name="X", initial_value=x0)
        model.add_species([X])
        model.add_reaction([gillespy2.Reaction(name="b", reactants={X: 1}, products={X: 2}, rate=k1),
                            gillespy2.Reaction(name="d", reactants={X: 1}, products={}, rate=k2)])
        model.timespan(np.linspace(0, t1, 51))
        solver = gillespy2.SSACSolver(model=model)
        model.run(solver=solver, number_of_trajectories=2)              # compile
        sec_g, _ = timed(lambda: model.run(solver=solver, number_of_trajectories=lanes))
        rows.append((label, "GillesPy2 SSACSolver", ev, sec_g))
    except Exception as err:  # noqa: BLE001
        rows.append((label, f"GillesPy2: {type(err).__name__}: {err}"[:80], 0, np.nan))


def case_tissue(lanes: int, steps: int, rows: list):
    p = jt.preset("fig4")
    net = jt.autorepressor(p, with_T=True)
    state = jt.init_state(net, jt.autorepressor_counts(p, X=5), jax.random.key(3), lanes=lanes,
                          capacity=256)
    step = jax.jit(lambda s, t: jt.advance(net, s, t))
    state = step(state, 0.05)
    jax.block_until_ready(state)

    def window():
        st = state
        for k in range(steps):
            st = step(st, 0.05 * (k + 2))
        return jax.block_until_ready(st)

    sec, end = timed(window)
    ev = int(((np.asarray(end.events).astype(np.int64) - np.asarray(state.events)) % 2 ** 32).sum())
    assert not np.asarray(end.overflow).any()
    qbytes = state.queue.dtype.itemsize * state.queue.shape[0] * state.queue.shape[2]
    rows.append((f"(iii) auto-repressor + T, {lanes} lanes, {steps} x dt 0.05 "
                 f"(queue {qbytes} B/lane)", "jaxtissue", ev, sec))


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--t1", type=float, default=2000.0, help="length of case (i)")
    ap.add_argument("--ensemble", type=int, default=2000, help="runs of case (ii)")
    ap.add_argument("--lanes", type=int, default=1560, help="lanes of case (iii)")
    ap.add_argument("--steps", type=int, default=2, help="dt_mech steps of case (iii)")
    args = ap.parse_args()
    rows: list = []
    case_delayed(args.t1, rows)
    case_ensemble(args.ensemble, rows)
    case_tissue(args.lanes, args.steps, rows)
    print(f"{'case':<62} {'tool':<40} {'events':>11} {'s':>8} {'Mev/s':>8} {'ratio':>7}")
    base = {}
    for case, tool, ev, sec in rows:
        rate = ev / sec / 1e6 if np.isfinite(sec) and sec > 0 else np.nan
        if tool == "jaxtissue":
            base[case] = rate
        ratio = base.get(case, np.nan) / rate if rate == rate and tool != "jaxtissue" else np.nan
        print(f"{case:<62} {tool:<40} {ev:>11d} {sec:>8.3f} {rate:>8.3f} {ratio:>7.1f}")
    print("ratio = jaxtissue events/s over the tool's on the same case")


if __name__ == "__main__":
    main()
