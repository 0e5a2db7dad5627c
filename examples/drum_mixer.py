"""Drum mixer of two materials of different density (paper Fig. 11), with the Lacey mixing index.

A closed cylindrical drum (a triangle mesh with end caps, axis horizontal along y) is filled
to about 40% with equal-sized spheres of two materials, the presets' foamed clay and dry sand
rescaled to SI units (densities 800 and 2630 kg/m^3, Young's modulus 0.05 GPa, the presets'
friction and EPSD rolling resistance). They start segregated, clay in the left half (x < 0),
sand in the right. After a short settling the drum spins up about its axis
(:class:`wdem.RigidMotion` with an angular-velocity curve) and the bed is transported by
wall friction alone. The Lacey index

    M = (s0^2 - s^2) / (s0^2 - sr^2)

over a grid of cubic cells (side ``--cell`` sphere diameters) follows the mixing:
``s^2`` is the count-weighted variance of the clay fraction of the cells, ``s0^2 = p (1 - p)``
that of the fully segregated bed and ``sr^2 = p (1 - p) / n`` that of a random mixture with
``n`` spheres per cell (p: the clay fraction). M is 0 when segregated and 1 when randomly mixed;
the density difference drives the sand towards the core of the rolling bed, so M levels off
below 1.

    python examples/drum_mixer.py --device cpu --out out/

SI units (kg, m, s). Writes ``drum_mixer.png`` (M against revolutions and cross-sections),
``drum_mixer.json`` and, with usd-core installed, ``drum_mixer.usdc`` (two prototypes, one per
material, and the rotating drum mesh). The defaults (about 1,300 spheres, three revolutions)
run in about a minute on a laptop CPU.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import os
import time

import numpy as np

import wdem
from wdem.analysis import lacey_index
from wdem import presets

D = 6e-3  # sphere diameter [m] (radii uniform in 0.95-1.05 D / 2)
DRUM_R = 12 * D  # drum radius [m]
DRUM_L = 6 * D  # drum length along its axis y [m]
G = 9.81  # gravity [m/s^2]
MM3 = 1e9  # kg/mm^3 -> kg/m^3


def materials() -> tuple[wdem.Material, wdem.Material]:
    """Foamed clay and dry sand of :mod:`wdem.presets` in SI units."""
    out = []
    for name in ("foamed_clay", "dry_sand"):
        m = presets.preset(name).material
        out.append(wdem.Material(density=m.density * MM3, youngs_modulus=m.youngs_modulus * 1e9,
                                 poisson_ratio=m.poisson_ratio, name=name))
    return out[0], out[1]


def drum_mesh(sections: int = 64):
    """The closed drum: a trimesh cylinder of radius DRUM_R and length DRUM_L with its axis along y."""
    import trimesh

    drum = trimesh.creation.cylinder(radius=DRUM_R, height=DRUM_L, sections=sections)
    drum.apply_transform(trimesh.transformations.rotation_matrix(math.pi / 2, [1.0, 0.0, 0.0]))
    return drum


def fill_positions(fill: float, seed: int = 0):
    """Sphere centres on a jittered cubic lattice (pitch 1.06 D) in the lower part of the drum:
    as many as fill ``fill`` of its volume at a packing fraction of 0.6, the lowest lattice
    sites first; radii in 0.95-1.05 D / 2."""
    a = 1.06 * D
    rng = np.random.default_rng(seed)
    r_in = DRUM_R - 0.7 * a
    g = np.arange(-r_in, r_in + 1e-12, a)
    gy = np.arange(-DRUM_L / 2 + 0.7 * a, DRUM_L / 2 - 0.7 * a + 1e-12, a)
    sites = np.array([[x, y, z] for x in g for z in g for y in gy if x * x + z * z <= r_in * r_in])
    want = int(round(fill * math.pi * DRUM_R**2 * DRUM_L * 0.6 / (math.pi / 6 * D**3)))
    order = np.lexsort((sites[:, 0], sites[:, 2]))  # by height, then across
    pos = sites[order[: min(want, len(sites))]]
    pos = pos + rng.uniform(-0.005, 0.005, pos.shape) * D  # no two touch
    rad = 0.5 * D * rng.uniform(0.95, 1.05, len(pos))
    return pos, rad


def lacey(pos: np.ndarray, is_a: np.ndarray, cell: float, min_count: int = 4) -> float:
    """Lacey mixing index of species A (bool mask) over cubic cells of side ``cell`` [m] of a
    grid fixed in space with a cell corner on the drum axis (so that the initial interface
    x = 0 runs along cell faces); cells with fewer than ``min_count`` spheres are left out
    (:func:`wdem.analysis.lacey_index`)."""
    return lacey_index(pos, is_a, cell, origin=(0.0, 0.0, 0.0), min_count=min_count)


def build(omega: float, t_spin: float, fill: float, device: str, seed: int = 0, fric: tuple | None = None):
    """The drum scene, compiled: spheres at rest until ``t_spin`` [s], then the drum spins up to
    ``omega`` [rad/s] over 0.2 s. ``fric``: the Coulomb friction of (clay, sand), each material a
    part with its own law (``*DEFINE_DE_BY_PART``; a clay-sand contact takes the mean); default
    the presets' (the same for both). Returns (sim, clay mask in the order of ``sim.positions()``)."""
    scene, options = make_scene(omega, t_spin, fill, seed, fric)
    sim = scene.build(device=device, **options)
    return sim, sim.material_indices() == 0


