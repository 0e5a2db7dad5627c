"""Time wdem.packing.fill on ~1e5 spheres in a ~1e4-triangle mesh.

    python benchmarks/packing.py --device cpu
    python benchmarks/packing.py --device cuda:0 --json out/packing.jsonl
    python benchmarks/packing.py --shape sphere --spheres 20000 --methods dense
    python benchmarks/packing.py --device cpu --methods dense --baseline HEAD~3 --repeat 2

Bodies: ``torus`` (major radius 2, tube radius 1, 100 x 50 sections: 10,000 triangles;
the default), ``sphere`` (icosphere of radius 1, 4 subdivisions: 5,120 triangles) or
``cylinder`` (radius 1, height 2, 2,500 sections: 10,000 triangles). The sphere radius
is chosen so that the dense packing holds about ``--spheres`` spheres. A small packing
runs first so that kernel compilation is not timed (its time is reported apart). For
each method the wall time of ``fill`` is reported with the sphere count, the deepest
overlap and protrusion (``wdem.packing.measure``), the solid fraction of the whole
body and the interior solid fraction: the share of ``--interior-points`` uniform random
points of the core (the points at least ``--interior-margin`` radii inside the ideal body:
the torus' tube, the cylinder or the sphere shrunk by that depth) that lie inside a sphere
(a Monte Carlo estimate of the volume fraction, standard error sqrt(phi (1 - phi) / M),
5e-4 for the default 1e6 points). The process CPU time is printed too (on a shared machine
it tells load from speed).

``--baseline REV`` also loads the packing code of git revision ``REV``
(``src/wdem/packing`` as ``git show`` gives it, imported as a separate package) and times
it in the same process, alternating with the working tree (``--repeat`` rounds), so that
the ratio of the two is measured under the same load.
"""

from __future__ import annotations

import argparse
import logging
import math
import os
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


def core_points(shape: str, depth: float, count: int, rng: np.random.Generator) -> np.ndarray:
    """``count`` uniform points at least ``depth`` inside the ideal ``shape`` of :func:`body`."""
    out, have = [], 0
    while have < count:
        if shape == "torus":
            b = 1.0 - depth
            p = rng.uniform([-2.0 - b, -2.0 - b, -b], [2.0 + b, 2.0 + b, b], size=(count, 3))
            keep = np.hypot(np.hypot(p[:, 0], p[:, 1]) - 2.0, p[:, 2]) <= b
        elif shape == "sphere":
            b = 1.0 - depth
            p = rng.uniform(-b, b, size=(count, 3))
            keep = np.linalg.norm(p, axis=1) <= b
        else:
            b = 1.0 - depth
            p = rng.uniform(-b, b, size=(count, 3))
            keep = np.hypot(p[:, 0], p[:, 1]) <= b
        out.append(p[keep])
        have += int(keep.sum())
    return np.concatenate(out)[:count]


def interior_fraction(x: np.ndarray, r: np.ndarray, pts: np.ndarray) -> float:
    """Share of the points ``pts`` inside at least one sphere (``scipy.spatial.cKDTree``)."""
    from scipy.spatial import cKDTree

    d, idx = cKDTree(x).query(pts, k=8, distance_upper_bound=float(r.max()))
    rk = np.where(idx < len(x), r[np.minimum(idx, len(x) - 1)], 0.0)
    return float(np.mean(np.any(d < rk, axis=1)))


