"""Throughput with a particle source running vs the same scene without one.

The settled bed of ``bed.py`` (SIDE^3 spheres, friction with history) is stepped for
``--steps`` steps as it is and with a source above it (a rectangle over the bed
injecting ``--rate`` kg/s of the bed's spheres, pool capacity N + ``--extra``). Reports
particle-steps/s of both (counting the bed's N spheres; best of ``--repeats`` alternating runs) and their ratio.

In safe mode (the default) the falling new spheres trigger list rebuilds the resting bed
alone does not need (a sphere that moved half a skin); ``--bsort K`` rebuilds both every K
steps, which isolates the cost of the source machinery itself.

    python benchmarks/source_throughput.py --device cpu --side 30
"""

from __future__ import annotations

import argparse
import time

import warp as wp

import wdem
from bed import RHO, E, NU, R, bed_scene, settled_bed
from records import append_jsonl


def timed(sim, steps: int) -> float:
    sim.step(20)
    wp.synchronize_device(sim.device)
    t0 = time.perf_counter()
    sim.step(steps)
    wp.synchronize_device(sim.device)
    return time.perf_counter() - t0


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--device", default="cpu")
    ap.add_argument("--side", type=int, default=30)
    ap.add_argument("--steps", type=int, default=2000)
    ap.add_argument("--rate", type=float, default=0.5, help="source mass rate [kg/s]")
    ap.add_argument("--extra", type=int, default=4000, help="pool slots beyond the bed")
    ap.add_argument("--repeats", type=int, default=3, help="alternating timed runs per variant (best kept)")
    ap.add_argument("--bsort", type=int, default=None,
                    help="fixed list-rebuild interval for both runs (safe=False); default: safe mode")
    ap.add_argument("--json", default=None)
    args = ap.parse_args()
    x, rad, box, v, w = settled_bed(args.side, device=args.device)
    n = len(x)
    results = {}
    for label in ["without source", "with source"] * args.repeats:
        scene = bed_scene(x, rad, box, velocities=v, angular_velocities=w)
        kw = {}
        if label == "with source":
            mat = wdem.Material(density=RHO, youngs_modulus=E, poisson_ratio=NU)
            scene.add_injection(center=(box / 2, box / 2, x[:, 2].max() + 6 * R), size=(0.8 * box, 0.8 * box),
                                mass_rate=args.rate, rmin=0.9 * R, rmax=R, material=mat, velocity=(0, 0, -0.5))
            kw["capacity"] = n + args.extra
        if args.bsort:
            kw.update(bsort=args.bsort, safe=False)
        sim = scene.build(device=args.device, dt=1e-5, **kw)
        wall = timed(sim, args.steps)
        if label not in results or wall < results[label]["wall_s"]:
            results[label] = {"wall_s": wall, "particle_steps_per_s": n * args.steps / wall, "count": sim.count,
                              "list_builds": sim.stats().list_builds}
    ratio = results["with source"]["particle_steps_per_s"] / results["without source"]["particle_steps_per_s"]
    for label, r in results.items():
        print(f"{label:15s}: {r['particle_steps_per_s']:.3g} particle-steps/s ({r['count']} spheres at the end, "
              f"{r['list_builds']} list builds)")
    print(f"ratio with / without: {ratio:.3f}")
    append_jsonl(args.json, {"benchmark": "source_throughput", "device": args.device, "n": n, "steps": args.steps,
                             "rate": args.rate, "bsort": args.bsort, "results": results, "ratio": ratio})


if __name__ == "__main__":
    main()
