"""``jaxtissue run`` and ``jaxtissue draw``: the files of a coupled run, redrawn from fields.nc
alone, and one-line errors for bad input before any work."""

import json
from pathlib import Path

import numpy as np
import pytest

from jaxtissue.cli import main
from jaxtissue.io import read_csv, read_fields


@pytest.fixture(scope="module")
def demo(tmp_path_factory):
    out = tmp_path_factory.mktemp("demo")
    code = main(["run", "small", "--rows", "4", "--cols", "6", "--t1", "12", "--seed", "3",
                 "--out", str(out)])
    assert code == 0
    return out


def test_run_writes_every_file_and_they_agree(demo):
    for name in ("fields.nc", "summary.csv", "run.json", "frames.png", "tissue.gif", "order.png",
                 "phase_distribution.png"):
        assert (demo / name).stat().st_size > 0, name
    ds = read_fields(demo / "fields.nc")
    summary = read_csv(demo / "summary.csv")
    record = json.loads((demo / "run.json").read_text())
    assert list(summary) == ["t", "cells", "x_mean", "x_std", "R1", "R2", "T_total", "T_drift",
                             "t1_events", "divisions", "non_hexagonal"]
    np.testing.assert_allclose(summary["t"], np.arange(13.0))
    sides, alive = ds["sides"].values, ds["alive"].values.astype(bool)
    np.testing.assert_allclose(summary["non_hexagonal"],
                               ((sides != 6) & alive).sum(1) / alive.sum(1))
    np.testing.assert_allclose(ds["time"], summary["t"])
    # The summary is the file's fields reduced: x = X / omega, T_total the sum of T.
    x = np.asarray(ds["X"]) / record["parameters"]["omega"]
    np.testing.assert_allclose(np.nanmean(x, axis=1), summary["x_mean"], rtol=1e-6)
    np.testing.assert_allclose(np.nansum(ds["T"], axis=1), summary["T_total"])
    assert int(ds["alive"][0].sum()) == 24 == summary["cells"][0]
    assert record["seed"] == 3 and record["events"] == int(ds["events"].sum()) > 0
    assert record["stability"]["verdict"] in ("uniform state stable", "uniform state unstable")
    assert record["provenance"]["jaxtissue"] and ds.attrs["kinetic.propensity"] == "mass_action"
    assert ds.attrs["coupling.transport"] == "conservative"
    # The order parameters state their null, and a run too short for a stationary window
    # says so instead of giving numbers.
    order = record["order"]
    assert order["null"] == pytest.approx(np.sqrt(np.pi / (4 * 24)))
    if not order["defined"]:
        assert order["reason"] and np.all(np.isnan(summary["R1"]))


def test_draw_redraws_a_frame_from_the_file_alone(demo, tmp_path):
    png = tmp_path / "again.png"
    assert main(["draw", str(demo / "fields.nc"), "--t", "0", "12", "--out", str(png)]) == 0
    assert png.stat().st_size > 0
    assert main(["draw", str(demo / "fields.nc"), "--t", "99", "--out", str(png)]) == 2


def test_list_names_every_scenario_with_its_parameters(capsys):
    assert main(["run", "--list"]) == 0
    text = capsys.readouterr().out
    for name in ("fig3a", "fig3b", "fig4", "fig5", "demo", "small"):
        assert f"{name}:" in text
    assert "A=500 " in text and "N=8 " in text


@pytest.mark.parametrize("argv, words", [
    (["run", "nosuch"], "unknown scenario 'nosuch'"),
    (["run", "demo", "--set", "A=-1"], "A"),
    (["run", "demo", "--set", "wobble=1"], "unknown parameter 'wobble'"),
    (["run", "demo", "--frames", "0"], "--frames"),
    (["run", "demo", "--t1", "-5"], "--t1"),
    (["run", "fig4"], "would need about"),
])
def test_bad_input_is_one_line_error_before_any_work(argv, words, capsys, tmp_path):
    code = main(argv + ["--out", str(tmp_path / "out")])
    err = capsys.readouterr().err
    assert code == 2 and words in err and err.count("\n") == 1, err


def test_a_file_where_the_output_folder_should_be_is_refused(tmp_path, capsys):
    target = tmp_path / "file"
    target.write_text("")
    assert main(["run", "demo", "--t1", "1", "--out", str(target)]) == 2
    assert "is a file" in capsys.readouterr().err


def test_an_oversized_run_is_refused_before_any_work(tmp_path, capsys):
    code = main(["run", "fig3a", "--rows", "100000", "--cols", "100000", "--out",
                 str(tmp_path / "out")])
    err = capsys.readouterr().err
    assert code == 2 and "would need about" in err and "of memory" in err, err


