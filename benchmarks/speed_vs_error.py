"""Error against wall time for the verification cases (dt, precision, list rebuilds, skin).

    python benchmarks/speed_vs_error.py                  # full grid (~15 min on a 2-core CPU)
    python benchmarks/speed_vs_error.py --quick          # reduced grid (< 3 min); writes out/
    python benchmarks/speed_vs_error.py --device cuda:0 --out out/speed_vs_error_cuda
    python benchmarks/speed_vs_error.py --cases bond_parallel bond_elastic --out benchmarks/speed_vs_error_bonds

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
   forces and the weight W = g sum m. The vertical force the walls carry is the force the step
   applies, from ``sim.contacts()`` (the step's own contact functions): error ``|F_walls,z - W| / W``.
   (Until the resolved contact scheme it was read from the springs, floor ``sum K_n (r - z)`` plus
   the side walls' vertical friction ``sum -K_t xi_z``; that number is in the JSON as
   ``springs_error``: the resolved scheme's tangential dashpot stretches a resting spring by about
   TDAMP omega_t dt over the force it carries, so the springs overstate the side walls' share.) The side walls carry a history-dependent few percent of the
   weight by friction (Janssen), so the floor alone is no reference; both parts are in the
   JSON, with ``dashpot_bias_model`` (see ``run_bed``).

6. ``capillary`` - a liquid bridge (tests/test_capillary.py): a wet sphere (r = 1 mm, E = 5 MPa,
   rho = 2500, GAMMA 0.072 N/m, CAPVOL 0.05, CAPANG 0.2 rad) leaves a fixed one from touching at
   0.2 m/s, no gravity, no damping. Reference: energy, v_exit^2 = v0^2 - 2 W / m, W the integral
   of the bridge force from 0 to s_crit (helpers ``capillary_force``, scipy quad). Error
   ``|v - v_ref| / v_ref``. The bridge switches off within the step that crosses s_crit, so the
   error is first order in dt.
7. ``bond_parallel`` - a ParallelBond (BDFORM 1) oscillator (the pair of tests/test_bonds.py
   ``test_parallel_bond_stiffness_each_mode``, both spheres free): r = 10 mm, rho = 1000, PBN = 2e9,
   PBS = 7e8 N/m^3, SFA 1 (bond radius R = r), ALPHA 0, no gravity, FRIC 0.3 (a rotational
   scene, so ``dt_critical`` is the bond's block-Gershgorin bound with the rotation rows; here
   omega_n dt_critical = 0.51). Started from the stress-free bonded state with opposite
   velocities along the bond (``stretch``, extension amplitude 0.01 r) or opposite spins about
   it (``twist``, 1e-3 rad). Reference: the period of the mode, T = 2 pi sqrt(m* / k) with
   k = PBN A [N/m], A = pi R^2, m* = m / 2 (stretch) or k = PBS J [N m/rad], J = pi R^4 / 2,
   m* = I / 2, I = 0.4 m r^2 (twist) - the stiffnesses test_parallel_bond_stiffness_each_mode
   checks. T_meas = (t_2 - t_1) / K from the zero crossings near T and K = 20 (quick: 10) periods
   later (cubic interpolation between samples 1/50 period apart) of the bond extension (from the
   positions) or the bond's twisting moment. Error ``|T_meas - T| / T``; the JSON also has the
   central-difference prediction T_h / T - 1 = (omega dt / 2) / asin(omega dt / 2) - 1 (second order).
8. ``bond_elastic`` - longitudinal wave speed of a free bar (tests/test_bonds.py
   ``test_longitudinal_wave_speed``, coarser): 4 x 4 x 24 spheres (quick: 3 x 3 x 16) on a simple
   cubic lattice, r = 10 mm, spacing d = 2 r, ElasticBond (BDFORM 2) with BONDR 1.5 d, E = 1e8 Pa,
   nu = 0.25, rho = 2500, ALPHA 0, no gravity, started in its first longitudinal mode
   v_z = v0 cos(pi zeta / L), L = nz d, v0 = 1e-3 c. Reference: the bar velocity
   c_ref = sqrt(E / rho_bulk) [m/s], rho_bulk = sum m / sum V (the represented volumes; rho pi / 6
   here); c = K L / (t_2 - t_1) from zero crossings of the end face's mean displacement near L / c
   and K = 2 (quick: 1) half periods later. Error ``|c - c_ref| / c_ref`` (rows ``vs c_ref``); it
   includes the model's spatial error, chiefly the slightly stiff free surface of a thin section
   (bonds/elastic.py: a 6 x 6 bar is 2.3% fast), which no dt removes; the rows ``vs f64 at f_min``
   are derived from the same runs, ``|c - c_64(f_min)| / c_64(f_min)`` against the float64 run at the
   finest fraction: the part that depends on dt and on the precision.
   Rayleigh-Love lateral inertia, -nu^2 pi^2 (r_g / 2L)^2 (-7e-4 here), is neglected (in the JSON).
   Units: with r = 1 mm (SI) float32 fails at the first step (see ``EB_R``), hence 10 mm.

Grids: dt fractions 0.8 ... 0.0125 (full; impact, drop and chung_ooi also 0.00625) / 0.4 ...
0.05 (quick), float32 and float64, at the default neighbour settings (bsort None, skin 0.2
median radius); for ``gas`` and ``bed`` also bsort in {None, 10, 50} x skin in {0.05, 0.2, 0.5}
median radii (safe=True) at f = 0.2 and 0.05 (quick: {None, 50} x {0.05, 0.5} at f = 0.2).
``--cases`` takes names separated by spaces or commas.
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
        "bond_periods": 20,  # bond_parallel: periods between the two measured zero crossings
        "bond_bar": (4, 24),  # bond_elastic: nx (section nx x nx) and nz spheres
        "bond_half_periods": 2,  # bond_elastic: half periods L / c between the two crossings
    },
    # the two contact schemes side by side, float64 convergence (float32 rounding spoils the
    # single impacts below f ~ 0.0125), default neighbour settings only
    "schemes": {
        "fractions": [0.4, 0.2, 0.1, 0.05, 0.025],
        "precisions": ["float64"],
        "list_fractions": [],
        "bsorts": [None],
        "skins": [0.2],
        "gas_duration": 1.25,
        "bed_settle": 0.6,
        "phases": 4,
        "fine_fractions": {"impact": [0.0125], "chung_ooi": [0.0125]},
        "bond_periods": 10,
        "bond_bar": (3, 16),
        "bond_half_periods": 1,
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
        "bond_periods": 10,
        "bond_bar": (3, 16),
        "bond_half_periods": 1,
    },
}
# the contact schemes compared (ContactLaw.scheme): every case runs with each, the bonded cases (no
# contacts form: the scheme cannot change them) with the default only
SCHEMES = ("resolved", "plain")
NO_CONTACT_CASES = ("bond_parallel", "bond_elastic")
SCHEME = "resolved"  # the scheme of the case being built (set by each job)


def contact_model(**kw):
    """``wdem.ContactModel(**kw)`` with the contact scheme of the job being run."""
    return wdem.ContactModel(scheme=SCHEME, **kw)


def with_scheme(scene):
    """``scene`` with its contact law switched to the job's scheme (scenes built elsewhere)."""
    import dataclasses

    scene.contact = dataclasses.replace(scene.contact, scheme=SCHEME)
    return scene


