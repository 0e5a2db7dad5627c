"""Step rate of a bonded block: particle-steps per second.

    python benchmarks/bonds_bench.py --device cpu --n 10000
    python benchmarks/bonds_bench.py --device cuda:0 --n 1000000
    python benchmarks/bonds_bench.py --model parallel --n 100000 --json out.jsonl

A cube of about ``--n`` spheres on a simple cubic lattice (spacing 2 r, r = 1 mm, concrete in
kg-mm-ms: E = 30 GPa, nu = 0.2, rho = 2.4e-6 kg/mm^3) rests on a floor plane under gravity with
small random initial velocities, all of it bonded:

- ``--model elastic`` (BDFORM 2): ElasticBond, BONDR = 1.5 spacings (18 bonds per inner sphere),
  fracture energies set (the failure check runs every step), central-force contact (FRIC = 0);
- ``--model parallel`` (BDFORM 1): ParallelBond between touching neighbours (6 per inner sphere),
  strengths set, frictional contact with rotation (FRIC = 0.5).

Bond creation and compilation happen before the timing (not timed, reported). ``--steps`` steps
are timed ``--repeat`` times (median reported) after ``--warmup`` steps; the device is
synchronised around each timing. Reported: particle-steps/s, bonds per sphere, device bytes per
sphere, build time.
"""

from __future__ import annotations

import argparse
import json
import math
import statistics
import subprocess
import time

import numpy as np
import warp as wp

import wdem
from bed import timed_rates
from records import append_jsonl


def block_scene(n_target: int, model: str, seed: int = 0):
    side = max(2, int(round(n_target ** (1.0 / 3.0))))
    r = 1.0
    d = 2.0 * r
    g = np.stack(np.meshgrid(np.arange(side), np.arange(side), np.arange(side), indexing="ij"), -1).reshape(-1, 3)
    x = g.astype(np.float64) * d + np.array([0.0, 0.0, r])
    rng = np.random.default_rng(seed)
    concrete = wdem.Material(density=2.4e-6, youngs_modulus=30.0, poisson_ratio=0.2, name="concrete")
    c = math.sqrt(concrete.youngs_modulus / (concrete.density * math.pi / 6.0))
    vel = rng.normal(scale=1.0e-5 * c, size=x.shape)
    fric = 0.5 if model == "parallel" else 0.0
    scene = wdem.Scene(gravity=(0.0, 0.0, -9.81e-3), contact=wdem.ContactModel(normk=1.0, ndamp=0.3, fric=fric))
    ids = scene.add_spheres(x, r, concrete, velocities=vel)
    if model == "elastic":
        scene.add_bonds(ids, wdem.ElasticBond(1.0, 1.0, 1.0e-4, 1.0e-4, 1.5 * d, 0.1), volume=len(x) * d**3)
    else:
        pbn = concrete.youngs_modulus / d  # a bond modulus E_b = E: k_n = E_b / (r1 + r2)
        scene.add_bonds(ids, wdem.ParallelBond(pbn, pbn / 2.5, 5.0e-3, 5.0e-3, 1.0, 0.1, 1.0e-3))
    scene.add_plane(point=(0.0, 0.0, 0.0), normal=(0.0, 0.0, 1.0))
    return scene


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--device", default="cpu")
    ap.add_argument("--n", type=int, default=10000, help="about this many spheres (a cube of side round(n^(1/3)))")
    ap.add_argument("--model", default="elastic", choices=["elastic", "parallel"])
    ap.add_argument("--steps", type=int, default=200)
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--warmup", type=int, default=50)
    ap.add_argument("--precision", default="float32")
    ap.add_argument("--json", default=None, help="append the result as one JSON line to this file")
    args = ap.parse_args(argv)

    wp.config.quiet = True
    t0 = time.perf_counter()
    scene = block_scene(args.n, args.model)
    sim = scene.build(device=args.device, precision=args.precision)
    t_build = time.perf_counter() - t0
    t0 = time.perf_counter()
    sim.step(args.warmup)  # compilation, first rebuilds, graph capture
    wp.synchronize_device(sim.device)
    t_warm = time.perf_counter() - t0
    rates = timed_rates(sim, args.steps, args.repeat)
    try:
        rev = subprocess.run(["git", "rev-parse", "--short", "HEAD"], capture_output=True, text=True,
                             check=False).stdout.strip()
    except OSError:
        rev = ""
    res = {
        "device": str(sim.device),
        "device_name": sim.device.name,
        "model": args.model,
        "n": sim.n,
        "bonds": sim.bonds.count,
        "bonds_per_sphere": 2.0 * sim.bonds.count / sim.n,
        "broken": sim.bonds.broken_count(),
        "steps": args.steps,
        "precision": args.precision,
        "half_list": sim.half_list,
        "dt": sim.dt,
        "particle_steps_per_s": statistics.median(rates),
        "rates": rates,
        "device_bytes_per_sphere": sim.device_bytes() / sim.n,
        "build_s": t_build,
        "warmup_s": t_warm,
        "git": rev,
    }
    print(json.dumps(res, indent=1))
    print(f"{res['device']} {args.model} N={sim.n}: {res['particle_steps_per_s']:.3e} particle-steps/s, "
          f"{res['bonds_per_sphere']:.1f} bonds/sphere, {res['device_bytes_per_sphere']:.0f} B/sphere")
    append_jsonl(args.json, res)
    return res


if __name__ == "__main__":
    main()
