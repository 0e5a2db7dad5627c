"""Cost of the run-time health checks (wdem.health) on the settled bed: the same bed built with
``checks="warn"`` (the default) and ``checks="off"``, stepped alternately in one process.

    python benchmarks/health_cost.py --device cpu --side 30
    python benchmarks/health_cost.py --device cuda:0 --side 100 --bed-cache /tmp/bed100.npz --order morton --row-slice 8

Prints the median particle-steps/s of each and their ratio (on/off); ``--json`` appends a line.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import sys
import time

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))

import warp as wp  # noqa: E402

import wdem  # noqa: E402

from bed import bed_scene, settled_bed_cached  # noqa: E402
from records import append_jsonl  # noqa: E402


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--device", default="cpu")
    ap.add_argument("--side", type=int, default=30, help="SIDE^3 spheres")
    ap.add_argument("--steps", type=int, default=2000, help="steps per timed repeat")
    ap.add_argument("--repeat", type=int, default=5)
    ap.add_argument("--settle", type=float, default=None, help="settling time [s] (default 0.4 x SIDE / 30)")
    ap.add_argument("--bed-cache", default=None, help="an .npz to reuse the settled bed from")
    ap.add_argument("--order", default="lattice", choices=["lattice", "morton"],
                    help="the spheres' listing (morton: wdem.spatial_order, as throughput.py --order morton)")
    ap.add_argument("--row-slice", type=int, default=0,
                    help="wdem.Simulation.ROW_SLICE before building (0: the library's default)")
    ap.add_argument("--json", default=None)
    args = ap.parse_args(argv)
    wp.config.quiet = True
    settle = args.settle if args.settle is not None else 0.4 * max(1.0, args.side / 30.0)
    x, rad, box, v, w = settled_bed_cached(args.side, args.device, settle, 0.01, args.bed_cache)
    if args.order == "morton":
        idx = wdem.spatial_order(x, cell=2.0 * float(rad.max()))
        x, rad, v, w = x[idx], rad[idx], v[idx], w[idx]
    wdem.Simulation.ROW_SLICE = args.row_slice or None
    sims = {}
    for checks in ("warn", "off"):
        sims[checks] = bed_scene(x, rad, box, velocities=v, angular_velocities=w, fricr=0.01).build(
            device=args.device, dt=1e-5, checks=checks)
        sims[checks].step(200)  # compilation, first rebuilds, graph capture
    rates = {"warn": [], "off": []}
    for _ in range(args.repeat):
        for checks, sim in sims.items():
            wp.synchronize_device(sim.device)
            t = time.perf_counter()
            sim.step(args.steps)
            wp.synchronize_device(sim.device)
            rates[checks].append(sim.n * args.steps / (time.perf_counter() - t))
    res = {
        "device": str(sims["warn"].device), "device_name": sims["warn"].device.name, "n": sims["warn"].n,
        "steps": args.steps, "rates_warn": rates["warn"], "rates_off": rates["off"],
        "median_warn": statistics.median(rates["warn"]), "median_off": statistics.median(rates["off"]),
        "findings": len(sims["warn"].health.findings), "order": args.order, "row_slice": args.row_slice,
    }
    res["ratio"] = res["median_warn"] / res["median_off"]
    print(json.dumps(res, indent=1))
    print(f"{res['device']} N={res['n']}: checks on {res['median_warn']:.3e}, off {res['median_off']:.3e} "
          f"particle-steps/s, ratio {res['ratio']:.4f}; findings {len(sims['warn'].health.findings)}")
    append_jsonl(args.json, res)
    return res


if __name__ == "__main__":
    main()
