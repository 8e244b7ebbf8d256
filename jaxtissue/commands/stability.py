"""``jaxtissue stability``: linear stability of the uniform tissue state against B_T
(docs/model.md section 8)."""

from __future__ import annotations

import argparse

import numpy as np

from ..bifurcation import steady_state_summary, tissue_stability
from ..cli import (add_out_option, add_preset_option, add_set_option, check_range, options_record,
                   parse_assignments)
from ..cost import check_memory
from ..errors import ParameterError
from ..io import prepare_out_dir, write_csv, write_run_json
from ..lattice import hex_neighbours
from ..orbits import sync_stability
from ..params import preset
from ..validation import check_positive_int
from ..plotting import plot_sync_stability, plot_tissue_stability

NAME = "stability"
HELP = ("rightmost characteristic roots of the uniform tissue state, per spatial mode, against "
        "B_T; writes stability.csv, stability_modes.csv, stability.png and run.json; with "
        "--sync the Floquet growth rates of the synchronous orbit per mode instead")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.epilog = ("stability.csv: one row per B_T with columns B_T, x_star, theta_star, "
                     "max_real (largest Re over all modes), uniform_real, uniform_imag (mode "
                     "mu = 0), lone_real, lone_imag (the lone cell without T). "
                     "stability_modes.csv: B_T, mu, real, imag for every distinct Laplacian "
                     "mode -mu of the rows x cols stripe (L_ij = 1). With --sync: "
                     "sync_stability.csv (kappa, Lambda = ln|leading multiplier| / T, modulus "
                     "of the leading multiplier, and at kappa = 0 that of the phase mode), "
                     "sync_modes.csv (mu, kappa, Lambda of every distinct mode of the stripe), "
                     "sync_stability.png and run.json.")
    add_preset_option(parser, default="fig3")
    add_set_option(parser)
    parser.add_argument("--b-t", type=float, nargs=2, default=(1e-4, 1.0), metavar=("MIN", "MAX"),
                        help="B_T range, log-spaced (default 1e-4 1)")
    parser.add_argument("--points", type=int, default=None,
                        help="number of B_T values (default 9), or of kappa values with --sync "
                        "(default 31)")
    parser.add_argument("--rows", type=int, default=24, help="stripe rows (default 24)")
    parser.add_argument("--cols", type=int, default=65, help="stripe columns (default 65)")
    parser.add_argument("--sync", action="store_true",
                        help="stability of the synchronous periodic orbit per spatial mode "
                        "(Floquet multipliers, docs/model.md section 11) at the preset's B_T, "
                        "over kappa in [-9 alpha, 0] (--points values, default 31 with --sync)")
    parser.add_argument("--steps-per-delay", type=int, default=120,
                        help="with --sync: solver steps per delay of the orbit (default 120)")
    add_out_option(parser)


def run(args: argparse.Namespace) -> int:
    if args.sync:
        return _run_sync(args)
    out = prepare_out_dir(args.out)
    args.points = 9 if args.points is None else args.points
    check_positive_int("--points", args.points)
    check_positive_int("--rows", args.rows)
    check_positive_int("--cols", args.cols, 3)
    lo, hi = check_range("--b-t", args.b_t, equal=True)
    sets = parse_assignments(args.set)
    if "B_T" in sets:
        raise ParameterError("B_T is scanned here: give its range with --b-t MIN MAX, not --set "
                             f"B_T={sets['B_T']}")
    cells = args.rows * args.cols
    # The dense Laplacian of the stripe and its eigendecomposition's work arrays.
    check_memory(f"stability of a {args.rows} x {args.cols} stripe", 4 * 8.0 * cells ** 2)
    params = preset(args.preset, **sets).replace(B_T=lo)
    s = steady_state_summary(params)
    b_t = np.geomspace(lo, hi, args.points)
    table = tissue_stability(params, b_t, hex_neighbours(args.rows, args.cols))
    uniform = table.roots[:, 0]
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
    print(f"x* = {s['x_star']:.6g}, p/B = {s['p_over_B']:.4g}; max Re over {k} modes from "
          f"{table.max_real.min():.4g} to {table.max_real.max():.4g}; lone cell Re = "
          f"{table.lone_root.real[0]:.4g}")
    write_run_json(out / "run.json", {"command": NAME, **options_record(args), "modes": k})
    print(f"wrote {out / 'stability.csv'}, {out / 'stability_modes.csv'}, {out / 'stability.png'}, "
          f"{out / 'run.json'}")
    return 0


def _run_sync(args: argparse.Namespace) -> int:
    out = prepare_out_dir(args.out)
    args.points = 31 if args.points is None else args.points
    check_positive_int("--points", args.points, 2)
    check_positive_int("--rows", args.rows)
    check_positive_int("--cols", args.cols, 3)
    check_positive_int("--steps-per-delay", args.steps_per_delay, 4)
    cells = args.rows * args.cols
    check_memory(f"stability of a {args.rows} x {args.cols} stripe", 4 * 8.0 * cells ** 2)
    params = preset(args.preset, **parse_assignments(args.set))
    res = sync_stability(params, points=args.points, modes=hex_neighbours(args.rows, args.cols),
                         steps_per_delay=args.steps_per_delay)
    write_csv(out / "sync_stability.csv", {
        "kappa": res.kappa, "Lambda": res.growth, "modulus": np.abs(res.leading),
        "neutral_modulus": np.abs(res.neutral)})
    alpha = float(params.alpha)
    write_csv(out / "sync_modes.csv", {
        "mu": -res.mode_kappa / alpha if alpha > 0 else np.zeros_like(res.mode_kappa),
        "kappa": res.mode_kappa, "Lambda": res.mode_growth})
    plot_sync_stability(res.kappa, res.growth, res.mode_kappa, res.mode_growth,
                        out / "sync_stability.png",
                        title=f"synchronous orbit, preset {args.preset}, T = {res.period:.4g}")
    worst = res.max_mode_growth
    print(f"period T = {res.period:.6g}, amplitude {res.orbit.amplitude:.4g}; Lambda over kappa "
          f"from {res.growth.min():.4g} to {res.growth.max():.4g}; largest over the "
          f"{res.mode_kappa.size - 1} non-uniform modes {worst:.4g} "
          f"({'unstable' if worst > 0 else 'stable'} synchrony)")
    write_run_json(out / "run.json", {
        "command": NAME, **options_record(args), "period": res.period,
        "amplitude": res.orbit.amplitude, "modes": int(res.mode_kappa.size),
        "max_mode_growth": worst,
        "neutral_multiplier": float(np.abs(res.neutral[res.kappa == 0][0]))
        if np.any(res.kappa == 0) else None})
    print(f"wrote {out / 'sync_stability.csv'}, {out / 'sync_modes.csv'}, "
          f"{out / 'sync_stability.png'}, {out / 'run.json'}")
    return 0
