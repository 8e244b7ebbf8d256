"""Result files: CSV tables and JSON summaries written by the command line and notebooks, and
checkpoints of long runs."""

from __future__ import annotations

import dataclasses
import hashlib
import json
import os
import subprocess
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import ArrayLike, Int

from . import config
from .cost import phase_record
from .errors import ParameterError
from .frames import Frames
from .neighbours import Neighbours

# xarray is imported by the netCDF readers and writers alone: at the top it would add ~0.8 s
# to `import jaxtissue` (which imports this module) and to every command line.


def write_csv(path: str | Path, columns: Mapping[str, ArrayLike | Sequence[Any]]) -> Path:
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


def prepare_out_dir(out: str | Path) -> Path:
    """The output folder, created and checked writable before any work (one-line error)."""
    out = Path(out)
    if out.exists() and not out.is_dir():
        raise ParameterError(f"`out`={out} is a file, not a folder")
    try:
        out.mkdir(parents=True, exist_ok=True)
        probe = out / f".jaxtissue-write-test-{os.getpid()}"  # processes of a group share out
        probe.write_text("")
        probe.unlink()
    except OSError as err:
        raise ParameterError(f"`out`={out} is not writable: {err.strerror}") from err
    return out


def write_run_json(path: str | Path, record: Mapping[str, Any]) -> Path:
    """Write a command's ``run.json``: ``record``, the wall seconds of the command's phases
    so far (``phases_s``, :func:`jaxtissue.cost.phase_record`) and ``provenance``
    (:func:`provenance`)."""
    return write_json(path, {**record, "phases_s": phase_record(), "provenance": provenance()})


def save_checkpoint(path: str | Path, tree: Any, meta: Mapping[str, Any]) -> Path:
    """Write the array leaves of a pytree and JSON metadata to an ``.npz`` file; returns the path.

    The metadata also records each leaf's path in the tree (``"leaves"``), so that a reader
    expecting another structure is told where the two differ instead of reading the wrong
    leaves. The file is written beside its final name and then renamed, so an interrupted
    write leaves the previous checkpoint intact."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    paths, leaves = _leaf_paths(tree)
    arrays = {f"leaf_{i}": np.asarray(leaf) for i, leaf in enumerate(leaves)}
    tmp = path.with_name(path.name + ".partial")
    with tmp.open("wb") as fh:
        np.savez(fh, meta=np.array(json.dumps({**meta, "leaves": paths}, default=_jsonable)),
                 **arrays)
    os.replace(tmp, path)
    return path


def _leaf_paths(tree: Any) -> tuple[list[str], list[Any]]:
    """The path of every leaf of ``tree`` as text (``[0].kinetics.queue``), and the leaves."""
    flat, _ = jax.tree_util.tree_flatten_with_path(tree)
    return [jax.tree_util.keystr(p) for p, _ in flat], [leaf for _, leaf in flat]


def checkpoint_meta(path: str | Path) -> dict:
    """The metadata of a checkpoint of :func:`save_checkpoint`, read without its arrays (a
    check before a run starts); ParameterError names a file that is not one."""
    path = Path(path)
    try:
        with np.load(path, allow_pickle=False) as data:
            meta = json.loads(str(data["meta"]))
    except (OSError, KeyError, ValueError, EOFError) as err:
        raise ParameterError(f"checkpoint {path} is not a readable jaxtissue checkpoint: {err}") \
            from err
    if not isinstance(meta, dict) or "chunks_done" not in meta:
        raise ParameterError(f"checkpoint {path} is not a readable jaxtissue checkpoint: its "
                             "metadata has no chunks_done")
    return meta


def load_checkpoint(path: str | Path, like: Any) -> tuple[Any, dict]:
    """Read a checkpoint of :func:`save_checkpoint` into the pytree structure of ``like`` (or
    of ``like(meta)`` when it is a function of the metadata, for a structure that depends on
    how far the run got).

    Leaf shapes may differ from ``like``'s (a queue grown during the run), dtypes, ranks and
    the tree's structure may not: a ParameterError names the first leaf that differs.
    Returns the tree and the metadata (without the leaf paths); leaves that are jax arrays in
    ``like`` come back as jax arrays, the others as numpy arrays."""
    path = Path(path)
    try:
        with np.load(path, allow_pickle=False) as data:
            meta = json.loads(str(data["meta"]))
            saved = meta.pop("leaves", None)
            if callable(like):
                like = like(meta)
            paths, leaves = _leaf_paths(like)
            treedef = jax.tree_util.tree_structure(like)
            if saved is not None and saved != paths:
                at = next((i for i, (a, b) in enumerate(zip(saved, paths)) if a != b),
                          min(len(saved), len(paths)))
                found = saved[at] if at < len(saved) else "nothing"
                wanted = paths[at] if at < len(paths) else "nothing"
                raise ParameterError(
                    f"checkpoint {path} does not hold this kind of state: leaf {at} is "
                    f"{found} in the file and {wanted} in this run ({len(saved)} and "
                    f"{len(paths)} leaves)")
            stored = [data[f"leaf_{i}"] for i in range(len(leaves))]
            extra = len(data.files) - 1 - len(leaves)
    except ParameterError:
        raise
    except (OSError, KeyError, ValueError, EOFError) as err:
        raise ParameterError(f"checkpoint {path} is not a readable jaxtissue checkpoint: {err}") \
            from err
    bad = [i for i, (a, b) in enumerate(zip(stored, leaves)) if a.dtype != np.asarray(b).dtype
           or a.ndim != np.ndim(b)]
    if extra or bad:
        where = (f"leaf {bad[0]} ({paths[bad[0]]}) differs" if bad
                 else f"{extra} extra arrays")
        raise ParameterError(f"checkpoint {path} does not hold this kind of state ({where})")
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
    ``precision`` (``"float64"`` when jax's 64-bit mode is on, else ``"float32"``),
    ``devices`` (how many this process sees), ``processes`` (of its group), and ``threads``:
    the CPU setting in force, read back from the process and jax
    (:func:`jaxtissue.config.applied`).
    """
    # deferred: the package sets __version__ after it has imported its modules, this one too
    from . import __version__

    x64 = jax.dtypes.canonicalize_dtype(np.float64) == np.float64
    threads = config.applied()
    return {"jaxtissue": __version__, "git_commit": _git_commit(), "jax": jax.__version__,
            "device": str(jax.devices()[0]), "precision": "float64" if x64 else "float32",
            "devices": jax.device_count(), "processes": jax.process_count(),
            "threads": threads}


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


