"""Funnel study of the paper's Fig. 8: five materials flow through the same funnel.

The presets of :mod:`wdem.presets` (foamed clay, dry sand, wet sand, fresh concrete,
"water"; kg-mm-ms-kN-GPa units) fill the same conical funnel (a ``trimesh`` surface of
revolution, coupled with each preset's particle-wall friction) and are released. The
presets run as one :class:`wdem.Batch` (one simulation of five variants that never interact,
each bitwise its own single run, each with its own automatic time step). The
script plots the discharged mass (particles below the outlet) against time for all five
and a side view of each at the same instant, and writes the numbers as JSON.

    python examples/funnel_study.py --device cpu --out out/

Defaults finish in about a minute on a laptop CPU; ``--layers`` and ``--duration`` scale it.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import time

import numpy as np

import wdem
from wdem.io import open_usd
from wdem import presets

RADIUS = 2.5  # particle radius [mm] (0.9 to 1.0 of it); the funnel scales with it
TOP_R = 16.0 * RADIUS  # funnel radius at the top [mm]
OUT_R = 4.0 * RADIUS  # outlet radius [mm]
CONE_H = 20.0 * RADIUS  # height of the cone [mm]
SPOUT = 4.0 * RADIUS  # length of the cylindrical spout below the outlet [mm]


def funnel_mesh(sections: int = 48):
    """A funnel (cone over a short spout, open at both ends) as a trimesh surface of revolution."""
    import trimesh

    profile = np.array([[OUT_R, -SPOUT], [OUT_R, 0.0], [TOP_R, CONE_H], [TOP_R, CONE_H + 12.0 * RADIUS]])
    return trimesh.creation.revolve(profile, sections=sections)


def fill_positions(layers: int, seed: int = 0):
    """Spheres on a jittered lattice inside the cone, ``layers`` layers from just above the outlet."""
    a = 2.1 * RADIUS
    rng = np.random.default_rng(seed)
    pts = []
    for k in range(layers):
        z = 2.0 * RADIUS + a * k
        r_here = OUT_R + (TOP_R - OUT_R) * min(z, CONE_H) / CONE_H - 1.3 * a
        g = np.arange(-r_here, r_here + 1e-9, a)
        pts += [[x, y, z] for x in g for y in g if x * x + y * y <= r_here * r_here]
    pos = np.asarray(pts) + rng.uniform(-0.05, 0.05, (len(pts), 3))
    rad = rng.uniform(0.9, 1.0, len(pos)) * RADIUS
    return pos, rad


def make_scene(name: str, layers: int):
    """The funnel filled with material ``name`` (a preset): (scene, ``Scene.build`` options)."""
    p = presets.preset(name)
    pos, rad = fill_positions(layers)
    scene = wdem.Scene(gravity=presets.GRAVITY, contact=p.contact)
    scene.add_spheres(pos, rad, material=p.material)
    scene.add_mesh(funnel_mesh(), coupling=p.coupling, name="funnel")
    # the outlet is open: spheres leave through it and fall freely (no floor) until they pass
    # z = -44 radii, below the plotted range, where the active region freezes them (they stay in
    # the outputs, counted as discharged, and cost nothing more)
    box = TOP_R + 4.0 * RADIUS
    scene.add_active_region(lo=(-box, -box, -44.0 * RADIUS), hi=(box, box, CONE_H + 40.0 * RADIUS), outside="freeze")
    return scene, {}


def run_all(names, device: str, layers: int, duration: float, samples: int = 40, usd_dir: str | None = None):
    """All presets ``names`` through the funnel as one :class:`wdem.Batch` (each preset keeps its
    own automatic time step, ``dt="own"``: every variant is bitwise its single run). Returns one
    result dict per preset; ``wall_s`` is the batch's wall time (shared by all)."""
    made = [make_scene(name, layers) for name in names]
    batch = wdem.Batch(made, names=list(names)).build(device=device, dt="own")
    masses = [batch.masses(k) for k in range(len(batch))]
    times = [[0.0] for _ in names]
    discharged = [[0.0] for _ in names]
    snaps = [None] * len(names)
    t0 = time.perf_counter()
    writers = [open_usd(os.path.join(usd_dir, f"funnel_study_{name}.usdc"), batch.sim(k)) if usd_dir else None
               for k, name in enumerate(names)]
    for k, w in enumerate(writers):
        if w is not None:
            w.write_frame(batch.sim(k))
    for j in range(samples):
        batch.run(duration / samples)
        for k, w in enumerate(writers):
            sim = batch.sim(k)
            if w is not None:
                w.write_frame(sim)
            z = batch.positions(k)[:, 2]
            times[k].append(sim.time)
            discharged[k].append(float(masses[k][z < -SPOUT].sum()))
            if j == samples // 2 - 1:
                snaps[k] = batch.positions(k)
    for w in writers:
        if w is not None:
            w.close()
    wall = time.perf_counter() - t0
    return [{"name": name, "time_ms": times[k], "discharged_kg": discharged[k], "total_kg": float(masses[k].sum()),
             "n": int(len(masses[k])), "dt_ms": batch.dts[k], "wall_s": wall, "snapshot_ms": duration / 2,
             "snapshot": snaps[k]} for k, name in enumerate(names)]


