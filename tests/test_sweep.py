"""The sweep tool: the measures and classes on planted fields with known answers, max_real
against tissue_stability, resuming, and the command's errors."""

import jax
import numpy as np
import pytest

from jaxtissue.bifurcation import tissue_stability
from jaxtissue.cli import main
from jaxtissue.errors import ParameterError
from jaxtissue.lattice import hex_neighbours
from jaxtissue.params import preset
from jaxtissue.workflows import sweep as sw

ROWS, COLS = 12, 12
TAU = 6.0
OMEGA = 2 * np.pi / (2.5 * TAU)          # a planted period of 2.5 tau


@pytest.fixture(scope="module")
def lattice():
    return sw.static_lattice(ROWS, COLS)


def _planted(phase, level=None):
    """Frames (S, C) of cells oscillating with the given phases (C,) about ``level`` (C,)."""
    ts = TIMES
    level = np.full(phase.shape, 10.0) if level is None else level
    return ts, level[None, :] * (1 + 0.3 * np.cos(OMEGA * ts[:, None] + phase[None, :]))


TIMES = np.arange(1, 121) * 0.5


@pytest.fixture(scope="module")
def measure(lattice):
    nbrs, centres, box, mesh = lattice
    return jax.jit(lambda x: sw.measure(TIMES, x, TAU, nbrs, centres, box, mesh))


def _measure(measure, ts, x):
    assert ts is TIMES
    return {k: float(v) for k, v in measure(np.asarray(x, np.float32)).items()}


def _regime(m):
    code = sw.classify(m["amplitude"], m["spread"], m["R1"], m["R2"], m["local"], m["cores"],
                       ROWS * COLS)
    return sw.REGIMES[int(code)]


def test_planted_fields_get_their_class_and_numbers(lattice, measure):
    centres = np.asarray(lattice[1])
    n = centres.shape[0]
    rng = np.random.default_rng(0)
    ts = TIMES

    rest = _measure(measure, ts, np.full((ts.size, n), 10.0) + 1e-4 * np.sin(ts)[:, None])
    assert _regime(rest) == "stable uniform"

    levels = np.where(np.arange(n) % 2 == 0, 8.0, 12.0)     # resting at two levels: spread 0.2
    dead = _measure(measure, ts, np.broadcast_to(levels, (ts.size, n)))
    assert dead["spread"] == pytest.approx(0.2, rel=1e-4)
    assert _regime(dead) == "oscillation death"

    sync = _measure(measure, *_planted(np.zeros(n)))
    assert sync["R1"] > 0.99 and sync["cores"] == 0
    assert sync["amplitude"] == pytest.approx(0.3, rel=0.02)
    assert sync["period_over_tau"] == pytest.approx(2.5, rel=1e-3)
    assert _regime(sync) == "synchronised"

    # Two anti-phase groups scattered over the tissue: R1 ~ 0, R2 ~ 1.
    clusters = _measure(measure, *_planted(np.pi * rng.integers(0, 2, n)))
    assert clusters["R2"] > 0.99 and clusters["R1"] < 0.2
    assert _regime(clusters) == "anti-phase clusters"

    # One phase turn along the periodic rows: a travelling wave of wavelength sqrt(3) COLS.
    length = np.sqrt(3) * COLS
    wave = _measure(measure, *_planted(2 * np.pi * centres[:, 0] / length))
    assert wave["wavelength"] == pytest.approx(length, rel=1e-4)
    assert wave["local"] > 0.9 and wave["R1"] < 0.1 and wave["cores"] == 0
    assert _regime(wave) == "travelling or spiral waves"

    # A spiral about the middle of the stripe, its phase periodic along the rows: the angle
    # of (L/2pi sin(2pi dx/L), dy + h (1 - cos(2pi dx/L))) vanishes once in the tissue (its
    # other zero, at dx = L/2, dy = -2h, lies below it), so there is exactly one core.
    middle = centres.mean(axis=0) + np.array([0.3, 0.2])
    d = centres - middle
    u = 2 * np.pi * d[:, 0] / length
    spiral = _measure(measure, *_planted(np.arctan2(d[:, 1] + 10.0 * (1 - np.cos(u)),
                                                    length / (2 * np.pi) * np.sin(u))))
    assert spiral["cores"] == 1
    assert _regime(spiral) == "travelling or spiral waves"

    noise = _measure(measure, *_planted(rng.uniform(0, 2 * np.pi, n)))
    assert noise["R1"] < 0.3 and abs(noise["local"]) < 0.3
    assert _regime(noise) == "incoherent"

    # Every cell decaying through the same damped oscillation (e-fold every 10 time units):
    # a transient has no stationary phase, whatever its common shape.
    decay = 10.0 * (1 + 0.3 * np.exp(-ts / 10.0) * np.cos(OMEGA * ts))[:, None] + 0 * centres[:, 0]
    decaying = _measure(measure, ts, decay)
    assert np.isnan(decaying["R1"]) and np.isnan(decaying["R2"])
    assert _regime(decaying) == "no stationary oscillation"


