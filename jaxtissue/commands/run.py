"""``jaxtissue run``: a coupled-tissue scenario (kinetics + transport of T + moving mesh)."""

from __future__ import annotations

import argparse

from ..cli import (add_checkpoint_option, add_devices_option, add_out_option, add_progress_option,
                   add_set_option, parse_assignments)
from ..coupled import engine_type
from ..errors import ParameterError
from ..workflows.scenarios import SCENARIOS, run_scenario, setup

NAME = "run"
HELP = (f"run a coupled-tissue scenario ({', '.join(SCENARIOS)}; --list); write fields.nc, "
        "summary.csv, run.json, frames.png, tissue.gif, order.png (and phase_distribution.png)")
# The parameters the library's scenarios take as overrides.
ARGUMENTS = {"overrides": "--set"}


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("scenario", nargs="?", help="the scenario to run (see --list)")
    parser.add_argument("--list", action="store_true",
                        help="list the scenarios with their parameters and exit")
    parser.add_argument("--t1", type=float, default=None, metavar="T",
                        help="end time (default: the scenario's)")
    parser.add_argument("--rows", type=int, default=None,
                        help="rows of cells across the stripe (default: the scenario's)")
    parser.add_argument("--cols", type=int, default=None,
                        help="cells along the periodic axis (default: the scenario's)")
    add_set_option(parser, "parameter (KineticParams, TissueParams, or the coupling's method, "
                   "dt, transport, volume, mechanics, max_divisions)")
    parser.add_argument("--seed", type=int, default=0, help="seed of the whole run (default 0)")
    parser.add_argument("--frames", type=int, default=None,
                        help="recorded frames after t = 0 (default one per time unit)")
    parser.add_argument("--kinetics", choices=("deterministic", "stochastic"), default=None,
                        help="override the scenario's kinetics")
    add_devices_option(parser, "the cell and vertex axes")
    add_checkpoint_option(parser)
    add_out_option(parser)
    add_progress_option(parser)


def list_scenarios() -> str:
    """One paragraph per scenario: its line, kinetics, stripe, end time and parameters."""
    lines = []
    for name, sc in SCENARIOS.items():
        s = setup(name)
        k = s.kinetic
        how = engine_type(s.coupling).title
        lines.append(f"{name}: {sc.description}\n    {how}, {s.rows} x {s.cols} "
                     f"cells, t1 = {s.t1:g}; A={k.A:g} B={k.B:g} tau={k.tau:g} N={int(k.N)} "
                     f"A_T={k.A_T:g} B_T={k.B_T:g} alpha={k.alpha:g} kpd={k.kpd:g} "
                     f"kmd={k.kmd:g} kp1={k.kp1:g} km1={k.km1:g} kp2={k.kp2:g} km2={k.km2:g} "
                     f"omega={k.omega:g} signal={k.signal}"
                     + (f" rho={k.rho:g}" if k.signal == "repress" else "")
                     + f"\n    tissue: {_tissue_line(s.tissue, s.coupling)}")
    return "\n".join(lines)


def _tissue_line(t, coupling) -> str:
    """What the tissue does: its mechanics, the random force against the threshold, division."""
    if not coupling.mechanics:
        return "static lattice (no mechanics)"
    moves = "moves" if float(t.noise) > float(t.F0) else "below the threshold: barely moves"
    grow = (f"divides ({t.division_trigger} trigger, growth_rate={float(t.growth_rate):.3g}, "
            f"division_area={float(t.division_area):.3g})" if t.division else "no division")
    return (f"noise={float(t.noise):g} vs F0={float(t.F0):g} ({moves}), {grow}, "
            f"boundary={t.boundary}")


def run(args: argparse.Namespace) -> int:
    if args.list:
        print(list_scenarios())
        return 0
    if args.scenario is None:
        raise ParameterError("name a scenario (jaxtissue run --list shows them)")
    record = run_scenario(args.scenario, args.out, seed=args.seed,
                          overrides=parse_assignments(args.set), t1=args.t1, rows=args.rows,
                          cols=args.cols, frames=args.frames, kinetics=args.kinetics,
                          checkpoint=args.checkpoint, progress=args.progress,
                          devices=args.devices, max_hours=args.max_hours)
    final, order = record["final"], record["order"]
    if order["defined"]:
        sync = (f"R1 = {order['R1']:.3f}, R2 = {order['R2']:.3f} over t = "
                f"{order['window'][0]:g}..{order['window'][1]:g} (independent phases: "
                f"{order['null']:.3f} +- {order['null_sd']:.3f})")
    else:
        sync = f"R1, R2 not defined ({order['reason']})"
    files = ["fields.nc", "summary.csv", "run.json", "frames.png", "tissue.gif", "order.png"]
    if SCENARIOS[args.scenario].phase_window:
        files.append("phase_distribution.png")
    print(f"{NAME} {args.scenario}: t = {final['t']:g}, {int(final['cells'])} cells, "
          f"x_mean = {final['x_mean']:.4g}, {sync}; deterministic "
          f"{record['stability']['verdict']}; {record['wall_time_s']:.1f} s; wrote "
          f"{args.out}/{', '.join(files)}")
    return 0
