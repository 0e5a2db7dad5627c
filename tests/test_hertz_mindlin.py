"""The Hertz-Mindlin contact law against Chung & Ooi (2011) benchmarks.

Chung, Y. C. & Ooi, J. Y. (2011), "Benchmark tests for verifying discrete element
modelling codes at particle impact level", Granular Matter 13:643-656. All runs are in
float64 on the CPU at the law's DEFAULT step (``dt=None``: 0.2 of the smaller of the
Rayleigh time ``t_R = pi r sqrt(rho/G) / (0.1631 nu + 0.8766)`` of the smallest free sphere
and ``t_c / pi`` of the Hertz contact of the fastest initial sphere against a copy of
itself), except the restitution mapping (``dt_safety=0.01``, where first-order dashpot
errors are small).

The law (as LIGGGHTS ``model hertz tangential history``): ``F_n = 4/3 E* sqrt(R*) d^(3/2)
- D_n v_n``, ``D_n = 2 zeta sqrt(m* S_n)``, ``S_n = 2 E* sqrt(R* d)``,
``zeta = -sqrt(5/6) beta``, ``beta = ln e / sqrt(ln^2 e + pi^2)``; tangential spring with
history ``F_t = -K_t xi - D_t v_t``, ``K_t = 8 G* sqrt(R* d)``, capped at ``FRIC F_n``.
A rigid plane has ``E* = E / (1 - nu^2)``, ``G* = G / (2 - nu)``, ``R* = r``, ``m* = m``.

Parameters: as used by two independent public implementations of these benchmarks (Yade's
``Chung and Ooi (2011)`` benchmark scripts and PySPH's DEM examples), which agree with each
other (the paper's tables themselves were not consulted):

- Test 1 (two identical spheres, head on): R = 0.010 m, each sphere at 10 m/s (approach
  speed 20 m/s); glass E = 48 GPa, nu = 0.20, rho = 2800 kg/m^3; limestone E = 20 GPa,
  nu = 0.25, rho = 2500 kg/m^3.
- Test 2 (sphere on a rigid plane): R = 0.10 m, 0.2 m/s; aluminium alloy E = 70 GPa,
  nu = 0.30, rho = 2699 kg/m^3; magnesium alloy E = 40 GPa, nu = 0.35, rho = 1800 kg/m^3.
  (Not nu = 0.33 / E = 45 GPa: 0.33 is the aluminium alloy of their Tests 4-8.)
- Test 3 (restitution): aluminium oxide E = 380 GPa, nu = 0.23, rho = 4000 kg/m^3,
  R = 2.5 mm, 3.9 m/s onto a rigid plane.
- Test 4 (oblique impact on a rigid plane at a constant resultant speed and varying
  incidence angle, after the experiments of Kharaz, Gorham & Salman 2001, Powder Technol.
  120:281): the same aluminium oxide sphere, R = 2.5 mm (5 mm spheres), 3.9 m/s,
  FRIC = 0.092. (Chung & Ooi's Test 6 is the spinning sphere at constant normal speed;
  see tests/test_chung_ooi.py for the linear law.)

Test 4 here is undamped (e = 1; Chung & Ooi use e = 0.98, which changes the rigid-body
numbers by 1%), so the reference is exactly the law with no dashpots.
"""

import math

import numpy as np
import pytest

import wdem
from helpers import hertz_damped_impact, hertz_elastic_impact, hertz_mindlin_oblique_impact

GLASS = dict(density=2800.0, youngs_modulus=4.8e10, poisson_ratio=0.20)
LIMESTONE = dict(density=2500.0, youngs_modulus=2.0e10, poisson_ratio=0.25)
AL_ALLOY = dict(density=2699.0, youngs_modulus=7.0e10, poisson_ratio=0.30)
MG_ALLOY = dict(density=1800.0, youngs_modulus=4.0e10, poisson_ratio=0.35)
AL_OXIDE = dict(density=4000.0, youngs_modulus=3.8e11, poisson_ratio=0.23)