def test_classify_is_elementwise_and_reads_nan_at_rest_as_rest():
    codes = sw.classify([np.nan, 0.5, 0.5, 0.5], [0.0, 0.0, 0.0, 0.0], [np.nan, 0.95, 0.95,
                        np.nan], [np.nan, 0.9, 0.9, np.nan], [np.nan, 0.95, 0.95, np.nan],
                        [np.nan, 0, 2, 0], 144)
    assert [sw.REGIMES[c] for c in codes] == ["stable uniform", "synchronised",
                                              "travelling or spiral waves",
                                              "no stationary oscillation"]
    # Against the null of C independent phases (sqrt(pi / 4C), sd sqrt((4 - pi) / 4C)): R2 =
    # 0.9 with R1 = 0.7 reads as clusters on 8 cells (null 0.31 + 3 sd = 0.80 > 0.7) but not
    # on 144 (0.07 + 3 sd = 0.17 < 0.7).
    few, many = (sw.classify(0.5, 0.0, 0.7, 0.9, 0.0, 0, c) for c in (8, 144))
    assert sw.REGIMES[int(few)] == "anti-phase clusters"
    assert sw.REGIMES[int(many)] == "incoherent"


GRID = [("B_T", 0.2, 5.0), ("N", 1, 2)]
TINY = dict(points=3, rows=6, cols=6, t1=24.0, window=12.0, batch=2, progress=False)


@pytest.fixture(scope="module")
def tiny(tmp_path_factory):
    """A 3 x 2 map (B_T x N) of fig3 with A_T = 2 on a 6 x 6 lattice, two points per batch."""
    out = tmp_path_factory.mktemp("sweep")
    return out, sw.sweep("fig3a", GRID, out, overrides={"A_T": 2.0}, **TINY)


@pytest.mark.slow
def test_tiny_sweep_max_real_is_tissue_stability(tiny):
    out, ds = tiny
    assert ds.max_real.dims == ("B_T", "N") and list(ds.N.values) == [1, 2]
    nbrs = hex_neighbours(6, 6)
    for n in ds.N.values:
        direct = tissue_stability(preset("fig3", A_T=2.0, N=int(n)), ds.B_T.values, nbrs)
        np.testing.assert_allclose(ds.max_real.sel(N=n).values, direct.max_real, rtol=1e-9)
    # Above the curve (every max_real > 0 here) the runs keep oscillating.
    assert np.all(ds.max_real.values > 0) and np.all(ds.amplitude.values > 0.1)
    assert sw.regime_names(ds) == list(sw.REGIMES)
    for name in ("amplitude", "period_over_tau", "R1", "R2", "wavelength", "correlation_length",
                 "cores", "regime"):
        assert ds[name].shape == (3, 2)
    with pytest.raises(ParameterError, match="another sweep"):
        sw.sweep("fig3a", GRID, out, overrides={"A_T": 3.0}, **TINY)


