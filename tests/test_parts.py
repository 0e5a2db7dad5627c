"""Per-part and per-pair contact laws (LS-DYNA ``*DEFINE_DE_BY_PART``), wall SLAVE sets, many walls,
and the same contact on a plane and on a mesh of that plane.

References:
- a sphere sliding without rolling on a flat surface decelerates at ``mu g`` while it slips
  (Coulomb friction ``mu m g`` against the motion; the slip ends at ``t = 2 v0 / (7 mu g)``
  when it rolls). The bed is one fixed sphere of radius 100 m: over the 4 cm slid its surface
  turns by 4e-4 rad, which changes the deceleration by 0.04% of g;
- the mixed-pair rule of ``wdem.interactions.law.mixed``: every parameter the arithmetic mean of
  the two parts' values;
- a plane and a two-triangle mesh of it touched with the same law give the same impact
  (restitution to 1e-6): the wall force is one function of the law for both.
"""

import math

import numpy as np
import pytest

import wdem
from wdem.interactions.law import mixed

G = 9.81
R = 0.01


def mats():
    a = wdem.Material(density=2500.0, youngs_modulus=5e7, poisson_ratio=0.3, name="A")
    b = wdem.Material(density=2500.0, youngs_modulus=5e7, poisson_ratio=0.3, name="B")
    return a, b


def slide_deceleration(mu_a, mu_b, override=None, law_cls="linear"):
    """Deceleration / g of a sphere of material A sliding on a fixed bed of material B."""
    a, b = mats()
    if law_cls == "linear":
        la = wdem.ContactModel(ndamp=0.5, tdamp=0.3, fric=mu_a, normk=0.05)
        lb = wdem.ContactModel(ndamp=0.5, tdamp=0.3, fric=mu_b, normk=0.05)
    else:
        la = wdem.HertzMindlin(restitution=0.3, fric=mu_a)
        lb = wdem.HertzMindlin(restitution=0.3, fric=mu_b)
    scene = wdem.Scene(gravity=(0, 0, -G), contact=la)
    rb = 100.0
    scene.add_spheres([[0.0, 0.0, -rb]], rb, material=b, fixed=np.array([True]), contact=lb)
    v0 = 0.5
    scene.add_spheres([[0.0, 0.0, R]], R, material=a, velocities=[[v0, 0.0, 0.0]], contact=la)
    if override is not None:
        scene.set_pair_contact(a, b, override)
    sim = scene.build(precision="float64", skin=0.2 * R)
    mu_ab = sim.contact_table.pairs[0][1].fric
    t_slip = 2 * v0 / (7 * mu_ab * G)
    # let the normal contact settle (a twentieth of the slip), then fit v(t) over the slip phase
    sim.step(int(0.05 * t_slip / sim.dt))
    ts, vs = [], []
    n = int(0.8 * t_slip / sim.dt / 50)
    for _ in range(50):
        sim.step(n)
        ts.append(sim.time)
        vs.append(sim.velocities()[1, 0])
    slope = np.polyfit(ts, vs, 1)[0]
    return -slope / G, mu_ab


@pytest.mark.parametrize("law", ["linear", "hertz"])
def test_sliding_on_a_bed_of_another_material(law):
    """A on B decelerates at mu_AB g, mu_AB the mean of the parts' FRIC (no override); 1% (the
    normal contact's residual oscillation after settling)."""
    dec, mu_ab = slide_deceleration(0.2, 0.6, law_cls=law)
    assert mu_ab == pytest.approx(0.4)
    assert dec == pytest.approx(mu_ab, rel=0.01)


def test_pair_override_sets_the_friction_between_two_parts():
    over = wdem.ContactModel(ndamp=0.5, tdamp=0.3, fric=0.7, normk=0.05)
    dec, mu_ab = slide_deceleration(0.2, 0.6, override=over)
    assert mu_ab == 0.7
    assert dec == pytest.approx(0.7, rel=0.01)


def test_mixed_pair_rule_is_the_mean_and_symmetric():
    a = wdem.ContactModel(ndamp=0.2, tdamp=0.1, fric=0.3, fricr=0.01, normk=0.01, sheark=0.3)
    b = wdem.ContactModel(ndamp=0.6, tdamp=0.5, fric=0.5, fricr=0.03, normk=0.03, sheark=0.5)
    m = mixed(a, b)
    assert m == mixed(b, a)
    for name in ("ndamp", "tdamp", "fric", "fricr", "normk", "sheark"):
        assert getattr(m, name) == pytest.approx(0.5 * (getattr(a, name) + getattr(b, name)))
    assert mixed(a, a) is a
    h = mixed(wdem.HertzMindlin(restitution=0.2, fric=0.3), wdem.HertzMindlin(restitution=0.6, fric=0.5))
    assert h.restitution == pytest.approx(0.4) and h.fric == pytest.approx(0.4)


