"""What a user meets on a first tour of the command line: the cost of a run before it starts,
refusals before any compilation, one-line errors instead of tracebacks, no hangs, no noise."""

import io as stdio
import os
import subprocess
import sys
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxtissue import cost, ssa
from jaxtissue.cli import main
from jaxtissue.devices import _forward
from jaxtissue.driver import progress

ROOT = Path(__file__).resolve().parents[1]


def _one_line_error(capsys, code, *words):
    err = capsys.readouterr().err
    assert code == 2 and err.count("\n") == 1 and "Traceback" not in err, err
    for word in words:
        assert word in err, err
    return err


def test_a_fig4_sized_run_is_refused_quickly_with_its_estimate(tmp_path, capsys):
    clock = time.monotonic()
    code = main(["run", "fig4", "--rows", "6", "--cols", "10", "--t1", "30",
                 "--out", str(tmp_path / "out")])
    err = _one_line_error(capsys, code, "SSA events", "measured on this machine",
                          "--max-hours", "ssa=slow-scale")
    assert time.monotonic() - clock < 60, err
    hours = float(err.split(" h at ")[0].rsplit("about ", 1)[1])
    assert 1 < hours < 100, err


def test_the_ssa_rate_predicts_a_measured_run_within_a_factor_three():
    """The calibration (a few short calls) against a run of the same engine 20 times longer."""
    from jaxtissue import preset
    from jaxtissue.kinetics import lna_params, steady_state

    k = preset("fig4", N=2, A_T=5.0, alpha=0.5, B_T=1.0)
    net = ssa.autorepressor(k, with_T=True)
    p = lna_params(k)
    x, theta = (float(v) for v in steady_state(p))
    counts = ssa.autorepressor_counts(k, X=round(x), XD=round(float(p.delta) * x**2),
                                      T=round(theta))
    lanes, window = 32, 0.02
    rate = cost.ssa_rate(net, counts, lanes, window, capacity=256)
    state = ssa.init_state(net, np.tile(counts, (lanes, 1)), jax.random.key(1), capacity=256)
    advance = jax.jit(ssa.advance)
    state = advance(net, state, jnp.full(lanes, window))       # compiles
    before = np.asarray(state.events).astype(np.int64).sum()
    clock = time.perf_counter()
    for i in range(2, 22):
        state = advance(net, state, jnp.full(lanes, i * window))
    events = np.asarray(state.events).astype(np.int64).sum() - before
    took = time.perf_counter() - clock
    assert not bool(np.asarray(state.overflow).any())
    predicted = cost.Cost(float(events), "SSA events", rate).seconds
    assert took / 3 < predicted < 3 * took, (predicted, took)


def test_a_cost_above_the_limit_names_the_fix_and_below_it_is_announced(capsys):
    big = cost.Cost(3.6e9, "SSA events", 1e5)               # 10 h
    with pytest.raises(Exception, match=r"about 10.0 h .* max_hours=H"):
        cost.check_cost("this run", big, None, "use fewer cells")
    cost.check_cost("this run", big, 11, "use fewer cells")
    assert "this run: expects 3.6e+09 SSA events, about 10.0 h" in capsys.readouterr().err


def test_progress_without_a_terminal_says_elapsed_to_go_and_rate(capsys, monkeypatch):
    monkeypatch.setattr("jaxtissue.driver.LOG_SECONDS", 0.0)
    for _ in progress(range(5), total=5, desc="run"):
        time.sleep(0.01)
    lines = capsys.readouterr().err.strip().splitlines()
    assert lines[0] == "run: 5 chunks"
    last = lines[-1]
    assert last.startswith("run: 5/5 chunks,") and "elapsed" in last and "to go" in last \
        and "chunks/s" in last, lines


def test_a_tiny_delay_is_refused_before_any_compilation(tmp_path, capsys):
    """A delay shorter than the kinetic step of the deterministic tissue."""
    clock = time.monotonic()
    code = main(["run", "fig3a", "--set", "tau=0.0001", "--out", str(tmp_path / "out")])
    _one_line_error(capsys, code, "tau")
    assert time.monotonic() - clock < 20


def test_a_corrupt_checkpoint_is_refused_before_any_compilation(tmp_path, capsys):
    bad = tmp_path / "run.npz"
    bad.write_bytes(b"not a checkpoint at all")
    clock = time.monotonic()
    code = main(["run", "demo", "--checkpoint", str(bad), "--out", str(tmp_path / "out")])
    _one_line_error(capsys, code, str(bad), "not a readable jaxtissue checkpoint")
    assert time.monotonic() - clock < 5


def _fields_file(tmp_path) -> Path:
    import xarray as xr

    from jaxtissue.io import write_netcdf

    ds = xr.Dataset({"x": (("time", "cell"), np.ones((3, 4)))},
                    coords={"time": np.arange(3.0)})
    return write_netcdf(tmp_path / "fields.nc", ds)


@pytest.mark.parametrize("damage", ["garbage", "truncated"])
def test_drawing_a_damaged_fields_file_is_a_one_line_error(tmp_path, capsys, damage):
    path = _fields_file(tmp_path)
    data = path.read_bytes()
    path.write_bytes(b"garbage" * 100 if damage == "garbage" else data[: len(data) // 2])
    code = main(["draw", str(path), "--t", "1", "--out", str(tmp_path / "d.png")])
    _one_line_error(capsys, code, str(path), "not a readable fields file")


def test_a_bad_thread_setting_is_a_one_line_error_not_an_import_traceback():
    env = {**os.environ, "JAXTISSUE_THREADS": "abc"}
    env.pop("XLA_FLAGS", None)
    done = subprocess.run([sys.executable, "-m", "jaxtissue", "run", "--list"], env=env,
                          cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert done.returncode == 2 and "Traceback" not in done.stderr, done.stderr
    assert done.stderr.count("\n") == 1 and "JAXTISSUE_THREADS" in done.stderr \
        and "'abc'" in done.stderr, done.stderr


def test_a_transport_step_past_its_bound_is_refused_before_the_run(tmp_path, capsys):
    clock = time.monotonic()
    code = main(["run", "small", "--set", "alpha=1e6", "--out", str(tmp_path / "out")])
    _one_line_error(capsys, code, "alpha=1e+06", "dt=0.05", "<= 1", "use alpha <= 3.33")
    assert time.monotonic() - clock < 30


def test_more_processes_than_cores_are_refused(tmp_path, capsys):
    from jaxtissue import config

    n = len(config.allowed_cores())
    code = main(["spectrum", "--processes", str(n + 1), "--seeds", "4",
                 "--out", str(tmp_path / "out")])
    _one_line_error(capsys, code, f"--processes {n + 1}", f"the {n} core(s)")


def test_gloos_connection_report_does_not_reach_the_user():
    source = stdio.StringIO("[Gloo] Rank 0 is connected to 1 peer ranks. Expected number of "
                            "connected peer ranks is : 1\nomega_1 = 0.5\n")
    sink = stdio.StringIO()
    _forward(source, sink)
    assert sink.getvalue() == "omega_1 = 0.5\n"