# the tests' resolution of the single contacts [steps per contact duration]
TEST_STEPS_PER_CONTACT = {"impact": 400, "drop": 100, "chung_ooi": 400}
DEFAULT_SKIN = 0.2  # the library's default skin [median radii]


# ---------------------------------------------------------------------------- timing
class Stepper:
    """Steps a simulation and accumulates the wall time of the stepping alone."""

    def __init__(self, sim):
        self.sim = sim
        self.wall = 0.0
        sim.capture_graph()  # capture the step graph outside the timer (it launches nothing)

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
    contact = contact_model(ndamp=ndamp, clamp_normal=True)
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
    contact = contact_model(ndamp=DROP_NDAMP)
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
    contact = contact_model(ndamp=0.0, tdamp=0.0, fric=CO_MU)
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
    contact = contact_model(ndamp=0.0, fric=0.0, cap=1, gamma=CAP_GAMMA, capvol=CAP_VOL, capang=CAP_ANG)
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
    contact = contact_model(ndamp=0.0, fric=0.0)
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
        builds = st.sim.stats().list_builds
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
    scene = with_scheme(bed_scene(x0, rad, box))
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
        # the vertical force the walls apply (sim.contacts(): the step's own contact functions, dashpots
        # and the Coulomb cap included); the springs above are that force only where the tangential
        # dashpot sees no rate (the resolved scheme's predicted rate stretches a resting spring by
        # ~TDAMP omega_t dt over the force it carries)
        net = sim.contacts()
        walls = net.j < 0
        applied = float(np.sum(net.force[walls, 2]))
        err = abs(applied - weight) / weight
        # a resting contact's semi-implicit dashpot sees the predicted velocity dt/2 K_n d / m*, so its
        # spring force exceeds the force it applies by the factor 1 + NDAMP omega dt (omega^2 = K_n / m*):
        # the floor-force-weighted mean of NDAMP omega dt, a model of the expected error
        on = d > 0
        bias = contact.ndamp * sim.dt * float(np.sum(np.sqrt(kn[on] / m[on]) * kn[on] * d[on])) / max(floor, 1e-300)
        return st, err, {"floor_over_W": floor / weight, "side_friction_over_W": side / weight,
                         "springs_error": abs(floor + side - weight) / weight,
                         "applied_floor_over_W": float(np.sum(net.force[net.j == -1, 2])) / weight,
                         "floor_only_error": abs(floor - weight) / weight, "kinetic_energy_J": ke,
                         "list_builds": sim.stats().list_builds,
                         "max_floor_overlap_over_r": float(np.max(d / rad)), "dashpot_bias_model": bias}

    p = measure(once, p)
    p.steps_per_contact = t_c / p.dt if p.status == "ok" else float("nan")
    return p


