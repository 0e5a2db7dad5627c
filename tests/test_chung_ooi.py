"""Chung & Ooi (2011) benchmark impacts with spin.

Test 6: a sphere spinning at w0 about a horizontal axis hits a rigid plane with normal
speed vn and no tangential velocity. Test 7: two identical spheres collide head on with
speeds +-vn while spinning about the same axis perpendicular to the line of centres.

Reference (rigid-body impulse theory, Chung & Ooi 2011 eqs. for the gross-sliding
regime): while the contact point slides throughout the impact the tangential impulse
is FRIC times the normal impulse, J_n = m* (1 + e) v_rel,n. For a solid sphere
(I = 2/5 m r^2):
  sphere on plane (test 6): vt' = FRIC (1 + e) vn,  w' = w0 - 5 FRIC (1 + e) vn / (2 r);
  two spheres (test 7), same-sense spin w0 (the contact points slide at 2 w0 r):
      each vt' = FRIC (1 + e) vn, w' = w0 - 5 FRIC (1 + e) vn / (2 r) (opposite directions);
  two spheres spinning in opposite senses: the contact points move together, no slip,
      velocities and spins are unchanged apart from the normal rebound.
Gross sliding holds when w0 r > 7/2 FRIC (1 + e) vn (all cases below have margin >= 4x).
e is the normal law's restitution (NDAMP = 0: e = 1). Tolerance 2% (the project's target).
Material and sizes after Chung & Ooi (aluminium oxide: E = 3.8e11 Pa, nu = 0.23,
rho = 4000 kg/m^3, r = 2.55 mm; their friction 0.092).
"""

import math

import numpy as np
import pytest

import wdem

R = 2.55e-3
MAT = wdem.Material(density=4000.0, youngs_modulus=3.8e11, poisson_ratio=0.23)
MU = 0.092
VN = 0.2


def build(spins, velocities, positions, plane=False):
    contact = wdem.ContactModel(ndamp=0.0, tdamp=0.0, fric=MU)
    scene = wdem.Scene(gravity=(0.0, 0.0, 0.0), contact=contact)
    scene.add_spheres(positions, R, material=MAT, velocities=velocities, angular_velocities=spins)
    if plane:
        scene.add_plane((0, 0, 0), (0, 0, 1))
    kn = contact.normk * MAT.bulk_modulus * R / (1.0 if plane else 2.0)
    m = 4.0 / 3.0 * math.pi * R**3 * MAT.density
    t_c = math.pi * math.sqrt((m if plane else m / 2) / kn)
    return scene.build(dt=t_c / 400, precision="float64"), t_c


@pytest.mark.parametrize("w0", [100.0, 300.0, 1000.0])
def test6_spinning_sphere_on_plane(w0):
    sim, t_c = build([[0.0, w0, 0.0]], [[0.0, 0.0, -VN]], [[0.0, 0.0, R + 1e-6]], plane=True)
    sim.step(int(3 * t_c / sim.dt))
    v, w = sim.velocities()[0], sim.angular_velocities()[0]
    e = 1.0
    assert v[2] == pytest.approx(e * VN, rel=0.02)
    # spin +y: the bottom contact point moves at w x (-r z) = -w r x, friction pushes +x
    vt_ref = MU * (1 + e) * VN
    assert v[0] == pytest.approx(vt_ref, rel=0.02)
    assert w[1] == pytest.approx(w0 - 5 * MU * (1 + e) * VN / (2 * R), rel=0.02)
    assert abs(v[1]) < 1e-9 and abs(w[0]) < 1e-9 and abs(w[2]) < 1e-9


@pytest.mark.parametrize("w0", [100.0, 300.0, 1000.0])
def test7_two_spheres_same_sense_spin(w0):
    pos = [[-R - 1e-6, 0, 0], [R + 1e-6, 0, 0]]
    sim, t_c = build([[0, 0, w0], [0, 0, w0]], [[VN, 0, 0], [-VN, 0, 0]], pos)
    sim.step(int(3 * t_c / sim.dt))
    v, w = sim.velocities(), sim.angular_velocities()
    e = 1.0
    np.testing.assert_allclose(v[:, 0], [-e * VN, e * VN], rtol=0.02)
    # sphere 0's contact point (+r x) moves at w0 r y, sphere 1's (-r x) at -w0 r y:
    # friction on sphere 0 acts along -y, on sphere 1 along +y
    dv = MU * (1 + e) * VN
    np.testing.assert_allclose(v[:, 1], [-dv, dv], rtol=0.02)
    np.testing.assert_allclose(w[:, 2], w0 - 5 * dv / (2 * R), rtol=0.02)


def test7_two_spheres_opposite_sense_spin():
    w0 = 300.0
    pos = [[-R - 1e-6, 0, 0], [R + 1e-6, 0, 0]]
    sim, t_c = build([[0, 0, w0], [0, 0, -w0]], [[VN, 0, 0], [-VN, 0, 0]], pos)
    sim.step(int(3 * t_c / sim.dt))
    v, w = sim.velocities(), sim.angular_velocities()
    np.testing.assert_allclose(v[:, 0], [-VN, VN], rtol=0.02)
    assert np.all(np.abs(v[:, 1]) < 1e-6 * VN)
    np.testing.assert_allclose(w[:, 2], [w0, -w0], rtol=1e-6)
