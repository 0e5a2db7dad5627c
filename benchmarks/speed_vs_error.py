"""Error against wall time for the verification cases (dt, precision, list rebuilds, skin).

    python benchmarks/speed_vs_error.py                  # full grid (~15 min on a 2-core CPU)
    python benchmarks/speed_vs_error.py --quick          # reduced grid (< 3 min); writes out/
    python benchmarks/speed_vs_error.py --device cuda:0 --out out/speed_vs_error_cuda

Writes ``PREFIX.md`` (one markdown table per case, also printed), ``PREFIX.png`` (error
against wall time, log-log, one panel per case, and error against dt) and ``PREFIX.json``
(raw numbers); the default PREFIX is ``benchmarks/speed_vs_error`` (full grid) or
``out/speed_vs_error_quick`` (``--quick``). A "What this says" section already at the end
of ``PREFIX.md`` is kept when the file is rewritten (it is written by hand, not generated).

Time step: a fraction ``f`` of the library's critical estimate, ``dt = f sim.dt_critical``,
passed as ``dt=``. Since 7f31cae ``sim.dt_critical`` is ``1 / omega``, half the
single-contact stability bound ``2 / omega`` (``omega^2 = K_n / m*`` of the stiffest,
lightest contact), and the default ``dt_safety`` is 0.2; so a contact of that ``omega``
lasts ``t_c = pi / omega = (pi / f)`` steps. ``Scene.build(dt_safety=f)`` gives the same dt
except that the automatic step is also capped so that no sphere moves more than 0.1 r_min
per step at its initial speed (that would cap the impact case at f = 0.4 and the gas at
f ~ 0.5), hence the explicit dt. The md gives, per case, the fraction equivalent to the
test's steps per contact (``t_c = pi sqrt(m*/K_n)`` of the case's contact).

Touch-down phase: a damped contact starts with a force step (the dashpot's ``D_n v``), and
the step in which the first touch falls decides how much of it is missed: the error of one
impact is first order in dt with a sign set by where the touch-down falls within a step
(the mean over phases is much smaller). The single-impact cases (1-3) are therefore run at
8 (quick: 4) touch-down phases, the initial gap lengthened by k/8 of one step's travel, and
the error reported is the largest over the phases (the table's last column gives the mean
signed error; the JSON has every phase).

Wall time is ``time.perf_counter()`` around the ``sim.step`` calls only (device synchronised
after each): scene set-up, build, kernel loading and host-side read-backs are not counted.
Every case is built and stepped once per precision before anything is timed, so Warp's
kernel cache is hot; the phase runs take the minimum wall time over the phases, other runs
shorter than 0.5 s are repeated (up to 5 times, the minimum kept; the error is
deterministic). On CUDA the step graph is captured before the timer starts.

Cases, references and units (SI: m, kg, s, N; errors are relative, dimensionless):

1. ``impact`` - two-sphere head-on restitution (tests/test_impact.py ``collide``): r = 10 mm,
   E = 5 MPa, nu = 0.3, rho = 2500, +-0.5 m/s, no gravity, clamped normal law, NDAMP 0.3 and
   0.9. Reference: restitution of the ODE ``m* x'' = -max(K_n x + D_n x', 0)`` (tests/helpers
   ``spring_dashpot_impact``, scipy rtol 1e-11). Error ``|e - e_ref| / e_ref``. The test
   resolves the contact with 400 steps.
2. ``drop`` - paper Fig. 2 (tests/test_drop.py): r = 50 mm sphere dropped from a 1 m gap onto a
   fixed sphere, E = 15 GPa, NDAMP 0.3, g = 9.81. Reference: third apex height (gap above
   touching) of the 1-D ODE with gravity (helpers ``drop_apexes``). Measured exactly from any
   state in the third flight: apex = gap_n + v_n^2 / (2 g), v_n the mean of the two half-step
   velocities around step n (leapfrog flight under constant g is an exact parabola). Error
   ``|h3 - h3_ref| / h3_ref``. The contact with the fixed sphere has K_n = NORMK k r / 2 and
   m* = m, so it lasts sqrt(2) times longer than the contact the estimate assumes. The test
   uses 100 steps per contact.
3. ``chung_ooi`` - Chung & Ooi test 6 (tests/test_chung_ooi.py): an Al2O3 sphere (r = 2.55 mm,
   E = 380 GPa, nu = 0.23, rho = 4000) spinning at w0 = 300 rad/s hits a plane at 0.2 m/s,
   FRIC 0.092, NDAMP 0. Reference (gross sliding, e = 1): ``w' = w0 - 5 FRIC (1 + e) vn / (2 r)``
   = 263.9 rad/s. Error ``|w - w'| / w'`` (the error relative to the spin change w0 - w' is
   7.3 times larger). The test uses 400 steps per contact.
4. ``gas`` - elastic gas energy drift (tests/test_energy.py): 512 spheres (r = 5 mm, E = 5 MPa)
   in a closed 0.1 m box of six planes, NDAMP 0, FRIC 0, no gravity. Reference: the total
   energy ``E = sum m v_n^2 / 2 + sum_contacts K_n d^2 / 2`` is conserved; error
   ``max |E / E0 - 1|`` over 10 samples. The simulated time is fixed, not the step count:
   5.0 s, the test's run (20000 steps at dt_safety 0.1 of the present estimate); f = 0.0125
   runs 160000 steps, f = 0.8 2500 (``--quick``: 1.25 s).
5. ``bed`` - resting contact forces of a settled bed (benchmarks/bed.py): 512 spheres (r in
   [4.5, 5] mm, rho = 2500, K_n = 2.9 kN/m absolute, NDAMP = TDAMP = 0.215, FRIC 0.5) dropped
   from a jittered lattice into a box of five planes and settled for 1.0 s (``--quick`` 0.6 s;
   the kinetic energy is then ~1e-5 of its peak). Reference: static balance of the wall
   forces and the weight W = g sum m. The vertical force the walls carry is read from the
   springs: floor ``sum K_n (r - z)`` over spheres with z < r, plus the side walls' vertical
   friction ``sum -K_t xi_z`` (K_t = SHEARK K_n, xi the wall tangential springs, sim.plane_history());
   error ``|F_walls,z - W| / W``. The side walls carry a history-dependent few percent of the
   weight by friction (Janssen), so the floor alone is no reference; both parts are in the
   JSON, with ``dashpot_bias_model`` (see ``run_bed``).

6. ``capillary`` - a liquid bridge (tests/test_capillary.py): a wet sphere (r = 1 mm, E = 5 MPa,
   rho = 2500, GAMMA 0.072 N/m, CAPVOL 0.05, CAPANG 0.2 rad) leaves a fixed one from touching at
   0.2 m/s, no gravity, no damping. Reference: energy, v_exit^2 = v0^2 - 2 W / m, W the integral
   of the bridge force from 0 to s_crit (helpers ``capillary_force``, scipy quad). Error
   ``|v - v_ref| / v_ref``. The bridge switches off within the step that crosses s_crit, so the
   error is first order in dt.

Grids: dt fractions 0.8 ... 0.0125 (full; impact, drop and chung_ooi also 0.00625) / 0.4 ...
0.05 (quick), float32 and float64, at the default neighbour settings (bsort None, skin 0.2
median radius); for ``gas`` and ``bed`` also bsort in {None, 10, 50} x skin in {0.05, 0.2, 0.5}
median radii (safe=True) at f = 0.2 and 0.05 (quick: {None, 50} x {0.05, 0.5} at f = 0.2).
A run whose state became non-finite is listed as unstable.
"""

