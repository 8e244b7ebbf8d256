"""Make the gallery of the documentation: every scenario of ``jaxtissue run --list`` and the
analysis commands at reduced sizes, one picture each, into ``docs/gallery/``.

Each picture is the one the command itself draws (frames.png, order.png,
phase_distribution.png, spectrum.png, hopf.png, stability.png, sweep.png), shrunk to a
small palette PNG; ``gallery.json`` beside them holds the title, the caption and the command of
each, in order, for the gallery page (``docs/hooks.py``). The sizes are cut (a 6 x 10 stripe,
shorter runs, fewer seeds and points) so that the whole gallery takes a few minutes on two
cores; the captions say what each run shows at that size.

    .venv/bin/python docs/gallery.py [--out DIR] [--only NAME ...]
"""

from __future__ import annotations

import argparse
import json
import os
import shlex
import tempfile
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
# Compiled programs are kept where the tests keep theirs, so that remaking a few pictures
# compiles little.
os.environ.setdefault("JAX_COMPILATION_CACHE_DIR", str(HERE.parent / ".cache" / "jax"))
os.environ.setdefault("JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS", "0.1")
WIDTH = 640     # pixels of a gallery picture
COLOURS = 96    # its palette

ROWS, COLS = 6, 10
SMALL = ["--rows", str(ROWS), "--cols", str(COLS)]
# (name, the scenario's options at reduced size, the picture, a title)
RUNS = [
    ("fig3a", [*SMALL, "--t1", "60"], "frames.png",
     "Fig. 3a as printed: the deterministic tissue relaxes to the uniform state"),
    ("fig3a-audited", [*SMALL, "--t1", "120"], "frames.png",
     "Fig. 3a audited: A_T = 4, above Hopf, the cells keep oscillating out of step"),
    ("fig3b", [*SMALL, "--t1", "60", "--set", "ssa=slow-scale"], "frames.png",
     "Fig. 3b as printed, slow-scale SSA: noise around the uniform state"),
    ("fig5", [*SMALL, "--t1", "30", "--set", "ssa=slow-scale"], "frames.png",
     "Fig. 4 as printed (the fig5 run), slow-scale SSA: large counts around the uniform state"),
    ("fig5", [*SMALL, "--t1", "30", "--set", "ssa=slow-scale"], "phase_distribution.png",
     "Fig. 5: the phase distribution of the fig4 run"),
    ("small", [*SMALL, "--t1", "60"], "frames.png",
     "small: the exact SSA in every cell of the moving stripe"),
    ("fig4-audited", [*SMALL, "--t1", "60"], "frames.png",
     "Fig. 4 audited: noisy oscillations near pi/tau below Hopf"),
    ("demo", [], "order.png",
     "demo, the main job: synchrony with the repressive signal, none in its control"),
    ("demo", [], "phase_distribution.png",
     "demo: the phases gather (phase distribution)"),
    ("sync-repress-living", ["--t1", "300"], "frames.png",
     "sync-repress-living: the repressive signal in a moving, dividing tissue"),
    ("waves-repress", ["--t1", "450"], "frames.png",
     "waves-repress: phase waves on the way to synchrony"),
]
# (command line, the picture, a title, a caption)
COMMANDS = [
    (["spectrum", "--seeds", "16", "--t1", "400", "--groups", "2", "--ssa", "slow-scale"],
     "spectrum.png", "The lone cell's spectrum (Fig. 2b)",
     "16 seeds of the slow-scale SSA to t = 400 (the docs' table uses 200 seeds to t = 800): "
     "the Welch spectrum of x beside the linear-noise spectrum, its peaks marked."),
    (["hopf"], "hopf.png", "The Hopf curve of the lone cell (Fig. 2a)",
     "The neutral curve in the (tau*A, tau*B) plane for both prefactors, with the paper's "
     "squares: above the curve the lone cell oscillates."),
    (["stability", "--points", "5", "--rows", str(ROWS), "--cols", str(COLS)], "stability.png",
     "The stability of the uniform tissue against B_T",
     "The largest real part over every spatial mode of the 6 x 10 stripe, the uniform mode's "
     "and the lone cell's rightmost roots, at the Fig. 3 numbers."),
    (["sweep", "fig3a-audited", "--param", "A_T", "1", "20", "--param", "alpha", "0.05", "3",
      "--points", "3", "--log", "--rows", str(ROWS), "--cols", str(ROWS), "--t1", "120"],
     "sweep.png", "A regime map",
     "A 3 x 3 map of A_T x alpha at the Fig. 3 numbers on a static 6 x 6 stripe to t = 120: "
     "the rightmost root of the uniform state and the class of each point, the scenario's own "
     "values starred (a full-size map: the phenomena page)."),
]