def rayleigh_time(r, mat):
    g = mat["youngs_modulus"] / (2.0 * (1.0 + mat["poisson_ratio"]))
    return math.pi * r * math.sqrt(mat["density"] / g) / (0.1631 * mat["poisson_ratio"] + 0.8766)


def default_step(r, mat, v):
    """0.2 x min(t_R, t_c / pi), t_c of a sphere at speed v against a copy of itself moving
    at -v (which is also t_c of the sphere on a rigid plane at v)."""
    nu = mat["poisson_ratio"]
    t_c, _ = hertz_elastic_impact(mat["youngs_modulus"] / (2.0 * (1.0 - nu * nu)), r / 2.0, mass(r, mat) / 2.0,
                                  2.0 * v)
    return 0.2 * min(rayleigh_time(r, mat), t_c / math.pi)


def mass(r, mat):
    return 4.0 / 3.0 * math.pi * r**3 * mat["density"]


def wall_moduli(mat):
    """(E*, G*) of a sphere against a rigid plane."""
    e, nu = mat["youngs_modulus"], mat["poisson_ratio"]
    return e / (1.0 - nu * nu), e / (2.0 * (1.0 + nu)) / (2.0 - nu)


def record_overlaps(sim, overlap, max_steps):
    """Step one step at a time; return the overlaps at steps 0, 1, ... until the contact has
    begun and ended (the overlap positive, then not)."""
    out = [overlap(sim.positions())]
    touched = False
    for _ in range(max_steps):
        sim.step(1)
        d = overlap(sim.positions())
        out.append(d)
        touched = touched or d > 0.0
        if touched and d <= 0.0:
            return np.array(out)
    raise AssertionError("the contact did not end")


def measured_duration_and_peak(d, dt):
    """Time the overlap is positive, its start and end interpolated linearly between the
    bracketing steps (exact for the scheme's trajectory: positions move at the constant
    half-step velocity within a step), and the largest sampled overlap."""
    pos = np.nonzero(d > 0.0)[0]
    i0, i1 = pos[0], pos[-1]
    assert np.all(d[i0:i1 + 1] > 0.0), "the overlap must be one positive interval"
    t0 = (i0 - 1) + (-d[i0 - 1]) / (d[i0] - d[i0 - 1])
    t1 = i1 + d[i1] / (d[i1] - d[i1 + 1])
    return (t1 - t0) * dt, float(d.max()), i1 - i0 + 1


@pytest.mark.parametrize("name,mat,r,v,plane", [
    ("glass", GLASS, 0.010, 10.0, False), ("limestone", LIMESTONE, 0.010, 10.0, False),
    ("al_alloy", AL_ALLOY, 0.10, 0.2, True), ("mg_alloy", MG_ALLOY, 0.10, 0.2, True),
])
def test_default_step(name, mat, r, v, plane):
    """The default step is 0.2 x min(t_R, t_c / pi): the contact-time bound sets it for the
    fast Test 1 impacts (glass: t_c / pi = 12.84 us < t_R = 12.93 us; limestone: 17.25 us <
    19.14 us), the Rayleigh time for the slow Test 2 ones (Al alloy: t_R = 107.5 us against
    t_c / pi = 232.9 us). The reference t_c here is the exact Hertz constant 2.8682 (the law
    uses 2.868), hence rel 1e-4."""
    scene = wdem.Scene(gravity=(0.0, 0.0, 0.0), contact=wdem.HertzMindlin(1.0, 0.0))
    scene.add_spheres([[0.0, 0.0, 2.0 * r]], r, material=wdem.Material(**mat), velocities=[[0.0, 0.0, -v]])
    if plane:
        scene.add_plane((0, 0, 0), (0, 0, 1))
    sim = scene.build(device="cpu", precision="float64")
    assert sim.dt == pytest.approx(default_step(r, mat, v), rel=1e-4), (sim.dt, 0.2 * rayleigh_time(r, mat))


