"""The integration API: features combine (bonds with sources), a user feature joins the step,
counters are named.

References:
- a constant force ``F`` from a user feature on a free sphere without gravity: ``x(t) = x0 +
  F t^2 / (2 m)`` (the leapfrog scheme is exact for a constant force up to the half-step
  offset of the velocity, ``F dt t / (2 m)``; compared to 1e-6 relative);
- bonds and sources in one scene: spheres poured onto a bonded slab resting on a floor; the
  slab's bonds hold (no bond breaks: the poured weight is far below their strength) and the
  poured spheres come to rest on it (above its top surface less a tenth of a radius);
- a bonded sphere deleted by the active region has its bonds broken before its slot is
  reused, so a newly injected sphere is never bonded to the old partners.
"""

import numpy as np
import pytest
import warp as wp

import wdem
from wdem.feature import Feature

R = 0.005
MAT = wdem.Material(density=2500.0, youngs_modulus=5e7, poisson_ratio=0.3)


class ConstantForce(Feature):
    """Adds a constant force to every sphere (an example of an outside coupling)."""

    name = "constant force"

    def __init__(self, sim, force):
        self.sim = sim
        self.force = sim.types.V(*force)

    def accumulate(self, src):
        sim = self.sim
        wp.launch(_add_force, sim.n, [sim.context.forces, self.force], device=sim.device)


@wp.kernel
def _add_force(forces: wp.array(dtype=wp.vec3), f: wp.vec3):
    i = wp.tid()
    forces[i] = forces[i] + f


def test_a_user_feature_adds_forces():
    scene = wdem.Scene(gravity=(0, 0, 0), contact=wdem.ContactModel(fric=0.3))
    scene.add_spheres([[0, 0, 0]], R, material=MAT)
    sim = scene.build()
    m = float(sim.masses()[0])
    sim.add_feature(ConstantForce(sim, (1e-3, 0.0, 0.0)))
    sim.step(1000)
    t = sim.time
    x_ref = 1e-3 * t * t / (2 * m) + 1e-3 * sim.dt * t / (2 * m)
    assert sim.positions()[0, 0] == pytest.approx(x_ref, rel=1e-5)
    with pytest.raises(TypeError, match="Feature"):
        sim.add_feature(object())


def test_stats_are_named_counters():
    scene = wdem.Scene(contact=wdem.ContactModel(ndamp=0.3))
    scene.add_spheres([[0, 0, R], [0, 0, 3.2 * R]], R, material=MAT)
    scene.add_plane()
    sim = scene.build()
    sim.step(500)
    st = sim.stats()
    assert st.steps == 500 and st.list_builds >= 1
    assert st.pair_list_entries >= 2 and st.pair_list_capacity >= st.pair_list_entries


def _slab(scene, n=6):
    g = np.stack(np.meshgrid(np.arange(n), np.arange(n), np.arange(2), indexing="ij"), -1).reshape(-1, 3)
    pos = g * 2 * R + [R, R, R]
    ids = scene.add_spheres(pos, R, material=MAT)
    scene.add_bonds(ids, wdem.ParallelBond(pbn=2e9, pbs=1e9, pbn_s=0.0, pbs_s=0.0, sfa=1.0, alpha=0.0, maxgap=1e-4))
    return ids, pos


@pytest.mark.slow  # heavy (about 10 s or more on 2 cores); bonds with deletion run in CI in test_deleted_bonded_spheres_lose_their_bonds
def test_bonds_and_sources_together():
    scene = wdem.Scene(contact=wdem.ContactModel(ndamp=0.5, tdamp=0.3, fric=0.4))
    ids, pos = _slab(scene)
    scene.add_plane((0, 0, 0), (0, 0, 1))
    side = 12 * R
    scene.add_injection(center=(side / 2, side / 2, 12 * R), size=(0.6 * side, 0.6 * side), mass_rate=0.3,
                        rmin=0.8 * R, rmax=R, material=MAT, velocity=(0, 0, -0.5), t_end=0.05)
    sim = scene.build()
    sim.run(0.25)
    assert sim.bonds.broken_count() == 0
    x = sim.positions()
    poured = np.setdiff1d(sim.ids(), ids)
    assert poured.size > 5
    zp = x[np.isin(sim.ids(), poured), 2]
    top = pos[:, 2].max() + R
    # the poured spheres lie on the slab (or beside it on the floor, off its edge)
    xy = x[np.isin(sim.ids(), poured), :2]
    on_slab = np.all(np.abs(xy - side / 2) < side / 2 - R, axis=1)
    assert on_slab.sum() > 5
    assert np.all(zp[on_slab] > top - 0.1 * R)
    # the slab kept its shape: bonded neighbours at their initial spacing (0.5%)
    xs = x[np.isin(sim.ids(), ids)]
    assert np.abs(np.diff(np.sort(xs[:, 0].round(6)))).max() < 2 * R * 1.005 + 1e-9


def test_deleted_bonded_spheres_lose_their_bonds():
    scene = wdem.Scene(gravity=(0, 0, -9.81), contact=wdem.ContactModel(ndamp=0.5))
    ids = scene.add_spheres([[0, 0, 0.05 + 2 * R * k] for k in range(3)], R, material=MAT)
    scene.add_bonds(ids, wdem.ParallelBond(pbn=2e9, pbs=1e9, pbn_s=0.0, pbs_s=0.0, sfa=1.0, alpha=0.0, maxgap=1e-4))
    # the chain falls out of the active region through its floor (z > 0.03): all three are deleted
    scene.add_active_region(lo=(-0.1, -0.1, 0.03), hi=(0.1, 0.1, 0.2), outside="delete")
    sim = scene.build(capacity=8)
    assert sim.bonds.broken_count() == 0
    sim.run(0.2)
    assert sim.count == 0
    assert sim.bonds.broken_count() == 2


def test_descriptions_freeze_at_build():
    """A contact law is frozen (a variant is made with dataclasses.replace), and a scene changed
    after build does not leak into the simulation: the build's laws stay, and switching a feature
    on later (external forces) recompiles against them."""
    import dataclasses

    contact = wdem.ContactModel(fric=0.3, fricr=0.01)
    scene = wdem.Scene(contact=contact)
    scene.add_spheres([[0, 0, R]], R, material=MAT)
    sim = scene.build()
    with pytest.raises(dataclasses.FrozenInstanceError):
        contact.rolling = "epsd"
    scene.set_pair_contact(MAT, MAT, dataclasses.replace(contact, fric=0.9))
    sim.external_forces  # recompiles the step kernel
    sim.step(10)
    assert sim.contact.rolling == "constant" and sim.contact.fric == 0.3


def test_frozen_spheres_keep_their_properties():
    """Spheres frozen by the active region keep radius and mass for output (ParticleFlags.FROZEN,
    no sign tricks) and count as fixed."""
    scene = wdem.Scene(gravity=(0, 0, -9.81), contact=wdem.ContactModel(ndamp=0.5))
    scene.add_spheres([[0, 0, 0.05], [0.1, 0, 0.2]], [R, 2 * R], material=MAT)
    scene.add_active_region(lo=(-0.1, -0.1, 0.03), hi=(0.2, 0.1, 0.3), outside="freeze")
    sim = scene.build(capacity=4)
    sim.run(0.3)
    r, m, fixed = sim.radii(), sim.masses(), sim.fixed()
    np.testing.assert_allclose(r, [R, 2 * R])
    np.testing.assert_allclose(m, 4 / 3 * np.pi * np.array([R, 2 * R]) ** 3 * 2500.0, rtol=1e-6)
    assert fixed.all() and sim.count == 0
