"""wdem against LIGGGHTS on the same settled bed, same machine, one process each (SPEC 9).

    python benchmarks/liggghts_compare.py --side 30 --steps 2000 --repeat 3

Needs ``liggghts`` on the PATH (Debian package ``liggghts``). The bed (bed.py) is
settled once with wdem and written as a LIGGGHTS data file; then both codes run
``--steps`` steps of dt = 1e-5 s from it, alternately, ``--repeat`` times, with hooke
contact and tangential history (LIGGGHTS: ``pair_style gran model hooke tangential
history``, the peer deck ``in.bed`` with walls; wdem: the same stiffness and damping,
friction 0.5, no rolling resistance since LIGGGHTS' hooke has none). Reports the
medians of particle-steps per second and their ratio. LIGGGHTS' time is its own
"Loop time" (set-up excluded); wdem's is the wall time of ``sim.step`` after warm-up.
"""

from __future__ import annotations

import argparse
import json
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

from bed import RHO, bed_scene, contacts_per_sphere, settled_bed  # noqa: E402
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


def write_data(path: str, x: np.ndarray, r: np.ndarray, v: np.ndarray, box: float) -> None:
    with open(path, "w") as f:
        f.write(f"bed\n\n{len(x)} atoms\n1 atom types\n\n0 {box} xlo xhi\n0 {box} ylo yhi\n0 {4 * box} zlo zhi\n\n")
        f.write("Atoms\n\n")
        for i, (p, rr) in enumerate(zip(x, r)):
            f.write(f"{i + 1} 1 {2 * rr:.9g} {RHO} {p[0]:.9g} {p[1]:.9g} {p[2]:.9g}\n")
        f.write("\nVelocities\n\n")
        for i, vv in enumerate(v):
            f.write(f"{i + 1} {vv[0]:.9g} {vv[1]:.9g} {vv[2]:.9g} 0 0 0\n")


def liggghts_rate(workdir: str, n: int, steps: int, box: float) -> float:
    deck = os.path.join(workdir, "in.timed")
    with open(deck, "w") as f:
        f.write(DECK.format(data=os.path.join(workdir, "bed.data"), L=box, steps=steps))
    out = subprocess.run(["liggghts", "-in", deck, "-log", "none", "-echo", "none"], cwd=workdir,
                         capture_output=True, text=True, check=True).stdout
    m = re.search(r"Loop time of ([0-9.eE+-]+) on 1 procs", out)
    if not m:
        raise RuntimeError("no 'Loop time' in LIGGGHTS output:\n" + out[-2000:])
    return n * steps / float(m.group(1))


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--side", type=int, default=30)
    ap.add_argument("--steps", type=int, default=2000)
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--settle", type=float, default=0.4)
    ap.add_argument("--json", default=None)
    args = ap.parse_args(argv)
    if shutil.which("liggghts") is None:
        sys.exit("liggghts is not on the PATH: apt-get install -y liggghts")
    wp.config.quiet = True
    x, rad, box, v, w = settled_bed(args.side, settle_time=args.settle, fricr=0.0)
    x = x.astype(np.float64)
    v = v.astype(np.float64)
    work = tempfile.mkdtemp(prefix="wdem_lig_")
    write_data(os.path.join(work, "bed.data"), x, rad, v, box)
    sim = bed_scene(x, rad, box, velocities=v, angular_velocities=w, fricr=0.0).build(dt=1e-5)
    sim.step(200)
    w_rates, l_rates = [], []
    for _ in range(args.repeat):
        t = time.perf_counter()
        sim.step(args.steps)
        w_rates.append(sim.n * args.steps / (time.perf_counter() - t))
        l_rates.append(liggghts_rate(work, len(x), args.steps, box))
    res = {
        "n": len(x),
        "steps": args.steps,
        "contacts_per_sphere": contacts_per_sphere(x, rad),
        "wdem_particle_steps_per_s": statistics.median(w_rates),
        "liggghts_particle_steps_per_s": statistics.median(l_rates),
        "wdem_rates": w_rates,
        "liggghts_rates": l_rates,
    }
    res["ratio_wdem_over_liggghts"] = res["wdem_particle_steps_per_s"] / res["liggghts_particle_steps_per_s"]
    print(json.dumps(res, indent=1))
    append_jsonl(args.json, res)
    shutil.rmtree(work, ignore_errors=True)
    return res


if __name__ == "__main__":
    main()
