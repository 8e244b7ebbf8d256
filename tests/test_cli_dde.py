"""``jaxtissue dde``: files, their contents against the diffrax reference, one-line errors."""

import json

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxtissue import cli, dde, kinetics, neighbours, params
from jaxtissue.errors import SolverError
from jaxtissue.io import read_csv


def test_lone_cell_matches_a_finer_solve(tmp_path):
    out = tmp_path / "lone"
    code = cli.main(["dde", "--preset", "fig2b", "--set", "A=40", "--t1", "12", "--dt", "0.01",
                     "--method", "rk4", "--save-dt", "0.5", "--x0", "2", "--out", str(out)])
    assert code == 0
    table = read_csv(out / "trajectory.csv")
    assert list(table) == ["t", "x"]
    np.testing.assert_allclose(table["t"], np.arange(0, 12.01, 0.5), atol=1e-12)
    # The solver itself is validated against diffrax in test_dde; here the wiring of the
    # parameters and history, against a float64 solve with a 4x finer step.
    p = params.preset("fig2b", A=40)
    with jax.enable_x64(True):
        ref = dde.solve(kinetics.cell_rhs, 2.0, 6.0, p, t1=12.0, dt=0.0025, ts=table["t"]).ys
    np.testing.assert_allclose(table["x"], ref, rtol=1e-5)
    assert (out / "trajectory.png").stat().st_size > 10_000
    run = json.loads((out / "run.json").read_text())
    assert run["params"]["A"] == 40 and run["params"]["prefactor"] == "derived"


def test_uniform_tissue_matches_one_coupled_cell(tmp_path):
    out = tmp_path / "tissue"
    code = cli.main(["dde", "--cells", "lattice", "--rows", "4", "--cols", "5", "--set",
                     "B_T=0.5", "--t1", "12", "--dt", "0.05", "--method", "rk4",
                     "--save-dt", "1", "--x0", "10", "--out", str(out)])
    assert code == 0
    table = read_csv(out / "trajectory.csv")
    assert list(table) == ["t", "x_mean", "x_std", "x_min", "x_max", "theta_mean"]
    # A uniform start stays uniform: the tissue is one cell with T and no net neighbour flux.
    assert np.max(table["x_std"]) < 1e-4 * np.max(table["x_mean"])
    one = neighbours.Neighbours(jnp.zeros((1, 1), jnp.int32), jnp.zeros((1, 1)))
    p = params.preset("fig3", B_T=0.5)
    with jax.enable_x64(True):
        x, theta = dde.solve(kinetics.tissue_rhs, (jnp.full(1, 10.0), jnp.zeros(1)), 6.0, (p, one),
                             t1=12.0, dt=0.0125, ts=table["t"]).ys
    np.testing.assert_allclose(table["x_mean"], x[:, 0], rtol=1e-5)
    np.testing.assert_allclose(table["theta_mean"], theta[:, 0], rtol=1e-5, atol=1e-4)


def test_checkpoint_is_resumed_by_a_rerun_and_refused_by_another(tmp_path, capsys):
    ck = tmp_path / "dde.npz"
    argv = ["dde", "--cells", "lattice", "--rows", "2", "--cols", "3", "--history", "random",
            "--t1", "12", "--dt", "0.1", "--checkpoint", str(ck)]
    assert cli.main(argv + ["--out", str(tmp_path / "a")]) == 0 and ck.exists()
    assert cli.main(argv + ["--out", str(tmp_path / "b")]) == 0
    assert ((tmp_path / "a" / "trajectory.csv").read_text()
            == (tmp_path / "b" / "trajectory.csv").read_text())
    capsys.readouterr()
    assert cli.main(argv + ["--seed", "3", "--out", str(tmp_path / "c")]) == 2
    assert "belongs to another run" in capsys.readouterr().err


def test_random_history_start(tmp_path):
    out = tmp_path / "random"
    assert cli.main(["dde", "--cells", "lattice", "--rows", "2", "--cols", "3", "--history",
                     "random", "--seed", "7", "--x0", "10", "--t1", "6", "--dt", "0.1",
                     "--out", str(out)]) == 0
    table = read_csv(out / "trajectory.csv")
    x0 = 10 * (1 + 0.5 * np.sin(np.random.default_rng(7).uniform(0, 2 * np.pi, 6)))
    np.testing.assert_allclose([table["x_mean"][0], table["x_min"][0], table["x_max"][0]],
                               [x0.mean(), x0.min(), x0.max()], rtol=1e-5)