from __future__ import annotations

import argparse
import datetime
import inspect
import json
import math
import os
import platform
import subprocess
import sys
import time
from dataclasses import asdict, dataclass, field

HERE = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.dirname(HERE)
sys.path.insert(0, os.path.join(ROOT, "tests"))
sys.path.insert(0, HERE)

import numpy as np  # noqa: E402
import warp as wp  # noqa: E402

import wdem  # noqa: E402
from bed import bed_scene, lattice  # noqa: E402
from helpers import capillary_force, drop_apexes, pair_energy, spring_dashpot_impact  # noqa: E402

G = 9.81

GRIDS = {
    "full": {
        "fractions": [0.8, 0.4, 0.2, 0.1, 0.05, 0.025, 0.0125],
        "precisions": ["float32", "float64"],
        "list_fractions": [0.2, 0.05],
        "bsorts": [None, 10, 50],
        "skins": [0.05, 0.2, 0.5],
        "gas_duration": 5.0,  # [s]
        "bed_settle": 1.0,  # [s]
        "phases": 8,
        # smaller steps for the single-impact cases, where the 1% worst case needs them
        "fine_fractions": {"impact": [0.00625], "chung_ooi": [0.00625], "drop": [0.00625]},
    },
    "quick": {
        "fractions": [0.4, 0.2, 0.1, 0.05],
        "precisions": ["float32", "float64"],
        "list_fractions": [0.2],
        "bsorts": [None, 50],
        "skins": [0.05, 0.5],
        "gas_duration": 1.25,
        "bed_settle": 0.6,
        "phases": 4,
        "fine_fractions": {},
    },
}
# the tests' resolution of the single contacts [steps per contact duration]
TEST_STEPS_PER_CONTACT = {"impact": 400, "drop": 100, "chung_ooi": 400}
DEFAULT_SKIN = 0.2  # the library's default skin [median radii]


# ---------------------------------------------------------------------------- timing
class Stepper:
    """Steps a simulation and accumulates the wall time of the stepping alone."""

    def __init__(self, sim):
        self.sim = sim
        self.wall = 0.0
        if sim.device.is_cuda and getattr(sim, "use_graph", False) and hasattr(sim, "_capture"):
            sim._capture()  # capture the step graph outside the timer (it launches nothing)

    def step(self, n: int) -> None:
        if n <= 0:
            return
        t = time.perf_counter()
        self.sim.step(n)
        wp.synchronize_device(self.sim.device)
        self.wall += time.perf_counter() - t


@dataclass
class Point:
    case: str
    precision: str
    dt_fraction: float
    bsort: int | None = None
    skin: float = DEFAULT_SKIN  # [median radii]
    variant: str = ""  # a case parameter (impact: NDAMP)
    steps: int = 0
    steps_per_contact: float = float("nan")
    dt: float = float("nan")  # [s]
    wall_s: float = float("nan")
    runs: int = 0
    error: float = float("nan")
    status: str = "ok"
    extra: dict = field(default_factory=dict)


def measure(fn, point: Point, min_total: float = 0.5, max_runs: int = 5) -> Point:
    """Run ``fn() -> (stepper, error, extra)`` until ``min_total`` s of stepping or ``max_runs``
    runs; keep the smallest wall time (the error must repeat exactly)."""
    walls = []
    while True:
        try:
            stepper, error, extra = fn()
        except FloatingPointError as exc:  # the state blew up: dt beyond stability
            point.status = "unstable"
            point.error = float("inf")
            point.extra["message"] = str(exc).splitlines()[0]
            return point
        walls.append(stepper.wall)
        if len(walls) == 1:
            point.error, point.extra = float(error), extra
            point.steps, point.dt = stepper.sim.steps, float(stepper.sim.dt)
        elif float(error) != point.error:
            point.extra["nondeterministic_error"] = float(error)
        if sum(walls) >= min_total or len(walls) >= max_runs:
            break
    point.wall_s, point.runs = min(walls), len(walls)
    point.extra["loadavg_1min"] = load_average()
    return point


def load_average() -> float:
    """1-minute load average (NaN where unavailable): flags timings disturbed by other processes."""
    try:
        return float(os.getloadavg()[0])
    except (AttributeError, OSError):
        return float("nan")


