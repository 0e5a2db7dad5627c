"""Would half-precision contact history keep the springs of a settled bed? An error study on the CPU.

The tangential spring of each contact (the history ``xi`` of the linear law with friction, in
metres) grows every step by the tangential displacement of that step, ``|v_t| dt``. A stored
number keeps an increment only if it is at least half the spacing of the storage format near the
stored value. This script settles the bed of ``benchmarks/bed.py`` (full lists), reads every
contact's spring before and after one step, and reports, per format:

- the share of the springs below float16's smallest normal number (6.1e-5), where stored in metres
  they would be subnormal, with a fixed spacing of 2^-24, about 6e-8;
- the share of the contacts whose step increment is under half the spacing at the spring's
  largest component, as if the spring were stored scaled into the format's normal range (the
  best case for float16).

    python benchmarks/history_precision.py --side 30
"""

from __future__ import annotations

import argparse
import os
import sys

import numpy as np
import warp as wp

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))

import wdem  # noqa: E402
from bed import bed_scene, settled_bed_cached  # noqa: E402
from wdem.simulation.lists import row_entries  # noqa: E402


def springs(sim) -> dict:
    """Each row entry's spring, keyed by (sphere, neighbour)."""
    off, cnt, nbr = sim.off.numpy(), sim.cnt.numpy(), sim.nbr.numpy()
    own, pos = row_entries(off[:sim.n], cnt[:sim.n])
    h = sim.hist.numpy()
    xi = h["xi"][pos] if h.dtype.names else h[pos]
    return {(int(a), int(b)): xi[k].astype(np.float64) for k, (a, b) in enumerate(zip(own, nbr[pos]))}


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--side", type=int, default=30, help="SIDE^3 spheres")
    ap.add_argument("--settle", type=float, default=0.4, help="settling time [s] (bed cache: benchmarks/bed.py)")
    ap.add_argument("--steps", type=int, default=3000, help="steps at dt = 1e-5 s before the two readings")
    ap.add_argument("--bed-cache", default=None)
    args = ap.parse_args(argv)
    wp.config.quiet = True
    x, rad, box, v, w = settled_bed_cached(args.side, "cpu", args.settle, 0.01, args.bed_cache)
    o = wdem.spatial_order(x, cell=2.0 * float(rad.max()))
    x, rad, v, w = x[o], rad[o], v[o], w[o]
    sim = bed_scene(x, rad, box, velocities=v, angular_velocities=w, fricr=0.01).build(device="cpu", dt=1e-5,
                                                                                         half_list=False)
    sim.step(args.steps)
    builds = sim.stats().list_builds
    a = springs(sim)
    sim.step(1)
    b = springs(sim)
    if sim.stats().list_builds != builds:
        raise RuntimeError("a list build fell between the two readings: run again with other --steps")
    keys = [k for k in a if k in b and np.any(a[k]) and np.any(b[k])]
    xa = np.array([a[k] for k in keys])
    xb = np.array([b[k] for k in keys])
    inc = np.linalg.norm(xb - xa, axis=1)
    top = np.abs(xb).max(axis=1)
    out = {"contacts": len(keys), "spring_median_m": float(np.median(np.linalg.norm(xb, axis=1))),
           "increment_median_m": float(np.median(inc)),
           "below_float16_normal": float(np.mean(top < 2.0 ** -14))}
    for name, bits in (("float16", 10), ("float32", 23)):
        spacing = 2.0 ** (np.floor(np.log2(top)) - bits)
        out[f"{name}_increments_lost_scaled"] = float(np.mean(inc < 0.5 * spacing))
    print(f"{out['contacts']} contacts with springs: median spring {out['spring_median_m']:.3e} m, median increment "
          f"per step {out['increment_median_m']:.3e} m")
    print(f"springs below float16's smallest normal (6.1e-5 m): {out['below_float16_normal']:.3f} "
          f"(stored in metres: subnormal, spacing 6e-8 m)")
    print(f"increments under half a spacing, the spring scaled into the normal range: float16 "
          f"{out['float16_increments_lost_scaled']:.3f}, float32 {out['float32_increments_lost_scaled']:.3f}")
    return out


if __name__ == "__main__":
    main()
