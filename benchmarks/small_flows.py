"""Small flowing scenes, wdem against LIGGGHTS in one process each: a granular column collapse
and a flat-bottom silo discharging through a mesh floor.

    python benchmarks/small_flows.py --case collapse --repeat 3
    python benchmarks/small_flows.py --case silo --repeat 3
    python benchmarks/small_flows.py --case both --repeat 3 --json out/small_flows.jsonl
    python benchmarks/small_flows.py --case collapse --profile      # wdem only: time per launch

``--threads T`` sets wdem's CPU threads (default: the library's, all cores from 1250 spheres per
core, so two threads for both scenes on a 2-core machine; ``--threads 1`` for one core against
LIGGGHTS' one process).

(``--profile`` steps without graph replay and times every ``wp.launch``: each launch's Python cost
is included, which is what the CPU paid per step before graphs became the CPU default.)

Scenes (SI units; both monodisperse, r = 5 mm, rho = 2500 kg/m^3, gravity 9.81 m/s^2, dt = 1e-5 s):

- ``collapse``: 2,704 spheres (13 x 4 x 52 on a jittered lattice of spacing 2.2 r) settle
  for 0.5 s at dt = 1e-4 s in a quasi-2D slab (floor, back wall x = 0, two side walls 4.4 d
  apart) behind a gate at x = 13 x 2.2 r; the gate is removed and the column collapses along +x
  for 0.2 s (20,000 steps) between four planes. Compared: the front (mean x of the ten
  farthest spheres), the centre of mass and the deposit profile h(x) (top of the highest
  sphere per 2 d bin) at the end.
- ``silo``: 2,600 spheres (10 x 10 x 26) settle for 0.5 s at dt = 1e-4 s in a square box of
  side 0.11 m (four side planes) on a closed floor; then they discharge for 0.3 s (30,000
  steps) through a square 0.06 m orifice in a flat mesh floor (8 triangles, an STL file both
  codes read) and fall freely below it. Compared: the number of spheres below the floor
  every 1,000 steps and the flow rate (least-squares slope of the discharged mass over
  0.1-0.3 s).

The start file (positions after settling, velocities zero, no contact history) is written by
this script: an ``.npz`` for wdem and a LIGGGHTS data file (``read_data``). Contact constants
are identical: the linear spring-dashpot with tangential history, normal force clamped at
zero (LIGGGHTS ``model hooke/stiffness tangential history limitForce on``; wdem
``ContactModel(normk=-KN, sheark=KT/KN, ndamp, tdamp, fric=MU, clamp_normal=True)``):

- normal stiffness KN = 2000 N/m and tangential KT = 2/7 KN for every contact, walls too;
- damping: wdem's dashpots ``D = 2 NDAMP sqrt(m* K)`` (m* = m/2 between two equal spheres,
  m against a wall) are LIGGGHTS' ``gamma m*`` with ``gamma = 2 NDAMP sqrt(K / m*)`` (its
  default ``absolute_damping off``), so the decks' ``gamman``/``gammat`` matrices give the
  sphere-sphere pair (type 1-1) and the walls (type 1-2) their own values;
- friction MU = 0.5 everywhere, no rolling resistance.

The physics still differs in small ways (wdem's dashpots are semi-implicit, its slip rule
caps the trial force including the dashpot; LIGGGHTS drops the tangential dashpot while
sliding), so the results agree to within the chaotic run-to-run spread, not bitwise;
``--spread`` runs wdem a second time from the start perturbed by 1e-9 m to measure it.

Timing: wdem runs in a child process (``--child``) with default build settings apart from
``dt``; its stepping time is ``time.perf_counter`` around the step loop (build and kernel
load excluded, like LIGGGHTS' "Loop time", which excludes set-up); both whole-process wall
times are recorded too. The two codes alternate, ``--repeat`` times, after one untimed wdem
run that fills Warp's kernel cache; medians are reported. Every ``--sample`` steps both codes
sample their state (LIGGGHTS: thermo output; wdem: a host copy of the positions).

``--scheme plain`` runs wdem with the plain (LS-DYNA) contact scheme, the integration LIGGGHTS
uses, where the installed wdem has a choice (``ContactModel.scheme``); by default the law's
default scheme runs. ``--baseline-src OTHER/src`` times another wdem tree in the same alternation
(A/B). CPU times (``time.process_time``; LIGGGHTS: its process's CPU time less a 0-step run's) are
recorded beside the wall-clock times: on a shared machine they are the steadier ratio.

Decks: ``benchmarks/peers/in.collapse``, ``in.silo``; the floor ``peers/silo_floor.stl``
(written by :func:`write_stl` from :func:`silo_floor_mesh`).
"""

