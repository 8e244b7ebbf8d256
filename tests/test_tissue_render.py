"""Rendering of the tissue: unwrapped polygons, colours of the cells, PNG and GIF files."""

import numpy as np
import pytest

from jaxtissue.errors import ParameterError
from jaxtissue.tissue import from_polygons
from jaxtissue.tissue.render import (Frame, draw_tissue, frame_polygons, save_animation,
                                     save_tissue_png, value_range)

NX, NY = 6, 4


def square_lattice(shift=0.5, cell_capacity=None):
    """A lattice of NX x NY unit squares, periodic along x (box NX), shifted by ``shift`` so
    that one column of cells straddles the seam x = 0 = NX."""
    pos = np.array([[(i + shift) % NX, j] for j in range(NY + 1) for i in range(NX)], float)

    def vid(i, j):
        return j * NX + (i % NX)

    cells = [[vid(i, j), vid(i + 1, j), vid(i + 1, j + 1), vid(i, j + 1)]
             for j in range(NY) for i in range(NX)]
    return from_polygons(pos, cells, box=(NX, 0.0), periodic=(True, False), k_max=6,
                              cell_capacity=cell_capacity)


def shoelace(p):
    x, y = p[:, 0], p[:, 1]
    return 0.5 * np.sum(x * np.roll(y, -1) - np.roll(x, -1) * y)


def frame(t=0.0, values=None, shift=0.5):
    return Frame(t=t, mesh=square_lattice(shift), values=values)


def test_polygons_unwrapped_across_the_seam():
    polys = frame_polygons(frame())
    assert len(polys) == NX * NY and all(p.shape == (4, 2) for p in polys)
    np.testing.assert_allclose([shoelace(p) for p in polys], 1.0, atol=1e-6)
    # The seam column (drawn whole, sticking out of the box on the right).
    right = [p[:, 0].max() for p in polys]
    assert np.sum(np.isclose(right, NX + 0.5)) == NY


def test_dead_slots_are_not_drawn():
    mesh = square_lattice(cell_capacity=NX * NY + 5)
    f = Frame(0.0, mesh, np.arange(NX * NY + 5, dtype=float))
    assert len(frame_polygons(f)) == NX * NY
    # The colour range ignores the dead slots' values (the largest ones).
    assert value_range([f]) == (0.0, NX * NY - 1.0)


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
    polys = frame_polygons(f)
    for c in (0, 5, 11, 17, 23):  # 5, 11, ... straddle the seam: their centre is outside the box
        centre = polys[c].mean(axis=0)
        np.testing.assert_allclose(_pixel(fig, ax, centre)[:3], cmap(values[c])[:3], atol=0.02)
    assert ax.get_aspect() == 1.0
    plt.close(fig)


def test_value_range_is_shared_over_frames():
    v0 = np.arange(NX * NY, dtype=float)
    assert value_range([frame(values=v0), frame(values=v0 - 5.0)]) == (-5.0, NX * NY - 1.0)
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


def test_mp4_has_one_image_per_frame_of_the_figure_size(tmp_path):
    import imageio_ffmpeg
    import matplotlib.pyplot as plt

    frames = [frame(t=k, values=np.full(NX * NY, float(k)), shift=0.5 + 0.1 * k)
              for k in range(5)]
    dpi = 80
    path = save_animation(tmp_path / "tissue.mp4", frames, fps=5, dpi=dpi)
    reader = imageio_ffmpeg.read_frames(str(path))
    meta = next(reader)
    images = [np.frombuffer(b, np.uint8).reshape(meta["size"][1], meta["size"][0], 3)
              for b in reader]
    assert len(images) == 5
    # The frame size is the figure's (as save_animation lays it out), in pixels at dpi,
    # rounded down to even numbers for H.264's 4:2:0 chroma.
    from jaxtissue.tissue.render import _figure

    fig, _ = _figure(frames, 1)
    w, h = (fig.get_size_inches() * dpi).astype(int)
    plt.close(fig)
    assert abs(meta["size"][0] - w) <= 1 and abs(meta["size"][1] - h) <= 1
    # the cells change colour from frame to frame (values 0..4 on one colour scale)
    assert all(np.abs(a.astype(float) - b).mean() > 1.0 for a, b in zip(images, images[1:]))


def test_colour_range_does_not_magnify_tiny_spreads():
    import jaxtissue.tissue.render as render

    # Areas 2.594 .. 2.602 (a 0.3% spread) get a range of 1% of their mean, centred.
    v = np.linspace(2.594, 2.602, NX * NY)
    lo, hi = value_range([frame(values=v)])
    assert hi - lo == pytest.approx(render.MIN_RELATIVE_RANGE * 2.598)
    assert 0.5 * (lo + hi) == pytest.approx(2.598)
    # A spread wider than that is drawn as it is.
    assert value_range([frame(values=np.linspace(2.0, 3.0, NX * NY))]) == (2.0, 3.0)


def test_tissue_axes_are_labelled_with_their_unit():
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots()
    draw_tissue(ax, frame(values=np.arange(NX * NY, dtype=float)), label="cell area")
    assert ax.get_xlabel() == "x (initial hexagon sides)"
    assert ax.get_ylabel() == "y (initial hexagon sides)"
    plt.close(fig)