# ------------------------------------------------------------ 7./8. bonds
def crossing_time(st, observe, t_lo, t_hi, h_steps) -> float:
    """Time [s] at which ``observe()`` (a scalar of the current state) changes sign within
    (t_lo, t_hi): one timed chunk to just before ``t_lo``, then a sample every ``h_steps`` steps;
    the root of the cubic through the two samples on each side of the sign change (the samples of
    a leapfrog-integrated linear oscillation lie on a sinusoid, whose zero has no curvature)."""
    sim = st.sim
    st.step(int(math.floor(t_lo / sim.dt)) - h_steps - sim.steps)
    ts, us = [sim.time], [observe()]
    while True:
        if sim.time > t_hi + 2 * h_steps * sim.dt:
            raise RuntimeError(f"no sign change of the observable in ({t_lo:.4g}, {t_hi:.4g}) s")
        st.step(h_steps)
        ts.append(sim.time)
        us.append(observe())
        if len(us) >= 3 and np.sign(us[-2]) != np.sign(us[-3]) and us[-3] != 0.0:
            break  # the sign changed between the samples [-3] and [-2]; [-1] is the one after
    t, u = np.array(ts[-4:]), np.array(us[-4:])
    if len(t) < 4:  # (only when the window starts at the crossing) linear
        t, u = t[-3:-1], u[-3:-1]
        return float(t[0] - u[0] * (t[1] - t[0]) / (u[1] - u[0]))
    h = h_steps * sim.dt
    x = (t - t[1]) / h  # samples at -1, 0, 1, 2; the root lies in [0, 1]
    roots = np.roots(np.polyfit(x, u, 3))
    real = [float(z.real) for z in roots if abs(z.imag) < 1e-9 and -1e-9 <= z.real <= 1.0 + 1e-9]
    if len(real) != 1:  # fall back to linear interpolation between the bracketing samples
        return float(t[1] - u[1] * h / (u[2] - u[1]))
    return float(t[1] + real[0] * h)


