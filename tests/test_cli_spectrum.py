"""The ``jaxtissue spectrum`` command: files and their contents, errors; spectrum vs LNA."""

import json

import jax
import numpy as np
import pytest

import jaxtissue as jt
from jaxtissue.cli import main
from jaxtissue.io import read_csv
from jaxtissue.spectrum import dominant_peak


def test_spectrum_command_writes_csv_peaks_and_plot(tmp_path):
    code = main(["spectrum", "--seeds", "8", "--t1", "150", "--t-drop", "20", "--segment", "64",
                 "--groups", "2", "--no-progress", "--out", str(tmp_path)])
    assert code == 0
    table = read_csv(tmp_path / "spectrum.csv")
    assert list(table) == ["omega", "power", "power_lna", "power_slow"]
    w = table["omega"]
    np.testing.assert_allclose(np.diff(w), 2 * np.pi / 64, rtol=1e-5)
    # power_lna against the closed form of the linear-noise spectrum (docs/ssa.md, docs/model.md
    # section 4), from x*, g and the feedback gain p computed here in numpy.
    p = jt.preset("fig2b")
    A, B, K, tau, c = (float(v) for v in (p.A, p.B, p.K, p.tau, p.c))
    roots = np.roots([B * K, 0.0, B, -A])
    x = roots[np.abs(roots.imag) < 1e-9].real[0]
    g, gain = 1 + 4 * c * x, 2 * A * K * x / (1 + K * x**2) ** 2
    denominator = np.abs(1j * w * g + B + gain * np.exp(-1j * w * tau)) ** 2
    lna = 2 * B * x / (np.pi * float(p.omega) * denominator)
    np.testing.assert_allclose(table["power_lna"], lna, rtol=1e-4)
    assert np.all(table["power"][1:] > 0)
    # Fast version of the slow LNA test below: the slow variable follows the LNA level, the
    # monomer sits above it (aliased dimerisation noise).
    band = (w > 0.2) & (w < 1.6)
    slow = np.median(table["power_slow"][band] / table["power_lna"][band])
    mono = np.median(table["power"][band] / table["power_lna"][band])
    assert 0.7 < slow < 1.5 and mono > slow + 0.2, (slow, mono)
    peaks = json.loads((tmp_path / "peaks.json").read_text())
    assert peaks["pi_over_tau"] == pytest.approx(np.pi / 6)
    assert peaks["params"]["propensity"] == "mass_action" and peaks["params"]["A"] == 20.0
    assert len(peaks["omega1_groups"]) == 2 and peaks["events"] > 0
    assert all(w[0] < f < w[-1] for f in peaks["peaks"])
    # A smoke test of the peak: with 8 short runs the fundamental is found, not a harmonic
    # (1.4, 2.3), but its spread (single runs jump between harmonics) cannot tell the two
    # propensity conventions apart (0.454 against 0.471 at 200 seeds, docs/ssa.md): their rates are
    # tested in test_ssa_master_equation.py, the peak against the LNA's in
    # test_spectrum_approaches_linear_noise_as_omega_grows (slow).
    assert 0.3 < peaks["omega1"] < 0.7
    png = (tmp_path / "spectrum.png").read_bytes()
    assert png[:8] == b"\x89PNG\r\n\x1a\n" and len(png) > 10_000


