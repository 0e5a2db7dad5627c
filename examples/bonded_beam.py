"""Paper Fig. 14: a bonded-particle beam on two supports under gravity, at three discretisations,
against Euler-Bernoulli and Timoshenko beam theory.

    python examples/bonded_beam.py                       # CPU, writes out/bonded_beam.png
    python examples/bonded_beam.py --device cuda:0 --levels 4 6 8

A concrete beam (kg-mm-ms-kN-GPa: E = 30 GPa, nu = 0.2, rho = 2.4e-6 kg/mm^3) of square section
h = 100 mm and span L = 10 h rests on two rows of fixed spheres (frictionless roller supports)
and sags under its own weight (g = 9.81e-3 mm/ms^2). It is discretised with n x n spheres per
section on a simple cubic lattice (spacing h / n), bonded with ElasticBond (BDFORM 2, BONDR = 1.5
spacings), relaxed to rest with global damping near critical for the first bending mode, in
float64 (gravity strains a concrete beam by ~1e-8, far below float32 resolution). The
mid-span deflection (relative to the supports) converges towards Timoshenko's value
``5 q L^4 / (384 E I) + q L^2 / (8 k G A)`` (q the weight per length from the bulk density,
Cowper's k = 10 (1 + nu) / (12 + 11 nu)). The plot shows the deflection of the beam's axis
against the Timoshenko curve for each discretisation; the numbers are printed.
"""

from __future__ import annotations

import argparse
import math
import os
import time

import numpy as np

import wdem
from wdem.io import open_usd

E_MOD, NU, RHO, G = 30.0, 0.2, 2.4e-6, 9.81e-3  # GPa (= kN/mm^2), -, kg/mm^3, mm/ms^2
H = 100.0  # section [mm]
SPAN_RATIO = 10


def timoshenko(s: np.ndarray, span: float, q: float, inertia: float, area: float) -> np.ndarray:
    """Deflection [mm] of a simply supported beam under uniform load q at abscissa s."""
    eb = q * s * (span**3 - 2 * span * s**2 + s**3) / (24 * E_MOD * inertia)
    k = 10 * (1 + NU) / (12 + 11 * NU)
    return eb + q * s * (span - s) / (2 * k * E_MOD / (2 * (1 + NU)) * area)


def lattice(n: int) -> tuple[np.ndarray, float, int, float]:
    """The beam's sphere centres (simple cubic, n x n per section), spacing, spheres along, span [mm]."""
    d = H / n
    n_len = SPAN_RATIO * n + 1
    g = np.stack(np.meshgrid(np.arange(n_len), np.arange(n), np.arange(n), indexing="ij"), -1).reshape(-1, 3)
    return g.astype(np.float64) * d, d, n_len, (n_len - 1) * d


def make_scene(n: int, precision: str = "float64"):
    """The bonded beam on its two rows of fixed supports: (scene, ``Scene.build`` options)."""
    x, d, n_len, span = lattice(n)
    mat = wdem.Material(density=RHO, youngs_modulus=E_MOD, poisson_ratio=NU, name="concrete")
    scene = wdem.Scene(gravity=(0.0, 0.0, -G), contact=wdem.ContactModel(normk=0.5))
    ids = scene.add_spheres(x, 0.5 * d, mat)
    sup = np.array([[xs, y * d, -d] for xs in (0.0, span) for y in range(n)])
    scene.add_spheres(sup, 0.5 * d, mat, fixed=np.ones(len(sup), dtype=bool))
    scene.add_bonds(ids, wdem.ElasticBond(pbk_sf=1.0, pbs_sf=1.0, fenrgk=0.0, fenrgs=0.0, bondr=1.5 * d, alpha=0.5))
    return scene, {"dt_safety": 1.0, "precision": precision}


