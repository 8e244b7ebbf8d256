"""``jaxtissue dde``: integrate the deterministic model (Eqs. 10-11) of a lone cell or a tissue."""

from __future__ import annotations

import dataclasses
import math

import jax
import jax.numpy as jnp
import numpy as np

from .. import dde, kinetics, lattice
from ..bifurcation import linearise
from ..cli import (add_checkpoint_option, add_devices_option, add_out_option, add_preset_option,
                   add_progress_option, add_set_option, options_record, parse_assignments)
from ..cost import check_memory
from ..errors import ParameterError
from ..io import prepare_out_dir, write_csv, write_run_json
from ..params import KineticParams, check_time_step, preset
from ..validation import check_positive, check_positive_int, plain
from ..plotting import plot_trajectory

NAME = "dde"
HELP = "integrate the delay-differential model of a lone cell or a hexagonal tissue"

# Rows written when --save-dt is not given: enough for a smooth plot, small enough for a CSV.
AUTO_ROWS = 2000


def add_arguments(parser):
    add_set_option(parser)
    add_preset_option(parser, default="fig3")
    parser.add_argument("--cells", choices=("1", "lattice"), default="1",
                        help="a lone cell without T (1, default) or a hexagonal tissue "
                        "(lattice) with T exchange between neighbours, all L_ij = 1")
    parser.add_argument("--rows", type=int, default=24, help="lattice rows (default 24)")
    parser.add_argument("--cols", type=int, default=65,
                        help="lattice columns, periodic (default 65)")
    parser.add_argument("--t1", type=float, default=60.0,
                        help="end time, a multiple of --dt (default 60)")
    parser.add_argument("--dt", type=float, default=0.005,
                        help="time step; tau/dt must be an integer (default 0.005); refused when "
                        "too small for the precision (see --x64), beyond the method's linear "
                        "stability bound at the steady state, or overshooting the first step")
    parser.add_argument("--method", choices=dde.METHODS, default="euler",
                        help="explicit Euler (the paper's, default) or classical RK4")
    parser.add_argument("--history", choices=("constant", "random"), default="constant",
                        help="x for t <= 0: constant x0 (default), or random: "
                        "x0 (1 + 0.5 sin(pi t / tau + phi)) with one uniform phase phi per cell; "
                        "theta = 0 for t <= 0 in both")
    parser.add_argument("--x0", type=float, default=1.0,
                        help="history level of x (concentration, default 1)")
    parser.add_argument("--seed", type=int, default=0, help="seed of the random phases (default 0)")
    parser.add_argument("--save-dt", type=float, default=None,
                        help="time between saved rows, a multiple of --dt "
                        f"(default: about {AUTO_ROWS} rows)")
    add_devices_option(parser, "the cell axis")
    add_checkpoint_option(parser)
    add_progress_option(parser)
    add_out_option(parser)


def _save_stride(t1: float, dt: float, save_dt: float | None) -> tuple[int, int]:
    """Steps between saved rows and the steps of the whole run."""
    n_total = int(round(t1 / dt))
    if save_dt is None:
        return max(1, math.ceil(n_total / AUTO_ROWS)), n_total
    check_positive("--save-dt", save_dt)
    stride = int(round(save_dt / dt))
    if stride < 1 or abs(save_dt / dt - stride) > 1e-9 * max(1.0, save_dt / dt):
        raise ParameterError(f"--save-dt must be a multiple of --dt {plain(dt)}, got "
                             f"{plain(save_dt)}")
    return stride, n_total


def _step_rates(p: KineticParams, lone: bool) -> np.ndarray:
    """Eigenvalues of the instantaneous Jacobian at the steady state, over the spatial modes
    (Laplacian eigenvalues -mu, 0 <= mu <= 12 on the hexagonal lattice with L_ij = 1)."""
    J0, _, Jc = (np.asarray(a, float) for a in linearise(p, lone=lone))
    mus = (0.0,) if lone else (0.0, 12.0)
    return np.concatenate([np.linalg.eigvals(J0 - float(p.alpha) * mu * Jc) for mu in mus])


