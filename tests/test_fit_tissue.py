"""Fits of the transport and the T loop to the cells of a static tissue (jaxtissue.fit with a
neighbour table).

References, independent of the code under test: the multivariate Whittle likelihood built from
the full transfer matrix of all cells (a numpy 2C x 2C system, no spatial modes), central
differences for the gradient, the expected data's maximum, exact Gaussian samples of the
tissue's cross-spectral matrix for the coverage of the intervals, and the stochastic tissue
(slow-scale SSA on a static stripe) for the recovery of known parameters. Statistical tests
state their false-alarm rate; seeds are fixed.
"""

import math

import jax
import numpy as np
import pytest

import jaxtissue as jt
from jaxtissue import ParameterError
from jaxtissue import fit as F
from jaxtissue import linear_noise as ln
from jaxtissue.bifurcation import linearise

DT = 0.5
# A cell whose delayed feedback keeps some gain beside a T loop that carries much of the X
# production, with transport comparable to T's loss (alpha |mu| from 0.16 to 2.6 against
# B_T = 1 on the 6 x 8 stripe): the modes' spectra differ in shape, which is what fixes alpha
# apart from B_T. Stable on every mode, rightmost root -0.072: a correlation time of ~28
# samples, short against the records, so that Whittle's approximation (which errs by about the
# correlation time over the record length) stays below the statistical error.
TRUTH = jt.preset("fig4", N=1, A=20.0, A_T=30.0, B_T=1.0, alpha=0.3, kpd=200.0, kp1=300.0,
                  omega=20.0)
VALUES = np.array([0.3, 30.0, 1.0])
FREE = ("alpha", "A_T", "B_T")
ROWS, COLS = 6, 8
SAMPLES = 2000
# Images of the fold: 3 change the estimates here by < 1e-3 of their errors against 8, at
# less than half the cost.
IMAGES = 3


def _binomial_region(n: int, p: float, alpha: float) -> tuple[int, int]:
    pmf = [math.comb(n, k) * p**k * (1 - p) ** (n - k) for k in range(n + 1)]
    lo = next(k for k in range(n + 1) if sum(pmf[:k + 1]) > alpha / 2)
    hi = next(k for k in range(n, -1, -1) if sum(pmf[k:]) > alpha / 2)
    return lo, hi


