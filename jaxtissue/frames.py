"""The recorded frames of a coupled run, stacked: one array per field, time first.

A run's cell and vertex slots grow with divisions, and its rings with rearrangements, so frames
recorded early hold fewer slots than later ones. :class:`Frames` pads every frame to the
largest shape of the run, with values that read as "no cell here": ``alive`` and
``vertex_alive`` False, ``mother`` and ``rings`` -1, ``sides`` and ``counts`` 0, NaN in every
float field. The padded slots and the free slots are the same to every reader: select with
``alive`` (cells) and ``vertex_alive`` (vertices).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

import equinox as eqx
import jax
import numpy as np

# Fill of a padded slot per integer or boolean field (float fields: NaN).
_FILL = {"alive": False, "vertex_alive": False, "mother": -1, "rings": -1, "sides": 0,
         "counts": 0, "Y": 0, "broken": -1, "negative": False, "step": 0}
# Per-frame scalars (time axis only).
_SCALARS = ("t", "step", "T_total", "T_drift", "t1_events", "divisions", "negative", "broken")


def _stack(arrays: Sequence[Any], fill: Any) -> np.ndarray:
    """Arrays of one field over frames, each padded to the largest shape."""
    arrays = [np.asarray(a) for a in arrays]
    shape = tuple(max(s) for s in zip(*(a.shape for a in arrays)))
    out = np.full((len(arrays),) + shape, fill, dtype=np.result_type(arrays[0], type(fill)))
    for i, a in enumerate(arrays):
        out[(i,) + tuple(slice(0, n) for n in a.shape)] = a
    return out


class Frames(eqx.Module):
    """The frames of a coupled run (t = 0 and every ``save_every``), stacked host arrays with
    time first (F frames, C cell slots, V vertex slots, K ring length, S species).

    Attributes:
        t: (F,) the frames' times.
        alive, mother, centroid (F, C, 2), area, reference_area, sides: per cell slot.
        x: (F, C) the concentration: x (deterministic) or X / omega_i (stochastic).
        theta: (F, C) the deterministic T concentration, None for stochastic kinetics.
        counts: (F, C, S) the molecule counts (stochastic), columns named by ``species``;
            None for deterministic kinetics.
        Y: (F, C) the slow-scale lanes' slow count Y = X + 2 XD + 2 D1 + D1T, from which the
            fast species of ``counts`` are drawn; None for other kinetics.
        vertices (F, V, 2), vertex_alive (F, V), rings (F, C, K): the mesh.
        T_total, T_drift, t1_events, divisions, step: (F,) counters (the last three
            cumulative).
        negative: (F,) a T count went negative in the transport; broken: (F,) the first
            inverted or self-intersecting cell, -1 for none.
        species: names of the ``counts`` columns (static), () without counts.
    """

    t: np.ndarray
    step: np.ndarray | None
    alive: np.ndarray
    mother: np.ndarray
    centroid: np.ndarray
    area: np.ndarray
    reference_area: np.ndarray | None
    sides: np.ndarray
    x: np.ndarray
    theta: np.ndarray | None
    counts: np.ndarray | None
    Y: np.ndarray | None
    vertices: np.ndarray
    vertex_alive: np.ndarray
    rings: np.ndarray
    T_total: np.ndarray
    T_drift: np.ndarray
    t1_events: np.ndarray
    divisions: np.ndarray
    negative: np.ndarray | None
    broken: np.ndarray | None
    species: tuple[str, ...] = eqx.field(static=True, default=())

    @classmethod
    def stack(cls, frames: Sequence[Mapping[str, Any]], species: Sequence[str] = ()) -> Frames:
        """The stacked frames of a sequence of one-frame dicts of host arrays (the driver's
        records, or frames built by hand with at least ``t, alive, mother, centroid, area,
        sides, x, vertices, vertex_alive, rings, T_total, T_drift, t1_events, divisions``)."""
        if not len(frames):
            raise ValueError("no frames to stack")
        fields = {}
        for name in cls.__dataclass_fields__:
            if name == "species":
                continue
            if name not in frames[0]:
                fields[name] = None
                continue
            values = [f[name] for f in frames]
            fields[name] = (np.array([np.asarray(v).item() for v in values])
                            if name in _SCALARS else _stack(values, _FILL.get(name, np.nan)))
        fields["t"] = fields["t"].astype(float)
        return cls(**fields, species=tuple(species))

    def __len__(self) -> int:
        return int(self.t.shape[0])

    def __getitem__(self, i: int | slice) -> dict[str, np.ndarray] | Frames:
        """Frame ``i`` as a dict of its arrays (views into the stacked ones, padded like
        them), e.g. for :func:`jaxtissue.io.mesh_from_frame`; a slice gives those frames."""
        if isinstance(i, slice):
            return jax.tree.map(lambda a: a[i], self)
        if not isinstance(i, (int, np.integer)):
            raise TypeError(f"frames are indexed by a frame number or a slice, got {i!r}")
        return {name: getattr(self, name)[i] for name in self.__dataclass_fields__
                if name != "species" and getattr(self, name) is not None}

    def __iter__(self):
        return (self[i] for i in range(len(self)))

    def to_xarray(self, events: Sequence[int] | np.ndarray | None = None):
        """An xarray Dataset with dimensions ``(time, cell)``, as a fields file holds it.

        Variables: the kinetics (``x``, ``theta``, or one per species), ``centroid`` (time,
        cell, xy), ``area``, ``sides``, ``alive``, ``mother``, the mesh (``vertices`` (time,
        vertex, xy), ``vertex_alive``, ``rings`` (time, cell, k)), and per frame ``T_total``,
        ``T_drift``, ``t1_events``, ``divisions`` (and ``events``, SSA events per frame
        interval, when given). Free slots read NaN in every float field and -1 in ``rings``
        whatever the arrays held, so that the Dataset does not depend on when capacities grew
        (a resumed run grows them at other chunk boundaries)."""
        import xarray as xr  # deferred: xarray costs about a second to import

        alive = self.alive.astype(bool)
        dead = ~alive
        sides = np.where(alive, self.sides, 0).astype(np.int32)

        def cell_field(a):
            a = np.array(a, dtype=float)
            a[dead] = np.nan
            return ("time", "cell"), a

        data = {"alive": (("time", "cell"), alive.astype(np.int8)),
                "mother": (("time", "cell"), self.mother.astype(np.int32)),
                "sides": (("time", "cell"), sides),
                "area": cell_field(self.area), "x": cell_field(self.x)}
        if self.theta is not None:
            data["theta"] = cell_field(self.theta)
        if self.counts is not None:
            for k, name in enumerate(self.species):
                data[name] = cell_field(self.counts[..., k])
        centroid = np.array(self.centroid, dtype=float)
        centroid[dead] = np.nan
        data["centroid"] = (("time", "cell", "xy"), centroid)
        vertex_alive = self.vertex_alive.astype(bool)
        vertices = np.array(self.vertices, dtype=float)
        vertices[~vertex_alive] = np.nan
        data["vertices"] = (("time", "vertex", "xy"), vertices)
        data["vertex_alive"] = (("time", "vertex"), vertex_alive.astype(np.int8))
        rings = self.rings.astype(np.int32)
        rings[np.arange(rings.shape[-1]) >= sides[..., None]] = -1
        data["rings"] = (("time", "cell", "k"), rings)
        for name in ("T_total", "T_drift", "t1_events", "divisions"):
            data[name] = (("time",), getattr(self, name))
        if events is not None:
            data["events"] = (("time",), np.asarray(events, np.int64))
        return xr.Dataset(data, coords={"time": self.t})