def run_one(name: str, device: str, layers: int, duration: float, samples: int = 40, usd_dir: str | None = None):
    """One preset alone (a batch of one): its result dict of :func:`run_all`."""
    return run_all([name], device, layers, duration, samples, usd_dir=usd_dir)[0]


def plot(results, path: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig = plt.figure(figsize=(13, 7))
    ax = fig.add_subplot(2, 1, 1)
    for res in results:
        ax.plot(res["time_ms"], np.asarray(res["discharged_kg"]) / res["total_kg"], label=res["name"].replace("_", " "))
    ax.set_xlabel("time [ms]")
    ax.set_ylabel("discharged mass fraction [-]")
    ax.set_title("Funnel study (paper Fig. 8): same funnel, five presets")
    ax.legend()
    ax.grid(alpha=0.3)
    prof = np.array([[OUT_R, -SPOUT], [OUT_R, 0.0], [TOP_R, CONE_H], [TOP_R, CONE_H + 12.0 * RADIUS]])
    views = []
    for k, res in enumerate(results):
        a = fig.add_subplot(2, len(results), len(results) + k + 1)
        views.append(a)
        x = res["snapshot"]
        sc = a.scatter(x[:, 0], x[:, 2], s=3, c=x[:, 1], cmap="viridis", vmin=-TOP_R, vmax=TOP_R)
        a.plot(prof[:, 0], prof[:, 1], "k-", lw=1)
        a.plot(-prof[:, 0], prof[:, 1], "k-", lw=1)
        a.set_xlim(-TOP_R - 2 * RADIUS, TOP_R + 2 * RADIUS)
        a.set_ylim(-40 * RADIUS, CONE_H + 14 * RADIUS)
        a.set_aspect("equal")
        a.set_title(f"{res['name'].replace('_', ' ')}\nt = {res['snapshot_ms']:.0f} ms", fontsize=9)
        a.set_xticks([])
        a.set_yticks([])
    fig.tight_layout()
    # one colour bar for the side views: the depth y of each sphere (the view is along y)
    fig.colorbar(sc, ax=views, label="depth y [mm]", shrink=0.8, pad=0.01)
    fig.savefig(path, dpi=110)
    plt.close(fig)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--device", default="cpu")
    ap.add_argument("--out", default="out")
    ap.add_argument("--duration", type=float, default=700.0, help="simulated time [ms]")
    ap.add_argument("--layers", type=int, default=8, help="lattice layers of the initial fill")
    args = ap.parse_args()
    os.makedirs(args.out, exist_ok=True)
    results = run_all(presets.PRESETS, args.device, args.layers, args.duration, usd_dir=args.out)
    plot(results, os.path.join(args.out, "funnel_study.png"))
    summary = [{k: v for k, v in r.items() if k != "snapshot"} for r in results]
    with open(os.path.join(args.out, "funnel_study.json"), "w") as fh:
        json.dump(summary, fh, indent=1)
    for r in summary:
        frac = r["discharged_kg"][-1] / r["total_kg"]
        print(f"{r['name']:15s} {r['n']:5d} spheres, dt {r['dt_ms']:.3g} ms: {100 * frac:5.1f}% discharged after "
              f"{r['time_ms'][-1]:.0f} ms")
    print(f"the five presets ran as one wdem.Batch in {summary[0]['wall_s']:.1f} s wall")
    print(f"wrote {os.path.join(args.out, 'funnel_study.png')}")


if __name__ == "__main__":
    main()
