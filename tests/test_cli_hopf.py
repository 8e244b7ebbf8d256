"""The ``jaxtissue hopf`` command: files, contents against the closed form, errors."""

import jax
import numpy as np
import pytest

import jaxtissue as jt
from jaxtissue import bifurcation as bf
from jaxtissue.cli import main
from jaxtissue.io import read_csv


def test_hopf_command_writes_curve_and_plot(tmp_path):
    # tau = 3 instead of 6: the curve in (tau A, tau B) is the same, omega doubles.
    code = main(["hopf", "--set", "eps=0.1", "--set", "delta=0.2", "--set", "tau=3",
                 "--prefactor", "paper",
                 "--tau-b", "5", "80", "--out", str(tmp_path)])
    assert code == 0
    table = read_csv(tmp_path / "hopf_curve.csv")
    assert list(table) == ["prefactor", "tau_A", "tau_B", "omega"]
    assert set(table["prefactor"]) == {"paper"}
    p = jt.preset("fig2a").replace(eps=0.1, delta=0.2, tau=3.0, prefactor="paper")
    ta, tb, om = table["tau_A"], table["tau_B"], table["omega"]
    # x* from the cubic B x (1 + K x^2) = A, then the closed form of the neutral curve.
    roots = [np.roots([p.K, 0, 1, -a / b]) for a, b in zip(ta, tb)]
    x = np.array([r[np.argmin(np.abs(r.imag))].real for r in roots])
    with jax.enable_x64(True):
        want = [np.asarray(v) for v in bf.lone_cell_neutral_curve(p, x)]
    for got, w in zip((ta, tb, om), want):
        np.testing.assert_allclose(got, w, rtol=1e-8)
    # One row per point, the whole U from the tau*B bound (left arm) to the tau*A bound.
    np.testing.assert_allclose([tb[0], ta[-1]], [80.0, 1e5], rtol=1e-10)
    assert tb.min() < 13.0 and np.all(np.diff(x) > 0)
    png = (tmp_path / "hopf.png").read_bytes()
    assert png[:8] == b"\x89PNG\r\n\x1a\n" and len(png) > 10_000


@pytest.mark.parametrize("argv,needle", [
    (["--set", "eps=-1"], "eps"),
    (["--set", "tau=0"], "tau"),
    (["--set", "bogus=1"], "bogus"),
    (["--tau-a", "1e4", "10"], "--tau-a must be MIN MAX with 0 < MIN < MAX, got 10000 10"),
])
def test_hopf_command_bad_values(tmp_path, capsys, argv, needle):
    assert main(["hopf", *argv, "--out", str(tmp_path)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("jaxtissue hopf: error:") and needle in err[0]


def test_hopf_preset_option_is_recorded(tmp_path):
    # fig2b has the same eps and delta as fig2a: the same curve (a different A, B is no matter).
    assert main(["hopf", "--preset", "fig2b", "--prefactor", "paper", "--tau-b", "5", "80",
                 "--out", str(tmp_path / "b")]) == 0
    assert main(["hopf", "--prefactor", "paper", "--tau-b", "5", "80",
                 "--out", str(tmp_path / "a")]) == 0
    import json
    assert json.loads((tmp_path / "b" / "run.json").read_text())["preset"] == "fig2b"
    assert ((tmp_path / "a" / "hopf_curve.csv").read_text()
            == (tmp_path / "b" / "hopf_curve.csv").read_text())


def test_hopf_figure_says_which_square_oscillates(tmp_path, monkeypatch):
    from jaxtissue import plotting

    texts = []
    real_save = plotting.save_figure

    def keep_texts(fig, path, **kw):
        texts.extend(t.get_text() for ax in fig.axes for t in ax.texts)
        return real_save(fig, path, **kw)

    monkeypatch.setattr(plotting, "save_figure", keep_texts)
    plotting.plot_hopf_curve({"derived": (np.array([10.0, 1e5]), np.array([5.0, 5.0]))},
                             tmp_path / "h.png")
    assert "oscillatory (3000, 30)" in texts and "stable (120, 30)" in texts
