"""Calibration with ``wdem.calibrate``: FRIC and FRICR fitted to an angle of repose, NDAMP to a
drop bounce height, in one fit.

    python examples/calibrate_repose.py --device cpu --out out/
    python examples/calibrate_repose.py --small          # a tiny, seconds-long run (tests)

The material is glass-like beads (4 mm, radii +-10%, 2500 kg/m^3, E = 20 MPa: soft, so that the
time step is large, with contact overlaps around 1% of the radius in the heap). Two experiments
measure it (:mod:`wdem.calibrate`):

- the lifted-cylinder test (:class:`wdem.calibrate.LiftedCylinder`): about 650 spheres settle in
  a cylinder 10 diameters wide on a rough base, the cylinder is lifted at 2 cm/s and the heap's
  surface slope is fitted: the angle of repose [deg];
- the drop test (:class:`wdem.calibrate.DropTest`): a 2 mm sphere dropped 50 mm onto a plane:
  the height of its first bounce [mm].

The targets are 32 +- 1 deg and a 12 +- 0.5 mm bounce (a restitution of 0.49, values chosen for
the example). ``wdem.calibrate.fit`` varies FRIC in [0.3, 1.2], FRICR (EPSD rolling resistance)
in [0.2, 1] and NDAMP in [0.05, 0.6]; each optimiser generation is evaluated as two
:class:`wdem.Batch` simulations (all heaps in one, all drops in the other). The optimiser is
optuna's TPE sampler (``--method scipy``: differential evolution). It stops once both targets
are met, or after ``--generations``.

Writes ``calibrate_repose.png`` (the convergence: loss and both measured quantities against the
evaluations), ``calibrate_repose_heap.png`` (side view of the best heap),
``calibrate_repose.json`` (best parameters, measured values, evaluations, history) and, with
usd-core, ``calibrate_repose.usdc`` (the best parameters' lift, animated). The default run (six
candidates per generation, up to ten generations) took 8.5 minutes on a 2-core Xeon CPU: it met
both targets after 5 generations, 30 evaluations (FRIC 0.838, FRICR 0.917, NDAMP 0.265: 32.8 deg
and an 11.7 mm bounce). A heap is about 15 s there, the drops add little; ten generations would
be about 17 minutes. On a GPU the candidates of a generation run concurrently. ``--small`` runs
a tiny heap for two generations (seconds; not converged).
"""

from __future__ import annotations

import argparse
import json
import math
import os
import time

import numpy as np

import wdem
from wdem import calibrate as cal

MATERIAL = wdem.Material(density=2500.0, youngs_modulus=2e7, poisson_ratio=0.3, name="glass_beads")
BASE = wdem.ContactModel(ndamp=0.3, tdamp=0.3, fric=0.5, fricr=0.1, rolling="epsd")
BOUNDS = {"fric": (0.3, 1.2), "fricr": (0.2, 1.0), "ndamp": (0.05, 0.6)}
ANGLE, ANGLE_TOL = 32.0, 1.0  # target angle of repose [deg]
BOUNCE, BOUNCE_TOL = 0.012, 0.0005  # target first bounce height [m] after a 50 mm drop


def experiments(small: bool) -> tuple[cal.LiftedCylinder, cal.DropTest]:
    """The two tests: full size, or a tiny heap for ``--small``."""
    if small:
        heap = cal.LiftedCylinder(d=4e-3, cylinder_d=6.0, fill_d=8.0, lift_speed=0.2, settle=0.1, rest=0.15)
    else:
        heap = cal.LiftedCylinder(d=4e-3, cylinder_d=10.0, fill_d=16.0, lift_speed=0.02)
    drop = cal.DropTest(radius=2e-3, drop_height=0.05, quantity="bounce")
    return heap, drop


def calibrate(device: str = "cpu", small: bool = False, method: str = "optuna", generations: int = 8,
              population: int = 6, seed: int = 0, log=print):
    """Run the fit; returns (FitResult, targets, the heap experiment)."""
    heap, drop = experiments(small)
    targets = [cal.Target(heap, ANGLE, ANGLE_TOL, name="repose angle [deg]"),
               cal.Target(drop, BOUNCE, BOUNCE_TOL, name="bounce height [m]")]

    def report(gen, rows):
        best = min(rows, key=lambda r: r["loss"])
        log(f"generation {gen}: {len(rows)} candidates, best of this generation: "
            + ", ".join(f"{k} {v:.3f}" for k, v in best["params"].items())
            + f" -> angle {best['measured']['repose angle [deg]']:.1f} deg, "
              f"bounce {1e3 * best['measured']['bounce height [m]']:.2f} mm (loss {best['loss']:.3g})")

    res = cal.fit(BOUNDS, targets, BASE, MATERIAL, device=device, method=method, generations=generations,
                  population=population, seed=seed, callback=report)
    return res, targets, heap