def test_parts_must_share_the_law_class_and_compiled_options():
    a, b = mats()
    scene = wdem.Scene(contact=wdem.ContactModel(fric=0.3))
    with pytest.raises(TypeError, match="one contact-law class"):
        scene.add_spheres([[0, 0, 0]], R, material=a, contact=wdem.HertzMindlin(restitution=0.5, fric=0.3))
    with pytest.raises(ValueError, match="clamp_normal"):
        scene.add_spheres([[0, 0, 0]], R, material=a, contact=wdem.ContactModel(fric=0.3, clamp_normal=False))
    scene.add_spheres([[0, 0, 0]], R, material=a, contact=wdem.ContactModel(fric=0.4))
    with pytest.raises(ValueError, match="already has the contact law"):
        scene.add_spheres([[1, 0, 0]], R, material=a, contact=wdem.ContactModel(fric=0.5))


def test_planes_use_each_parts_own_law():
    """Two spheres of different parts sliding on one plane: mu_A g and mu_B g (1%)."""
    a, b = mats()
    la = wdem.ContactModel(ndamp=0.5, tdamp=0.3, fric=0.2, normk=0.05)
    lb = wdem.ContactModel(ndamp=0.5, tdamp=0.3, fric=0.5, normk=0.05)
    scene = wdem.Scene(gravity=(0, 0, -G), contact=la)
    v0 = 0.5
    scene.add_spheres([[0, 0, R]], R, material=a, velocities=[[v0, 0, 0]], contact=la)
    scene.add_spheres([[0, 1.0, R]], R, material=b, velocities=[[v0, 0, 0]], contact=lb)
    scene.add_plane((0, 0, 0), (0, 0, 1))
    sim = scene.build(precision="float64")
    t_slip = 2 * v0 / (7 * 0.5 * G)
    sim.step(int(0.05 * t_slip / sim.dt))
    ts, vs = [], []
    for _ in range(40):
        sim.step(int(0.8 * t_slip / sim.dt / 40))
        ts.append(sim.time)
        vs.append(sim.velocities()[:, 0].copy())
    slopes = np.polyfit(ts, np.array(vs), 1)[0]
    np.testing.assert_allclose(-slopes / G, [0.2, 0.5], rtol=0.01)


def _floor(z=0.0, half=0.2):
    v = np.array([[-half, -half, z], [half, -half, z], [half, half, z], [-half, half, z]])
    return v, np.array([[0, 1, 2], [0, 2, 3]])


@pytest.mark.parametrize("by", ["material", "ids"])
def test_wall_coupled_with_one_part_lets_the_other_pass(by):
    a, b = mats()
    law = wdem.ContactModel(ndamp=0.5)
    scene = wdem.Scene(gravity=(0, 0, -G), contact=law)
    ia = scene.add_spheres([[0, 0, 2 * R]], R, material=a)
    scene.add_spheres([[0.05, 0, 2 * R]], R, material=b)
    spheres = a if by == "material" else ia
    scene.add_mesh(_floor(), coupling=wdem.SurfaceCoupling(damp=0.5, spheres=spheres))
    sim = scene.build()
    sim.run(0.3)
    z = sim.positions()[:, 2]
    assert abs(z[0] - R) < 0.05 * R  # A rests on the floor
    assert z[1] < -0.2  # B fell through it


def test_wall_slave_set_by_ids_is_checked():
    a, _ = mats()
    scene = wdem.Scene()
    scene.add_spheres([[0, 0, 2 * R]], R, material=a)
    scene.add_mesh(_floor(), coupling=wdem.SurfaceCoupling(spheres=[3]))
    with pytest.raises(ValueError, match="names sphere 3"):
        scene.build()
    with pytest.raises(TypeError, match="sphere ids"):
        wdem.SurfaceCoupling(spheres=[0.5])


LAWS = {
    "linear clamped": wdem.ContactModel(ndamp=0.7),
    "linear unclamped": wdem.ContactModel(ndamp=0.7, clamp_normal=False),
    "linear absolute": wdem.ContactModel(ndamp=0.3, normk=-2000.0),
    "linear friction rolling": wdem.ContactModel(ndamp=0.3, tdamp=0.2, fric=0.4, fricr=0.05),
    "hertz": wdem.HertzMindlin(restitution=0.4, fric=0.0),
    "hertz clamped friction": wdem.HertzMindlin(restitution=0.4, fric=0.4, clamp_normal=True),
}


