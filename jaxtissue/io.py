"""Result files: CSV tables and JSON summaries written by the command line and notebooks, and
checkpoints of long runs."""

from __future__ import annotations

import dataclasses
import hashlib
import json
import os
import subprocess
from pathlib import Path
from typing import Any, Mapping, Sequence

import jax
import jax.numpy as jnp
import numpy as np

from .errors import ParameterError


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


def save_checkpoint(path: str | Path, tree: Any, meta: Mapping[str, Any]) -> Path:
    """Write the array leaves of a pytree and JSON metadata to an ``.npz`` file; returns the path.

    The file is written beside its final name and then renamed, so an interrupted write leaves
    the previous checkpoint intact."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    arrays = {f"leaf_{i}": np.asarray(leaf) for i, leaf in enumerate(jax.tree_util.tree_leaves(tree))}
    tmp = path.with_name(path.name + ".partial")
    with tmp.open("wb") as fh:
        np.savez(fh, meta=np.array(json.dumps(dict(meta), default=_jsonable)), **arrays)
    os.replace(tmp, path)
    return path


def load_checkpoint(path: str | Path, like: Any) -> tuple[Any, dict]:
    """Read a checkpoint of :func:`save_checkpoint` into the pytree structure of ``like`` (or
    of ``like(meta)`` when it is a function of the metadata, for a structure that depends on
    how far the run got).

    Leaf shapes may differ from ``like``'s (a queue grown during the run), dtypes may not.
    Returns the tree and the metadata; leaves that are jax arrays in ``like`` come back as
    jax arrays, the others as numpy arrays."""
    path = Path(path)
    try:
        with np.load(path, allow_pickle=False) as data:
            meta = json.loads(str(data["meta"]))
            if callable(like):
                like = like(meta)
            leaves, treedef = jax.tree_util.tree_flatten(like)
            stored = [data[f"leaf_{i}"] for i in range(len(leaves))]
            extra = len(data.files) - 1 - len(leaves)
    except ParameterError:
        raise
    except (OSError, KeyError, ValueError) as err:
        raise ParameterError(f"checkpoint {path} is not a readable jaxtissue checkpoint: {err}") \
            from err
    bad = [i for i, (a, b) in enumerate(zip(stored, leaves)) if a.dtype != np.asarray(b).dtype
           or a.ndim != np.ndim(b)]
    if extra or bad:
        raise ParameterError(f"checkpoint {path} does not hold this kind of state "
                             f"({'leaf ' + str(bad[0]) if bad else f'{extra} extra arrays'} differs)")
    stored = [jnp.asarray(a) if isinstance(b, jax.Array) else a for a, b in zip(stored, leaves)]
    return jax.tree_util.tree_unflatten(treedef, stored), meta


def fingerprint(*parts: Any) -> str:
    """A short hash that identifies a run in its checkpoint: of arrays, numbers and strings, of
    containers of them, of every field of dataclasses and equinox modules (static ones too),
    of PRNG keys by their data, and of functions by :func:`callable_name`."""
    h = hashlib.sha256()

    def feed(obj: Any) -> None:
        if dataclasses.is_dataclass(obj) and not isinstance(obj, type):
            h.update(type(obj).__name__.encode())
            for f in dataclasses.fields(obj):
                h.update(f.name.encode())
                feed(getattr(obj, f.name))
        elif isinstance(obj, dict):
            for k in sorted(obj, key=str):
                h.update(str(k).encode())
                feed(obj[k])
        elif isinstance(obj, (list, tuple)):
            h.update(f"{type(obj).__name__}{len(obj)}".encode())
            for item in obj:
                feed(item)
        elif isinstance(obj, jax.Array) and jax.dtypes.issubdtype(obj.dtype, jax.dtypes.prng_key):
            feed(jax.random.key_data(obj))
        elif callable(obj):
            h.update(callable_name(obj).encode())
        else:
            a = np.asarray(obj)
            h.update(f"{a.dtype.str}{a.shape}".encode())
            h.update(a.tobytes() if a.dtype != object else repr(a.tolist()).encode())

    for part in parts:
        feed(part)
    return h.hexdigest()[:16]


def callable_name(fn: Any) -> str:
    """A function's module and qualified name: how a fingerprint counts a user function (its
    code and closure are not compared)."""
    if fn is None:
        return ""
    return f"{getattr(fn, '__module__', '')}.{getattr(fn, '__qualname__', type(fn).__name__)}"


def provenance() -> dict[str, Any]:
    """What produced a result, for its ``run.json``.

    Returns a dict: ``jaxtissue`` (the package version), ``git_commit`` (the commit of the git
    checkout the package is imported from, or None when it is not in one or git is missing),
    ``jax`` (jax's version), ``device`` (the default device, ``jax.devices()[0]`` as text) and
    ``precision`` (``"float64"`` when jax's 64-bit mode is on, else ``"float32"``).
    """
    from . import __version__

    x64 = jax.dtypes.canonicalize_dtype(np.float64) == np.float64
    return {"jaxtissue": __version__, "git_commit": _git_commit(), "jax": jax.__version__,
            "device": str(jax.devices()[0]), "precision": "float64" if x64 else "float32"}


def _git_commit() -> str | None:
    """The HEAD commit of the checkout this package's files are tracked in, else None."""
    here = Path(__file__).resolve().parent
    # GIT_DIR and friends from the caller's shell would point git at another repository.
    env = {k: v for k, v in os.environ.items() if not k.startswith("GIT_")}

    def git(*args: str) -> str | None:
        try:
            out = subprocess.run(["git", "-C", str(here), *args], capture_output=True,
                                 text=True, timeout=10, env=env, check=False)
        except (OSError, subprocess.SubprocessError):
            return None
        return out.stdout.strip() if out.returncode == 0 else None

    # An installed copy can sit inside some other repository (a virtual environment in a
    # project's tree): only a checkout that tracks this very file is the package's own.
    if git("ls-files", "--error-unmatch", Path(__file__).name) is None:
        return None
    return git("rev-parse", "--verify", "HEAD") or None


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
