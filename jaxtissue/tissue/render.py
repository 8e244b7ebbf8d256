"""Pictures of the tissue: cells as polygons coloured by a per-cell field, and animations.

Everything here runs on the host with numpy and matplotlib (it is output, not model code).
A periodic box is handled by drawing each cell unwrapped: its vertices are taken by minimum
image relative to the cell's first vertex, so a cell that crosses the seam is drawn whole (it
sticks out of the box) instead of as a polygon smeared across the whole box.
"""

from __future__ import annotations

import shutil
from pathlib import Path
from typing import NamedTuple, Sequence

import numpy as np
from jaxtyping import ArrayLike, Bool, Float, Int

from ..errors import ParameterError


class Frame(NamedTuple):
    """One recorded state of the tissue, as host arrays (the layout of the padded mesh).

    Attributes:
        t: time of the frame (dimensionless time units).
        positions: (V, 2) vertex positions (length units).
        cells: (C, K) vertex indices of each cell, counter-clockwise; padding entries ignored.
        mask: (C, K) True where ``cells`` holds a real vertex.
        alive: (C,) True for cells that exist (free slots of the capacity are False).
        values: (C,) the per-cell field the cells are coloured by, or None for plain cells.
        period: (2,) box lengths along x and y for periodic axes, 0 for open ones; None: open.
    """

    t: float
    positions: Float[np.ndarray, "V 2"]
    cells: Int[np.ndarray, "C K"]
    mask: Bool[np.ndarray, "C K"]
    alive: Bool[np.ndarray, " C"]
    values: Float[np.ndarray, " C"] | None = None
    period: Float[np.ndarray, " 2"] | None = None


def cell_polygons(positions: Float[ArrayLike, "V 2"], cells: Int[ArrayLike, "C K"],
                  mask: Bool[ArrayLike, "C K"], alive: Bool[ArrayLike, " C"] | None = None,
                  period: Float[ArrayLike, " 2"] | None = None) -> list[np.ndarray]:
    """The polygon of every alive cell, unwrapped across periodic boundaries.

    Args:
        positions: (V, 2) vertex positions.
        cells, mask: (C, K) padded vertex lists of the cells and their validity mask.
        alive: (C,) which cells to return (default: all).
        period: (2,) box lengths of periodic axes (0 for an open axis), or None.

    Returns:
        One (n_c, 2) float array per alive cell, in cell order, each vertex the minimum image
        of the one before it, so consecutive vertices are never more than half a box apart.
    """
    pos = np.asarray(positions, dtype=float)
    cells = np.asarray(cells)
    mask = np.asarray(mask, dtype=bool)
    alive = np.ones(len(cells), bool) if alive is None else np.asarray(alive, dtype=bool)
    per = np.zeros(2) if period is None else np.asarray(period, dtype=float)
    polys = []
    for c in np.flatnonzero(alive):
        pts = pos[cells[c][mask[c]]]
        if np.any(per > 0):
            steps = np.diff(pts, axis=0)
            wrap = np.where(per > 0, per, 1.0)
            steps = np.where(per > 0, steps - wrap * np.round(steps / wrap), steps)
            pts = np.concatenate([pts[:1], pts[:1] + np.cumsum(steps, axis=0)])
        polys.append(pts)
    return polys


def _frame_polys(frame: Frame) -> list[np.ndarray]:
    return cell_polygons(frame.positions, frame.cells, frame.mask, frame.alive, frame.period)


def _alive_values(frame: Frame) -> np.ndarray | None:
    if frame.values is None:
        return None
    values = np.asarray(frame.values, dtype=float)
    if values.shape != (len(frame.cells),):
        raise ParameterError(f"values must have one entry per cell slot ({len(frame.cells)}), "
                             f"got shape {values.shape}")
    return values[np.asarray(frame.alive, bool)]


def value_range(frames: Sequence[Frame]) -> tuple[float, float] | None:
    """(min, max) of the alive cells' values over all frames, so that every frame of an
    animation shares one colour scale; None when the frames carry no values."""
    vals = [v for v in map(_alive_values, frames) if v is not None and v.size]
    if not vals:
        return None
    lo = min(float(np.nanmin(v)) for v in vals)
    hi = max(float(np.nanmax(v)) for v in vals)
    return (lo, hi if hi > lo else lo + 1.0)


