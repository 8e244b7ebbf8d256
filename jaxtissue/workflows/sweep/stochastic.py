"""The stochastic tissue of a regime map: exact or slow-scale SSA runs (Eq. 12 transport, no
mechanics) on the sweep's stripe, batched over points and seeds, and their cost."""

from __future__ import annotations

import dataclasses
from typing import Any, Sequence

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from ... import coupled
from ... import devices as dv
from ...analysis import oscillation
from ...cost import Cost, check_cost, event_rate, ssa_cost
from ...coupled import run as coupled_run
from ...driver import run_chunks
from ...errors import ParameterError
from ...io import fingerprint
from ...ssa import grow_capacity
from ...ssa.slow_scale import fast_law, law_params
from .grid import measure


# --- the stochastic tissue on the same stripe ---

# The exact SSA is chosen by default only while a point's estimated events (seeds x cells x t1
# x the steady-state event rate of the exact network) stay below this: ~10 s at the ~2e7
# events per second that one core gives at 240 cells; beyond it the slow-scale SSA, whose
# events are only the slow reactions (~400 times fewer at the Fig. 3 numbers).
EXACT_EVENTS = 2e8
# Frames of the stochastic runs per jitted call (speed only: the runs do not depend on it).
STOCH_FRAMES_PER_CHUNK = 20
# Runs (points x seeds) per vmapped stochastic batch, at most: a batch's while loops run until
# its slowest lane is done, so very wide batches wait on their busiest run.
STOCH_LANES = 32
STOCH_METRICS = ("R1", "R2", "peak_over_pi_tau", "wavelength", "correlation_length")


def choose_ssa(kinetics: Sequence, cells: int, seeds: int, t1: float) -> str:
    """The default SSA of a stochastic sweep: ``"exact"`` when every point's estimated events
    (``seeds * cells * t1 * event_rate``) are at most :data:`EXACT_EVENTS`, else
    ``"slow-scale"``."""
    most = max(event_rate(k) for k in kinetics)
    return "exact" if seeds * cells * t1 * most <= EXACT_EVENTS else "slow-scale"


def network_shape(kinetic, coupling):
    """What must agree between points that share one compiled stochastic run: the structure
    of their SSA networks (static fields, the slow-scale tables among them) at a common table
    size; points that differ only in rates (A, B, A_T, B_T, alpha) agree."""
    return jax.tree.structure(coupled.network_of(kinetic, coupling,
                                                 64 if coupling.slow_scale else None))


