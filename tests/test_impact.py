"""Two-sphere head-on impact: restitution and contact duration.

Reference: the linear spring-dashpot normal law of wdem.interactions.linear.
- clamped (default): restitution and force duration from the ODE m* x'' = -max(Kn x + Dn x', 0)
  solved with scipy (rtol 1e-11);
- unclamped: e = exp(-pi z / sqrt(1 - z^2)) and duration pi / omega_d.
Tolerances: the project's targets, 1% (restitution) and 2% (duration); the duration is measured to
one step. The dashpot makes the error first order in dt (the velocity it sees lags half a
step, and the force jumps at touch-down, wherever that falls within a step), and ln e
is proportional to the damping, so the relative error of e grows like |ln e|: 400 steps
per contact reach 1% for z <= 0.3 (0.7 for the clamped law); the unclamped law at
z = 0.7 (e = 0.046) needs 2000, at z = 0.9 (e = 1.5e-3, |ln e| = 6.5) 10000; the clamped
law at z = 0.9 needs 1000 (benchmarks/speed_vs_error.md has the convergence).
"""

import math

import numpy as np
import pytest

import wdem
from helpers import linear_restitution, spring_dashpot_impact

R = 0.01
MAT = wdem.Material(density=2500.0, youngs_modulus=5e6, poisson_ratio=0.3)
V0 = 0.5  # each sphere's approach speed [m/s]


def collide(ndamp, clamp=True, fric=0.0, precision="float32", device="cpu", spin=None, steps_per_contact=400,
            scheme="resolved"):
    contact = wdem.ContactModel(ndamp=ndamp, fric=fric, clamp_normal=clamp, scheme=scheme)
    scene = wdem.Scene(gravity=(0.0, 0.0, 0.0), contact=contact)
    kw = {}
    if spin is not None:
        kw["angular_velocities"] = spin
    scene.add_spheres([[-R - 1e-4, 0, 0], [R + 1e-4, 0, 0]], R, material=MAT,
                      velocities=[[V0, 0, 0], [-V0, 0, 0]], **kw)
    kn = contact.normk * (MAT.bulk_modulus * R) / 2.0
    m = 4.0 / 3.0 * math.pi * R**3 * MAT.density
    m_eff = m / 2.0
    t_c = math.pi * math.sqrt(m_eff / kn)
    sim = scene.build(device=device, dt=t_c / steps_per_contact, precision=precision)
    v_prev = sim.velocities()[0, 0]
    changing = 0
    for _ in range(4 * steps_per_contact):
        sim.step(1)
        v = sim.velocities()[0, 0]
        if v != v_prev:
            changing += 1
        v_prev = v
        x = sim.positions()
        if x[1, 0] - x[0, 0] > 2 * R + 2e-4 and changing:
            break
    v = sim.velocities()
    return sim, kn, m_eff, -(v[0, 0] - v[1, 0]) / (2 * V0), changing * sim.dt


@pytest.mark.parametrize("ndamp,steps_per_contact", [(0.0, 400), (0.1, 400), (0.3, 400), (0.7, 400), (0.9, 1000)])
def test_restitution_clamped_matches_ode(ndamp, steps_per_contact):
    sim, kn, m_eff, e, duration = collide(ndamp, clamp=True, steps_per_contact=steps_per_contact)
    e_ref, t_ref = spring_dashpot_impact(kn, m_eff, ndamp, 2 * V0, clamp=True)
    assert e == pytest.approx(e_ref, rel=0.01), (e, e_ref)
    assert duration == pytest.approx(t_ref, rel=0.02), (duration, t_ref)


@pytest.mark.parametrize("ndamp,steps_per_contact", [(0.0, 400), (0.1, 400), (0.3, 400), (0.7, 2000),
                                                    pytest.param(0.9, 10000, marks=pytest.mark.slow)])  # 1e4 steps per contact: slow
def test_restitution_unclamped_matches_analytic(ndamp, steps_per_contact):
    sim, kn, m_eff, e, duration = collide(ndamp, clamp=False, steps_per_contact=steps_per_contact,
                                          precision="float64")
    e_ref = linear_restitution(ndamp)
    omega_d = math.sqrt(kn / m_eff) * math.sqrt(1 - ndamp**2)
    assert e == pytest.approx(e_ref, rel=0.01, abs=1e-4), (e, e_ref)
    assert duration == pytest.approx(math.pi / omega_d, rel=0.02)


@pytest.mark.parametrize("scheme", ["resolved", "plain"])
def test_central_force_path_has_no_rotational_state(scheme):
    """FRIC = 0: 3 DOF per sphere; no angular velocity, inertia or tangential history on the device.
    The resolved contact scheme keeps one rate per contact (``wn``), the plain one no history."""
    sim, *_ = collide(0.3, fric=0.0, scheme=scheme)
    assert not sim.rotational
    assert "w" not in sim.types.State.numpy_dtype()["names"]
    assert "inv_inertia" not in sim.types.Props.numpy_dtype()["names"]
    if scheme == "plain":
        assert sim.hist.shape[0] == 1  # a placeholder, never indexed
        assert not hasattr(sim, "old_hist")
    else:
        assert sim.hist.dtype.vars.keys() == {"wn"}  # no tangential spring
    assert np.all(sim.angular_velocities() == 0)


def test_central_impact_3dof_matches_6dof():
    """A central impact produces no tangential force: the 6-DOF path must give the 3-DOF result."""
    sim3, _, _, e3, d3 = collide(0.3, fric=0.0)
    sim6, _, _, e6, d6 = collide(0.3, fric=0.5)
    assert sim6.rotational
    np.testing.assert_allclose(sim6.velocities(), sim3.velocities(), rtol=1e-6, atol=1e-7)
    np.testing.assert_allclose(sim6.positions(), sim3.positions(), rtol=1e-6, atol=1e-9)
    assert np.all(sim6.angular_velocities() == 0)
