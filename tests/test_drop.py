"""Paper Fig. 2: a sphere dropped from 1 m onto a fixed sphere, for several NDAMP.

Reference: the first three apex heights from the 1-D ODE of the same force law
(clamped linear spring-dashpot, eq. 3-5, the fixed sphere acting with infinite mass so
m* = m) with gravity during flight and contact (helpers.drop_apexes, scipy rtol 1e-11).
Tolerance 2% (the project's target). Each contact is resolved with 400 steps: h3 ~ e^6 magnifies
the per-contact error of e six-fold, the error is first order in dt and depends on where
touch-down falls within a step; at 100 steps per contact h3 is off by up to 3.4% over
touch-down phases (benchmarks/speed_vs_error.md). Heights are read every 80 steps, where
near the apex they change by < g (80 dt)^2 / 8 ~ 2e-8 m.
"""

import math

import numpy as np
import pytest

import wdem
from helpers import drop_apexes

R = 0.05  # [m]
G = 9.81
MAT = wdem.Material(density=2500.0, youngs_modulus=1.5e10, poisson_ratio=0.3)


@pytest.mark.parametrize("ndamp", [0.1, 0.3, 0.5])
def test_drop_bounce_heights(ndamp):
    contact = wdem.ContactModel(ndamp=ndamp)  # NORMK = 0.01 default
    scene = wdem.Scene(gravity=(0.0, 0.0, -G), contact=contact)
    gap0 = 1.0
    scene.add_spheres([[0, 0, 0], [0, 0, 2 * R + gap0]], R, material=MAT, fixed=np.array([True, False]))
    m = 4.0 / 3.0 * math.pi * R**3 * MAT.density
    kn = contact.normk * (MAT.bulk_modulus * R) ** 2 / (2 * MAT.bulk_modulus * R)
    t_c = math.pi * math.sqrt(m / kn)
    ref = drop_apexes(kn, m, ndamp, gap0, G, 3)
    sim = scene.build(dt=t_c / 400)
    apexes = []
    z_prev = sim.positions()[1, 2] - 2 * R
    rising = False
    while len(apexes) < 3 and sim.time < 5.0:
        sim.step(80)
        z = sim.positions()[1, 2] - 2 * R
        if z > z_prev:
            rising = True
        elif rising and z < z_prev:
            apexes.append(z_prev)
            rising = False
        z_prev = z
    assert len(apexes) == 3, apexes
    np.testing.assert_allclose(apexes, ref, rtol=0.02)
    assert sim.positions()[0].tolist() == [0.0, 0.0, 0.0]  # the fixed sphere never moved


def drop_phases(ndamp, phases, scheme="resolved"):
    """The Fig. 2 drop at the default step (``dt=None``), ``phases`` copies side by side with their
    first touch-down k / phases of a step later. Returns (h3, h3_ref) per copy: the third apex
    height, read exactly from the leapfrog state in the third flight, ``gap_n + v_n^2 / (2 g)``
    with ``v_n = v_{n-1/2} - g dt / 2`` (flight under constant g is an exact parabola), and the
    ODE's (helpers.drop_apexes)."""
    contact = wdem.ContactModel(ndamp=ndamp, scheme=scheme)
    m = 4.0 / 3.0 * math.pi * R**3 * MAT.density
    kn = contact.normk * (MAT.bulk_modulus * R) / 2.0

    def scene_of(gaps):
        scene = wdem.Scene(gravity=(0.0, 0.0, -G), contact=contact)
        x = 4.0 * R * np.arange(len(gaps))
        low = np.stack([x, 0 * x, 0 * x], 1)
        high = np.stack([x, 0 * x, 2 * R + np.asarray(gaps)], 1)
        scene.add_spheres(np.concatenate([low, high]), R, material=MAT,
                          fixed=np.r_[np.ones(len(gaps), bool), np.zeros(len(gaps), bool)])
        return scene

    dt = scene_of([1.0]).build().dt
    v_touch = math.sqrt(2 * G * 1.0)
    gaps = 1.0 + np.arange(phases) / phases * v_touch * dt
    sim = scene_of(gaps).build(dt=dt)
    h3 = np.full(phases, np.nan)
    bounces = np.zeros(phases, int)
    falling = np.ones(phases, bool)
    while np.isnan(h3).any() and sim.time < 5.0:
        sim.step(10)
        z = sim.positions()[phases:, 2] - 2 * R
        vz = sim.velocities()[phases:, 2]
        up = falling & (vz > 0)
        bounces += up
        falling = np.where(up, False, falling | (vz < 0))
        done = (bounces == 3) & ~falling & (z > 0) & np.isnan(h3)
        v_n = vz - 0.5 * G * sim.dt
        h3[done] = z[done] + v_n[done] ** 2 / (2 * G)
    ref = np.array([drop_apexes(kn, m, ndamp, g, G, 3)[2] for g in gaps])
    return h3, ref


@pytest.mark.parametrize("ndamp", [0.3, pytest.param(0.1, marks=pytest.mark.slow),
                                   pytest.param(0.5, marks=pytest.mark.slow)])
def test_drop_third_bounce_default_step(ndamp):
    """The resolved contact scheme at the default step (about 22 steps per contact here): the third
    apex within 2% of the ODE at every touch-down phase (the plain scheme is 12-17% off)."""
    h3, ref = drop_phases(ndamp, 4)
    np.testing.assert_allclose(h3, ref, rtol=0.02)