def _full_system_loglik(p, nbrs, x, dt, images):
    """-sum_k w_k (log det F_k + tr F_k^-1 I_k) with F the C x C cross-spectral matrix of the
    cells' x from the 2C-variable transfer matrix of the whole tissue, folded over ``images``
    and the 1/w^2 tail, plus the fast equilibrium's white noise on the diagonal."""
    lap = jt.neighbours.laplacian(nbrs)
    c = lap.shape[0]
    J0, J1, Jc = (np.asarray(m) for m in linearise(p))
    ss = jt.steady_state(p)
    g = 1.0 + 4.0 * float(p.c) * float(ss.x)
    q1 = np.asarray(ln.slow_noise_covariance(p, 0.0))[0]
    gi = np.diag([1.0 / g, 1.0])
    Q = np.kron(np.eye(c), gi @ q1 @ gi)
    A0 = np.kron(np.eye(c), J0) + float(p.alpha) * np.kron(lap, Jc)
    A1 = np.kron(np.eye(c), J1)
    xs = slice(0, 2 * c, 2)
    n = x.shape[0]
    X = np.fft.rfft(x - x.mean(axis=0), axis=0)[1:]
    w_s = 2 * np.pi / dt
    fast = float(F.fast_variance(p))
    c_tail = float(2.0 * p.B * ss.x / p.omega) / (np.pi * g**2)
    total = 0.0
    for k in range(1, n // 2 + 1):
        w = 2 * np.pi * k / (n * dt)
        S = np.zeros((c, c))
        for j in range(-images, images + 1):
            v = abs(w + j * w_s)
            H = np.linalg.inv(1j * v * np.eye(2 * c) - A0 - A1 * np.exp(-1j * v * float(p.tau)))
            S += (H @ Q @ H.conj().T)[xs, xs].real / np.pi
        tail = float(F.alias_tail(np.array([w]), dt, images)[0])
        Fk = (np.pi / dt) * (S + c_tail * tail * np.eye(c)) + fast * np.eye(c)
        Ik = np.outer(X[k - 1], X[k - 1].conj()) / n
        weight = 0.5 if (n % 2 == 0 and k == n // 2) else 1.0
        sign, logdet = np.linalg.slogdet(Fk)
        total -= weight * (logdet + np.trace(np.linalg.solve(Fk, Ik)).real)
    return total


def test_mode_likelihood_is_the_multivariate_whittle_likelihood_of_all_cells():
    # A 3 x 4 stripe (12 cells, degenerate modes among them), one recording of 64 samples of
    # arbitrary data: the likelihood summed over the modes' bins equals the likelihood of the
    # cells' cross-periodogram matrices under the cross-spectral matrix of the whole tissue.
    with jax.enable_x64(True):
        p = F._to64(TRUTH)
        nbrs = jt.hex_neighbours(3, 4)
        rng = np.random.default_rng(5)
        x = float(jt.steady_state(p).x) + 0.2 * rng.standard_normal((64, 12))
        data = F.tissue_periodograms(x, nbrs, DT, images=2)
        assert np.unique(data.mu).size < 12                  # degenerate modes were binned
        ours = float(F.log_likelihood(p, data, switching=False))
        ref = _full_system_loglik(p, nbrs, x, DT, images=2)
    assert abs(ours - ref) <= 1e-9 * abs(ref), (ours, ref)


def _nbrs():
    return jt.hex_neighbours(ROWS, COLS)


def test_gradient_in_the_transport_and_the_t_loop_matches_central_differences():
    # The tissue likelihood (modes of the 6 x 8 stripe, Eq. 12's jumps every 0.01) against
    # central differences in alpha, A_T, B_T, kp2, tau and A.
    with jax.enable_x64(True):
        p = F._to64(TRUTH)
        rng = np.random.default_rng(4)
        x = float(jt.steady_state(p).x) + 0.2 * rng.standard_normal((96, ROWS * COLS))
        data = F.tissue_periodograms(x, _nbrs(), DT)

        def ll(params):
            return F.log_likelihood(params, data, switching=False, transport_dt=0.01)

        value = jax.jit(ll)
        grad = jax.jit(jax.grad(ll))(p)
        level = abs(float(value(p)))
        for name in ("alpha", "A_T", "B_T", "kp2", "tau", "A"):
            v = float(getattr(p, name))
            h = 1e-5 * v
            fd = float(value(p.replace(**{name: v + h})) - value(p.replace(**{name: v - h})))
            fd /= 2 * h
            ad = float(getattr(grad, name))
            assert abs(ad - fd) * v <= 1e-6 * abs(fd * v) + 1e-9 * level, (name, ad, fd)
            assert abs(ad) * v > 1e-3, (name, ad)


def test_the_maximum_of_expected_tissue_data_is_the_truth():
    # Periodograms of every mode equal to their expectation: the maximum over alpha, A_T and
    # B_T is the truth, from a start 30 % off.
    data = F.tissue_periodograms(np.arange(800 * ROWS * COLS).reshape(800, -1) % 7, _nbrs(), DT)
    with jax.enable_x64(True):
        f = np.asarray(F.sampled_spectrum(F._to64(TRUTH), data.omega, DT, mu=data.mu,
                                          switching=False, tail=data.tail))
    expected = data._replace(power=data.weight * f)
    start = TRUTH.replace(alpha=0.21, A_T=39.0, B_T=0.7)
    r = F.fit(expected, DT, start, free=FREE, switching=False, profile=None)
    np.testing.assert_allclose(r.estimates, VALUES, rtol=1e-6)
    assert r.growth_rate < 0 and np.asarray(r.mu).size == np.unique(data.mu).size


def test_alpha_is_refused_where_no_data_carry_it():
    x = np.ones((64, 1)) + np.random.default_rng(0).standard_normal((64, 1))
    with pytest.raises(ParameterError, match="alpha does not enter"):
        F.fit(x[:, 0], DT, TRUTH, free=("alpha",))
    nbrs = jt.hex_neighbours(2, 3)
    y = 1.0 + np.random.default_rng(1).standard_normal((64, 6))
    with pytest.raises(ParameterError, match="alpha does not enter"):
        F.fit(y, DT, TRUTH.replace(A_T=0.0), free=("alpha",), nbrs=nbrs)
    with pytest.raises(ParameterError, match="leave mu at 0"):
        F.fit(y, DT, TRUTH, free=("alpha",), nbrs=nbrs, mu=-1.0)
    with pytest.raises(ParameterError, match=r"recording 0 .* shape \(64, 5\).*6 cells"):
        F.tissue_periodograms(y[:, :5], nbrs, DT)
    with pytest.raises(ParameterError, match="recording 1 has nan at sample 3 of cell 2"):
        bad = np.stack([y, y])
        bad[1, 3, 2] = np.nan
        F.tissue_periodograms(bad, nbrs, DT)
    with pytest.raises(ParameterError, match="nbrs is for traces"):
        F.fit(F.tissue_periodograms(y, nbrs, DT), DT, TRUTH, free=("alpha",), nbrs=nbrs)
    with pytest.raises(ParameterError, match="transport_dt"):
        F.fit(y, DT, TRUTH, free=("alpha",), nbrs=nbrs, transport_dt=-0.1)


def test_gaussian_tissue_has_the_cross_spectra_of_the_model():
    # The synthetic recordings' neighbour co-spectrum and the uniform mode's power against the
    # model: 64 recordings of the 6 x 8 stripe; each mean over frequency bands within 4
    # standard errors of its expectation (false alarm ~6e-5 per band, < 1e-3 over 16).
    nbrs = _nbrs()
    x = F.synthetic_tissue_traces(TRUTH, nbrs, DT, 256, 64, jax.random.key(3), switching=False)
    assert x.shape == (64, 256, ROWS * COLS)
    X = np.fft.rfft(x - x.mean(axis=1, keepdims=True), axis=1)[:, 1:128]
    idx, w = np.asarray(nbrs.idx), np.asarray(nbrs.weight)
    pairs = [(i, j) for i in range(idx.shape[0]) for j, wt in zip(idx[i], w[i]) if wt > 0]
    cross = np.mean([(X[:, :, i] * X[:, :, j].conj()).real for i, j in pairs], axis=0) / 256
    modes = ln.spatial_modes(nbrs)
    adj = np.zeros((48, 48))
    for i, j in pairs:
        adj[i, j] = 1.0
    coeff = np.einsum("ik,ij,jk->k", modes.vectors, adj, modes.vectors) / len(pairs)
    omega = 2 * np.pi * np.arange(1, 128) / (256 * DT)
    with jax.enable_x64(True):
        f = np.stack([np.asarray(F.sampled_spectrum(F._to64(TRUTH), omega, DT, mu=float(m),
                                                    switching=False)) for m in modes.mu])
    model = coeff @ f                                        # (frequencies,)
    bands = np.array_split(np.arange(127), 16)
    per_rec = np.stack([cross[:, b].mean(axis=1) for b in bands], axis=1)   # (64, 16)
    z = (per_rec.mean(axis=0) - [model[b].mean() for b in bands]) / (
        per_rec.std(axis=0, ddof=1) / 8.0)
    assert np.all(np.abs(z) < 4.0), z
    # The co-spectrum of neighbours is positive at low frequency (T is shared) and far from
    # that of uncoupled cells (zero).
    assert model[bands[0]].mean() > 5 * per_rec[:, 0].std(ddof=1) / 8.0


# --- a run's fields.nc ---------------------------------------------------------------------------

def _fields_file(path, x, times, mesh, attrs, change_at=None):
    """A fields.nc as a coupled run writes it, of a static mesh with cell values x (T, C);
    with ``change_at``, the rings of cell 0 from that frame on are rotated by one (a stand-in
    for a rearrangement)."""
    from jaxtissue.io import write_fields
    from jaxtissue.tissue.geometry import cell_areas, cell_centroids

    rings = np.asarray(mesh.cell_vertices)
    frames = []
    for i, t in enumerate(times):
        r = rings.copy()
        if change_at is not None and i >= change_at:
            r[0, :6] = np.roll(r[0, :6], 1)
        frames.append({"t": t, "alive": np.asarray(mesh.cell_alive), "sides":
                       np.asarray(mesh.cell_sides), "mother": np.full(x.shape[1], -1),
                       "area": np.asarray(cell_areas(mesh)), "x": x[i],
                       "centroid": np.asarray(cell_centroids(mesh)), "vertices":
                       np.asarray(mesh.vertices), "vertex_alive": np.asarray(mesh.vertex_alive),
                       "rings": r, "T_total": 0, "T_drift": 0, "t1_events": 0, "divisions": 0})
    attrs = {"box": np.asarray(mesh.box).tolist(), "periodic": list(mesh.periodic), **attrs}
    return write_fields(path, frames, attrs=attrs)


def test_a_recorded_static_mesh_gives_the_lattice_neighbour_table(tmp_path):
    from jaxtissue.io import read_fields, static_neighbours
    from jaxtissue.tissue import stripe

    mesh = stripe(4, 6)
    x = np.ones((5, 24))
    ds = read_fields(_fields_file(tmp_path / "a.nc", x, np.arange(5.0), mesh, {}))
    cells, nbrs = static_neighbours(ds, np.arange(5))
    assert cells.tolist() == list(range(24))
    lap = jt.neighbours.laplacian(nbrs)
    # Edge lengths in float32: six of them on the diagonal differ from 1 by rounding.
    np.testing.assert_allclose(lap, jt.neighbours.laplacian(jt.hex_neighbours(4, 6)), atol=1e-5)
    ds = read_fields(_fields_file(tmp_path / "b.nc", x, np.arange(5.0), mesh, {}, change_at=3))
    with pytest.raises(ParameterError, match="change at t = 3"):
        static_neighbours(ds, np.arange(5))
    cells, _ = static_neighbours(ds, np.arange(3))           # before the change: static
    assert cells.size == 24


@pytest.mark.slow
def test_fit_command_on_a_tissue_fields_nc_fits_the_cells_together(tmp_path):
    # Gaussian recordings of the 4 x 6 stripe written as a run's fields.nc (a stochastic run
    # with hopping transport): `jaxtissue fit --tissue` reads the neighbours from the mesh and
    # the transport from the attributes, and gives the fit of the same cells with the
    # lattice's table.
    import json

    from jaxtissue.cli import main
    from jaxtissue.tissue import stripe

    nbrs = jt.hex_neighbours(4, 6)
    options = dict(switching=False, transport_dt=0.05, transport_noise=True)
    x = F.synthetic_tissue_traces(TRUTH, nbrs, DT, 600, 1, jax.random.key(8), **options)[0]
    attrs = {f"kinetic.{k}": float(getattr(TRUTH, k)) for k in F.KINETIC}
    attrs.update({"kinetic.prefactor": "derived", "kinetic.propensity": "mass_action",
                  "kinetic.signal": "convert", "kinetic.repress_at": "completion",
                  "kinetics": "stochastic", "tissue.dt": 0.05, "coupling.transport": "hopping"})
    path = _fields_file(tmp_path / "fields.nc", x, DT * np.arange(600), stripe(4, 6), attrs)
    code = main(["fit", str(path), "--tissue", "--free", "alpha,A_T", "--no-switching",
                 "--profile", "0", "--out", str(tmp_path / "out")])
    assert code == 0
    record = json.loads((tmp_path / "out" / "fit.json").read_text())
    assert record["transport_dt"] == 0.05 and record["transport_noise"] is True
    direct = F.fit(x, DT, TRUTH, free=("alpha", "A_T"), nbrs=nbrs, profile=None, **options)
    for name in ("alpha", "A_T"):
        assert record["estimates"][name] == pytest.approx(direct.estimate(name), rel=1e-4)
    assert (tmp_path / "out" / "fit.png").stat().st_size > 10_000


# --- recovery and coverage -----------------------------------------------------------------------

@pytest.mark.slow
def test_coverage_of_the_transport_and_t_loop_intervals_on_gaussian_tissues():
    # 40 data sets, each one recording of 2000 samples of the 6 x 8 stripe drawn exactly from
    # the tissue's cross-spectral matrix: the 95 % Wald intervals of alpha, A_T and B_T hold
    # the truth in Binomial(40, 0.95) of them; exact two-sided region at false alarm 1 % each.
    # (benchmarks/fit_tissue.py --part coverage runs 100 such sets.)
    nbrs, sets = _nbrs(), 40
    x = F.synthetic_tissue_traces(TRUTH, nbrs, DT, SAMPLES, sets, jax.random.key(31),
                                  switching=False)
    hits = np.zeros(3, int)
    for i in range(sets):
        r = F.fit(x[i], DT, TRUTH, free=FREE, nbrs=nbrs, switching=False, profile=None,
                  images=IMAGES)
        hits += [lo <= v <= hi for (lo, hi), v in zip(map(r.interval, FREE), VALUES)]
    lo, hi = _binomial_region(sets, 0.95, 0.01)
    assert np.all((lo <= hits) & (hits <= hi)), (hits, lo, hi)


@pytest.mark.slow
def test_fit_recovers_the_transport_from_the_stochastic_tissue():
    # The slow-scale SSA on the static 6 x 8 stripe with T hopping between cells (omega = 20,
    # ~76 X per cell), 4 recordings of 2000 samples after t = 100: alpha, A_T and B_T within 3
    # standard errors of the truth (false alarm < 0.8 %), alpha determined to ~7 % (measured:
    # 0.3002 +- 0.021; A_T 2.4 standard errors high, the linear-noise approximation at 76
    # molecules). The same cells fitted as lone cells put A_T and B_T far off (measured z -18
    # and -5): the exchange with the neighbours is mistaken for the T loop's own rates.
    import types

    from jaxtissue import coupled as cp
    from jaxtissue.tissue import stripe
    from jaxtissue.workflows.sweep import stochastic_frames

    setup = types.SimpleNamespace(
        coupling=cp.Coupling(kinetics="stochastic", ssa="slow-scale", mechanics=False,
                             transport="hopping"), tissue=jt.TissueParams())
    x = stochastic_frames(setup, [TRUTH], stripe(ROWS, COLS), [0, 1, 2, 3],
                          100.0 + SAMPLES * DT, DT, SAMPLES)[0]
    options = dict(switching=False, fast_noise=False, profile=None, images=IMAGES)
    r = F.fit(x, DT, TRUTH, free=FREE, nbrs=_nbrs(), transport_dt=float(setup.tissue.dt),
              transport_noise=True, **options)
    z = (r.estimates - VALUES) / r.errors
    assert np.all(np.abs(z) < 3), (r.estimates, r.errors)
    assert r.errors[0] < 0.15 * 0.3
    lone = F.fit(x.transpose(0, 2, 1).reshape(-1, SAMPLES), DT, TRUTH, free=FREE[1:],
                 **options)
    assert abs(lone.estimate("A_T") - 30.0) > 10 * lone.error("A_T")
    assert abs(lone.estimate("B_T") - 1.0) > 4 * lone.error("B_T")