def measure_phases(fn, point: Point, phases: int) -> Point:
    """Run ``fn(phase) -> (stepper, signed_error, extra)`` for ``phase`` = k / phases, k = 0 ...
    phases - 1 (the first touch-down shifted by that fraction of a step). The error is the
    largest |signed error| over the phases, the wall time the smallest (the runs do the same
    work), the steps those of phase 0; every phase's numbers go to ``extra``."""
    walls, errors, extras = [], [], []
    for k in range(phases):
        try:
            stepper, err, extra = fn(k / phases)
        except FloatingPointError as exc:
            point.status = "unstable"
            point.error = float("inf")
            point.extra["message"] = str(exc).splitlines()[0]
            return point
        if k == 0:
            point.steps, point.dt = stepper.sim.steps, float(stepper.sim.dt)
        walls.append(stepper.wall)
        errors.append(float(err))
        extras.append(extra)
    point.wall_s, point.runs = min(walls), phases
    point.error = max(abs(e) for e in errors)
    point.extra = {"signed_errors": errors, "mean_signed_error": float(np.mean(errors)), "phases": extras,
                   "loadavg_1min": load_average()}
    return point


def probe_dt(scene, args, precision, fraction) -> float:
    """``fraction`` x the scene's critical step estimate ``sim.dt_critical`` [s]."""
    return fraction * float(scene.build(device=args.device, precision=precision).dt_critical)


def build(scene, args, precision, fraction, bsort=None, skin=None, median_radius=None):
    """Build with ``dt = fraction x sim.dt_critical`` (given explicitly: the automatic choice,
    ``dt_safety=fraction``, is the same except that it also caps dt by the initial speeds),
    ``bsort`` (None: rebuild when needed) and ``skin`` [median radii] (None: the default), safe=True."""
    kw = {}
    if skin is not None:
        kw["skin"] = skin * median_radius
    dt = probe_dt(scene, args, precision, fraction)
    return scene.build(device=args.device, precision=precision, dt=dt, bsort=bsort, safe=True, **kw)


def half_step_mean_velocity(stepper):
    """(x_n, v_n) with v_n the mean of the half-step velocities around step n (one extra step)."""
    sim = stepper.sim
    x = sim.positions().astype(np.float64)
    v0 = sim.velocities().astype(np.float64)
    stepper.step(1)
    v1 = sim.velocities().astype(np.float64)
    return x, 0.5 * (v0 + v1)


# ------------------------------------------------------------------- 1. impact
IMP_R, IMP_V0, IMP_GAP = 0.01, 0.5, 1e-4
IMP_MAT = wdem.Material(density=2500.0, youngs_modulus=5e6, poisson_ratio=0.3)


def impact_scene(ndamp, shift=0.0):
    """The test's pair; ``shift`` [m] moves each sphere further out (delays the touch-down)."""
    contact = wdem.ContactModel(ndamp=ndamp, clamp_normal=True)
    scene = wdem.Scene(gravity=(0.0, 0.0, 0.0), contact=contact)
    r, gap = IMP_R, IMP_GAP + shift
    scene.add_spheres([[-r - gap, 0, 0], [r + gap, 0, 0]], r, material=IMP_MAT,
                      velocities=[[IMP_V0, 0, 0], [-IMP_V0, 0, 0]])
    kn = contact.normk * IMP_MAT.bulk_modulus * r / 2.0
    m_eff = 4.0 / 3.0 * math.pi * r**3 * IMP_MAT.density / 2.0
    return scene, kn, m_eff


_IMPACT_REF: dict = {}


def run_impact(args, precision, fraction, ndamp, phases) -> Point:
    scene, kn, m_eff = impact_scene(ndamp)
    if ndamp not in _IMPACT_REF:
        _IMPACT_REF[ndamp] = spring_dashpot_impact(kn, m_eff, ndamp, 2 * IMP_V0, clamp=True)
    e_ref, t_ref = _IMPACT_REF[ndamp]
    t_c = math.pi * math.sqrt(m_eff / kn)
    dt = probe_dt(scene, args, precision, fraction)
    p = Point("impact", precision, fraction, variant=f"NDAMP {ndamp}")

    def once(phase):
        shift = phase * IMP_V0 * dt  # each sphere travels V0 dt per step
        st = Stepper(build(impact_scene(ndamp, shift)[0], args, precision, fraction))
        # to the first touch (gap closing at 2 V0), then twice the reference contact duration
        st.step(int(math.ceil((2 * (IMP_GAP + shift) / (2 * IMP_V0) + 2.0 * t_ref) / dt)) + 2)
        v = st.sim.velocities()
        e = -(float(v[0, 0]) - float(v[1, 0])) / (2 * IMP_V0)
        st.sim.step(1)  # not timed: the contact force has ended when the velocities stay put
        ended = bool(np.array_equal(st.sim.velocities(), v))
        return st, (e - e_ref) / e_ref, {"e": e, "e_ref": e_ref, "contact_ended": ended}

    p = measure_phases(once, p, phases)
    p.steps_per_contact = t_c / p.dt if p.status == "ok" else float("nan")
    return p


# --------------------------------------------------------------------- 2. drop
DROP_R, DROP_GAP0, DROP_NDAMP = 0.05, 1.0, 0.3
DROP_MAT = wdem.Material(density=2500.0, youngs_modulus=1.5e10, poisson_ratio=0.3)


def drop_scene(gap0=DROP_GAP0):
    contact = wdem.ContactModel(ndamp=DROP_NDAMP)
    scene = wdem.Scene(gravity=(0.0, 0.0, -G), contact=contact)
    r = DROP_R
    scene.add_spheres([[0, 0, 0], [0, 0, 2 * r + gap0]], r, material=DROP_MAT, fixed=np.array([True, False]))
    m = 4.0 / 3.0 * math.pi * r**3 * DROP_MAT.density
    kn = contact.normk * DROP_MAT.bulk_modulus * r / 2.0  # two equal k r in series
    return scene, kn, m


