"""``jaxtissue hopf``: the lone cell's Hopf neutral curve (paper Fig. 2a)."""

from __future__ import annotations

import argparse

import numpy as np

from ..bifurcation import hopf_curve_memory, lone_cell_hopf_curve
from ..cli import (add_out_option, add_preset_option, add_set_option, check_range, options_record,
                   parse_assignments)
from ..cost import check_memory
from ..io import prepare_out_dir, write_csv, write_run_json
from ..params import PREFACTORS, preset
from ..plotting import plot_hopf_curve

NAME = "hopf"
HELP = ("continue the lone cell's Hopf neutral curve in the (tau*A, tau*B) plane (Fig. 2a); "
        "writes hopf_curve.csv, hopf.png and run.json")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.epilog = ("hopf_curve.csv has columns prefactor, tau_A, tau_B, omega (the angular "
                     "frequency at onset at the model's tau, default 6; omega*tau does not "
                     "depend on tau), one row per point, each curve from the tau*B bound on its left arm "
                     "to the box bound on its right arm. hopf.png draws the curves with the "
                     "paper's points (3000, 30) and (120, 30).")
    add_preset_option(parser, default="fig2a")
    add_set_option(parser, "model parameter of the preset (fig2a: eps=0.1, delta=0.2); "
                   "only eps, delta (or kp1, km1, kpd, kmd) and tau matter")
    parser.add_argument("--prefactor", choices=PREFACTORS, default=None,
                        help="compute only this prefactor option (derived: c = delta; paper: "
                        "c = eps); default both")
    parser.add_argument("--tau-a", type=float, nargs=2, default=(10.0, 1e5),
                        metavar=("MIN", "MAX"),
                        help="tau*A range of the continuation box (default 10 1e5)")
    parser.add_argument("--tau-b", type=float, nargs=2, default=(1.0, 100.0),
                        metavar=("MIN", "MAX"),
                        help="tau*B range of the continuation box (default 1 100)")
    add_out_option(parser)


def run(args: argparse.Namespace) -> int:
    out = prepare_out_dir(args.out)
    tau_a = check_range("--tau-a", args.tau_a)
    tau_b = check_range("--tau-b", args.tau_b)
    sets = parse_assignments(args.set)
    if args.prefactor is not None:
        sets.pop("prefactor", None)
        prefactors = [args.prefactor]
    elif "prefactor" in sets:
        prefactors = [sets.pop("prefactor")]
    else:
        prefactors = list(PREFACTORS)
    base = preset(args.preset, **sets)
    check_memory(f"hopf with {len(prefactors)} curve(s)", len(prefactors) * hopf_curve_memory())
    rows = {"prefactor": [], "tau_A": [], "tau_B": [], "omega": []}
    curves = {}
    for pre in prefactors:
        curve = lone_cell_hopf_curve(base.replace(prefactor=pre), tau_a, tau_b)
        curves[pre] = (curve.tau_A, curve.tau_B)
        rows["prefactor"] += [pre] * len(curve.tau_A)
        rows["tau_A"] += list(curve.tau_A)
        rows["tau_B"] += list(curve.tau_B)
        rows["omega"] += list(curve.omega)
        i = int(np.argmin(curve.tau_B))
        print(f"{pre}: {len(curve.tau_A)} points, lowest tau*B = {curve.tau_B[i]:.6g} at "
              f"tau*A = {curve.tau_A[i]:.6g}, ends: {curve.ends[0]}, {curve.ends[1]}")
    write_csv(out / "hopf_curve.csv", rows)
    plot_hopf_curve(curves, out / "hopf.png",
                    title=f"lone-cell Hopf curve, eps = {float(base.eps):g}, "
                    f"delta = {float(base.delta):g}")
    write_run_json(out / "run.json", {"command": NAME, **options_record(args),
                                      "points": len(rows["tau_A"])})
    print(f"wrote {out / 'hopf_curve.csv'}, {out / 'hopf.png'} and {out / 'run.json'}")
    return 0