def load_baseline(rev: str, folder: str | None = None):
    """The ``wdem.packing`` package of git revision ``rev``, imported from a temporary folder
    (or from ``folder``, where an earlier call wrote it as ``packing_<rev>``: a host without git)."""
    import importlib
    import sys
    import tempfile

    if folder is not None and os.path.isdir(os.path.join(folder, f"packing_{rev}")):
        sys.path.insert(0, folder)
        return importlib.import_module(f"packing_{rev}"), rev
    root = subprocess.run(["git", "rev-parse", "--show-toplevel"], capture_output=True, text=True,
                          check=True).stdout.strip()
    short = subprocess.run(["git", "rev-parse", "--short", rev], capture_output=True, text=True, check=True,
                           cwd=root).stdout.strip()
    names = subprocess.run(["git", "ls-tree", "--name-only", rev, "src/wdem/packing/"], capture_output=True,
                           text=True, check=True, cwd=root).stdout.split()
    folder = folder or tempfile.mkdtemp(prefix="wdem_baseline_")
    pkg = f"packing_{rev if folder else short}"
    os.makedirs(os.path.join(folder, pkg))
    for name in names:
        if not name.endswith(".py"):
            continue
        text = subprocess.run(["git", "show", f"{rev}:{name}"], capture_output=True, text=True, check=True,
                              cwd=root).stdout
        with open(os.path.join(folder, pkg, os.path.basename(name)), "w") as f:
            f.write(text.replace("from ..", "from wdem."))
    sys.path.insert(0, folder)
    return importlib.import_module(pkg), short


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
    ap.add_argument("--interior-margin", type=float, default=4.0, help="depth of the core [sphere radii]")
    ap.add_argument("--interior-points", type=int, default=1_000_000)
    ap.add_argument("--baseline", default=None, help="git revision whose packing code to time alongside")
    ap.add_argument("--baseline-dir", default=None,
                    help="a folder for the baseline's code: written there if missing, read from it if present "
                         "(so that a host without git can time it)")
    ap.add_argument("--repeat", type=int, default=1, help="rounds of (working tree, baseline)")
    ap.add_argument("--json", default=None, help="append one JSON line per method to this file")
    ap.add_argument("-v", "--verbose", action="store_true", help="log the packer's progress")
    args = ap.parse_args(argv)
    logging.basicConfig(level=logging.INFO if args.verbose else logging.WARNING, format="%(name)s: %(message)s")
    wp.config.quiet = True
    wp.init()
    device = wp.get_device(args.device)

    import trimesh

    codes = [("tree", wdem.packing)]
    if args.baseline:
        base, short = load_baseline(args.baseline, args.baseline_dir)
        codes.append((short, base))
    t0 = time.perf_counter()
    small = trimesh.creation.cylinder(radius=3.0, height=3.0, sections=16)
    for _, code in codes:
        for m in args.methods:
            code.fill(small, radius=1.0, method=m, device=device)
        code.measure(small, np.zeros((1, 3)), 1.0, device=device)
    t_warm = time.perf_counter() - t0

    mesh = body(args.shape)
    # radius for ~N spheres at a packing fraction of 0.62 over the whole volume (as in the earlier rows;
    # the dense packer puts in a little fewer: the wall layer)
    radius = (0.62 * mesh.volume / (args.spheres * 4.0 / 3.0 * math.pi)) ** (1.0 / 3.0)
    results = []
    rounds = [(tag, code, method) for _ in range(max(1, args.repeat)) for method in args.methods
              for tag, code in codes]
    for tag, code, method in rounds:
        t, c = time.perf_counter(), time.process_time()
        x, r = code.fill(mesh, radius=radius, method=method, seed=args.seed, device=device)
        wp.synchronize_device(device)
        elapsed, cpu = time.perf_counter() - t, time.process_time() - c
        st = wdem.packing.measure(mesh, x, r, device=device)
        pts = core_points(args.shape, args.interior_margin * radius, args.interior_points, np.random.default_rng(0))
        phi_in = interior_fraction(x, r, pts)
        res = {
            "benchmark": "packing",
            "method": method,
            "code": tag,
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
            "interior_fraction": phi_in,
            "interior_margin_radii": args.interior_margin,
            "warmup_s": t_warm,
            "device": str(device),
            "device_name": cpu_name() if device.is_cpu else device.name,
            "warp": wp.config.version,
            "wdem": wdem.__version__,
            "date": time.strftime("%Y-%m-%d"),
        }
        results.append(res)
        print(f"{method:8s} [{tag}] {args.shape} ({res['triangles']} triangles), radius {radius:.4g}: {st.count} spheres "
              f"in {elapsed:.2f} s (process CPU {cpu:.2f} s; {res['spheres_per_s']:.0f} spheres/s), deepest overlap {st.max_overlap:.2e}, "
              f"protrusion {st.max_protrusion:.2e}, solid fraction {st.solid_fraction:.3f} "
              f"(interior, {args.interior_margin:g} r in: {phi_in:.4f}) "
              f"[{res['device_name']}; warm-up/compile {t_warm:.1f} s]")
    append_jsonl(args.json, *results)
    return results


if __name__ == "__main__":
    main()
