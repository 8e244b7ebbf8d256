"""The ``jaxtissue`` command.

Each sub-command lives in its own module of ``jaxtissue.commands`` and is discovered here, so
adding a command touches no shared file. A command module defines

    NAME: str                       the sub-command's name
    HELP: str                       one line for ``jaxtissue --help``
    add_arguments(parser) -> None   its options (use the helpers below for shared ones)
    run(args) -> int | None         does the work; returns the exit code (None means 0)

Errors a user can cause (ParameterError, CapacityError, TissueError, ValueError) are printed as
one line, ``jaxtissue <command>: error: ...``, with exit code 2; no traceback.
"""

from __future__ import annotations

import argparse
import importlib
import pkgutil
import sys
from pathlib import Path
from typing import Sequence

from . import __version__, commands
from .errors import CapacityError, ParameterError, TissueError


def add_set_option(parser: argparse.ArgumentParser, what: str = "model parameter") -> None:
    """``--set NAME=VALUE`` (repeatable) and ``--preset NAME``."""
    parser.add_argument("--set", action="append", default=[], metavar="NAME=VALUE",
                        help=f"set a {what} (repeatable), e.g. --set A=20 --set tau=6")


def add_preset_option(parser: argparse.ArgumentParser, default: str | None = None) -> None:
    """``--preset NAME``: start from one of the paper's parameter sets."""
    from .params import PRESETS

    parser.add_argument("--preset", choices=sorted(PRESETS), default=default,
                        help="start from the paper's parameter set (then --set overrides)"
                        + (f"; default {default}" if default else ""))


def add_out_option(parser: argparse.ArgumentParser, default: str = "results") -> None:
    """``--out DIR``: where result files are written (created if missing)."""
    parser.add_argument("--out", type=Path, default=Path(default), metavar="DIR",
                        help=f"output directory (default {default}/)")


def add_progress_option(parser: argparse.ArgumentParser) -> None:
    """``--progress / --no-progress``: force the progress bar on or off (default: on a tty)."""
    parser.add_argument("--progress", action=argparse.BooleanOptionalAction, default=None,
                        help="show a progress bar (default: only when stderr is a terminal)")


def add_checkpoint_option(parser: argparse.ArgumentParser) -> None:
    """``--checkpoint FILE``: save the run about every minute; a rerun with the same options
    resumes from the file (jaxtissue.driver.Checkpoint)."""
    parser.add_argument("--checkpoint", type=Path, default=None, metavar="FILE",
                        help="save the run to FILE (.npz) about every minute and at the end; a "
                        "rerun with the same options resumes from it (default: no checkpoint)")


def _command_modules():
    for info in sorted(pkgutil.iter_modules(commands.__path__), key=lambda m: m.name):
        if not info.name.startswith("_"):
            yield importlib.import_module(f"{commands.__name__}.{info.name}")


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="jaxtissue",
        description="Delay- and noise-driven protein patterns in a mobile epithelium "
        "(Bratsun & Zakharov, arXiv:1506.03687), in JAX.")
    parser.add_argument("--version", action="version", version=f"jaxtissue {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)
    for module in _command_modules():
        p = sub.add_parser(module.NAME, help=module.HELP, description=module.HELP)
        module.add_arguments(p)
        p.set_defaults(_run=module.run)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    import matplotlib

    matplotlib.use("Agg")
    try:
        code = args._run(args)
    except (ParameterError, CapacityError, TissueError, ValueError) as err:
        print(f"jaxtissue {args.command}: error: {err}", file=sys.stderr)
        return 2
    return 0 if code is None else int(code)


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
