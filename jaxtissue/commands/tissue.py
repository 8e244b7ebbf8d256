"""``jaxtissue tissue``: run the tissue mechanics alone (Eqs. 1-2, T1, optional division)."""

from __future__ import annotations

import argparse

import jax
import numpy as np

from ..cli import (add_checkpoint_option, add_devices_option, add_out_option, add_progress_option,
                   add_set_option, options_record, parse_assignments)
from ..cost import check_memory
from ..errors import ParameterError
from ..io import prepare_out_dir, write_csv, write_run_json
from ..params import TissueParams
from ..validation import check_positive, check_positive_int
from ..tissue import run_tissue, save_animation, save_tissue_png, stripe
from ..tissue.render import Frame

NAME = "tissue"
HELP = ("run the vertex-model mechanics alone (T1, optional division); write tissue.png, "
        "tissue.gif, topology.csv and run.json")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--t1", type=float, required=True, metavar="T",
                        help="end time of the run (dimensionless time; steps of dt = 0.05 "
                        "unless --set dt=...)")
    add_set_option(parser, "tissue parameter (TissueParams: kappa, eta, S0, F0, noise, dt, "
                   "t1_threshold, t1_new_length, boundary, division, growth_rate, "
                   "division_area, division_trigger, step_guard, step_limit)")
    parser.add_argument("--rows", type=int, default=24,
                        help="rows of hexagons across the stripe (default 24)")
    parser.add_argument("--cols", type=int, default=65,
                        help="hexagons along the periodic axis (default 65)")
    parser.add_argument("--frames", type=int, default=50,
                        help="number of recorded frames after t = 0, for the GIF and the "
                        "topology table (default 50)")
    parser.add_argument("--seed", type=int, default=0, help="seed of the random force (default 0)")
    parser.add_argument("--color", choices=("area", "sides"), default="area",
                        help="per-cell field the cells are coloured by (default area)")
    add_devices_option(parser, "the cell and vertex axes")
    add_checkpoint_option(parser)
    add_out_option(parser)
    add_progress_option(parser)


def run(args: argparse.Namespace) -> int:
    out = prepare_out_dir(args.out)
    check_positive("--t1", args.t1)
    check_positive_int("--frames", args.frames)
    check_positive_int("--rows", args.rows)
    check_positive_int("--cols", args.cols, 3)
    params = TissueParams().replace(**parse_assignments(args.set))
    n_steps = int(round(args.t1 / float(params.dt)))
    if n_steps < 1:
        raise ParameterError(f"--t1 must be at least one step dt={params.dt}, got {args.t1}")
    cells = args.rows * args.cols
    # With division, room for every cell to divide once (each division takes 2 vertex slots);
    # the run grows the arrays further when that is not enough.
    spare = cells if params.division else 0
    # Bytes per cell slot of a small stripe's mesh, kept by every recorded frame and ~20 times
    # over by the jitted step (forces by grad, T1 candidates).
    small = stripe(4, 4, params.boundary)
    per_cell = sum(np.asarray(a).nbytes for a in jax.tree.leaves(small)) / 16
    check_memory(f"tissue of {cells} cells with {args.frames} frames",
                 per_cell * (cells + spare) * (20 + args.frames + 1))
    mesh = stripe(args.rows, args.cols, params.boundary, cell_capacity=cells + spare,
                  vertex_capacity=2 * args.cols * (args.rows + 1) + 2 * spare)
    # --t1 rounded to the step grid, and --frames intervals of whole steps (the last one
    # shorter when they do not divide the steps).
    chunk = max(1, -(-n_steps // args.frames))
    dt = float(params.dt)
    result = run_tissue(mesh, params, jax.random.key(args.seed), t1=n_steps * dt,
                        save_every=chunk * dt, progress=args.progress,
                        checkpoint=args.checkpoint, devices=args.devices)
    if not result.ok:
        t = float(result.status.t)
        raise ParameterError(f"the tissue run blew up: vertex positions are not finite by "
                             f"t = {t:g} (step {round(t / dt)}); lower the noise or the step dt")
    frames = result.frames
    label = "cell area"
    if args.color == "sides":
        frames = [Frame(f.t, f.mesh, np.asarray(f.mesh.cell_sides, float)) for f in frames]
        label = "sides"
    save_tissue_png(out / "tissue.png", frames, label=label)
    save_animation(out / "tissue.gif", frames, label=label)
    write_csv(out / "topology.csv", result.topology)
    last = result.topology
    write_run_json(out / "run.json", {"command": NAME, **options_record(args),
                                      "params": repr(params)})
    print(f"{NAME}: t = {last['t'][-1]:g}, {last['cells'][-1]} cells, "
          f"{last['t1_events'][-1]} T1 events, {last['divisions'][-1]} divisions; "
          f"wrote {out}/tissue.png, tissue.gif, topology.csv, run.json")
    return 0