def _impact(law, on_mesh: bool) -> float:
    mat = wdem.Material(density=2500.0, youngs_modulus=5e7, poisson_ratio=0.3)
    scene = wdem.Scene(gravity=(0, 0, 0), contact=law)
    spin = [[0, 0, 0]] if not law.rotational else [[0, 20.0, 0]]
    scene.add_spheres([[0, 0, R + 1e-5]], R, material=mat, velocities=[[0.1, 0, -0.5]],
                      angular_velocities=spin if law.rotational else None)
    if on_mesh:
        scene.add_mesh(_floor(), coupling=wdem.SurfaceCoupling(contact=law))
    else:
        scene.add_plane((0, 0, 0), (0, 0, 1))
    sim = scene.build(precision="float64", dt=2e-6)
    sim.step(4000)
    return sim.velocities()[0], sim.angular_velocities()[0]


# two of the linear cases are heavy (about 10 s each on 2 cores): --runslow; CI runs the other four
@pytest.mark.parametrize("name", [pytest.param(n, marks=pytest.mark.slow) if n in ("linear unclamped", "linear absolute")
                                  else n for n in LAWS])
def test_plane_and_mesh_give_the_same_impact(name):
    """Rebound velocity and spin on a plane and on a two-triangle mesh of it agree to 1e-6
    (relative to the impact speed; float64)."""
    law = LAWS[name]
    vp, wp_ = _impact(law, False)
    vm, wm = _impact(law, True)
    e_plane = vp[2] / 0.5
    assert 0.0 < e_plane < 1.0 + 1e-9
    assert vm[2] / 0.5 == pytest.approx(e_plane, abs=1e-6)
    np.testing.assert_allclose(vm, vp, atol=1e-6 * 0.5)
    np.testing.assert_allclose(wm * R, wp_ * R, atol=1e-6 * 0.5)


def test_unclamped_linear_mesh_restitution_is_the_textbook_value():
    """NDAMP 0.7 without the clamp: e = exp(-pi z / sqrt(1 - z^2)) = 0.0460 on a mesh too (the
    mesh used to hard-wire the clamp: 0.21). Tolerance 2% of e: the default-size step here
    (1/200 of the contact) leaves a first-order error of that order for this heavy damping."""
    law = LAWS["linear unclamped"]
    v, _ = _impact(law, True)
    assert v[2] / 0.5 == pytest.approx(law.normal_restitution(), rel=0.02)