# --- fields.nc: every frame of a coupled run, redrawable from the file alone ---

def write_fields(path: str | Path, frames: Frames | Sequence[Mapping[str, Any]], *,
                 species: Sequence[str] = (),
                 events: Int[ArrayLike, " T"] | Sequence[int] | None = None,
                 attrs: Mapping[str, Any] | None = None) -> Path:
    """Write the frames of a coupled run (:class:`~jaxtissue.frames.Frames`, or a sequence of
    one-frame dicts, stacked with ``species``) to a netCDF4 file (via h5netcdf): the Dataset
    of :meth:`Frames.to_xarray <jaxtissue.frames.Frames.to_xarray>`, with ``events`` per frame
    and ``attrs``, parameters and conventions (values that netCDF cannot hold, such as None or
    booleans, are written as text)."""
    path = Path(path)
    if not isinstance(frames, Frames):
        frames = Frames.stack(frames, species)
    ds = frames.to_xarray(events)
    ds.attrs.update({k: (v if isinstance(v, (int, float, str, np.number)) and
                         not isinstance(v, bool) else json.dumps(v, default=_jsonable))
                     for k, v in (attrs or {}).items()})
    path.parent.mkdir(parents=True, exist_ok=True)
    return write_netcdf(path, ds)


def write_netcdf(path: str | Path, ds) -> Path:
    """Write an xarray Dataset as netCDF4 (via h5netcdf), every variable compressed: the one
    writer of the package's ``.nc`` files. Attributes netCDF cannot hold (None, dicts,
    lists) are written as JSON text."""
    ds = ds.copy()
    ds.attrs = {k: json.dumps(v) if v is None or isinstance(v, (dict, list, tuple)) else v
                for k, v in ds.attrs.items()}
    encoding = {name: {"zlib": True, "complevel": 4} for name in ds.data_vars}
    ds.to_netcdf(path, engine="h5netcdf", encoding=encoding)
    return Path(path)