def leapfrog_period_error(omega_dt: float) -> float:
    """T_h / T - 1 of the central-difference (leapfrog) scheme on a linear oscillator:
    sin(omega_h dt / 2) = omega dt / 2 (the textbook dispersion relation) [-]."""
    return (0.5 * omega_dt) / math.asin(0.5 * omega_dt) - 1.0


# 7. bond_parallel: the tests' two-sphere ParallelBond (tests/test_bonds.py), both spheres free
PB_R, PB_PBN, PB_PBS = 0.01, 2.0e9, 7.0e8  # [m], [N/m^3], [N/m^3]
PB_MAT = wdem.Material(density=1000.0, youngs_modulus=1.0e7, poisson_ratio=0.3)
PB_FRIC = 0.3  # a rotational scene: all four bond modes (and their rotation rows in dt_critical)
PB_STRETCH, PB_TWIST = 0.01 * PB_R, 1.0e-3  # amplitudes: bond extension [m], relative twist [rad]


def bond_parallel_scene(mode="stretch"):
    """Two spheres (r = 10 mm, rho = 1000) on the x axis, touching and bonded by a ParallelBond
    (SFA 1, ALPHA 0, unbreakable), started from the stress-free state with opposite velocities
    (``stretch``) or spins about the bond axis (``twist``). Returns the scene, the mode's
    stiffness k [N/m or N m/rad], the reduced mass or moment of inertia m* [kg or kg m^2] and
    the initial speed or spin given to each sphere."""
    scene = wdem.Scene(gravity=(0.0, 0.0, 0.0), contact=contact_model(ndamp=0.0, fric=PB_FRIC))
    r = PB_R
    m = 4.0 / 3.0 * math.pi * r**3 * PB_MAT.density
    inertia = 0.4 * m * r**2
    area, polar = math.pi * r**2, math.pi * r**4 / 2.0  # bond radius R = SFA r = r
    if mode == "stretch":
        k, m_red = PB_PBN * area, m / 2.0
        a0 = 0.5 * PB_STRETCH * math.sqrt(k / m_red)  # u(t) = 2 a0 / omega sin(omega t)
        vel, spin = [[-a0, 0, 0], [a0, 0, 0]], None
    else:
        k, m_red = PB_PBS * polar, inertia / 2.0
        a0 = 0.5 * PB_TWIST * math.sqrt(k / m_red)
        vel, spin = None, [[-a0, 0, 0], [a0, 0, 0]]
    ids = scene.add_spheres([[-r, 0, 0], [r, 0, 0]], r, material=PB_MAT, velocities=vel, angular_velocities=spin)
    scene.add_bonds(ids, wdem.ParallelBond(PB_PBN, PB_PBS, 0.0, 0.0, 1.0, 0.0, 1e-4))
    return scene, k, m_red, a0


def run_bond_parallel(args, precision, fraction, mode, periods) -> Point:
    scene, k, m_red, _ = bond_parallel_scene(mode)
    omega = math.sqrt(k / m_red)
    period = 2.0 * math.pi / omega
    p = Point("bond_parallel", precision, fraction, variant=mode)

    def once():
        st = Stepper(build(scene, args, precision, fraction))
        sim = st.sim
        if mode == "stretch":  # the bond extension from the positions [m]
            def observe():
                x = sim.positions().astype(np.float64)
                return float(np.linalg.norm(x[1] - x[0]) - 2 * PB_R)
        else:  # the bond's twisting moment M_t = PBS J theta [N m]
            def observe():
                return float(sim.bonds.bond_forces().twist[0])
        h = max(1, int(round(period / (50 * sim.dt))))
        # sin-like from t = 0: zero crossings at multiples of T / 2; take the one near T and the
        # one ``periods`` periods later
        t1 = crossing_time(st, observe, 0.9 * period, 1.1 * period, h)
        t2 = crossing_time(st, observe, t1 * (periods + 1) - 0.1 * period, t1 * (periods + 1) + 0.1 * period, h)
        t_meas = (t2 - t1) / periods
        signed = t_meas / period - 1.0
        pred = leapfrog_period_error(omega * sim.dt)
        return st, abs(signed), {"period_s": t_meas, "period_ref_s": period, "signed_error": signed,
                                 "omega_dt": omega * sim.dt, "leapfrog_prediction": pred,
                                 "periods": periods, "dt_critical": float(sim.dt_critical)}

    p = measure(once, p)
    p.steps_per_contact = 0.5 * period / p.dt if p.status == "ok" else float("nan")
    return p


