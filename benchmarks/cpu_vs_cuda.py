"""Same scene on two devices (results agree) and run-to-run determinism (runs repeat bitwise).

    python benchmarks/cpu_vs_cuda.py --device cpu --out cpu.npz
    python benchmarks/cpu_vs_cuda.py --device cuda:0 --out cuda.npz
    python benchmarks/cpu_vs_cuda.py --compare cpu.npz cuda.npz

Cases: a two-sphere oblique collision with friction and spin (to separation), and 100
steps of a 1000-sphere bed falling onto a plane (friction, rolling). Each case runs
twice on the device; the script reports whether the two runs are bitwise identical.
"""

from __future__ import annotations

import argparse
import sys

import numpy as np
import warp as wp

import wdem


def collision(device: str, precision: str = "float32") -> wdem.Simulation:
    mat = wdem.Material(density=2500.0, youngs_modulus=5e6, poisson_ratio=0.3)
    contact = wdem.ContactModel(ndamp=0.3, tdamp=0.2, fric=0.4, fricr=0.01)
    scene = wdem.Scene(gravity=(0.0, 0.0, 0.0), contact=contact)
    scene.add_spheres([[-0.0101, 0, 0], [0.0101, 0.004, 0]], 0.01, material=mat,
                      velocities=[[0.5, 0, 0.1], [-0.5, 0, 0]], angular_velocities=[[0, 0, 20.0], [5.0, 0, 0]])
    sim = scene.build(device=device, precision=precision)
    sim.step(400)
    return sim


def bed(device: str, precision: str = "float32", steps: int = 100) -> wdem.Simulation:
    rng = np.random.default_rng(7)
    side = 10
    g = np.stack(np.meshgrid(*(np.arange(side),) * 3, indexing="ij"), -1).reshape(-1, 3) * 0.0105 + 0.006
    x = g + rng.uniform(-5e-4, 5e-4, g.shape)
    r = rng.uniform(0.0045, 0.005, len(x))
    v = rng.normal(0, 0.2, x.shape)
    mat = wdem.Material(density=2500.0, youngs_modulus=5e6, poisson_ratio=0.3)
    contact = wdem.ContactModel(ndamp=0.3, tdamp=0.3, fric=0.5, fricr=0.01, normk=0.1)
    scene = wdem.Scene(contact=contact)
    scene.add_spheres(x, r, material=mat, velocities=v)
    scene.add_plane()
    sim = scene.build(device=device, precision=precision)
    sim.step(steps)
    return sim


def state(sim: wdem.Simulation) -> dict[str, np.ndarray]:
    return {"x": sim.positions(), "v": sim.velocities(), "w": sim.angular_velocities()}


def run(device: str) -> dict[str, np.ndarray]:
    out = {}
    for name, fn in (("collision", collision), ("bed", bed)):
        a, b = state(fn(device)), state(fn(device))
        for k in a:
            out[f"{name}_{k}"] = a[k]
            out[f"{name}_{k}_bitwise_repeat"] = np.array(np.array_equal(a[k], b[k]))
    return out


def compare(fa: str, fb: str) -> bool:
    a, b = np.load(fa), np.load(fb)
    ok = True
    for k in sorted(a.files):
        if k.endswith("_bitwise_repeat"):
            print(f"{k}: {fa}: {bool(a[k])}  {fb}: {bool(b[k])}")
            ok &= bool(a[k]) and bool(b[k])
            continue
        scale = max(float(np.abs(a[k]).max()), 1e-30)
        err = float(np.abs(a[k] - b[k]).max()) / scale
        print(f"{k}: max |diff| / max |value| = {err:.3e}")
        ok &= err < 1e-4
    return ok


if __name__ == "__main__":
    ap = argparse.ArgumentParser()
    ap.add_argument("--device", default="cpu")
    ap.add_argument("--out", default=None)
    ap.add_argument("--compare", nargs=2, default=None)
    args = ap.parse_args()
    if args.compare:
        sys.exit(0 if compare(*args.compare) else 1)
    wp.config.quiet = True
    res = run(args.device)
    np.savez(args.out or f"state_{args.device.replace(':', '')}.npz", **res)
    for k, v in res.items():
        if k.endswith("_bitwise_repeat"):
            print(k, bool(v))
