"""``jaxtissue stability``: linear stability of the uniform tissue state vs B_T (MODEL.md 8)."""

from __future__ import annotations

import argparse

import numpy as np

from ..cli import add_out_option, add_preset_option, add_set_option
from ..errors import ParameterError
from ..params import parse_assignments, preset

NAME = "stability"
HELP = ("rightmost characteristic roots of the uniform tissue state, per spatial mode, against "
        "B_T; writes stability.csv, stability_modes.csv and stability.png")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.epilog = ("stability.csv: one row per B_T with columns B_T, x_star, theta_star, "
                     "max_real (largest Re over all modes), uniform_real, uniform_imag (mode "
                     "mu = 0), lone_real, lone_imag (the lone cell without T). "
                     "stability_modes.csv: B_T, mu, real, imag for every distinct Laplacian "
                     "mode -mu of the rows x cols stripe (L_ij = 1).")
    add_preset_option(parser, default="fig3")
    add_set_option(parser)
    parser.add_argument("--b-t", type=float, nargs=2, default=(1e-4, 1.0), metavar=("MIN", "MAX"),
                        help="B_T range, log-spaced (default 1e-4 1)")
    parser.add_argument("--points", type=int, default=9, help="number of B_T values (default 9)")
    parser.add_argument("--rows", type=int, default=24, help="stripe rows (default 24)")
    parser.add_argument("--cols", type=int, default=65, help="stripe columns (default 65)")
    add_out_option(parser)


def run(args: argparse.Namespace) -> int:
    from ..bifurcation import steady_state_summary, tissue_stability
    from ..io import write_csv
    from ..lattice import hex_neighbours
    from ..plotting import plot_tissue_stability

    if args.points < 1:
        raise ParameterError(f"points must be >= 1, got {args.points!r}")
    lo, hi = args.b_t
    if not 0 < lo <= hi:
        raise ParameterError(f"b-t must be (MIN, MAX) with 0 < MIN <= MAX, got {(lo, hi)!r}")
    params = preset(args.preset, **parse_assignments(args.set))
    b_t = np.geomspace(lo, hi, args.points)
    table = tissue_stability(params, b_t, hex_neighbours(args.rows, args.cols))
    uniform = table.roots[:, 0]
    out = args.out
    write_csv(out / "stability.csv", {
        "B_T": b_t, "x_star": table.x_star, "theta_star": table.theta_star,
        "max_real": table.max_real, "uniform_real": uniform.real, "uniform_imag": uniform.imag,
        "lone_real": table.lone_root.real, "lone_imag": table.lone_root.imag})
    k = table.mu.size
    write_csv(out / "stability_modes.csv", {
        "B_T": np.repeat(b_t, k), "mu": np.tile(table.mu, b_t.size),
        "real": table.roots.real.ravel(), "imag": table.roots.imag.ravel()})
    plot_tissue_stability(b_t, table.max_real, uniform, table.lone_root, out / "stability.png",
                          title=f"uniform tissue state, preset {args.preset}, {k} distinct modes")
    s = steady_state_summary(params)
    print(f"x* = {s['x_star']:.6g}, p/B = {s['p_over_B']:.4g}; max Re over {k} modes from "
          f"{table.max_real.min():.4g} to {table.max_real.max():.4g}; lone cell Re = "
          f"{table.lone_root.real[0]:.4g}")
    print(f"wrote {out / 'stability.csv'}, {out / 'stability_modes.csv'}, {out / 'stability.png'}")
    return 0
