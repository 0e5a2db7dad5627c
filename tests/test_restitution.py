"""Restitution helpers of the linear law: ContactModel.restitution / ndamp_for_restitution.

References: the damped oscillator ``x'' + 2 z x' + x = 0`` from ``x = 0, x' = 1``, integrated
here with scipy to 1e-12 relative until the contact ends (the overlap returns to zero for the
plain law, the force ``x + 2 z x'`` does for the clamped one; Schwager & Pöschel 2007), and a
measured wdem impact on a plane at a hundredth of the default step (its first-order error in
dt is then ~1e-3 of the default step's few percent).
"""

import math

import numpy as np
import pytest
from scipy.integrate import solve_ivp

import wdem
from wdem import ContactModel

NDAMPS = [0.0, 0.05, 0.1, 0.3, 0.5, 0.7, 1 / math.sqrt(2), 0.72, 0.9, 0.99]


def ode_restitution(z: float, clamp: bool) -> float:
    end = (lambda t, y: y[0] + 2 * z * y[1]) if clamp else (lambda t, y: y[0])
    end.terminal, end.direction = True, -1
    s = solve_ivp(lambda t, y: [y[1], -y[0] - 2 * z * y[1]], [0.0, 200.0], [0.0, 1.0], events=end,
                  rtol=1e-12, atol=1e-14, first_step=1e-6)
    if not s.t_events[0].size:
        return 0.0
    return -float(s.y_events[0][0][1])


@pytest.mark.parametrize("clamp", [True, False])
def test_closed_forms_match_the_oscillator(clamp):
    # the ODE's event location is accurate to its 1e-12 tolerance; 1e-8 leaves room for the
    # event's first-step offset, far below anything a DEM user sets
    zs = NDAMPS + ([1.0, 1.5, 3.0] if clamp else [])
    for z in zs:
        if z == 0.0:
            assert ContactModel.restitution(0.0, clamp) == 1.0
            continue
        assert ContactModel.restitution(z, clamp) == pytest.approx(ode_restitution(z, clamp), rel=1e-8, abs=1e-12)
    assert ContactModel.restitution(1.5, False) == 0.0  # overdamped, unclamped: no rebound
    assert ContactModel(ndamp=0.7).normal_restitution() == pytest.approx(0.2103, abs=1e-4)
    assert ContactModel(ndamp=0.7, clamp_normal=False).normal_restitution() == pytest.approx(0.0460, abs=1e-4)


@pytest.mark.parametrize("clamp", [True, False])
def test_round_trip(clamp):
    for e in np.linspace(0.1354 if clamp else 0.02, 1.0, 50):
        z = ContactModel.ndamp_for_restitution(e, clamp)
        assert abs(ContactModel.restitution(z, clamp) - e) < 1e-10
    with pytest.raises(ValueError, match="e must lie"):
        ContactModel.ndamp_for_restitution(0.0)
    with pytest.raises(ValueError, match="cannot reach"):
        ContactModel.ndamp_for_restitution(0.1, clamp_normal=True)
    with pytest.raises(ValueError, match="ndamp must be"):
        ContactModel.restitution(-0.1)


@pytest.mark.parametrize("clamp,z", [(True, 0.1), (True, 0.5), (True, 0.9), (True, 1.0), (False, 0.1), (False, 0.5),
                                     (False, 0.9)])
def test_helpers_agree_with_a_measured_impact(clamp, z):
    # a sphere hits a plane at 1 m/s without gravity, at 0.01 x wdem's default step (about
    # 1600 steps per contact): its rebound speed over the impact speed is the helper's value
    # to 1e-3 (the default step's error, a few percent of e at most, shrinks linearly)
    law = ContactModel(ndamp=z, fric=0.0, clamp_normal=clamp)
    mat = wdem.Material(density=2500.0, youngs_modulus=1e7, poisson_ratio=0.3)
    r = 0.01

    def scene():
        s = wdem.Scene(gravity=(0.0, 0.0, 0.0), contact=law)
        s.add_spheres([[0.0, 0.0, r * 1.001]], [r], material=mat, velocities=[[0.0, 0.0, -1.0]])
        s.add_plane(point=(0.0, 0.0, 0.0), normal=(0.0, 0.0, 1.0))
        return s

    dt = scene().build().dt * 0.01
    sim = scene().build(dt=dt)
    for _ in range(400):
        sim.step(50)
        x, v = sim.positions()[0, 2], sim.velocities()[0, 2]
        if x > r * 1.002 and v > 0.0:
            break
    else:
        raise AssertionError("the sphere never left the plane")
    assert v == pytest.approx(ContactModel.restitution(z, clamp), abs=1e-3)
    # the inverse is ill-conditioned at the clamped range's end (e = exp(-2) at NDAMP 1, where the
    # measured e may fall a rounding below it): invert inside the range only
    if v > 0.01 and not (clamp and z >= 1.0):
        assert z == pytest.approx(ContactModel.ndamp_for_restitution(v, clamp), abs=2e-3)
