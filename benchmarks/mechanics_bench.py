"""jaxtissue's vertex-model mechanics against tyssue's, side by side.

Both tools get the same sheet of 1560 unit hexagons (24 rows x 65) with the energy of Eq. 1,
E = 1/2 sum_cells (kappa L^2 + eta (S - S0)^2): in tyssue the effectors FaceContractility
(contractility = kappa) and FaceAreaElasticity (area_elasticity = eta, prefered_area = S0).
The sheet is an open patch (tyssue's periodic boundaries take face centroids from wrapped
coordinates, which is wrong for the cells across the seam): the 24 x 66 stripe without the
column of cells that straddles its seam. Vertices are jittered so that every force is nonzero.

1. Equality, in float64: energy and forces of both tools, relative differences.
2. Timing at 1560 cells: one force evaluation, and one Euler step of Eq. 2 (threshold F0, Gaussian
   random force; tyssue: a hand-written step from its gradient, then its geometry update).
   jaxtissue: one jitted call (with its dispatch), and the cost per step inside a jitted scan,
   with its step guard on (the default; tyssue's step has none) and off. The headline ratios
   compare float64 with float64 (tyssue computes in float64); jaxtissue's float32 is shown
   beside them. Compile times (first call minus a warm call) are printed apart.
3. Scaling: jaxtissue's step for 1560, 15600 and 156000 cells (more rows), time per step and
   peak memory (XLA's buffer sizes of the compiled step; peak RSS of a fresh process per size),
   and tyssue's where it is affordable.

The first line says the CPUs the process may use and XLA_FLAGS: XLA's intra-op threads follow
the CPUs visible, so ``taskset -c 1`` gives one core and one thread to both tools.

    bash benchmarks/setup_mechanics.sh
    benchmarks/.bench-env-mech/bin/python benchmarks/mechanics_bench.py
    taskset -c 1 benchmarks/.bench-env-mech/bin/python benchmarks/mechanics_bench.py
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import subprocess
import sys
import time

import jax
import jax.numpy as jnp
import numpy as np

from jaxtissue import TissueParams
from jaxtissue.tissue import Mesh, energy, forces, from_polygons, mechanics_step, stripe

from _record import Tables, add_json_option


def open_patch(rows: int, cols: int, jitter: float, seed: int = 0) -> tuple[np.ndarray, list]:
    """Vertices and CCW rings of an open rows x cols patch of unit hexagons (jittered)."""
    full = stripe(rows, cols + 1, "free")
    pos = np.asarray(full.vertices, dtype=np.float64)
    ring = np.asarray(full.cell_vertices)[:, :6]
    span = np.ptp(pos[ring][..., 0], axis=1)
    keep = ring[span < 0.5 * float(full.box[0])]  # drop the column across the seam
    used, inverse = np.unique(keep, return_inverse=True)
    rng = np.random.default_rng(seed)
    return pos[used] + jitter * rng.standard_normal((len(used), 2)), inverse.reshape(keep.shape)


def jax_mesh(vertices, rings) -> Mesh:
    return from_polygons(vertices, rings, k_max=10)


def tyssue_sheet(vertices, rings, params):
    import pandas as pd
    from tyssue import PlanarGeometry, Sheet
    from tyssue.dynamics import effectors, model_factory

    n = rings.shape[1]
    ds = {"vert": pd.DataFrame(vertices, columns=["x", "y"]),
          "edge": pd.DataFrame({"srce": rings.ravel(), "trgt": np.roll(rings, -1, axis=1).ravel(),
                                "face": np.repeat(np.arange(len(rings)), n)}),
          "face": pd.DataFrame(index=np.arange(len(rings)))}
    sheet = Sheet("bench", ds, coords=["x", "y"])
    model = model_factory([effectors.FaceContractility, effectors.FaceAreaElasticity],
                          effectors.FaceAreaElasticity)
    sheet.update_specs(model.specs, reset=True)
    sheet.face_df["contractility"] = float(params.kappa)
    sheet.face_df["area_elasticity"] = float(params.eta)
    sheet.face_df["prefered_area"] = float(params.S0)
    PlanarGeometry.update_all(sheet)
    return sheet, model, PlanarGeometry


def tyssue_force(sheet, model, geom):
    """-dE/dR per vertex (V, 2) after a geometry update: tyssue's 'one force evaluation'."""
    geom.update_all(sheet)
    return -model.compute_gradient(sheet).loc[sheet.vert_df.index].to_numpy()


def tyssue_step(sheet, model, geom, params, rng, pinned):
    """One explicit Euler step of Eq. 2 by hand from tyssue's gradient."""
    f = tyssue_force(sheet, model, geom)
    f += float(params.noise) * rng.standard_normal(f.shape)
    moving = (np.sum(f * f, axis=1) > float(params.F0) ** 2) & ~pinned
    sheet.vert_df.loc[moving, ["x", "y"]] += float(params.dt) * f[moving]


