"""Pour a few hundred spheres into a bin and write what people look at: USD, VTK and a PNG.

    python examples/usd_export.py                          # CPU, writes into out/
    python examples/usd_export.py --device cuda:0 --n 5000 --duration 1.0

Writes
  out/pour.usdc      a PointInstancer (one sphere prototype per material) with a frame every
                     --frame-dt of simulated time, and the bin as a mesh: open it in usdview,
                     Omniverse or Houdini (frames are time codes; the simulated time is
                     /World.wdem:time)
  out/pour_vtk/      particles_NNNNNN.vtu and particles.pvd for ParaView (Glyph: sphere,
                     scale array "radius", factor 2), and bin.vtu
  out/pour.png       side and top views of the final state, coloured by speed

Two materials (sand-coloured and blue spheres) stream down from a loose, narrow column into
an open bin of plane walls, in kg-m-s units, with friction and elastic-plastic rolling resistance so the
heap comes to rest.
"""

from __future__ import annotations

import argparse
import os
import time

import numpy as np

import wdem
from wdem.io import UsdWriter, VtkWriter

HALF = 0.05  # half width of the bin [m]


def pour_scene(n: int, seed: int = 0) -> wdem.Scene:
    """n spheres (r 4-6 mm) in a loose, narrow column (4 x 4 per layer) above the floor z = 0 of
    an open bin 2 HALF wide (four side planes)."""
    rng = np.random.default_rng(seed)
    sand = wdem.Material(density=2600.0, youngs_modulus=5e6, poisson_ratio=0.3, name="sand")
    glass = wdem.Material(density=2500.0, youngs_modulus=5e6, poisson_ratio=0.25, name="glass")
    contact = wdem.ContactModel(ndamp=0.9, tdamp=0.5, fric=0.6, fricr=0.3, rolling="epsd")
    scene = wdem.Scene(gravity=(0.0, 0.0, -9.81), contact=contact)
    side, spacing = 4, 0.0135
    k = np.arange(n)
    grid = np.stack([k % side, (k // side) % side, k // (side * side)], axis=1).astype(float)
    pos = (grid - [(side - 1) / 2, (side - 1) / 2, 0]) * spacing + [0.0, 0.0, 0.02]
    pos += rng.uniform(-0.001, 0.001, pos.shape)
    radii = rng.uniform(0.004, 0.006, n)
    vel = rng.normal(0.0, 0.02, (n, 3))
    blue = rng.random(n) < 0.3
    for mat, mask in ((sand, ~blue), (glass, blue)):
        scene.add_spheres(pos[mask], radii[mask], material=mat, velocities=vel[mask])
    scene.add_plane(point=(0.0, 0.0, 0.0), normal=(0.0, 0.0, 1.0))
    for axis in (0, 1):
        for sign in (1.0, -1.0):
            normal = np.zeros(3)
            normal[axis] = sign
            scene.add_plane(point=-HALF * normal, normal=normal)
    return scene


def bin_mesh() -> tuple[np.ndarray, list[list[int]]]:
    """The floor and side walls of the bin as one mesh (five quads, 0.1 m high walls)."""
    h = 0.1
    c = [(-HALF, -HALF), (HALF, -HALF), (HALF, HALF), (-HALF, HALF)]
    points = np.array([(x, y, 0.0) for x, y in c] + [(x, y, h) for x, y in c])
    faces = [[0, 3, 2, 1]] + [[k, (k + 1) % 4, (k + 1) % 4 + 4, k + 4] for k in range(4)]
    return points, faces


def plot(sim, path: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.collections import EllipseCollection

    x, r = sim.positions(), sim.radii()
    speed = np.linalg.norm(sim.velocities(), axis=1)
    fig, axes = plt.subplots(1, 2, figsize=(11, 5), layout="constrained")
    for ax, (i, j), title in zip(axes, ((0, 2), (0, 1)), ("side view (x-z)", "top view (x-y)")):
        order = np.argsort(x[:, 1] if j == 2 else x[:, 2])  # draw the nearer spheres last
        coll = EllipseCollection(2 * r[order], 2 * r[order], np.zeros(len(r)), units="xy",
                                 offsets=x[order][:, [i, j]], offset_transform=ax.transData, cmap="viridis",
                                 edgecolors="k", linewidths=0.2)
        coll.set_array(speed[order])
        ax.add_collection(coll)
        pad = 0.005
        ax.set_xlim(-HALF - pad, HALF + pad)
        ax.set_ylim((-pad, x[:, 2].max() + 0.01) if j == 2 else (-HALF - pad, HALF + pad))
        ax.set_aspect("equal")
        ax.set_title(title)
        ax.set_xlabel("x [m]")
        ax.set_ylabel("z [m]" if j == 2 else "y [m]")
    top = x[:, 2].max() + 0.01
    axes[0].plot([-HALF, -HALF, HALF, HALF], [top, 0.0, 0.0, top], color="0.3", lw=1.5)
    axes[1].plot([-HALF, HALF, HALF, -HALF, -HALF], [-HALF, -HALF, HALF, HALF, -HALF], color="0.3", lw=1.5)
    fig.colorbar(coll, ax=axes, label="speed [m/s]", shrink=0.8)
    fig.suptitle(f"{sim.n} spheres poured into a bin, t = {sim.time:.3f} s")
    fig.savefig(path, dpi=120)
    plt.close(fig)


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--device", default="cpu")
    ap.add_argument("--out", default="out")
    ap.add_argument("--n", type=int, default=400, help="number of spheres")
    ap.add_argument("--duration", type=float, default=1.0, help="simulated time [s]")
    ap.add_argument("--frame-dt", type=float, default=0.01, help="simulated time between output frames [s]")
    ap.add_argument("--fps", type=float, default=30.0, help="playback rate of the USD stage [frames/s]")
    args = ap.parse_args(argv)
    os.makedirs(args.out, exist_ok=True)

    sim = pour_scene(args.n).build(device=args.device)
    every = max(1, int(round(args.frame_dt / sim.dt)))
    walls, faces = bin_mesh()
    usd_path = os.path.join(args.out, "pour.usdc")
    vtk_dir = os.path.join(args.out, "pour_vtk")
    t0 = time.perf_counter()
    with UsdWriter.from_simulation(usd_path, sim, fps=args.fps) as usd, VtkWriter(vtk_dir) as vtk:
        usd.write_mesh("bin", walls, faces)
        vtk.write_mesh("bin", walls, faces)

        class Both:  # one output object writing both files
            @staticmethod
            def write_frame(s) -> None:
                usd.write_frame(s)
                vtk.write_frame(s)

        sim.run(args.duration, progress=True, output=Both, output_every=every)
        frames = usd.frames
    wall = time.perf_counter() - t0
    png = os.path.join(args.out, "pour.png")
    plot(sim, png)
    z = sim.positions()[:, 2]
    print(f"{sim.n} spheres, {sim.steps} steps of {sim.dt:.3g} s in {wall:.1f} s; {frames} frames")
    print(f"final heap: top z = {z.max():.3f} m, kinetic energy {sim.kinetic_energy():.3g} J")
    print(f"wrote {usd_path}, {vtk_dir}/particles.pvd, {png}")


if __name__ == "__main__":
    main()
