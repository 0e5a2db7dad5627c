"""Health checks (wdem.health): set-ups that would otherwise run to the end and return
plausible-looking garbage are reported, and sound ones are not.

Each case is one of the faults a new user meets (too large a time step, spheres inside walls or
inside each other, a heavy soft sphere, a missing GPU). The references are physical: a
dissipative system's mechanical energy cannot rise, a sphere's centre never lies behind the
plane that holds it up, the static overlap of a linear spring is ``m g / K_n``.
"""

import warnings

import numpy as np
import pytest
import warp as wp

import wdem
from wdem.health import HealthError, HealthWarning

GLASS = dict(density=2500.0, youngs_modulus=1e8, poisson_ratio=0.3)


def lattice_bed(n=6, r=0.01):
    g = np.stack(np.meshgrid(*[np.arange(n)] * 3, indexing="ij"), -1).reshape(-1, 3)
    return g * (2.05 * r) + 1.05 * r


def bed_scene(n=6):
    sc = wdem.Scene(contact=wdem.ContactModel(ndamp=0.3, fric=0.3))
    sc.add_spheres(lattice_bed(n), 0.01, wdem.Material(**GLASS))
    sc.add_plane((0, 0, 0), (0, 0, 1))
    return sc


def one_sphere(z, r=0.01, normk=0.01, E=1e8, plane=True):
    sc = wdem.Scene(contact=wdem.ContactModel(ndamp=0.3, fric=0.3, normk=normk))
    sc.add_spheres(np.array([[0.0, 0.0, z]]), r, wdem.Material(density=2500.0, youngs_modulus=E, poisson_ratio=0.3))
    if plane:
        sc.add_plane((0, 0, 0), (0, 0, 1))
    return sc


def build_quiet(sc, **kw):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return sc.build(**kw)


def test_sound_bed_has_no_findings():
    # a bed falling onto its floor and coming to rest: energy only falls, overlaps stay ~1e-3 r
    with warnings.catch_warnings():
        warnings.simplefilter("error", HealthWarning)
        sim = bed_scene().build(checks="raise")
        sim.run(0.3)
    assert sim.health.findings == []
    assert sim.max_overlap() < 0.05


@pytest.mark.parametrize("factor", [10.0, 100.0])
def test_time_step_far_above_critical_is_caught(factor):
    # dt = 10x / 100x the critical estimate pumps energy into the contacts: the bed explodes
    # (kinetic energies 1e2 - 1e4 times too high); nothing else in the scene adds energy
    dt_crit = build_quiet(bed_scene(), checks="off").dt_critical
    with pytest.warns(UserWarning, match="exceeds the critical"):
        sim = bed_scene().build(dt=factor * dt_crit, checks="raise")
    with pytest.raises(HealthError, match=r"energy rose .* dt too large .* x the critical"):
        sim.run(0.3)
    # the same with the default policy: a warning, and the finding is kept
    sim = build_quiet(bed_scene(), dt=factor * dt_crit)
    with pytest.warns(HealthWarning, match="mechanical energy rose"):
        sim.run(0.3)
    assert "energy" in [f.kind for f in sim.health.findings]


def test_sphere_below_plane_is_reported_at_build():
    # 5 radii behind the floor: the penalty spring would shoot it out at several m/s
    with pytest.warns(HealthWarning, match=r"centre behind a plane \(the first: sphere 0\)"):
        sim = one_sphere(-0.05).build()
    assert {"inside_wall", "initial_overlap"} <= {f.kind for f in sim.health.findings}
    # half buried: an initial overlap of 0.5 r with plane 0, pointing to resolve_overlaps
    with pytest.warns(HealthWarning, match=r"sphere 0 and plane 0, by 0\.5.*resolve_overlaps"):
        one_sphere(0.005).build()


def test_deep_pair_overlap_is_reported_and_resolved():
    sc = wdem.Scene(contact=wdem.ContactModel(ndamp=0.3, fric=0.3))
    sc.add_spheres(np.array([[0.0, 0.0, 0.1], [0.0, 0.0, 0.101]]), 0.01, wdem.Material(**GLASS))
    sc.gravity = (0.0, 0.0, 0.0)
    with pytest.warns(HealthWarning, match=r"sphere 0 and sphere 1, by 1\.9.*resolve_overlaps"):
        sim = sc.build(checks="raise")
    sim.resolve_overlaps()
    sim.run(0.01)  # relaxed: no run-time finding (checks="raise" would raise)
    assert [f.kind for f in sim.health.findings] == ["initial_overlap"]


def test_coincident_spheres_are_an_error_naming_them():
    sc = wdem.Scene(contact=wdem.ContactModel(ndamp=0.3, fric=0.3))
    sc.add_spheres(np.array([[0.0, 0.0, 0.1], [0.0, 0.5, 0.1], [0.0, 0.0, 0.1]]), 0.01, wdem.Material(**GLASS))
    with pytest.raises(ValueError, match=r"spheres (0|2) and (0|2) are at the same position"):
        sc.build(checks="off")


