"""Contact onset and release resolved inside the step (the contact laws' ``scheme="resolved"``,
:mod:`wdem.interactions.mechanics`): damped impacts at the default step.

References: the ODE of the same force law, ``m* d'' = -F(d, d')`` from touch-down at the impact
speed (scipy DOP853, rtol 1e-11): the restitution ``e`` (rebound speed / impact speed) and the
contact duration, the time the overlap is positive (with the clamp the force ends slightly before
the overlap does; the overlap then closes in free flight, as in the ODE). The simulation's
duration is read from the overlap of the leapfrog positions at the steps, interpolated linearly
to its zero crossings; its restitution from the velocities after the contact.

Each case runs the same impact at ``PHASES`` touch-down phases (the first touch placed at
k / PHASES of a step, every phase one independent pair or sphere of one scene) at the default
step (``dt=None``: 0.2 of the critical estimate, about 16 steps per contact). Tolerances (the
scheme's accuracy targets): restitution within 1% on average over the phases and 2% in the worst
phase, duration within 1% on average. The plain scheme misses these by 3-30x (first order:
``benchmarks/speed_vs_error.md``), so the tests fail if the resolution is lost. The plain
(unclamped) linear law at NDAMP 0.9 rebounds at e = 1.5e-3, so its 1% is 1.5e-5 of the impact
speed: the midpoint rate's O(h^2) error (2e-4) missed it by 12x, the exact motion that law now
follows (``wdem.interactions.mechanics``) meets it.
"""

import math

import numpy as np
import pytest

import wdem
from helpers import solve_ivp

R = 0.01  # [m]
MAT = wdem.Material(density=2500.0, youngs_modulus=5e6, poisson_ratio=0.3)
V0 = 0.5  # approach speed of each sphere of a pair, or of a sphere onto a wall [m/s]
PHASES = 8
MASS = 4.0 / 3.0 * math.pi * R**3 * MAT.density


def ode_impact(force, m, v):
    """Restitution and overlap duration of ``m d'' = -force(d, d')`` from ``d = 0, d' = v``."""

    def rhs(t, y):
        return [y[1], -force(max(y[0], 0.0), y[1]) / m]

    def end(t, y):
        return y[0] if t > 0 else 1.0

    end.terminal = True
    end.direction = -1
    t_scale = 20.0 * math.sqrt(m / max(force(1e-3 * R, 0.0) / (1e-3 * R), 1e-30))
    sol = solve_ivp(rhs, (0.0, 50.0 * t_scale), [0.0, v], method="DOP853", events=end, rtol=1e-11,
                    atol=[1e-15, 1e-13], max_step=t_scale / 200, first_step=1e-6 * t_scale)
    return -float(sol.y_events[0][0][1]) / v, float(sol.t_events[0][0])


def linear_force(kn, m, z, clamp):
    c = 2.0 * z * math.sqrt(m * kn)

    def f(d, dd):
        out = kn * d + c * dd if d > 0 else 0.0
        return max(out, 0.0) if clamp else out

    return f


def hertz_force(e_star, r_star, m, zeta, clamp):
    kh = 4.0 / 3.0 * e_star * math.sqrt(r_star)

    def f(d, dd):
        if d <= 0:
            return 0.0
        out = kh * d**1.5 + 2.0 * zeta * math.sqrt(m * 2.0 * e_star * math.sqrt(r_star * d)) * dd
        return max(out, 0.0) if clamp else out

    return f


def crossings(overlap, dt):
    """Duration of the first positive stretch of a sampled overlap, zero crossings interpolated."""
    pos = np.flatnonzero(overlap > 0)
    a = pos[0]
    b = a + np.flatnonzero(overlap[a:] <= 0)[0]
    t_on = (a - 1) * dt + dt * (-overlap[a - 1]) / (overlap[a] - overlap[a - 1])
    t_off = (b - 1) * dt + dt * overlap[b - 1] / (overlap[b - 1] - overlap[b])
    return t_off - t_on


