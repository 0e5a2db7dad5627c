"""Cost of the wdem-Newton coupling against the DEM step it serves.

A square VBD cloth of ``--cloth`` x ``--cloth`` cells (pinned at its corners) under a block of
``--spheres`` spheres falling onto it. Timed per Newton step (``--sub`` DEM steps each):

- ``dem``: ``sim.step(sub)`` with the cloth as a deformable wall left where it is;
- ``coupled``: ``NewtonCoupling.step`` (the same DEM steps, plus moving the wall to the Newton
  state, refitting its BVH, and summing and passing on the reactions);
- ``newton``: the VBD cloth solver's step, for scale.

The coupling's cost is ``coupled / dem - 1`` (best of three alternating rounds each). Usage::

    python benchmarks/newton_coupling.py --device cuda:0 --spheres 100000 --cloth 100
    python benchmarks/newton_coupling.py --device cpu --spheres 2000 --cloth 20
"""

import argparse
import json
import time

import numpy as np
import warp as wp

import newton
import wdem
import wdem.newton as wn


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--device", default="cpu")
    ap.add_argument("--spheres", type=int, default=2000)
    ap.add_argument("--cloth", type=int, default=20, help="cells per side (vertices: (n + 1)^2)")
    ap.add_argument("--sub", type=int, default=2, help="DEM steps per Newton step")
    ap.add_argument("--steps", type=int, default=200, help="Newton steps timed")
    ap.add_argument("--no-solver", action="store_true",
                    help="skip the VBD solver (its graph colouring runs Warp CPU kernels: a CUDA-only Warp lacks them)")
    ap.add_argument("--json", default=None)
    args = ap.parse_args(argv)
    wp.config.quiet = True
    r = 0.005
    side = int(np.ceil(np.sqrt(args.spheres / 10.0)))
    layers = int(np.ceil(args.spheres / side ** 2))
    size = max(2.4 * r * side * 1.3, 0.05)
    cell = size / args.cloth
    b = newton.ModelBuilder(gravity=(0.0, 0.0, -9.81))
    b.add_cloth_grid(pos=wp.vec3(-size / 2, -size / 2, 0.0), rot=wp.quat_identity(), vel=wp.vec3(0.0, 0.0, 0.0),
                     dim_x=args.cloth, dim_y=args.cloth, cell_x=cell, cell_y=cell, mass=0.002, tri_ke=2000.0,
                     tri_ka=2000.0, tri_kd=0.01, edge_ke=0.0, edge_kd=0.0, particle_radius=0.2 * cell)
    n1 = args.cloth + 1
    for c in (0, args.cloth, args.cloth * n1, n1 * n1 - 1):
        b.particle_mass[c] = 0.0
    if not args.no_solver:
        b.color()
    model = b.finalize(device=args.device)
    g = np.stack(np.meshgrid(np.arange(side), np.arange(side), np.arange(layers), indexing="ij"), -1)
    x = (g.reshape(-1, 3)[:args.spheres] - [(side - 1) / 2, (side - 1) / 2, 0.0]) * 2.2 * r + [0.0, 0.0, 2 * r]
    scene = wdem.Scene(gravity=(0.0, 0.0, -9.81),
                       contact=wdem.ContactModel(ndamp=0.7, tdamp=0.4, fric=0.5, fricr=0.05, normk=0.01))
    scene.add_spheres(x, np.full(len(x), r), material=wdem.Material(2500.0, 5e6, 0.3))
    link = wn.NewtonCoupling(scene, model)
    link.add_cloth(coupling=wdem.SurfaceCoupling(fric_s=0.5, damp=0.7))
    sim = link.build(device=args.device)
    solver = None if args.no_solver else newton.solvers.SolverVBD(model, iterations=5)
    st0, st1 = model.state(), model.state()
    h = args.sub * sim.dt

    def timed(fn, n):
        fn()  # warm-up (compilation, graph capture)
        wp.synchronize_device(args.device)
        t = time.perf_counter()
        for _ in range(n):
            fn()
        wp.synchronize_device(args.device)
        return (time.perf_counter() - t) / n

    def coupled():
        st0.clear_forces()
        link.step(st0, h)

    res = {"device": str(wp.get_device(args.device).name), "spheres": int(sim.n), "cloth_vertices": n1 * n1,
           "sub": args.sub, "dem_dt": sim.dt}
    # alternate the two in rounds (the spheres keep falling onto the cloth): best of 3 each
    c, d = [], []
    for _ in range(3):
        c.append(timed(coupled, args.steps))
        d.append(timed(lambda: sim.step(args.sub), args.steps))
    res["coupled_s"], res["dem_s"] = min(c), min(d)
    res["newton_s"] = (float("nan") if solver is None
                       else timed(lambda: solver.step(st0, st1, None, None, h), args.steps))
    res["coupling_cost"] = res["coupled_s"] / res["dem_s"] - 1.0
    print(f"{res['device']}: {res['spheres']} spheres, {res['cloth_vertices']} cloth vertices, {args.sub} DEM steps "
          f"per Newton step: DEM {res['dem_s'] * 1e3:.3f} ms, coupled {res['coupled_s'] * 1e3:.3f} ms "
          f"(coupling {100 * res['coupling_cost']:+.1f}%), Newton VBD {res['newton_s'] * 1e3:.3f} ms per Newton step")
    if args.json:
        with open(args.json, "a") as f:
            f.write(json.dumps(res) + "\n")


if __name__ == "__main__":
    main()
