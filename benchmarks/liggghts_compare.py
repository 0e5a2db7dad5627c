"""wdem against LIGGGHTS on the same settled bed, same machine, one process each.

    python benchmarks/liggghts_compare.py --side 30 --steps 2000 --repeat 3

All cores (``--threads T``): wdem builds with ``threads=T`` (:mod:`wdem.simulation.threads`) and
LIGGGHTS runs as T MPI ranks (``mpirun -np T``) with ``processors T 1 1``: the bed is a square
column, so slabs across x balance the ranks (LIGGGHTS' default grid put the whole bed on one
rank of two). wdem on one thread and LIGGGHTS on one rank are timed in the same run, for the
parallel efficiencies::

    python benchmarks/liggghts_compare.py --side 30 --steps 2000 --repeat 5 --threads 2 --bed-cache bed30.npz

Needs ``liggghts`` on the PATH (Debian package ``liggghts``). The bed (bed.py) is
settled once with wdem and written as a LIGGGHTS data file; then both codes run
``--steps`` steps of dt = 1e-5 s from it, alternately, ``--repeat`` times, with hooke
contact and tangential history (LIGGGHTS: ``pair_style gran model hooke tangential
history``, the peer deck ``in.bed`` with walls; wdem: the same stiffness and damping,
friction 0.5, no rolling resistance since LIGGGHTS' hooke has none). Reports the
medians of particle-steps per second and their ratio. LIGGGHTS' time is its own
"Loop time" (set-up excluded); wdem's is the wall time of ``sim.step`` after warm-up.

Hertz-Mindlin (``--model hertz``)::

    python benchmarks/liggghts_compare.py --model hertz --side 30 --steps 2000 --repeat 5 \
        --bed-cache bed30_hertz.npz

The peer deck adapted to ``pair_style gran model hertz tangential history``
(``benchmarks/peers/in.bed_hertz``, same E, nu, e, mu, rho, radii and dt) settles the lattice
of bed.py in LIGGGHTS (``--settle`` s, default 0.6 s = the peer deck's 60000 steps; cached
in ``--bed-cache``). Both codes then start from that bed (positions, velocities, spins; no
contact history, which a data file cannot carry) and run ``--compare-steps`` steps, after
which the script compares the coordination number (sphere-sphere pairs with overlap > 0,
2 pairs / N, every sphere in N, wall contacts not counted; LIGGGHTS' own ``compute
contact/atom`` and the same count on either code's positions) and the floor force (sum of
the floor's normal forces on the spheres; LIGGGHTS: ``store_force`` of the floor's
wall/gran fix; wdem: the Hertz wall law evaluated on its state, see
:func:`hertz_floor_force`, and ``sim.wall_load(0)`` for a mesh floor), also as means over
samples every ``--sample-every`` steps. The deck's walls (``primitive type 1``) have the
spheres' material: E*_wall = E / (2 (1 - nu^2)), not a rigid wall's E / (1 - nu^2). So wdem
runs the comparison twice: with planes (rigid walls) and with five mesh walls coupled by the
same law at SFP = 0.5 (LIGGGHTS' wall material). Then the timing as for hooke, both from the
settled bed, wdem with ``--wdem-walls`` (default planes). ``--liggghts-only`` runs the
LIGGGHTS side alone.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import re
import shutil
import statistics
import subprocess
import sys
import tempfile
import time

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))

import numpy as np  # noqa: E402
import warp as wp  # noqa: E402

import wdem  # noqa: E402
from wdem.simulation.threads import available_cores  # noqa: E402
from bed import E, NU, RHO, bed_scene, contacts_per_sphere, lattice, settled_bed_cached  # noqa: E402
from records import append_jsonl

DECK = """atom_style granular
atom_modify map array
boundary f f f
newton off
communicate single vel yes
units si
read_data {data}
neighbor 0.001 bin
neigh_modify delay 0
fix m1 all property/global youngsModulus peratomtype 5.e6
fix m2 all property/global poissonsRatio peratomtype 0.3
fix m3 all property/global coefficientRestitution peratomtypepair 1 0.5
fix m4 all property/global coefficientFriction peratomtypepair 1 0.5
fix m5 all property/global characteristicVelocity scalar 1.0
pair_style gran model hooke tangential history
pair_coeff * *
timestep 0.00001
fix zw all wall/gran model hooke tangential history primitive type 1 zplane 0.0
fix xw1 all wall/gran model hooke tangential history primitive type 1 xplane 0.0
fix xw2 all wall/gran model hooke tangential history primitive type 1 xplane {L}
fix yw1 all wall/gran model hooke tangential history primitive type 1 yplane 0.0
fix yw2 all wall/gran model hooke tangential history primitive type 1 yplane {L}
fix gr all gravity 9.81 vector 0 0 -1
fix integr all nve/sphere
thermo 100000
run {steps}
"""


def write_data(path: str, x: np.ndarray, r: np.ndarray, v: np.ndarray, box: float, w: np.ndarray | None = None) -> None:
    with open(path, "w") as f:
        f.write(f"bed\n\n{len(x)} atoms\n1 atom types\n\n0 {box} xlo xhi\n0 {box} ylo yhi\n0 {4 * box} zlo zhi\n\n")
        f.write("Atoms\n\n")
        for i, (p, rr) in enumerate(zip(x, r)):
            f.write(f"{i + 1} 1 {2 * rr:.9g} {RHO} {p[0]:.9g} {p[1]:.9g} {p[2]:.9g}\n")
        f.write("\nVelocities\n\n")
        if w is None:
            for i, vv in enumerate(v):
                f.write(f"{i + 1} {vv[0]:.9g} {vv[1]:.9g} {vv[2]:.9g} 0 0 0\n")
        else:
            for i, (vv, ww) in enumerate(zip(v, w)):
                f.write(f"{i + 1} {vv[0]:.9g} {vv[1]:.9g} {vv[2]:.9g} {ww[0]:.9g} {ww[1]:.9g} {ww[2]:.9g}\n")


def liggghts_rate(workdir: str, n: int, steps: int, box: float, ranks: int = 1) -> float:
    deck = os.path.join(workdir, "in.timed")
    text = DECK.format(data=os.path.join(workdir, "bed.data"), L=box, steps=steps)
    cmd = ["liggghts", "-in", deck, "-log", "none", "-echo", "none"]
    if ranks > 1:
        # slabs across x (the bed is a square column); must precede read_data
        text = text.replace("read_data", f"processors {ranks} 1 1\nread_data", 1)
        cmd = ["mpirun", "-np", str(ranks), "--allow-run-as-root", "--oversubscribe"] + cmd
    with open(deck, "w") as f:
        f.write(text)
    out = subprocess.run(cmd, cwd=workdir, capture_output=True, text=True, check=True).stdout
    m = re.search(rf"Loop time of ([0-9.eE+-]+) on {ranks} procs", out)
    if not m:
        raise RuntimeError("no 'Loop time' in LIGGGHTS output:\n" + out[-2000:])
    return n * steps / float(m.group(1))


# ---------------------------------------------------------------------------------------------
# Hertz-Mindlin: the peer deck adapted to `model hertz tangential history` (peers/in.bed_hertz)

HERTZ_DECK = os.path.join(os.path.dirname(os.path.abspath(__file__)), "peers", "in.bed_hertz")
DT = 1e-5
E_RESTITUTION = 0.5
FRICTION = 0.5
G = 9.81


def hertz_beta(e: float = E_RESTITUTION) -> float:
    """LIGGGHTS' damping factor beta = ln e / sqrt(ln^2 e + pi^2) (negative)."""
    return math.log(e) / math.sqrt(math.log(e) ** 2 + math.pi**2)


