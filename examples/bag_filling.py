"""Filling a fabric bag (paper section 4.4, Figs. 12 and 13): wdem spheres in a Newton cloth.

A cylindrical fabric bag with a closed bottom hangs from a rigid ring (its top row of
vertices is fixed). An injection plane above the opening pours one of the paper's materials
into it (:mod:`wdem.presets`: dry sand, wet sand, fresh concrete; kg-mm-ms units). The fabric
is a Newton VBD cloth; wdem's spheres and the cloth are coupled both ways by
:class:`wdem.newton.NewtonCoupling` (the spheres' reactions load the fabric, the fabric's
motion moves the wall the spheres touch).

For each material the script reports, against time: the mass inside the bag, the fill level
(the 90th percentile of the heights of the spheres inside, above the bag's lowest point),
the bulge (the largest radial displacement of the fabric from its unloaded radius) and, at
the end, the heap's steepness (the height of the spheres within a third of the radius of
the axis minus that of those beyond two thirds, each the 90th percentile of the heights in
its band, over the radius: the slope of the fill's surface) and spread (the fill's radial
second moment over the bag radius). Capillary bridges change the flow pattern (paper
Fig. 13): wet materials should heap steeper and spread less than dry sand. It plots
them (``bag_filling.png``), writes the numbers (``bag_filling.json``) and an animated USD
stage per material (``bag_filling_<material>.usdc``: the cloth mesh and the particles).

**Coupling limit.** The fabric is coupled explicitly (staggered): a Newton step ``h`` must
stay below about ``0.4 sqrt(M / K)`` for a fabric vertex of mass ``M`` on the contact stiffness
``K = SFP NORMK k r`` of a sphere (:mod:`wdem.newton.coupling`). With 2.5 mm sand spheres
(``K = 1e-3 kN/mm`` at SFP 1) and a 300 g/m^2 fabric in 5 mm cells (``M = 5e-6 kg``) the limit
is 0.03 ms, below the DEM step itself (0.07 ms): that bag blew up as it filled. The bag here
has 10 mm cells of a 1 kg/m^2 fabric (``M = 7e-5 kg``) and SFP 0.2: limit 0.2 ms, against
``h = 2 x 0.073 ms``.

    python examples/bag_filling.py --device cpu --out out/

The default size (600 spheres per material) runs in a few minutes on a laptop CPU;
``--small`` is a seconds-long check; ``--spheres`` and ``--duration`` scale it.
"""

import argparse
import dataclasses
import json
import math
import os
import time

import numpy as np
import warp as wp

import wdem
from wdem.io import open_usd
from wdem import presets

RADIUS = 2.5  # sphere radius [mm] (0.9 to 1.0 of it)
BAG_R = 10.0 * RADIUS  # bag radius [mm]
BAG_H = 16.0 * RADIUS  # height of the bag's cylindrical part [mm]
AREAL_DENSITY = 1.0e-6  # fabric mass per area [kg/mm^2] (1 kg/m^2, a heavy woven geotextile)
FABRIC_KE = 2.0e-3  # VBD membrane stiffness [kN/mm]
DRAG = 0.2  # viscous drag on the fabric, a fraction per ms of its velocity [1/ms]
SFP = 0.2  # penalty scale of the fabric against the spheres (SurfaceCoupling.sfp)
SUB_STEPS = 2  # DEM steps per Newton step
MATERIALS = ("dry_sand", "wet_sand", "fresh_concrete")