def make_scene(omega: float, t_spin: float, fill: float, seed: int = 0, fric: tuple | None = None):
    """The drum scene of :func:`build` and its ``Scene.build`` options: (scene, options)."""
    clay, sand = materials()
    p = presets.dry_sand()  # the presets' damping, friction and rolling resistance
    contact = wdem.ContactModel(ndamp=p.contact.ndamp, tdamp=p.contact.tdamp, fric=p.contact.fric,
                                fricr=p.contact.fricr, rolling="epsd")
    scene = wdem.Scene(gravity=(0.0, 0.0, -G), contact=contact)
    pos, rad = fill_positions(fill, seed)
    left = pos[:, 0] < 0.0
    f_clay, f_sand = fric if fric is not None else (contact.fric, contact.fric)
    scene.add_spheres(pos[left], rad[left], material=clay, contact=dataclasses.replace(contact, fric=f_clay))
    scene.add_spheres(pos[~left], rad[~left], material=sand, contact=dataclasses.replace(contact, fric=f_sand))
    spin = wdem.Curve([0.0, t_spin, t_spin + 0.2], [0.0, 0.0, omega])
    scene.add_mesh(drum_mesh(), coupling=wdem.SurfaceCoupling(fric_s=0.5, fric_d=p.coupling.fric_d, damp=0.5),
                   motion=wdem.RigidMotion(angular_velocity=spin, axis=(0.0, 1.0, 0.0), center=(0.0, 0.0, 0.0)),
                   name="drum")
    return scene, {"dt_safety": 0.3}


