"""Silo discharge through a circular orifice (paper Fig. 9), against the Beverloo correlation.

A flat-bottomed cylindrical silo (a triangle mesh: side wall and a floor with a circular
orifice of diameter D = 6 d) is filled with spheres of mean diameter d on a jittered lattice.
They settle under gravity on a plug that closes the orifice; at the opening the plug (a second
mesh wall, moved by a :class:`wdem.RigidMotion` velocity curve) drops away and the silo
discharges. Spheres three diameters below the floor leave the active region and are deleted.
The script measures the bulk density of the settled fill (in its interior) and the discharged
mass against time, fits the steady discharge rate W and compares it with the Beverloo
correlation

    W = C rho_b sqrt(g) (D - k d)^(5/2),   C in [0.55, 0.65],  k in [1.3, 1.6],

whose band runs from C = 0.55, k = 1.6 (lowest) to C = 0.65, k = 1.3 (highest).

    python examples/hopper.py --device cpu --out out/

SI units (kg, m, s). Glass-like beads: d = 5 mm (radii +-10%), 2500 kg/m^3, E = 0.2 GPa (hard
enough that contact overlaps stay below ~0.3% of d), NDAMP = TDAMP = 0.3, sliding friction FRIC
(``--fric``, default 0.2) and a little EPSD rolling resistance (FRICR = 0.01); walls FRICS 0.3.
The rate falls slowly with friction: measured C at k = 1.45 is 0.56 at FRIC 0.2, 0.51-0.52 at
0.3 and 0.49 at 0.5, where it lies about 3% below the band's lowest extreme (the band at
D = 6 d corresponds to C = 0.505-0.70 at k = 1.45).

Writes ``hopper.png`` (discharged mass against time with the band, and side views),
``hopper.json`` (the numbers) and, with usd-core installed, ``hopper.usdc`` (one prototype; the
silo and the plug as meshes). The defaults (about 5,500 spheres, 2.5 s of discharge) take about
two minutes on a laptop CPU; ``--height``, ``--silo`` and ``--duration`` scale the run.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import time
from dataclasses import asdict, dataclass

import numpy as np

import wdem
from wdem.calibrate import silo_mesh

G = 9.81  # gravity [m/s^2]
D_MEAN = 5e-3  # mean sphere diameter d [m]; radii uniform in (0.9, 1.1) d / 2
RHO = 2500.0  # particle density [kg/m^3]
BAND = {"low": (0.55, 1.6), "high": (0.65, 1.3)}  # Beverloo (C, k) at the band's extremes


@dataclass(frozen=True)
class Grains:
    """Material and contact parameters of the beads (SI)."""

    fric: float = 0.2  # FRIC, sphere-sphere sliding friction [-]
    fricr: float = 0.01  # FRICR (EPSD rolling resistance) and the walls' FRICD [-]
    damp: float = 0.3  # NDAMP = TDAMP = the walls' DAMP [-]
    wall_fric: float = 0.3  # the walls' FRICS [-]
    youngs_modulus: float = 2e8  # [Pa]


def beverloo(rho_b: float, orifice: float, d: float, c: float, k: float, g: float = G) -> float:
    """Beverloo mass discharge rate ``C rho_b sqrt(g) (D - k d)^(5/2)`` [kg/s] (0 if D <= k d)."""
    return c * rho_b * math.sqrt(g) * max(orifice - k * d, 0.0) ** 2.5


def plug_mesh(radius: float, sections: int = 24):
    """A flat disc of ``radius`` [m] at z = 0 (a fan of triangles) closing the orifice."""
    th = np.linspace(0.0, 2 * math.pi, sections, endpoint=False)
    verts = [[0.0, 0.0, 0.0]] + [[radius * math.cos(t), radius * math.sin(t), 0.0] for t in th]
    faces = [[0, 1 + s, 1 + (s + 1) % sections] for s in range(sections)]
    return np.asarray(verts), np.asarray(faces)


def fill_positions(silo_radius: float, height: float, seed: int = 0):
    """Sphere centres on a jittered cubic lattice of pitch 1.12 d inside the silo, up to
    ``height`` [m], and radii uniform in (0.9, 1.1) d / 2: no two touch at the start."""
    a = 1.12 * D_MEAN
    rng = np.random.default_rng(seed)
    inner = silo_radius * math.cos(math.pi / 48) - 0.6 * a
    g = np.arange(-inner, inner + 1e-12, a)
    xy = np.array([[x, y] for x in g for y in g if x * x + y * y <= inner * inner])
    layers = int(height / a)
    pos = np.concatenate([np.column_stack([xy, np.full(len(xy), 0.6 * a + k * a)]) for k in range(layers)])
    pos = pos + rng.uniform(-0.01, 0.01, pos.shape) * D_MEAN
    rad = 0.5 * D_MEAN * rng.uniform(0.9, 1.1, len(pos))
    return pos, rad


def bulk_density(pos: np.ndarray, rad: np.ndarray, silo_radius: float, rho: float = RHO) -> tuple[float, float]:
    """Bulk density [kg/m^3] and packing fraction of a settled fill: the solid volume of the
    spheres whose centres lie in an inner cylinder (two diameters from the wall and the floor,
    three below the free surface) over that cylinder's volume."""
    z_top = float(np.percentile(pos[:, 2], 99.0))
    r_in, z_lo = silo_radius - 2 * D_MEAN, 2 * D_MEAN
    z_hi = max(z_top - 3 * D_MEAN, z_lo + 2 * D_MEAN)  # a shallow (test-size) fill: its lower part
    inside = (np.hypot(pos[:, 0], pos[:, 1]) < r_in) & (pos[:, 2] > z_lo) & (pos[:, 2] < z_hi)
    phi = float(np.sum(4.0 / 3.0 * math.pi * rad[inside] ** 3)) / (math.pi * r_in**2 * (z_hi - z_lo))
    return rho * phi, phi


