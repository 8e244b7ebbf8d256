"""Shared test configuration: ``slow`` tests run only with ``--runslow``; each pytest-xdist
worker runs on its own core."""

import os
import subprocess
import sys
from pathlib import Path

import pytest

# The test session owns its processes and runs them as the command does
# (jaxtissue.configure_cpu): worker k of ``pytest -n N`` takes core k of the machine (round
# robin; workers started at the same instant could otherwise both pick the same core), with
# no intra-op threads. Before any jax array: the backend reads the setting once.
_worker = os.environ.get("PYTEST_XDIST_WORKER", "")
if _worker.startswith("gw") and _worker[2:].isdigit() and hasattr(os, "sched_setaffinity"):
    _cores = sorted(os.sched_getaffinity(0))
    os.sched_setaffinity(0, {_cores[int(_worker[2:]) % len(_cores)]})

import jaxtissue  # noqa: E402

jaxtissue.configure_cpu()


@pytest.fixture(autouse=True, scope="module")
def _clear_jax_caches():
    """Drop every compiled program after each test module: a worker otherwise keeps all of
    them for its whole session, and XLA's CPU compiler has crashed late in such sessions."""
    yield
    import gc

    import jax

    jax.clear_caches()
    gc.collect()


def pytest_addoption(parser):
    parser.addoption("--runslow", action="store_true", default=False, help="run tests marked slow")


def pytest_collection_modifyitems(config, items):
    if config.getoption("--runslow"):
        return
    skip = pytest.mark.skip(reason="slow: run with --runslow")
    for item in items:
        if "slow" in item.keywords:
            item.add_marker(skip)


def _every_core():
    """Give a child process every core of the machine: this test process is pinned to one
    (above, or by jaxtissue), and --processes refuses more processes than its cores."""
    if hasattr(os, "sched_setaffinity"):
        os.sched_setaffinity(0, range(os.cpu_count() or 1))


@pytest.fixture
def one_and_two_processes(tmp_path):
    """Run ``jaxtissue ARGS`` side by side as one process and with ``--processes 2``, in fresh
    interpreters under the package's default threads; returns the two output folders."""
    root = Path(__file__).resolve().parents[1]

    def run(args):
        env = {k: v for k, v in os.environ.items() if k not in ("XLA_FLAGS", "JAXTISSUE_THREADS")}
        env["PYTHONPATH"] = str(root) + os.pathsep + env.get("PYTHONPATH", "")
        cmd = [sys.executable, "-m", "jaxtissue", *args]
        runs = {name: subprocess.Popen(cmd + extra + ["--out", str(tmp_path / name)], env=env,
                                       cwd=root, stdout=subprocess.PIPE,
                                       stderr=subprocess.PIPE, text=True,
                                       preexec_fn=_every_core)
                for name, extra in (("two", ["--processes", "2"]), ("one", []))}
        for p in runs.values():
            _, err = p.communicate(timeout=600)
            assert p.returncode == 0, err[-3000:]
        return tmp_path / "one", tmp_path / "two"

    return run
