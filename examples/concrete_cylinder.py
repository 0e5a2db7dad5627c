"""Paper Fig. 15: brittle fracture of a bonded concrete cylinder under impact loading.

    python examples/concrete_cylinder.py                      # CPU, writes out/concrete_cylinder.png
    python examples/concrete_cylinder.py --device cuda:0 --duration 0.4

Units kg-mm-ms (force kN, stress GPa). A cylinder h = 100 mm, r = 20 mm is filled with spheres of
radii 1.5 and 1.0 mm (half of the solid volume each) by ``wdem.packing.fill(..., method="dense")``
and bonded with ElasticBond (BDFORM 2) at the paper's BONDR = 3.75 mm: concrete E = 30 GPa,
nu = 0.2, rho = 2.4e-6 kg/mm^3, fracture energy FENRGK = FENRGS = 1e-4 kN/mm (100 J/m^2). It
stands on a rigid floor; a rigid platen hits its top face at 1 mm/ms and keeps moving. Broken
bonds are micro-cracks: the plot colours the spheres of a central slice (|y| < 2.5 mm) and of the
outer surface by their intact-bond fraction, blue = fully bonded, red = fully debonded.
"""

from __future__ import annotations

import argparse
import logging
import os
import time

import numpy as np

import wdem
from wdem.io import open_usd

H, R = 100.0, 20.0  # [mm]
V_IMPACT = 1.0  # [mm/ms]


def build(device: str, precision: str, seed: int):
    scene, options = make_scene(precision, seed)
    sim = scene.build(device=device, **options)
    return sim, scene.sphere_arrays()["position"]


def make_scene(precision: str = "float32", seed: int = 0):
    """The packed, bonded cylinder, the floor and the platen: (scene, ``Scene.build`` options)."""
    import trimesh

    cyl = trimesh.creation.cylinder(radius=R, height=H, sections=96)
    t0 = time.perf_counter()
    x, r = wdem.packing.fill(cyl, radii=[1.5, 1.0], fractions=[0.5, 0.5], method="dense", seed=seed)
    x = x + np.array([0.0, 0.0, 0.5 * H])  # the floor at z = 0
    print(f"packed {len(x)} spheres in {time.perf_counter() - t0:.1f} s")
    concrete = wdem.Material(density=2.4e-6, youngs_modulus=30.0, poisson_ratio=0.2, name="concrete")
    # contact between loose fragments and with the walls: stiffness of the order of kappa r
    scene = wdem.Scene(gravity=(0.0, 0.0, -9.81e-3), contact=wdem.ContactModel(normk=1.0, ndamp=0.3, fric=0.5))
    ids = scene.add_spheres(x, r, concrete)
    scene.add_bonds(ids, wdem.ElasticBond(pbk_sf=1.0, pbs_sf=1.0, fenrgk=1.0e-4, fenrgs=1.0e-4, bondr=3.75, alpha=0.1),
                    volume=cyl.volume)
    scene.add_plane(point=(0.0, 0.0, 0.0), normal=(0.0, 0.0, 1.0))
    top = float((x[:, 2] + r).max())
    platen = trimesh.creation.box(extents=[3 * R, 3 * R, 5.0])
    platen.apply_translation([0.0, 0.0, top + 2.5 + 0.02])
    scene.add_mesh(platen, coupling=wdem.SurfaceCoupling(sfp=1.0, damp=0.3),
                   motion=wdem.RigidMotion(velocity=(0.0, 0.0, -V_IMPACT)), name="platen")
    return scene, {"precision": precision, "dt_safety": 1.0}


def plot(sim, x0: np.ndarray, path: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    x = sim.positions()
    f = sim.bonds.intact_fraction()
    fig = plt.figure(figsize=(11, 7))
    ax = fig.add_axes([0.05, 0.08, 0.32, 0.8])
    sl = np.abs(x0[:, 1]) < 2.5
    sc = ax.scatter(x[sl, 0], x[sl, 2], c=f[sl], s=12, cmap="coolwarm_r", vmin=0.0, vmax=1.0)
    ax.set_aspect("equal")
    ax.set_xlabel("x [mm]")
    ax.set_ylabel("z [mm]")
    ax.set_title("central slice |y| < 2.5 mm")
    ax3 = fig.add_axes([0.38, 0.04, 0.45, 0.88], projection="3d")
    rad = np.hypot(x0[:, 0], x0[:, 1])
    shell = rad > R - 3.0
    front = shell & (x0[:, 1] < 0)
    ax3.scatter(x[front, 0], x[front, 1], x[front, 2], c=f[front], s=4, cmap="coolwarm_r", vmin=0.0, vmax=1.0)
    ax3.set_box_aspect((1, 1, 2.5))
    ax3.set_title(f"surface, t = {sim.time:.3f} ms")
    fig.colorbar(sc, cax=fig.add_axes([0.87, 0.2, 0.02, 0.6]), label="intact-bond fraction")
    fig.suptitle(f"Concrete cylinder, impact {V_IMPACT} mm/ms: {sim.bonds.broken_count()} of {sim.bonds.count} "
                 "bonds broken (paper Fig. 15)")
    fig.savefig(path, dpi=120)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--device", default="cpu")
    ap.add_argument("--out", default="out")
    ap.add_argument("--duration", type=float, default=0.12, help="simulated time after impact [ms]")
    ap.add_argument("--precision", default="float32", choices=["float32", "float64"])
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args(argv)
    logging.basicConfig(level=logging.WARNING)
    os.makedirs(args.out, exist_ok=True)
    sim, x0 = build(args.device, args.precision, args.seed)
    print(f"{sim.n} spheres, {sim.bonds.count} bonds ({2 * sim.bonds.count / sim.n:.1f} per sphere), dt = {sim.dt:.3g} ms")
    t0 = time.perf_counter()
    writer = open_usd(os.path.join(args.out, "concrete_cylinder.usdc"), sim)  # a frame per chunk
    if writer is not None:
        writer.write_frame(sim)
    chunks = 6
    for k in range(chunks):
        sim.run(args.duration / chunks)
        if writer is not None:
            writer.write_frame(sim)
        f = sim.bonds.intact_fraction()
        print(f"t = {sim.time:.4f} ms: {sim.bonds.broken_count()} bonds broken, "
              f"{np.sum(f < 0.5)} spheres less than half bonded, "
              f"platen force {sim.wall_load(0).force[2]:.3g} kN")
    wall = time.perf_counter() - t0
    if writer is not None:
        writer.close()
    print(f"{sim.steps} steps in {wall:.1f} s ({sim.n * sim.steps / wall:.3g} particle-steps/s)")
    path = os.path.join(args.out, "concrete_cylinder.png")
    plot(sim, x0, path)
    print(f"wrote {path}")


if __name__ == "__main__":
    main()
