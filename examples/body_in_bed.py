"""A Newton rigid body pushed through a wdem particle bed: drag force against depth.

A flat plate (a Newton box body, driven at a constant speed: infinite mass and inertia, so
Newton moves it kinematically) is pushed vertically, edge first, into a bed of glass beads
settled in a box. wdem computes the beads' contact forces on the plate through
:class:`wdem.newton.NewtonCoupling`, which hands them to the body as ``body_f``; the script
records that force against the insertion depth.

Granular penetration resistance grows with depth, roughly linearly at slow speed, as the
confining pressure does (the weight of the grains above); the plot adds the least-squares
line through the origin of the force against depth inside the bed for scale.
It plots ``body_in_bed.png``, writes ``body_in_bed.json`` and an animated USD stage
``body_in_bed.usdc`` (the plate mesh and the beads).

    python examples/body_in_bed.py --device cpu --out out/

The default (about 3,000 beads) runs in a few minutes on a laptop CPU; ``--small`` in seconds.
"""

import argparse
import json
import os
import time

import numpy as np
import warp as wp

import wdem
from wdem.io import open_usd

RADIUS = 2.0e-3  # bead radius [m]
RHO = 2500.0  # glass [kg/m^3]
SPEED = 0.05  # insertion speed [m/s]


def bed(nx: int, nz: int, seed: int = 0):
    """Beads on a jittered lattice in a square box of nx x nx columns, nz layers high."""
    a = 2.05 * RADIUS
    g = np.stack(np.meshgrid(np.arange(nx), np.arange(nx), np.arange(nz), indexing="ij"), -1).reshape(-1, 3)
    x = (g - [(nx - 1) / 2, (nx - 1) / 2, 0.0]) * a + [0.0, 0.0, RADIUS]
    rng = np.random.default_rng(seed)
    return x + rng.uniform(-0.05, 0.05, x.shape) * RADIUS, rng.uniform(0.9, 1.0, len(x)) * RADIUS


def plate_model(top: float, half_width: float, device: str):
    """The plate as a Newton box body (half extents: ``half_width`` x 1.5 mm x 2 ``half_width``)
    above the bed, moving down at SPEED with no mass (kinematic)."""
    import newton

    b = newton.ModelBuilder(gravity=(0.0, 0.0, 0.0))
    hz = 2.0 * half_width
    body = b.add_body(xform=wp.transform((0.0, 0.0, top + hz + RADIUS), wp.quat_identity()))
    b.add_shape_box(body, hx=half_width, hy=1.5e-3, hz=hz, cfg=newton.ModelBuilder.ShapeConfig(density=0.0))
    model = b.finalize(device=device)
    model.body_inv_mass.zero_()  # driven: the beads' force does not change its motion
    model.body_inv_inertia.zero_()
    return model, body