def memory_need(n_cells: int, components: int, m: int, method: str, rows: int) -> float:
    """Bytes a run needs: the ring of m past values (two for RK4) with the ~5 copies a segment
    makes of it (gathers, outputs, scatter), the saved rows (device and host, and three int64
    tables of their steps), the neighbour table."""
    item = np.dtype(jax.dtypes.canonicalize_dtype(np.float64)).itemsize
    ring = m * (2 if method == "rk4" else 1) * 5
    return (n_cells * (components * item * (ring + 2 * rows) + (0 if n_cells == 1 else 6 * 16))
            + 24 * rows)


def run(args):
    out = prepare_out_dir(args.out)
    p: KineticParams = preset(args.preset, **parse_assignments(args.set))
    check_positive("--t1", args.t1)
    check_positive("--dt", args.dt)
    if not np.isfinite(args.x0) or args.x0 < 0:
        raise ParameterError(f"--x0 must be a finite number >= 0, got {plain(args.x0)}")
    tau = float(p.tau)
    m = dde.steps_per_delay(tau, args.dt)
    lone = args.cells == "1"
    n_cells = 1
    if not lone:
        check_positive_int("--rows", args.rows)
        check_positive_int("--cols", args.cols, 3)
        n_cells = args.rows * args.cols
    stride, n_total = _save_stride(args.t1, args.dt, args.save_dt)
    n_rows = n_total // stride + 1
    check_memory(f"dde with {n_cells} cells, tau/dt = {m} and {n_rows} saved rows",
                 memory_need(n_cells, 1 if lone else 2, m, args.method, n_rows))
    ts = np.arange(0, n_total + 1, stride) * args.dt
    if not lone:
        nbrs = lattice.hex_neighbours(args.rows, args.cols)
    phase = jnp.asarray(np.random.default_rng(args.seed).uniform(0, 2 * np.pi, n_cells))
    if args.history == "constant":
        def x_hist(t):
            return jnp.full(n_cells, args.x0)
    else:
        def x_hist(t):
            return args.x0 * (1.0 + 0.5 * jnp.sin(np.pi * t / tau + phase))
    if lone:
        f, history, fargs = kinetics.cell_rhs, (lambda t: x_hist(t)[0]), p
    else:
        f, fargs = kinetics.tissue_rhs, (p, nbrs)

        def history(t):
            return x_hist(t), jnp.zeros(n_cells)
    y0, y_past = history(jnp.asarray(0.0)), history(jnp.asarray(-tau))
    star = kinetics.steady_state(p, lone=lone)
    y0s = [np.asarray(a) for a in jax.tree.leaves(y0)]
    slope = [np.abs(np.asarray(a)) * args.dt for a in jax.tree.leaves(f(0.0, y0, y_past, fargs))]
    check_time_step(args.dt, args.t1, tau, method=args.method, y0=y0s, increment=slope,
                    scale=[np.maximum(np.abs(a).max(), abs(float(s))) for a, s in zip(y0s, star)],
                    rates=_step_rates(p, lone))
    sol = dde.solve_chunked(f, history, tau, fargs, t1=args.t1, dt=args.dt, ts=ts,
                            method=args.method, progress=args.progress,
                            checkpoint=args.checkpoint, devices=args.devices)
    if lone:
        columns = {"t": ts, "x": np.asarray(sol.ys)}
    else:
        x, theta = (np.asarray(a) for a in sol.ys)
        columns = {"t": ts, "x_mean": x.mean(1), "x_std": x.std(1),
                   "x_min": x.min(1), "x_max": x.max(1), "theta_mean": theta.mean(1)}
    write_csv(out / "trajectory.csv", columns)
    plot_trajectory(columns, out / "trajectory.png",
                    title=f"{'lone cell' if lone else f'{n_cells} cells'}, {args.method}, "
                    f"dt={args.dt:g}, A={float(p.A):g}, B={float(p.B):g}, tau={tau:g}")
    write_run_json(out / "run.json", {
        "command": NAME, **options_record(args),
        "params": {f.name: (getattr(p, f.name) if isinstance(getattr(p, f.name), str)
                            else float(getattr(p, f.name))) for f in dataclasses.fields(p)}})
    print(f"wrote {out / 'trajectory.csv'} ({len(ts)} rows), {out / 'trajectory.png'}")
