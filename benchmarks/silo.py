"""Silo benchmark: spheres in a triangle-mesh silo, wall cost vs particle cost.

A closed cylindrical silo (radius 0.25 m, flat floor) tessellated into about
``--triangles`` triangles holds ``--n`` spheres (r = 5 mm, the settled-bed material of
``bed.py``: hooke-equivalent stiffness, friction 0.5 with history) on a jittered
lattice; they settle under gravity for ``--settle-time`` at dt = 1e-4 s, then ``--steps`` steps are
timed (at dt = 1e-5 s, as the settled-bed benchmark). The wall part (pose update + sphere-triangle contact kernel) is timed alone by
relaunching it ``--steps`` times on the same state (on CUDA in graphs of 20 launches, as the
step loop runs); the particle part is the rest.

    python benchmarks/silo.py --device cpu --n 100000 --triangles 10000
    python benchmarks/silo.py --device cuda:0 --n 100000 --triangles 10000 --json out/silo.jsonl
"""

from __future__ import annotations

import argparse
import math
import platform
import time

import numpy as np
import warp as wp

import wdem
from bed import E, NU, R, RHO, hooke_kn
from records import append_jsonl


def silo_mesh(radius: float, height: float, triangles: int) -> tuple[np.ndarray, np.ndarray]:
    """A closed cylinder (side, floor and lid) of about ``triangles`` triangles, axis z, floor at z = 0."""
    sections = max(16, int(round(math.sqrt(triangles * math.pi * radius / height / 2.0))) * 2)
    rings = max(1, int(round(triangles / (2 * sections))) - 1)
    th = np.linspace(0.0, 2 * math.pi, sections, endpoint=False)
    zs = np.linspace(0.0, height, rings + 1)
    verts = [[radius * math.cos(t), radius * math.sin(t), z] for z in zs for t in th]
    faces = []
    for k in range(rings):
        for s in range(sections):
            a = k * sections + s
            b = k * sections + (s + 1) % sections
            faces += [[a, b, b + sections], [a, b + sections, a + sections]]
    for z, base in ((0.0, 0), (height, rings * sections)):
        c = len(verts)
        verts.append([0.0, 0.0, z])
        for s in range(sections):
            faces.append([c, base + s, base + (s + 1) % sections])
    return np.asarray(verts), np.asarray(faces)


def silo_scene(n: int, triangles: int, seed: int = 0, state=None):
    """The silo with n spheres on a lattice, or at ``state = (positions, velocities, spins)``."""
    a = 2.2 * R
    radius = 0.25
    inner = radius * math.cos(math.pi / 16) - 0.6 * a
    g = np.arange(-radius, radius, a) + 0.5 * a
    xy = np.array([[x, y] for x in g for y in g if x * x + y * y < inner**2])
    layers = int(math.ceil(n / len(xy)))
    height = (layers + 2) * a
    rng = np.random.default_rng(seed)
    pos = np.concatenate([np.column_stack([xy, np.full(len(xy), a * (k + 0.5))]) for k in range(layers)])[:n]
    pos = pos + rng.uniform(-0.08, 0.08, pos.shape) * R
    rad = R * rng.uniform(0.9, 1.0, len(pos))
    vel = spin = None
    if state is not None:
        pos, vel, spin = state
    mat = wdem.Material(density=RHO, youngs_modulus=E, poisson_ratio=NU)
    contact = wdem.ContactModel(ndamp=0.215, tdamp=0.215, fric=0.5, fricr=0.0, normk=-hooke_kn(), sheark=2 / 7)
    scene = wdem.Scene(gravity=(0.0, 0.0, -9.81), contact=contact)
    scene.add_spheres(pos, rad, material=mat, velocities=vel, angular_velocities=spin)
    verts, faces = silo_mesh(radius, height + 0.05, triangles)
    scene.add_mesh((verts, faces), coupling=wdem.SurfaceCoupling(fric_s=0.5, damp=0.215), name="silo")
    return scene, faces.shape[0]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--device", default="cpu")
    ap.add_argument("--n", type=int, default=100_000)
    ap.add_argument("--triangles", type=int, default=10_000)
    ap.add_argument("--settle-time", type=float, default=0.3, help="settling at dt = 1e-4 s before timing [s]")
    ap.add_argument("--steps", type=int, default=200)
    ap.add_argument("--wall-block-dim", type=int, default=None,
                    help="CUDA threads per block of the wall contact kernel (default: the library's)")
    ap.add_argument("--json", default=None, help="append the result as one JSON line")
    args = ap.parse_args()
    scene, n_tri = silo_scene(args.n, args.triangles)
    sim = scene.build(device=args.device, dt=1e-4)
    sim.run(args.settle_time)
    state = (sim.positions(), sim.velocities(), sim.angular_velocities())
    scene, n_tri = silo_scene(args.n, args.triangles, state=state)
    sim = scene.build(device=args.device, dt=1e-5)
    if args.wall_block_dim:
        sim.walls.block_dim = args.wall_block_dim
    sim.step(20)
    wp.synchronize_device(sim.device)
    t0 = time.perf_counter()
    sim.step(args.steps)
    wp.synchronize_device(sim.device)
    total = time.perf_counter() - t0
    walls = sim.walls
    state = sim.state
    if sim.device.is_cuda:
        # as the step loop runs: replayed in CUDA graphs of 20 (host launch latency excluded)
        with wp.ScopedCapture(device=sim.device, force_module_load=True) as cap:
            for _ in range(20):
                walls.accumulate(state)
        reps = max(1, args.steps // 20)
        wp.capture_launch(cap.graph)
        wp.synchronize_device(sim.device)
        t0 = time.perf_counter()
        for _ in range(reps):
            wp.capture_launch(cap.graph)
        wp.synchronize_device(sim.device)
        wall = (time.perf_counter() - t0) * args.steps / (20 * reps)
    else:
        t0 = time.perf_counter()
        for _ in range(args.steps):
            walls.accumulate(state)
        wp.synchronize_device(sim.device)
        wall = time.perf_counter() - t0
    sim.context.forces.zero_()
    if sim.rotational:
        sim.context.torques.zero_()
    near = int(np.count_nonzero(walls.mask.numpy()))
    from bed import contacts_per_sphere

    cps = contacts_per_sphere(sim.positions(), sim.radii())
    res = {
        "benchmark": "silo", "device": str(sim.device), "name": getattr(sim.device, "name", ""),
        "cpu": platform.processor() or platform.machine(), "n": sim.n, "triangles": n_tri,
        "near_wall": near, "contacts_per_sphere": cps, "steps": args.steps, "total_s": total, "wall_s": wall,
        "particle_s": total - wall, "wall_fraction": wall / total, "wall_block_dim": walls.block_dim,
        "particle_steps_per_s": sim.n * args.steps / total, "bytes_per_sphere": sim.device_bytes() / sim.n,
    }
    print(f"silo: {sim.n} spheres ({near} near the wall, {cps:.2f} contacts each), {n_tri} triangles on {sim.device}: "
          f"{res['particle_steps_per_s']:.3g} particle-steps/s; wall part {wall / args.steps * 1e3:.3g} ms/step, "
          f"particle part {(total - wall) / args.steps * 1e3:.3g} ms/step (wall/particle = {wall / (total - wall):.2f})")
    append_jsonl(args.json, res)


if __name__ == "__main__":
    main()