def read_fields(path: str | Path):
    """The xarray Dataset of a ``fields.nc`` file (loaded into memory)."""
    import xarray as xr

    path = Path(path)
    if not path.is_file():
        raise ParameterError(f"no such fields file: {path}")
    try:
        with xr.open_dataset(path, engine="h5netcdf") as ds:
            return ds.load()
    except (OSError, ValueError, KeyError, TypeError) as err:
        # h5py and xarray say "truncated file" or "not an HDF5 file" in their own words.
        raise ParameterError(f"{path} is not a readable fields file (netCDF4 written by "
                             f"jaxtissue): {type(err).__name__}: {err}") from err


def mesh_from_frame(frame: Mapping[str, Any], box, periodic):
    """The :class:`~jaxtissue.tissue.Mesh` of a recorded frame (a dict of host arrays with
    ``vertices, rings, sides, alive, vertex_alive``); its neighbours follow from the rings
    (cells that share an edge), pinning is not recorded (none)."""
    # deferred: io -> tissue -> tissue.run -> driver -> io (the driver's checkpoints are files)
    from .tissue.mesh import Mesh, ring_neighbours

    rings = np.asarray(frame["rings"])
    sides = np.asarray(frame["sides"])
    vertices = np.nan_to_num(np.asarray(frame["vertices"], float))
    # Slots past a cell's sides repeat its first vertex, as in a built mesh (the closing edge
    # of the geometry runs from the last side to that slot).
    ring = np.where(np.arange(rings.shape[-1]) < sides[:, None], rings, rings[:, :1])
    ring = np.maximum(ring, 0)
    nbrs, _ = ring_neighbours(ring, sides, vertices.shape[0])
    return Mesh(vertices=vertices, cell_vertices=ring, cell_sides=sides,
                cell_neighbours=nbrs.astype(np.int32),
                cell_alive=np.asarray(frame["alive"]).astype(bool),
                vertex_alive=np.asarray(frame["vertex_alive"]).astype(bool),
                pinned=np.zeros(vertices.shape[0], bool), box=np.asarray(box, float),
                periodic=tuple(bool(p) for p in periodic))


def frame_mesh(ds, i: int):
    """The :class:`~jaxtissue.tissue.Mesh` of frame ``i`` of a fields Dataset."""
    frame = {name: np.asarray(ds[name][i]) for name in
             ("vertices", "rings", "sides", "alive", "vertex_alive")}
    return mesh_from_frame(frame, json.loads(ds.attrs["box"]), json.loads(ds.attrs["periodic"]))


def static_neighbours(ds, frames) -> tuple[np.ndarray, Any]:
    """The cells alive in every one of ``frames`` (indices into a fields Dataset) and their
    neighbour table (:class:`~jaxtissue.neighbours.Neighbours`, weights the shared-edge
    lengths, rows in the order of those cells), for analyses that need a tissue whose
    neighbours do not change. ParameterError when they do (a T1, a division or a death within
    the frames), naming the first frame where they differ."""
    # deferred: io -> tissue -> tissue.run -> driver -> io (the driver's checkpoints are files)
    from .tissue.geometry import neighbour_table

    frames = np.asarray(frames)
    if frames.size == 0:
        raise ParameterError("no frames to take the neighbours from")
    alive = np.asarray(ds["alive"][frames]).astype(bool)
    rings = np.asarray(ds["rings"][frames])
    for k in range(1, frames.size):
        if not (np.array_equal(alive[k], alive[0]) and np.array_equal(rings[k], rings[0])):
            raise ParameterError(
                f"the tissue's cells or neighbours change at t = "
                f"{float(ds['time'][frames[k]]):g} (a T1, division or death): a fit of the "
                "cells together needs a static tissue; drop the frames before the last change "
                "or fit the cells as lone cells")
    cells = np.flatnonzero(alive[0])
    table = neighbour_table(frame_mesh(ds, int(frames[0])))
    idx, weight = np.asarray(table.idx)[cells], np.asarray(table.weight)[cells]
    position = np.full(alive.shape[1], -1)
    position[cells] = np.arange(cells.size)
    return cells, Neighbours(position[idx].astype(np.int32), weight)