def default_dt(law, target):
    """The default step (``dt=None``) of a scene of one such impact."""
    scene = wdem.Scene(gravity=(0.0, 0.0, 0.0), contact=law)
    if target == "pair":
        scene.add_spheres([[-R - 1e-3, 0, 0], [R + 1e-3, 0, 0]], R, material=MAT,
                          velocities=[[V0, 0, 0], [-V0, 0, 0]])
    else:
        scene.add_spheres([[0, 0, R + 1e-3]], R, material=MAT, velocities=[[0, 0, -V0]])
        scene.add_plane()
    return scene.build().dt


def impacts(law, target="pair", steps=80, dt=None):
    """PHASES copies of one impact, the k-th with its first touch k / PHASES of a step later.
    Returns (restitution per phase, overlap duration per phase, dt)."""
    dt = dt or default_dt(law, target)
    scene = wdem.Scene(gravity=(0.0, 0.0, 0.0), contact=law)
    k = np.arange(PHASES)
    if target == "pair":
        gap = (2.0 + k / PHASES) * 2.0 * V0 * dt  # closing at 2 V0
        y = 6.0 * R * k
        pos = np.concatenate([np.stack([-R - gap / 2, y, 0 * y], 1), np.stack([R + gap / 2, y, 0 * y], 1)])
        vel = np.concatenate([np.tile([V0, 0, 0], (PHASES, 1)), np.tile([-V0, 0, 0], (PHASES, 1))])
    else:
        gap = (2.0 + k / PHASES) * V0 * dt
        pos = np.stack([3.0 * R * k, 0 * gap, R + gap], 1)
        vel = np.tile([0, 0, -V0], (PHASES, 1))
    scene.add_spheres(pos, R, material=MAT, velocities=vel)
    if target == "plane":
        scene.add_plane()
    elif target == "mesh":
        side = 3.0 * R * PHASES + 1.0
        verts = np.array([[-1, -1, 0], [side, -1, 0], [side, 1, 0], [-1, 1, 0]], dtype=float)
        # the wall's damping is the coupling's (the linear law's NDAMP, Hertz-Mindlin's damping ratio)
        damp = law.ndamp if hasattr(law, "ndamp") else law.normal_damping_ratio
        scene.add_mesh((verts, np.array([[0, 1, 2], [0, 2, 3]])), coupling=wdem.SurfaceCoupling(damp=damp))
    sim = scene.build(dt=dt)
    overlap = []
    for _ in range(steps):
        x = sim.positions()
        if target == "pair":
            overlap.append(2 * R - (x[PHASES:, 0] - x[:PHASES, 0]))
        else:
            overlap.append(R - x[:, 2])
        sim.step(1)
    overlap = np.array(overlap)
    v = sim.velocities()
    if target == "pair":
        e = (v[PHASES:, 0] - v[:PHASES, 0]) / (2 * V0)
    else:
        e = v[:, 2] / V0
    assert np.all(overlap[-1] < 0), "a contact did not end"
    return e, np.array([crossings(overlap[:, q], dt) for q in range(PHASES)]), dt


def check(e, dur, e_ref, t_ref):
    err = e / e_ref - 1.0
    msg = f"e mean {err.mean():+.4f}, worst {np.abs(err).max():.4f}; duration {dur.mean() / t_ref - 1:+.4f}"
    assert abs(err.mean()) < 0.01, msg
    assert np.abs(err).max() < 0.02, msg
    assert abs(dur.mean() / t_ref - 1.0) < 0.01, msg
    return msg


NDAMPS = [0.0, 0.1, 0.3, 0.5, 0.7, 0.9]


@pytest.mark.parametrize("clamp", [True, False])
@pytest.mark.parametrize("ndamp", NDAMPS)
def test_pair_linear(ndamp, clamp):
    law = wdem.ContactModel(ndamp=ndamp, clamp_normal=clamp)
    e, dur, dt = impacts(law, "pair")
    kn = law.normk * MAT.bulk_modulus * R / 2.0
    e_ref, t_ref = ode_impact(linear_force(kn, MASS / 2, ndamp, clamp), MASS / 2, 2 * V0)
    assert 15 < math.pi * math.sqrt(MASS / 2 / kn) / dt < 16.5  # the default step: ~16 steps per contact
    # the closed form of the restitution agrees with the ODE
    assert e_ref == pytest.approx(wdem.ContactModel.restitution(ndamp, clamp), rel=1e-6, abs=1e-9)
    check(e, dur, e_ref, t_ref)


