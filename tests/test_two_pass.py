"""The two-pass step (``Scene.build(two_pass=True)``, wdem.step): the resolved contact scheme's
common contacts in the step kernel, its rare ones (onsets, releases, new contacts) in a second
kernel over the spheres that have any.

Reference: the one-pass gather on the same state. Both evaluate every contact with the same
functions (the common case's branch of the full law is the same arithmetic); only the order in
which a sphere's force terms are added differs: the common entries, then the external, wall and
bond forces, then the rare entries, instead of row order and the rest after. So from one state,
one step must give

- the contact history bitwise equal (each entry is computed from the same inputs, once);
- velocities equal up to float32 rounding of that sum: at most 1e-5 of the largest velocity
  change of the step (a sum of about 20 terms rounds to within 20 ulp, 1.2e-6 relative; a contact
  dropped or counted twice is an error of order one).

Each one-step check also asserts that the step had rare spheres, so it cannot pass vacuously.
The isolated impacts of tests/test_onset.py (one contact per sphere: the sum is one term) give
the same restitution and duration bitwise.
"""

from __future__ import annotations

import numpy as np
import pytest

import wdem
from conftest import requires_cuda
from helpers import add_closed_box
from wdem.neighbors import RARE_MARK

MAT = wdem.Material(density=2500.0, youngs_modulus=5e6, poisson_ratio=0.3)
MAT2 = wdem.Material(density=1500.0, youngs_modulus=2e6, poisson_ratio=0.3)
LINEAR = wdem.ContactModel(ndamp=0.3, tdamp=0.2, fric=0.4, fricr=0.01, normk=0.1)


def shaken_box(contact=LINEAR, n_side=8, seed=0, extras=None, **build):
    """A dense box of 3-5 mm spheres with random velocities under gravity, six planes."""
    rng = np.random.default_rng(seed)
    pitch = 0.0102
    g = (np.arange(n_side) + 0.5) * pitch
    x = np.stack(np.meshgrid(g, g, g, indexing="ij"), -1).reshape(-1, 3)
    r = rng.uniform(0.0035, 0.0052, len(x))
    v = rng.normal(0, 0.3, x.shape)
    scene = wdem.Scene(contact=contact)
    if extras == "parts":  # two materials, their pairs with their own law (a per-pair table)
        odd = np.arange(len(x)) % 2 == 1
        scene.add_spheres(x[~odd], r[~odd], material=MAT, velocities=v[~odd])
        scene.add_spheres(x[odd], r[odd], material=MAT2, velocities=v[odd])
        scene.set_pair_contact(MAT, MAT2, wdem.ContactModel(ndamp=0.6, tdamp=0.1, fric=0.2, fricr=0.01, normk=0.1))
    else:
        scene.add_spheres(x, r, material=MAT, velocities=v)
    add_closed_box(scene, n_side * pitch)
    if extras == "mesh":
        side = n_side * pitch
        verts = np.array([[0, 0, 0.3 * side], [side, 0, 0.6 * side], [side, side, 0.6 * side],
                          [0, side, 0.3 * side]], dtype=float)
        scene.add_mesh((verts, np.array([[0, 1, 2], [0, 2, 3]])))
    build.setdefault("half_list", False)
    build.setdefault("checks", "off")
    return scene.build(**build)


def step_from(state_path, two_pass, **kw):
    from wdem.io.snapshot import load_snapshot

    sim = shaken_box(two_pass=two_pass, **kw)
    load_snapshot(sim, state_path)
    v0 = sim.velocities()
    sim.step(1)
    return sim, v0


def history_of(sim):
    owner, pos = sim._row_entries()
    return owner, sim.nbr.numpy()[pos], sim.hist.numpy()[pos].view(np.uint8)


SCENES = {
    "linear": dict(),
    "hertz": dict(contact=wdem.HertzMindlin(restitution=0.4, fric=0.4, fricr=0.01)),
    "unclamped": dict(contact=wdem.ContactModel(ndamp=0.5, tdamp=0.2, fric=0.4, normk=0.1, clamp_normal=False)),
    "central": dict(contact=wdem.ContactModel(ndamp=0.3, normk=0.1)),  # no friction: no rotation
    "wet": dict(contact=wdem.ContactModel(ndamp=0.3, tdamp=0.2, fric=0.4, normk=0.1, cap=1, gamma=0.07,
                                          capvol=0.02)),
    "parts": dict(extras="parts"),
    "mesh": dict(extras="mesh"),
}


