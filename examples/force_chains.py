"""Force chains of a loaded bed, with its coarse-grained stress (wdem.analysis).

A bed of spheres (benchmarks/bed.py's jittered lattice, r = 5 mm) settles in a box under
gravity with its top layer ten times denser than the grains (the load). The contact network
(:meth:`wdem.Simulation.contacts`) is plotted in a vertical slice: each contact a line from
centre to centre, its width proportional to the normal force, the strong chains (above the mean
force) dark. Beside it: the force distribution P(f/<f>) (about exponential above the mean,
Radjai et al. 1996) and the coarse-grained vertical stress against depth (Goldhirsch 2010,
Weinhart et al. 2012), which rises linearly as the weight above.

    python examples/force_chains.py --device cpu            # writes out/force_chains.png, .json
    python examples/force_chains.py --side 8 --settle 0.3   # a small, quick run

Outputs: ``force_chains.png``, ``force_chains.json`` (coordination number, floor load against
the weight, fitted stress gradient) and, with ``--vtk``, VTK frames of the particles and the
force chains (``contacts=True``) plus the stress field as ``force_chains.vti`` for ParaView.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))

import wdem  # noqa: E402
import wdem.io  # noqa: E402
from wdem.io import open_usd  # noqa: E402
from wdem.analysis import Grid, coarse_grain, coordination_number, force_distribution, write_vti  # noqa: E402
from bed import E, NU, R, RHO, hooke_kn, lattice  # noqa: E402

G = 9.81


def make_scene(side: int, load_density: float):
    """The bed in a box of five planes, its top layer ``load_density / RHO`` times denser (the load):
    (scene, ``Scene.build`` options)."""
    x, rad, box = lattice(side)
    top = x[:, 2] > x[:, 2].max() - 1e-9 - 0.5 * 2.2 * R
    grain = wdem.Material(density=RHO, youngs_modulus=E, poisson_ratio=NU, name="grain")
    load = wdem.Material(density=load_density, youngs_modulus=E, poisson_ratio=NU, name="load")
    contact = wdem.ContactModel(ndamp=0.3, tdamp=0.3, fric=0.5, normk=-hooke_kn(), sheark=2.0 / 7.0)
    scene = wdem.Scene(gravity=(0.0, 0.0, -G), contact=contact)
    scene.add_spheres(x[~top], rad[~top], material=grain)
    scene.add_spheres(x[top], rad[top], material=load)
    scene.add_plane((0, 0, 0), (0, 0, 1))
    scene.add_plane((0, 0, 0), (1, 0, 0))
    scene.add_plane((box, 0, 0), (-1, 0, 0))
    scene.add_plane((0, 0, 0), (0, 1, 0))
    scene.add_plane((0, box, 0), (0, -1, 0))
    return scene, {"dt": 1e-4}


def build(side: int, load_density: float, device: str):
    """The bed built on ``device``, and the box's side [m]."""
    scene, options = make_scene(side, load_density)
    return scene.build(device=device, **options), lattice(side)[2]


