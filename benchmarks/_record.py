"""The tables of a benchmark run as a JSON file (``--json FILE`` of every script here).

The documentation's benchmark tables are built from such files, stored under
``docs/benchmarks/`` (one per script, ``docs/benchmarks/<script>.json``), by ``docs/hooks.py``.
A file is ``{"script": ..., "tables": {KEY: TABLE}}`` and a table is

    {"title": str, "command": str, "machine": str, "precision": str, "threads": str,
     "columns": [str, ...], "rows": [[value, ...], ...], "notes": str (optional)}

``machine``, ``precision``, ``threads`` and ``command`` are filled from the running process;
a table may override any of them (e.g. a row of another tool in float64).
"""

from __future__ import annotations

import json
import os
import platform
import shlex
import sys
from pathlib import Path
from typing import Any


def add_json_option(parser) -> None:
    """``--json FILE``: also write the printed tables to FILE."""
    parser.add_argument("--json", type=Path, default=None, metavar="FILE",
                        help="also write the tables to FILE (the format of docs/benchmarks/)")


def machine() -> str:
    """The processor, its cores and JAX's first device, in words."""
    import jax

    model = platform.processor() or platform.machine()
    try:
        with open("/proc/cpuinfo") as fh:
            model = next(line.split(":", 1)[1].strip() for line in fh
                         if line.startswith("model name"))
    except (OSError, StopIteration):
        pass
    return f"{model}, {os.cpu_count()} cores; JAX device {jax.devices()[0].device_kind}"


def threads() -> str:
    """The cores this process may use, XLA's thread flags and jaxtissue's thread setting."""
    from jaxtissue import config

    cores = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count()
    pinned = config.applied()["pinned_core"]
    return (f"{cores} of {os.cpu_count()} cores usable"
            + (f" (pinned to core {pinned})" if pinned is not None else "")
            + f"; XLA_FLAGS={os.environ.get('XLA_FLAGS', '(unset)')}; "
            f"JAXTISSUE_THREADS={os.environ.get('JAXTISSUE_THREADS', '(unset)')}")


def precision() -> str:
    import jax

    return "float64" if jax.config.read("jax_enable_x64") else "float32"


def command() -> str:
    """The command line of this run, without its ``--json FILE``."""
    argv, out, skip = sys.argv, [], False
    for a in argv[1:]:
        if skip:
            skip = False
        elif a == "--json":
            skip = True
        elif not a.startswith("--json="):
            out.append(a)
    return shlex.join(["python", f"benchmarks/{Path(argv[0]).name}", *out])


class Tables:
    """The tables of one run; ``write`` saves them where ``--json`` asked (or nowhere),
    replacing the tables of the same keys in an existing file and keeping the rest."""

    def __init__(self, path: Path | None):
        self.path = path
        self.tables: dict[str, dict[str, Any]] = {}

    def table(self, key: str, title: str, columns: list[str], **settings: str) -> None:
        """Start table ``key``; ``settings`` override machine, precision, threads, command
        or add notes."""
        self.tables[key] = {"title": title, "command": command(), "machine": machine(),
                            "precision": precision(), "threads": threads(), **settings,
                            "columns": list(columns), "rows": []}

    def row(self, key: str, *values: Any) -> None:
        self.tables[key]["rows"].append([_plain(v) for v in values])

    def write(self) -> None:
        if self.path is None:
            return
        self.path.parent.mkdir(parents=True, exist_ok=True)
        # A run of some parts of a script replaces their tables and keeps the others.
        old = json.loads(self.path.read_text())["tables"] if self.path.exists() else {}
        record = {"script": f"benchmarks/{Path(sys.argv[0]).name}",
                  "tables": {**old, **self.tables}}
        self.path.write_text(json.dumps(record, indent=1) + "\n")
        print(f"tables written to {self.path}")


def _plain(v: Any) -> Any:
    """A JSON value: numpy scalars as Python numbers, NaN as None."""
    if hasattr(v, "item"):
        v = v.item()
    if isinstance(v, float) and v != v:
        return None
    return v
