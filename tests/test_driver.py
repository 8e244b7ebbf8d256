"""The host side of chunked runs: progress, the chunk loop, and one compilation per driver."""

import importlib
import re

import jax
import numpy as np
import pytest

import jaxtissue as jt
from jaxtissue import dde, kinetics
from jaxtissue.driver import Checkpoint, Overflow, progress, run_chunks
from jaxtissue.errors import CapacityError


def test_progress_without_a_terminal_prints_a_start_line_and_the_expected_time(capsys):
    assert list(progress(range(5), total=5, desc="job")) == list(range(5))
    lines = capsys.readouterr().err.splitlines()
    assert lines[0] == "job: 5 chunks"
    assert re.fullmatch(r"job: [0-9.]+ s per chunk after compilation; about \d+ s to go",
                        lines[1]) and len(lines) == 3
    assert lines[2].startswith("job: 5/5 chunks, ") and "chunks/s" in lines[2]


def test_progress_is_silent_when_switched_off_or_short(capsys):
    assert list(progress(range(5), total=5, enabled=False)) == list(range(5))
    assert list(progress(range(2), total=2)) == [0, 1]
    assert capsys.readouterr().err == ""


# --- the chunk loop itself ---

def _counter_chunks():
    """A toy engine: the state counts up by one per chunk into a buffer of ``state[1]`` slots,
    and reports the buffer full once the count exceeds it."""
    def advance(state, c):
        return (state[0] + 1, state[1]), c

    def overflow(new, out):
        return Overflow("slots", new[0], f"chunk {out}", new[1]) if new[0] > new[1] else None

    return advance, overflow


def test_a_full_buffer_grows_and_repeats_the_chunk_or_raises_without_grow():
    advance, overflow = _counter_chunks()
    seen = []

    def grow(state, full):
        seen.append(str(full))
        return state[0], 2 * full.needed

    def record(start, new, out, c):
        assert new[0] == start[0] + 1 and new[1] >= new[0]      # only valid chunks recorded
        seen.append(c)

    assert run_chunks((0, 2), 5, advance, overflow=overflow, grow=grow, record=record,
                      progress=False) == (5, 6)
    assert seen == [0, 1, "chunk 2: the slots buffer is full (capacity 2, needs at least 3)",
                    2, 3, 4]
    with pytest.raises(CapacityError, match=r"chunk 2: the slots buffer is full \(capacity 2, "
                       r"needs at least 3\); use grow=True"):
        run_chunks((0, 2), 5, advance, overflow=overflow, progress=False)


def test_a_true_record_ends_the_run_after_that_chunk_without_a_checkpoint(tmp_path):
    advance, _ = _counter_chunks()
    ckpt = Checkpoint(tmp_path / "run.npz", "toy", "run", every=0)
    end = run_chunks((0, 10), 5, advance, record=lambda start, new, out, c: c == 1,
                     checkpoint=ckpt, snapshot=lambda s: np.asarray(s), progress=False)
    assert end == (2, 10)
    _, done = ckpt.load(np.zeros(2, int))
    assert done == 1                  # saved after chunk 0; not after the chunk that ended it


# --- every driver compiles its chunk once: new float values are arguments, not constants ---

def _counting(monkeypatch, module, name):
    """Count the calls of ``module.name``, which the driver's jitted chunk makes only while it
    is traced (compiled)."""
    traces, real = [], getattr(module, name)

    def counted(*args, **kwargs):
        traces.append(1)
        return real(*args, **kwargs)

    monkeypatch.setattr(module, name, counted)
    return traces


def test_ssa_simulate_does_not_compile_again_for_new_rates(monkeypatch):
    from jaxtissue.ssa import driver as ssa_driver
    from jaxtissue.ssa.engine import default_tuning

    traces = _counting(monkeypatch, ssa_driver, "advance_grid")
    tuning = default_tuning(8)
    for birth in (10.0, 7.5, 12.25):
        net = jt.ssa.Network(("X",), [jt.ssa.Reaction("birth", {}, {"X": 1}, birth, delay=1.0),
                                  jt.ssa.Reaction("death", {"X": 1}, {}, birth / 10)])
        state = jt.ssa.init_state(net, [0], jax.random.key(0), lanes=8, capacity=64)
        jt.ssa.simulate(net, state, ts=np.linspace(0.5, 3.0, 6), chunk=3, progress=False, **tuning)
        if birth == 10.0:
            first = len(traces)
    assert len(traces) == first <= 1


def test_dde_solve_chunked_does_not_compile_again_for_new_parameters(monkeypatch):
    traces = _counting(monkeypatch, dde, "_segment")
    counts = []
    for A in (500.0, 400.0, 321.5):
        dde.solve_chunked(kinetics.cell_rhs, 1.0, 1.5, jt.preset("fig3", A=A), t1=6.0, dt=0.05,
                          ts=np.arange(0.0, 6.01, 0.5), chunk=60, progress=False)
        counts.append(len(traces))
    assert counts[0] == counts[1] == counts[2]


def test_run_tissue_does_not_compile_again_for_new_parameters(monkeypatch):
    from jaxtissue.tissue import run as tissue_run

    traces = _counting(monkeypatch, tissue_run, "step")
    counts = []
    for noise, kappa in ((0.01, 1.0), (0.02, 0.9), (0.005, 1.1)):
        p = jt.TissueParams(noise=noise, kappa=kappa)
        jt.tissue.run_tissue(jt.tissue.stripe(3, 4), p, jax.random.key(0), t1=4 * p.dt,
                             save_every=2 * p.dt, progress=False)
        counts.append(len(traces))
    assert counts[0] == counts[1] == counts[2] <= 1


@pytest.mark.slow
def test_run_coupled_does_not_compile_again_for_new_parameters(monkeypatch):
    from jaxtissue import coupled
    # The module, not the function of the same name that jaxtissue.coupled exports.
    coupled_step = importlib.import_module("jaxtissue.coupled.step")

    traces = _counting(monkeypatch, coupled_step, "step")
    counts = []
    for A, noise in ((500.0, 0.01), (400.0, 0.02)):
        coupled.run_coupled(jt.tissue.stripe(3, 4), jt.preset("fig3", A=A),
                            jt.TissueParams(noise=noise), coupled.Coupling(), jax.random.key(1),
                            t1=0.2, save_every=0.1, progress=False)
        counts.append(len(traces))
    assert counts[0] == counts[1] <= 1