def stochastic_frames(setup, kinetics: Sequence, mesh, seeds: Sequence[int], t1: float,
                      save_dt: float, keep: int, *, queue_capacity: int = 64,
                      y_max: int | None = None, devices: int | None = None) -> np.ndarray:
    """x = X / omega (P, S, keep, C) of the last ``keep`` frames, spaced ``save_dt``, of the
    stochastic tissue (``setup.coupling``, static mesh) to ``t1``: one run per point (kinetic
    parameters ``kinetics``, of one :func:`network_shape`) and seed, all in one vmapped call
    per chunk of frames. Seed s is the run of :func:`jaxtissue.coupled.run_coupled` with
    ``key(s)``: the same random-phase start and lanes, whatever the other runs of the batch.
    For the slow-scale SSA x is the mean of X given the slow variable Y, ``<X|Y> / omega``
    (the value its degradation propensity uses); for the exact SSA the X count.

    The chunks run in :func:`jaxtissue.driver.run_chunks`: full queues and tables grow and
    the chunk is repeated, as in ``run_coupled``; ``queue_capacity`` and ``y_max`` are their
    start sizes (default: what the start needs, and ``default_y_max``), which do not change
    the frames. ``devices``: the runs are split over that many local devices (None: all;
    :mod:`jaxtissue.devices`), which does not change them either.
    """
    coupling, tissue = setup.coupling, setup.tissue
    per_frame = int(round(save_dt / float(tissue.dt)))
    n_frames = int(round(t1 / save_dt))
    if per_frame < 1 or abs(per_frame * float(tissue.dt) - save_dt) > 1e-9 * save_dt:
        raise ParameterError(f"save_dt must be a multiple of the mechanics step "
                             f"{float(tissue.dt):g}, got {save_dt!r}")
    if len({network_shape(k, coupling) for k in kinetics}) > 1:
        raise ParameterError("the points of one stochastic batch must share their network's "
                             "structure (see network_shape)")
    # Before any run, as run_coupled does: past the bound hopping draws a wrong law without a
    # negative count to show it.
    for k in kinetics:
        coupled.check_transport_step(mesh, k.alpha, tissue.dt)
    spread = dv.split_mesh(devices)
    runs = [(k, seed) for k in kinetics for seed in seeds]
    keys = [jax.random.split(jax.random.key(int(seed))) for _, seed in runs]
    cycles = [coupled.lone_cycle(k) for k in kinetics]
    states = [coupled.init_state(mesh, k, tissue, coupling, key[0],
                                 cycle=cycles[i // len(seeds)], queue_capacity=queue_capacity)
              for i, ((k, _), key) in enumerate(zip(runs, keys))]
    # One queue capacity and one table size for all: the runs are stacked.
    capacity = max(st.kinetics.capacity for st in states)
    states = [eqx.tree_at(lambda st: st.kinetics, st, grow_capacity(st.kinetics, capacity))
              for st in states]
    slow = {}
    if coupling.slow_scale:
        slow["y_max"] = y_max if y_max is not None else max(
            coupled.engine_type(coupling).start_tables(k, st.kinetics)
            for (k, _), st in zip(runs, states))

    # Each device runs its share of the runs (state, kinetics, networks and keys alike).
    def networks():
        return dv.shares(_stack([coupled.network_of(k, coupling, slow.get("y_max"))
                                 for k, _ in runs]), spread)

    kinetic = dv.shares(_stack([k for k, _ in runs]), spread)
    lane_keys = dv.shares(jnp.stack([k[1] for k in keys]), spread)
    net = {"network": networks()}
    n_chunks = -(-n_frames // STOCH_FRAMES_PER_CHUNK)
    n_sub = coupling.substeps(tissue)

    def length(c):          # frames of chunk c: the last one may be shorter
        return min(STOCH_FRAMES_PER_CHUNK, n_frames - c * STOCH_FRAMES_PER_CHUNK)

    def advance(shares, c):
        # Every share is dispatched before any result is read: the devices run at once.
        out = [_runs_chunk(s, k, tissue, coupling, n, key, length(c), per_frame,
                           slow.get("y_max"), n_sub)
               for s, k, n, key in zip(shares, kinetic, net["network"], lane_keys)]
        return [o[0] for o in out], [o[1:] for o in out]

    def overflow(new, out):
        # Run by run, as run_coupled checks its one run, on one host copy of the batch.
        host, recs, network = (dv.join_shares(jax.device_get(t)) for t in
                               (new, [o[0] for o in out], net["network"]))
        for r in range(len(runs)):
            model = coupled.CoupledModel.stepping(runs[r][0], tissue, coupling,
                                                  _member(network, r), slow.get("y_max"), n_sub)
            full = coupled_run._overflow(_member(host, r), _member(recs, r), model)
            if full is not None:
                return dataclasses.replace(full, where=f"run {r} (point {r // len(seeds)}, "
                                           f"seed {runs[r][1]}): {full.where}")
        return None

    def grow(shares, full):
        if full.buffer == "table":
            slow["y_max"] = max(2 * slow["y_max"], full.needed)
            net["network"] = networks()
        # A static tissue fills no tissue buffer, so no limit on the vertex rings is needed.
        # Growth does not read the rates: any run's network builds the engine.
        engine = coupled.engine_type(coupling).stepping(tissue, coupling,
                                                        _member(net["network"][0], 0),
                                                        slow.get("y_max"))
        return [_stack([coupled_run._grow(_member(s, r), full, engine, None)
                        for r in range(dv.batch_size(s))]) for s in shares]

    frames = []

    def record(start, new, out, c):
        if any(bool(np.asarray(s.negative).any()) or bool(np.asarray(s.kinetics.negative).any())
               for s in new):
            t = (c * STOCH_FRAMES_PER_CHUNK + length(c)) * save_dt
            raise ParameterError(f"a count went negative before t = {t:g}: the transport step "
                                 "dt * alpha * L is too large; lower alpha")
        frames.append(np.concatenate([np.asarray(o[1][..., 0]) for o in out])[:len(runs)])

    run_chunks(dv.shares(_stack(states), spread), n_chunks, advance, overflow=overflow,
               grow=grow, record=record, place=lambda parts: dv.place_shares(parts, spread),
               progress=False)
    x = np.concatenate(frames, axis=1)[:, n_frames - keep:]
    x = x.reshape(len(kinetics), len(seeds), *x.shape[1:])
    if not coupling.slow_scale:
        return x / np.array([float(k.omega) for k in kinetics])[:, None, None, None]
    return np.stack([np.asarray(fast_law(law_params(k, True), slow["y_max"]).mean_X)[f]
                     / float(k.omega) for k, f in zip(kinetics, x)])


def _stack(trees):
    """One tree with a leading run axis from a list of trees of one structure."""
    return jax.tree.map(lambda *a: jnp.stack(a), *trees)


def _member(tree, r: int):
    """Member ``r`` of a tree with a leading run axis."""
    return jax.tree.map(lambda a: a[r], tree)


@eqx.filter_jit
def _runs_chunk(state, kinetic, tissue, coupling, network, keys, n_frames: int,
                per_frame: int, y_max: int | None, n_sub: int):
    """``n_frames`` frames of ``per_frame`` coupled steps for every run (vmapped over the
    state, the kinetics, the network's rates and the key): the final states, the step records
    (runs, n_frames, per_frame, ...) and the counts (runs, n_frames, C, species) at the
    frames."""
    def one(st, kin, net, key):
        model = coupled.CoupledModel.stepping(kin, tissue, coupling, net, y_max, n_sub)

        def frame(s, _):
            s, rec = coupled.run_chunk(model, s, key, per_frame)
            return s, (rec, s.kinetics.counts)

        st, (recs, counts) = jax.lax.scan(frame, st, None, length=n_frames)
        return st, recs, counts

    return jax.vmap(one)(state, kinetic, network, keys)


def stochastic_points(setup, kinetics: Sequence, lattice, seeds: Sequence[int], *, t1: float,
                      window: float, save_dt: float, devices: int | None = None
                      ) -> dict[str, np.ndarray]:
    """The :data:`STOCH_METRICS` of each seed's stochastic run at each point, (P, S) each, from
    one batch of :func:`stochastic_frames` over the last ``window`` time units, measured by
    :func:`measure` (the same numbers and frames as the deterministic runs), and
    ``peak_over_pi_tau``, the angular frequency of the cells' oscillatory peak over the window
    (:func:`jaxtissue.analysis.oscillation`; NaN where there is none), over pi/tau (resolution
    2 tau / window). ``devices``:
    see :func:`stochastic_frames`."""
    nbrs, centres, box, mesh = lattice
    keep = int(round(window / save_dt))
    x = stochastic_frames(setup, kinetics, mesh, seeds, t1, save_dt, keep, devices=devices)
    ts = t1 - window + save_dt * np.arange(1, keep + 1)
    tau = float(kinetics[0].tau)
    key = fingerprint(nbrs, box, ts, tau)
    if key not in _SEED_MEASURES:
        def one(xs):
            m = measure(ts, xs, tau, nbrs, centres, box, mesh)
            osc = oscillation(xs.T, save_dt)
            m["peak_over_pi_tau"] = jnp.where(osc.code == 0, osc.omega / (np.pi / tau), jnp.nan)
            return {k: m[k] for k in STOCH_METRICS}

        _SEED_MEASURES[key] = jax.jit(jax.vmap(one))
    out = _SEED_MEASURES[key](jnp.asarray(x.reshape(-1, *x.shape[2:]), jnp.float32))
    return {k: np.asarray(v, float).reshape(x.shape[:2]) for k, v in out.items()}


# The vmapped measures of the seeds, by lattice and frame times.
_SEED_MEASURES: dict[str, Any] = {}


def _stochastic_points_of(base, axes, cells: int, n_seeds: int, t1: float, ssa: str | None):
    """The points of the stochastic part of a sweep: their values ({name: value} each), their
    kinetics and the SSA method they run with."""
    grids = np.meshgrid(*[a.values for a in axes], indexing="ij")
    flat = [{a.name: g.ravel()[i].item() for a, g in zip(axes, grids)}
            for i in range(grids[0].size)]
    kinetics = [base.replace(**v) for v in flat]
    return flat, kinetics, ssa or choose_ssa(kinetics, cells, n_seeds, t1)


def check_stochastic_cost(base, axes, cells: int, n_seeds: int, t1: float, dt: float,
                          ssa: str | None) -> None:
    """Announce the stochastic part's events and its time on this machine, or refuse it above
    the limit (:func:`jaxtissue.cost.check_cost`), before the sweep starts: the events of
    every point's seeds at its own steady state, at the rate of the engine measured on one
    batch's lanes (the base point)."""
    _, kinetics, method = _stochastic_points_of(base, axes, cells, n_seeds, t1, ssa)
    slow = method == "slow-scale"
    lanes = min(max(1, STOCH_LANES // n_seeds), len(kinetics)) * n_seeds * cells   # a batch's
    one = ssa_cost(base, lanes, t1, dt, slow_scale=slow)
    work = sum(event_rate(k, slow) for k in kinetics) * n_seeds * cells * t1
    check_cost(f"the stochastic part of the sweep ({len(kinetics)} points x {n_seeds} seeds, "
               f"{cells} cells, t1 = {t1:g}, {method} SSA)", Cost(work, one.unit, one.rate),
               None, "use fewer `stochastic_seeds` or points, `ssa`='slow-scale', a smaller "
               "tissue or `t1`")