def test_a_sweep_of_the_repressive_signal_is_its_stability(tmp_path):
    """rho swept under signal = repress: max_real is the tissue stability of each point (the
    same linearisation, with its own steady state); a wrong or static rho would repeat one."""
    ds = sw.sweep("fig3a", [("rho", 0.02, 0.5)], tmp_path, points=2, rows=4, cols=4, t1=24.0,
                  window=12.0, progress=False,
                  overrides={"signal": "repress", "A_T": 10.0, "B_T": 0.5})
    nbrs = hex_neighbours(4, 4)
    for rho, got in zip(ds.rho.values, ds.max_real.values):
        direct = tissue_stability(preset("fig3", signal="repress", rho=float(rho), A_T=10.0),
                                  [0.5], nbrs)
        np.testing.assert_allclose(got, direct.max_real[0], rtol=1e-9)
    assert ds.max_real.values[0] != ds.max_real.values[1]


@pytest.mark.slow
def test_resume_gives_the_same_file(tiny):
    import xarray as xr

    out, first = tiny
    batches = sorted((out / "batches").glob("batch_*.npz"))
    assert len(batches) == 4                      # per N: 3 points, two per batch
    batches[1].unlink()
    (out / "sweep.nc").unlink()
    again = sw.sweep("fig3a", GRID, out, overrides={"A_T": 2.0}, **TINY)
    assert again.attrs["batches_run"] == 1
    reread = xr.open_dataset(out / "sweep.nc", engine="h5netcdf")
    for name in first.data_vars:
        np.testing.assert_array_equal(reread[name].values, first[name].values)