@pytest.mark.parametrize("argv,message", [
    (["--dt", "0.007"], "tau/dt must be a positive integer"),
    (["--set", "tau=-1"], "tau must be > 0, got -1"),
    (["--save-dt", "0.013"], "--save-dt must be a multiple of --dt"),
    (["--t1", "0"], "t1 must be > 0"),
    (["--x0", "-1"], "x0 must be a finite number >= 0"),
    (["--set", "bogus=1"], "unknown parameter 'bogus'"),
])
def test_bad_values_give_one_line_errors(tmp_path, capsys, argv, message):
    assert cli.main(["dde", "--t1", "1.2", "--out", str(tmp_path)] + argv) == 2
    err = capsys.readouterr().err.strip()
    assert message in err and len(err.splitlines()) == 1 and err.startswith("jaxtissue dde:")


def test_help_documents_every_option(capsys):
    with pytest.raises(SystemExit):
        cli.main(["dde", "--help"])
    text = capsys.readouterr().out
    for option in ("--set", "--preset", "--cells", "--rows", "--cols", "--t1", "--dt",
                   "--method", "--history", "--x0", "--seed", "--save-dt", "--progress", "--out"):
        assert option in text


@pytest.mark.parametrize("argv,message", [
    # float32: 60 + 1e-7 rounds to 60, and the run would stall (x stuck at 32).
    (["--dt", "1e-7"], "is below the rounding of t = 60.0 in float32 (t + dt == t); use --x64"),
    # Euler's first step from x = 1 jumps to 270 (the true peak is ~62).
    (["--dt", "1"], "the first euler step changes the state by 270, more than its scale 16.1"),
    # x* ~ 2e10: deviations relax at dt*B/g ~ 1e-12 per step, far below float32's rounding.
    (["--set", "A=1e30"], "below the float32 rounding 1.19e-07, so it cannot relax"),
    # -B/g at x* = 16.1 is -0.36: Euler is stable on it for dt <= 2 g / B = 5.56.
    (["--dt", "6"], "exceeds the linear stability bound of euler at the steady state, dt <= 5.56"),
])
def test_steps_that_cannot_be_right_are_refused(tmp_path, capsys, argv, message):
    assert cli.main(["dde", "--out", str(tmp_path)] + argv) == 2
    err = capsys.readouterr().err.strip()
    assert message in err and len(err.splitlines()) == 1
    assert not (tmp_path / "trajectory.csv").exists()


def test_euler_stability_bound_against_the_closed_form():
    p = params.preset("fig3")
    x = float(kinetics.steady_state(p, lone=True).x)
    g = 1 + 4 * float(p.c) * x
    # Euler on y' = -(B/g) y: |1 - dt B/g| <= 1 up to dt = 2 g / B.
    assert params.stable_step_bound([-float(p.B) / g], "euler") == pytest.approx(2 * g / p.B,
                                                                                 rel=1e-9)
    # RK4's real stability interval ends at -2.7853 (Hairer-Wanner, Solving ODEs II, IV.2).
    assert params.stable_step_bound([-1.0], "rk4") == pytest.approx(2.785293563, rel=1e-8)


def test_x64_runs_in_float64_and_records_it(tmp_path):
    out = tmp_path / "x64"
    assert cli.main(["dde", "--x64", "--method", "rk4", "--t1", "12", "--dt", "0.01",
                     "--save-dt", "1", "--out", str(out)]) == 0
    # The precision is restored for the caller.
    assert not jax.config.read("jax_enable_x64")
    run = json.loads((out / "run.json").read_text())
    assert run["provenance"]["precision"] == "float64" and run["x64"] is True
    table = read_csv(out / "trajectory.csv")
    p = params.preset("fig3")
    with jax.enable_x64(True):
        ref = dde.solve(kinetics.cell_rhs, 1.0, 6.0, p, t1=12.0, dt=0.01, ts=table["t"]).ys
    # The same steps in float64 agree to rounding; float32 rounding alone gives ~1e-6.
    np.testing.assert_allclose(table["x"], ref, rtol=1e-12)


