"""Paper Fig. 16: a pre-cracked glass plate pulled apart (16a), or a plate pre-notched on the
left side (16b, ``--notch``).

    python examples/precrack_glass.py                  # CPU, writes out/precrack_glass.png
    python examples/precrack_glass.py --notch --device cuda:0 --spacing 0.2

Units kg-mm-ms (force kN, stress GPa). A 40 x 40 mm glass plate (E = 70 GPa, nu = 0.22,
rho = 2.5e-6 kg/mm^3, fracture energy 8 J/m^2 = 8e-6 kN/mm) is a monolayer of spheres on a
hexagonal lattice (spacing 0.5 mm) bonded with ElasticBond in plane stress (``dim=2``,
BONDR = 1.5 spacings). The pre-crack is a shell rectangle through the plate, normal to the load:
no bond crosses it (PRECRK). The top and bottom rows are grips moving apart at 0.5 mm/ms (each),
the plate starts with the matching linear velocity profile (a uniform strain rate, no wave from
the grips). The crack runs from the pre-crack tips; the plot colours the spheres by their
intact-bond fraction (blue bonded, red debonded) with the displacements magnified.
"""

from __future__ import annotations

import argparse
import math
import os
import time

import numpy as np

import wdem
from wdem.io import open_usd

W = H = 40.0  # [mm]
V_GRIP = 0.5  # [mm/ms] each grip
HEAVY = 1.0e6  # grip sphere mass factor: kinematic grips


def plate(spacing: float) -> np.ndarray:
    nx = int(round(W / spacing))
    ny = int(round(H / (spacing * math.sqrt(3.0) / 2.0)))
    j, i = np.meshgrid(np.arange(ny), np.arange(nx), indexing="ij")
    x = (i + 0.5 * (j % 2)) * spacing
    y = j * spacing * math.sqrt(3.0) / 2.0
    return np.stack([x.ravel(), y.ravel(), np.zeros(x.size)], axis=1)


def build(device: str, spacing: float, notch: bool, precision: str):
    scene, options = make_scene(spacing, notch, precision)
    # the automatic step sees the light spheres' bonds (the grips are heavy)
    sim = scene.build(device=device, **options)
    return sim, plate(spacing), crack_line(plate(spacing), spacing, notch)


def crack_line(x: np.ndarray, spacing: float, notch: bool) -> tuple[float, float, float]:
    """The pre-crack's extent x0, x1 and its height y_c (between two rows of spheres) [mm]."""
    y = x[:, 1]
    y_mid = 0.5 * (y.min() + y.max())
    y_c = y[np.argmin(np.abs(y - y_mid))] + 0.25 * spacing * math.sqrt(3.0)  # between two rows
    if notch:
        x0, x1 = -1.0, 0.25 * W  # from the left edge
    else:
        x0, x1 = 0.5 * W - 5.0, 0.5 * W + 5.0  # 10 mm central crack
    return x0, x1, y_c


def make_scene(spacing: float, notch: bool, precision: str = "float32"):
    """The plate, its grips' velocities and the bonds across all but the pre-crack:
    (scene, ``Scene.build`` options)."""
    x = plate(spacing)
    y = x[:, 1]
    x0, x1, y_c = crack_line(x, spacing, notch)
    verts = np.array([[x0, y_c, -spacing], [x1, y_c, -spacing], [x1, y_c, spacing], [x0, y_c, spacing]])
    crack = (verts, np.array([[0, 1, 2], [0, 2, 3]]))
    glass = wdem.Material(density=2.5e-6, youngs_modulus=70.0, poisson_ratio=0.22, name="glass")
    r = 0.5 * spacing
    m = 4.0 / 3.0 * math.pi * r**3 * glass.density
    bottom, top = y < y.min() + 1.2 * spacing, y > y.max() - 1.2 * spacing
    vel = np.zeros_like(x)
    vel[:, 1] = V_GRIP * (y - y_c) / (0.5 * (y.max() - y.min()))
    vel[bottom, 1], vel[top, 1] = -V_GRIP, V_GRIP
    mass = np.where(bottom | top, HEAVY * m, m)
    scene = wdem.Scene(gravity=(0.0, 0.0, 0.0), contact=wdem.ContactModel(normk=1.0))
    ids = scene.add_spheres(x, r, glass, velocities=vel, mass=mass, inertia=0.4 * mass * r * r)
    g_c = 8.0e-6
    scene.add_bonds(ids, wdem.ElasticBond(1.0, 1.0, g_c, g_c, 1.5 * spacing, 0.2, precrack=crack), dim=2)
    return scene, {"precision": precision, "dt_safety": 1.0}


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--device", default="cpu")
    ap.add_argument("--out", default="out")
    ap.add_argument("--duration", type=float, default=0.02, help="simulated time [ms]")
    ap.add_argument("--spacing", type=float, default=0.5, help="sphere spacing [mm]")
    ap.add_argument("--notch", action="store_true", help="edge notch on the left (Fig. 16b) instead of a central crack")
    ap.add_argument("--precision", default="float32", choices=["float32", "float64"])
    args = ap.parse_args(argv)
    os.makedirs(args.out, exist_ok=True)
    sim, x0, (c0, c1, y_c) = build(args.device, args.spacing, args.notch, args.precision)
    print(f"{sim.n} spheres, {sim.bonds.count} bonds, dt = {sim.dt:.3g} ms")
    t0 = time.perf_counter()
    writer = open_usd(os.path.join(args.out, "precrack_glass.usdc"), sim)  # a frame per chunk
    if writer is not None:
        writer.write_frame(sim)
    chunks = 8
    for _ in range(chunks):
        sim.run(args.duration / chunks)
        if writer is not None:
            writer.write_frame(sim)
        br = sim.bonds.bond_pairs()[sim.bonds.broken_mask()]
        span = ""
        if len(br):
            mid = 0.5 * (x0[br[:, 0]] + x0[br[:, 1]])
            span = f", cracked between x = {mid[:, 0].min():.1f} and {mid[:, 0].max():.1f} mm"
        print(f"t = {sim.time:.4f} ms: {sim.bonds.broken_count()} bonds broken{span}")
    wall = time.perf_counter() - t0
    if writer is not None:
        writer.close()
    print(f"{sim.steps} steps in {wall:.1f} s")
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    x = sim.positions()
    u = x - x0
    scale = 0.05 * W / max(float(np.abs(u).max()), 1e-12)
    f = sim.bonds.intact_fraction()
    fig, ax = plt.subplots(figsize=(7, 7))
    sc = ax.scatter(x0[:, 0] + scale * u[:, 0], x0[:, 1] + scale * u[:, 1], c=f, s=2, cmap="coolwarm_r",
                    vmin=0.0, vmax=1.0)
    ax.plot([c0, c1], [y_c, y_c], "k-", lw=1.5, label="pre-crack")
    ax.set_aspect("equal")
    ax.set_xlim(-1, W + 1)
    ax.set_xlabel("x [mm]")
    ax.set_ylabel("y [mm]")
    ax.legend(loc="upper right", fontsize=8)
    fig.colorbar(sc, ax=ax, shrink=0.7, label="intact-bond fraction")
    ax.set_title(f"{'Pre-notched' if args.notch else 'Pre-cracked'} glass plate, t = {sim.time:.3f} ms "
                 f"(displacements x {scale:.0f})")
    path = os.path.join(args.out, "precrack_glass.png")
    fig.savefig(path, dpi=130)
    print(f"wrote {path}")


if __name__ == "__main__":
    main()