_DROP_REF: dict = {}


def run_drop(args, precision, fraction, phases) -> Point:
    scene, kn, m = drop_scene()
    t_c = math.pi * math.sqrt(m / kn)
    dt = probe_dt(scene, args, precision, fraction)
    p = Point("drop", precision, fraction, variant=f"NDAMP {DROP_NDAMP}")

    def once(phase):
        gap0 = DROP_GAP0 + phase * math.sqrt(2 * G * DROP_GAP0) * dt  # first touch-down later by phase dt
        if gap0 not in _DROP_REF:
            _DROP_REF[gap0] = drop_apexes(kn, m, DROP_NDAMP, gap0, G, 3)[2]
        h3_ref = _DROP_REF[gap0]
        st = Stepper(build(drop_scene(gap0)[0], args, precision, fraction))
        sim = st.sim
        chunk = max(1, int(round(t_c / sim.dt)))  # look once per contact duration (read-backs not timed)
        bounces, falling = 0, True
        while sim.time < 5.0:
            st.step(chunk)
            x, v = sim.positions(), sim.velocities()
            gap = float(x[1, 2]) - 2 * DROP_R
            if falling and v[1, 2] > 0:
                bounces += 1
                falling = False
            elif not falling and v[1, 2] < 0:
                falling = True
            if bounces == 3 and not falling and gap > 0:
                break  # in the third flight, rising
        else:
            raise RuntimeError(f"drop: only {bounces} bounces by t = 5 s")
        x, v = half_step_mean_velocity(st)
        h3 = (x[1, 2] - 2 * DROP_R) + v[1, 2] ** 2 / (2 * G)
        return st, (h3 - h3_ref) / h3_ref, {"h3": h3, "h3_ref": h3_ref, "gap0": gap0}

    p = measure_phases(once, p, phases)
    p.steps_per_contact = t_c / p.dt if p.status == "ok" else float("nan")
    return p


# ---------------------------------------------------------------- 3. Chung-Ooi
CO_R, CO_MU, CO_VN, CO_W0 = 2.55e-3, 0.092, 0.2, 300.0
CO_MAT = wdem.Material(density=4000.0, youngs_modulus=3.8e11, poisson_ratio=0.23)


def chung_ooi_scene(shift=0.0):
    contact = wdem.ContactModel(ndamp=0.0, tdamp=0.0, fric=CO_MU)
    scene = wdem.Scene(gravity=(0.0, 0.0, 0.0), contact=contact)
    scene.add_spheres([[0.0, 0.0, CO_R + 1e-6 + shift]], CO_R, material=CO_MAT, velocities=[[0.0, 0.0, -CO_VN]],
                      angular_velocities=[[0.0, CO_W0, 0.0]])
    scene.add_plane((0, 0, 0), (0, 0, 1))
    kn = contact.normk * CO_MAT.bulk_modulus * CO_R
    m = 4.0 / 3.0 * math.pi * CO_R**3 * CO_MAT.density
    return scene, kn, m


def run_chung_ooi(args, precision, fraction, phases) -> Point:
    scene, kn, m = chung_ooi_scene()
    t_c = math.pi * math.sqrt(m / kn)
    e = 1.0
    w_ref = CO_W0 - 5 * CO_MU * (1 + e) * CO_VN / (2 * CO_R)
    dt = probe_dt(scene, args, precision, fraction)
    p = Point("chung_ooi", precision, fraction, variant=f"w0 {CO_W0:g}")

    def once(phase):
        shift = phase * CO_VN * dt
        st = Stepper(build(chung_ooi_scene(shift)[0], args, precision, fraction))
        st.step(int((3 * t_c + shift / CO_VN) / dt))  # as the test: 3 contact durations
        w = float(st.sim.angular_velocities()[0, 1])
        z = float(st.sim.positions()[0, 2])
        return st, (w - w_ref) / abs(w_ref), {"w": w, "w_ref": w_ref, "separated": z > CO_R,
                                                "vz": float(st.sim.velocities()[0, 2])}

    p = measure_phases(once, p, phases)
    p.steps_per_contact = t_c / p.dt if p.status == "ok" else float("nan")
    return p


# --------------------------------------------------------------- 6. capillary
CAP_R, CAP_V0 = 1e-3, 0.2
CAP_GAMMA, CAP_VOL, CAP_ANG = 0.072, 0.05, 0.2
CAP_MAT = wdem.Material(density=2500.0, youngs_modulus=5e6, poisson_ratio=0.3)


def capillary_scene():
    """A wet sphere leaving a fixed one at CAP_V0 from touching: the bridge decelerates it until it
    ruptures at s_crit."""
    contact = wdem.ContactModel(ndamp=0.0, fric=0.0, cap=1, gamma=CAP_GAMMA, capvol=CAP_VOL, capang=CAP_ANG)
    scene = wdem.Scene(gravity=(0.0, 0.0, 0.0), contact=contact)
    scene.add_spheres([[0.0, 0.0, 0.0], [2 * CAP_R - 1e-9, 0.0, 0.0]], CAP_R, material=CAP_MAT,
                      velocities=[[0, 0, 0], [CAP_V0, 0, 0]], fixed=np.array([True, False]))
    return scene


_CAP_REF: dict = {}