# 8. bond_elastic: the longitudinal wave speed of a free bar (tests/test_bonds.py), BDFORM 2
# [m], spacing 2 r (simple cubic). Not 1 mm: there float32 fails at the first step (non-finite state at a
# corner sphere; the 3 x 3 shape tensor of the bond family scales as r^5, its determinant as r^15 and
# leaves float32's normal range below about r = 1.1 mm in SI units; float64 is unaffected)
EB_R = 1.0e-2
EB_MAT = wdem.Material(density=2500.0, youngs_modulus=1.0e8, poisson_ratio=0.25)
EB_STRAIN = 1.0e-3  # amplitude of the axial strain (v0 / c)


def bond_elastic_scene(nx, nz):
    """A free bar of nx x nx x nz spheres (simple cubic, spacing d = 2 r) bonded by an ElasticBond
    (BONDR 1.5 d, ALPHA 0, unbreakable), started in its first longitudinal mode
    v_z = v0 cos(pi zeta / L), zeta from the bottom end face, L = nz d."""
    d = 2.0 * EB_R
    g = np.stack(np.meshgrid(np.arange(nx), np.arange(nx), np.arange(nz), indexing="ij"), -1).reshape(-1, 3)
    x = (g - 0.5 * (np.array([nx, nx, nz]) - 1)) * d  # centred on the origin (float32 resolution)
    length = nz * d
    zeta = x[:, 2] - x[:, 2].min() + 0.5 * d
    c_est = math.sqrt(EB_MAT.youngs_modulus / (EB_MAT.density * math.pi / 6.0))
    vel = np.zeros_like(x)
    vel[:, 2] = EB_STRAIN * c_est * np.cos(math.pi * zeta / length)
    scene = wdem.Scene(gravity=(0.0, 0.0, 0.0), contact=contact_model(ndamp=0.0, fric=0.0))
    ids = scene.add_spheres(x, EB_R, material=EB_MAT, velocities=vel)
    scene.add_bonds(ids, wdem.ElasticBond(1.0, 1.0, 0.0, 0.0, 1.5 * d, 0.0))
    return scene, x, length


