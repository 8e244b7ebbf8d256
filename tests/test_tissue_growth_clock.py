"""Division on the reference-area clock (``division_trigger="reference"``): the confined
default stripe divides, stays valid, and its cell count follows the growth rate."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxtissue.errors import ParameterError
from jaxtissue.params import TissueParams
from jaxtissue.tissue import run_tissue, stripe

N0 = 1560  # the default stripe


def clocked_run(period, n_steps, chunk, seed=0):
    """The default pinned stripe with division on the reference clock, the clock's period
    (division_area - S0) / growth_rate = ``period``, started from the steady age distribution.

    In a population where every cell divides once per period T, the ages a in [0, T) of an
    exponentially growing population have density (2 ln 2 / T) 2^(-a/T); a cell of age a has
    the reference area S0 + growth_rate a. Started so, the expected count is N0 2^(t/T) from
    t = 0 on (not only asymptotically). Returns the run, the parameters and each cell's
    first division step on the clock: the first step whose float32 growth
    ``s0 += growth_rate dt`` (as the step does it) reaches division_area.
    """
    base = TissueParams()
    rate = base.S0 / period  # division_area = 2 S0
    p = base.replace(division=True, division_trigger="reference", growth_rate=rate)
    cap = 2 * N0 + 64
    mesh = stripe(cell_capacity=cap, vertex_capacity=3250 + 2 * cap)
    u = np.random.default_rng(seed).uniform(size=N0)
    age = -period * np.log2(1 - u / 2)  # inverse of the CDF 2 (1 - 2^(-a/T))
    s0 = np.full(cap, float(p.S0))
    s0[:N0] += rate * age
    clock = s0[:N0].astype(np.float32)
    inc, end = np.float32(rate * float(p.dt)), np.float32(p.division_area)
    first = np.full(N0, np.inf)
    for n in range(1, n_steps + 2):
        clock = clock + inc
        first[np.isinf(first) & (clock >= end)] = n
    run = run_tissue(mesh, p, jax.random.key(seed), t1=n_steps * p.dt, save_every=chunk * p.dt,
                     max_divisions=32, target_area=jnp.asarray(s0))
    return run, p, first


def check_count_follows_the_clock(run, p, first, period, chunk):
    """Two checks at every recorded frame (step n, time t = n dt), both before any daughter
    divides (t < T):

    1. The run against its own clock: the cells whose reference area has reached
       division_area (on the float32 clock) have divided, up to one step either way (for
       XLA's rounding of the sum):
       N0 + #(first <= n - 1) <= cells <= N0 + #(first <= n + 1). Mechanics enter only where
       a division would be deferred (a cut crossing the cell more than twice, max_divisions):
       the test allows none.
    2. The clock against the growth law: each cell has divided or not, a Bernoulli variable
       with p = 2^(t/T) - 1, so the count N0 + #(first <= n) has mean N0 2^(t/T) and standard
       deviation sqrt(N0 p (1 - p)); |z| < 4 at each frame (false alarm 6e-5 per frame).
    """
    cells = run.topology["cells"]
    for k, n in enumerate(np.arange(len(cells)) * chunk):
        assert N0 + np.sum(first <= n - 1) <= cells[k] <= N0 + np.sum(first <= n + 1), (n, cells[k])
        t = n * float(p.dt)
        prob = 2 ** (t / period) - 1
        sd = np.sqrt(N0 * prob * (1 - prob))
        if sd > 0:
            assert abs(N0 + np.sum(first <= n) - N0 * 2 ** (t / period)) < 4 * sd, (n, t)


def test_reference_trigger_divides_the_confined_stripe_at_the_growth_rate():
    period, n_steps, chunk = 10.0, 200, 25   # one clock period (t = 10)
    run, p, first = clocked_run(period, n_steps, chunk)
    check_count_follows_the_clock(run, p, first, period, chunk)
    # After one period every cell has divided once (those with the smallest ages within a
    # step of the end), and the tissue stayed valid (run_tissue checks every chunk).
    assert run.topology["cells"][-1] >= 2 * N0 - np.sum(first >= n_steps)
    assert run.topology["cells"][-1] > 1.9 * N0


def test_area_trigger_divides_nothing_on_the_confined_stripe():
    # The total area is fixed, so no cell reaches division_area = 2 S0 (the reason for the
    # clock): 100 steps of fast growth, no division.
    p = TissueParams(division=True, growth_rate=0.2)
    run = run_tissue(stripe(cell_capacity=N0 + 8, vertex_capacity=3250 + 16), p,
                     jax.random.key(0), t1=100 * p.dt, save_every=50 * p.dt)
    assert run.topology["divisions"][-1] == 0


@pytest.mark.slow
def test_reference_trigger_stripe_stays_valid_for_ten_thousand_steps():
    # One period in 10^4 steps: the count doubles, checked against the clock every 500 steps;
    # run_tissue checks the mesh (check_topology) after every chunk.
    period, n_steps, chunk = 500.0, 10_000, 500
    run, p, first = clocked_run(period, n_steps, chunk, seed=1)
    check_count_follows_the_clock(run, p, first, period, chunk)
    assert run.topology["cells"][-1] >= 2 * N0 - np.sum(first >= n_steps)


def test_division_trigger_is_validated():
    with pytest.raises(ParameterError, match="division_trigger.*'size'"):
        TissueParams(division_trigger="size")
    with pytest.raises(ParameterError, match="division_area must be > S0"):
        TissueParams(division_trigger="reference", division_area=2.0)
    TissueParams(division_trigger="reference")