def run_capillary(args, precision, fraction) -> Point:
    from scipy.integrate import quad

    if not _CAP_REF:
        _, s_crit = capillary_force(CAP_GAMMA, CAP_VOL, CAP_ANG, CAP_R, CAP_R, 0.0)
        work, _ = quad(lambda s: capillary_force(CAP_GAMMA, CAP_VOL, CAP_ANG, CAP_R, CAP_R, s)[0], 0.0, s_crit,
                       epsabs=0.0, epsrel=1e-12, limit=200)
        m = 4.0 / 3.0 * math.pi * CAP_R**3 * CAP_MAT.density
        _CAP_REF.update(s_crit=s_crit, v_ref=math.sqrt(CAP_V0**2 - 2.0 * work / m), work=work)
    s_crit, v_ref = _CAP_REF["s_crit"], _CAP_REF["v_ref"]
    scene = capillary_scene()
    p = Point("capillary", precision, fraction, variant=f"v0 {CAP_V0:g}")

    def once():
        st = Stepper(build(capillary_scene(), args, precision, fraction))
        # well past the rupture: the free flight after it is exact
        st.step(int(math.ceil(3.0 * s_crit / v_ref / st.sim.dt)) + 2)
        v = float(st.sim.velocities()[1, 0])
        gap = float(st.sim.positions()[1, 0]) - 2 * CAP_R
        return st, abs(v - v_ref) / v_ref, {"v": v, "v_ref": v_ref, "ruptured": gap > s_crit}

    p = measure(once, p)
    p.steps_per_contact = (s_crit / v_ref) / p.dt if p.status == "ok" else float("nan")
    return p


# ---------------------------------------------------------------------- 4. gas
GAS_R, GAS_L, GAS_SIDE = 0.005, 0.1, 8
GAS_MAT = wdem.Material(density=2500.0, youngs_modulus=5e6, poisson_ratio=0.3)


def gas_scene():
    rng = np.random.default_rng(3)
    g = (np.arange(GAS_SIDE) + 0.5) * (GAS_L / GAS_SIDE)
    x = np.stack(np.meshgrid(g, g, g, indexing="ij"), -1).reshape(-1, 3)
    x += rng.uniform(-0.1, 0.1, x.shape) * GAS_R
    v = rng.normal(0.0, 0.1, x.shape)
    contact = wdem.ContactModel(ndamp=0.0, fric=0.0)
    scene = wdem.Scene(gravity=(0.0, 0.0, 0.0), contact=contact)
    scene.add_spheres(x, GAS_R, material=GAS_MAT, velocities=v)
    planes = []
    for ax in range(3):
        for pt, sign in ((0.0, 1.0), (GAS_L, -1.0)):
            p, n = np.zeros(3), np.zeros(3)
            p[ax], n[ax] = pt, sign
            scene.add_plane(p, n)
            planes.append((p, n))
    kn_pair = contact.normk * GAS_MAT.bulk_modulus * GAS_R / 2.0
    kn_wall = contact.normk * GAS_MAT.bulk_modulus * GAS_R
    return scene, planes, kn_pair, kn_wall


