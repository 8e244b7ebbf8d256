"""Shared test configuration: ``slow`` tests run only with ``--runslow``; each pytest-xdist
worker runs on its own core."""

import os

import pytest

# Worker k of ``pytest -n N`` takes core k of the machine (round robin) before jaxtissue is
# imported; jaxtissue then sees one core and keeps it (jaxtissue/_config.py). Workers started
# at the same instant could otherwise both pick the same core.
_worker = os.environ.get("PYTEST_XDIST_WORKER", "")
if _worker.startswith("gw") and _worker[2:].isdigit() and hasattr(os, "sched_setaffinity"):
    _cores = sorted(os.sched_getaffinity(0))
    os.sched_setaffinity(0, {_cores[int(_worker[2:]) % len(_cores)]})


def pytest_addoption(parser):
    parser.addoption("--runslow", action="store_true", default=False, help="run tests marked slow")


def pytest_collection_modifyitems(config, items):
    if config.getoption("--runslow"):
        return
    skip = pytest.mark.skip(reason="slow: run with --runslow")
    for item in items:
        if "slow" in item.keywords:
            item.add_marker(skip)