def test_pair_linear_unclamped_ndamp_09_converges_beyond_first_order():
    # The plain law's exact motion leaves the onset step's error (its dashpot part is the resolved
    # scheme's): the worst phase's rebound error against the ODE falls 3.1x per halving of the step
    # (measured 1.39e-5, 4.5e-6 and 1.4e-6 of the impact speed from the default step down to a
    # quarter of it; the phase means, 4e-6 and less, are at float32's rounding). A first-order
    # error would fall 2x: 2.5 separates the two.
    law = wdem.ContactModel(ndamp=0.9, clamp_normal=False)
    kn = law.normk * MAT.bulk_modulus * R / 2.0
    e_ref, _ = ode_impact(linear_force(kn, MASS / 2, 0.9, False), MASS / 2, 2 * V0)
    e1, _, dt = impacts(law, "pair")
    e2, _, _ = impacts(law, "pair", steps=160, dt=0.5 * dt)
    ratio = np.abs(e1 - e_ref).max() / np.abs(e2 - e_ref).max()
    assert ratio > 2.5, ratio


def slow_unless(keep):
    """pytest params: ``keep`` in CI, the rest of a grid with ``--runslow``."""
    return lambda v: v if v == keep else pytest.param(v, marks=pytest.mark.slow)


@pytest.mark.parametrize("target", ["plane", "mesh"])
@pytest.mark.parametrize("clamp", [True, False])
@pytest.mark.parametrize("ndamp", [v if v in (0.7, 0.9) else pytest.param(v, marks=pytest.mark.slow)
                                   for v in NDAMPS])  # (CI: 0.7 and 0.9)
def test_wall_linear(ndamp, clamp, target):
    law = wdem.ContactModel(ndamp=ndamp, clamp_normal=clamp)
    e, dur, dt = impacts(law, target)
    kn = law.normk * MAT.bulk_modulus * R
    e_ref, t_ref = ode_impact(linear_force(kn, MASS, ndamp, clamp), MASS, V0)
    check(e, dur, e_ref, t_ref)


@pytest.mark.parametrize("clamp", [False, True])
@pytest.mark.parametrize("restitution", list(map(slow_unless(0.5), [0.9, 0.5, 0.2])))
@pytest.mark.parametrize("target", ["pair", "plane", "mesh"])
def test_hertz(restitution, clamp, target):
    law = wdem.HertzMindlin(restitution=restitution, fric=0.0, clamp_normal=clamp)
    e, dur, dt = impacts(law, target, steps=120)
    e_star = MAT.youngs_modulus / (1.0 - MAT.poisson_ratio**2) / (2.0 if target == "pair" else 1.0)
    r_star, m = (R / 2, MASS / 2) if target == "pair" else (R, MASS)
    e_ref, t_ref = ode_impact(hertz_force(e_star, r_star, m, law.normal_damping_ratio, clamp), m,
                              2 * V0 if target == "pair" else V0)
    assert e_ref == pytest.approx(law.normal_restitution(), rel=2e-3)
    check(e, dur, e_ref, t_ref)


def test_plain_scheme_unchanged_and_first_order():
    """``scheme="plain"`` keeps LS-DYNA's scheme: its phase-averaged restitution error at NDAMP 0.5
    is several % (first order), which the resolved scheme removes."""
    law = wdem.ContactModel(ndamp=0.5, scheme="plain")
    e, dur, dt = impacts(law, "pair")
    kn = law.normk * MAT.bulk_modulus * R / 2.0
    e_ref, t_ref = ode_impact(linear_force(kn, MASS / 2, 0.5, True), MASS / 2, 2 * V0)
    assert np.abs(e / e_ref - 1).max() > 0.05
    assert dur.mean() / t_ref - 1 < -0.03  # the half-step-late dashpot stiffens the contact