def run_gas(args, precision, fraction, bsort, skin, duration, samples=10) -> Point:
    scene, planes, kn_pair, kn_wall = gas_scene()
    m = 4.0 / 3.0 * math.pi * GAS_R**3 * GAS_MAT.density
    t_c = math.pi * math.sqrt(0.5 * m / kn_pair)
    p = Point("gas", precision, fraction, bsort=bsort, skin=skin)

    def energy(st):
        x, v = half_step_mean_velocity(st)
        ke = 0.5 * float(np.sum(st.sim.masses() * np.sum(v * v, axis=1)))
        walls = [(q, n, np.full(st.sim.n, kn_wall)) for q, n in planes]
        return ke + pair_energy(x, st.sim.radii(), lambda i, j: np.full(len(i), kn_pair), walls)

    def once():
        st = Stepper(build(scene, args, precision, fraction, bsort, skin, GAS_R))
        total = int(round(duration / st.sim.dt))
        e0 = energy(st)
        drift = []
        for k in range(1, samples + 1):
            st.step(k * total // samples - st.sim.steps)
            drift.append(energy(st) / e0 - 1.0)
        builds = int(st.sim.status.numpy()[6])
        return st, max(abs(d) for d in drift), {"drift": drift, "list_builds": builds,
                                                 "simulated_s": st.sim.time}

    p = measure(once, p)
    p.steps_per_contact = t_c / p.dt if p.status == "ok" else float("nan")
    return p


# ---------------------------------------------------------------------- 5. bed
BED_SIDE = 8  # 8^3 = 512 spheres


def wall_kn(contact, kappa, r):
    """Sphere-plane normal stiffness [N/m]: NORMK k r, or |NORMK| for NORMK < 0."""
    return np.full_like(r, abs(contact.normk)) if contact.normk < 0 else contact.normk * kappa * r


def wall_springs(sim) -> np.ndarray:
    """The sphere-plane tangential springs xi [m], (sphere, plane, 3) (Simulation.plane_history)."""
    h = sim.plane_history()
    if h.dtype.names:  # a history struct: the tangential spring is ``xi``
        h = h["xi"]
    return np.asarray(h, dtype=np.float64).reshape(sim.n, sim.n_planes, 3)


def run_bed(args, precision, fraction, bsort, skin, settle) -> Point:
    x0, rad, box = lattice(BED_SIDE)
    scene = bed_scene(x0, rad, box)
    contact = scene.contact
    kappa = scene.sphere_arrays()["kappa"]
    kn = wall_kn(contact, kappa, rad)
    kt = contact.sheark * kn
    m = scene.sphere_arrays()["mass"]
    weight = G * float(np.sum(m))
    r_med = float(np.median(rad))
    m_med = 4.0 / 3.0 * math.pi * r_med**3 * 2500.0
    t_c = math.pi * math.sqrt(0.5 * m_med / float(np.median(kn)))  # two median spheres
    p = Point("bed", precision, fraction, bsort=bsort, skin=skin)

    def once():
        st = Stepper(build(scene, args, precision, fraction, bsort, skin, r_med))
        sim = st.sim
        st.step(int(round(settle / sim.dt)))
        x = sim.positions().astype(np.float64)
        d = rad - x[:, 2]  # floor is plane 0 (z = 0, normal +z)
        floor = float(np.sum(kn[d > 0] * d[d > 0]))
        xi = wall_springs(sim)
        side = float(np.sum(-kt[:, None] * xi[:, 1:, 2]))  # side walls' vertical spring friction
        ke = sim.kinetic_energy()
        err = abs(floor + side - weight) / weight
        # a resting contact's semi-implicit dashpot sees the predicted velocity dt/2 K_n d / m*, so its
        # spring force exceeds the force it applies by the factor 1 + NDAMP omega dt (omega^2 = K_n / m*):
        # the floor-force-weighted mean of NDAMP omega dt, a model of the expected error
        on = d > 0
        bias = contact.ndamp * sim.dt * float(np.sum(np.sqrt(kn[on] / m[on]) * kn[on] * d[on])) / max(floor, 1e-300)
        return st, err, {"floor_over_W": floor / weight, "side_friction_over_W": side / weight,
                         "floor_only_error": abs(floor - weight) / weight, "kinetic_energy_J": ke,
                         "list_builds": int(sim.status.numpy()[6]),
                         "max_floor_overlap_over_r": float(np.max(d / rad)), "dashpot_bias_model": bias}

    p = measure(once, p)
    p.steps_per_contact = t_c / p.dt if p.status == "ok" else float("nan")
    return p


# ------------------------------------------------------------------- warm-up
def warm_up(args, precisions) -> None:
    """Build and step every case once per precision: compiles / loads all kernels."""
    scenes = [impact_scene(0.3)[0], drop_scene()[0], chung_ooi_scene()[0], gas_scene()[0],
              bed_scene(*lattice(BED_SIDE)), capillary_scene()]
    for precision in precisions:
        for scene in scenes:
            sim = scene.build(device=args.device, precision=precision, dt_safety=0.1)
            Stepper(sim).step(max(3, getattr(sim, "graph_steps", 0) + 1))
            sim.positions()


# ------------------------------------------------------------------- output
def is_variant(q: Point) -> bool:
    """A point off the default neighbour settings (bsort None, skin 0.2 median radii)."""
    return q.bsort is not None or q.skin != DEFAULT_SKIN


CASES = {
    "impact": "Two-sphere head-on restitution, clamped spring-dashpot; reference: ODE restitution "
              "(helpers.spring_dashpot_impact); error |e - e_ref| / e_ref.",
    "drop": "Paper Fig. 2 drop onto a fixed sphere, NDAMP 0.3; reference: third apex of the 1-D ODE "
            "(helpers.drop_apexes); error |h3 - h3_ref| / h3_ref.",
    "chung_ooi": "Chung & Ooi test 6, w0 = 300 rad/s on a plane; reference: gross-sliding impulse theory "
                 "w' = w0 - 5 FRIC (1 + e) vn / (2 r); error |w - w'| / w'.",
    "gas": "Elastic gas (512 spheres, six planes, NDAMP 0, FRIC 0), fixed simulated time of 5 s "
           "(quick: 1.25 s); error max |E / E0 - 1| over 10 samples.",
    "bed": "Settled bed (512 spheres, FRIC 0.5, five planes); reference: weight; error "
           "|floor spring force + side-wall vertical spring friction - W| / W.",
    "capillary": "A wet sphere (r = 1 mm, GAMMA 0.072 N/m, CAPVOL 0.05, CAPANG 0.2) leaves a fixed one at "
                 "0.2 m/s from touching; reference: exit speed from energy, v^2 = v0^2 - 2 W / m with W the "
                 "integral of the bridge force to s_crit (scipy quad); error |v - v_ref| / v_ref. "
                 "'steps per contact' is steps per s_crit / v_ref.",
}


def fmt_err(p: Point) -> str:
    if p.status != "ok":
        return p.status
    return f"{p.error:.3e}"


BUSY_LOAD = 1.3  # 1-min load average above which a timing is marked (the benchmark itself is ~1)


def busy(q: Point) -> str:
    return " *" if q.extra.get("loadavg_1min", 0.0) > BUSY_LOAD else ""


def table(points: list[Point], case: str) -> str:
    rows = [q for q in points if q.case == case]
    phased = any("mean_signed_error" in q.extra for q in rows)
    head = "| precision | dt fraction | bsort | skin [r_med] | case | steps | steps/contact | wall s | error |"
    if phased:
        head += " mean signed error over phases |"
    lines = [head, "|" + "---|" * (head.count("|") - 1)]
    for q in rows:
        line = (f"| {q.precision} | {q.dt_fraction:g} | {q.bsort if q.bsort is not None else 'None'} | {q.skin:g} | "
                f"{q.variant or '-'} | {q.steps} | {q.steps_per_contact:.1f} | {q.wall_s:.4g}{busy(q)} | "
                f"{fmt_err(q)} |")
        if phased:
            mean = q.extra.get("mean_signed_error")
            line += f" {mean:+.2e} |" if mean is not None else " - |"
        lines.append(line)
    return "\n".join(lines)


def library_dt_safety() -> float:
    """The library's default ``dt_safety`` (from ``Scene.build``'s signature)."""
    return float(inspect.signature(wdem.Scene.build).parameters["dt_safety"].default)


def test_equivalents(points: list[Point], case: str) -> str:
    """The dt fraction equivalent to the test's steps per contact (same t_c / dt)."""
    spc = TEST_STEPS_PER_CONTACT.get(case)
    rows = [q for q in points if q.case == case and q.status == "ok"]
    if spc is None or not rows:
        return ""
    q = rows[0]
    return (f" The test's {spc} steps per contact duration is f = {q.dt_fraction * q.steps_per_contact / spc:.3g}; "
            f"the default dt_safety {library_dt_safety():g} gives "
            f"{q.steps_per_contact * q.dt_fraction / library_dt_safety():.1f} steps per contact.")


def summary(points: list[Point]) -> str:
    """Largest dt fraction (default neighbour settings) at which the error is below 1% and 0.1%."""
    f_def = library_dt_safety()
    lines = ["| case | variant | precision | largest f with error < 1% | largest f with error < 0.1% "
             f"| error at the default f = {f_def:g} |", "|---|---|---|---|---|---|"]
    keys = []
    for q in points:
        k = (q.case, q.variant, q.precision)
        if k not in keys:
            keys.append(k)
    for case, variant, prec in keys:
        sweep = sorted([q for q in points if (q.case, q.variant, q.precision) == (case, variant, prec)
                        and not is_variant(q)], key=lambda q: -q.dt_fraction)

        def largest(tol):
            # the largest f from which every smaller f in the sweep also meets tol
            best = None
            for q in reversed(sweep):
                if q.status == "ok" and q.error < tol:
                    best = q.dt_fraction
                else:
                    break
            return f"{best:g}" if best is not None else "none"

        at = [q for q in sweep if q.dt_fraction == f_def]
        lines.append(f"| {case} | {variant or '-'} | {prec} | {largest(1e-2)} | {largest(1e-3)} | "
                     f"{fmt_err(at[0]) if at else '-'} |")
    return "\n".join(lines)


NOTES_MARK = "## What this says"


def write_markdown(path: str, points: list[Point], meta: dict) -> str:
    kept = ""
    if os.path.exists(path):
        old = open(path).read()
        if NOTES_MARK in old:
            kept = old[old.index(NOTES_MARK):]
    parts = [
        "# Error against wall time (`benchmarks/speed_vs_error.py`)",
        "",
        f"Generated {meta['date']} by `{meta['command']}` on {meta['device_name']} "
        f"({meta['cpu']}, {meta['cpu_count']} logical CPUs), warp {meta['warp']}, git {meta['git']}; "
        f"grid `{meta['grid']}`, total {meta['total_s']:.0f} s. Wall time: the stepping only (see the script's "
        "docstring for the references, units and what each case runs). Errors are relative. "
        "`steps` includes the untimed measurement steps; `dt fraction` = dt / sim.dt_critical; "
        f"`steps/contact` = t_c / dt; a wall time marked * ran while the 1-min load average was above "
        f"{BUSY_LOAD} (another process shared the CPU: timing less reliable).",
        "",
        "![error vs wall time](" + os.path.basename(path).replace(".md", ".png") + ")",
        "",
    ]
    for case, doc in CASES.items():
        if any(q.case == case for q in points):
            parts += [f"## {case}", "", doc + test_equivalents(points, case), "", table(points, case), ""]
    parts += ["## Summary (dt sweep at the default neighbour settings)", "", summary(points), ""]
    text = "\n".join(parts)
    with open(path, "w") as fh:
        fh.write(text + ("\n" + kept if kept else ""))
    return text


def plot(path: str, points: list[Point]) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    cases = [c for c in CASES if any(q.case == c for q in points)]
    fig, axes = plt.subplots(2, 3, figsize=(15, 9))
    axes = axes.ravel()
    colors = {"float32": "tab:blue", "float64": "tab:orange"}
    marks = {"float32": dict(marker="o"), "float64": dict(marker="s", mfc="none")}
    styles = ["-", "--"]
    for ax, case in zip(axes, cases):
        rows = [q for q in points if q.case == case and q.status == "ok" and q.error > 0]
        variants = sorted({q.variant for q in rows})
        for prec in colors:
            for vi, var in enumerate(variants):
                sweep = sorted([q for q in rows if q.precision == prec and q.variant == var and not is_variant(q)],
                               key=lambda q: q.wall_s)
                if not sweep:
                    continue
                label = prec + (f", {var}" if len(variants) > 1 else "")
                ax.plot([q.wall_s for q in sweep], [q.error for q in sweep], styles[vi % 2], color=colors[prec],
                        label=label, alpha=0.85, **marks[prec])
                if prec == "float64":
                    for q in sweep:
                        ax.annotate(f"{q.dt_fraction:g}", (q.wall_s, q.error), fontsize=7, xytext=(3, 3),
                                    textcoords="offset points")
                others = [q for q in rows if q.precision == prec and q.variant == var and is_variant(q)]
                if others:
                    ax.plot([q.wall_s for q in others], [q.error for q in others], "x", color=colors[prec],
                            label=f"{prec}, bsort/skin variants", ms=6)
        ax.axhline(1e-2, color="grey", lw=0.8, ls=":")
        ax.set_xscale("log")
        ax.set_yscale("log")
        ax.set_title(case)
        ax.set_xlabel("wall time of the stepping [s]")
        ax.set_ylabel("relative error")
        ax.grid(True, which="both", alpha=0.25)
        ax.legend(fontsize=7)
    # last panel: convergence with dt (default neighbour settings)
    ax = axes[len(cases)]
    series = 0
    for case in cases:
        rows = [q for q in points if q.case == case and q.status == "ok" and q.error > 0 and not is_variant(q)]
        for var in sorted({q.variant for q in rows}):
            for prec in ("float64", "float32"):
                sweep = sorted([q for q in rows if q.precision == prec and q.variant == var],
                               key=lambda q: q.dt_fraction)
                if sweep:
                    ax.plot([q.dt_fraction for q in sweep], [q.error for q in sweep],
                            "-" if prec == "float64" else ":", ms=4, color=f"C{series}",
                            label=f"{case} {var}".strip() if prec == "float64" else None,
                            **({"marker": "s", "mfc": "none"} if prec == "float64" else {"marker": "o"}))
            series += 1
    fracs = sorted({q.dt_fraction for q in points})
    f = np.array([fracs[0], fracs[-1]])
    ax.plot(f, 0.3 * f, "k-", lw=0.6, label="0.3 f (slope 1)")
    ax.plot(f, 1.0 * f**2, "k--", lw=0.6, label="f^2 (slope 2)")
    ax.axhline(1e-2, color="grey", lw=0.8, ls=":")
    ax.set_xscale("log")
    ax.set_yscale("log")
    ax.set_title("error vs dt fraction (solid: float64, dotted: float32)")
    ax.set_xticks(fracs)
    ax.set_xticklabels([f"{v:g}" for v in fracs], fontsize=7)
    ax.minorticks_off()
    ax.set_xlabel("dt / dt_critical")
    ax.set_ylabel("relative error")
    ax.grid(True, which="both", alpha=0.25)
    ax.legend(fontsize=6)
    for extra_ax in axes[len(cases) + 1:]:
        extra_ax.axis("off")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


# ---------------------------------------------------------------------- main
def git_rev() -> str:
    """Commit of the checkout this script sits in, with ``+dirty`` when its src/ has changes."""
    try:
        def git(*a):
            return subprocess.run(["git", *a], cwd=ROOT, capture_output=True, text=True, check=True).stdout.strip()

        return git("rev-parse", "--short", "HEAD") + ("+dirty" if git("status", "--porcelain", "--", "src") else "")
    except (OSError, subprocess.CalledProcessError):
        return "unknown"


def main(argv=None) -> list[Point]:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--device", default="cpu", help="Warp device: cpu or cuda:0")
    ap.add_argument("--quick", action="store_true", help="reduced grid (< 3 min on a 2-core CPU)")
    ap.add_argument("--out", default=None, help="output prefix (default benchmarks/speed_vs_error, "
                                                "or out/speed_vs_error_quick with --quick)")
    ap.add_argument("--cases", default=",".join(CASES), help="comma-separated subset of " + ",".join(CASES))
    args = ap.parse_args(argv)
    grid_name = "quick" if args.quick else "full"
    grid = GRIDS[grid_name]
    prefix = args.out or (os.path.join(ROOT, "out", "speed_vs_error_quick") if args.quick
                          else os.path.join(HERE, "speed_vs_error"))
    os.makedirs(os.path.dirname(os.path.abspath(prefix)), exist_ok=True)
    cases = [c.strip() for c in args.cases.split(",") if c.strip()]
    unknown = set(cases) - set(CASES)
    if unknown:
        ap.error(f"unknown cases {sorted(unknown)}")

    wp.config.quiet = True
    wp.init()
    t_start = time.perf_counter()
    warm_up(args, grid["precisions"])

    fr, precs = grid["fractions"], grid["precisions"]
    lists = [(b, s) for b in grid["bsorts"] for s in grid["skins"] if not (b is None and s == DEFAULT_SKIN)]
    jobs = []
    fine = grid["fine_fractions"]
    for prec in precs:
        for f in sorted(set(fr) | {x for c in cases for x in fine.get(c, [])}, reverse=True):
            def wanted(case, f=f):
                return case in cases and (f in fr or f in fine.get(case, []))

            if wanted("impact"):
                for z in (0.3, 0.9):
                    jobs.append(lambda prec=prec, f=f, z=z: run_impact(args, prec, f, z, grid["phases"]))
            if wanted("drop"):
                jobs.append(lambda prec=prec, f=f: run_drop(args, prec, f, grid["phases"]))
            if wanted("chung_ooi"):
                jobs.append(lambda prec=prec, f=f: run_chung_ooi(args, prec, f, grid["phases"]))
            if wanted("gas"):
                jobs.append(lambda prec=prec, f=f: run_gas(args, prec, f, None, DEFAULT_SKIN, grid["gas_duration"]))
            if wanted("bed"):
                jobs.append(lambda prec=prec, f=f: run_bed(args, prec, f, None, DEFAULT_SKIN, grid["bed_settle"]))
            if wanted("capillary"):
                jobs.append(lambda prec=prec, f=f: run_capillary(args, prec, f))
        for f in grid["list_fractions"]:
            for b, s in lists:
                if "gas" in cases:
                    jobs.append(lambda prec=prec, f=f, b=b, s=s: run_gas(args, prec, f, b, s, grid["gas_duration"]))
                if "bed" in cases:
                    jobs.append(lambda prec=prec, f=f, b=b, s=s: run_bed(args, prec, f, b, s, grid["bed_settle"]))
    points = []
    for k, job in enumerate(jobs):
        q = job()
        points.append(q)
        print(f"[{k + 1}/{len(jobs)} {time.perf_counter() - t_start:6.0f} s] {q.case:9s} {q.variant:10s} "
              f"{q.precision} f={q.dt_fraction:<6g} bsort={q.bsort} skin={q.skin:g} steps={q.steps} "
              f"wall={q.wall_s:.4g} s error={fmt_err(q)} load={q.extra.get('loadavg_1min', float('nan')):.2f}",
              file=sys.stderr, flush=True)
    points.sort(key=lambda q: (list(CASES).index(q.case), q.variant, q.precision, is_variant(q),
                               -q.dt_fraction if is_variant(q) else 0.0, q.bsort or 0, q.skin, -q.dt_fraction))

    dev = wp.get_device(args.device)
    meta = {
        "date": datetime.datetime.now().isoformat(timespec="seconds"),
        "wdem_path": os.path.dirname(wdem.__file__),
        "command": " ".join(["python benchmarks/speed_vs_error.py", *(argv if argv is not None else sys.argv[1:])]),
        "device": str(dev),
        "device_name": dev.name,
        "cpu": platform.processor() or platform.machine(),
        "cpu_count": os.cpu_count(),
        "warp": wp.config.version,
        "numpy": np.__version__,
        "python": platform.python_version(),
        "git": git_rev(),
        "grid": grid_name,
        "grid_values": grid,
        "total_s": time.perf_counter() - t_start,
    }
    text = write_markdown(prefix + ".md", points, meta)
    plot(prefix + ".png", points)
    with open(prefix + ".json", "w") as fh:
        json.dump({"meta": meta, "points": [asdict(q) for q in points]}, fh, indent=1, default=str)
    print(text)
    print(f"\nwrote {prefix}.md, .png, .json", file=sys.stderr)
    return points


if __name__ == "__main__":
    main()