@pytest.mark.parametrize("argv, message", [
    (["--param", "tau", "1", "2"], "--param 'tau' cannot be swept"),
    (["--param", "A_T", "5", "1"], "--param A_T LO HI must have"),
    (["--param", "A_T", "0", "1", "--log"], "--param A_T LO HI must have 0 < LO < HI"),
    (["--param", "A_T", "one", "2"], "must be numbers"),
    (["--param", "N", "1.5", "3"], "--param N takes integers"),
])
def test_bad_param_is_one_line_exit_2(argv, message, tmp_path, capsys):
    assert main(["sweep", "fig3a", *argv, "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and message in err and err.startswith("jaxtissue sweep:")


def _coupled_run(name, rows, cols, t1, frame_every, seed=0):
    """A scenario's run on a reduced stripe: times (T,) and x (T, C) of its frames."""
    from jaxtissue import coupled
    from jaxtissue.tissue import stripe
    from jaxtissue.workflows.scenarios import setup

    s = setup(name, rows=rows, cols=cols, t1=t1)
    run = coupled.run_coupled(stripe(rows, cols, s.tissue.boundary), s.kinetic, s.tissue,
                              s.coupling, jax.random.key(seed), t1=t1, save_every=frame_every,
                              progress=False)
    t = np.array([float(f["t"]) for f in run.frames])
    return t, np.stack([np.asarray(f["x"], float) for f in run.frames])


def test_fig3a_audited_oscillates_with_period_near_three_tau():
    # The moving tissue (6 x 8 cells) over its last six delays: every cell swings by more than
    # a fifth of its mean (the printed fig3a decays at ~0.06 per time unit, to ~2 % here), at
    # a period within 2.5-3.1 tau (the linear onset period is 2.7 tau, docs/model.md 4).
    t, x = _coupled_run("fig3a-audited", 6, 8, 60.0, 0.5)
    last = t >= 60.0 - 6 * TAU
    swing = 0.5 * (x[last].max(0) - x[last].min(0)) / x[last].mean()
    assert swing.min() > 0.2
    c = x[last] - x[last].mean(0)
    periods = []
    for cell in c.T:
        up = np.flatnonzero((cell[:-1] < 0) & (cell[1:] >= 0))
        periods.append(np.diff(t[last][up]).mean())
    assert 2.5 * TAU < np.nanmedian(periods) < 3.1 * TAU


@pytest.mark.slow
def test_fig4_audited_oscillates_near_pi_over_tau():
    # Stochastic, 6 x 8 cells, seed 0: the cells' mean periodogram over t = 10..60 (resolution
    # 0.126) peaks within 0.6-1.2 pi/tau; the linear-noise fundamental of the lone cell is
    # ~0.88 pi/tau (docs/model.md 4). With 48 cells a bin's mean power has a relative spread
    # of ~0.14, so a spurious peak outside the band would need a 4-sigma excursion.
    t, x = _coupled_run("fig4-audited", 6, 8, 60.0, 0.25)
    keep = t > 10.0
    z = x[keep] - x[keep].mean(0)
    power = (np.abs(np.fft.rfft(z, axis=0)) ** 2).mean(1)
    w = 2 * np.pi * np.fft.rfftfreq(z.shape[0], 0.25)
    peak = w[1 + np.argmax(power[1:])]
    assert 0.6 * np.pi / TAU < peak < 1.2 * np.pi / TAU


def test_a_range_outside_the_parameter_s_domain_is_refused(tmp_path, capsys):
    assert main(["sweep", "fig3a", "--param", "kmd", "0", "10", "--out", str(tmp_path)]) == 2
    assert "kmd must be > 0, got 0" in capsys.readouterr().err


@pytest.mark.slow
def test_the_command_writes_the_map_and_its_run_json(tiny, tmp_path, capsys):
    import json

    import xarray as xr

    _, ds = tiny
    argv = ["sweep", "fig3a", "--param", "B_T", "0.2", "5", "--param", "N", "1", "2",
            "--points", "3", "--rows", "6", "--cols", "6", "--t1", "24", "--batch", "2",
            "--set", "A_T=2", "--out", str(tmp_path)]
    assert main(argv) == 0
    assert "6 points on the static 6 x 6 lattice" in capsys.readouterr().out
    again = xr.open_dataset(tmp_path / "sweep.nc", engine="h5netcdf")
    np.testing.assert_array_equal(again.regime.values, ds.regime.values)
    assert (tmp_path / "sweep.png").stat().st_size > 0
    run = json.loads((tmp_path / "run.json").read_text())
    assert run["command"] == "sweep" and run["param"] == [["B_T", "0.2", "5"], ["N", "1", "2"]]


def test_correlation_length_of_a_planted_field():
    # Gaussian frames with covariance exp(-r / xi) (minimum images along the periodic rows) on
    # a 24 x 24 stripe: the 8 frames that measure samples give xi within ~4 % (sd over seeds
    # 0-7) and ~2 % low (the per-frame mean removal); 15 % is > 3 sd.
    rows, cols, xi = 24, 24, 2.0
    nbrs, centres, box, mesh = sw.static_lattice(rows, cols)
    c = np.asarray(centres)
    d = c[:, None] - c[None]
    d[..., 0] -= box[0] * np.round(d[..., 0] / box[0])
    chol = np.linalg.cholesky(np.exp(-np.hypot(d[..., 0], d[..., 1]) / xi)
                              + 1e-9 * np.eye(len(c)))
    x = 10.0 + (chol @ np.random.default_rng(0).normal(size=(len(c), TIMES.size))).T
    m = jax.jit(lambda f: sw.measure(TIMES, f, TAU, nbrs, centres, box, mesh))(
        np.asarray(x, np.float32))
    assert abs(float(m["correlation_length"]) / xi - 1.0) < 0.15


def test_choose_ssa_follows_the_event_budget():
    from jaxtissue.cost import event_rate

    k = preset("fig3", A_T=4.0)
    rate = event_rate(k)
    cells = int(sw.EXACT_EVENTS // rate)          # one seed to t1 = 1 just inside the budget
    assert sw.choose_ssa([k], cells, 1, 1.0) == "exact"
    assert sw.choose_ssa([k], cells + 1, 1, 1.0) == "slow-scale"
    # The most expensive point decides for the whole map (fig4's A = 20 makes fewer events).
    cheap = preset("fig4", A_T=4.0)
    assert sw.choose_ssa([cheap], cells + 1, 1, 1.0) == "exact"
    assert sw.choose_ssa([cheap, k], cells + 1, 1, 1.0) == "slow-scale"


@pytest.mark.parametrize("argv, message", [
    (["--stochastic-seeds", "-1"], "--stochastic-seeds must be a non-negative integer, got -1"),
    (["--ssa", "fast"], "--ssa must be one of 'exact', 'slow-scale', got 'fast'"),
    (["--devices", "0"], "devices must be an integer from 1 to the"),
    (["--devices", "1000000"], "got 1000000"),
])
def test_bad_stochastic_option_is_one_line_exit_2(argv, message, tmp_path, capsys):
    assert main(["sweep", "fig3a", "--param", "A_T", "1", "2", *argv,
                 "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and message in err and err.startswith("jaxtissue sweep:")


STOCH = dict(points=2, rows=6, cols=8, t1=120.0, stochastic_seeds=4, progress=False)
STOCH_GRID = [("alpha", 0.0, 0.05)]


@pytest.fixture(scope="module")
def stochastic(tmp_path_factory):
    """fig3a-audited at alpha = 0 and 0.05 on a 6 x 8 stripe to t = 120, four stochastic
    seeds per point, the eight runs in one batch (the default SSA rule picks the slow-scale
    one here)."""
    out = tmp_path_factory.mktemp("stoch")
    return out, sw.sweep("fig3a-audited", STOCH_GRID, out, **STOCH)


@pytest.mark.slow
def test_uncoupled_stochastic_seeds_are_incoherent_at_the_deterministic_period(stochastic):
    _, ds = stochastic
    assert ds.attrs["ssa"] == "slow-scale" and ds.attrs["stochastic_seeds"] == 4
    for name in sw.STOCH_METRICS:
        assert ds[f"stoch_{name}"].dims == ("alpha",)
        assert ds[f"stoch_{name}_std"].dims == ("alpha",)
    free = ds.sel(alpha=0.0)
    # alpha = 0: the cells are independent, with independent random-phase starts, so each
    # frame's R1 is the modulus of the mean of C = 48 independent unit phasors, a Rayleigh
    # variable with mean sqrt(pi / 4C) = 0.128 and sd sqrt((1 - pi/4) / C) = 0.067 (averaging
    # over frames only narrows it). The mean of 4 seeds within 4 sd / sqrt(4) of 0.128:
    # false alarm < 1e-4 (a synchronised tissue would give ~1).
    C, S = 48, 4
    mean, sd = np.sqrt(np.pi / (4 * C)), np.sqrt((1 - np.pi / 4) / C)
    assert abs(float(free.stoch_R1) - mean) < 4 * sd / np.sqrt(S)
    assert float(free.stoch_R1_std) > 0                     # the seeds are different runs
    # The stochastic cells (above Hopf, omega = 1) beat at the deterministic period: the peak
    # within one bin (2 tau / window = 0.2) of 2 / period_over_tau of the RK4 run.
    assert abs(float(free.stoch_peak_over_pi_tau) - 2 / float(free.period_over_tau)) <= 0.2 + 1e-6
    assert 2.0 < float(free.stoch_wavelength) < 2 * np.sqrt(3) * 8
    assert 0 < float(free.stoch_correlation_length) < np.inf


@pytest.mark.slow
def test_stochastic_points_resume_and_a_seed_does_not_depend_on_its_slot(stochastic):
    out, first = stochastic
    (out / "batches" / "stoch_0001.npz").unlink()
    again = sw.sweep("fig3a-audited", STOCH_GRID, out, **STOCH)
    assert again.attrs["stochastic_points_run"] == 1 and again.attrs["batches_run"] == 0
    for name in first.data_vars:
        np.testing.assert_array_equal(again[name].values, first[name].values)
    # Seeds 3..0 in one batch: each seed's numbers are those it had in the slots 0..3.
    from jaxtissue.workflows.scenarios import setup

    st = setup("fig3a-audited", rows=6, cols=8, kinetics="stochastic",
               overrides={"mechanics": False, "ssa": "slow-scale"})
    reversed_ = sw.stochastic_points(st, [st.kinetic.replace(alpha=a) for a in (0.05, 0.0)],
                                     sw.static_lattice(6, 8), [3, 2, 1, 0], t1=120.0,
                                     window=60.0, save_dt=0.5)
    for j, point in enumerate((1, 0)):
        with np.load(out / "batches" / f"stoch_{point:04d}.npz") as saved:
            for name in sw.STOCH_METRICS:
                np.testing.assert_array_equal(reversed_[name][j], saved[name][::-1])


@pytest.mark.slow
@pytest.mark.parametrize("scenario, ssa, t1", [("fig3a-audited", "slow-scale", 10.0),
                                               ("fig4-audited", "exact", 2.0)])
def test_stochastic_frames_are_run_coupled_s_frames(scenario, ssa, t1):
    # The vmapped runs against the package's driver, one seed at a time: the same start, lanes
    # and transport, so the same counts at every frame (slow-scale: x = <X|Y> / omega, which
    # the two table sizes round differently in the last float32 bits).
    from jaxtissue import coupled
    from jaxtissue.ssa.slow_scale import fast_law
    from jaxtissue.tissue import stripe
    from jaxtissue.workflows.scenarios import setup

    st = setup(scenario, rows=6, cols=8, kinetics="stochastic",
               overrides={"mechanics": False, "ssa": ssa})
    mesh = stripe(6, 8, st.tissue.boundary)
    n = int(round(t1 / 0.5))
    x = sw.stochastic_frames(st, [st.kinetic], mesh, [0, 1], t1, 0.5, n)[0]
    omega = float(st.kinetic.omega)
    for seed in (0, 1):
        run = coupled.run_coupled(mesh, st.kinetic, st.tissue, st.coupling,
                                  jax.random.key(seed), t1=t1, save_every=0.5, progress=False)
        if ssa == "exact":
            X = np.stack([f["counts"][:, 0] for f in run.frames[1:]])
            np.testing.assert_array_equal(x[seed], X / omega)
        else:
            Y = np.stack([f["Y"] for f in run.frames[1:]])
            mean_x = np.asarray(fast_law(st.kinetic, int(Y.max()) + 1).mean_X)
            np.testing.assert_allclose(x[seed], mean_x[Y] / omega, rtol=1e-5)


def test_a_sweep_split_over_two_processes_equals_one_process(one_and_two_processes):
    """``--processes 2``: each process runs every other batch, process 0 gathers the batch
    files and writes sweep.nc; every variable equals the one-process map bit for bit."""
    import xarray as xr

    one, two = one_and_two_processes(
        ["sweep", "fig3a", "--param", "A_T", "1", "20", "--param", "alpha", "0.01", "1",
         "--points", "3", "--rows", "6", "--cols", "8", "--t1", "60", "--batch", "2",
         "--no-progress"])
    with xr.open_dataset(one / "sweep.nc") as one, xr.open_dataset(two / "sweep.nc") as two:
        assert two.attrs["processes"] == 2 and one.attrs["processes"] == 1
        assert set(one.data_vars) == set(two.data_vars)
        for name in one.data_vars:
            assert np.array_equal(one[name].values, two[name].values, equal_nan=True), name




@pytest.mark.parametrize("scenario, ssa", [
    ("fig4-audited", "exact"),
    pytest.param("fig3a-audited", "slow-scale", marks=pytest.mark.slow)])
def test_stochastic_frames_that_grow_equal_those_with_room_from_the_start(scenario, ssa,
                                                                          monkeypatch):
    # Every queue starts exactly full (its capacity the most productions pending at the
    # start) and the slow-scale tables end one above the start's largest Y (seed 0, two
    # points: its Y is the lowest of the first seeds, so they fill soon; exact: one point,
    # two seeds). The first chunk fills them; they grow and the chunk is repeated. The same
    # starts given the grown sizes from the start (so the same tables) give the same frames.
    import equinox as eqx

    import jaxtissue.coupled.run as coupled_run
    from jaxtissue import coupled
    from jaxtissue.ssa import grow_capacity
    from jaxtissue.tissue import stripe
    from jaxtissue.workflows.scenarios import setup

    st = setup(scenario, rows=3, cols=4, kinetics="stochastic",
               overrides={"mechanics": False, "ssa": ssa})
    mesh = stripe(3, 4, st.tissue.boundary)
    slow = ssa == "slow-scale"
    kinetics = [st.kinetic] + [st.kinetic.replace(alpha=0.5 * float(st.kinetic.alpha))] * slow
    seeds = [0] if slow else [0, 1]
    real_start, real_grow, real_network = (coupled.init_state, coupled_run._grow,
                                           coupled.network_of)
    grown, tables = [], []

    def full_queues(*args, **kwargs):
        start = real_start(*args, **kwargs)
        lanes = start.kinetics
        pending = int(np.max(np.asarray(lanes.tail - lanes.head)))
        return eqx.tree_at(lambda s: s.kinetics, start, grow_capacity(lanes, pending))

    def grow(state, full, *args):
        out = real_grow(state, full, *args)
        grown.append((full.buffer, out.kinetics.capacity))
        return out

    def network_of(kinetic, coupling, y_max=None):
        tables.append(y_max)
        return real_network(kinetic, coupling, y_max)

    monkeypatch.setattr(coupled, "init_state", full_queues)
    monkeypatch.setattr(coupled_run, "_grow", grow)
    monkeypatch.setattr(coupled, "network_of", network_of)
    start = full_queues(mesh, st.kinetic, st.tissue, st.coupling,
                        jax.random.split(jax.random.key(0))[0])
    y0 = int(np.asarray(start.kinetics.counts[:, 0]).max()) + 1 if slow else None
    tight = sw.stochastic_frames(st, kinetics, mesh, seeds, 1.0, 0.5, 2, y_max=y0)
    capacity, y_max = grown[-1][1], tables[-1]
    assert {b for b, _ in grown} == ({"queue", "table"} if slow else {"queue"})
    assert capacity > start.kinetics.capacity and (not slow or y_max > y0)
    monkeypatch.undo()
    roomy = sw.stochastic_frames(st, kinetics, mesh, seeds, 1.0, 0.5, 2,
                                 queue_capacity=capacity, y_max=y_max)
    np.testing.assert_array_equal(tight, roomy)


def test_a_sweep_on_two_devices_equals_one_device(tmp_path):
    """``--devices 2`` on two host devices: 3 points (one batch, padded to 4) and 3 x 3
    stochastic runs (padded to 10), each device running its share; every variable of
    sweep.nc equals the one-device map bit for bit."""
    import xarray as xr
    from test_devices import run_python

    argv = ["sweep", "fig3a-audited", "--param", "A_T", "1", "3", "--points", "3", "--rows",
            "3", "--cols", "4", "--t1", "8", "--batch", "3", "--stochastic-seeds", "3",
            "--ssa", "slow-scale", "--no-progress"]
    code = f"""
        import jax
        from jaxtissue.cli import main
        assert jax.device_count() == 2
        for n in (1, 2):
            assert main({argv!r} + ["--devices", str(n), "--out", r"{tmp_path}/d" + str(n)]) == 0
    """
    run_python(code, {"XLA_FLAGS": "--xla_force_host_platform_device_count=2"})
    with xr.open_dataset(tmp_path / "d1" / "sweep.nc") as one, \
            xr.open_dataset(tmp_path / "d2" / "sweep.nc") as two:
        assert set(one.data_vars) == set(two.data_vars) and "stoch_R1" in one.data_vars
        for name in one.data_vars:
            assert np.array_equal(one[name].values, two[name].values, equal_nan=True), name
        # The points are different runs (a run of t1 = 8 holds no stationary oscillation, so
        # its R1 is NaN; the dominant wavelength of x is always defined).
        assert np.ptp(one.stoch_wavelength.values) > 0