def oblique(scheme, frac, phases, angles):
    """Chung & Ooi (2011) Test 6 style: an Al2O3 sphere (r = 2.55 mm, E = 380 GPa, nu = 0.23,
    rho = 4000) hits a plane at 3.9 m/s at the incidence angles ``angles`` [deg] (from the normal),
    linear law with NDAMP 0.5, TDAMP 0.3, FRIC 0.092. Every (angle, phase) is one sphere of one
    scene, the first touch k / phases of a default step late. Returns the rebound tangential speed
    and the spin ``r w`` over the impact speed, (angles, phases) each."""
    r, v = 2.55e-3, 3.9
    mat = wdem.Material(density=4000.0, youngs_modulus=3.8e11, poisson_ratio=0.23)
    law = wdem.ContactModel(ndamp=0.5, tdamp=0.3, fric=0.092, scheme=scheme)
    probe = wdem.Scene(gravity=(0.0, 0.0, 0.0), contact=law)
    probe.add_spheres([[0, 0, 1.01 * r]], r, material=mat, velocities=[[0, 0, -v]])
    probe.add_plane()
    dt0 = probe.build().dt
    th = np.radians(np.repeat(angles, phases))
    ph = np.tile(np.arange(phases) / phases, len(angles))
    vn, vt = v * np.cos(th), v * np.sin(th)
    n = len(th)
    scene = wdem.Scene(gravity=(0.0, 0.0, 0.0), contact=law)
    scene.add_spheres(np.stack([4 * r * np.arange(n), 0 * th, r + (2 + ph) * vn * dt0], 1), r, material=mat,
                      velocities=np.stack([vt, 0 * th, -vn], 1))
    scene.add_plane()
    sim = scene.build(dt=dt0 * frac, precision="float64")
    m = 4.0 / 3.0 * math.pi * r**3 * 4000.0
    t_c = math.pi * math.sqrt(m / (law.normk * mat.bulk_modulus * r))
    sim.step(int((3 * dt0 + 3 * t_c) / sim.dt))
    assert np.all(sim.positions()[:, 2] > r)  # every sphere has left the plane
    shape = (len(angles), phases)
    return (sim.velocities()[:, 0] / v).reshape(shape), (-sim.angular_velocities()[:, 1] * r / v).reshape(shape)


@pytest.mark.slow
def test_oblique_impacts():
    """17 incidence angles, 4 touch-down phases, at the default step, against the same impacts at
    0.01 of it (the reference; the resolved and plain schemes agree there to 1e-4). Tolerance: the
    rebound tangential speed and the spin ``r w`` within 5e-3 of the impact speed at every angle
    and phase (the plain scheme is off by up to 4e-3 and 1e-2: test_oblique_plain_scheme_is_worse)."""
    angles = np.linspace(5.0, 85.0, 17)
    ref_vt, ref_w = oblique("resolved", 0.01, 1, angles)
    vt, w = oblique("resolved", 1.0, 4, angles)
    assert np.abs(vt - ref_vt).max() < 5e-3
    assert np.abs(w - ref_w).max() < 5e-3


@pytest.mark.slow
def test_oblique_plain_scheme_is_worse():
    """The same impacts with the plain scheme: the spin misses 5e-3 (first order), so the resolved
    scheme's pass above is its own."""
    angles = np.linspace(5.0, 85.0, 17)
    ref_vt, ref_w = oblique("resolved", 0.01, 1, angles)
    vt, w = oblique("plain", 1.0, 4, angles)
    assert np.abs(w - ref_w).max() > 5e-3


@pytest.mark.parametrize("ndamp,clamp", [(0.3, True), (0.7, True), (0.9, False)])
def test_pair_impacts_with_the_folded_history_record(ndamp, clamp, monkeypatch):
    # CUDA's rows store the spring and the rate memory folded into one vector, read back with the
    # pair's normal one step back (wdem.interactions.mechanics.storage_type); run on the CPU
    # (FOLD_ON_CPU) the impacts rebound as with the struct the CPU keeps: restitution and duration
    # per phase within 1e-6 of the impact speed and 1e-6 relative (the fold's float32 rounding).
    # Unclamped: the released contact's mark (RELEASED) is folded too.
    from wdem.interactions import mechanics

    law = wdem.ContactModel(ndamp=ndamp, clamp_normal=clamp, fric=0.3)  # (friction: a rotational scene)
    e_struct, dur_struct, _ = impacts(law, "pair")
    monkeypatch.setattr(mechanics, "FOLD_ON_CPU", True)
    probe = wdem.Scene(gravity=(0.0, 0.0, 0.0), contact=law)
    probe.add_spheres(np.zeros((1, 3)), R, material=MAT)
    assert probe.build().history_folded
    e_fold, dur_fold, _ = impacts(law, "pair")
    assert np.abs(e_fold - e_struct).max() < 1e-6
    assert np.abs(dur_fold / dur_struct - 1.0).max() < 1e-6