def blow_up(t, y, yd, a):
    return y ** 2 * jnp.array([0.0, 1.0])


def euler_blow_up_time(dt=0.01):
    """The first step at which Euler on y' = y^2 from y = 1 (infinite at t = 1) overflows
    float32, by the same recursion in numpy."""
    y, n = np.float32(1.0), 0
    with np.errstate(over="ignore"):
        while np.isfinite(y):
            y, n = np.float32(y + np.float32(dt) * y * y), n + 1
    return n * dt


def test_a_blow_up_stops_with_the_time_and_cell():
    t_bad = euler_blow_up_time()
    assert 1.0 < t_bad < 1.5
    for solve in (dde.solve, dde.solve_chunked):
        with pytest.raises(SolverError, match=rf"non-finite \(NaN or infinite\) at t = "
                           rf"{t_bad:.6g} in cell 1;") as err:
            solve(blow_up, jnp.ones(2), 1.0, t1=8.0, dt=0.01, method="euler")
        assert err.value.t == pytest.approx(t_bad) and err.value.cell == 1


def test_a_blow_up_is_a_value_with_throw_false():
    t_bad = euler_blow_up_time()
    ts = np.arange(0.0, 8.01, 0.5)
    one = dde.solve(blow_up, jnp.ones(2), 1.0, t1=8.0, dt=0.01, method="euler", ts=ts, throw=False)
    chunked = dde.solve_chunked(blow_up, jnp.ones(2), 1.0, t1=8.0, dt=0.01, method="euler", ts=ts,
                                throw=False, chunk=200, progress=False)
    # The chunked run stopped after its failing chunk (steps 0..199, saves before t = 2):
    # no step beyond it, and the saves it did not reach are NaN.
    reached = ts < 2.0
    for sol, saved in ((one, ts >= 0), (chunked, reached)):
        assert int(sol.status.code) == dde.NONFINITE and int(sol.status.cell) == 1
        assert float(sol.status.t) == pytest.approx(t_bad)
        ys = np.asarray(sol.ys)[saved]
        np.testing.assert_array_equal(ys[:, 0], 1.0)                  # cell 0 stays finite
        assert np.all(np.isfinite(ys[ts[saved] < t_bad, 1])) and not np.isfinite(ys[-1, 1])
    assert int(chunked.state.n) == 200 and int(one.state.n) == 800
    assert np.all(np.isnan(np.asarray(chunked.ys)[~reached]))
    np.testing.assert_array_equal(np.asarray(chunked.ys)[reached], np.asarray(one.ys)[reached])
    # Under jit the status is computed inside (throw=False), and a clean run reports success.
    status = jax.jit(lambda: dde.solve(blow_up, jnp.ones(2), 1.0, t1=8.0, dt=0.01, method="euler",
                                       throw=False).status)()
    assert int(status.code) == dde.NONFINITE and float(status.t) == pytest.approx(t_bad)
    fine = dde.solve(blow_up, jnp.ones(2), 1.0, t1=0.5, dt=0.01, method="euler")
    assert int(fine.status.code) == dde.SUCCESS and int(fine.status.cell) == -1


def test_the_command_names_the_time_of_a_blow_up(tmp_path, capsys, monkeypatch):
    # The up-front checks refuse what they can foresee; a field that blows up later (here
    # made to at t = 5) is stopped by the solver's status, as one line with exit code 2.
    rhs = kinetics.cell_rhs

    def late_blow_up(t, x, x_delayed, p):
        if t is None:                                   # the steady-state analysis
            return rhs(t, x, x_delayed, p)
        return rhs(t, x, x_delayed, p) + jnp.where(t >= 4.999, jnp.inf, 0.0)

    monkeypatch.setattr(kinetics, "cell_rhs", late_blow_up)
    assert cli.main(["dde", "--t1", "12", "--out", str(tmp_path)]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1
    assert err.startswith("jaxtissue dde: error: the solution became non-finite")
    assert "at t = 5.005 in cell 0" in err
    assert not (tmp_path / "trajectory.csv").exists()
