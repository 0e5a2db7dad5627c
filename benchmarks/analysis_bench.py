"""Cost of the analysis outputs: ``sim.contacts()`` and ``coarse_grain`` onto a grid, against N.

The bed of ``benchmarks/bed.py`` (SIDE^3 spheres on a jittered lattice, dropped for a short
settle so that the contacts are those of a packed bed) at several sizes; for each, the median
wall time of ``sim.contacts()`` (the gather kernels, the count read and the host copy) and of
``coarse_grain(sim, Grid(..., (G, G, G)), width=r)`` with the contact stress (its contacts given,
so the two are timed apart). ``--mesh-floor``: the floor is a mesh wall of 2 x 16^2 triangles
instead of the plane, so ``sim.contacts()`` also runs the wall kernel's two gather modes (and the
step time is reported beside it). ``--fabric`` also times ``coarse_grain(..., fabric=True)``.
``--baseline FILE``: the ``coarse.py`` of another tree (``git show REV:src/wdem/analysis/coarse.py >
FILE``) is timed against this one on the same bed and grid, alternating baseline, this, ``--repeats``
times, with the largest difference of the contact stress and the density.
Writes a JSON record with ``--out``.

``--bed-cache FILE``: the bed is settled for ``--settle`` s once with ``bed.settled_bed_cached``
(the lattice dropped at dt = 1e-4 s, friction 0.5) and kept in FILE (.npz); the timed simulation is
built from the settled positions and velocities and stepped for 0.01 s so that its tangential
contact histories exist. Without it the lattice is dropped for ``--settle`` s in the timed
simulation itself (on the CPU keep it short; 0.05 s leaves the lattice barely in contact).

    python benchmarks/analysis_bench.py --device cpu --sides 10 14 18 22 --settle 0.3
    python benchmarks/analysis_bench.py --device cuda:0 --sides 100 --grid 100 --settle 1.3333 \
        --bed-cache bed100_analysis.npz --fabric --out analysis_cuda.json
"""

import argparse
import json
import statistics
import sys
import time
from pathlib import Path

import numpy as np
import warp as wp

import wdem

sys.path.insert(0, str(Path(__file__).resolve().parent))
from bed import R, bed_scene, lattice, settled_bed_cached  # noqa: E402

from wdem.analysis import Grid, coarse_grain  # noqa: E402


def load_baseline(path: str):
    """Import another tree's ``coarse.py`` as a module of its own."""
    import importlib.util

    spec = importlib.util.spec_from_file_location("coarse_baseline", path)
    mod = importlib.util.module_from_spec(spec)
    sys.modules["coarse_baseline"] = mod  # dataclasses look their module up
    spec.loader.exec_module(mod)
    return mod


def timed(fn, device, repeats):
    """Median wall time of ``repeats`` calls after a warm-up (``repeats = 0``: one call, no warm-up)."""
    if repeats == 0:
        wp.synchronize_device(device)
        t0 = time.perf_counter()
        out = fn()
        wp.synchronize_device(device)
        return time.perf_counter() - t0, out
    out = fn()  # warm-up (kernel load)
    times = []
    for _ in range(repeats):
        wp.synchronize_device(device)
        t0 = time.perf_counter()
        out = fn()
        wp.synchronize_device(device)
        times.append(time.perf_counter() - t0)
    return statistics.median(times), out