def run(device: str, nx: int, nz: int, settle: float, depth: float, samples: int, usd_path: str | None) -> dict:
    import newton

    import wdem.newton as wn

    x, r = bed(nx, nz)
    half = nx * 2.05 * RADIUS / 2
    law = wdem.ContactModel(ndamp=0.5, tdamp=0.3, fric=0.4, fricr=0.02, normk=0.01)
    mat = wdem.Material(RHO, 5e7, 0.25)
    scene = wdem.Scene(gravity=(0.0, 0.0, -9.81), contact=law)
    scene.add_spheres(x, r, material=mat)
    wall = wdem.SurfaceCoupling(fric_s=0.4, damp=0.3)
    scene.add_plane(point=(0.0, 0.0, 0.0), normal=(0.0, 0.0, 1.0))
    for s in (-1.0, 1.0):
        scene.add_plane(point=(s * half, 0.0, 0.0), normal=(-s, 0.0, 0.0))
        scene.add_plane(point=(0.0, s * half, 0.0), normal=(0.0, -s, 0.0))
    top0 = float(x[:, 2].max()) + RADIUS
    model, body = plate_model(top0, 0.3 * half, device)
    link = wn.NewtonCoupling(scene, model)
    link.add_body(body, coupling=wall, name="plate")
    sim = link.build(device=device)
    # settle the bed with the plate held above it (the coupling's walls start at the model's pose)
    sim.run(settle)
    z = sim.positions()[:, 2]
    surface = float(np.percentile(z, 99)) + RADIUS
    solver = newton.solvers.SolverSemiImplicit(model, angular_damping=0.0)
    st0, st1 = model.state(), model.state()
    q = st0.body_q.numpy()
    tip0 = float(q[0][2]) - 2.0 * 0.3 * half
    st0.body_qd.assign(np.array([[0.0, 0.0, -SPEED, 0.0, 0.0, 0.0]], dtype=np.float32))
    n_sub = 4
    h = n_sub * sim.dt
    travel = (tip0 - surface) + depth
    steps = int(travel / SPEED / h)
    every = max(1, steps // samples)
    writer = open_usd(usd_path, sim) if usd_path else None
    depth_hist, force_hist = [], []
    t0 = time.perf_counter()
    for k in range(steps):
        st0.clear_forces()
        link.step(st0, h)
        solver.step(st0, st1, None, None, h)
        st0, st1 = st1, st0
        if (k + 1) % every == 0:
            f = link.body_wrench(0)[0]
            tip = float(st0.body_q.numpy()[0][2]) - 2.0 * 0.3 * half
            depth_hist.append(surface - tip)
            force_hist.append(float(f[2]))  # upward resistance on the plate [N]
            if writer is not None:
                writer.write_frame(sim)
    if writer is not None:
        writer.close()
    d, f = np.array(depth_hist), np.array(force_hist)
    inside = d > 2 * RADIUS
    # slope of F against depth inside the bed (least squares through the origin)
    slope = float(np.sum(f[inside] * d[inside]) / np.sum(d[inside] ** 2)) if inside.sum() > 2 else float("nan")
    return {"depth_m": d.tolist(), "force_N": f.tolist(), "slope_N_per_m": slope, "beads": int(sim.n),
            "plate_width_m": 0.6 * half, "surface_m": surface, "wall_s": time.perf_counter() - t0}


def plot(res: dict, path: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    d, f = 1e3 * np.array(res["depth_m"]), np.array(res["force_N"])
    fig, ax = plt.subplots(figsize=(5.5, 4))
    ax.plot(d, f, ".-", label="wdem beads on the Newton plate")
    if np.isfinite(res["slope_N_per_m"]):
        ax.plot(d, res["slope_N_per_m"] * d / 1e3, "--", label=f"linear fit, {res['slope_N_per_m']:.3g} N/m")
    ax.set(xlabel="insertion depth of the plate's edge [mm]", ylabel="resisting force [N]",
           title="A Newton body pushed into a wdem bed")
    ax.legend()
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--device", default="cpu")
    ap.add_argument("--out", default="out")
    ap.add_argument("--nx", type=int, default=16, help="bead columns per side")
    ap.add_argument("--nz", type=int, default=12, help="bead layers")
    ap.add_argument("--settle", type=float, default=0.15, help="settling time [s]")
    ap.add_argument("--depth", type=float, default=0.015, help="final depth of the plate's edge [m]")
    ap.add_argument("--samples", type=int, default=40)
    ap.add_argument("--small", action="store_true", help="a tiny, seconds-long run (tests)")
    ap.add_argument("--no-usd", action="store_true")
    args = ap.parse_args(argv)
    wp.config.quiet = True
    if args.small:
        args.nx, args.nz, args.settle, args.depth, args.samples = 8, 5, 0.03, 0.004, 10
    os.makedirs(args.out, exist_ok=True)
    res = run(args.device, args.nx, args.nz, args.settle, args.depth, args.samples,
              None if args.no_usd else os.path.join(args.out, "body_in_bed.usdc"))
    print(f"{res['beads']} beads: resisting force {res['force_N'][-1]:.3g} N at {1e3 * res['depth_m'][-1]:.1f} mm, "
          f"{res['slope_N_per_m']:.3g} N/m ({res['wall_s']:.0f} s)")
    plot(res, os.path.join(args.out, "body_in_bed.png"))
    with open(os.path.join(args.out, "body_in_bed.json"), "w") as fh:
        json.dump(res, fh, indent=1)


if __name__ == "__main__":
    main()
