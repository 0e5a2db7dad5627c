"""Re-sorting the spheres into Z-order while running (``Scene.build(sort_every=...)``,
wdem.simulation.reorder).

References:

- **A re-sort is a list rebuild that renames the spheres.** At the step of a re-sort, every
  sphere's state, every pair's and plane's contact history (keyed by the scene indices of its
  spheres; on half lists seen from the lower index, springs negated when the side changes) and
  every mesh-wall history must equal, bitwise, what a plain list rebuild of an unsorted twin
  holds at the same step. No tolerance: the re-sort only moves data.
- **Later steps change only by float rounding**: each sphere sums its contacts in the order of
  its neighbours' new indices. Over 200 steps of a shaken box the positions of a run re-sorted
  every 100 steps and an unsorted one differ by 4e-5 to 8e-5 of the radius (float32 rounding of
  positions near 0.1 m is 2.5e-6 r, amplified by the collisions); the bound is 1e-3 r. Losing
  the contact history at a re-sort would show: the same run with its springs cleared at step 100
  differs by 0.69 r, which the test checks too (it must exceed ten times the bound).
- Outputs (positions, contacts, plane history, external forces, snapshots) keep the scene's
  order; scenes that cannot be re-sorted are refused with the option to change.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
import warp as wp

import wdem
from test_threads import MAT, shaken_box

R_MIN = 0.003  # the shaken box's smallest radius [m]


def pair_table(sim) -> dict:
    """(scene id of the row's sphere, scene id of the partner or -1 - plane) -> history bytes, on
    half lists seen from the lower id (springs xi and mr negated when the row is the higher id's)."""
    owner, pos = sim._row_entries()
    j = sim.nbr.numpy()[pos]
    hist = sim.hist.numpy()[pos]
    ids = sim.slot_sphere_ids()
    ids = np.arange(sim.n) if ids is None else ids
    out = {}
    for o, jj, h in zip(owner, j, hist):
        a = int(ids[o])
        b = int(ids[jj]) if jj < sim.n else -1 - int(jj - sim.n)
        h = np.array(h).copy()
        flip = sim.half_list and b >= 0 and a > b
        if flip:
            a, b = b, a
        for f in (h.dtype.names or (None,)):
            v = h if f is None else h[f]
            if v.dtype.kind == "f":
                # negated springs when the side changed; + 0.0 makes every zero +0 (the sign of a
                # zero spring component depends on the side it was computed from)
                v = (-v if flip and f in (None, "xi", "mr") else v) + 0.0
                if f is None:
                    h = v
                else:
                    h[f] = v
        out[(a, b)] = h.tobytes()
    return out


def states(sim) -> list:
    return [sim.positions(), sim.velocities(), sim.angular_velocities()]


def assert_bitwise(a, b) -> None:
    for p, q in zip(a, b):
        assert np.array_equal(p, q)


@pytest.mark.parametrize("half_list, threads", [(False, 1), (True, 1), (True, 2)])
def test_a_resort_equals_a_list_rebuild_with_the_spheres_renamed(half_list, threads):
    sim = shaken_box(n_side=10, half_list=half_list, threads=threads, sort_every=10**9)
    twin = shaken_box(n_side=10, half_list=half_list, threads=threads)
    sim.step(300)
    twin.step(300)
    assert_bitwise(states(sim), states(twin))
    sim.resort()
    twin._rebuild(twin.state, team=twin._team)
    ids = sim.slot_sphere_ids()
    assert sim.sorts == 1 and not np.array_equal(ids, np.arange(sim.n))  # the slots did move
    assert np.array_equal(np.sort(ids), np.arange(sim.n))
    assert_bitwise(states(sim), states(twin))
    t_sim, t_twin = pair_table(sim), pair_table(twin)
    assert t_sim == t_twin
    assert sum(h != bytes(len(h)) for h in t_sim.values()) > 100  # many springs were carried
    assert np.array_equal(sim.plane_history().view(np.uint8), twin.plane_history().view(np.uint8))


@pytest.mark.skipif(not wp.is_cuda_available(), reason="needs a CUDA device")
def test_a_resort_on_cuda_equals_a_list_rebuild_with_the_spheres_renamed():
    # the device radix sort, the atomic placements and the LIVE_MARK bits of the CUDA lists
    # (full lists: CUDA half lists scatter with atomics, so two runs differ in rounding)
    sim = shaken_box(n_side=10, device="cuda:0", half_list=False, sort_every=10**9)
    twin = shaken_box(n_side=10, device="cuda:0", half_list=False)
    sim.step(300)
    twin.step(300)
    assert_bitwise(states(sim), states(twin))
    sim.resort()
    twin._rebuild(twin.state)
    assert not np.array_equal(sim.slot_sphere_ids(), np.arange(sim.n))
    assert_bitwise(states(sim), states(twin))
    assert pair_table(sim) == pair_table(twin)
    # three automatic re-sorts in 300 steps: rounding only (the bound of the CPU test below)
    ref = shaken_box(n_side=10, device="cuda:0", half_list=False)
    ref.step(300)
    run = shaken_box(n_side=10, device="cuda:0", half_list=False, sort_every=100)
    run.step(300)
    assert run.sorts == 3
    assert np.abs(run.positions() - ref.positions()).max() / R_MIN < 1e-3


@pytest.mark.parametrize("half_list", [False, True])
def test_a_resorted_run_differs_from_an_unsorted_one_by_rounding_only(half_list):
    ref = shaken_box(n_side=10, half_list=half_list)
    ref.step(300)
    run = shaken_box(n_side=10, half_list=half_list, sort_every=100)
    run.step(300)
    assert run.sorts == 3
    diff = np.abs(run.positions() - ref.positions()).max() / R_MIN
    assert diff < 1e-3
    # the contact history matters here: cleared at step 100, the run ends far off
    lost = shaken_box(n_side=10, half_list=half_list)
    lost.step(100)
    lost.hist.zero_()
    lost.step(200)
    assert np.abs(lost.positions() - ref.positions()).max() / R_MIN > 1e-2


def drum_scene(threads=1, **build):
    import trimesh

    drum = trimesh.creation.cylinder(radius=0.1, height=0.06, sections=24)
    drum.apply_transform(trimesh.transformations.rotation_matrix(math.pi / 2, [1, 0, 0]))
    g = np.linspace(-0.05, 0.05, 9)
    pos = np.array([[x, y, z] for x in g for y in (-0.015, 0.0, 0.015) for z in g - 0.02])
    pos = pos[np.linalg.norm(pos[:, [0, 2]], axis=1) < 0.085]
    scene = wdem.Scene(gravity=(0, 0, -9.81), contact=wdem.HertzMindlin(restitution=0.5, fric=0.4, fricr=0.02))
    scene.add_spheres(pos, 0.006, material=MAT)
    scene.add_mesh(drum, coupling=wdem.SurfaceCoupling(fric_s=0.5, fric_d=0.05, damp=0.3),
                   motion=wdem.RigidMotion(angular_velocity=4.0, axis=(0, 1, 0), center=(0, 0, 0)))
    return scene.build(threads=threads, record_wall_forces=True, orientations=True, **build)


def wall_history(sim) -> np.ndarray:
    """Mesh-wall history per sphere (rows in the scene's order), as bytes."""
    h = sim.walls.hist.numpy().reshape(sim.n, -1)
    return sim.to_scene_order(h).view(np.uint8)


@pytest.mark.parametrize("half_list", [False, True])
def test_a_resort_carries_mesh_wall_history_orientations_and_wall_forces(half_list):
    sim = drum_scene(half_list=half_list, sort_every=10**9)
    twin = drum_scene(half_list=half_list)
    sim.step(1200)  # 0.18 s: the bed lies on the turning drum
    twin.step(1200)
    sim.resort()
    twin._rebuild(twin.state)
    assert not np.array_equal(sim.slot_sphere_ids(), np.arange(sim.n))
    assert_bitwise(states(sim) + [sim.orientations()], states(twin) + [twin.orientations()])
    assert np.array_equal(wall_history(sim), wall_history(twin))
    assert np.count_nonzero(sim.walls.hist.numpy()["wall"] >= 0) > 20  # spheres on the drum wall
    assert pair_table(sim) == pair_table(twin)
    f_sim = sim.to_scene_order(sim.walls.rec_f.numpy())
    assert np.array_equal(f_sim, twin.walls.rec_f.numpy())
    # the next steps: the same wall load to rounding (the drum carries the bed's weight)
    sim.step(20)
    twin.step(20)
    load, ref = sim.wall_load(0).force, twin.wall_load(0).force
    assert np.linalg.norm(ref) > 0.0
    assert np.linalg.norm(load - ref) < 1e-3 * np.linalg.norm(ref)


def test_outputs_keep_the_scene_order_through_resorts():
    sim = shaken_box(n_side=8, half_list=False, sort_every=50)
    f = np.zeros((sim.n, 3))
    f[7] = (0.0, 0.0, 0.5)  # on sphere 7 only
    sim.set_external_forces(f)
    x0 = sim.positions()
    sim.step(150)
    assert sim.sorts == 3
    ids = sim.slot_sphere_ids()
    # the device array is in slot order and follows the sphere
    f_dev = sim.external_forces.numpy()
    assert np.array_equal(np.flatnonzero(f_dev[:, 2]), np.flatnonzero(ids == 7))
    # contacts name scene indices: the same network as its scene-order view of the state
    net = sim.contacts()
    x = sim.positions()
    r = sim.radii()
    pairs = net.j >= 0
    d = np.linalg.norm(x[net.i[pairs]] - x[net.j[pairs]], axis=1)
    gap = d - r[net.i[pairs]] - r[net.j[pairs]]
    assert pairs.sum() > 50 and np.all(gap < 1e-9)
    assert np.allclose(net.overlap[pairs], -gap, rtol=1e-4, atol=1e-9)
    # each row still names the same sphere: an unsorted twin agrees to rounding
    twin = shaken_box(n_side=8, half_list=False)
    twin.set_external_forces(f)
    twin.step(150)
    assert np.abs(x - twin.positions()).max() < 1e-3 * R_MIN
    assert np.abs(x - x0).max() > R_MIN  # (they moved)
    assert np.array_equal(sim.ids(), np.arange(sim.n))


def test_a_snapshot_of_a_resorted_run_resumes_bitwise(tmp_path):
    from wdem.io.snapshot import load_snapshot, save_snapshot

    ref = shaken_box(n_side=8, half_list=True, sort_every=100)
    ref.step(350)
    a = shaken_box(n_side=8, half_list=True, sort_every=100)
    a.step(250)
    path = save_snapshot(a, tmp_path / "s.npz")
    b = shaken_box(n_side=8, half_list=True, sort_every=100)
    load_snapshot(b, path)
    assert np.array_equal(b.positions(), a.positions())
    b.step(100)
    assert b.sorts == 1  # the restored run sorted at step 300 (its own count starts at the restore)
    assert_bitwise(states(ref), states(b))
    assert pair_table(ref) == pair_table(b)


def test_scenes_that_cannot_be_resorted_are_refused():
    with pytest.raises(ValueError, match="sort_every must be >= 0"):
        shaken_box(n_side=4, sort_every=-1)
    with pytest.raises(TypeError, match="sort_every must be an int"):
        shaken_box(n_side=4, sort_every=1.5)
    sim = shaken_box(n_side=4)
    with pytest.raises(ValueError, match="sort_every > 0"):
        sim.resort()
    # a particle source recycles slots
    scene = wdem.Scene(gravity=(0, 0, -9.81), contact=wdem.ContactModel(fric=0.3))
    scene.add_spheres(np.zeros((1, 3)), 0.01, material=MAT)
    scene.add_injection(center=(0, 0, 0.15), size=(0.1, 0.1), mass_rate=0.5, rmin=0.004, rmax=0.005, material=MAT,
                        t_end=0.1)
    with pytest.raises(ValueError, match="recycles sphere slots"):
        scene.build(sort_every=100)
    # bonds: the bond rows name spheres
    scene = wdem.Scene(contact=wdem.ContactModel(fric=0.3))
    g = np.arange(4) * 0.02
    ids = scene.add_spheres(np.stack(np.meshgrid(g, g, g), -1).reshape(-1, 3), 0.01, material=MAT)
    scene.add_bonds(ids, wdem.ElasticBond(1.0, 1.0, 1.0e-3, 1.0e-3, 0.03, 0.2))
    with pytest.raises(ValueError, match="does not support re-sorting"):
        scene.build(sort_every=100)
    # a user feature without a reorder hook
    sim = shaken_box(n_side=4, sort_every=100)
    with pytest.raises(ValueError, match="does not support re-sorting"):
        sim.add_feature(wdem.feature.Feature(), forces=False)