def steady_rate(t: np.ndarray, m: np.ndarray, total: float, lo: float = 0.1, hi: float = 0.5):
    """Least-squares slope [kg/s] of discharged mass against time while it lies between
    ``lo`` and ``hi`` of the total mass (past the start-up transient, before the silo runs low),
    and that window's (t_start, t_end). None when fewer than 4 samples lie in the window."""
    sel = (m >= lo * total) & (m <= hi * total)
    if sel.sum() < 4:
        return None, None
    slope = float(np.polyfit(t[sel], m[sel], 1)[0])
    return slope, (float(t[sel][0]), float(t[sel][-1]))


def build(silo_d: float, orifice_d: float, height_d: float, t_open: float, device: str, grains: Grains,
          seed: int = 0):
    """The silo scene (sizes in sphere diameters), its plug opening at ``t_open`` [s], compiled;
    returns (sim, geometry dict)."""
    silo_r = 0.5 * silo_d * D_MEAN
    scene, options = make_scene(silo_d, orifice_d, height_d, t_open, grains, seed)
    sim = scene.build(device=device, **options)
    return sim, {"silo_radius": silo_r, "orifice": orifice_d * D_MEAN, "wall_height": 1.6 * height_d * D_MEAN}


def make_scene(silo_d: float = 16.0, orifice_d: float = 6.0, height_d: float = 48.0, t_open: float = 0.45,
               grains: Grains = Grains(), seed: int = 0):
    """The silo scene of :func:`build` (uncompiled) and its ``Scene.build`` options: (scene, options)."""
    silo_r = 0.5 * silo_d * D_MEAN
    orifice = orifice_d * D_MEAN
    height = height_d * D_MEAN
    g = grains
    mat = wdem.Material(density=RHO, youngs_modulus=g.youngs_modulus, poisson_ratio=0.3, name="glass_beads")
    contact = wdem.ContactModel(ndamp=g.damp, tdamp=g.damp, fric=g.fric, fricr=g.fricr, rolling="epsd")
    scene = wdem.Scene(gravity=(0.0, 0.0, -G), contact=contact)
    pos, rad = fill_positions(silo_r, height, seed)
    scene.add_spheres(pos, rad, material=mat)
    wall = wdem.SurfaceCoupling(fric_s=g.wall_fric, fric_d=g.fricr, damp=g.damp)
    wall_h = 1.6 * height
    scene.add_mesh(silo_mesh(silo_r, wall_h, orifice, sections=48, rings=4), coupling=wall, name="silo")
    # the plug: at rest until t_open, then down at 2 m/s (faster than the spheres can follow)
    drop = wdem.Curve([0.0, t_open, t_open + 0.005], [[0, 0, 0], [0, 0, 0], [0, 0, -2.0]])
    scene.add_mesh(plug_mesh(0.5 * orifice + D_MEAN), coupling=wdem.SurfaceCoupling(damp=g.damp),
                   motion=wdem.RigidMotion(velocity=drop), name="plug")
    # spheres three diameters below the floor have been discharged: delete them
    m = silo_r + 2 * D_MEAN
    scene.add_active_region(lo=(-m, -m, -3 * D_MEAN), hi=(m, m, wall_h + 10 * D_MEAN))
    return scene, {"dt_safety": 0.3}  # a granular flow, not single damped impacts