def run_bond_elastic(args, precision, fraction, nx, nz, half_periods) -> Point:
    scene, x0, length = bond_elastic_scene(nx, nz)
    end = x0[:, 2] == x0[:, 2].max()
    p = Point("bond_elastic", precision, fraction, variant=f"{nx}x{nx}x{nz}, vs c_ref")
    ref = {}

    def once():
        st = Stepper(build(scene, args, precision, fraction))
        sim = st.sim
        rho_b = float(sim.masses().astype(np.float64).sum() / sim.bonds.volumes().sum())
        c_ref = math.sqrt(EB_MAT.youngs_modulus / rho_b)
        ref.update(c_ref=c_ref)
        t_half = length / c_ref

        def observe():  # mean axial displacement of the top end face [m]
            return float((sim.positions()[end, 2].astype(np.float64) - x0[end, 2]).mean())

        h = max(1, int(round(t_half / (60 * sim.dt))))
        # the end moves as -A sin(pi c t / L): zero crossings at multiples of L / c
        t1 = crossing_time(st, observe, 0.8 * t_half, 1.2 * t_half, h)
        t2 = crossing_time(st, observe, t1 * (half_periods + 1) - 0.1 * t_half,
                           t1 * (half_periods + 1) + 0.1 * t_half, h)
        c = half_periods * length / (t2 - t1)
        signed = c / c_ref - 1.0
        omega_dt = math.pi * c / length * sim.dt  # the measured first mode's omega dt
        # c_h / c - 1 = asin(omega dt / 2) / (omega dt / 2) - 1 for a single mode
        pred = -leapfrog_period_error(omega_dt) / (1.0 + leapfrog_period_error(omega_dt))
        # Rayleigh-Love lateral inertia: c_RL / c = 1 - nu^2 pi^2 (r_g / lambda)^2, lambda = 2 L and
        # r_g^2 = a^2 / 6 for a square section of side a = nx d (an estimate of a neglected effect)
        a = nx * 2.0 * EB_R
        love = (EB_MAT.poisson_ratio * math.pi) ** 2 * (a * a / 6.0) / (2.0 * length) ** 2
        # the end face's largest step v0 dt in units of float32's spacing at its coordinate (round-off)
        v0 = EB_STRAIN * math.sqrt(EB_MAT.youngs_modulus / (EB_MAT.density * math.pi / 6.0))
        ulps = v0 * sim.dt / float(np.spacing(np.float32(np.abs(x0[end, 2]).max())))
        return st, abs(signed), {"c": c, "c_ref": c_ref, "rho_bulk": rho_b, "signed_error": signed,
                                 "half_periods": half_periods, "rayleigh_love_correction": -love,
                                 "v0_dt_over_float32_ulp_at_end": ulps, "omega_dt": omega_dt,
                                 "leapfrog_prediction": pred,
                                 "bonds": sim.bonds.count, "spheres": sim.n, "dt_critical": float(sim.dt_critical)}

    p = measure(once, p)
    if p.status == "ok":
        p.steps_per_contact = (length / ref["c_ref"]) / p.dt
    return p


def add_self_convergence(points: list[Point]) -> list[Point]:
    """bond_elastic: the part of the wave-speed error that depends on dt and precision,
    |c(f) - c_64(f_min)| / c_64(f_min), against the float64 run at the finest fraction f_min of the
    sweep (the same-precision run where there is no float64 one): derived rows of the same runs
    (same wall times)."""
    from dataclasses import replace

    out = []
    rows = [q for q in points if q.case == "bond_elastic" and q.variant.endswith("vs c_ref") and q.status == "ok"]
    for prec in sorted({q.precision for q in rows}):
        sweep = [q for q in rows if q.precision == prec]
        base = [q for q in rows if q.precision == "float64"] or sweep
        finest = min(base, key=lambda q: q.dt_fraction)
        c_min = finest.extra["c"]
        for q in sweep:
            c = q.extra["c"]
            out.append(replace(q, variant=q.variant.replace("vs c_ref", "vs f64 at f_min"),
                               error=abs(c - c_min) / c_min,
                               extra={"c": c, "c_finest": c_min, "f_finest": finest.dt_fraction,
                                      "finest_precision": finest.precision, "signed_error": (c - c_min) / c_min,
                                      "derived_from": "the vs c_ref run",
                                      "loadavg_1min": q.extra.get("loadavg_1min", float("nan"))}))
    return out


