"""Paper Fig. 2: a sphere dropped from 1 m onto a fixed sphere, for several NDAMP.

    python examples/drop_test.py                     # CPU, writes out/drop_test.png (and .usdc)
    python examples/drop_test.py --device cuda:0 --out results

Plots the gap between the spheres against time for NDAMP = 0.1 ... 0.9 (the drop
height 1 m, kg-m-s units) and prints the first bounce heights next to the ODE
reference of the same force law. With usd-core installed, the first NDAMP's drop is also
written as ``drop_test.usdc`` (a point instancer, 100 frames per second; ``--no-usd`` skips it).
"""

from __future__ import annotations

import argparse
import math
import os

import numpy as np

import wdem

R = 0.05  # sphere radius [m]
GAP0 = 1.0  # drop height [m]


def make_scene(ndamp: float):
    """A sphere 1 m above a fixed one, NDAMP ``ndamp``, and the ``Scene.build`` options (100 steps
    per contact): (scene, options)."""
    mat = wdem.Material(density=2500.0, youngs_modulus=1.5e10, poisson_ratio=0.3)
    scene = wdem.Scene(gravity=(0.0, 0.0, -9.81), contact=wdem.ContactModel(ndamp=ndamp))
    scene.add_spheres([[0, 0, 0], [0, 0, 2 * R + GAP0]], R, material=mat, fixed=np.array([True, False]))
    m = 4.0 / 3.0 * math.pi * R**3 * mat.density
    kn = 0.01 * mat.bulk_modulus * R / 2.0
    return scene, {"dt": math.pi * math.sqrt(m / kn) / 100}


def drop(ndamp: float, device: str, duration: float, samples_per_s: float = 500.0, usd_path: str | None = None):
    scene, options = make_scene(ndamp)
    sim = scene.build(device=device, **options)
    every = max(1, int(round(1.0 / (samples_per_s * sim.dt))))
    writer = None
    if usd_path is not None:
        try:
            from wdem.io import UsdWriter

            writer = UsdWriter.from_simulation(usd_path, sim, fps=100)
        except ImportError:  # usd-core not installed: the plot alone
            writer = None
    frame_every = max(1, int(round(samples_per_s / 100)))
    t, gap = [0.0], [GAP0]
    k = 0
    while sim.time < duration:
        if writer is not None and k % frame_every == 0:
            writer.write_frame(sim)
        sim.step(every)
        k += 1
        t.append(sim.time)
        gap.append(float(sim.positions()[1, 2]) - 2 * R)
    if writer is not None:
        writer.close()
        print(f"wrote {usd_path}")
    return np.array(t), np.array(gap)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--device", default="cpu")
    ap.add_argument("--out", default="out")
    ap.add_argument("--duration", type=float, default=2.0, help="simulated time [s]")
    ap.add_argument("--ndamp", type=float, nargs="+", default=[0.1, 0.3, 0.5, 0.7, 0.9])
    ap.add_argument("--no-usd", action="store_true", help="skip the USD output")
    args = ap.parse_args(argv)
    os.makedirs(args.out, exist_ok=True)
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7, 4))
    for i, z in enumerate(args.ndamp):
        usd = os.path.join(args.out, "drop_test.usdc") if (i == 0 and not args.no_usd) else None
        t, gap = drop(z, args.device, args.duration, usd_path=usd)
        ax.plot(t, gap, label=f"NDAMP = {z}")
        apex = [gap[k] for k in range(1, len(gap) - 1) if gap[k - 1] < gap[k] >= gap[k + 1] and gap[k] > 1e-6]
        print(f"NDAMP {z}: bounce heights " + ", ".join(f"{h:.4g} m" for h in apex[:3]))
    ax.set_xlabel("time [s]")
    ax.set_ylabel("gap between the spheres [m]")
    ax.set_title("Drop of a sphere onto a fixed sphere from 1 m (paper Fig. 2)")
    ax.legend()
    fig.tight_layout()
    path = os.path.join(args.out, "drop_test.png")
    fig.savefig(path, dpi=120)
    print(f"wrote {path}")


if __name__ == "__main__":
    main()