def run(silo_d: float = 16.0, orifice_d: float = 6.0, height_d: float = 48.0, settle: float = 0.45,
        duration: float = 2.5, device: str = "cpu", grains: Grains = Grains(), seed: int = 0,
        samples_per_s: float = 100.0, usd_path: str | None = None, usd_fps: float = 25.0) -> dict:
    """Fill a silo of ``silo_d`` sphere diameters with a lattice ``height_d`` diameters tall, let
    it settle for ``settle`` [s], open the orifice of ``orifice_d`` diameters and discharge for
    ``duration`` [s].

    Returns a dict of the numbers (times from the opening [s], discharged mass [kg], bulk
    density, fitted rate and the Beverloo band) and the settled and final sphere positions.
    """
    sim, geo = build(silo_d, orifice_d, height_d, settle, device, grains, seed)
    n0 = sim.count  # spheres in the silo (sim.n counts the pool's slots)
    total = float(sim.masses().sum())
    d = float(2.0 * sim.radii().mean())
    writer = None
    if usd_path is not None:
        try:
            from wdem.io import UsdWriter

            writer = UsdWriter.from_simulation(usd_path, sim, fps=usd_fps)
        except ImportError:
            writer = None
    usd_every = max(1, int(round(samples_per_s / usd_fps)))
    t0 = time.perf_counter()

    def frame(k: int) -> None:
        if writer is not None and k % usd_every == 0:
            writer.write_frame(sim)

    frame(0)
    n_settle = max(1, int(round(settle * samples_per_s)))
    for k in range(n_settle):
        sim.run(settle / n_settle)
        frame(k + 1)
    settled = sim.positions()
    rho_b, phi = bulk_density(settled, sim.radii(), geo["silo_radius"])
    t_open = sim.time
    times, discharged = [0.0], [0.0]
    n_run = max(1, int(round(duration * samples_per_s)))
    for k in range(n_run):
        sim.run(duration / n_run)
        frame(n_settle + k + 1)
        x, m = sim.positions(), sim.masses()
        times.append(sim.time - t_open)
        discharged.append(total - float(m[x[:, 2] > -D_MEAN].sum()))  # below the floor by d, or deleted
    wall = time.perf_counter() - t0
    if writer is not None:
        writer.close()
    t, md = np.asarray(times), np.asarray(discharged)
    rate, window = steady_rate(t, md, total)
    band = {name: beverloo(rho_b, geo["orifice"], d, c, k) for name, (c, k) in BAND.items()}
    return {
        "n": int(n0), "dt_s": sim.dt, "wall_s": wall, "d_m": d, "orifice_m": geo["orifice"],
        "silo_diameter_m": 2 * geo["silo_radius"], "D_over_d": geo["orifice"] / d, "total_kg": total,
        "packing_fraction": phi, "bulk_density": rho_b, "settle_s": t_open, "time_s": times,
        "discharged_kg": discharged, "rate_kg_s": rate, "fit_window_s": window,
        "beverloo_low_kg_s": band["low"], "beverloo_high_kg_s": band["high"],
        "within_band": rate is not None and band["low"] <= rate <= band["high"],
        "C_at_k_1p45": None if rate is None else rate / beverloo(rho_b, geo["orifice"], d, 1.0, 1.45),
        "grains": asdict(grains), "seed": seed, "settled": settled, "final": sim.positions(), "geometry": geo,
    }