def shrink(src: Path, dst: Path) -> None:
    """``src`` resized to WIDTH pixels and reduced to a palette of COLOURS."""
    from PIL import Image

    im = Image.open(src).convert("RGB")
    w, h = im.size
    if w > WIDTH:
        im = im.resize((WIDTH, round(h * WIDTH / w)), Image.LANCZOS)
    im = im.quantize(colors=COLOURS, method=Image.Quantize.MEDIANCUT)
    im.save(dst, optimize=True)


def run_caption(record: dict) -> str:
    """What a scenario's run shows, from its run.json."""
    order = record["order"]
    if order["defined"]:
        sync = (f"R1 = {order['R1']:.2f} over t = {order['window'][0]:g}..{order['window'][1]:g} "
                f"(independent phases: {order['null']:.2f} +- {order['null_sd']:.2f})")
    else:
        sync = f"R1, R2 not defined ({order['reason']})"
    return (f"{record['description']}. At {record['rows']} x {record['cols']} cells to "
            f"t = {record['t1']:g}: {record['stability']['verdict']} (largest Re "
            f"{record['stability']['max_real']:+.3g}); {sync}.")


def main() -> None:
    from jaxtissue import cli

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, default=HERE / "gallery",
                    help="folder of the pictures and gallery.json (default docs/gallery/)")
    ap.add_argument("--only", nargs="+", default=None, metavar="NAME",
                    help="make only these pictures (file stems, e.g. demo-frames hopf)")
    args = ap.parse_args()
    args.out.mkdir(parents=True, exist_ok=True)
    manifest = args.out / "gallery.json"
    old = {p["file"]: p for p in json.loads(manifest.read_text())["pictures"]} \
        if manifest.exists() else {}
    pictures, clock = [], time.monotonic()
    done: dict[tuple, Path] = {}
    with tempfile.TemporaryDirectory() as tmp:
        for name, options, picture, title in RUNS:
            file = f"{name}-{Path(picture).stem.replace('_', '-')}.png"
            if args.only and Path(file).stem not in args.only:
                if file in old:
                    pictures.append(old[file])
                continue
            argv = ["run", name, *options, "--no-progress"]
            key = tuple(argv)
            if key not in done:
                done[key] = Path(tmp) / f"run{len(done)}"
                start = time.monotonic()
                if cli.main([*argv, "--out", str(done[key])]) != 0:
                    raise SystemExit(f"gallery: jaxtissue {shlex.join(argv)} failed")
                print(f"gallery: {name} in {time.monotonic() - start:.0f} s", flush=True)
            record = json.loads((done[key] / "run.json").read_text())
            shrink(done[key] / picture, args.out / file)
            pictures.append({"file": file, "title": title,
                             "caption": f"`jaxtissue {shlex.join(argv[:-1])}` "
                             f"({picture}). " + run_caption(record),
                             "command": "jaxtissue " + shlex.join(argv[:-1])})
        for argv, picture, title, caption in COMMANDS:
            file = f"{argv[0]}.png"
            if args.only and Path(file).stem not in args.only:
                if file in old:
                    pictures.append(old[file])
                continue
            out = Path(tmp) / argv[0]
            start = time.monotonic()
            if cli.main([*argv, "--out", str(out)]) != 0:
                raise SystemExit(f"gallery: jaxtissue {shlex.join(argv)} failed")
            print(f"gallery: {argv[0]} in {time.monotonic() - start:.0f} s", flush=True)
            shrink(out / picture, args.out / file)
            pictures.append({"file": file, "title": title,
                             "caption": f"`jaxtissue {shlex.join(argv)}` ({picture}). {caption}",
                             "command": "jaxtissue " + shlex.join(argv)})
    manifest.write_text(json.dumps({"pictures": pictures}, indent=1) + "\n")
    print(f"gallery: {len(pictures)} pictures in {args.out} after "
          f"{time.monotonic() - clock:.0f} s")


if __name__ == "__main__":
    main()
