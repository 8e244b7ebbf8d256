"""Checkpointed SSA runs: an interrupted run resumes to exactly the uninterrupted result."""

import jax
import numpy as np
import pytest

import jaxtissue as jt
from jaxtissue.io import load_checkpoint
from jaxtissue.results import Status
from jaxtissue.ssa import driver

TIMES = np.linspace(0.5, 12.0, 24)          # 8 chunks of 3 grid times


def _network():
    return jt.ssa.Network(("X",), [jt.ssa.Reaction("birth", {}, {"X": 1}, 6.0, delay=1.0),
                               jt.ssa.Reaction("death", {"X": 1}, {}, 1.0)])


def _start(seed=3):
    # Capacity 2 is far below the ~6 pending births, so the run grows its queues on the way.
    return jt.ssa.init_state(_network(), [0], jax.random.key(seed), lanes=4, capacity=2)


def _same(a, b):
    np.testing.assert_array_equal(a.counts, b.counts)
    np.testing.assert_array_equal(a.events, b.events)
    for x, y in zip(jax.tree_util.tree_leaves(a.state), jax.tree_util.tree_leaves(b.state)):
        np.testing.assert_array_equal(np.asarray(x), np.asarray(y))


def _interrupt_after(monkeypatch, calls):
    """Make the chunk function fail on its ``calls``-th call (as a killed run would stop)."""
    real, seen = driver._chunk, []

    def chunk(*args, **kwargs):
        seen.append(1)
        if len(seen) == calls:
            raise KeyboardInterrupt
        return real(*args, **kwargs)

    monkeypatch.setattr(driver, "_chunk", chunk)
    return real


def test_interrupted_run_resumes_to_the_uninterrupted_result(tmp_path, monkeypatch):
    net, path = _network(), tmp_path / "run.npz"
    ref = jt.ssa.simulate(net, _start(), ts=TIMES, chunk=3)
    assert ref.state.capacity > 2 and ref.events.sum() > 200      # the queues grew
    real = _interrupt_after(monkeypatch, 6)
    with pytest.raises(KeyboardInterrupt):
        jt.ssa.simulate(net, _start(), ts=TIMES, chunk=3, checkpoint=path, checkpoint_every=0)
    monkeypatch.setattr(driver, "_chunk", real)
    _, meta = load_checkpoint(path, (_start(), np.zeros((0, 4, 1), np.int32),
                                     np.zeros(4, np.int64), Status.success()))
    assert 0 < meta["chunks_done"] < meta["chunks"] == 8
    _same(jt.ssa.simulate(net, _start(), ts=TIMES, chunk=3, checkpoint=path), ref)


def test_finished_checkpoint_is_read_back_without_running(tmp_path, monkeypatch):
    net, path = _network(), tmp_path / "run.npz"
    first = jt.ssa.simulate(net, _start(), ts=TIMES, chunk=3, checkpoint=path)
    _interrupt_after(monkeypatch, 1)            # any chunk call would now fail
    _same(jt.ssa.simulate(net, _start(), ts=TIMES, chunk=3, checkpoint=path), first)


@pytest.mark.parametrize("change", ["seed", "grid", "chunk", "rate"])
def test_checkpoint_of_another_run_is_refused(tmp_path, change):
    net, path = _network(), tmp_path / "run.npz"
    jt.ssa.simulate(net, _start(), ts=TIMES, chunk=3, checkpoint=path)
    state, times, chunk = _start(), TIMES, 3
    if change == "seed":
        state = _start(seed=4)
    elif change == "grid":
        times = TIMES * 1.5
    elif change == "chunk":
        chunk = 4
    else:
        net = jt.ssa.Network(("X",), [jt.ssa.Reaction("birth", {}, {"X": 1}, 6.5, delay=1.0),
                                  jt.ssa.Reaction("death", {"X": 1}, {}, 1.0)])
    with pytest.raises(jt.ParameterError, match="belongs to another run"):
        jt.ssa.simulate(net, state, ts=times, chunk=chunk, checkpoint=path)


def test_unreadable_checkpoint_and_bad_interval_are_errors(tmp_path):
    path = tmp_path / "run.npz"
    path.write_bytes(b"not a checkpoint")
    with pytest.raises(jt.ParameterError, match="not a readable jaxtissue checkpoint"):
        jt.ssa.simulate(_network(), _start(), ts=TIMES, chunk=3, checkpoint=path)
    with pytest.raises(jt.ParameterError, match="checkpoint_every must be >= 0"):
        jt.ssa.simulate(_network(), _start(), ts=TIMES, checkpoint=tmp_path / "b.npz",
                    checkpoint_every=-1)


FINGERPRINT_SCRIPT = """
import jax, numpy as np, jaxtissue as jt
from jaxtissue.io import fingerprint
net = jt.ssa.Network(("X",), [jt.ssa.Reaction("birth", {}, {"X": 1}, 6.0, delay=1.0),
                          jt.ssa.Reaction("death", {"X": 1}, {}, 1.0,
                                      propensity=lambda x, k: k * x["X"])])
state = jt.ssa.init_state(net, [0], jax.random.key(3), lanes=4, capacity=2)
print(fingerprint(net, state, np.linspace(0.5, 12.0, 24), 3, jt.preset("fig4"), jax.random.key(1)))
"""


def test_run_fingerprint_is_the_same_in_another_process():
    # A checkpoint is resumed by a later process: nothing in the fingerprint may depend on
    # memory addresses (user functions count by name) or on the process.
    import subprocess
    import sys

    def run():
        out = subprocess.run([sys.executable, "-c", FINGERPRINT_SCRIPT], capture_output=True,
                             text=True, check=True)
        return out.stdout.strip()

    first = run()
    assert len(first) == 16 and run() == first
    local = {}
    # The same script in this process, as its own __main__ module (user functions count by
    # module and name).
    exec(FINGERPRINT_SCRIPT.replace("\nprint(", "\nlocal['fp'] = ("),
         {"local": local, "__name__": "__main__"})
    assert local["fp"] == first