def hertz_floor_force(z: np.ndarray, vz: np.ndarray, rad: np.ndarray, mass: np.ndarray, e_star: float,
                      e: float = E_RESTITUTION) -> float:
    """Sum of the normal forces of the plane z = 0 on the spheres [N] under LIGGGHTS' hertz law for
    a wall (R* = r, m* = m): F = 4/3 E* sqrt(r d) d - gamma_n v_z, gamma_n = -2 sqrt(5/6) beta
    sqrt(2 E* sqrt(r d) m), overlap d = r - z > 0, not clamped at zero (limitForce off)."""
    d = rad - z
    on = d > 0
    d, r, m, vn = d[on], rad[on], mass[on], vz[on]
    sq = np.sqrt(r * d)
    kn = 4.0 / 3.0 * e_star * sq
    gamma_n = -2.0 * math.sqrt(5.0 / 6.0) * hertz_beta(e) * np.sqrt(2.0 * e_star * sq * m)
    return float(np.sum(kn * d - gamma_n * vn))


def read_dump(path: str) -> dict:
    """The last frame of a LIGGGHTS custom dump as numpy columns, sorted by atom id."""
    with open(path) as f:
        lines = f.read().splitlines()
    k = max(i for i, ln in enumerate(lines) if ln.startswith("ITEM: ATOMS"))
    cols = lines[k].split()[2:]
    a = np.loadtxt(lines[k + 1:], ndmin=2)
    a = a[np.argsort(a[:, cols.index("id")])]
    return {c: a[:, i] for i, c in enumerate(cols)}