@pytest.mark.parametrize("name", list(SCENES))
def test_one_step_matches_the_one_pass_step(tmp_path, name):
    from wdem.io.snapshot import save_snapshot

    kw = SCENES[name]
    run = shaken_box(two_pass=False, **kw)
    run.step(120)  # contacts of every age: new, lasting, ending
    path = save_snapshot(run, tmp_path / "s.npz")
    one, v0 = step_from(path, False, **kw)
    two, _ = step_from(path, True, **kw)
    assert one.rare_spheres() == 0 and not one.launch_options["two_pass"]
    rare = two.rare_spheres()
    assert two.launch_options["two_pass"] and 0 < rare < two.n, rare
    for a, b in zip(history_of(one), history_of(two)):
        assert np.array_equal(a, b)
    dv = np.abs(one.velocities() - v0).max()
    assert np.abs(two.velocities() - one.velocities()).max() <= 1e-5 * dv
    assert np.abs(two.positions() - one.positions()).max() <= 1e-5 * dv * two.dt + 1e-7 * np.abs(
        one.positions()).max()
    if one.rotational:
        dw = np.abs(one.angular_velocities()).max()
        assert np.abs(two.angular_velocities() - one.angular_velocities()).max() <= 1e-5 * dw


def test_marks_are_cleared_and_runs_agree_over_rebuilds():
    """Over 300 steps with list rebuilds no entry keeps its second-pass mark, and the two schedules
    stay together in the mean: rounding differences grow in a shaken packing (to about 1e-4 of a
    radius for single spheres here), so the test compares the kinetic energy (1e-3 relative) and
    the centre of mass (1e-5 of a radius); a contact lost or doubled for a step changes the energy
    of the box by more than that."""
    one = shaken_box(two_pass=False)
    two = shaken_box(two_pass=True)
    seen = 0
    for _ in range(30):
        one.step(10)
        two.step(10)
        seen += two.rare_spheres()
        assert not np.any(two.share.numpy() & RARE_MARK)
    assert two.stats().list_builds > 3 and seen > 0
    m = one._mass

    def kinetic(sim):
        return 0.5 * float((m * (sim.velocities().astype(np.float64) ** 2).sum(axis=1)).sum())

    print(kinetic(one), kinetic(two), one.positions().mean(axis=0) - two.positions().mean(axis=0))
    assert abs(kinetic(two) / kinetic(one) - 1.0) < 1e-3
    assert np.abs(two.positions().astype(np.float64).mean(axis=0) - one.positions().mean(axis=0)).max() < 1e-5 * 0.0035


def test_impacts_are_the_one_pass_impacts():
    from test_onset import impacts

    for law, target in ((wdem.ContactModel(ndamp=0.5), "pair"), (wdem.ContactModel(ndamp=0.9, clamp_normal=False),
                                                                  "pair"),
                        (wdem.HertzMindlin(restitution=0.5, fric=0.0), "plane")):
        e1, d1, _ = impacts(law, target, two_pass=False)
        e2, d2, _ = impacts(law, target, two_pass=True)
        assert np.array_equal(e1, e2) and np.array_equal(d1, d2)


def test_bad_two_pass_values():
    with pytest.raises(TypeError, match="two_pass"):
        shaken_box(n_side=2, two_pass="yes")
    with pytest.raises(ValueError, match="half_list=False"):
        shaken_box(n_side=2, two_pass=True, half_list=True)


def test_defaults():
    # off on the CPU (one thread: no registers to save), and with the plain scheme there is no second pass
    assert not shaken_box(n_side=2).launch_options["two_pass"]
    plain = wdem.ContactModel(ndamp=0.3, tdamp=0.2, fric=0.4, normk=0.1, scheme="plain")
    assert not shaken_box(contact=plain, n_side=2, two_pass=True).launch_options["two_pass"]


@requires_cuda
def test_cuda_two_pass_matches_one_pass_and_repeats_bitwise(tmp_path):
    from wdem.io.snapshot import save_snapshot

    run = shaken_box(device="cuda:0", two_pass=False)
    run.step(120)
    path = save_snapshot(run, tmp_path / "s.npz")
    one, v0 = step_from(path, False, device="cuda:0")
    two, _ = step_from(path, True, device="cuda:0")
    again, _ = step_from(path, None, device="cuda:0")  # the default on CUDA
    assert two.rare_spheres() > 0 and again.launch_options["two_pass"]
    dv = np.abs(one.velocities() - v0).max()
    assert np.abs(two.velocities() - one.velocities()).max() <= 1e-5 * dv
    assert np.array_equal(two.velocities(), again.velocities())
    for a, b in zip(history_of(two), history_of(again)):
        assert np.array_equal(a, b)