@pytest.mark.parametrize("name,mat", [("glass", GLASS), ("limestone", LIMESTONE)])
def test1_elastic_normal_impact_of_two_spheres(name, mat):
    """Chung & Ooi Test 1: two identical spheres, R = 0.010 m, head on at 10 m/s each.

    Reference: Hertz's elastic impact (Johnson 1985, ch. 11) with E* = E / (2 (1 - nu^2)),
    R* = R / 2, m* = m / 2 and the approach speed v = 20 m/s:
    ``d_max = (15 m* v^2 / (16 E* sqrt(R*)))^(2/5)``, ``t_c = 2.8682 (m*^2/(R* E*^2 v))^(1/5)``
    (glass: t_c = 40.34 us, d_max = 274.1 um; limestone: 54.20 us, 368.3 um).

    Measured from the simulated trajectory, stepped one step at a time: the duration is the
    time the overlap is positive, its first and last crossing interpolated linearly between
    the two steps that bracket it; the maximum overlap is the largest sampled overlap.

    Tolerance 1% on both. At the default step (0.2 t_c / pi here) the contact takes
    pi / 0.2 = 15.7 steps. The scheme is second order, the Hertz force is continuous at
    touch-down, so the duration error is of order (omega dt)^2 / 24 ~ 0.3%. Sampling the peak:
    near it ``d = d_max - a (t - t_p)^2 / 2`` with ``a = F_max / m* = (5/4) v^2 / d_max``
    (energy: ``(2/5) k d_max^(5/2) = m* v^2 / 2``), and a sample lies within dt/2 of the peak,
    so the sampled maximum is low by at most ``(5/32) (v dt / d_max)^2 = (5/32)(2.943/N)^2``
    for N steps per contact: 0.55% at N = 15.7 (a numpy emulation of the scheme over
    touch-down phases gives -0.34..+0.16% on d_max and -0.22% on t_c, including the
    integration error).
    """
    r, v = 0.010, 10.0
    scene = wdem.Scene(gravity=(0.0, 0.0, 0.0), contact=wdem.HertzMindlin(1.0, 0.0))
    gap = 0.37 * 2.0 * v * default_step(r, mat, v)  # touch-down during the first step's flight
    scene.add_spheres([[-r - gap / 2, 0.0, 0.0], [r + gap / 2, 0.0, 0.0]], r, material=wdem.Material(**mat),
                      velocities=[[v, 0.0, 0.0], [-v, 0.0, 0.0]])
    sim = scene.build(device="cpu", precision="float64")

    def overlap(x):
        return 2.0 * r - float(np.linalg.norm(x[1] - x[0]))

    d = record_overlaps(sim, overlap, 2000)
    nu, e = mat["poisson_ratio"], mat["youngs_modulus"]
    t_ref, d_ref = hertz_elastic_impact(e / (2.0 * (1.0 - nu * nu)), r / 2.0, mass(r, mat) / 2.0, 2.0 * v)
    duration, d_max, steps = measured_duration_and_peak(d, sim.dt)
    assert duration == pytest.approx(t_ref, rel=0.01), (duration, t_ref, steps, sim.dt)
    assert d_max == pytest.approx(d_ref, rel=0.01), (d_max, d_ref, steps, sim.dt)
    # elastic: the spheres separate at the approach speed (energy conserved to O(dt^2))
    vel = sim.velocities()
    assert vel[1, 0] - vel[0, 0] == pytest.approx(2.0 * v, rel=0.005)