def floor_mesh(box: float, cells: int):
    """A square grid of 2 cells^2 triangles at z = 0, a little wider than the box."""
    u = np.linspace(-0.01, box + 0.01, cells + 1)
    gx, gy = np.meshgrid(u, u, indexing="ij")
    v = np.stack([gx.ravel(), gy.ravel(), np.zeros(gx.size)], axis=1)
    k = (np.arange(cells)[:, None] * (cells + 1) + np.arange(cells)[None, :]).ravel()
    f = np.concatenate([np.stack([k, k + cells + 1, k + cells + 2], 1), np.stack([k, k + cells + 2, k + 1], 1)])
    return v, f


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--device", default="cpu")
    ap.add_argument("--sides", type=int, nargs="+", default=[10, 14, 18, 22], help="bed sides (N = side^3)")
    ap.add_argument("--grid", type=int, default=None, help="voxels per axis (default: side)")
    ap.add_argument("--settle", type=float, default=0.05, help="settling time before timing [s]")
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--mesh-floor", action="store_true", help="floor as a mesh wall (wall contacts gathered)")
    ap.add_argument("--bed-cache", default=None,
                    help="settle each bed once and keep it in this .npz (one side per file: with several "
                         "sides, the side is put before the suffix)")
    ap.add_argument("--fabric", action="store_true", help="also time coarse_grain with the fabric tensor")
    ap.add_argument("--baseline", default=None, help="a coarse.py of another tree, timed against this one")
    ap.add_argument("--out", default=None, help="JSON record")
    args = ap.parse_args(argv)
    base = load_baseline(args.baseline) if args.baseline else None
    rows = []
    for side in args.sides:
        t0 = time.perf_counter()
        if args.bed_cache:
            cache = args.bed_cache
            if len(args.sides) > 1:
                p = Path(cache)
                cache = str(p.with_name(f"{p.stem}_{side}{p.suffix or '.npz'}"))
            x, rad, box, v, w = settled_bed_cached(side, args.device, args.settle, 0.0, cache)
            scene = bed_scene(x, rad, box, velocities=v, angular_velocities=w)
        else:
            x, rad, box = lattice(side)
            scene = bed_scene(x, rad, box)
        if args.mesh_floor:
            scene.planes.pop(0)  # the floor plane (bed_scene adds it first)
            scene.add_mesh(floor_mesh(box, 16), coupling=wdem.SurfaceCoupling(contact=scene.contact))
        sim = scene.build(device=args.device, dt=1e-4)
        sim.run(0.01 if args.bed_cache else args.settle)
        t_prep = time.perf_counter() - t0
        t_c, net = timed(sim.contacts, sim.device, args.repeats)
        t_s, _ = timed(lambda: sim.step(1), sim.device, args.repeats)
        g = args.grid or side
        grid = Grid((0.0, 0.0, 0.0), (box, box, box), (g, g, g))
        t_g, _ = timed(lambda: coarse_grain(sim, grid, R, contacts=net), sim.device, args.repeats)
        row = {"side": side, "n": sim.n, "contacts": len(net), "wall_contacts": int(np.sum(net.j < -sim.n_planes)),
               "grid": g, "contacts_s": t_c, "step_s": t_s, "coarse_s": t_g,
               "contacts_ns_per_sphere": 1e9 * t_c / sim.n, "coarse_ns_per_sphere": 1e9 * t_g / sim.n,
               "settle_s": args.settle, "bed_cache": bool(args.bed_cache), "prepare_s": t_prep}
        fab = ""
        if base is not None:
            bgrid = base.Grid(grid.lo, grid.hi, grid.shape)
            base.coarse_grain(sim, bgrid, R, contacts=net)  # warm-up (kernel load)
            t_old, t_new = [], []
            for _ in range(args.repeats):
                t, a = timed(lambda: base.coarse_grain(sim, bgrid, R, contacts=net), sim.device, 0)
                t_old.append(t)
                t, b = timed(lambda: coarse_grain(sim, grid, R, contacts=net), sim.device, 0)
                t_new.append(t)
            diff = {f: float(np.abs(getattr(a, f) - getattr(b, f)).max() / max(np.abs(getattr(a, f)).max(), 1e-300))
                    for f in ("density", "contact_stress")}
            row.update(baseline_s=t_old, this_s=t_new, baseline_rel_diff=diff)
            print(f"baseline {[round(1e3 * t, 1) for t in t_old]} ms, this {[round(1e3 * t, 1) for t in t_new]} ms, "
                  f"this / baseline {statistics.median(t_new) / statistics.median(t_old):.3f}; "
                  f"largest differences {diff}", flush=True)
        if args.fabric:
            t_f, _ = timed(lambda: coarse_grain(sim, grid, R, contacts=net, fabric=True), sim.device, args.repeats)
            row["coarse_fabric_s"] = t_f
            fab = f"  with fabric {1e3 * t_f:9.2f} ms"
        rows.append(row)
        print(f"N = {sim.n:>9d}  contacts {len(net):>9d}  sim.contacts() {1e3 * t_c:9.2f} ms  "
              f"step {1e3 * t_s:9.2f} ms  "
              f"coarse_grain {g}^3 {1e3 * t_g:9.2f} ms{fab}  ({row['contacts_ns_per_sphere']:.0f}, "
              f"{row['coarse_ns_per_sphere']:.0f} ns/sphere; bed ready in {t_prep:.0f} s)", flush=True)
    if len(rows) >= 2:
        n = np.array([r["n"] for r in rows], float)
        for key in ("contacts_s", "coarse_s"):
            slope = np.polyfit(np.log(n), np.log([r[key] for r in rows]), 1)[0]
            print(f"{key}: time ~ N^{slope:.2f}")
    rec = {"device": str(wp.get_device(args.device)), "rows": rows}
    if args.out:
        Path(args.out).write_text(json.dumps(rec, indent=1))
    return rec


if __name__ == "__main__":
    main()
