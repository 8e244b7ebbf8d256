"""Rendering of the tissue: unwrapped polygons, colours of the cells, PNG and GIF files."""

import numpy as np
import pytest

from jaxtissue.errors import ParameterError
from jaxtissue.tissue.render import (Frame, cell_polygons, draw_tissue, save_animation,
                                     save_tissue_png, value_range)

NX, NY = 6, 4


def square_lattice(shift=0.5):
    """A periodic NX x NY lattice of unit squares (box NX along x), shifted so that one column
    of cells straddles the seam x = 0 = NX."""
    pos = np.array([[(i + shift) % NX, j] for j in range(NY + 1) for i in range(NX)], float)

    def vid(i, j):
        return j * NX + (i % NX)

    cells = np.array([[vid(i, j), vid(i + 1, j), vid(i + 1, j + 1), vid(i, j + 1)]
                      for j in range(NY) for i in range(NX)])
    return pos, cells


def shoelace(p):
    x, y = p[:, 0], p[:, 1]
    return 0.5 * np.sum(x * np.roll(y, -1) - np.roll(x, -1) * y)


def frame(t=0.0, values=None, shift=0.5, alive=None):
    pos, cells = square_lattice(shift)
    mask = np.ones_like(cells, bool)
    alive = np.ones(len(cells), bool) if alive is None else alive
    return Frame(t=t, positions=pos, cells=cells, mask=mask, alive=alive, values=values,
                 period=np.array([float(NX), 0.0]))


def test_polygons_unwrapped_across_the_seam():
    f = frame()
    polys = cell_polygons(f.positions, f.cells, f.mask, f.alive, f.period)
    areas = np.array([shoelace(p) for p in polys])
    np.testing.assert_allclose(areas, 1.0, atol=1e-12)  # CCW unit squares, seam cells whole
    # Without the period the seam cells smear across the box: the check above can fail.
    raw = cell_polygons(f.positions, f.cells, f.mask, f.alive, None)
    assert np.sum(~np.isclose([shoelace(p) for p in raw], 1.0)) == NY


def test_polygons_skip_dead_cells_and_padding():
    f = frame()
    cells = np.concatenate([f.cells, np.zeros((len(f.cells), 2), int)], axis=1)
    mask = np.concatenate([f.mask, np.zeros((len(f.cells), 2), bool)], axis=1)
    alive = np.arange(len(cells)) % 3 != 0
    polys = cell_polygons(f.positions, cells, mask, alive, f.period)
    assert len(polys) == alive.sum()
    assert all(p.shape == (4, 2) for p in polys)


def _pixel(fig, ax, xy):
    fig.canvas.draw()
    rgba = np.asarray(fig.canvas.buffer_rgba())
    px, py = ax.transData.transform(xy)
    h = rgba.shape[0]
    return rgba[int(round(h - py)), int(round(px))] / 255.0


def test_cells_take_the_colour_of_their_value():
    import matplotlib
    import matplotlib.pyplot as plt

    values = np.linspace(0.0, 1.0, NX * NY)
    f = frame(values=values)
    fig, ax = plt.subplots(figsize=(6, 4), dpi=100)
    coll = draw_tissue(ax, f, cmap="viridis", vrange=(0.0, 1.0), colorbar=True)
    np.testing.assert_allclose(coll.get_array(), values)
    cmap = matplotlib.colormaps["viridis"]
    polys = cell_polygons(f.positions, f.cells, f.mask, f.alive, f.period)
    for c in (0, 5, 11, 17, 23):  # 5, 11, ... straddle the seam: their centre is outside the box
        centre = polys[c].mean(axis=0)
        np.testing.assert_allclose(_pixel(fig, ax, centre)[:3], cmap(values[c])[:3], atol=0.02)
    assert ax.get_aspect() == 1.0
    plt.close(fig)


def test_value_range_is_shared_over_frames_and_alive_cells():
    v0 = np.arange(NX * NY, dtype=float)
    alive = np.ones(NX * NY, bool)
    alive[-1] = False  # the largest value belongs to a dead slot and must not count
    frames = [frame(values=v0, alive=alive), frame(values=v0 - 5.0)]
    assert value_range(frames) == (-5.0, NX * NY - 2.0)
    assert value_range([frame()]) is None
    with pytest.raises(ParameterError, match="values"):
        value_range([frame(values=np.zeros(3))])


def test_png_shows_first_and_last_frame(tmp_path):
    import matplotlib
    from matplotlib.image import imread

    n = NX * NY
    first = frame(values=np.zeros(n))
    last = frame(t=2.0, values=np.ones(n), shift=0.25)
    path = save_tissue_png(tmp_path / "tissue.png", [first, frame(t=1.0, values=np.full(n, 0.5)),
                                                     last])
    img = imread(path)[..., :3].reshape(-1, 3)
    cmap = matplotlib.colormaps["viridis"]

    def share(colour):
        return np.mean(np.all(np.abs(img - np.asarray(colour[:3])) < 0.02, axis=1))

    # both end colours cover a good part of the picture, the middle frame's colour is absent
    assert share(cmap(0.0)) > 0.05 and share(cmap(1.0)) > 0.05
    assert share(cmap(0.5)) < 0.005


def test_gif_has_one_image_per_frame(tmp_path):
    from PIL import Image

    frames = [frame(t=k, values=np.full(NX * NY, float(k)), shift=0.5 + 0.1 * k)
              for k in range(4)]
    path = save_animation(tmp_path / "tissue.gif", frames, fps=5)
    with Image.open(path) as im:
        assert im.n_frames == 4
        images = []
        for k in range(im.n_frames):
            im.seek(k)
            images.append(np.asarray(im.convert("RGB"), dtype=float))
    # every frame differs from the one before (cells moved and changed colour)
    assert all(np.abs(a - b).mean() > 1.0 for a, b in zip(images, images[1:]))
    with pytest.raises(ParameterError, match="frames"):
        save_animation(tmp_path / "empty.gif", [])