def draw_tissue(ax, frame: Frame, *, cmap: str = "viridis",
                vrange: tuple[float, float] | None = None, colorbar: bool = True,
                label: str = "", edgecolor: str = "k", linewidth: float = 0.3,
                facecolor: str = "lightsteelblue"):
    """Draw one frame on a matplotlib Axes as a PolyCollection; returns the collection.

    Cells are coloured by ``frame.values`` through ``cmap`` over ``vrange`` (default: the
    frame's own range), with a colour bar labelled ``label``; without values every cell gets
    ``facecolor``. The axes get equal aspect and limits that show every (unwrapped) cell.
    """
    from matplotlib.collections import PolyCollection

    polys = _frame_polys(frame)
    values = _alive_values(frame)
    coll = PolyCollection(polys, edgecolors=edgecolor, linewidths=linewidth)
    if values is not None:
        coll.set_array(values)
        coll.set_cmap(cmap)
        lo, hi = vrange if vrange is not None else value_range([frame]) or (0.0, 1.0)
        coll.set_clim(lo, hi)
    else:
        coll.set_facecolor(facecolor)
    ax.add_collection(coll)
    if polys:
        pts = np.concatenate(polys)
        pad = 0.02 * max(np.ptp(pts[:, 0]), np.ptp(pts[:, 1]), 1.0)
        ax.set_xlim(pts[:, 0].min() - pad, pts[:, 0].max() + pad)
        ax.set_ylim(pts[:, 1].min() - pad, pts[:, 1].max() + pad)
    ax.set_aspect("equal")
    ax.set_title(f"t = {frame.t:g}, {len(polys)} cells")
    if values is not None and colorbar:
        ax.figure.colorbar(coll, ax=ax, label=label, shrink=0.8)
    return coll


def _figure(frames: Sequence[Frame], nrows: int):
    import matplotlib.pyplot as plt

    pts = np.concatenate([np.concatenate(_frame_polys(f)) for f in frames[:1]])
    aspect = np.ptp(pts[:, 1]) / max(np.ptp(pts[:, 0]), 1e-9)
    width = 10.0
    return plt.subplots(nrows, 1, figsize=(width, max(2.0, nrows * (width * aspect + 1.0))),
                        squeeze=False)


def save_tissue_png(path: str | Path, frames: Sequence[Frame], *, label: str = "",
                    cmap: str = "viridis", dpi: int = 120) -> Path:
    """Write the first and last of ``frames`` (one panel each, one colour scale) to a PNG."""
    import matplotlib.pyplot as plt

    if not frames:
        raise ParameterError("frames must hold at least one frame, got 0")
    shown = [frames[0]] if len(frames) == 1 else [frames[0], frames[-1]]
    vrange = value_range(shown)
    fig, axes = _figure(shown, len(shown))
    for ax, frame in zip(axes[:, 0], shown):
        draw_tissue(ax, frame, cmap=cmap, vrange=vrange, label=label)
    fig.tight_layout()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=dpi)
    plt.close(fig)
    return path


def save_animation(path: str | Path, frames: Sequence[Frame], *, fps: int = 10,
                   label: str = "", cmap: str = "viridis", dpi: int = 80) -> Path:
    """Write an animation of ``frames`` with one colour scale: an MP4 when ``path`` ends in
    .mp4 (needs ffmpeg on PATH), otherwise a GIF (Pillow, which matplotlib brings)."""
    import matplotlib.pyplot as plt
    from matplotlib.animation import FFMpegWriter, FuncAnimation, PillowWriter

    if not frames:
        raise ParameterError("frames must hold at least one frame, got 0")
    path = Path(path)
    if path.suffix == ".mp4":
        if shutil.which("ffmpeg") is None:
            raise ParameterError(f"writing {path.name} needs ffmpeg, which is not on PATH; "
                                 "write a .gif instead")
        writer = FFMpegWriter(fps=fps)
    else:
        writer = PillowWriter(fps=fps)
    vrange = value_range(frames)
    fig, axes = _figure(frames, 1)
    ax = axes[0, 0]
    # The limits of the whole run, so the view does not jump when the tissue moves.
    pts = np.concatenate([np.concatenate(_frame_polys(f)) for f in frames])
    pad = 0.02 * max(np.ptp(pts[:, 0]), np.ptp(pts[:, 1]), 1.0)
    lims = ((pts[:, 0].min() - pad, pts[:, 0].max() + pad),
            (pts[:, 1].min() - pad, pts[:, 1].max() + pad))
    draw_tissue(ax, frames[0], cmap=cmap, vrange=vrange, label=label)
    fig.tight_layout()

    def update(i):
        for coll in list(ax.collections):
            coll.remove()
        draw_tissue(ax, frames[i], cmap=cmap, vrange=vrange, colorbar=False)
        ax.set_xlim(*lims[0])
        ax.set_ylim(*lims[1])
        return ax.collections

    anim = FuncAnimation(fig, update, frames=len(frames), blit=False)
    path.parent.mkdir(parents=True, exist_ok=True)
    anim.save(path, writer=writer, dpi=dpi)
    plt.close(fig)
    return path