def test_heavy_soft_sphere_is_caught_and_the_hint_works():
    # r = 1 m, E = 5e6 Pa, default NORMK 0.01: K_n = NORMK kappa r = 4.2e4 N/m against a weight of
    # 1.03e5 N: the static overlap m g / K_n = 2.5 r, so it sinks through the floor
    sc = one_sphere(1.0, r=1.0, E=5e6)
    with pytest.warns(HealthWarning, match=r"overlap of about 2\.4\d of their radius.*normk=2\.4"):
        sim = sc.build(checks="raise")
    with pytest.raises(HealthError, match=r"behind plane 0"):
        sim.run(1.0)
    hint = float(sim.health.findings[0].message.split("normk=")[1].split(")")[0])
    # the suggested NORMK: at rest, overlap m g / K_n within 1% of the radius (plus rounding)
    sim = one_sphere(1.0, r=1.0, E=5e6, normk=hint).build(checks="raise")
    sim.run(3.0)
    overlap = 1.0 - sim.positions()[0, 2]
    assert 0.0 < overlap <= 0.0101


def test_deep_overlap_during_a_run_names_the_deepest_sphere():
    # two spheres of E = 5e6 Pa on a floor, default NORMK: the static overlap m g / K_n grows with r^2
    # (m ~ r^3, K_n ~ r): 2.5 r for r = 1 m (sinks), 0.025 r for r = 0.1 m (rests). The survey counts the
    # spheres beyond overlap_limit (30% of the radius) on the device and only then reads the per-sphere
    # overlaps: the finding names the large sphere (index 1) and the floor, with a count of 1
    sc = wdem.Scene(contact=wdem.ContactModel(ndamp=0.3, fric=0.3))
    mat = wdem.Material(density=2500.0, youngs_modulus=5e6, poisson_ratio=0.3)
    sc.add_spheres(np.array([[5.0, 0.0, 0.1], [0.0, 0.0, 1.0]]), np.array([0.1, 1.0]), mat)
    sc.add_plane((0, 0, 0), (0, 0, 1))
    sim = build_quiet(sc)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        sim.run(0.4)
    deep = [f for f in sim.health.findings if f.kind == "overlap"]
    assert deep, [f.kind for f in sim.health.findings]
    f = deep[0]
    assert f.spheres == (1,) and f.value > sim.health.overlap_limit
    assert "sphere 1 overlaps plane 0" in f.message and "(1 spheres beyond" in f.message


def test_sphere_through_a_mesh_floor_is_caught():
    trimesh = pytest.importorskip("trimesh")
    floor = trimesh.Trimesh(vertices=[[-2, -2, 0], [2, -2, 0], [2, 2, 0], [-2, 2, 0]], faces=[[0, 1, 2], [0, 2, 3]])
    sc = wdem.Scene(contact=wdem.ContactModel(ndamp=0.3, fric=0.3))  # the heavy soft sphere, off the diagonal
    sc.add_spheres(np.array([[0.5, -0.3, 1.0]]), 1.0, wdem.Material(density=2500.0, youngs_modulus=5e6,
                                                                      poisson_ratio=0.3))
    sc.add_mesh(floor)
    sim = build_quiet(sc, checks="warn")
    sim.health.every = 2  # a survey every other step: it sinks through within a few steps of 0.1 s
    with pytest.warns(HealthWarning, match=r"passed through a mesh wall .* sphere 0 through mesh wall 0"):
        for _ in range(20):
            sim.step(2)
    assert sim.positions()[0, 2] < 0.0  # it really went through (no contact holds it any more)


def test_spheres_leaving_the_scene_are_reported():
    sc = one_sphere(0.5, plane=False)  # no floor: it falls for ever
    sim = sc.build()
    with pytest.warns(HealthWarning, match=r"left the region around the scene's objects"):
        sim.run(1.0)


def test_a_sphere_dropped_onto_a_floor_stays_inside_the_monitored_region():
    # the floor (a plane, infinite) bounds the scene too: a sphere dropped from 25 radii rebounds
    # below its start height (a damped contact, e < 1), so it never leaves [floor, start] and
    # "raise" must stay silent through the fall and the bounces
    sc = one_sphere(0.25)
    sim = sc.build(checks="raise")
    sim.run(0.6)  # the fall takes 0.22 s, then bounces
    assert 0.0 < sim.positions()[0, 2] < 0.25


def test_off_and_bad_policy():
    sim = one_sphere(-0.05).build(checks="off")
    sim.run(0.01)
    assert sim.health.findings == []
    with pytest.raises(ValueError, match="checks must be one of"):
        one_sphere(0.5).build(checks="loud")


@pytest.mark.skipif(wp.is_cuda_available(), reason="this machine has a GPU")
def test_missing_cuda_device_says_what_to_pass():
    with pytest.raises(ValueError, match=r"'cuda:0' is not available .* pass device='cpu'"):
        one_sphere(0.5).build(device="cuda:0")