# ------------------------------------------------------------------- warm-up
def warm_up(args, precisions) -> None:
    """Build and step every case once per precision: compiles / loads all kernels."""
    scenes = [impact_scene(0.3)[0], drop_scene()[0], chung_ooi_scene()[0], gas_scene()[0],
              with_scheme(bed_scene(*lattice(BED_SIDE))), capillary_scene(), bond_parallel_scene()[0],
              bond_elastic_scene(3, 8)[0]]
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
           "|vertical force the walls apply (sim.contacts()) - W| / W.",
    "capillary": "A wet sphere (r = 1 mm, GAMMA 0.072 N/m, CAPVOL 0.05, CAPANG 0.2) leaves a fixed one at "
                 "0.2 m/s from touching; reference: exit speed from energy, v^2 = v0^2 - 2 W / m with W the "
                 "integral of the bridge force to s_crit (scipy quad); error |v - v_ref| / v_ref. "
                 "'steps per contact' is steps per s_crit / v_ref.",
    "bond_parallel": "Two free spheres (r = 10 mm, rho = 1000) joined by a ParallelBond (PBN 2e9, PBS 7e8 N/m^3, "
                     "SFA 1, ALPHA 0, FRIC 0.3: a rotational scene), started from the stress-free state along the "
                     "bond (stretch, amplitude 0.01 r) or spinning about it (twist, 1e-3 rad); reference: the "
                     "period T = 2 pi sqrt(m* / k), k = PBN A (stretch) or PBS J (twist), A = pi r^2, J = pi r^4 / 2, "
                     "m* = m / 2 or I / 2; error |T_meas - T| / T, T_meas from zero crossings 20 periods apart "
                     "(quick: 10) of the extension (positions) or the twisting moment. 'steps per contact' is "
                     "steps per T / 2.",
    "bond_elastic": "Free bar of nx x nx x nz spheres (simple cubic, r = 10 mm, spacing 2 r; 4 x 4 x 24, quick "
                    "3 x 3 x 16) bonded by an ElasticBond (BONDR 1.5 spacings, E = 1e8 Pa, nu = 0.25, rho = 2500, "
                    "ALPHA 0), started in its first longitudinal mode (strain amplitude 1e-3); reference: the bar "
                    "velocity c_ref = sqrt(E / rho_bulk) (rho_bulk = sum m / sum V = rho pi / 6); c from the end "
                    "face's zero crossings 2 L / c apart (quick: L / c). Rows 'vs c_ref': error |c - c_ref| / c_ref; "
                    "rows 'vs f64 at f_min' (derived from the same runs): |c - c_64(f_min)| / c_64(f_min) against "
                    "the float64 run at the finest f, the part that depends on dt and precision. 'steps per "
                    "contact' is steps per L / c_ref (half a period).",
}


def fmt_err(p: Point) -> str:
    if p.status != "ok":
        return p.status
    return f"{p.error:.3e}"


BUSY_LOAD = 1.3  # 1-min load average above which a timing is marked (the benchmark itself is ~1)


def busy(q: Point) -> str:
    return " *" if q.extra.get("loadavg_1min", 0.0) > BUSY_LOAD else ""


# extra columns of a case's table: (header, key of Point.extra, format)
AUX_COLUMNS = {
    "bond_parallel": [("signed error T_meas / T - 1", "signed_error", "{:+.4e}"),
                      ("central-difference prediction", "leapfrog_prediction", "{:+.4e}")],
    "bond_elastic": [("signed error", "signed_error", "{:+.4e}"), ("c [m/s]", "c", "{:.3f}"),
                     ("c_ref [m/s]", "c_ref", "{:.3f}"),
                     ("central-difference prediction of c(dt) / c(0) - 1", "leapfrog_prediction", "{:+.2e}"),
                     ("end face's v0 dt / float32 ulp", "v0_dt_over_float32_ulp_at_end", "{:.3g}")],
}