def plot(res: dict, path: str) -> None:
    """Discharged mass against time with the Beverloo band, and side views before and after."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig = plt.figure(figsize=(12, 5))
    ax = fig.add_subplot(1, 2, 1)
    t, m = np.asarray(res["time_s"]), np.asarray(res["discharged_kg"])
    ax.plot(t, m, "k-", lw=2, label="wdem")
    if res["rate_kg_s"] is not None:
        t_a, t_b = res["fit_window_s"]
        m_a = float(np.interp(t_a, t, m))
        tt = np.linspace(t_a, t[-1], 50)
        lo, hi = res["beverloo_low_kg_s"], res["beverloo_high_kg_s"]
        ax.fill_between(tt, m_a + lo * (tt - t_a), m_a + hi * (tt - t_a), color="tab:orange", alpha=0.35,
                        label=f"Beverloo band {lo:.3f}-{hi:.3f} kg/s")
        ax.plot([t_a, t_b], [m_a, m_a + res["rate_kg_s"] * (t_b - t_a)], "r--",
                label=f"fit W = {res['rate_kg_s']:.3f} kg/s")
    ax.axhline(res["total_kg"], color="0.5", lw=0.8, ls=":", label=f"mass of the fill {res['total_kg']:.3g} kg")
    ax.set_xlabel("time since opening [s]")
    ax.set_ylabel("discharged mass [kg]")
    ax.set_title(f"Silo discharge, D = {res['D_over_d']:.1f} d, rho_b = {res['bulk_density']:.0f} kg/m^3")
    ax.legend(loc="upper left")
    ax.grid(alpha=0.3)
    geo = res["geometry"]
    rs, o, h = geo["silo_radius"], 0.5 * geo["orifice"], geo["wall_height"]
    for k, (key, title) in enumerate((("settled", "settled (t = 0)"), ("final", f"t = {t[-1]:.2f} s"))):
        a = fig.add_subplot(1, 4, 3 + k)
        x = res[key]
        slab = np.abs(x[:, 1]) < 2 * D_MEAN
        a.scatter(x[slab, 0], x[slab, 2], s=2, c="tab:blue")
        a.plot([-rs, -rs, -o], [h, 0, 0], "k-", [rs, rs, o], [h, 0, 0], "k-", lw=1.2)
        a.set_xlim(-rs - 2 * D_MEAN, rs + 2 * D_MEAN)
        a.set_ylim(-4 * D_MEAN, 0.8 * h)
        a.set_aspect("equal")
        a.set_title(f"slice |y| < 2d, {title}", fontsize=9)
        a.set_xticks([])
        a.set_yticks([])
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--device", default="cpu")
    ap.add_argument("--out", default="out")
    ap.add_argument("--duration", type=float, default=2.5, help="discharge time after the opening [s]")
    ap.add_argument("--settle", type=float, default=0.45, help="settling time before the opening [s]")
    ap.add_argument("--silo", type=float, default=16.0, help="silo diameter [sphere diameters]")
    ap.add_argument("--orifice", type=float, default=6.0, help="orifice diameter D [sphere diameters]")
    ap.add_argument("--height", type=float, default=48.0, help="height of the lattice fill [sphere diameters]")
    ap.add_argument("--fric", type=float, default=Grains.fric, help="sphere-sphere friction FRIC [-]")
    ap.add_argument("--fricr", type=float, default=Grains.fricr, help="rolling resistance FRICR [-]")
    ap.add_argument("--seed", type=int, default=0, help="seed of the lattice jitter and the radii")
    ap.add_argument("--no-usd", action="store_true", help="skip the USD output")
    args = ap.parse_args(argv)
    os.makedirs(args.out, exist_ok=True)
    usd = None if args.no_usd else os.path.join(args.out, "hopper.usdc")
    grains = Grains(fric=args.fric, fricr=args.fricr)
    res = run(args.silo, args.orifice, args.height, args.settle, args.duration, args.device, grains, args.seed,
              usd_path=usd)
    png = os.path.join(args.out, "hopper.png")
    plot(res, png)
    summary = {k: v for k, v in res.items() if k not in ("settled", "final")}
    with open(os.path.join(args.out, "hopper.json"), "w") as fh:
        json.dump(summary, fh, indent=1)
    w = res["rate_kg_s"]
    print(f"{res['n']} spheres, d = {1e3 * res['d_m']:.2f} mm, D/d = {res['D_over_d']:.2f}, dt {res['dt_s']:.3g} s, "
          f"{res['wall_s']:.1f} s wall")
    print(f"bulk density {res['bulk_density']:.0f} kg/m^3 (packing fraction {res['packing_fraction']:.3f})")
    if w is None:
        print("discharge too short for a steady rate: raise --duration")
    else:
        print(f"steady rate W = {w:.4f} kg/s (C = {res['C_at_k_1p45']:.3f} at k = 1.45); Beverloo band "
              f"{res['beverloo_low_kg_s']:.4f}-{res['beverloo_high_kg_s']:.4f} kg/s: "
              f"{'within' if res['within_band'] else 'OUTSIDE'}")
    print(f"wrote {png}")


if __name__ == "__main__":
    main()
