"""Result files: CSV tables and JSON summaries written by the command line and notebooks."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any, Mapping, Sequence

import numpy as np


def write_csv(path: str | Path, columns: Mapping[str, Sequence[Any]]) -> Path:
    """Write equal-length columns as a CSV file with a header row; returns the path."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    names = list(columns)
    cols = [np.asarray(columns[n]) for n in names]
    lengths = {len(c) for c in cols}
    if len(lengths) > 1:
        raise ValueError(f"columns of {path.name} have different lengths: "
                         + ", ".join(f"{n}={len(c)}" for n, c in zip(names, cols)))
    with path.open("w") as fh:
        fh.write(",".join(names) + "\n")
        for row in zip(*cols):
            fh.write(",".join(_fmt(v) for v in row) + "\n")
    return path


def read_csv(path: str | Path) -> dict[str, np.ndarray]:
    """Read a CSV written by :func:`write_csv`; numeric columns become float arrays."""
    with Path(path).open() as fh:
        names = fh.readline().strip().split(",")
        rows = [line.rstrip("\n").split(",") for line in fh if line.strip()]
    out: dict[str, np.ndarray] = {}
    for i, name in enumerate(names):
        raw = [r[i] for r in rows]
        try:
            out[name] = np.array(raw, dtype=float)
        except ValueError:
            out[name] = np.array(raw, dtype=object)
    return out


def write_json(path: str | Path, data: Any) -> Path:
    """Write a JSON file (numpy scalars and arrays converted); returns the path."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(data, indent=2, default=_jsonable) + "\n")
    return path


def _jsonable(obj: Any) -> Any:
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    if isinstance(obj, np.generic):
        return obj.item()
    raise TypeError(f"cannot write {type(obj).__name__} to JSON")


def _fmt(v: Any) -> str:
    if isinstance(v, (float, np.floating)):
        return repr(float(v))
    return str(v)