def median_time(fn, repeats: int, warmup: int = 1) -> float:
    for _ in range(warmup):
        fn()
    out = []
    for _ in range(repeats):
        t = time.perf_counter()
        fn()
        out.append(time.perf_counter() - t)
    return float(np.median(out))


def jax_timings(mesh: Mesh, params: TissueParams, repeats: int, scan_steps: int,
                guard_off: bool = False) -> dict:
    """Seconds of a force call, a step call, a step inside a scan (and, with ``guard_off``,
    inside a scan of steps with the guard off), the scan's compile time, XLA's bytes."""
    key = jax.random.key(0)
    force = jax.jit(forces)
    step = jax.jit(mechanics_step)

    def scan_of(p):
        @jax.jit
        def scan(m):
            def body(c, t):
                return mechanics_step(c, p, jax.random.fold_in(key, t)), None
            return jax.lax.scan(body, m, jnp.arange(scan_steps))[0].vertices
        return scan

    scan = scan_of(params)
    t0 = time.perf_counter()
    scan(mesh).block_until_ready()
    first = time.perf_counter() - t0
    out = dict(force=median_time(lambda: force(mesh, params).block_until_ready(), repeats),
               step=median_time(lambda: step(mesh, params, key).vertices.block_until_ready(),
                                repeats))
    t_scan = median_time(lambda: scan(mesh).block_until_ready(), max(3, repeats // 10), 0)
    out["scan_step"] = t_scan / scan_steps
    out["compile"] = first - t_scan
    if guard_off:
        off = scan_of(params.replace(step_guard=False))
        out["scan_step_off"] = median_time(lambda: off(mesh).block_until_ready(),
                                           max(3, repeats // 10)) / scan_steps
    mem = step.lower(mesh, params, key).compile().memory_analysis()
    out["bytes"] = None
    if mem is not None:
        out["bytes"] = (mem.argument_size_in_bytes + mem.output_size_in_bytes
                        + mem.temp_size_in_bytes - mem.alias_size_in_bytes)
    return out


def equality(rows, cols, params):
    with jax.enable_x64(True):
        verts, rings = open_patch(rows, cols, jitter=0.05)
        mesh = jax_mesh(verts, rings)
        e_j = float(energy(mesh, params))
        f_j = np.asarray(forces(mesh, params), dtype=np.float64)
    sheet, model, geom = tyssue_sheet(verts, rings, params)
    e_t = float(model.compute_energy(sheet))
    f_t = tyssue_force(sheet, model, geom)
    rel_e = abs(e_j - e_t) / abs(e_t)
    rel_f = float(np.max(np.linalg.norm(f_j - f_t, axis=1)) / np.max(np.linalg.norm(f_t, axis=1)))
    return len(rings), e_j, e_t, rel_e, rel_f


def worker(rows: int, cols: int, repeats: int, scan_steps: int, with_tyssue: bool) -> dict:
    """One size in a fresh process: timings in float32 and float64, and peak memory."""
    params = TissueParams()
    verts, rings = open_patch(rows, cols, jitter=0.05)
    out = dict(cells=len(rings))
    first = rows * cols <= 2000
    out["f32"] = jax_timings(jax_mesh(verts.astype(np.float32), rings), params, repeats,
                             scan_steps, guard_off=first)
    with jax.enable_x64(True):
        out["f64"] = jax_timings(jax_mesh(verts, rings), params, repeats, scan_steps,
                                 guard_off=first)
    out["jax_rss_mb"] = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    if with_tyssue:
        sheet, model, geom = tyssue_sheet(verts, rings, params)
        rng = np.random.default_rng(0)
        pinned = np.zeros(len(verts), bool)
        t_repeats = max(3, repeats // 10)
        out["ty_force"] = median_time(lambda: tyssue_force(sheet, model, geom), t_repeats)
        out["ty_step"] = median_time(lambda: tyssue_step(sheet, model, geom, params, rng, pinned),
                                     t_repeats)
        out["rss_mb"] = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    return out


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rows", type=int, nargs="+", default=[24, 240, 2400],
                    help="rows of the patches of the scaling table (x 65 columns)")
    ap.add_argument("--cols", type=int, default=65)
    ap.add_argument("--tyssue-max-cells", type=int, default=20000,
                    help="time tyssue only up to this many cells (default 20000)")
    ap.add_argument("--repeats", type=int, default=50)
    ap.add_argument("--scan-steps", type=int, default=50)
    ap.add_argument("--worker", type=int, default=None, help=argparse.SUPPRESS)
    add_json_option(ap)
    args = ap.parse_args()
    if args.worker is not None:
        with_ty = args.worker * args.cols <= args.tyssue_max_cells
        print(json.dumps(worker(args.worker, args.cols, args.repeats, args.scan_steps, with_ty)))
        return

    cpus = sorted(os.sched_getaffinity(0))
    print(f"jax {jax.__version__} on {jax.devices()[0].device_kind}; CPUs usable: {cpus} "
          f"(XLA's intra-op threads follow them); XLA_FLAGS={os.environ.get('XLA_FLAGS', '')!r}; "
          f"load average {os.getloadavg()[0]:.1f}")
    params = TissueParams()
    n, e_j, e_t, rel_e, rel_f = equality(args.rows[0], args.cols, params)
    print(f"\nequality ({n} cells, float64, jittered): energy jaxtissue {e_j:.12g}, "
          f"tyssue {e_t:.12g}, relative difference {rel_e:.2e}; "
          f"forces max |dF| / max |F| = {rel_f:.2e}")

    rows = []
    for r in args.rows:
        cmd = [sys.executable, __file__, "--worker", str(r), "--cols", str(args.cols),
               "--repeats", str(args.repeats if r * args.cols < 100000 else 5),
               "--scan-steps", str(args.scan_steps if r * args.cols < 100000 else 5),
               "--tyssue-max-cells", str(args.tyssue_max_cells)]
        res = subprocess.run(cmd, capture_output=True, text=True, check=True)
        rows.append(json.loads(res.stdout.strip().splitlines()[-1]))

    first = rows[0]
    ty_f, ty_s = first["ty_force"], first["ty_step"]

    def line(what, ty, key):
        a, b = first["f64"][key], first["f32"][key]
        return (f"  {what}: tyssue {1e3 * ty:.2f} ms; jaxtissue float64 {1e3 * a:.3f} ms, "
                f"ratio {ty / a:.0f}x (float32 {1e3 * b:.3f} ms, {ty / b:.0f}x)")

    print(f"\nat {first['cells']} cells (tyssue float64; median times; headline: float64 "
          "against float64):")
    tables = Tables(args.json)
    tables.table("headline", f"{first['cells']} cells, median times; ratio = tyssue / jaxtissue",
                 ["what", "tyssue", "jaxtissue float64 (float32)", "ratio float64 (float32)"],
                 precision="jaxtissue float64 and float32; tyssue float64")
    for what, ty, key in (("force evaluation", ty_f, "force"),
                          ("Euler step, one jitted call", ty_s, "step"),
                          ("Euler step in a scan, guard off", ty_s, "scan_step_off"),
                          ("Euler step in a scan, guard on", ty_s, "scan_step")):
        a, b = first["f64"][key], first["f32"][key]
        tables.row("headline", what, f"{1e3 * ty:.3g} ms", f"{1e3 * a:.3g} ms ({1e3 * b:.3g} ms)",
                   f"{ty / a:.0f}x ({ty / b:.0f}x)")
    tables.row("headline", "compile time of the scan", "",
               f"{first['f64']['compile']:.2g} s ({first['f32']['compile']:.2g} s)", "")
    print(line("force evaluation", ty_f, "force"))
    print(line("Euler step (one call)", ty_s, "step"))
    print(line("Euler step (in a jitted scan, guard on)", ty_s, "scan_step"))
    print(line("Euler step (in a jitted scan, guard off)", ty_s, "scan_step_off"))
    print(f"  compile time of the scan: float64 {first['f64']['compile']:.2f} s, "
          f"float32 {first['f32']['compile']:.2f} s (not in the times above)")

    print("\nscaling (time per Euler step, ms, float64 / float32; memory: XLA buffers of the "
          "float64 step, peak RSS of the process):")
    print(f"{'cells':>8} {'jax call':>15} {'jax scan':>15} {'us/cell f64':>11} {'XLA MB':>7} "
          f"{'RSS MB':>7} {'tyssue':>9} {'ratio f64 scan':>14}")
    tables.table("scaling", "time per Euler step, ms, float64 / float32",
                 ["cells", "jax call", "jax scan", "us/cell f64", "XLA MB", "RSS MB", "tyssue ms",
                  "ratio f64 scan"], precision="float64 / float32")
    for row in rows:
        ty = row.get("ty_step")
        ty_ms = "" if ty is None else f"{1e3 * ty:.1f}"
        ratio = "" if ty is None else f"{ty / row['f64']['scan_step']:.0f}x"
        d, f = row["f64"], row["f32"]
        print(f"{row['cells']:>8} {1e3 * d['step']:>7.3f}/{1e3 * f['step']:<7.3f} "
              f"{1e3 * d['scan_step']:>7.3f}/{1e3 * f['scan_step']:<7.3f} "
              f"{1e6 * d['scan_step'] / row['cells']:>11.3f} "
              f"{(d['bytes'] or 0) / 2**20:>7.1f} {row['jax_rss_mb']:>7.0f} "
              f"{ty_ms:>9} {ratio:>14}")
        tables.row("scaling", row["cells"], f"{1e3 * d['step']:.3f} / {1e3 * f['step']:.3f}",
                   f"{1e3 * d['scan_step']:.3f} / {1e3 * f['scan_step']:.3f}",
                   round(1e6 * d["scan_step"] / row["cells"], 3),
                   round((d["bytes"] or 0) / 2**20, 1), round(row["jax_rss_mb"]), ty_ms, ratio)
    tables.write()


if __name__ == "__main__":
    # A benchmark owns its process: the setting the command uses (one pinned core, no
    # intra-op threads), before the first jax array.
    import jaxtissue

    jaxtissue.configure_cpu()
    main()