from __future__ import annotations

import argparse
import json
import math
import os
import re
import resource
import shutil
import statistics
import subprocess
import sys
import tempfile
import time

import numpy as np

HERE = os.path.dirname(os.path.abspath(__file__))
PEERS = os.path.join(HERE, "peers")
sys.path.insert(0, HERE)

R = 0.005  # sphere radius [m]
RHO = 2500.0  # density [kg/m^3]
KN = 2000.0  # normal stiffness [N/m]
KT = 2.0 / 7.0 * KN  # tangential stiffness [N/m]
NDAMP = 0.2  # normal damping ratio [-]
TDAMP = 0.2  # tangential damping ratio [-]
MU = 0.5  # Coulomb friction [-]
G = 9.81  # gravity [m/s^2]
DT = 1e-5  # time step [s]
A = 2.2 * R  # lattice spacing [m]
MASS = 4.0 / 3.0 * math.pi * R**3 * RHO  # sphere mass [kg]

# collapse: 13 x 4 x 52 spheres in a slab 4 spacings thick
COL_NX, COL_NY, COL_NZ = 13, 4, 52
COL_W = COL_NY * A  # slab thickness [m]
COL_GATE = COL_NX * A  # gate position during settling [m]
COL_TIME = 0.2  # collapse duration [s]
COL_XMAX = 2.0  # LIGGGHTS box length along x [m]
# silo: 10 x 10 x 26 in a square box, square orifice in a flat floor
SILO_NX, SILO_NZ = 10, 26
SILO_L = SILO_NX * A  # box side [m]
SILO_HOLE = 0.06  # orifice side [m]
SILO_TIME = 0.3  # discharge duration [s]
SILO_ZMIN = -1.5  # LIGGGHTS box bottom [m] (spheres fall freely below the floor)
SETTLE_TIME = 0.5  # settling before the timed run [s], at SETTLE_DT
SETTLE_DT = 1e-4


def gammas() -> dict:
    """LIGGGHTS' damping constants [1/s] for the wdem dashpots: pair (m* = m/2) and wall (m* = m)."""
    m_pair, m_wall = MASS / 2.0, MASS
    return {
        "gn11": 2.0 * NDAMP * math.sqrt(KN / m_pair), "gt11": 2.0 * TDAMP * math.sqrt(KT / m_pair),
        "gn12": 2.0 * NDAMP * math.sqrt(KN / m_wall), "gt12": 2.0 * TDAMP * math.sqrt(KT / m_wall),
    }


# --------------------------------------------------------------------------- scenes (wdem)

THREADS = None  # wdem's CPU threads (Scene.build(threads=...)); None: the library's default
SCHEME = None  # the contact scheme (ContactModel.scheme) where the installed wdem has one; None: its default


def contact_law():
    import wdem

    extra = {} if SCHEME is None else {"scheme": SCHEME}
    return wdem.ContactModel(ndamp=NDAMP, tdamp=TDAMP, fric=MU, fricr=0.0, normk=-KN, sheark=KT / KN,
                             clamp_normal=True, **extra)


def material():
    import wdem

    return wdem.Material(density=RHO, youngs_modulus=5e6, poisson_ratio=0.3)  # E, nu unused (NORMK < 0)


def jittered_lattice(nx: int, ny: int, nz: int, seed: int) -> np.ndarray:
    rng = np.random.default_rng(seed)
    g = [np.arange(k) * A + A / 2 for k in (nx, ny, nz)]
    x = np.stack(np.meshgrid(*g, indexing="ij"), -1).reshape(-1, 3)
    return x + rng.uniform(-0.05, 0.05, x.shape) * R