@pytest.mark.parametrize("name,mat", [("al_alloy", AL_ALLOY), ("mg_alloy", MG_ALLOY)])
def test2_elastic_normal_impact_on_a_plane(name, mat):
    """Chung & Ooi Test 2: a sphere of R = 0.10 m hits a rigid plane at 0.2 m/s.

    Reference: Hertz's elastic impact with E* = E / (1 - nu^2), R* = R, m* = m (Al alloy:
    t_c = 731.7 us, d_max = 49.72 um; Mg alloy: 767.1 us, 52.12 um).

    Measured as in Test 1 (overlap ``R - z`` each step; crossings interpolated linearly,
    peak the largest sample). Tolerance 1%: about 34 steps per contact at the default step
    (Al 34.0, Mg 32.7), so the sampled peak is low by at most (5/32)(2.943/34)^2 = 0.12% and
    the duration error is ~0.05% (emulation: below 0.1% for both).
    """
    r, v = 0.10, 0.2
    scene = wdem.Scene(gravity=(0.0, 0.0, 0.0), contact=wdem.HertzMindlin(1.0, 0.0))
    gap = 0.37 * v * default_step(r, mat, v)
    scene.add_spheres([[0.0, 0.0, r + gap]], r, material=wdem.Material(**mat), velocities=[[0.0, 0.0, -v]])
    scene.add_plane((0, 0, 0), (0, 0, 1))
    sim = scene.build(device="cpu", precision="float64")
    d = record_overlaps(sim, lambda x: r - float(x[0, 2]), 2000)
    e_star, _ = wall_moduli(mat)
    t_ref, d_ref = hertz_elastic_impact(e_star, r, mass(r, mat), v)
    duration, d_max, steps = measured_duration_and_peak(d, sim.dt)
    assert duration == pytest.approx(t_ref, rel=0.01), (duration, t_ref, steps, sim.dt)
    assert d_max == pytest.approx(d_ref, rel=0.01), (d_max, d_ref, steps, sim.dt)
    assert sim.velocities()[0, 2] == pytest.approx(v, rel=0.005)


@pytest.mark.parametrize("clamp", [False, True])
@pytest.mark.parametrize("restitution", [0.3, 0.5, 0.9])
def test3_restitution_mapping(restitution, clamp):
    """Chung & Ooi Test 3 (restitution): aluminium oxide, R = 2.5 mm, 3.9 m/s onto a plane.

    Reference: the ODE of the damped Hertz law (``helpers.hertz_damped_impact``, scipy
    DOP853 at rtol 1e-11) with the law's ``zeta = -sqrt(5/6) beta(e)``, i.e.
    ``D_n = sqrt(5) |beta| sqrt(m* k) d^(1/4)`` with ``k = 4/3 E* sqrt(R*)``.

    Unclamped (the default), the dashpot may pull at the end of the contact, which ends at
    zero overlap. Then the achieved restitution is exactly the nominal one: Antypov &
    Elliott (2011, EPL 94:50004) map the Tsuji-type damped Hertz spring
    ``m d'' + alpha sqrt(m k) d^(1/4) d' + k d^(3/2) = 0`` exactly onto a linear
    spring-dashpot and find ``alpha = sqrt(5) (-ln e) / sqrt(pi^2 + ln^2 e)``, which is the
    law's damping; the ODE gives e = 0.3, 0.5, 0.9 to 1e-11. Clamped (``clamp_normal=True``:
    no attraction, the contact ends when the force returns to zero) the rebound is faster
    than nominal: the ODE gives 0.3971, 0.5503, 0.9020 (+32%, +10%, +0.2%), the effect
    Thornton, Cummins & Cleary (2013, Powder Technol. 233:30) correct for.

    Tolerance 0.5%, at ``dt_safety=0.01`` (370 to 530 steps per contact): the
    semi-implicit dashpot is first order in dt (a numpy emulation of the scheme over
    touch-down phases gives at most +0.23% at e = 0.3, +0.07% at 0.5, 0.005% at 0.9; at the
    default step it would be +1.6..+5.3% at e = 0.3).
    """
    r, v, mat = 2.5e-3, 3.9, AL_OXIDE
    law = wdem.HertzMindlin(restitution, 0.0, clamp_normal=clamp)
    scene = wdem.Scene(gravity=(0.0, 0.0, 0.0), contact=law)
    dt_expected = 0.01 * rayleigh_time(r, mat)
    scene.add_spheres([[0.0, 0.0, r + 0.37 * v * dt_expected]], r, material=wdem.Material(**mat),
                      velocities=[[0.0, 0.0, -v]])
    scene.add_plane((0, 0, 0), (0, 0, 1))
    sim = scene.build(device="cpu", precision="float64", dt_safety=0.01)
    e_star, _ = wall_moduli(mat)
    e_ref, t_ref, _ = hertz_damped_impact(e_star, r, mass(r, mat), v, restitution, clamp=clamp)
    sim.step(int(3.0 * t_ref / sim.dt) + 2)
    assert r - sim.positions()[0, 2] < 0.0, "the contact must have ended"
    e = sim.velocities()[0, 2] / v
    assert e == pytest.approx(e_ref, rel=0.005), (e, e_ref, t_ref / sim.dt)