@pytest.mark.parametrize("scheme", ["resolved", "plain"])
def test_a_pulling_dashpot_caps_friction_by_the_normal_force_magnitude(scheme):
    # An unclamped law's dashpot pulls the bodies together late in a damped impact (F_n < 0). The
    # Coulomb cap is FRIC |F_n| (LIGGGHTS' xmu |Fn|): with a negative cap the slip rescaling turned
    # the rounding-level tangential rate of a head-on impact into a force of FRIC |F_n| (the rebound
    # was off by -15% to +44% at NDAMP 0.9, FRIC 0.3). Reference: the same impacts without friction
    # (the central-force path), head on, so no tangential force may act: rebound within 1e-6 of
    # the impact speed (float32 rounding of two code paths), durations within 1e-5.
    kw = dict(ndamp=0.9, clamp_normal=False, scheme=scheme)
    e0, dur0, _ = impacts(wdem.ContactModel(fric=0.0, **kw), "pair")
    e1, dur1, _ = impacts(wdem.ContactModel(fric=0.3, fricr=0.01, **kw), "pair")
    assert np.abs(e1 - e0).max() < 1e-6
    assert np.abs(dur1 / dur0 - 1.0).max() < 1e-5


def test_a_released_contact_that_touches_again_starts_anew():
    # The plain law's exact release marks the ended contact in its rate memory
    # (mechanics.RELEASED) while the bodies part; on CUDA the mark is folded into the one-vector
    # record, whose spring part it drowns in rounding (1e15 m/s x 10 steps; read back, a spring
    # of metres). A contact with the mark that approaches again must start as a new one.
    # Reference: the same call with a fresh history (exactly equal outputs), here with a spring
    # of 1 m beside the mark, approaching obliquely at the overlap of a touch inside the step.
    import warp as wp

    from wdem.interactions import mechanics

    law = wdem.ContactModel(ndamp=0.9, clamp_normal=False, fric=0.3, tdamp=0.3)
    scene = wdem.Scene(gravity=(0.0, 0.0, 0.0), contact=law)
    scene.add_spheres(np.zeros((1, 3)), R, material=MAT)
    types = scene.build().types
    mech = mechanics.make_mechanics(types, False, False, resolved=True)
    kn = law.normk * MAT.bulk_modulus * R / 2.0
    m_eff = MASS / 2.0
    dn = 2.0 * 0.9 * math.sqrt(m_eff * kn)
    kt = law.sheark * kn
    dtd = 2.0 * 0.3 * math.sqrt(law.sheark * m_eff * kn)
    dt = 1e-3

    @wp.kernel
    def touch(marked: int, out: wp.array(dtype=wp.vec3)):
        h = mech.H()
        if marked != 0:
            h.xi = wp.vec3(1.0, 0.0, 0.0)
            h.wn = float(mechanics.RELEASED)
        # n along z, approaching at 0.2 m/s with 0.1 m/s along x, overlap of a touch 0.3 step ago
        f, ft, torque, hn = mech.frictional(wp.vec3(0.0, 0.0, 1.0), 0.2 * 0.3 * dt, wp.vec3(0.1, 0.0, -0.2),
                                            wp.vec3(0.0, 0.0, 0.0), 1.0 / m_eff, 3.5 / m_eff, kn, dn, kn, dn,
                                            kt, dtd, 0.3, 0.0, 0.0, R / 2.0, 1.0, h, dt, 0)
        out[0] = f
        out[1] = ft
        out[2] = hn.xi
        out[3] = wp.vec3(hn.wn, 0.0, 0.0)

    res = []
    for marked in (1, 0):
        out = wp.zeros(4, dtype=wp.vec3)
        wp.launch(touch, 1, [marked, out])
        res.append(out.numpy())
    assert np.abs(res[1][0]).max() > 0.0  # (a force acts)
    np.testing.assert_array_equal(res[0], res[1])