def collapse_scene(x: np.ndarray, gate: bool = False, velocities=None):
    """The slab: floor z = 0, back wall x = 0, side walls y = 0 and y = COL_W (and the gate)."""
    import wdem

    scene = wdem.Scene(gravity=(0.0, 0.0, -G), contact=contact_law())
    scene.add_spheres(x, np.full(len(x), R), material=material(), velocities=velocities)
    scene.add_plane((0, 0, 0), (0, 0, 1))
    scene.add_plane((0, 0, 0), (1, 0, 0))
    scene.add_plane((0, 0, 0), (0, 1, 0))
    scene.add_plane((0, COL_W, 0), (0, -1, 0))
    if gate:
        scene.add_plane((COL_GATE, 0, 0), (-1, 0, 0))
    return scene


def silo_floor_mesh() -> tuple[np.ndarray, np.ndarray]:
    """The flat floor z = 0 with the square orifice of side SILO_HOLE at the box centre: the
    square [-e, L + e]^2 (e = 2 r beyond the side walls) minus the hole, as 8 triangles."""
    e = 2 * R
    lo, hi = -e, SILO_L + e
    c = SILO_L / 2
    a, b = c - SILO_HOLE / 2, c + SILO_HOLE / 2
    rects = [(lo, hi, lo, a), (lo, hi, b, hi), (lo, a, a, b), (b, hi, a, b)]  # x0, x1, y0, y1
    verts, faces = [], []
    for x0, x1, y0, y1 in rects:
        k = len(verts)
        verts += [[x0, y0, 0.0], [x1, y0, 0.0], [x1, y1, 0.0], [x0, y1, 0.0]]
        faces += [[k, k + 1, k + 2], [k, k + 2, k + 3]]
    return np.asarray(verts, dtype=np.float64), np.asarray(faces, dtype=np.int64)


def write_stl(path: str) -> None:
    """The floor of :func:`silo_floor_mesh` as an ASCII STL [m]."""
    v, f = silo_floor_mesh()
    with open(path, "w") as out:
        out.write("solid silo_floor\n")
        for t in f:
            out.write("  facet normal 0 0 1\n    outer loop\n")
            for k in t:
                out.write(f"      vertex {v[k, 0]:.9g} {v[k, 1]:.9g} {v[k, 2]:.9g}\n")
            out.write("    endloop\n  endfacet\n")
        out.write("endsolid silo_floor\n")


def silo_scene(x: np.ndarray, closed: bool = False, velocities=None):
    """The square silo: four side planes and the mesh floor with its orifice (``closed``: a plane floor)."""
    import wdem

    law = contact_law()
    scene = wdem.Scene(gravity=(0.0, 0.0, -G), contact=law)
    scene.add_spheres(x, np.full(len(x), R), material=material(), velocities=velocities)
    scene.add_plane((0, 0, 0), (1, 0, 0))
    scene.add_plane((SILO_L, 0, 0), (-1, 0, 0))
    scene.add_plane((0, 0, 0), (0, 1, 0))
    scene.add_plane((0, SILO_L, 0), (0, -1, 0))
    if closed:
        scene.add_plane((0, 0, 0), (0, 0, 1))
    else:
        scene.add_mesh(silo_floor_mesh(), coupling=wdem.SurfaceCoupling(contact=law), name="floor")
    return scene


def start_state(case: str, cache_dir: str) -> np.ndarray:
    """Positions [m] after settling (cached in ``cache_dir``), float64."""
    os.makedirs(cache_dir, exist_ok=True)
    path = os.path.join(cache_dir, f"small_flows_{case}_start.npz")
    if os.path.exists(path):
        return np.load(path)["x"]
    if case == "collapse":
        x0 = jittered_lattice(COL_NX, COL_NY, COL_NZ, seed=3)
        sim = collapse_scene(x0, gate=True).build(device="cpu", dt=SETTLE_DT)
    else:
        x0 = jittered_lattice(SILO_NX, SILO_NX, SILO_NZ, seed=4)
        sim = silo_scene(x0, closed=True).build(device="cpu", dt=SETTLE_DT)
    sim.run(SETTLE_TIME)
    x = sim.positions().astype(np.float64)
    ke = float(sim.kinetic_energy())
    print(f"settled {case}: {len(x)} spheres, kinetic energy {ke:.3g} J", file=sys.stderr)
    np.savez(path, x=x)
    return x


