"""Rolling resistance: a sphere rolling on a plane decelerates uniformly (paper 2.2).

Reference: rolling without slip, with a resisting torque M = FRICR F_n R* (R* = r against a
wall, F_n = m g), I = 2/5 m r^2: the speed falls linearly, dv/dt = -M r / (I + m r^2)
= -(5/7) FRICR g, so v(t) = v0 - (5/7) FRICR g t until it stops at t_s = 7 v0 / (5 FRICR g).
Both models reach this: the constant-torque one at once, EPSD once its rolling spring is
mobilised (after a rotation of F_n / (2.25 K_n FRICR r) ~ 1e-4 rad here). Tolerance 2%:
the normal overlap's settling adds < 0.5% to F_n on average, dt resolves t_s in ~1e4 steps.
"""

import math

import numpy as np
import pytest

import wdem

MAT = wdem.Material(density=2500.0, youngs_modulus=5e6, poisson_ratio=0.3)


@pytest.mark.parametrize("model", ["constant", "epsd"])
def test_rolling_sphere_decelerates(model):
    r, v0, fricr, g = 0.01, 0.2, 0.1, 9.81
    contact = wdem.ContactModel(ndamp=0.7, tdamp=0.3, fric=0.8, fricr=fricr, normk=1.0, rolling=model)
    scene = wdem.Scene(gravity=(0, 0, -g), contact=contact)
    m = 4 / 3 * math.pi * r**3 * MAT.density
    kn = contact.normk * MAT.bulk_modulus * r
    z0 = r - m * g / kn  # resting overlap
    scene.add_spheres([[0, 0, z0]], r, material=MAT, velocities=[[v0, 0, 0]], angular_velocities=[[0, v0 / r, 0]])
    scene.add_plane()
    sim = scene.build(precision="float64")
    t_stop = 7 * v0 / (5 * fricr * g)
    sim.run(0.5 * t_stop)
    v = sim.velocities()[0]
    assert v[0] == pytest.approx(v0 - 5 / 7 * fricr * g * sim.time, rel=0.02)
    assert sim.angular_velocities()[0, 1] * r == pytest.approx(v[0], rel=0.02)  # still rolling, not sliding
    sim.run(0.7 * t_stop)  # past the stop
    assert abs(sim.velocities()[0, 0]) < 0.01 * v0
    x_stop = v0 * v0 / (2 * 5 / 7 * fricr * g)
    assert sim.positions()[0, 0] == pytest.approx(x_stop, rel=0.02)