def run_hertz_deck(workdir: str, data: str, steps: int, out: str, thermo: int) -> tuple[list[dict], float]:
    """Run peers/in.bed_hertz; return its thermo rows (step, atoms, ke, ncont, ffloor) and the loop time [s]."""
    cmd = ["liggghts", "-var", "data", data, "-var", "steps", str(steps), "-var", "out", out,
           "-var", "thermo", str(thermo), "-in", HERTZ_DECK, "-log", "none", "-echo", "none"]
    text = subprocess.run(cmd, cwd=workdir, capture_output=True, text=True, check=True).stdout
    m = re.search(r"Loop time of ([0-9.eE+-]+) on 1 procs", text)
    if not m:
        raise RuntimeError("no 'Loop time' in LIGGGHTS output:\n" + text[-2000:])
    rows, on = [], False
    for ln in text.splitlines():
        f = ln.split()
        if f[:2] == ["Step", "Atoms"]:
            on = True
            continue
        if on:
            try:
                vals = [float(t) for t in f]
            except ValueError:
                on = False
                continue
            if len(vals) == 5:
                rows.append(dict(zip(("step", "atoms", "ke", "ncont", "ffloor"), vals)))
            else:
                on = False
    return rows, float(m.group(1))


def liggghts_settled_hertz(side: int, settle: float, workdir: str, cache: str | None = None):
    """The lattice of bed.py settled by LIGGGHTS with peers/in.bed_hertz for ``settle`` s (dt = 1e-5 s),
    read from the .npz ``cache`` if it holds this bed, else settled and written there.
    Returns (positions, radii, box, velocities, angular velocities)."""
    steps = int(round(settle / DT))
    key = np.array([side, steps])
    if cache and os.path.exists(cache) and np.array_equal(np.load(cache)["key"], key):
        c = np.load(cache)
        return c["x"], c["rad"], float(c["box"]), c["v"], c["w"]
    x, rad, box = lattice(side)
    data = os.path.join(workdir, "lattice.data")
    write_data(data, x, rad, np.zeros_like(x), box)
    out = os.path.join(workdir, "settled.dump")
    t = time.perf_counter()
    rows, _ = run_hertz_deck(workdir, data, steps, out, thermo=max(steps // 12, 1))
    print(f"LIGGGHTS settled {len(x)} spheres for {steps} steps in {time.perf_counter() - t:.0f} s; "
          f"kinetic energy at the end {rows[-1]['ke']:.3g} J", file=sys.stderr)
    d = read_dump(out)
    x = np.stack([d["x"], d["y"], d["z"]], 1)
    v = np.stack([d["vx"], d["vy"], d["vz"]], 1)
    w = np.stack([d["omegax"], d["omegay"], d["omegaz"]], 1)
    rad = d["radius"]
    if cache:
        np.savez(cache, key=key, x=x, rad=rad, box=box, v=v, w=w)
    return x, rad, box, v, w


def hertz_scene(x, rad, box, v, w, walls: str = "planes"):
    """wdem's side: HertzMindlin with the deck's e and mu, no rolling resistance, no clamp (LIGGGHTS'
    limitForce off), the same material. ``walls="planes"``: five planes, rigid walls (E* = E / (1 -
    nu^2), G* = E / (2 (2 - nu)(1 + nu))); ``"mesh"``: five two-triangle mesh walls coupled with the
    same law at SFP = 0.5, which halves E* and G* and gives the wall the spheres' material as
    LIGGGHTS' ``primitive type 1`` walls have (E*_wall = E / (2 (1 - nu^2))), the dashpots following
    through S_n, S_t. Returns (scene, E* of a sphere against a wall)."""
    law = wdem.HertzMindlin(restitution=E_RESTITUTION, fric=FRICTION, fricr=0.0, rolling="constant", tdamp=None,
                            clamp_normal=False)
    mat = wdem.Material(density=RHO, youngs_modulus=E, poisson_ratio=NU)
    scene = wdem.Scene(gravity=(0.0, 0.0, -G), contact=law)
    scene.add_spheres(x, rad, material=mat, velocities=v, angular_velocities=w)
    if walls == "planes":
        for point, normal in (((0, 0, 0), (0, 0, 1)), ((0, 0, 0), (1, 0, 0)), ((box, 0, 0), (-1, 0, 0)),
                              ((0, 0, 0), (0, 1, 0)), ((0, box, 0), (0, -1, 0))):
            scene.add_plane(point, normal)
        return scene, E / (1.0 - NU * NU)
    if walls != "mesh":
        raise ValueError(f"walls must be 'planes' or 'mesh', got {walls!r}")
    coupling = wdem.SurfaceCoupling(contact=law, sfp=0.5)
    h = 1.5 * box  # side walls well above the bed
    quads = (
        [(0, 0, 0), (box, 0, 0), (box, box, 0), (0, box, 0)],  # floor first: wall_load(0)
        [(0, 0, 0), (0, box, 0), (0, box, h), (0, 0, h)],
        [(box, 0, 0), (box, box, 0), (box, box, h), (box, 0, h)],
        [(0, 0, 0), (box, 0, 0), (box, 0, h), (0, 0, h)],
        [(0, box, 0), (box, box, 0), (box, box, h), (0, box, h)],
    )
    for q in quads:
        scene.add_mesh((np.array(q, dtype=np.float64), np.array([[0, 1, 2], [0, 2, 3]])), coupling=coupling)
    return scene, E / (2.0 * (1.0 - NU * NU))


def hertz_main(args) -> dict:
    settle = 0.6 if args.settle is None else args.settle
    work = tempfile.mkdtemp(prefix="wdem_lig_")
    x, rad, box, v, w = liggghts_settled_hertz(args.side, settle, work, args.bed_cache)
    n = len(x)
    mass = 4.0 / 3.0 * math.pi * rad**3 * RHO
    weight = G * float(mass.sum())
    e_star_lig = E / (2.0 * (1.0 - NU * NU))  # primitive type 1 walls: the spheres' material
    data = os.path.join(work, "bed.data")
    write_data(data, x, rad, v, box, w)
    res = {"model": "hertz tangential history", "n": n, "steps": args.steps, "compare_steps": args.compare_steps,
           "settle_s": settle, "weight_N": weight}

    # LIGGGHTS: the state after compare_steps from the bed
    out = os.path.join(work, "after.dump")
    every = args.sample_every if args.compare_steps % args.sample_every == 0 else args.compare_steps
    rows, _ = run_hertz_deck(work, data, args.compare_steps, out, thermo=every)
    d = read_dump(out)
    xl = np.stack([d["x"], d["y"], d["z"]], 1)
    lig = {
        "cn_bed": rows[0]["ncont"] / n,
        "floor_bed_N": rows[0]["ffloor"],
        "cn": rows[-1]["ncont"] / n,
        "cn_recount": contacts_per_sphere(xl, d["radius"]),
        "floor_N": rows[-1]["ffloor"],
        "floor_from_state_N": hertz_floor_force(d["z"], d["vz"], d["radius"], mass, e_star_lig),
        "ke_J": rows[-1]["ke"],
        # means over the samples every `every` steps after step 0
        "cn_mean": statistics.fmean(r["ncont"] / n for r in rows[1:]),
        "floor_mean_N": statistics.fmean(r["ffloor"] for r in rows[1:]),
        "floor_samples_N": [r["ffloor"] for r in rows],
    }
    res["liggghts"] = lig
    res["bed_contacts_per_sphere"] = contacts_per_sphere(x, rad)

    sim = None
    if not args.liggghts_only:
        wp.config.quiet = True
        for walls in ("planes", "mesh"):
            scene, e_star_w = hertz_scene(x, rad, box, v, w, walls)
            sim = scene.build(device="cpu", dt=DT)
            mw = sim.masses().astype(np.float64)

            def sample():
                xw, vw = sim.positions().astype(np.float64), sim.velocities().astype(np.float64)
                c, f = contacts_per_sphere(xw, rad), hertz_floor_force(xw[:, 2], vw[:, 2], rad, mw, e_star_w)
                # mesh walls report their load directly (the spheres' force on the floor, last step)
                direct = -float(np.asarray(sim.wall_load(0).force)[2]) if walls == "mesh" and sim.steps else None
                return c, f, direct

            samples = [sample()]
            for _ in range(args.compare_steps // every):
                sim.step(every)
                samples.append(sample())
            rec = {
                "cn": samples[-1][0],
                "floor_N": samples[-1][1],
                "cn_mean": statistics.fmean(c for c, _, _ in samples[1:]),
                "floor_mean_N": statistics.fmean(f for _, f, _ in samples[1:]),
                "floor_samples_N": [f for _, f, _ in samples],
                "wall_e_star_Pa": e_star_w,
                "ke_J": float(sim.kinetic_energy()),
            }
            if walls == "mesh":
                rec["floor_wall_load_N"] = samples[-1][2]
            rec["cn_rel_diff"] = rec["cn"] / lig["cn_recount"] - 1.0
            rec["floor_rel_diff"] = rec["floor_N"] / lig["floor_N"] - 1.0
            rec["cn_mean_rel_diff"] = rec["cn_mean"] / lig["cn_mean"] - 1.0
            rec["floor_mean_rel_diff"] = rec["floor_mean_N"] / lig["floor_mean_N"] - 1.0
            res[f"wdem_{walls}"] = rec
        # timing: a fresh simulation from the bed, warmed up
        sim = hertz_scene(x, rad, box, v, w, args.wdem_walls)[0].build(device="cpu", dt=DT)
        sim.step(200)
        res["wdem_timed_walls"] = args.wdem_walls

    w_rates, l_rates = [], []
    for _ in range(args.repeat):
        if sim is not None:
            t = time.perf_counter()
            sim.step(args.steps)
            w_rates.append(sim.n * args.steps / (time.perf_counter() - t))
        _, loop = run_hertz_deck(work, data, args.steps, os.path.join(work, "timed.dump"), thermo=10 * args.steps)
        l_rates.append(n * args.steps / loop)
    res["liggghts_particle_steps_per_s"] = statistics.median(l_rates)
    res["liggghts_rates"] = l_rates
    if w_rates:
        res["wdem_particle_steps_per_s"] = statistics.median(w_rates)
        res["wdem_rates"] = w_rates
        res["ratio_wdem_over_liggghts"] = res["wdem_particle_steps_per_s"] / res["liggghts_particle_steps_per_s"]
    print(json.dumps(res, indent=1))
    append_jsonl(args.json, res)
    shutil.rmtree(work, ignore_errors=True)
    return res


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--side", type=int, default=30)
    ap.add_argument("--steps", type=int, default=2000)
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--settle", type=float, default=None,
                    help="settling time [s]: hooke, wdem at dt = 1e-4 (default 0.4); hertz, LIGGGHTS (default 0.6)")
    ap.add_argument("--json", default=None)
    ap.add_argument("--model", choices=("hooke", "hertz"), default="hooke")
    ap.add_argument("--bed-cache", default=None,
                    help=".npz cache of the settled bed (hooke: settled by wdem; hertz: by LIGGGHTS)")
    ap.add_argument("--threads", type=int, default=1,
                    help="hooke: wdem threads and LIGGGHTS MPI ranks (one thread and one rank are timed too)")
    ap.add_argument("--compare-steps", type=int, default=2000,
                    help="hertz: steps from the bed before comparing coordination number and floor force")
    ap.add_argument("--liggghts-only", action="store_true", help="hertz: the LIGGGHTS side alone")
    ap.add_argument("--wdem-walls", choices=("planes", "mesh"), default="planes",
                    help="hertz: wdem's walls in the timed runs (both are compared)")
    ap.add_argument("--sample-every", type=int, default=100,
                    help="hertz: steps between the samples averaged over the comparison")
    args = ap.parse_args(argv)
    if shutil.which("liggghts") is None:
        sys.exit("liggghts is not on the PATH: apt-get install -y liggghts")
    if args.model == "hertz":
        return hertz_main(args)
    wp.config.quiet = True
    x, rad, box, v, w = settled_bed_cached(args.side, "cpu", 0.4 if args.settle is None else args.settle, 0.0,
                                           args.bed_cache)
    x = x.astype(np.float64)
    v = v.astype(np.float64)
    work = tempfile.mkdtemp(prefix="wdem_lig_")
    write_data(os.path.join(work, "bed.data"), x, rad, v, box)
    threads = max(1, args.threads)
    sims = {t: bed_scene(x, rad, box, velocities=v, angular_velocities=w, fricr=0.0).build(dt=1e-5, threads=t)
            for t in sorted({1, threads})}
    for sim in sims.values():
        sim.step(200)
    w_rates = {t: [] for t in sims}
    l_rates = {r: [] for r in sorted({1, threads})}
    for _ in range(args.repeat):
        for t, sim in sims.items():
            start = time.perf_counter()
            sim.step(args.steps)
            w_rates[t].append(sim.n * args.steps / (time.perf_counter() - start))
        for r in l_rates:
            l_rates[r].append(liggghts_rate(work, len(x), args.steps, box, ranks=r))
    res = {
        "n": len(x),
        "steps": args.steps,
        "threads": threads,
        "cores": available_cores(),
        "contacts_per_sphere": contacts_per_sphere(x, rad),
        "wdem_particle_steps_per_s": statistics.median(w_rates[threads]),
        "liggghts_particle_steps_per_s": statistics.median(l_rates[threads]),
        "wdem_rates": w_rates[threads],
        "liggghts_rates": l_rates[threads],
    }
    res["ratio_wdem_over_liggghts"] = res["wdem_particle_steps_per_s"] / res["liggghts_particle_steps_per_s"]
    if threads > 1:
        w1, l1 = statistics.median(w_rates[1]), statistics.median(l_rates[1])
        res.update(wdem_one_thread=w1, liggghts_one_rank=l1, wdem_speedup=res["wdem_particle_steps_per_s"] / w1,
                   liggghts_speedup=res["liggghts_particle_steps_per_s"] / l1,
                   wdem_parallel_efficiency=res["wdem_particle_steps_per_s"] / w1 / threads,
                   ratio_one_core=w1 / l1)
    print(json.dumps(res, indent=1))
    append_jsonl(args.json, res)
    shutil.rmtree(work, ignore_errors=True)
    return res


if __name__ == "__main__":
    main()