# --------------------------------------------------------------------------- LIGGGHTS side

def write_data(path: str, x: np.ndarray, box: tuple) -> None:
    """A LIGGGHTS data file: type-1 atoms at rest (type 2 is the walls' material)."""
    (x0, x1), (y0, y1), (z0, z1) = box
    with open(path, "w") as f:
        f.write(f"small flows start\n\n{len(x)} atoms\n2 atom types\n\n{x0} {x1} xlo xhi\n{y0} {y1} ylo yhi\n"
                f"{z0} {z1} zlo zhi\n\nAtoms\n\n")
        for i, p in enumerate(x):
            f.write(f"{i + 1} 1 {2 * R:.9g} {RHO} {p[0]:.12g} {p[1]:.12g} {p[2]:.12g}\n")


def liggghts_box(case: str) -> tuple:
    if case == "collapse":
        return ((0.0, COL_XMAX), (0.0, COL_W), (0.0, 1.0))
    return ((0.0, SILO_L), (0.0, SILO_L), (SILO_ZMIN, 0.4))


def run_liggghts(case: str, work: str, data: str, steps: int, sample: int) -> dict:
    """Run peers/in.<case>; return the loop time [s], the whole-process time [s], the thermo rows
    and the final positions (sorted by id)."""
    g = gammas()
    out = os.path.join(work, f"{case}_final.dump")
    cmd = ["liggghts", "-var", "data", data, "-var", "steps", str(steps), "-var", "out", out,
           "-var", "thermo", str(sample), "-var", "kn", repr(KN), "-var", "kt", repr(KT),
           "-var", "mu", repr(MU)]
    for k, v in g.items():
        cmd += ["-var", k, repr(v)]
    if case == "silo":
        cmd += ["-var", "stl", os.path.join(PEERS, "silo_floor.stl")]
    cmd += ["-in", os.path.join(PEERS, f"in.{case}"), "-log", "none", "-echo", "none"]
    t, cpu = time.perf_counter(), child_cpu()
    proc = subprocess.run(cmd, cwd=work, capture_output=True, text=True)
    wall, cpu = time.perf_counter() - t, child_cpu() - cpu
    if proc.returncode != 0:
        raise RuntimeError("LIGGGHTS failed:\n" + (proc.stdout + proc.stderr)[-3000:])
    text = proc.stdout
    m = re.search(r"Loop time of ([0-9.eE+-]+) on 1 procs", text)
    if not m:
        raise RuntimeError("no 'Loop time' in LIGGGHTS output:\n" + text[-3000:])
    rows, on = [], False
    for ln in text.splitlines():
        f = ln.split()
        if f[:2] == ["Step", "Atoms"]:
            on = True
            continue
        if on:
            try:
                rows.append([float(v) for v in f])
            except ValueError:
                on = False
    a = np.loadtxt(out, skiprows=9, ndmin=2)
    a = a[np.argsort(a[:, 0])]
    return {"loop_s": float(m.group(1)), "process_s": wall, "process_cpu_s": cpu, "rows": rows, "x": a[:, 1:4]}


def child_cpu() -> float:
    """CPU time [s] (user + system) of the finished child processes so far."""
    ru = resource.getrusage(resource.RUSAGE_CHILDREN)
    return ru.ru_utime + ru.ru_stime


# --------------------------------------------------------------------------- wdem side (child process)

def wdem_child(case: str, start: str, steps: int, sample: int, out: str, jitter: float, profile: bool) -> None:
    import warp as wp

    import wdem  # noqa: F401

    wp.config.quiet = True
    x = np.load(start)["x"]
    if jitter:
        x = x + np.random.default_rng(7).uniform(-jitter, jitter, x.shape)
    scene = collapse_scene(x) if case == "collapse" else silo_scene(x)
    # profile: direct launches (a captured graph replays natively and hides the per-kernel times)
    opts = {"use_graph": False} if profile else {}
    if THREADS is not None:
        opts["threads"] = THREADS
    sim = scene.build(device="cpu", dt=DT, **opts)
    prof = None
    if profile:
        prof = install_launch_timer()
    counts = [int(np.sum(sim.positions()[:, 2] < -R))]
    t, c = time.perf_counter(), time.process_time()
    done = 0
    while done < steps:
        k = min(sample, steps - done)
        sim.step(k)
        done += k
        counts.append(int(np.sum(sim.positions()[:, 2] < -R)))
    step_s, step_cpu_s = time.perf_counter() - t, time.process_time() - c
    st = sim.stats()
    res = {"step_s": step_s, "step_cpu_s": step_cpu_s, "n": sim.n, "steps": steps, "list_builds": st.list_builds, "skin": sim.skin,
           "threads": getattr(sim, "threads", 1),
           "counts": counts}
    if prof is not None:
        res["profile"] = prof.report(steps)
    np.save(out + ".x.npy", sim.positions().astype(np.float64))
    with open(out, "w") as f:
        json.dump(res, f)


