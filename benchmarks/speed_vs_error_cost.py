"""The cost of the contact scheme: throughput of ``scheme="resolved"`` against ``"plain"`` on the
settled bed (benchmarks/bed.py, the LIGGGHTS-matched hooke bed), both built in one process from
the same settled state and stepped in alternating chunks, so that a shared machine's load hits
both alike.

    python benchmarks/speed_vs_error_cost.py --device cpu --side 12
    python benchmarks/speed_vs_error_cost.py --device cuda:0 --side 100 --bed-cache out/bed100.npz --json out/cost.json

Prints (and with ``--json`` writes) the median over rounds of the per-chunk wall-time ratio
resolved / plain and each scheme's median time per step [s] (CUDA: graph-captured steps,
synchronised per chunk). ``scheme="plain"`` is the scheme wdem had before the resolved one, bit
for bit, so the ratio is the new code against the old.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import sys
import time

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, HERE)

import numpy as np  # noqa: E402
import warp as wp  # noqa: E402

from bed import bed_scene, contacts_per_sphere, settled_bed_cached  # noqa: E402


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--device", default="cpu")
    ap.add_argument("--side", type=int, default=12, help="SIDE^3 spheres")
    ap.add_argument("--settle", type=float, default=0.3, help="settling time of the bed [s]")
    ap.add_argument("--chunk", type=int, default=100, help="steps per timed chunk")
    ap.add_argument("--rounds", type=int, default=12, help="alternating rounds (each times both schemes)")
    ap.add_argument("--precision", default="float32")
    ap.add_argument("--fricr", type=float, default=0.0, help="rolling friction of the bed (0.01: throughput.py's bed)")
    ap.add_argument("--bed-cache", default=None, help=".npz of the settled bed (written if absent)")
    ap.add_argument("--json", default=None, help="write the result as JSON to this file")
    args = ap.parse_args(argv)
    wp.config.quiet = True
    x, rad, box, v, w = settled_bed_cached(args.side, args.device, args.settle, args.fricr, args.bed_cache)
    sims = {}
    for scheme in ("resolved", "plain"):
        scene = bed_scene(x, rad, box, velocities=v, angular_velocities=w, fricr=args.fricr)
        scene.contact = dataclasses.replace(scene.contact, scheme=scheme)
        sim = scene.build(device=args.device, dt=1e-5, precision=args.precision)
        sim.step(args.chunk)  # load the kernels (and capture the CUDA graph) before timing
        wp.synchronize_device(sim.device)
        sims[scheme] = sim
    times = {k: [] for k in sims}
    for rnd in range(args.rounds):
        for k in (("resolved", "plain") if rnd % 2 == 0 else ("plain", "resolved")):
            t = time.perf_counter()
            sims[k].step(args.chunk)
            wp.synchronize_device(sims[k].device)
            times[k].append((time.perf_counter() - t) / args.chunk)
    ratio = np.array(times["resolved"]) / np.array(times["plain"])
    out = {
        "device": str(sims["plain"].device), "spheres": len(rad), "precision": args.precision,
        "contacts_per_sphere": contacts_per_sphere(x, rad), "chunk": args.chunk, "rounds": args.rounds,
        "ratio_median": float(np.median(ratio)), "ratio_mean": float(ratio.mean()),
        "ratio_of_minima": min(times["resolved"]) / min(times["plain"]),
        "s_per_step_resolved": float(np.median(times["resolved"])), "s_per_step_plain": float(np.median(times["plain"])),
        "loadavg_1min": os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan"),
    }
    print(json.dumps(out, indent=1))
    if args.json:
        os.makedirs(os.path.dirname(os.path.abspath(args.json)), exist_ok=True)
        with open(args.json, "w") as fh:
            json.dump(out, fh, indent=1)
    return out


if __name__ == "__main__":
    main()
