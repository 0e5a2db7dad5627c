"""Resting contacts carry the weight with the static spring overlap (paper eq. 3).

Reference: at rest the dashpot must add nothing, so a sphere resting on a plane overlaps it
by d = m g / Kn with Kn = NORMK kappa r, and on a fixed sphere of the same size by
m g / (NORMK kappa r / 2). Tolerance 1e-3 relative (float64; the residual oscillation has
decayed by NDAMP = 0.7 over 200 contact periods). A dashpot that predicted the full-step
velocity from the spring force would leave 1 + NDAMP omega dt = +14% here.
"""

import math

import numpy as np
import pytest

import wdem

MAT = wdem.Material(density=2500.0, youngs_modulus=5e6, poisson_ratio=0.3)


@pytest.mark.parametrize("support", ["plane", "sphere"])
@pytest.mark.parametrize("fric", [0.0, 0.5])
def test_resting_overlap_is_static(support, fric):
    r, g = 0.01, 9.81
    contact = wdem.ContactModel(ndamp=0.7, tdamp=0.4 if fric else 0.0, fric=fric, fricr=0.01 if fric else 0.0)
    scene = wdem.Scene(gravity=(0, 0, -g), contact=contact)
    m = 4 / 3 * math.pi * r**3 * MAT.density
    if support == "plane":
        kn = contact.normk * MAT.bulk_modulus * r
        scene.add_spheres([[0, 0, r]], r, material=MAT)
        scene.add_plane()
        z_contact = 0.0
    else:
        kn = contact.normk * MAT.bulk_modulus * r / 2
        scene.add_spheres([[0, 0, 0], [0, 0, 2 * r]], r, material=MAT, fixed=np.array([True, False]))
        z_contact = r
    sim = scene.build(precision="float64")
    period = 2 * math.pi * math.sqrt(m / kn)
    sim.run(200 * period)
    d = r - (sim.positions()[-1, 2] - z_contact)
    assert d == pytest.approx(m * g / kn, rel=1e-3)