class LaunchTimer:
    """Wall time of every ``wp.launch`` by kernel name (CPU launches run synchronously), and the
    time between them (host work: Python, features, status reads)."""

    def __init__(self):
        import warp as wp

        self.wp = wp
        self.orig = wp.launch
        self.t = {}
        self.n = {}
        self.total = 0.0

        def timed(kernel, *args, **kwargs):
            t0 = time.perf_counter()
            r = self.orig(kernel, *args, **kwargs)
            dt = time.perf_counter() - t0
            name = getattr(kernel, "key", str(kernel))
            self.t[name] = self.t.get(name, 0.0) + dt
            self.n[name] = self.n.get(name, 0) + 1
            return r

        wp.launch = timed

    def report(self, steps: int) -> dict:
        return {name: {"us_per_step": 1e6 * self.t[name] / steps, "launches_per_step": self.n[name] / steps}
                for name in sorted(self.t, key=lambda k: -self.t[k])}


def install_launch_timer() -> LaunchTimer:
    return LaunchTimer()


def run_wdem(case: str, work: str, start: str, steps: int, sample: int, jitter: float = 0.0,
             profile: bool = False, src: str | None = None) -> dict:
    """Run wdem in a child process (the package from ``src``, default this checkout's ``src``)."""
    out = os.path.join(work, f"wdem_{case}.json")
    cmd = [sys.executable, os.path.abspath(__file__), "--child", case, "--start", start, "--steps", str(steps),
           "--sample", str(sample), "--out", out, "--jitter", repr(jitter)] + (["--profile"] if profile else [])
    if SCHEME is not None:
        cmd += ["--scheme", SCHEME]
    if THREADS is not None:
        cmd += ["--threads", str(THREADS)]
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join([src or os.path.join(HERE, "..", "src"), env.get("PYTHONPATH", "")])
    t, cpu = time.perf_counter(), child_cpu()
    subprocess.run(cmd, check=True, env=env)
    wall, cpu = time.perf_counter() - t, child_cpu() - cpu
    with open(out) as f:
        res = json.load(f)
    res["process_s"] = wall
    res["process_cpu_s"] = cpu
    res["x"] = np.load(out + ".x.npy")
    return res


# --------------------------------------------------------------------------- comparisons

def collapse_metrics(x: np.ndarray) -> dict:
    front = float(np.mean(np.sort(x[:, 0])[-10:]))
    bins = np.arange(0.0, max(front, COL_GATE) + 4 * R, 4 * R)
    idx = np.digitize(x[:, 0], bins) - 1
    h = np.zeros(len(bins))
    np.maximum.at(h, np.clip(idx, 0, len(bins) - 1), x[:, 2] + R)
    return {"front_m": front, "com_x_m": float(x[:, 0].mean()), "com_z_m": float(x[:, 2].mean()),
            "height_back_m": float(h[0]), "profile_m": h.tolist()}


def profile_diff(a: list, b: list) -> float:
    n = max(len(a), len(b))
    pa, pb = np.zeros(n), np.zeros(n)
    pa[:len(a)], pb[:len(b)] = a, b
    return float(np.mean(np.abs(pa - pb)))


def compare_collapse(xw: np.ndarray, xl: np.ndarray, other: str = "liggghts") -> dict:
    """The deposit metrics of wdem's end state ``xw`` and another's ``xl`` (``other`` names it), and their differences."""
    mw, ml = collapse_metrics(xw), collapse_metrics(xl)
    return {"wdem": mw, other: ml, "front_rel_diff": mw["front_m"] / ml["front_m"] - 1.0,
            "com_x_rel_diff": mw["com_x_m"] / ml["com_x_m"] - 1.0,
            "profile_mean_abs_diff_m": profile_diff(mw["profile_m"], ml["profile_m"])}