def table(points: list[Point], case: str) -> str:
    rows = [q for q in points if q.case == case]
    phased = any("mean_signed_error" in q.extra for q in rows)
    aux = AUX_COLUMNS.get(case, [])
    head = "| precision | dt fraction | bsort | skin [r_med] | case | steps | steps/contact | wall s | error |"
    if phased:
        head += " mean signed error over phases |"
    head += "".join(f" {h} |" for h, _, _ in aux)
    lines = [head, "|" + "---|" * (head.count("|") - 1)]
    for q in rows:
        line = (f"| {q.precision} | {q.dt_fraction:g} | {q.bsort if q.bsort is not None else 'None'} | {q.skin:g} | "
                f"{q.variant or '-'} | {q.steps} | {q.steps_per_contact:.1f} | {q.wall_s:.4g}{busy(q)} | "
                f"{fmt_err(q)} |")
        if phased:
            mean = q.extra.get("mean_signed_error")
            line += f" {mean:+.2e} |" if mean is not None else " - |"
        for _, key, fmt in aux:
            val = q.extra.get(key)
            line += f" {fmt.format(val)} |" if val is not None and q.status == "ok" else " - |"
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
    nrows = (len(cases) + 1 + 2) // 3  # one panel per case and the dt panel, three a row
    fig, axes = plt.subplots(nrows, 3, figsize=(15, 4.5 * nrows), squeeze=False)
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
    ap.add_argument("--grid", choices=list(GRIDS), default=None,
                    help="a named grid (full, quick, schemes: both contact schemes in float64 at f = 0.4 ... 0.025)")
    ap.add_argument("--out", default=None, help="output prefix (default benchmarks/speed_vs_error, "
                                                "or out/speed_vs_error_quick with --quick)")
    ap.add_argument("--cases", nargs="+", default=list(CASES),
                    help="subset of " + ",".join(CASES) + " (separated by spaces or commas)")
    ap.add_argument("--schemes", nargs="+", default=list(SCHEMES), choices=list(SCHEMES),
                    help="contact schemes to compare (ContactModel.scheme; default both)")
    args = ap.parse_args(argv)
    grid_name = args.grid or ("quick" if args.quick else "full")
    grid = GRIDS[grid_name]
    prefix = args.out or (os.path.join(ROOT, "out", "speed_vs_error_quick") if args.quick
                          else os.path.join(HERE, "speed_vs_error"))
    os.makedirs(os.path.dirname(os.path.abspath(prefix)), exist_ok=True)
    cases = [c.strip() for arg in args.cases for c in arg.split(",") if c.strip()]
    unknown = set(cases) - set(CASES)
    if unknown:
        ap.error(f"unknown cases {sorted(unknown)}")

    wp.config.quiet = True
    wp.init()
    t_start = time.perf_counter()
    global SCHEME
    for scheme in args.schemes:
        SCHEME = scheme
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
            if wanted("bond_parallel"):
                for mode in ("stretch", "twist"):
                    jobs.append(lambda prec=prec, f=f, mode=mode: run_bond_parallel(args, prec, f, mode,
                                                                                    grid["bond_periods"]))
            if wanted("bond_elastic"):
                jobs.append(lambda prec=prec, f=f: run_bond_elastic(args, prec, f, *grid["bond_bar"],
                                                                    grid["bond_half_periods"]))
        for f in grid["list_fractions"]:
            for b, s in lists:
                if "gas" in cases:
                    jobs.append(lambda prec=prec, f=f, b=b, s=s: run_gas(args, prec, f, b, s, grid["gas_duration"]))
                if "bed" in cases:
                    jobs.append(lambda prec=prec, f=f, b=b, s=s: run_bed(args, prec, f, b, s, grid["bed_settle"]))
    def run_job(job, scheme):
        global SCHEME
        SCHEME = scheme
        q = job()
        if q.case not in NO_CONTACT_CASES:
            q.variant = f"{q.variant} {scheme}".strip()
        q.extra["scheme"] = scheme
        return q

    def no_contact(job):  # a bonded case's job (its run_ function names it)
        return any(name in job.__code__.co_names for name in ("run_bond_parallel", "run_bond_elastic"))

    jobs = [(job, scheme) for scheme in args.schemes for job in jobs
            if not (no_contact(job) and scheme != args.schemes[0])]
    points = []
    for k, (job, scheme) in enumerate(jobs):
        q = run_job(job, scheme)
        points.append(q)
        print(f"[{k + 1}/{len(jobs)} {time.perf_counter() - t_start:6.0f} s] {q.case:9s} {q.variant:10s} "
              f"{q.precision} f={q.dt_fraction:<6g} bsort={q.bsort} skin={q.skin:g} steps={q.steps} "
              f"wall={q.wall_s:.4g} s error={fmt_err(q)} load={q.extra.get('loadavg_1min', float('nan')):.2f}",
              file=sys.stderr, flush=True)
    points += add_self_convergence(points)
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