@pytest.mark.slow  # heavy (about 10 s or more on 2 cores); per-wall couplings run in CI in test_wall_coupled_with_one_part_lets_the_other_pass
def test_sixty_four_mesh_walls():
    """64 separate floor tiles, one sphere resting on each: every sphere is held by its own
    tile at the static overlap m g / K_n (1%)."""
    mat = wdem.Material(density=2500.0, youngs_modulus=5e7, poisson_ratio=0.3)
    law = wdem.ContactModel(ndamp=0.5, normk=-2000.0)
    scene = wdem.Scene(gravity=(0, 0, -G), contact=law)
    centres = []
    for k in range(64):
        cx, cy = 0.05 * (k % 8), 0.05 * (k // 8)
        v, f = _floor(0.0, 0.02)
        scene.add_mesh((v + [cx, cy, 0], f), coupling=wdem.SurfaceCoupling(damp=0.5), name=f"tile{k}")
        centres.append([cx, cy, R])
    scene.add_spheres(centres, R, material=mat)
    sim = scene.build()
    sim.run(0.3)
    m = 4 / 3 * math.pi * R**3 * 2500.0
    overlap = R - sim.positions()[:, 2]
    np.testing.assert_allclose(overlap, m * G / 2000.0, rtol=0.01)
    loads = [sim.wall_load(k).force[2] for k in range(64)]
    np.testing.assert_allclose(loads, -m * G, rtol=0.01)


def test_two_material_drum_with_per_part_friction():
    """The drum mixer (paper Fig. 11) with clay and sand as parts of friction 0.3 and 0.8: the
    kernels read three laws (clay-clay 0.3, sand-sand 0.8, clay-sand the mean 0.55), and the
    turning drum carries the bed up its rising side: the bed's centre of mass moves by more than
    a tenth of a sphere diameter during the spin-up (it stays put in a resting drum)."""
    import importlib.util
    from pathlib import Path

    path = Path(__file__).resolve().parents[1] / "examples" / "drum_mixer.py"
    spec = importlib.util.spec_from_file_location("drum_mixer", path)
    drum = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(drum)
    omega = math.sqrt(0.05 * G / drum.DRUM_R)
    sim, is_clay = drum.build(omega, 0.1, 0.25, "cpu", fric=(0.3, 0.8))
    frics = sorted({round(law.fric, 6) for row in sim.contact_table.pairs for law in row})
    assert frics == [0.3, 0.55, 0.8]
    assert sim.n_parts == 2
    sim.run(0.1)
    x0 = sim.positions()[:, [0, 2]].mean(axis=0)
    sim.run(0.5)
    x1 = sim.positions()[:, [0, 2]].mean(axis=0)
    assert np.all(np.isfinite(sim.positions()))
    assert np.linalg.norm(x1 - x0) > 0.1 * drum.D


def test_bad_input_to_the_new_api_gets_clear_errors():
    """Every new entry point refuses bad input with a message naming what to change."""
    a, b = mats()
    law = wdem.ContactModel(fric=0.3)
    with pytest.raises(ValueError, match="not both"):
        wdem.SurfaceCoupling(contact=law, fric_s=0.3)
    with pytest.raises(TypeError, match="contact law"):
        wdem.SurfaceCoupling(contact="linear")
    with pytest.raises(ValueError, match="perimeter mode"):
        wdem.SurfaceCoupling(contact=law, mode="node_to_surface")
    with pytest.raises(ValueError, match="restitution must lie in"):
        wdem.HertzMindlin(restitution=0.0, fric=0.3)
    with pytest.raises(ValueError, match="tdamp"):
        wdem.HertzMindlin(restitution=0.5, fric=0.3, tdamp=2.0)
    with pytest.raises(TypeError, match="unexpected keyword"):
        wdem.HertzMindlin(restitution=0.5, fric=0.3, ndamp=0.2)
    scene = wdem.Scene(contact=law)
    with pytest.raises(TypeError, match="contact law"):
        scene.add_spheres([[0, 0, 0]], R, material=a, contact=0.3)
    with pytest.raises(TypeError, match="contact law"):
        scene.set_pair_contact(a, b, "mean")
    with pytest.raises(TypeError, match="contact law"):
        wdem.Scene(contact=0.3)
    scene.add_spheres([[0, 0, R]], R, material=a)
    sim = scene.build()
    with pytest.raises(ValueError, match="block_dim"):
        sim.set_launch(block_dim=0)
    with pytest.raises(TypeError, match="fast_math"):
        sim.set_launch(fast_math="no")
    with pytest.raises(ValueError, match="steps"):
        sim.restore_steps(-1)


def test_equal_materials_are_one_part_and_two_laws_for_it_are_refused():
    """Materials compare by value: a second, equal-valued Material is the same part (one law per
    part), so giving it a different law must be refused instead of silently re-lawing the spheres
    added before (or being ignored); different names make two parts with their own laws."""
    def mat(name=""):
        return wdem.Material(density=2500.0, youngs_modulus=5e7, poisson_ratio=0.3, name=name)

    scene_law = wdem.ContactModel(fric=0.3)
    other = wdem.ContactModel(fric=0.6)
    # spheres first with the scene's law (implicitly), then an equal material with another law
    scene = wdem.Scene(contact=scene_law)
    scene.add_spheres([[0, 0, R]], R, material=mat())
    with pytest.raises(ValueError, match="different name="):
        scene.add_spheres([[0.1, 0, R]], R, material=mat(), contact=other)
    # a law first, then an equal material with a different law
    scene = wdem.Scene(contact=scene_law)
    scene.add_spheres([[0, 0, R]], R, material=mat(), contact=other)
    with pytest.raises(ValueError, match="equal-valued Material"):
        scene.add_spheres([[0.1, 0, R]], R, material=mat(), contact=wdem.ContactModel(fric=0.9))
    # what stays allowed: the same law again, no law (the part's law), the scene's own law for a
    # part that has none, and two laws on materials with different names (two parts)
    scene.add_spheres([[0.2, 0, R]], R, material=mat(), contact=wdem.ContactModel(fric=0.6))
    scene.add_spheres([[0.3, 0, R]], R, material=mat())
    scene2 = wdem.Scene(contact=scene_law)
    scene2.add_spheres([[0, 0, R]], R, material=mat())
    scene2.add_spheres([[0.1, 0, R]], R, material=mat(), contact=wdem.ContactModel(fric=0.3))
    scene3 = wdem.Scene(contact=scene_law)
    scene3.add_spheres([[0, 0, R]], R, material=mat("a"))
    scene3.add_spheres([[0.1, 0, R]], R, material=mat("b"), contact=other)
    assert len(scene3.materials) == 2 and scene3.part_contacts == {1: other}
    # a law given to a registered material without spheres yet (set_pair_contact registers it)
    scene4 = wdem.Scene(contact=scene_law)
    scene4.set_pair_contact(mat("a"), mat("b"), other)
    scene4.add_spheres([[0, 0, R]], R, material=mat("a"), contact=other)
    assert scene4.part_contacts == {0: other}
