"""Time wdem.packing.fill on ~1e5 spheres in a ~1e4-triangle mesh.

    python benchmarks/packing.py --device cpu
    python benchmarks/packing.py --device cuda:0 --json out/packing.jsonl
    python benchmarks/packing.py --shape sphere --spheres 20000 --methods dense

Bodies: ``torus`` (major radius 2, tube radius 1, 100 x 50 sections: 10,000 triangles;
the default), ``sphere`` (icosphere of radius 1, 4 subdivisions: 5,120 triangles) or
``cylinder`` (radius 1, height 2, 2,500 sections: 10,000 triangles). The sphere radius
is chosen so that the dense packing holds about ``--spheres`` spheres. A small packing
runs first so that kernel compilation is not timed (its time is reported apart). For
each method the wall time of ``fill`` is reported with the sphere count, the deepest
overlap and protrusion (``wdem.packing.measure``) and the solid fraction; the
process CPU time is printed too (on a shared machine it tells load from speed).
"""

from __future__ import annotations

import argparse
import logging
import math
import platform
import subprocess
import time

import numpy as np
import warp as wp

import wdem
from records import append_jsonl


def body(shape: str):
    import trimesh

    if shape == "torus":
        return trimesh.creation.torus(major_radius=2.0, minor_radius=1.0, major_sections=100, minor_sections=50)
    if shape == "sphere":
        return trimesh.creation.icosphere(subdivisions=4, radius=1.0)
    if shape == "cylinder":
        return trimesh.creation.cylinder(radius=1.0, height=2.0, sections=2500)
    raise ValueError(f"unknown shape {shape!r}")


def cpu_name() -> str:
    try:
        out = subprocess.run(["lscpu"], capture_output=True, text=True, check=True).stdout
        for line in out.splitlines():
            if line.startswith("Model name"):
                return line.split(":", 1)[1].strip()
    except (OSError, subprocess.CalledProcessError):
        pass
    return platform.processor() or "unknown CPU"


def main(argv=None) -> list[dict]:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--device", default="cpu")
    ap.add_argument("--shape", default="torus", choices=["torus", "sphere", "cylinder"])
    ap.add_argument("--spheres", type=int, default=100_000, help="about this many spheres (dense)")
    ap.add_argument("--methods", nargs="+", default=["dense", "lattice"], choices=list(wdem.packing.METHODS))
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--json", default=None, help="append one JSON line per method to this file")
    ap.add_argument("-v", "--verbose", action="store_true", help="log the packer's progress")
    args = ap.parse_args(argv)
    logging.basicConfig(level=logging.INFO if args.verbose else logging.WARNING, format="%(name)s: %(message)s")
    wp.config.quiet = True
    wp.init()
    device = wp.get_device(args.device)

    import trimesh

    t0 = time.perf_counter()
    small = trimesh.creation.cylinder(radius=3.0, height=3.0, sections=16)
    for m in args.methods:
        wdem.packing.fill(small, radius=1.0, method=m, device=device)
    wdem.packing.measure(small, np.zeros((1, 3)), 1.0, device=device)
    t_warm = time.perf_counter() - t0

    mesh = body(args.shape)
    # radius for ~N spheres at the dense packer's bulk fraction 0.62 over the whole volume
    # (less the wall layer, so the count comes out a little under N)
    radius = (0.62 * mesh.volume / (args.spheres * 4.0 / 3.0 * math.pi)) ** (1.0 / 3.0)
    results = []
    for method in args.methods:
        t, c = time.perf_counter(), time.process_time()
        x, r = wdem.packing.fill(mesh, radius=radius, method=method, seed=args.seed, device=device)
        wp.synchronize_device(device)
        elapsed, cpu = time.perf_counter() - t, time.process_time() - c
        st = wdem.packing.measure(mesh, x, r, device=device)
        res = {
            "benchmark": "packing",
            "method": method,
            "shape": args.shape,
            "triangles": int(len(mesh.faces)),
            "radius": radius,
            "spheres": st.count,
            "seconds": elapsed,
            "process_cpu_seconds": cpu,
            "spheres_per_s": st.count / elapsed,
            "max_overlap": st.max_overlap,
            "max_protrusion": st.max_protrusion,
            "solid_fraction": st.solid_fraction,
            "warmup_s": t_warm,
            "device": str(device),
            "device_name": cpu_name() if device.is_cpu else device.name,
            "warp": wp.config.version,
            "wdem": wdem.__version__,
            "date": time.strftime("%Y-%m-%d"),
        }
        results.append(res)
        print(f"{method:8s} {args.shape} ({res['triangles']} triangles), radius {radius:.4g}: {st.count} spheres "
              f"in {elapsed:.2f} s (process CPU {cpu:.2f} s; {res['spheres_per_s']:.0f} spheres/s), deepest overlap {st.max_overlap:.2e}, "
              f"protrusion {st.max_protrusion:.2e}, solid fraction {st.solid_fraction:.3f} "
              f"[{res['device_name']}; warm-up/compile {t_warm:.1f} s]")
    append_jsonl(args.json, *results)
    return results


if __name__ == "__main__":
    main()