@pytest.mark.parametrize("argv,needle", [
    (["--set", "tau=0"], "tau must be > 0"),
    (["--set", "A=-1"], "A must be >= 0"),
    (["--seeds", "0"], "seeds must be a positive integer"),
    (["--seeds", "6", "--groups", "4"], "--groups must be a positive divisor of --seeds 6"),
    (["--t1", "200", "--t-drop", "100"], "--segment must be shorter than the recorded span "
     "--t1 - --t-drop = 100, got 256.0"),
    (["--segment", "1e9"], "--segment must be shorter than the recorded span"),
    (["--t-drop", "900"], "--t-drop must be below --t1 800.0, got 900.0"),
    (["--seeds", "100000000"], "would need about"),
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


def _band_ratio(res, power, lo=0.2, hi=1.6):
    band = (res.omega > lo) & (res.omega < hi)
    return np.median(power[band] / res.power_lna[band])


@pytest.mark.slow
def test_spectrum_approaches_linear_noise_as_omega_grows():
    # The LNA describes the slow variable, total protein / g. Its noise, production and
    # degradation shot noise, scales as 1/Omega like the LNA; the promoter's telegraph noise
    # adds ~2 A Omega (1 - D0) / km1 (~6% at Omega = 8) and nonlinear corrections shrink with
    # Omega. The monomer X also carries fast dimerisation noise, aliased to a flat floor, so its
    # spectrum stays above the LNA at every Omega.
    from jaxtissue.spectrum import lone_cell_spectrum

    p = jt.preset("fig2b", omega=8.0)
    res = lone_cell_spectrum(p, jax.random.key(5), seeds=32, t1=400.0, t_drop=50.0,
                             segment=128.0, groups=4)
    assert 0.85 < _band_ratio(res, res.power_slow) < 1.2, _band_ratio(res, res.power_slow)
    assert _band_ratio(res, res.power) > 1.3
    assert abs(res.omega1 - res.lna_peak) < 3 * res.omega1_err + 0.03, (res.omega1, res.lna_peak)


def test_spectrum_command_resumes_from_its_checkpoint(tmp_path, monkeypatch, capsys):
    from jaxtissue.ssa import driver

    ck = tmp_path / "run.npz"
    argv = ["spectrum", "--seeds", "4", "--t1", "90", "--t-drop", "10", "--segment", "32",
            "--groups", "2", "--no-progress", "--checkpoint", str(ck)]
    assert main(argv + ["--out", str(tmp_path / "a")]) == 0 and ck.exists()

    def no_chunks(*args, **kwargs):
        raise AssertionError("the finished run was simulated again")

    monkeypatch.setattr(driver, "_chunk", no_chunks)
    assert main(argv + ["--out", str(tmp_path / "b")]) == 0
    for name in ("spectrum.csv", "peaks.json"):
        assert (tmp_path / "a" / name).read_text() == (tmp_path / "b" / name).read_text()
    capsys.readouterr()
    assert main(argv + ["--seed", "1", "--out", str(tmp_path / "c")]) == 2
    err = capsys.readouterr().err.strip()
    assert "belongs to another run" in err and "\n" not in err


def test_spectrum_title_names_the_system_size_apart_from_frequency(tmp_path, monkeypatch):
    from jaxtissue import plotting

    titles = []
    monkeypatch.setattr(plotting, "plot_spectrum",
                        lambda *a, title="", **kw: titles.append(title))
    assert main(["spectrum", "--seeds", "2", "--groups", "1", "--t1", "60", "--t-drop", "10",
                 "--segment", "32", "--set", "omega=2", "--out", str(tmp_path)]) == 0
    # omega is the frequency axis; the system size is Omega, said in words.
    assert "system size Omega = 2" in titles[0] and "omega =" not in titles[0]


def test_too_few_seeds_mark_no_peaks_and_say_so():
    # Lanes of a spectrum with one broad peak at 0.45 over a floor, each bin the true value
    # times an exponential (one periodogram segment each): 8 lanes cannot tell the peak from
    # their scatter, 256 resolve it (the groups' omega_1 within 10%, a significant peak there).
    from jaxtissue.spectrum import MIN_PEAK_SEEDS, spectrum_peaks

    w = np.arange(0, 121) * 2 * np.pi / 256          # the bins of a 256-unit segment
    true = 1 + 30 / (1 + ((w - 0.45) / 0.08) ** 2)
    rng = np.random.default_rng(3)
    few = spectrum_peaks(w, true * rng.exponential(size=(8, w.size)), 4)
    assert not few.resolved and few.peaks.size == 0 and "8 seeds" in few.note
    assert 8 < MIN_PEAK_SEEDS
    many = spectrum_peaks(w, true * rng.exponential(size=(256, w.size)), 4)
    assert many.resolved and many.note == "", many.note
    assert abs(many.omega1 - 0.45) < 0.03 and np.min(np.abs(many.peaks - 0.45)) < 0.03
    # Enough seeds but groups that disagree: flagged, not reported as a finding.
    flat = spectrum_peaks(w, rng.exponential(size=(64, w.size)), 4)
    assert not flat.resolved and "not resolved" in flat.note
