"""Runs you can trust: a ``jaxtissue run`` stopped by a real signal (SIGINT, SIGTERM) ends
within seconds with one line naming its checkpoint and the command that resumes it, and the
resumed run writes the uninterrupted run's files bit for bit, for every kinetics engine with
division on (cell slots and SSA queues grow on the way, the slow-scale tables are rebuilt).

Each test runs the command line in fresh interpreters: the reference run, the run stopped by
the signal, its resume (the printed command, run as printed) and a rerun from the finished
reference's checkpoint. The interpreters share one persistent compilation cache, so only the
first of them compiles.
"""

import os
import re
import shlex
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from jaxtissue.io import read_fields

ROOT = Path(__file__).resolve().parents[1]

# Division on (cells divide once per (2 S0 - S0) / growth_rate = 5.2 time units of their
# reference-area clock), on the smallest stripe that divides without breaking.
DIVISION = ["--set", "division=true", "--set", "division_trigger=reference",
            "--set", "growth_rate=0.5"]
ENGINES = {
    # The first chunk returns before the signal is acted on: the stop comes after frame 1.
    "deterministic": (["--kinetics", "deterministic", "--t1", "8"], signal.SIGTERM, "start"),
    "slow-scale": (["--set", "ssa=slow-scale", "--set", "volume=fixed", "--t1", "8"],
                   signal.SIGINT, "start"),
    # Long enough to be signalled while it runs after compilation: this one times the stop.
    "exact": (["--t1", "10", "--set", "omega=10"], signal.SIGINT, "running"),
}
STOP_SECONDS = 5.0


@pytest.fixture(scope="module")
def env(tmp_path_factory):
    cache = tmp_path_factory.mktemp("jax-cache")
    env = {k: v for k, v in os.environ.items() if k not in ("XLA_FLAGS", "JAXTISSUE_THREADS")}
    env.update(JAX_COMPILATION_CACHE_DIR=str(cache), JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS="0",
               PYTHONPATH=str(ROOT) + os.pathsep + env.get("PYTHONPATH", ""))
    return env


def _command(engine, out, ckpt):
    extra = ENGINES[engine][0]
    return ["run", "small", "--rows", "3", "--cols", "4", "--seed", "1", *DIVISION, *extra,
            "--checkpoint", str(ckpt), "--out", str(out)]


def _run(args, env):
    done = subprocess.run([sys.executable, "-m", "jaxtissue", *args], env=env, cwd=ROOT,
                          capture_output=True, text=True, timeout=600)
    assert done.returncode == 0, done.stderr[-3000:]
    return done


def _stop(args, env, sig, when):
    """Run ``jaxtissue ARGS``, send ``sig`` a second after its start line (``"start"``, while
    the first chunk compiles) or once it runs compiled (``"running"``); returns (exit code, stderr,
    seconds from the signal to the exit)."""
    p = subprocess.Popen([sys.executable, "-m", "jaxtissue", *args], env=env, cwd=ROOT,
                         stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    wanted = r"run: \d+ frames$" if when == "start" else r"run: .* s per frame after compilation"
    seen = []
    for line in p.stderr:
        seen.append(line)
        if re.match(wanted, line.strip()):
            break
    if when == "start":
        time.sleep(1.0)       # into the first chunk, which takes seconds to compile
    sent = time.monotonic()
    p.send_signal(sig)
    _, rest = p.communicate(timeout=600)
    return p.returncode, "".join(seen) + rest, time.monotonic() - sent


def _same_files(a: Path, b: Path):
    assert (a / "summary.csv").read_bytes() == (b / "summary.csv").read_bytes()
    fa, fb = read_fields(a / "fields.nc"), read_fields(b / "fields.nc")
    assert sorted(fa.data_vars) == sorted(fb.data_vars)
    np.testing.assert_array_equal(fa["time"].values, fb["time"].values)
    for name in fa.data_vars:
        np.testing.assert_array_equal(fa[name].values, fb[name].values, err_msg=name)


# The exact SSA runs by default (it also times the stop); the other two engines, a minute
# and a half each, with --runslow.
@pytest.mark.parametrize("engine", [e if e == "exact" else pytest.param(e, marks=pytest.mark.slow)
                                    for e in ENGINES])
def test_a_signalled_run_stops_at_once_and_resumes_to_the_uninterrupted_files(engine, env,
                                                                               tmp_path):
    _, sig, when = ENGINES[engine]
    ref = _command(engine, tmp_path / "ref", tmp_path / "ref.npz")
    _run(ref, env)
    fields = read_fields(tmp_path / "ref" / "fields.nc")
    assert int(fields["divisions"][-1]) > 0          # division happened in the run

    stopped = _command(engine, tmp_path / "cut", tmp_path / "cut.npz")
    code, err, took = _stop(stopped, env, sig, when)
    assert code == 128 + sig, err[-3000:]
    assert "Traceback" not in err
    last = err.strip().splitlines()[-1]
    m = re.fullmatch(rf"jaxtissue run: stopped by {sig.name} after (\d+) of (\d+) frames; "
                     r"checkpoint written to (\S+); resume with: jaxtissue (.*)", last)
    assert m, last
    assert 0 < int(m[1]) < int(m[2]) and Path(m[3]) == tmp_path / "cut.npz"
    assert Path(m[3]).is_file()
    assert not any((tmp_path / "cut").iterdir())     # nothing written that looks complete
    if when == "running":
        assert took < STOP_SECONDS, f"{took:.1f} s from {sig.name} to the exit"
    assert shlex.split(m[4]) == stopped

    _run(shlex.split(m[4]), env)
    _same_files(tmp_path / "cut", tmp_path / "ref")

    # A finished run's checkpoint gives the same files again, without running.
    _run(_command(engine, tmp_path / "again", tmp_path / "ref.npz"), env)
    _same_files(tmp_path / "again", tmp_path / "ref")


def test_a_checkpoint_of_another_structure_is_refused_naming_the_leaf(tmp_path):
    from jaxtissue import ParameterError
    from jaxtissue.io import load_checkpoint, save_checkpoint

    frame = {"t": np.zeros(()), "x": np.zeros(3)}
    path = save_checkpoint(tmp_path / "ck.npz", ([frame, frame], np.int64(4)), {"kind": "toy"})
    tree, meta = load_checkpoint(path, ([frame, frame], np.int64(0)))
    assert meta == {"kind": "toy"} and int(tree[1]) == 4
    # One more field in a frame (as the t = 0 frame of a stochastic run once had) is named.
    with pytest.raises(ParameterError, match=r"leaf 0 is \[0\]\[0\]\['t'\] in the file and "
                       r"\[0\]\[0\]\['lane_events'\] in this run \(5 and 7 leaves\)"):
        load_checkpoint(path, ([dict(frame, lane_events=np.zeros(3))] * 2, np.int64(0)))


@pytest.mark.parametrize("key", [0, np.uint32([0, 0])])
def test_run_coupled_asks_for_a_jax_random_key(key):
    import jaxtissue as jt
    from jaxtissue.coupled import Coupling, run_coupled
    from jaxtissue.tissue import stripe

    with pytest.raises(jt.ParameterError, match=r"key must be a jax.random key \(e.g. "
                       r"jax.random.key\(0\)\), got"):
        run_coupled(stripe(3, 4), jt.preset("fig3"), jt.TissueParams(), Coupling(), key, t1=2.0)