def bag_mesh(sections: int = 16, rings: int = 8, bottom_rings: int = 3):
    """A cylinder of radius ``BAG_R`` and height ``BAG_H`` (its top ring at z = 0) closed by a
    spherical-cap bottom: (vertices (n, 3) [mm], triangles (m, 3), indices of the top ring)."""
    verts, rows = [], []
    a = 2.0 * np.pi * np.arange(sections) / sections
    for k in range(rings + 1):  # the wall, top (z = 0) down
        z = -BAG_H * k / rings
        rows.append(list(range(len(verts), len(verts) + sections)))
        verts += np.column_stack([BAG_R * np.cos(a), BAG_R * np.sin(a), np.full(sections, z)]).tolist()
    depth = 0.5 * BAG_R  # the bottom is a shallow cap
    for k in range(1, bottom_rings):
        rho = BAG_R * (1.0 - k / bottom_rings)
        z = -BAG_H - depth * (1.0 - (rho / BAG_R) ** 2)
        rows.append(list(range(len(verts), len(verts) + sections)))
        verts += np.column_stack([rho * np.cos(a), rho * np.sin(a), np.full(sections, z)]).tolist()
    pole = len(verts)
    verts.append([0.0, 0.0, -BAG_H - depth])
    tris = []
    for lo, hi in zip(rows[1:], rows[:-1]):
        for k in range(sections):
            k1 = (k + 1) % sections
            tris += [[hi[k], lo[k], lo[k1]], [hi[k], lo[k1], hi[k1]]]
    last = rows[-1]
    tris += [[last[k], pole, last[(k + 1) % sections]] for k in range(sections)]
    return np.asarray(verts), np.asarray(tris, dtype=np.int64), np.asarray(rows[0])


def newton_bag(device: str):
    """The bag as a Newton VBD cloth hung from its top ring: (model, top-ring particle ids)."""
    import newton

    verts, tris, top = bag_mesh()
    # lumped vertex masses from the triangle areas (a third of each triangle's mass per corner)
    b = newton.ModelBuilder(gravity=presets.GRAVITY)
    b.add_cloth_mesh(pos=wp.vec3(0.0, 0.0, 0.0), rot=wp.quat_identity(), scale=1.0, vel=wp.vec3(0.0, 0.0, 0.0),
                     vertices=[wp.vec3(*v) for v in verts], indices=tris.reshape(-1).tolist(),
                     density=AREAL_DENSITY, tri_ke=FABRIC_KE, tri_ka=FABRIC_KE, tri_kd=1e-6, edge_ke=1e-6,
                     edge_kd=0.0, particle_radius=0.2 * RADIUS)
    for i in top:  # hung from a rigid ring
        b.particle_mass[int(i)] = 0.0
    b.color()
    return b.finalize(device=device), top


def make_coupled(name: str, device: str, spheres: int, duration: float):
    """Bag, source and coupling for preset ``name``; returns (link, sim, model, solver)."""
    import newton

    import wdem.newton as wn

    p = presets.preset(name)
    model, _ = newton_bag(device)
    scene = wdem.Scene(gravity=presets.GRAVITY, contact=p.contact)
    m1 = p.material.density * 4.0 / 3.0 * math.pi * (0.95 * RADIUS) ** 3
    fill_time = 0.7 * duration
    side = 0.7 * BAG_R  # a narrow stream into the middle of the opening, so that a heap forms
    scene.add_injection(center=(0.0, 0.0, 4.0 * RADIUS), size=(side, side), mass_rate=spheres * m1 / fill_time,
                        rmin=0.9 * RADIUS, rmax=1.0 * RADIUS, material=p.material,
                        velocity=(0.0, 0.0, -3.0), t_end=fill_time)
    link = wn.NewtonCoupling(scene, model)
    link.add_cloth(coupling=dataclasses.replace(p.coupling, sfp=SFP), name="bag")
    sim = link.build(device=device, capacity=int(spheres * 1.15) + 64)
    solver = newton.solvers.SolverVBD(model, iterations=5)
    return link, sim, model, solver


def bag_measures(sim, cloth_q: np.ndarray, rest: np.ndarray) -> dict:
    """Mass inside, fill level, bulge, heap slope and spread (see the module docstring)."""
    x = sim.positions()
    m = sim.masses()
    inside = (x[:, 2] < 0.0) & (np.hypot(x[:, 0], x[:, 1]) < 1.5 * BAG_R)
    bottom = float(cloth_q[:, 2].min())
    out = {"mass_kg": float(m[inside].sum()), "count": int(inside.sum()),
           "bulge_mm": float((np.hypot(cloth_q[:, 0], cloth_q[:, 1]) - np.hypot(rest[:, 0], rest[:, 1])).max()),
           "bottom_mm": bottom}
    if inside.sum() >= 10:
        z = x[inside, 2] - bottom
        rho = np.hypot(x[inside, 0], x[inside, 1])
        out["level_mm"] = float(np.percentile(z, 90))
        core, rim = rho < BAG_R / 3, rho > 2 * BAG_R / 3
        if core.sum() >= 5 and rim.sum() >= 5:
            # the fill's top surface: the 90th percentile of the heights per radial band
            out["slope"] = float((np.percentile(z[core], 90) - np.percentile(z[rim], 90)) / BAG_R)
        out["spread"] = float(np.sqrt(np.mean(rho ** 2)) / BAG_R)
    return out