def run(side: int = 14, settle: float = 0.6, load_density: float = 25000.0, device: str = "cpu",
        out: str = "out", vtk: bool = False) -> dict:
    sim, box = build(side, load_density, device)
    sim.run(settle)
    writer = open_usd(Path(out, "force_chains.usdc"), sim, contacts=True)  # the bed and its force chains
    if writer is not None:
        writer.write_frame(sim)
        writer.close()
    net = sim.contacts()
    x = sim.positions().astype(np.float64)
    m = sim.masses().astype(np.float64)
    weight = G * m.sum()
    coord = coordination_number(net, sim.n)
    xs, pdf, mean_f = force_distribution(net, bins=25, range_max=5.0)
    w = R
    h = 0.5 * R
    nz = int(np.ceil((x[:, 2].max() + 3 * R) / h))
    grid = Grid((0.0, 0.0, 0.0), (box, box, nz * h), (int(round(box / h)), int(round(box / h)), nz))
    cg = coarse_grain(sim, grid, w, contacts=net, fabric=True)
    k = int(round(4 * R / h))
    z = grid.centres(2)
    szz = -cg.stress[k:-k, k:-k, :, 2, 2].mean(axis=(0, 1))
    bulk = (z > 6 * R) & (z < x[:, 2].max() - 6 * R)
    slope = float(np.polyfit(z[bulk], szz[bulk], 1)[0]) if bulk.sum() >= 3 else float("nan")
    rho_bulk = float(cg.density[k:-k, k:-k, bulk].mean()) if bulk.any() else float("nan")
    res = {
        "spheres": int(sim.n), "contacts": len(net), "coordination": coord.mean,
        "mechanical_coordination": coord.mechanical, "sliding_fraction": float(net.sliding.mean()),
        "floor_load_over_weight": float(net.plane(0).fn.sum() / weight),
        "walls_vertical_over_weight": float(net.force[net.j < 0, 2].sum() / weight),
        "stress_gradient_pa_per_m": slope, "rho_g_bulk_pa_per_m": rho_bulk * G, "mean_normal_force_n": mean_f,
    }
    os.makedirs(out, exist_ok=True)
    plot(sim, net, box, xs, pdf, z, szz, bulk, os.path.join(out, "force_chains.png"))
    if vtk:
        with wdem.io.VtkWriter(os.path.join(out, "force_chains_vtk"), contacts=True) as vw:
            vw.write_frame(sim)
        write_vti(os.path.join(out, "force_chains.vti"), cg)
    Path(out, "force_chains.json").write_text(json.dumps(res, indent=1))
    return res


def plot(sim, net, box, xs, pdf, z, szz, bulk, path: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.collections import LineCollection
    from wdem.analysis.contacts import contact_segments

    seg = contact_segments(net, sim)
    mid = 0.5 * (seg[:, 0] + seg[:, 1])
    sl = np.abs(mid[:, 1] - 0.5 * box) < 2.2 * R  # a vertical slice through the middle
    fn = np.clip(net.fn[sl], 0.0, None)
    mean = fn[fn > 0].mean() if np.any(fn > 0) else 1.0
    fig, axes = plt.subplots(1, 3, figsize=(14, 4.8), gridspec_kw={"width_ratios": [1.3, 1, 1]})
    ax = axes[0]
    lines = LineCollection(seg[sl][:, :, [0, 2]], linewidths=0.4 + 2.5 * fn / mean,
                           colors=np.where(fn > mean, "k", "0.65"))
    ax.add_collection(lines)
    ax.set_xlim(0, box)
    ax.set_ylim(0, seg[:, :, 2].max() + R)
    ax.set_aspect("equal")
    ax.set_title("force chains (slice y = box/2; width ~ normal force)")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("z [m]")
    ax = axes[1]
    ax.semilogy(xs, np.where(pdf > 0, pdf, np.nan), "ko-", ms=3)
    ax.semilogy(xs, np.exp(-xs), "r--", lw=1, label="exp(-f/<f>)")
    ax.set_xlabel("f / <f>")
    ax.set_ylabel("P(f / <f>)")
    ax.legend()
    ax.set_title("normal force distribution")
    ax = axes[2]
    ax.plot(szz, z, "k-", lw=1, label="coarse-grained -stress_zz")
    ax.plot(szz[bulk], z[bulk], "b.", ms=4, label="bulk (fit region)")
    ax.set_xlabel("-stress_zz [Pa]")
    ax.set_ylabel("z [m]")
    ax.legend(fontsize=8)
    ax.set_title("vertical stress (interior average)")
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--device", default="cpu")
    ap.add_argument("--side", type=int, default=14, help="lattice side (side^3 spheres)")
    ap.add_argument("--settle", type=float, default=0.6, help="settling time [s]")
    ap.add_argument("--load-density", type=float, default=25000.0, help="density of the top layer [kg/m^3]")
    ap.add_argument("--out", default="out")
    ap.add_argument("--vtk", action="store_true", help="also write VTK particles, force chains and the stress field")
    a = ap.parse_args(argv)
    res = run(a.side, a.settle, a.load_density, a.device, a.out, a.vtk)
    print(json.dumps(res, indent=1))


if __name__ == "__main__":
    main()