def final_heap(res, heap: cal.LiftedCylinder, device: str, usd_path: str | None):
    """The best parameters' heap, rerun alone (with its USD animation): positions, radii, angle."""
    scene, options = heap.scene(res.contact, MATERIAL)
    sim = scene.build(device=device, **options)
    writer = None
    if usd_path is not None:
        try:
            from wdem.io import UsdWriter

            writer = UsdWriter.from_simulation(usd_path, sim, fps=25)
        except ImportError:  # usd-core not installed
            writer = None
    frames = max(1, int(round(heap.duration * 25)))
    for _ in range(frames):
        if writer is not None:
            writer.write_frame(sim)
        sim.run(heap.duration / frames)
    if writer is not None:
        writer.write_frame(sim)
        writer.close()
    x, r = sim.positions(), sim.radii()
    return x, r, cal.heap_angle(x, r)


def plot_heap(x, r, angle: float, path: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(8, 3.5))
    c = x[:, :2].mean(axis=0)
    ax.scatter(1e3 * (x[:, 0] - c[0]), 1e3 * x[:, 2], s=4, c=1e3 * (x[:, 1] - c[1]), cmap="viridis")
    h = float((x[:, 2] + r).max())
    s = np.linspace(0.0, h / math.tan(math.radians(angle)), 2)
    for sign in (-1, 1):
        ax.plot(1e3 * sign * s, 1e3 * (h - s * math.tan(math.radians(angle))), "r--", lw=1)
    ax.set_aspect("equal")
    ax.set_xlabel("x [mm]")
    ax.set_ylabel("z [mm]")
    ax.set_title(f"best heap: fitted angle {angle:.1f} deg (dashed)")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--device", default="cpu")
    ap.add_argument("--out", default="out")
    ap.add_argument("--method", default=None, choices=["optuna", "scipy"],
                    help="the optimiser (default optuna when installed, else scipy)")
    ap.add_argument("--generations", type=int, default=None, help="at most this many generations")
    ap.add_argument("--population", type=int, default=None, help="candidates per generation")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--small", action="store_true", help="a tiny, seconds-long run (tests)")
    ap.add_argument("--no-usd", action="store_true", help="skip the USD output")
    args = ap.parse_args(argv)
    os.makedirs(args.out, exist_ok=True)
    generations = args.generations or (2 if args.small else 10)
    population = args.population or (3 if args.small else 6)
    method = args.method
    if method is None:
        try:
            import optuna  # noqa: F401

            method = "optuna"
        except ImportError:
            method = "scipy"
    t0 = time.perf_counter()
    res, targets, heap = calibrate(args.device, args.small, method, generations, population, args.seed)
    print(f"{res.evaluations} evaluations in {res.generations} generations ({res.method}), "
          f"{res.wall_s:.1f} s; converged: {res.converged}")
    print("best: " + ", ".join(f"{k} = {v:.4f}" for k, v in res.best.items()))
    angle = res.measured["repose angle [deg]"]
    bounce = res.measured["bounce height [m]"]
    print(f"measured: repose angle {angle:.2f} deg (target {ANGLE} +- {ANGLE_TOL}), bounce height "
          f"{1e3 * bounce:.2f} mm (target {1e3 * BOUNCE} +- {1e3 * BOUNCE_TOL})")
    png = os.path.join(args.out, "calibrate_repose.png")
    fig = cal.plot_convergence(res, png, targets)
    import matplotlib.pyplot as plt

    plt.close(fig)
    usd = None if args.no_usd else os.path.join(args.out, "calibrate_repose.usdc")
    x, r, final_angle = final_heap(res, heap, args.device, usd)
    plot_heap(x, r, final_angle, os.path.join(args.out, "calibrate_repose_heap.png"))
    out = {"evaluations": res.evaluations, "generations": res.generations, "converged": res.converged,
           "method": res.method, "best": res.best, "measured": res.measured, "loss": res.loss,
           "targets": {t.name: [t.value, t.tolerance] for t in targets}, "final_heap_angle_deg": final_angle,
           "n_heap_spheres": int(len(x)), "history": res.history, "wall_s": time.perf_counter() - t0,
           "small": bool(args.small)}
    with open(os.path.join(args.out, "calibrate_repose.json"), "w") as fh:
        json.dump(out, fh, indent=1)
    print(f"wrote {png}" + (f" and {usd}" if usd and os.path.exists(usd) else ""))


if __name__ == "__main__":
    main()