def test_the_slow_scale_ssa_is_a_scenario_option(tmp_path):
    from jaxtissue.cost import event_rate
    from jaxtissue.workflows.scenarios import setup

    s = setup("fig3b", overrides={"ssa": "slow-scale"})
    assert s.coupling.slow_scale
    # Only the slow reactions count: degradation, production (twice), T production and
    # conversion, ~2e3 per cell and time unit at x* = 90.7 against ~3e6 for the exact SSA.
    slow, exact = event_rate(s.kinetic, True), event_rate(s.kinetic)
    assert 1e3 < slow < 1e4 and exact > 300 * slow


def test_draw_refuses_a_folder_as_its_image(demo, tmp_path, capsys):
    assert main(["draw", str(demo / "fields.nc"), "--t", "0", "--out", str(tmp_path)]) == 2
    assert "is a folder" in capsys.readouterr().err


def test_help_names_every_scenario_that_list_shows(capsys):
    from jaxtissue.commands import run as run_command
    from jaxtissue.workflows.scenarios import SCENARIOS

    assert main(["run", "--list"]) == 0
    listed = [line.split(":")[0] for line in capsys.readouterr().out.splitlines()
              if line and not line.startswith(" ")]
    assert listed == list(SCENARIOS)
    assert all(name in run_command.HELP for name in listed)


def test_a_random_force_that_tears_the_tissue_is_refused(capsys, tmp_path):
    # 1e9 x dt = 5e7 edge lengths per step; at most 0.25 of an edge is accepted.
    code = main(["tissue", "--t1", "1", "--set", "noise=1e9", "--out", str(tmp_path / "t")])
    err = capsys.readouterr().err
    assert code == 2 and "noise=1e9" in err.replace("1000000000.0", "1e9") and \
        err.count("\n") == 1, err


def test_a_decaying_uniform_tissue_has_no_order_parameters(tmp_path, capsys):
    # Below Hopf and without T every cell relaxes to the same steady state: a common
    # transient, not synchrony (the phases of the whole run once gave R2 = 0.945 here).
    code = main(["run", "fig3a", "--set", "A=20", "--set", "A_T=0", "--set", "N=0", "--rows",
                 "6", "--cols", "10", "--t1", "20", "--out", str(tmp_path / "r")])
    out = capsys.readouterr().out
    assert code == 0 and "R1, R2 not defined" in out, out
    order = json.loads((tmp_path / "r" / "run.json").read_text())["order"]
    assert not order["defined"] and np.isnan(order["R1"]) and np.isnan(order["R2"])
    assert order["null"] == pytest.approx(np.sqrt(np.pi / 240))
    summary = read_csv(tmp_path / "r" / "summary.csv")
    assert np.all(np.isnan(summary["R1"])) and np.all(np.isnan(summary["R2"]))


def check_main_job(folder) -> None:
    """The phenomenon the main job shows (``jaxtissue run demo``; CI checks its results/ with
    this too). The stability of the synchronous orbit says: repress decays at every mode
    (slowest -1.3e-2 per time unit on 6 x 10), convert grows at every mode (+1.9e-3). From
    random phases R1 (null 0.114 +- 0.060 on 60 cells) must rise above 0.8 with repress and
    stay within 3 null sd of the null with convert, the demo's control (false alarm of the
    latter < 3e-3 per frame)."""
    folder = Path(folder)
    rec = json.loads((folder / "run.json").read_text())
    rep = read_csv(folder / "summary.csv")
    r1, ctl = np.asarray(rep["R1"]), np.asarray(rep["control_R1"])
    t = np.asarray(rep["t"])
    inner = np.isfinite(r1) & np.isfinite(ctl)
    early, late = inner & (t < 0.2 * t[-1]), inner & (t > 0.8 * t[-1])
    null, sd = rec["order"]["null"], rec["order"]["null_sd"]
    assert rec["control"]["scenario"] == "sync-convert" and early.any() and late.any()
    assert r1[early].mean() < null + 3 * sd, r1[early].mean()
    assert r1[late].mean() > 0.8, r1[late].mean()
    assert np.all(np.abs(ctl[inner] - null) < 3 * sd), np.abs(ctl[inner] - null).max()


@pytest.mark.slow
def test_the_main_job_synchronises_with_the_repressive_signal_and_its_control_does_not(tmp_path):
    from jaxtissue.workflows.scenarios import run_scenario

    run_scenario("demo", tmp_path / "demo", progress=False)
    check_main_job(tmp_path / "demo")