def run(revolutions: float = 3.0, froude: float = 0.05, fill: float = 0.4, settle: float = 0.3, cell: float = 3.0,
        device: str = "cpu", samples_per_rev: int = 24, usd_path: str | None = None, seed: int = 0,
        fric: tuple | None = None) -> dict:
    """Settle for ``settle`` [s], then turn the drum ``revolutions`` times at the Froude number
    ``omega^2 R / g`` (0.05: the rolling regime). Returns the numbers and three snapshots."""
    omega = math.sqrt(froude * G / DRUM_R)
    period = 2 * math.pi / omega
    sim, is_clay = build(omega, settle, fill, device, seed, fric)
    writer = None
    if usd_path is not None:
        try:
            from wdem.io import UsdWriter

            writer = UsdWriter.from_simulation(usd_path, sim, fps=samples_per_rev)
        except ImportError:
            writer = None
    t0 = time.perf_counter()
    sim.run(settle)
    if writer is not None:
        writer.write_frame(sim)
    times, index = [0.0], [lacey(sim.positions(), is_clay, cell * D)]
    snaps = {"start": sim.positions()}
    n = max(1, int(round(revolutions * samples_per_rev)))
    for k in range(n):
        sim.run(period / samples_per_rev)
        times.append(sim.time - settle)
        index.append(lacey(sim.positions(), is_clay, cell * D))
        if writer is not None:
            writer.write_frame(sim)
        if k == n // 3:
            snaps["early"] = sim.positions()
    wall = time.perf_counter() - t0
    if writer is not None:
        writer.close()
    snaps["end"] = sim.positions()
    revs = np.asarray(times) / period
    return {"n": int(sim.n), "n_clay": int(is_clay.sum()), "dt_s": sim.dt, "wall_s": wall, "omega_rad_s": omega,
            "froude": froude, "period_s": period, "cell_m": cell * D, "time_s": times, "revolutions": revs.tolist(),
            "lacey": index, "lacey_final": float(np.mean(index[-max(1, samples_per_rev // 2):])),
            "snapshots": snaps, "snapshot_revs": {"start": 0.0, "early": float(revs[n // 3 + 1]),
                                                   "end": float(revs[-1])}, "is_clay": is_clay}


def plot(res: dict, path: str) -> None:
    """Lacey index against revolutions, and cross-sections (x-z) at the start, early and at the end."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig = plt.figure(figsize=(13, 4.2))
    ax = fig.add_subplot(1, 4, 1)
    ax.plot(res["revolutions"], res["lacey"], "k.-")
    ax.axhline(1.0, color="0.5", ls=":", lw=1)
    ax.axhline(0.0, color="0.5", ls=":", lw=1)
    ax.set_xlabel("drum revolutions")
    ax.set_ylabel("Lacey mixing index M")
    ax.set_title(f"Fr = {res['froude']:g} ({res['omega_rad_s']:.2f} rad/s)")
    ax.set_ylim(-0.1, 1.1)
    ax.grid(alpha=0.3)
    th = np.linspace(0.0, 2 * math.pi, 200)
    clay = res["is_clay"]
    for k, key in enumerate(("start", "early", "end")):
        a = fig.add_subplot(1, 4, 2 + k)
        x = res["snapshots"][key]
        a.scatter(x[clay, 0], x[clay, 2], s=6, c="tab:green", label="foamed clay")
        a.scatter(x[~clay, 0], x[~clay, 2], s=6, c="tab:blue", label="dry sand")
        a.plot(DRUM_R * np.cos(th), DRUM_R * np.sin(th), "k-", lw=1)
        a.set_aspect("equal")
        a.set_xticks([])
        a.set_yticks([])
        a.set_title(f"{res['snapshot_revs'][key]:.2f} rev", fontsize=9)
        if k == 0:
            a.legend(loc="upper center", fontsize=8, ncol=2)
    fig.suptitle("Drum mixer (paper Fig. 11): foamed clay (green) and dry sand (blue), view along the axis")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--device", default="cpu")
    ap.add_argument("--out", default="out")
    ap.add_argument("--duration", type=float, default=None,
                    help="simulated time of rotation [s] (default: --revolutions turns)")
    ap.add_argument("--revolutions", type=float, default=3.0, help="drum revolutions")
    ap.add_argument("--froude", type=float, default=0.05, help="Froude number omega^2 R / g")
    ap.add_argument("--fill", type=float, default=0.4, help="filled fraction of the drum volume")
    ap.add_argument("--cell", type=float, default=3.0, help="Lacey cell size [sphere diameters]")
    ap.add_argument("--samples", type=int, default=24, help="Lacey samples (and USD frames) per revolution")
    ap.add_argument("--no-usd", action="store_true", help="skip the USD output")
    ap.add_argument("--fric", type=float, nargs=2, default=None, metavar=("CLAY", "SAND"),
                    help="per-part Coulomb friction of clay and sand (default: the presets', 0.57 for both)")
    args = ap.parse_args(argv)
    os.makedirs(args.out, exist_ok=True)
    revs = args.revolutions
    if args.duration is not None:
        revs = args.duration * math.sqrt(args.froude * G / DRUM_R) / (2 * math.pi)
    usd = None if args.no_usd else os.path.join(args.out, "drum_mixer.usdc")
    res = run(revs, args.froude, args.fill, cell=args.cell, device=args.device, samples_per_rev=args.samples,
              usd_path=usd, fric=tuple(args.fric) if args.fric else None)
    png = os.path.join(args.out, "drum_mixer.png")
    plot(res, png)
    summary = {k: v for k, v in res.items() if k not in ("snapshots", "is_clay")}
    with open(os.path.join(args.out, "drum_mixer.json"), "w") as fh:
        json.dump(summary, fh, indent=1)
    m = res["lacey"]
    print(f"{res['n']} spheres ({res['n_clay']} clay), dt {res['dt_s']:.3g} s, {res['wall_s']:.1f} s wall; "
          f"Lacey M: {m[0]:.2f} at the start, {res['lacey_final']:.2f} after {res['revolutions'][-1]:.1f} revolutions")
    print(f"wrote {png}")


if __name__ == "__main__":
    main()
