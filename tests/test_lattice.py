"""The static hexagonal neighbour table against its geometric definition."""

import numpy as np
import pytest

from jaxtissue import ParameterError, hex_centres, hex_neighbours
from jaxtissue.neighbours import laplacian


@pytest.mark.parametrize("periodic_rows", [False, True])
def test_neighbours_are_the_cells_at_distance_sqrt3(periodic_rows):
    rows, cols = 6, 7
    nb = hex_neighbours(rows, cols, periodic_rows=periodic_rows)
    idx, w = np.asarray(nb.idx), np.asarray(nb.weight)
    c = hex_centres(rows, cols)
    d = c[None, :, :] - c[:, None, :]
    d[..., 0] -= np.sqrt(3) * cols * np.round(d[..., 0] / (np.sqrt(3) * cols))
    if periodic_rows:
        d[..., 1] -= 1.5 * rows * np.round(d[..., 1] / (1.5 * rows))
    dist = np.linalg.norm(d, axis=-1)
    expected = np.isclose(dist, np.sqrt(3))
    for i in range(rows * cols):
        got = set(idx[i][w[i] > 0])
        assert got == set(np.flatnonzero(expected[i])), i
        assert np.all(idx[i][w[i] == 0] == i)  # padding points to the cell itself


def test_laplacian_is_symmetric_with_zero_row_sums():
    m = laplacian(hex_neighbours(8, 9))
    np.testing.assert_allclose(m, m.T)
    np.testing.assert_allclose(m.sum(axis=1), 0, atol=1e-12)
    # Torus: every cell has 6 neighbours; the spectrum of -M lies in [0, 12].
    ev = np.linalg.eigvalsh(-laplacian(hex_neighbours(8, 9, periodic_rows=True)))
    assert ev.min() > -1e-9 and ev.max() <= 12 + 1e-9


def test_bad_sizes():
    with pytest.raises(ParameterError, match="rows must be a positive integer, got 0"):
        hex_neighbours(0, 5)
    with pytest.raises(ParameterError, match="rows must be even"):
        hex_neighbours(5, 5, periodic_rows=True)
