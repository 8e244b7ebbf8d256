"""The ``jaxtissue spectrum`` command: files and their contents, errors; spectrum vs LNA."""

import json

import jax
import numpy as np
import pytest

import jaxtissue as jt
from jaxtissue.analysis import welch
from jaxtissue.cli import main
from jaxtissue.io import read_csv
from jaxtissue.ssa.spectrum import dominant_peak


def test_spectrum_command_writes_csv_peaks_and_plot(tmp_path):
    code = main(["spectrum", "--seeds", "8", "--t1", "150", "--t-drop", "20", "--segment", "64",
                 "--groups", "2", "--no-progress", "--out", str(tmp_path)])
    assert code == 0
    table = read_csv(tmp_path / "spectrum.csv")
    assert list(table) == ["omega", "power", "power_lna"]
    w = table["omega"]
    np.testing.assert_allclose(np.diff(w), 2 * np.pi / 64, rtol=1e-5)
    p = jt.preset("fig2b")
    with jax.enable_x64(True):
        np.testing.assert_allclose(table["power_lna"], np.asarray(jt.lna_spectrum(p, w)),
                                   rtol=1e-5)
    assert np.all(table["power"][1:] > 0)
    peaks = json.loads((tmp_path / "peaks.json").read_text())
    assert peaks["pi_over_tau"] == pytest.approx(np.pi / 6)
    assert peaks["params"]["propensity"] == "mass_action" and peaks["params"]["A"] == 20.0
    assert len(peaks["omega1_groups"]) == 2 and peaks["events"] > 0
    assert all(w[0] < f < w[-1] for f in peaks["peaks"])
    # The fundamental lies near pi/tau (0.52) rather than anywhere in the band (independent
    # of the seed up to the statistical spread of 8 short runs).
    assert 0.3 < peaks["omega1"] < 0.7
    png = (tmp_path / "spectrum.png").read_bytes()
    assert png[:8] == b"\x89PNG\r\n\x1a\n" and len(png) > 10_000


@pytest.mark.parametrize("argv,needle", [
    (["--set", "tau=0"], "tau must be > 0"),
    (["--set", "A=-1"], "A must be >= 0"),
    (["--seeds", "0"], "seeds must be a positive integer"),
    (["--seeds", "6", "--groups", "4"], "groups must be a positive divisor of seeds=6"),
    (["--t1", "200", "--t-drop", "100"], "t_drop must be in"),
    (["--set", "propensity=pairs"], "propensity must be one of"),
])
def test_spectrum_command_bad_values_give_one_line_errors(tmp_path, capsys, argv, needle):
    assert main(["spectrum", *argv, "--out", str(tmp_path)]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("jaxtissue spectrum: error:") and needle in err and "\n" not in err


def test_dominant_peak_refines_between_bins():
    w = np.linspace(0, 3, 61)
    p = np.exp(-((w - 1.013) / 0.2) ** 2)          # log power is a parabola: exact refinement
    assert dominant_peak(w, p) == pytest.approx(1.013, abs=1e-9)