OBLIQUE_ANGLES = [5.0, 10.0, 20.0, 30.0, 45.0, 60.0, 80.0]


def oblique(angle_deg, dt_safety=None):
    """Run Chung & Ooi Test 4 at one incidence angle (from the plane's normal); returns
    (vt', w', vn', vn, vt): the sphere moves along +x and down -z, the plane is z = 0, the
    friction spins it about +y (the rolling sense: w_y r = v_x when rolling)."""
    r, speed, mat = 2.5e-3, 3.9, AL_OXIDE
    a = math.radians(angle_deg)
    vn, vt = speed * math.cos(a), speed * math.sin(a)
    scene = wdem.Scene(gravity=(0.0, 0.0, 0.0), contact=wdem.HertzMindlin(1.0, 0.092))
    scene.add_spheres([[0.0, 0.0, r + 0.37 * vn * default_step(r, mat, speed)]], r, material=wdem.Material(**mat),
                      velocities=[[vt, 0.0, -vn]])
    scene.add_plane((0, 0, 0), (0, 0, 1))
    kw = {} if dt_safety is None else {"dt_safety": dt_safety}
    sim = scene.build(device="cpu", precision="float64", **kw)
    e_star, _ = wall_moduli(mat)
    t_c, _ = hertz_elastic_impact(e_star, r, mass(r, mat), vn)
    sim.step(int(2.0 * t_c / sim.dt) + 2)
    assert r - sim.positions()[0, 2] < 0.0, "the contact must have ended"
    v, w = sim.velocities()[0], sim.angular_velocities()[0]
    assert abs(v[1]) < 1e-12 and abs(w[0]) < 1e-9 and abs(w[2]) < 1e-9
    return v[0], w[1], v[2], vn, vt


def oblique_reference(vn, vt):
    r, mat = 2.5e-3, AL_OXIDE
    e_star, g_star = wall_moduli(mat)
    return hertz_mindlin_oblique_impact(e_star, g_star, r, mass(r, mat), vn, vt, 0.092)


