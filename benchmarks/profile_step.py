"""Where a step's time goes on a CUDA device: GPU time per kernel, memset and copy.

    python benchmarks/profile_step.py --device cuda:0 --case bed --side 100
    python benchmarks/profile_step.py --device cuda:0 --case silo --n 100000 --triangles 10000

Builds the settled bed of ``bed.py`` (``--case bed``, friction, history and rolling FRICR =
0.01) or the mesh silo of ``silo.py`` (``--case silo``), steps it with CUDA graphs for a
warm-up, then steps ``--steps`` more without graphs under Warp's activity timing
(``wp.timing_begin``: CUDA events around every kernel launch, memset and copy; a graph-less
step also reads the rebuild flag on the host, so the wall time of this phase is not the
step rate). Reported per step: GPU time of each activity (summed over launches, averaged
over the steps), its share, and the sum, next to the wall time per step of the same number
of steps replayed in graphs. The difference between the sum and the graph wall time is
what launch latency and gaps between kernels cost.

One step kernel under Nsight Compute, with its source view (``--lineinfo``; ``--profiler-range``
limits the profiler to the graph-less steps):

    ncu --profile-from-start off --kernel-name regex:locals__step_ --launch-count 1 \
        --section WarpStateStats --section SourceCounters --import-source yes -o step \
        python benchmarks/profile_step.py --case bed --side 100 --order morton --steps 3 \
        --lineinfo --profiler-range
"""

from __future__ import annotations

import argparse
import collections
import time

import warp as wp

from records import append_jsonl


def _driver():
    """The CUDA driver library (for cuProfilerStart/Stop on the current context, which Warp made)."""
    import ctypes

    return ctypes.CDLL("libcuda.so.1")


def build(args):
    if args.case == "bed":
        from bed import bed_scene, settled_bed_cached

        settle = args.settle if args.settle is not None else 0.4 * max(1.0, args.side / 30.0)
        x, rad, box, v, w = settled_bed_cached(args.side, args.device, settle, 0.01, args.bed_cache)
        if args.order == "morton":
            import wdem

            idx = wdem.spatial_order(x, cell=2.0 * float(rad.max()))
            x, rad, v, w = x[idx], rad[idx], v[idx], w[idx]
        return bed_scene(x, rad, box, velocities=v, angular_velocities=w, fricr=0.01,
                         scheme=args.scheme).build(device=args.device, dt=1e-5)
    from silo import silo_scene

    scene, _ = silo_scene(args.n, args.triangles)
    sim = scene.build(device=args.device, dt=1e-4)
    sim.run(args.settle if args.settle is not None else 0.3)
    state = (sim.positions(), sim.velocities(), sim.angular_velocities())
    scene, _ = silo_scene(args.n, args.triangles, state=state)
    return scene.build(device=args.device, dt=1e-5)


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--device", default="cuda:0")
    ap.add_argument("--case", default="bed", choices=["bed", "silo"])
    ap.add_argument("--side", type=int, default=100, help="bed: SIDE^3 spheres")
    ap.add_argument("--n", type=int, default=100_000, help="silo: spheres")
    ap.add_argument("--triangles", type=int, default=10_000, help="silo: triangles")
    ap.add_argument("--settle", type=float, default=None, help="settling time [s] (bed: 0.4 s x SIDE / 30)")
    ap.add_argument("--steps", type=int, default=200)
    ap.add_argument("--bed-cache", default=None, help="bed: settle once, keep the bed in this .npz (bed.py)")
    ap.add_argument("--scheme", default="resolved", choices=["resolved", "plain"], help="bed: the contact scheme")
    ap.add_argument("--order", default="lattice", choices=["lattice", "morton"],
                    help="bed: the spheres listed as the lattice made them or in wdem.spatial_order's Z-order")
    ap.add_argument("--lineinfo", action="store_true",
                    help="compile the kernels with line information (wp.config.lineinfo), for a profiler's source view")
    ap.add_argument("--profiler-range", action="store_true",
                    help="mark the graph-less steps as the CUDA profiler's range (cuProfilerStart/Stop), for "
                         "`ncu --profile-from-start off` or `nsys --capture-range=cudaProfilerApi`")
    ap.add_argument("--json", default=None, help="append the result as one JSON line to this file")
    args = ap.parse_args(argv)
    wp.config.quiet = True
    if args.lineinfo:
        wp.config.lineinfo = True
    wp.init()
    if not wp.get_device(args.device).is_cuda:
        raise SystemExit("profile_step.py times CUDA activities: pass a CUDA --device")
    sim = build(args)
    sim.step(200)  # compilation, first rebuilds, graph capture
    wp.synchronize_device(sim.device)
    b0 = sim.stats().list_builds
    t = time.perf_counter()
    sim.step(args.steps)
    wp.synchronize_device(sim.device)
    graph_step = (time.perf_counter() - t) / args.steps
    builds = sim.stats().list_builds - b0

    sim.use_graph = False
    sim.invalidate_graph()
    sim.step(2)
    cuda = _driver() if args.profiler_range else None
    if cuda is not None:
        wp.synchronize_device(sim.device)
        cuda.cuProfilerStart()
    wp.timing_begin(cuda_filter=wp.TIMING_KERNEL | wp.TIMING_MEMSET | wp.TIMING_MEMCPY)
    sim.step(args.steps)
    results = wp.timing_end()
    if cuda is not None:
        wp.synchronize_device(sim.device)
        cuda.cuProfilerStop()
    per = collections.defaultdict(float)
    calls = collections.Counter()
    for r in results:
        name = r.name.replace("forward kernel ", "").replace("make_", "")
        per[name] += r.elapsed / args.steps  # ms per step
        calls[name] += 1
    total = sum(per.values())
    rows = sorted(per.items(), key=lambda kv: -kv[1])
    print(f"{args.case} on {sim.device.name}: {sim.n} spheres, {builds} list builds in {args.steps} graph steps")
    print(f"{'activity':70s} {'us/step':>9s} {'share':>6s} {'calls/step':>10s}")
    for name, ms in rows:
        print(f"{name[:70]:70s} {ms * 1e3:9.2f} {ms / total:6.1%} {calls[name] / args.steps:10.2f}")
    print(f"{'sum of GPU activity':70s} {total * 1e3:9.2f}")
    print(f"{'wall time per step, graphs':70s} {graph_step * 1e6:9.2f}  "
          f"({sim.n / graph_step:.3g} particle-steps/s)")
    res = {"case": args.case, "device_name": sim.device.name, "n": sim.n, "steps": args.steps,
           "builds_in_graph_steps": builds, "graph_step_us": graph_step * 1e6, "gpu_sum_us": total * 1e3,
           "activities_us": {k: v * 1e3 for k, v in rows}, "calls_per_step": {k: calls[k] / args.steps for k in calls},
           "date": time.strftime("%Y-%m-%d")}
    append_jsonl(args.json, res)
    return res


if __name__ == "__main__":
    main()
