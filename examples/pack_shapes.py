"""Fill a cylinder and a torus with spheres (wdem.packing.fill) and draw them.

    python examples/pack_shapes.py                       # CPU, writes out/pack_shapes.png
    python examples/pack_shapes.py --method lattice
    python examples/pack_shapes.py --device cuda:0 --out results --scale 2

The cylinder (radius 8, height 20) gets a mixture of radii 1.0 and 0.6 (60% / 40% of
the solid volume; equal spheres of radius 0.8 with --method lattice), the torus (major
radius 10, tube radius 4) equal spheres of radius 0.7. ``--scale`` multiplies the
bodies' sizes (the sphere count grows as its cube). For each body the figure shows
the spheres in 3D and a cut through a mid-plane, where every sphere the plane crosses
is drawn as its circle of intersection; the numbers printed are the count, the deepest
overlap and protrusion (as fractions of the radius) and the solid fraction. Colours give
each sphere's radius (colour bar). The red outline of the body's section needs networkx
(trimesh's path assembly), which the ``test`` and ``all`` extras install
(``pip install -e ".[all]"``); without it the outline is skipped and the rest is drawn.
"""

from __future__ import annotations

import argparse
import logging
import math
import os
import time

import numpy as np

import wdem
from wdem.io import open_usd


def shapes(scale: float):
    import trimesh

    cyl = trimesh.creation.cylinder(radius=8.0 * scale, height=20.0 * scale, sections=64)
    tor = trimesh.creation.torus(major_radius=10.0 * scale, minor_radius=4.0 * scale, major_sections=64,
                                 minor_sections=32)
    return [("cylinder", cyl, "xz"), ("torus", tor, "xy")]


NORMAL = {"xy": 2, "xz": 1, "yz": 0}


def cut(ax, x, r, plane: str, colors):
    """Circles where the plane through the origin (``plane`` = the two axes it spans)
    cuts the spheres, filled with each sphere's colour."""
    from matplotlib.patches import Circle

    normal = NORMAL[plane]
    a, b = [k for k in range(3) if k != normal]
    d = x[:, normal]
    for k in np.nonzero(np.abs(d) < r)[0]:
        rho = math.sqrt(r[k] ** 2 - d[k] ** 2)
        ax.add_patch(Circle((x[k, a], x[k, b]), rho, facecolor=colors[k], edgecolor="k", linewidth=0.2))
    ax.set_aspect("equal")
    ax.set_xlabel("xyz"[a])
    ax.set_ylabel("xyz"[b])


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--device", default="cpu")
    ap.add_argument("--out", default="out")
    ap.add_argument("--method", default="dense", choices=wdem.packing.METHODS)
    ap.add_argument("--scale", type=float, default=1.0, help="size factor of both bodies")
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(name)s: %(message)s")
    os.makedirs(args.out, exist_ok=True)

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.cm import ScalarMappable
    from matplotlib.colors import Normalize

    fig = plt.figure(figsize=(11, 9))
    for row, (name, mesh, plane) in enumerate(shapes(args.scale)):
        if name == "cylinder" and args.method == "dense":
            kw = dict(radii=[1.0, 0.6], fractions=[0.6, 0.4])
        else:
            kw = dict(radius=0.8 if name == "cylinder" else 0.7)
        t0 = time.perf_counter()
        x, r = wdem.packing.fill(mesh, method=args.method, seed=args.seed, device=args.device, **kw)
        elapsed = time.perf_counter() - t0
        st = wdem.packing.measure(mesh, x, r, device=args.device)
        print(f"{name:8s} {args.method}: {st.count} spheres in {elapsed:.2f} s, deepest overlap "
              f"{st.max_overlap:.2e} of the smaller radius, protrusion {st.max_protrusion:.2e} of the radius, "
              f"solid fraction {st.solid_fraction:.3f}")
        np.savez(os.path.join(args.out, f"pack_{name}.npz"), positions=x, radii=r)
        writer = open_usd(os.path.join(args.out, f"pack_{name}.usdc"))  # the packing inside its body
        if writer is not None:
            writer.write(0.0, x, r)
            writer.write_mesh(name, np.asarray(mesh.vertices), np.asarray(mesh.faces), time=0.0)
            writer.close()

        cmap = plt.get_cmap("viridis")
        span = float(r.max() - r.min())
        colors = cmap(0.5 + 0.0 * r if span == 0.0 else (r - r.min()) / span)
        half = 0.5 * span if span > 0.0 else 0.05 * float(r.max())  # equal radii: a bar around the one value
        norm = Normalize(float(r.min()) if span > 0.0 else float(r[0]) - half,
                         float(r.max()) if span > 0.0 else float(r[0]) + half)

        ax = fig.add_subplot(2, 2, 2 * row + 1, projection="3d")
        size = (r / r.max()) ** 2 * 30.0 * min(1.0, 2000.0 / len(r))
        ax.scatter(x[:, 0], x[:, 1], x[:, 2], s=size, c=colors, depthshade=True, linewidths=0)
        ax.set_box_aspect(np.ptp(x, axis=0) + 2 * r.max())
        ax.set_title(f"{name}: {len(r)} spheres ({args.method})")
        ax2 = fig.add_subplot(2, 2, 2 * row + 2)
        cut(ax2, x, r, plane, colors)
        ax2.set_title(f"cut by the {plane} plane (solid fraction {st.solid_fraction:.3f})")
        outline(ax2, mesh, plane)
        fig.colorbar(ScalarMappable(norm=norm, cmap=cmap), ax=ax2, label="sphere radius [length]", shrink=0.8)
    fig.tight_layout()
    path = os.path.join(args.out, "pack_shapes.png")
    fig.savefig(path, dpi=110)
    print(f"wrote {path}")


def outline(ax, mesh, plane: str):
    """Frame the cut on the body's bounds and draw the body's section by the plane in
    red (decoration only: skipped when networkx, which trimesh needs for it, is missing)."""
    normal = NORMAL[plane]
    a, b = [k for k in range(3) if k != normal]
    lo, hi = mesh.bounds
    pad = 0.03 * float(np.max(hi - lo))
    ax.set_xlim(lo[a] - pad, hi[a] + pad)
    ax.set_ylim(lo[b] - pad, hi[b] + pad)
    try:
        sec = mesh.section(plane_origin=[0.0, 0.0, 0.0], plane_normal=np.eye(3)[normal])
        polylines = [] if sec is None else sec.discrete
    except (ImportError, ValueError) as exc:
        logging.getLogger(__name__).info("no outline of the section: %s", exc)
        return
    for poly in polylines:
        ax.plot(poly[:, a], poly[:, b], "r-", linewidth=0.8)


if __name__ == "__main__":
    main()