def run_one(name: str, device: str, spheres: int, duration: float, samples: int, usd_path: str | None):
    import wdem.newton as wn

    link, sim, model, solver = make_coupled(name, device, spheres, duration)
    h = SUB_STEPS * sim.dt
    steps = max(1, int(round(duration / h)))
    st0, st1 = model.state(), model.state()
    rest = model.particle_q.numpy().astype(np.float64)
    writer = open_usd(usd_path, sim) if usd_path else None
    series = []
    every = max(1, steps // samples)
    t0 = time.perf_counter()
    for k in range(steps):
        st0.clear_forces()
        wn.apply_drag(model, st0, DRAG)  # fabric drag, on the device
        link.step(st0, h)
        solver.step(st0, st1, None, None, h)
        st0, st1 = st1, st0
        if (k + 1) % every == 0 or k == steps - 1:
            meas = bag_measures(sim, st0.particle_q.numpy().astype(np.float64), rest)
            meas["time_ms"] = sim.time
            series.append(meas)
            if writer is not None:
                writer.write_frame(sim)
    if writer is not None:
        writer.close()
    return {"material": name, "series": series, "final": series[-1], "spheres": int(sim.count),
            "dem_dt_ms": sim.dt, "newton_dt_ms": h, "wall_s": time.perf_counter() - t0}


def plot(results, path: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(1, 3, figsize=(13, 3.8))
    for res in results:
        t = [s["time_ms"] for s in res["series"]]
        ax[0].plot(t, [1e3 * s["mass_kg"] for s in res["series"]], label=res["material"].replace("_", " "))
        ax[1].plot(t, [s.get("level_mm", np.nan) for s in res["series"]])
        ax[2].plot(t, [s["bulge_mm"] for s in res["series"]])
    ax[0].set(xlabel="time [ms]", ylabel="mass inside [g]", title="filling")
    ax[1].set(xlabel="time [ms]", ylabel="fill level above the bottom [mm]", title="fill level")
    ax[2].set(xlabel="time [ms]", ylabel="largest radial bulge [mm]", title="bag bulge")
    ax[0].legend()
    fig.suptitle("Bag filling (paper Figs. 12, 13): wdem spheres in a Newton VBD fabric")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--device", default="cpu")
    ap.add_argument("--out", default="out")
    ap.add_argument("--materials", nargs="+", default=list(MATERIALS), choices=list(presets.PRESETS))
    ap.add_argument("--spheres", type=int, default=600, help="spheres poured per material")
    ap.add_argument("--duration", type=float, default=350.0, help="simulated time per material [ms]")
    ap.add_argument("--samples", type=int, default=40)
    ap.add_argument("--small", action="store_true", help="a tiny, seconds-long run (tests)")
    ap.add_argument("--no-usd", action="store_true")
    args = ap.parse_args(argv)
    wp.config.quiet = True
    if args.small:
        args.spheres, args.duration, args.samples = 60, 40.0, 8
    os.makedirs(args.out, exist_ok=True)
    results = []
    for name in args.materials:
        usd = None if args.no_usd else os.path.join(args.out, f"bag_filling_{name}.usdc")
        res = run_one(name, args.device, args.spheres, args.duration, args.samples, usd)
        f = res["final"]
        print(f"{name}: {f['count']} spheres inside ({1e3 * f['mass_kg']:.1f} g), level {f.get('level_mm', 0):.1f} mm, "
              f"bulge {f['bulge_mm']:.2f} mm, heap slope {f.get('slope', float('nan')):.3f}, spread "
              f"{f.get('spread', float('nan')):.3f} ({res['wall_s']:.0f} s)")
        results.append(res)
    plot(results, os.path.join(args.out, "bag_filling.png"))
    with open(os.path.join(args.out, "bag_filling.json"), "w") as fh:
        json.dump({"materials": results}, fh, indent=1)


if __name__ == "__main__":
    main()
