"""Pictures of the tissue: cells as polygons coloured by a per-cell field, and animations.

Everything here runs on the host with numpy and matplotlib (it is output, not model code).
A periodic box is handled by drawing each cell unwrapped (:func:`jaxtissue.tissue.cell_polygons`:
its vertices are minimum images relative to its first vertex), so a cell that crosses the seam
is drawn whole, sticking out of the box, instead of smeared across the whole box.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import NamedTuple

import imageio_ffmpeg
import numpy as np
from jaxtyping import ArrayLike, Float

from ..errors import ParameterError
from ..plotting import save_figure
from .geometry import cell_polygons
from .mesh import Mesh

# matplotlib is imported by the functions that draw: `import jaxtissue` imports this module,
# and at the top pyplot and its animation writers would add ~1 s to it.


class Frame(NamedTuple):
    """One recorded state of the tissue.

    Attributes:
        t: time of the frame (dimensionless time units).
        mesh: the tissue (a :class:`~jaxtissue.tissue.Mesh`, best with host arrays).
        values: (C,) the per-cell field the cells are coloured by, or None for plain cells.
    """

    t: float
    mesh: Mesh
    values: Float[ArrayLike, " C"] | None = None


def frame_polygons(frame: Frame) -> list[np.ndarray]:
    """The (n_c, 2) polygon of every alive cell of a frame, in slot order, unwrapped."""
    rings = np.asarray(cell_polygons(frame.mesh), dtype=float)
    sides = np.asarray(frame.mesh.cell_sides)
    return [rings[c, :sides[c]] for c in np.flatnonzero(np.asarray(frame.mesh.cell_alive))]


def _alive_values(frame: Frame) -> np.ndarray | None:
    if frame.values is None:
        return None
    values = np.asarray(frame.values, dtype=float)
    alive = np.asarray(frame.mesh.cell_alive, bool)
    if values.shape != alive.shape:
        raise ParameterError(f"values must have one entry per cell slot ({alive.shape[0]}), "
                             f"got shape {values.shape}")
    return values[alive]


MIN_RELATIVE_RANGE = 0.01


def value_range(frames: Sequence[Frame]) -> tuple[float, float] | None:
    """(min, max) of the alive cells' values over all frames, so that every frame of an
    animation shares one colour scale; None when the frames carry no values."""
    vals = [v for v in map(_alive_values, frames) if v is not None and v.size]
    if not vals:
        return None
    lo = min(float(np.nanmin(v)) for v in vals)
    hi = max(float(np.nanmax(v)) for v in vals)
    # A spread far below the values themselves (rounding, sub-percent jitter) would fill the
    # whole colour map: the range spans at least MIN_RELATIVE_RANGE of the mean magnitude.
    least = MIN_RELATIVE_RANGE * abs(0.5 * (lo + hi))
    if hi - lo < least:
        mid = 0.5 * (lo + hi)
        lo, hi = mid - 0.5 * least, mid + 0.5 * least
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

    polys = frame_polygons(frame)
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
    ax.set_xlabel("x (initial hexagon sides)")
    ax.set_ylabel("y (initial hexagon sides)")
    ax.set_title(f"t = {frame.t:g}, {len(polys)} cells")
    if values is not None and colorbar:
        ax.figure.colorbar(coll, ax=ax, label=label, shrink=0.8)
    return coll


def _figure(frames: Sequence[Frame], nrows: int):
    import matplotlib.pyplot as plt

    pts = np.concatenate([np.concatenate(frame_polygons(f)) for f in frames[:1]])
    aspect = np.ptp(pts[:, 1]) / max(np.ptp(pts[:, 0]), 1e-9)
    width = 10.0
    return plt.subplots(nrows, 1, figsize=(width, max(2.0, nrows * (width * aspect + 1.0))),
                        squeeze=False)


def save_tissue_png(path: str | Path, frames: Sequence[Frame], *, label: str = "",
                    cmap: str = "viridis", dpi: int = 120) -> Path:
    """Write the first and last of ``frames`` (one panel each, one colour scale) to a PNG."""
    if not frames:
        raise ParameterError("frames must hold at least one frame, got 0")
    shown = [frames[0]] if len(frames) == 1 else [frames[0], frames[-1]]
    vrange = value_range(shown)
    fig, axes = _figure(shown, len(shown))
    for ax, frame in zip(axes[:, 0], shown):
        draw_tissue(ax, frame, cmap=cmap, vrange=vrange, label=label)
    return save_figure(fig, path, dpi=dpi)


def save_frames_png(path: str | Path, frames: Sequence[Frame], *, label: str = "",
                    title: str = "", cmap: str = "viridis", dpi: int = 120) -> Path:
    """Write every one of ``frames`` as a panel titled with its time (one colour scale)."""
    if not frames:
        raise ParameterError("frames must hold at least one frame, got 0")
    vrange = value_range(frames)
    fig, axes = _figure(frames, len(frames))
    for ax, frame in zip(axes[:, 0], frames):
        draw_tissue(ax, frame, cmap=cmap, vrange=vrange, label=label)
        ax.set_title(f"t = {frame.t:g}", fontsize=9)
        ax.set_xlabel("x (cell sides)")
        ax.set_ylabel("y (cell sides)")
    if title:
        fig.suptitle(title)
    return save_figure(fig, path, dpi=dpi)


def save_animation(path: str | Path, frames: Sequence[Frame], *, fps: int = 10,
                   label: str = "", cmap: str = "viridis", dpi: int = 80) -> Path:
    """Write an animation of ``frames`` with one colour scale: an H.264 MP4 when ``path``
    ends in .mp4 (through the ffmpeg binary of the imageio-ffmpeg package), otherwise a GIF
    (Pillow, which matplotlib brings). Returns the path."""
    import matplotlib
    import matplotlib.pyplot as plt
    from matplotlib.animation import FFMpegWriter, FuncAnimation, PillowWriter

    if not frames:
        raise ParameterError("frames must hold at least one frame, got 0")
    path = Path(path)
    ffmpeg = {}
    if path.suffix == ".mp4":
        # The packaged binary, so that MP4 does not depend on what the system has installed.
        ffmpeg = {"animation.ffmpeg_path": imageio_ffmpeg.get_ffmpeg_exe()}
        writer = FFMpegWriter(fps=fps, codec="h264")
    else:
        writer = PillowWriter(fps=fps)
    vrange = value_range(frames)
    fig, axes = _figure(frames, 1)
    ax = axes[0, 0]
    # The limits of the whole run, so the view does not jump when the tissue moves.
    pts = np.concatenate([np.concatenate(frame_polygons(f)) for f in frames])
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
    with matplotlib.rc_context(ffmpeg):
        anim.save(path, writer=writer, dpi=dpi)
    plt.close(fig)
    return path