def beam(n: int, device: str, duration: float | None, precision: str = "float64", usd_path: str | None = None):
    x, d, n_len, span = lattice(n)
    scene, options = make_scene(n, precision)
    sim = scene.build(device=device, **options)
    nb = len(x)
    rho_b = float(sim.masses()[:nb].sum() / sim.bonds.volumes()[:nb].sum())
    inertia, area = H**4 / 12.0, H * H
    omega1 = (math.pi / span) ** 2 * math.sqrt(E_MOD * inertia / (rho_b * area))
    sim.bonds.global_damping = 2.0 * omega1
    t_run = 4.0 * 2.0 * math.pi / omega1 if duration is None else duration
    t0 = time.perf_counter()
    writer = open_usd(usd_path, sim) if usd_path else None
    sim.run(t_run, output=writer, output_every=max(1, int(t_run / sim.dt) // 50) if writer else None)
    if writer is not None:
        writer.close()
    wall = time.perf_counter() - t0
    u = sim.positions()[:nb] - x
    ends = np.isclose(x[:, 2], 0.0) & (np.isclose(x[:, 0], 0.0) | np.isclose(x[:, 0], span))
    z_sup = u[ends, 2].mean()
    cols = np.round(x[:, 0] / d).astype(int)
    s = np.arange(n_len) * d
    axis = -(np.bincount(cols, u[:, 2], minlength=n_len) / np.bincount(cols, minlength=n_len) - z_sup)
    q = rho_b * G * area
    return dict(n=n, s=s, deflection=axis, span=span, q=q, inertia=inertia, area=area, spheres=nb,
                bonds=sim.bonds.count, steps=sim.steps, wall=wall, mid=axis[(n_len - 1) // 2],
                timo=float(timoshenko(np.array([span / 2]), span, q, inertia, area)[0]),
                eb=5 * q * span**4 / (384 * E_MOD * inertia))


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--device", default="cpu")
    ap.add_argument("--out", default="out")
    ap.add_argument("--duration", type=float, default=None,
                    help="simulated time per discretisation [ms] (default: 4 periods of the first bending mode)")
    ap.add_argument("--levels", type=int, nargs="+", default=[2, 3, 4], help="spheres per section edge")
    ap.add_argument("--precision", default="float64", choices=["float32", "float64"])
    args = ap.parse_args(argv)
    os.makedirs(args.out, exist_ok=True)
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(8, 4.5))
    res = None
    for n in args.levels:
        res = beam(n, args.device, args.duration, args.precision,
                   usd_path=os.path.join(args.out, f"bonded_beam_{n}.usdc"))
        ax.plot(res["s"], -res["deflection"] * 1e3, "o-", ms=3, label=f"{n} x {n} spheres per section")
        print(f"{n} x {n}: {res['spheres']} spheres, {res['bonds']} bonds, {res['steps']} steps in {res['wall']:.1f} s; "
              f"mid-span deflection {res['mid'] * 1e3:.4g} um, Timoshenko {res['timo'] * 1e3:.4g} um "
              f"(ratio {res['mid'] / res['timo']:.3f}), Euler-Bernoulli {res['eb'] * 1e3:.4g} um")
    s = np.linspace(0.0, res["span"], 200)
    ax.plot(s, -timoshenko(s, res["span"], res["q"], res["inertia"], res["area"]) * 1e3, "k-", lw=2, label="Timoshenko")
    ax.plot(s, -res["q"] * s * (res["span"] ** 3 - 2 * res["span"] * s**2 + s**3) / (24 * E_MOD * res["inertia"]) * 1e3,
            "k--", lw=1, label="Euler-Bernoulli")
    ax.set_xlabel("x [mm]")
    ax.set_ylabel("deflection [um]")
    ax.set_title("Beam on two supports under gravity (BDFORM 2), paper Fig. 14")
    ax.legend(fontsize=8)
    fig.tight_layout()
    path = os.path.join(args.out, "bonded_beam.png")
    fig.savefig(path, dpi=120)
    print(f"wrote {path}")


if __name__ == "__main__":
    main()
