"""The floor for the throughput figures: a plain Warp DEM step of the naive kind.

    python benchmarks/naive_warp.py --device cuda:0 --side 100
    python benchmarks/naive_warp.py --device cpu --side 30

The settled bed of ``bed.py`` (same positions, radii and hooke stiffness, dt = 1e-5 s) stepped
by the simplest correct GPU DEM code one writes first with Warp: every step rebuilds a
``wp.HashGrid`` (cell width 2 r_max) and one kernel per sphere queries it, sums linear
spring-dashpot normal forces (no tangential history, no friction, no rotation: 3 DOF) and
the five box planes, and integrates with the same leapfrog; state in separate ``x`` and ``v``
arrays, double-buffered. Nothing is skipped between steps (no skin, no lists), so it is
always valid and its cost is the hash-grid build plus a 27-cell query per sphere and step.

wdem's settled-bed figure (``throughput.py``: friction with history and rolling resistance,
rebuilds only when a sphere has moved half a skin) is compared against this floor in
``RESULTS.md``. On CUDA the loop is captured in a graph of 20 steps when the driver allows
it (the launch latency is then not part of the floor either).
"""

from __future__ import annotations

import argparse
import statistics
import time

import numpy as np
import warp as wp

from bed import hooke_kn, settled_bed_cached
from records import append_jsonl


@wp.kernel
def naive_step(
    grid: wp.uint64, x: wp.array(dtype=wp.vec3), v: wp.array(dtype=wp.vec3), r: wp.array(dtype=float),
    inv_m: wp.array(dtype=float), kn: float, cn: float, r_max: float, box: float, g: wp.vec3, dt: float,
    x_out: wp.array(dtype=wp.vec3), v_out: wp.array(dtype=wp.vec3),
):
    i = wp.tid()
    xi = x[i]
    vi = v[i]
    ri = r[i]
    f = wp.vec3(0.0)
    query = wp.hash_grid_query(grid, xi, 2.0 * r_max)
    j = int(0)
    while wp.hash_grid_query_next(query, j):
        if j != i:
            d = xi - x[j]
            dist = wp.length(d)
            overlap = ri + r[j] - dist
            if overlap > 0.0 and dist > 0.0:
                nrm = d / dist
                vn = wp.dot(vi - v[j], nrm)
                f += wp.max(kn * overlap - cn * vn, 0.0) * nrm
    # the five planes of the box (floor and four sides)
    for q in range(5):
        nrm = wp.vec3(0.0, 0.0, 1.0)
        off = 0.0
        if q == 1:
            nrm = wp.vec3(1.0, 0.0, 0.0)
        if q == 2:
            nrm = wp.vec3(-1.0, 0.0, 0.0)
            off = -box
        if q == 3:
            nrm = wp.vec3(0.0, 1.0, 0.0)
        if q == 4:
            nrm = wp.vec3(0.0, -1.0, 0.0)
            off = -box
        overlap = ri - (wp.dot(xi, nrm) + off)
        if overlap > 0.0:
            f += wp.max(kn * overlap - cn * wp.dot(vi, nrm), 0.0) * nrm
    vn_ = vi + dt * (f * inv_m[i] + g)
    v_out[i] = vn_
    x_out[i] = xi + dt * vn_


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--device", default="cpu")
    ap.add_argument("--side", type=int, default=30, help="SIDE^3 spheres")
    ap.add_argument("--steps", type=int, default=1000)
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--settle", type=float, default=None, help="settling time [s] (default 0.4 s x max(1, SIDE / 30))")
    ap.add_argument("--json", default=None, help="append the result as one JSON line to this file")
    ap.add_argument("--bed-cache", default=None,
                    help="an .npz to reuse the settled bed from (throughput.py --bed-cache writes the same file)")
    args = ap.parse_args(argv)
    wp.config.quiet = True
    wp.init()
    device = wp.get_device(args.device)
    settle = args.settle if args.settle is not None else 0.4 * max(1.0, args.side / 30.0)
    x0, rad, box, v0, _ = settled_bed_cached(args.side, args.device, settle, 0.01, args.bed_cache)
    n = len(rad)
    rho = 2500.0
    mass = 4.0 / 3.0 * np.pi * rad**3 * rho
    kn = hooke_kn()
    m_med = float(np.median(mass))
    cn = 2.0 * 0.215 * np.sqrt(0.5 * m_med * kn)  # NDAMP 0.215 of the median pair's critical damping
    r_max = float(rad.max())
    dt = 1e-5
    with wp.ScopedDevice(device):
        xs = [wp.array(x0.astype(np.float32), dtype=wp.vec3), wp.empty(n, dtype=wp.vec3)]
        vs = [wp.array(v0.astype(np.float32), dtype=wp.vec3), wp.empty(n, dtype=wp.vec3)]
        r = wp.array(rad.astype(np.float32), dtype=float)
        inv_m = wp.array((1.0 / mass).astype(np.float32), dtype=float)
        dims = int(min(256, max(8, round(2.0 * n ** (1.0 / 3.0)))))
        grid = wp.HashGrid(dims, dims, dims)
        g = wp.vec3(0.0, 0.0, -9.81)

        def one(k):
            a, b = k % 2, 1 - k % 2
            grid.build(xs[a], 2.0 * r_max)
            wp.launch(naive_step, n, [grid.id, xs[a], vs[a], r, inv_m, float(kn), float(cn), r_max, float(box), g,
                                      dt, xs[b], vs[b]])

        graph = None
        if device.is_cuda:
            try:
                with wp.ScopedCapture(force_module_load=True) as cap:
                    for k in range(20):
                        one(k)
                graph = cap.graph
            except Exception:  # noqa: BLE001 - a driver that cannot capture the build: plain launches
                graph = None

        def run(steps):
            if graph is not None:
                for _ in range(steps // 20):
                    wp.capture_launch(graph)
            else:
                for k in range(steps):
                    one(k)

        run(40)
        wp.synchronize_device(device)
        rates = []
        for _ in range(args.repeat):
            t = time.perf_counter()
            run(args.steps)
            wp.synchronize_device(device)
            rates.append(n * args.steps / (time.perf_counter() - t))
        finite = bool(np.all(np.isfinite(xs[0].numpy())))
    res = {"benchmark": "naive_warp", "device": str(device), "device_name": device.name, "n": n,
           "steps": args.steps, "graph": graph is not None, "particle_steps_per_s": statistics.median(rates),
           "rates": rates, "finite": finite, "settle_s": settle, "date": time.strftime("%Y-%m-%d")}
    print(f"naive Warp step on {device.name}: N={n}: {res['particle_steps_per_s']:.3e} particle-steps/s "
          f"(graph {res['graph']}, state finite {finite})")
    append_jsonl(args.json, res)
    return res


if __name__ == "__main__":
    main()
