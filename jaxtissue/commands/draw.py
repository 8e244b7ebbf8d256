"""``jaxtissue draw``: redraw frames of a saved coupled run from its fields.nc alone."""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from ..errors import ParameterError
from ..io import frame_mesh, prepare_out_dir, read_fields
from ..tissue.render import Frame, save_frames_png

NAME = "draw"
HELP = "redraw frames of a saved run (fields.nc) at given times into a PNG"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("file", type=Path, help="the fields.nc of a run")
    parser.add_argument("--t", type=float, nargs="+", required=True, metavar="T",
                        help="times to draw (the nearest recorded frame of each)")
    parser.add_argument("--field", default="x",
                        help="per-cell variable to colour by (default x; e.g. T, area)")
    parser.add_argument("--out", type=Path, required=True, metavar="PNG", help="image to write")


def run(args: argparse.Namespace) -> int:
    if args.out.is_dir():
        raise ParameterError(f"--out {args.out} is a folder; name the PNG file to write")
    if args.out.suffix.lower() != ".png":
        raise ParameterError(f"--out must name a .png file, got {args.out}")
    prepare_out_dir(args.out.parent if str(args.out.parent) else ".")
    ds = read_fields(args.file)
    if args.field not in ds or ds[args.field].dims != ("time", "cell"):
        cell_vars = [v for v in ds.data_vars if ds[v].dims == ("time", "cell")]
        raise ParameterError(f"--field {args.field!r} is not a per-cell variable of {args.file} "
                             f"(variables: {', '.join(cell_vars)})")
    times = np.asarray(ds["time"])
    frames = []
    for t in args.t:
        if not times[0] <= t <= times[-1]:
            raise ParameterError(f"--t {t:g} is outside the run's frames [{times[0]:g}, "
                                 f"{times[-1]:g}]")
        i = int(np.argmin(np.abs(times - t)))
        frames.append(Frame(float(times[i]), frame_mesh(ds, i),
                            np.nan_to_num(np.asarray(ds[args.field][i]))))
    title = f"{ds.attrs.get('scenario', args.file.name)}: {ds.attrs.get('stability', '')}"
    save_frames_png(args.out, frames, label=args.field, title=title)
    print(f"{NAME}: wrote {args.out} ({len(frames)} frames)")
    return 0
