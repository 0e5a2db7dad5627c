"""Conveyor belt with a source and an active region (paper Fig. 10).

A source above the tail of a belt (a flat triangle mesh whose surface moves at the belt
velocity LCVX) drops gravel; the belt carries it off its head end, where it falls out of
the active region and is deleted (its slot reused by the source). The number of spheres
in the simulation rises and settles at a plateau: inflow balances outflow. Writes a plot of
the count against time, a side view, and, with usd-core installed, a USD file.

    python examples/conveyor.py --device cpu --out out/
"""

from __future__ import annotations

import argparse
import json
import os
import time

import numpy as np

import wdem

BELT_L, BELT_W = 1.0, 0.2  # belt length and width [m]
BELT_V = 0.6  # belt speed [m/s]
R_MIN, R_MAX = 0.006, 0.008  # gravel radii [m]


def belt_mesh(nx: int = 20, ny: int = 4):
    """A flat strip [0, BELT_L] x [-BELT_W / 2, BELT_W / 2] at z = 0, with raised side skirts."""
    xs = np.linspace(0.0, BELT_L, nx + 1)
    ys = np.linspace(-BELT_W / 2, BELT_W / 2, ny + 1)
    verts = [[x, y, 0.0] for y in ys for x in xs]
    faces = []
    for j in range(ny):
        for i in range(nx):
            a = j * (nx + 1) + i
            faces += [[a, a + 1, a + nx + 2], [a, a + nx + 2, a + nx + 1]]
    return np.asarray(verts), np.asarray(faces)


def skirt_mesh():
    """Two static vertical side walls along the belt, 5 cm high."""
    verts, faces = [], []
    for y in (-BELT_W / 2, BELT_W / 2):
        o = len(verts)
        verts += [[0.0, y, 0.0], [BELT_L, y, 0.0], [BELT_L, y, 0.05], [0.0, y, 0.05]]
        faces += [[o, o + 1, o + 2], [o, o + 2, o + 3]]
    return np.asarray(verts), np.asarray(faces)


def build(device: str, rate: float):
    scene, options = make_scene(rate)
    return scene.build(device=device, **options)


def make_scene(rate: float):
    """The belt scene of :func:`build` and its ``Scene.build`` options: (scene, options)."""
    mat = wdem.Material(density=2600.0, youngs_modulus=5e7, poisson_ratio=0.3)
    contact = wdem.ContactModel(ndamp=0.4, tdamp=0.3, fric=0.5, fricr=0.02, rolling="epsd")
    scene = wdem.Scene(gravity=(0.0, 0.0, -9.81), contact=contact)
    scene.add_mesh(belt_mesh(), coupling=wdem.SurfaceCoupling(fric_s=0.6, fric_d=0.05, damp=0.4,
                                                              belt_velocity=(BELT_V, 0.0, 0.0)), name="belt")
    scene.add_mesh(skirt_mesh(), coupling=wdem.SurfaceCoupling(fric_s=0.3, damp=0.4), name="skirts")
    scene.add_injection(center=(0.12, 0.0, 0.15), size=(0.12, 0.12), mass_rate=rate, rmin=R_MIN, rmax=R_MAX,
                        material=mat, velocity=(0.0, 0.0, -0.5), seed=1)
    # the region covers the belt; what falls off its head end leaves below z = -0.1 and is deleted
    scene.add_active_region(lo=(-0.05, -0.15, -0.1), hi=(BELT_L + 0.3, 0.15, 0.4))
    return scene, {"capacity": 4000}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--device", default="cpu")
    ap.add_argument("--out", default="out")
    ap.add_argument("--duration", type=float, default=3.0, help="simulated time [s]")
    ap.add_argument("--rate", type=float, default=1.0, help="source mass rate [kg/s]")
    ap.add_argument("--frames", type=int, default=60, help="samples of the count (and USD frames)")
    args = ap.parse_args()
    os.makedirs(args.out, exist_ok=True)
    sim = build(args.device, args.rate)
    writer = None
    try:
        from wdem.io import UsdWriter

        writer = UsdWriter.from_simulation(os.path.join(args.out, "conveyor.usdc"), sim)
    except ImportError:
        pass
    times, counts = [0.0], [sim.count]
    t0 = time.perf_counter()
    for _ in range(args.frames):
        sim.run(args.duration / args.frames)
        times.append(sim.time)
        counts.append(sim.count)
        if writer is not None:
            writer.write_frame(sim)
    wall = time.perf_counter() - t0
    if writer is not None:
        writer.close()
    x = sim.positions()

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (a1, a2) = plt.subplots(2, 1, figsize=(9, 6))
    a1.plot(times, counts)
    a1.set_xlabel("time [s]")
    a1.set_ylabel("spheres in the simulation")
    a1.set_title(f"Conveyor (paper Fig. 10): source {args.rate:g} kg/s, belt {BELT_V:g} m/s")
    a1.grid(alpha=0.3)
    sc = a2.scatter(x[:, 0], x[:, 2], s=2, c=sim.velocities()[:, 0], cmap="viridis", vmin=0, vmax=BELT_V)
    fig.colorbar(sc, ax=a2, label="velocity along the belt v_x [m/s]", shrink=0.8)
    a2.plot([0, BELT_L], [0, 0], "k-", lw=2)
    a2.set_xlim(-0.05, BELT_L + 0.3)
    a2.set_ylim(-0.12, 0.2)
    a2.set_aspect("equal")
    a2.set_xlabel("x [m]")
    a2.set_ylabel("z [m]")
    fig.tight_layout()
    fig.savefig(os.path.join(args.out, "conveyor.png"), dpi=110)
    plt.close(fig)
    half = len(counts) // 2
    result = {"time_s": times, "count": counts, "plateau_mean": float(np.mean(counts[half:])),
              "plateau_std": float(np.std(counts[half:])), "injected": sim.pool.injected_count(0),
              "wall_s": wall, "dt": sim.dt}
    with open(os.path.join(args.out, "conveyor.json"), "w") as fh:
        json.dump(result, fh, indent=1)
    print(f"{result['injected']} spheres injected, {sim.count} in the simulation at t = {sim.time:.2f} s; "
          f"second half: {result['plateau_mean']:.0f} +- {result['plateau_std']:.0f} ({wall:.1f} s wall)")
    print(f"wrote {os.path.join(args.out, 'conveyor.png')}")


if __name__ == "__main__":
    main()