def flow_rate(counts: list, sample: int) -> float:
    """Discharged mass rate [kg/s]: slope of MASS x count over t in [0.1, 0.3] s."""
    t = np.arange(len(counts)) * sample * DT
    sel = t >= 0.1 - 1e-12
    if sel.sum() < 2:  # a short run (--steps): the whole record
        sel[:] = True
    return float(np.polyfit(t[sel], MASS * np.asarray(counts, float)[sel], 1)[0])


# --------------------------------------------------------------------------- driver

def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--case", choices=("collapse", "silo", "both"), default="both")
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--sample", type=int, default=1000, help="steps between samples (both codes)")
    ap.add_argument("--steps", type=int, default=None, help="override the steps (default: 0.2 s / 0.3 s)")
    ap.add_argument("--cache", default=tempfile.gettempdir(), help="folder of the settled start files")
    ap.add_argument("--json", default=None)
    ap.add_argument("--spread", action="store_true", help="a second wdem run from a start perturbed by 1e-9 m")
    ap.add_argument("--profile", action="store_true", help="wdem only, one run: time per kernel launch")
    ap.add_argument("--wdem-only", action="store_true")
    ap.add_argument("--scheme", default=None, choices=("plain", "resolved"),
                    help="wdem's contact scheme (ContactModel.scheme); default: the law's default")
    ap.add_argument("--baseline-src", default=None,
                    help="the src folder of another wdem tree, timed in the same alternation (A/B)")
    ap.add_argument("--threads", type=int, default=None,
                    help="wdem's CPU threads (Scene.build(threads=...)); default: the library's (all cores "
                         "from 1250 spheres per core)")
    # child mode
    ap.add_argument("--child", default=None)
    ap.add_argument("--start", default=None)
    ap.add_argument("--out", default=None)
    ap.add_argument("--jitter", type=float, default=0.0)
    args = ap.parse_args(argv)
    global SCHEME, THREADS
    SCHEME = args.scheme
    THREADS = args.threads
    if args.child:
        wdem_child(args.child, args.start, args.steps, args.sample, args.out, args.jitter, args.profile)
        return {}
    if not args.wdem_only and not args.profile and shutil.which("liggghts") is None:
        sys.exit("liggghts is not on the PATH: apt-get install -y liggghts")
    sys.path.insert(0, os.path.join(HERE, "..", "src"))
    write_stl(os.path.join(PEERS, "silo_floor.stl"))
    cases = ("collapse", "silo") if args.case == "both" else (args.case,)
    results = {}
    for case in cases:
        steps = args.steps or int(round((COL_TIME if case == "collapse" else SILO_TIME) / DT))
        work = tempfile.mkdtemp(prefix=f"wdem_{case}_")
        x = start_state(case, args.cache)
        start = os.path.join(work, "start.npz")
        np.savez(start, x=x)
        data = os.path.join(work, "start.data")
        write_data(data, x, liggghts_box(case))
        res = {"case": case, "n": len(x), "steps": steps, "dt": DT, "sample": args.sample,
               "constants": {"kn": KN, "kt": KT, "ndamp": NDAMP, "tdamp": TDAMP, "mu": MU, "r": R, "rho": RHO,
                             **gammas()}}
        if args.profile:
            w = run_wdem(case, work, start, steps, args.sample, profile=True)
            res.update(wdem_step_s=w["step_s"], list_builds=w["list_builds"], skin=w["skin"], profile=w["profile"])
            print(json.dumps(res, indent=1))
            results[case] = res
            continue
        run_wdem(case, work, start, min(steps, 2 * args.sample), args.sample)  # fills the kernel cache
        if args.baseline_src:
            run_wdem(case, work, start, min(steps, 2 * args.sample), args.sample, src=args.baseline_src)
        ws, ls, bs = [], [], []
        for _ in range(args.repeat):
            ws.append(run_wdem(case, work, start, steps, args.sample))
            if not args.wdem_only:
                ls.append(run_liggghts(case, work, data, steps, args.sample))
            if args.baseline_src:
                bs.append(run_wdem(case, work, start, steps, args.sample, src=args.baseline_src))
        if bs:
            res["baseline_src"] = args.baseline_src
            res["baseline_step_s"] = [b["step_s"] for b in bs]
            res["baseline_step_cpu_s"] = [b["step_cpu_s"] for b in bs]
            res["baseline_list_builds"] = bs[-1]["list_builds"]
            res["speedup_over_baseline"] = statistics.median(res["baseline_step_s"]) / statistics.median(
                [w["step_s"] for w in ws])
            res["speedup_over_baseline_cpu"] = statistics.median(res["baseline_step_cpu_s"]) / statistics.median(
                [w["step_cpu_s"] for w in ws])
            res["baseline_bitwise_equal"] = bool(np.array_equal(bs[-1]["x"], ws[-1]["x"]))
        res["wdem_step_s"] = [w["step_s"] for w in ws]
        res["wdem_step_cpu_s"] = [w["step_cpu_s"] for w in ws]
        res["wdem_process_s"] = [w["process_s"] for w in ws]
        res["wdem_process_cpu_s"] = [w["process_cpu_s"] for w in ws]
        res["wdem_list_builds"] = ws[-1]["list_builds"]
        res["wdem_threads"] = ws[-1]["threads"]
        res["wdem_skin_m"] = ws[-1]["skin"]
        res["wdem_step_s_median"] = statistics.median(res["wdem_step_s"])
        if ls:
            res["liggghts_loop_s"] = [r["loop_s"] for r in ls]
            res["liggghts_process_s"] = [r["process_s"] for r in ls]
            res["liggghts_process_cpu_s"] = [r["process_cpu_s"] for r in ls]
            res["liggghts_loop_s_median"] = statistics.median(res["liggghts_loop_s"])
            # stepping: LIGGGHTS' loop time against wdem's step loop (wall clock), and the CPU time of
            # LIGGGHTS' loop (its whole process less a 0-step run's) against wdem's step loop
            setup = run_liggghts(case, work, data, 0, args.sample)["process_cpu_s"]
            res["liggghts_setup_cpu_s"] = setup
            res["liggghts_loop_cpu_s"] = [c - setup for c in res["liggghts_process_cpu_s"]]
            med = statistics.median
            res["speedup_wdem_over_liggghts"] = res["liggghts_loop_s_median"] / res["wdem_step_s_median"]
            res["speedup_cpu"] = med(res["liggghts_loop_cpu_s"]) / med(res["wdem_step_cpu_s"])
            res["speedup_process"] = med(res["liggghts_process_s"]) / med(res["wdem_process_s"])
            res["speedup_process_cpu"] = med(res["liggghts_process_cpu_s"]) / med(res["wdem_process_cpu_s"])
            xl = ls[-1]["x"]
        xw = ws[-1]["x"]
        spread = run_wdem(case, work, start, steps, args.sample, jitter=1e-9) if args.spread else None
        if case == "collapse":
            if ls:
                res["agreement"] = compare_collapse(xw, xl)
            else:
                res["wdem_metrics"] = collapse_metrics(xw)
            if spread is not None:
                res["spread"] = compare_collapse(xw, spread["x"], other="wdem_perturbed")
        else:
            res["wdem_counts"] = ws[-1]["counts"]
            res["wdem_flow_kg_s"] = flow_rate(ws[-1]["counts"], args.sample)
            if ls:
                counts_l = [int(r[2]) for r in ls[-1]["rows"]]
                res["liggghts_counts"] = counts_l
                res["liggghts_flow_kg_s"] = flow_rate(counts_l, args.sample)
                res["flow_rel_diff"] = res["wdem_flow_kg_s"] / res["liggghts_flow_kg_s"] - 1.0
            if spread is not None:
                res["spread_flow_kg_s"] = flow_rate(spread["counts"], args.sample)
        print(json.dumps({k: v for k, v in res.items() if k not in ("wdem_counts", "liggghts_counts")}, indent=1))
        results[case] = res
        shutil.rmtree(work, ignore_errors=True)
        if args.json:
            from records import append_jsonl

            append_jsonl(args.json, res)
    return results


if __name__ == "__main__":
    main()