@pytest.mark.parametrize("angle", OBLIQUE_ANGLES)
def test4_oblique_impact_tangential_rebound_and_spin(angle):
    """Chung & Ooi Test 4: oblique impact on a rigid plane, 3.9 m/s at incidence ``angle``
    from the normal, aluminium oxide (R = 2.5 mm, FRIC = 0.092), undamped.

    Chung & Ooi's normalisation: the tangential coefficient of restitution of the centre
    ``e_t = v_t' / (v sin theta)`` and the rebound spin ``w'`` [rad/s] (here also
    ``R w' / (v sin theta)``).

    Reference: the ODE of exactly this law (``helpers.hertz_mindlin_oblique_impact``: Hertz
    normal force, Mindlin no-slip stiffness ``8 G* sqrt(R d)`` on the accumulated tangential
    displacement, Coulomb cap, stick and slip phases joined at events, DOP853 rtol 1e-11).
    Above ``tan theta = 7/2 FRIC (1 + e) = 0.644`` (32.8 deg; the contact may still slide
    throughout somewhat below, as at 30 deg, because the cap shrinks with the overlap at the
    end) the contact slides throughout and the ODE reproduces the rigid-body impulse
    solution ``v_t' = v_t - FRIC (1 + e) v_n``, ``w' = 5 FRIC (1 + e) v_n / (2 R)`` to 1e-9,
    which is checked too. Kharaz et al. (2001) found their measurements to follow rigid-body
    sliding from about 30 deg, and Maw, Barber & Fawcett's (1976) microslip solution below.

    ODE values (theta: e_t, R w'/(v sin theta), w' [rad/s]): 5: 0.9558, 0.1106, 15.03;
    10: 0.7008, 0.7481, 202.6; 20: 0.6198, 0.9505, 507.1; 30: 0.6813, 0.7967, 621.5;
    45: 0.8160, 0.4600, 507.4; 60: 0.8938, 0.2656, 358.8; 80: 0.9676, 0.0811, 124.6.
    In Maw et al.'s normalisation (``Psi1 = 2 (1 - nu) tan theta / (FRIC (2 - nu))``,
    ``Psi2 = 2 (1 - nu) v_c' / (FRIC (2 - nu) v_n')`` with ``v_c' = v_t' - R w'`` the contact
    point's rebound, chi = (1 - nu)/(2 - nu) (1 + m R^2 / I) = 1.52): Psi1 = 0.83, 1.67, 3.44,
    5.46 -> Psi2 = 0.70, -0.08, -1.14, -0.63, then the sliding line Psi2 = Psi1 - 4 chi
    (9.46 -> 3.37 at 45 deg). Maw et al.'s and Thornton's tabulated values were not available
    to compare with, so the test asserts against the ODE only (Di Renzo & Di Maio 2004,
    Chem. Eng. Sci. 59:525, report this no-slip Mindlin spring close to Maw et al.'s
    solution).

    Tolerance 2%, relative, at the default step (about 22 steps per normal contact;
    the tangential mode is 1.75 times faster). A numpy emulation of the scheme over
    touch-down phases gives at most 0.43% on e_t and 0.76% on w' at 10 deg and above. At
    5 deg the rebound spin is a small residual (R w' = 0.11 v_t) of a stick-slip-reverse
    history, and its relative error at the default step reaches 9% (0.01 of v_t):
    there the spin is held to 2% of the scale v sin theta / R (the normalised curve to
    0.02), and to 2% relative at dt_safety = 0.05 in the next test.
    """
    vx, wy, vz, vn, vt = oblique(angle)
    vx_ref, wy_ref = oblique_reference(vn, vt)
    r, mu = 2.5e-3, 0.092
    if math.tan(math.radians(angle)) > 3.5 * mu * 2.0:
        assert vx_ref == pytest.approx(vt - 2.0 * mu * vn, rel=1e-9)
        assert wy_ref == pytest.approx(5.0 * mu * 2.0 * vn / (2.0 * r), rel=1e-9)
    assert vz == pytest.approx(vn, rel=0.005)  # elastic normal rebound
    assert vx / vt == pytest.approx(vx_ref / vt, rel=0.02), (vx / vt, vx_ref / vt)
    if angle >= 10.0:
        assert wy == pytest.approx(wy_ref, rel=0.02), (wy, wy_ref)
    else:
        assert r * wy / vt == pytest.approx(r * wy_ref / vt, abs=0.02), (r * wy / vt, r * wy_ref / vt)


def test4_oblique_impact_small_angle_spin_at_a_smaller_step():
    """The 5 deg spin of Test 4 to 2% relative at dt_safety = 0.05 (about 88 steps per
    contact; emulation: at most 0.54% error over touch-down phases, 2.8% at 0.1, 9% at the
    default 0.2): the residual spin converges to the ODE's."""
    vx, wy, vz, vn, vt = oblique(5.0, dt_safety=0.05)
    vx_ref, wy_ref = oblique_reference(vn, vt)
    assert vx == pytest.approx(vx_ref, rel=0.005)
    assert wy == pytest.approx(wy_ref, rel=0.02), (wy, wy_ref)
