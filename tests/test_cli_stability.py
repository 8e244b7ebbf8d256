"""The ``jaxtissue stability`` command: files and their consistency, errors."""

import numpy as np
import pytest

import jaxtissue as jt
from jaxtissue.cli import main
from jaxtissue.io import read_csv


def test_stability_command(tmp_path):
    assert main(["stability", "--rows", "2", "--cols", "3", "--points", "3",
                 "--out", str(tmp_path)]) == 0
    table = read_csv(tmp_path / "stability.csv")
    modes = read_csv(tmp_path / "stability_modes.csv")
    np.testing.assert_allclose(table["B_T"], [1e-4, 1e-2, 1.0], rtol=1e-12)
    # Fig. 3 steady state: A/(1 + K x^2) + N A_T sigma x/(1 + sigma x) = B x, theta = h / B_T.
    p = jt.preset("fig3")
    x = table["x_star"]
    h = p.N * p.A_T * p.sigma * x / (1 + p.sigma * x)
    np.testing.assert_allclose(p.A / (1 + p.K * x**2) + h, p.B * x, rtol=1e-10)
    np.testing.assert_allclose(table["theta_star"] * table["B_T"], h, rtol=1e-10)
    # The 2 x 3 stripe's Laplacian has these distinct modes; max_real is their maximum.
    mu = np.unique(np.round(-np.linalg.eigvalsh(jt.neighbours.laplacian(jt.hex_neighbours(2, 3))), 9))
    np.testing.assert_allclose(np.unique(modes["mu"]), np.clip(mu, 0, None), atol=1e-9)
    per_bt = [modes["real"][modes["B_T"] == b].max() for b in table["B_T"]]
    np.testing.assert_allclose(table["max_real"], per_bt, rtol=1e-12)
    assert np.all(table["max_real"] < 0) and np.all(table["lone_real"] > 0)
    assert (tmp_path / "stability.png").read_bytes()[:4] == b"\x89PNG"


@pytest.mark.parametrize("argv,needle", [(["--points", "0"], "points"),
                                         (["--b-t", "1", "0.1"], "b-t"),
                                         (["--set", "B=-1"], "B")])
def test_stability_command_bad_values(tmp_path, capsys, argv, needle):
    assert main(["stability", "--rows", "2", "--cols", "3", *argv, "--out", str(tmp_path)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("jaxtissue stability: error:") and needle in err[0]
