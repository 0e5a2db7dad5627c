"""A conveyor with a deformable fabric belt (paper section 4.3, Fig. 10): wdem spheres on a
Newton cloth that carries them with the transport velocity LCV.

A fabric strip (a Newton VBD cloth) spans two rollers: its end rows are held. Its wall
coupling has a belt velocity (``SurfaceCoupling(belt_velocity=...)``, LS-DYNA's LCVX: only its
part tangent to the fabric acts), so the spheres a source drops near one end are carried to
the other and fall off; an active region deletes them below the belt. The fabric sags under
the load, and the spheres ride in the trough. The script reports, against time, the belt's
sag (its lowest point below the rollers) and the mass flow off the far end, plots them with a
side view (``fabric_conveyor.png``), writes the numbers (``fabric_conveyor.json``) and an
animated USD stage (``fabric_conveyor.usdc``: the belt and the particles).

Units: the paper's kg-mm-ms (the dry-sand preset of :mod:`wdem.presets`). The fabric's areal
mass, its penalty scale and the two DEM steps per Newton step respect the staggered
coupling's limit (see ``examples/bag_filling.py``).

    python examples/fabric_conveyor.py --device cpu --out out/

The default runs in a few minutes on a laptop CPU; ``--small`` in seconds.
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
LENGTH, WIDTH, CELL = 300.0, 60.0, 10.0  # belt span between the rollers, width, fabric cell [mm]
BELT_SPEED = 0.5  # transport velocity LCVX [mm/ms] (0.5 m/s)
AREAL_DENSITY = 1.0e-6  # [kg/mm^2]
FABRIC_KE = 2.0e-3  # VBD membrane stiffness [kN/mm]
DRAG = 0.2  # viscous drag on the fabric [1/ms]
SFP = 0.2
SUB_STEPS = 2


def newton_belt(device: str):
    """The belt as a VBD cloth in z = 0 from x = -LENGTH/2 to LENGTH/2, end rows held."""
    import newton

    nx, ny = int(LENGTH / CELL), int(WIDTH / CELL)
    b = newton.ModelBuilder(gravity=presets.GRAVITY)
    b.add_cloth_grid(pos=wp.vec3(-LENGTH / 2, -WIDTH / 2, 0.0), rot=wp.quat_identity(), vel=wp.vec3(0.0, 0.0, 0.0),
                     dim_x=nx, dim_y=ny, cell_x=CELL, cell_y=CELL, mass=AREAL_DENSITY * CELL * CELL,
                     tri_ke=FABRIC_KE, tri_ka=FABRIC_KE, tri_kd=1e-6, edge_ke=1e-6, edge_kd=0.0,
                     particle_radius=0.2 * RADIUS)
    for j in range(ny + 1):  # on the rollers: the first and last columns of vertices
        for i in (0, nx):
            b.particle_mass[j * (nx + 1) + i] = 0.0
    b.color()
    return b.finalize(device=device)


def run(device: str, rate_per_ms: float, duration: float, samples: int, usd_path: str | None) -> dict:
    import newton

    import wdem.newton as wn

    p = presets.dry_sand()
    model = newton_belt(device)
    scene = wdem.Scene(gravity=presets.GRAVITY, contact=p.contact)
    m1 = p.material.density * 4.0 / 3.0 * math.pi * (0.95 * RADIUS) ** 3
    t_feed = 0.7 * duration
    scene.add_injection(center=(-0.35 * LENGTH, 0.0, 6.0 * RADIUS), size=(40.0, 0.6 * WIDTH),
                        mass_rate=rate_per_ms * m1, rmin=0.9 * RADIUS, rmax=1.0 * RADIUS, material=p.material,
                        velocity=(BELT_SPEED, 0.0, -1.0), t_end=t_feed)
    scene.add_active_region(lo=(-LENGTH, -WIDTH, -60.0), hi=(LENGTH / 2 + 10 * RADIUS, WIDTH, 80.0),
                            outside="delete")
    link = wn.NewtonCoupling(scene, model)
    coupling = dataclasses.replace(p.coupling, sfp=SFP, belt_velocity=(BELT_SPEED, 0.0, 0.0))
    link.add_cloth(coupling=coupling, name="belt")
    sim = link.build(device=device, capacity=int(rate_per_ms * t_feed * 1.2) + 64)
    solver = newton.solvers.SolverVBD(model, iterations=5)
    h = SUB_STEPS * sim.dt
    steps = max(1, int(round(duration / h)))
    every = max(1, steps // samples)
    st0, st1 = model.state(), model.state()
    writer = open_usd(usd_path, sim) if usd_path else None
    t_hist, sag, present, fed = [], [], [], []
    t0 = time.perf_counter()
    for k in range(steps):
        st0.clear_forces()
        wn.apply_drag(model, st0, DRAG)  # fabric drag, on the device
        link.step(st0, h)
        solver.step(st0, st1, None, None, h)
        st0, st1 = st1, st0
        if (k + 1) % every == 0 or k == steps - 1:
            t_hist.append(sim.time)
            sag.append(float(-st0.particle_q.numpy()[:, 2].min()))
            present.append(float(sim.masses().sum()) if sim.count else 0.0)
            fed.append(rate_per_ms * m1 * min(sim.time, t_feed))
            if writer is not None:
                writer.write_frame(sim)
    if writer is not None:
        writer.close()
    t = np.array(t_hist)
    gone = np.array(fed) - np.array(present)  # mass that left the belt [kg]
    flow = np.gradient(gone, t) if len(t) > 2 else np.zeros_like(t)
    x = sim.positions() if sim.count else np.zeros((0, 3))
    return {"time_ms": t.tolist(), "sag_mm": sag, "on_belt_kg": present, "left_kg": gone.tolist(),
            "flow_kg_per_ms": flow.tolist(), "feed_kg_per_ms": rate_per_ms * m1, "final_x": x.tolist(),
            "belt_q": st0.particle_q.numpy().tolist(), "wall_s": time.perf_counter() - t0, "dem_dt_ms": sim.dt}


def plot(res: dict, path: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    t = np.array(res["time_ms"])
    fig, ax = plt.subplots(1, 3, figsize=(14, 3.8))
    ax[0].plot(t, res["sag_mm"])
    ax[0].set(xlabel="time [ms]", ylabel="belt sag [mm]", title="lowest point below the rollers")
    ax[1].plot(t, 1e6 * np.array(res["flow_kg_per_ms"]), label="off the far end")
    ax[1].axhline(1e6 * res["feed_kg_per_ms"], ls="--", color="k", label="fed by the source")
    ax[1].set(xlabel="time [ms]", ylabel="mass flow [g/s]", title="mass flow")
    ax[1].legend()
    q = np.array(res["belt_q"])
    x = np.array(res["final_x"]).reshape(-1, 3)
    sc = ax[2].scatter(x[:, 0], x[:, 2], s=3, c=x[:, 1], cmap="viridis")
    ax[2].plot(q[:, 0], q[:, 2], ",", color="0.5")
    ax[2].set(xlabel="x [mm]", ylabel="z [mm]", title="side view at the end", aspect="equal")
    fig.colorbar(sc, ax=ax[2], label="y [mm]")
    fig.suptitle("Fabric conveyor (paper Fig. 10): transport velocity on a Newton VBD belt")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--device", default="cpu")
    ap.add_argument("--out", default="out")
    ap.add_argument("--rate", type=float, default=4.0, help="spheres fed per ms")
    ap.add_argument("--duration", type=float, default=800.0, help="simulated time [ms]")
    ap.add_argument("--samples", type=int, default=40)
    ap.add_argument("--small", action="store_true", help="a tiny, seconds-long run (tests)")
    ap.add_argument("--no-usd", action="store_true")
    args = ap.parse_args(argv)
    wp.config.quiet = True
    if args.small:
        args.rate, args.duration, args.samples = 1.0, 80.0, 10
    os.makedirs(args.out, exist_ok=True)
    res = run(args.device, args.rate, args.duration, args.samples,
              None if args.no_usd else os.path.join(args.out, "fabric_conveyor.usdc"))
    tail = np.array(res["flow_kg_per_ms"][-max(1, len(res["flow_kg_per_ms"]) // 4):])
    print(f"sag {res['sag_mm'][-1]:.1f} mm, flow off the end {1e6 * tail.mean():.2f} g/s against "
          f"{1e6 * res['feed_kg_per_ms']:.2f} g/s fed ({res['wall_s']:.0f} s)")
    plot(res, os.path.join(args.out, "fabric_conveyor.png"))
    with open(os.path.join(args.out, "fabric_conveyor.json"), "w") as fh:
        json.dump(res, fh)


if __name__ == "__main__":
    main()
