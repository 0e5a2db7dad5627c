"""Partial list builds (``Scene.build(partial_builds=True)``, wdem.neighbors): a build rebuilds the rows
of the spheres that moved since their reference position and of the spheres near them, and copies
the others with their contact history.

References:

- **Verlet's half-skin argument with per-sphere references** (L. Verlet, Phys. Rev. 159, 98 (1967)):
  a pair is listed when ``|X_i - X_j| < r_i + r_j + skin + e_i + e_j`` for the spheres' reference
  positions ``X`` and a sphere flags a build once it is ``skin / 2 + e_i`` from ``X_i``, so a pair left
  out closes at most ``skin + e_i + e_j``: no contact is missed, and the forces are those of full
  builds **bit for bit** (extra candidates out of contact add nothing; each row sums its contacts in
  neighbour order). Checked without rolling resistance, whose limiter is shared by a sphere's
  candidates and so depends on the lists by design. No tolerance.
- **The rows are exactly the rule's pairs**: after partial builds, each row holds exactly the spheres
  within the cutoff of the reference positions, by brute force over all pairs (no tolerance: the
  same float32 comparisons, up to ties at the cutoff, which the random scene does not have).
- **Rows are copied**: in the falling scene of ``test_fast_lists`` only the thrown top third and what
  it hits move, so most builds take at most half the spheres as moved or near (measured: 27-43% at
  a build after the impacts, 80-93% in the few builds where the pile is struck).
"""

from __future__ import annotations

import numpy as np
import pytest

import wdem
from conftest import requires_cuda
from test_fast_lists import MAT, R, assert_rows_are_the_rule, assert_same_motion, falling_runs, falling_scene
from wdem.neighbors import Status


@pytest.mark.parametrize("fast,mesh", [(None, False), (True, False), (None, True), (True, True)])
def test_partial_builds_give_the_same_bits(fast, mesh):
    """5,000 steps (the thrown spheres strike the pile after about 3,300): positions, velocities and
    spins equal those of full builds bit for bit, with as many builds or fewer than 1.1 times as many
    (a sphere not taken as moved keeps its older reference, so it may flag the next build sooner)."""
    full, part = falling_runs(5000, "partial_builds", (None, True), mesh=mesh, fast_skin=fast, half_list=False)
    assert_same_motion(full, part)
    assert part.stats().list_builds <= 1.1 * full.stats().list_builds


@pytest.mark.parametrize("fast", [None, True])
def test_partial_rows_are_exactly_the_rule_pairs(fast):
    """After the impacts, at builds 40 steps apart: every row is the rule's (brute force), every sphere
    is within its margin of its reference, and fewer than all rows were rebuilt."""
    sim = falling_scene(fricr=0.05).build(dt=1e-5, fast_skin=fast, half_list=False, partial_builds=True,
                                          checks="off")
    sim.step(3800)
    rebuilt = []
    for _ in range(3):
        sim.step(40)
        sim.rebuild_lists()
        assert_rows_are_the_rule(sim)
        moved, near = sim._moved.numpy(), sim._near.numpy()
        rebuilt.append(np.mean((moved > 0) | (near > 0)))
        assert sim.rows_rebuilt() == np.count_nonzero((moved > 0) | (near > 0))  # (the compact lists' lengths)
        e = sim._margin.numpy() if fast else 0.0
        gap = np.linalg.norm(sim.positions() - sim.xref.numpy(), axis=1)  # (no re-sort: scene order = slots)
        assert np.all(gap <= 0.5 * sim.skin + e)
    assert min(rebuilt) < 0.5
    assert int(sim.status.numpy()[Status.FULL_BUILD]) == 0


def test_partial_builds_survive_a_snapshot_an_overflow_and_a_resort(tmp_path, monkeypatch):
    """A snapshot restores the references (bit for bit after it); a list too small grows and the
    build is redone in full; a re-sort lists every sphere again: each run equals full builds."""
    from wdem.io import load_snapshot, save_snapshot

    scene = falling_scene()
    ref = scene.build(dt=1e-5, half_list=False, checks="off")
    ref.step(4400)
    a = scene.build(dt=1e-5, half_list=False, partial_builds=True, checks="off")
    a.step(3700)
    path = save_snapshot(a, tmp_path / "snap.npz")
    b = scene.build(dt=1e-5, half_list=False, partial_builds=True, checks="off")
    load_snapshot(b, path)
    b.step(700)
    assert np.array_equal(ref.positions(), b.positions())
    # the lists grow as the thrown spheres land: on overflow (no growth ahead at the host's looks)
    monkeypatch.setattr(wdem.Simulation, "GROW_AHEAD", 10.0)
    c = scene.build(dt=1e-5, half_list=False, partial_builds=True, checks="off")
    cap0 = c.capacity
    c.step(4400)
    assert c.capacity > cap0 and c.stats().steps_redone > 0
    assert np.array_equal(ref.positions(), c.positions())
    d = scene.build(dt=1e-5, half_list=False, partial_builds=True, sort_every=500, checks="off")
    d.step(4400)
    assert d.sorts > 0
    assert np.array_equal(ref.positions(), d.positions())


def test_partial_builds_are_checked():
    scene = falling_scene()
    with pytest.raises(ValueError, match="half_list=False"):
        scene.build(partial_builds=True, half_list=True)
    with pytest.raises(ValueError, match="safe=True"):
        scene.build(partial_builds=True, half_list=False, safe=False, bsort=10)
    with pytest.raises(TypeError, match="partial_builds"):
        scene.build(partial_builds="yes", half_list=False)
    src = falling_scene()
    src.add_injection((0.05, 0.05, 0.5), (0.04, 0.04), mass_rate=0.1, rmin=R, rmax=R, material=MAT,
                      velocity=(0.0, 0.0, -1.0), t_end=0.1)
    with pytest.raises(ValueError, match="sources"):
        src.build(partial_builds=True, half_list=False)
    bonded = wdem.Scene(contact=wdem.ContactModel(normk=-2000))
    ids = bonded.add_spheres(np.array([[0.0, 0.0, R], [2.0 * R, 0.0, R]]), R, material=MAT)
    bonded.add_bonds(ids, wdem.ParallelBond(1e6, 1e6, 0, 0, 1.0, 0.0, 0.1))
    with pytest.raises(ValueError, match="bonds"):
        bonded.build(partial_builds=True, half_list=False)
    off = scene.build(partial_builds=False, half_list=False, checks="off")
    assert off._partial is False and off.rows_rebuilt() == off.n  # (every build rebuilds every row)


@requires_cuda
def test_partial_builds_on_cuda_give_the_same_bits():
    """On CUDA (CUDA graphs, fast lists, a mesh floor): the same bits as full builds."""
    full, part = falling_runs(5000, "partial_builds", (None, True), mesh=True, device="cuda:0", fast_skin=True)
    assert_same_motion(full, part)


def test_a_fixed_sphere_moved_from_outside_rebuilds_its_neighbours():
    """A fixed sphere's row is empty (full lists), so its neighbours cannot be found from it: a fixed
    sphere moved from outside (``sim.state`` written, then ``rebuild_lists()``) makes the build a full one.
    A fixed sphere far from a resting layer is moved onto one of its spheres, 0.2 of a radius into it:
    the same bits as full builds, and that sphere is pushed away."""
    g = np.stack(np.meshgrid(np.arange(6), np.arange(6), np.arange(2), indexing="ij"), -1).reshape(-1, 3)
    x = np.vstack([g * (2.05 * R) + R, [[0.5, 0.5, 0.5]]])  # the last: fixed, far off
    fixed = np.arange(len(x)) == len(x) - 1
    scene = wdem.Scene(gravity=(0, 0, -9.81), contact=wdem.ContactModel(normk=-2000, ndamp=0.3, fric=0.5))
    scene.add_spheres(x, np.full(len(x), R), material=MAT, fixed=fixed)
    scene.add_plane()
    top = len(g) - 1  # the corner sphere of the upper layer
    runs = []
    for partial in (None, True):
        sim = scene.build(dt=1e-5, half_list=False, partial_builds=partial, checks="off")
        sim.step(200)
        st = sim.state.numpy()
        st["x"][-1] = st["x"][top] + np.array([0.0, 0.0, 1.8 * R], dtype=np.float32)  # onto it, 0.2 R deep
        sim.state.assign(st)
        sim.rebuild_lists()
        z0 = sim.positions()[top, 2]
        sim.step(300)
        runs.append((sim, z0))
    (full, _), (part, z0) = runs
    assert_same_motion(full, part)
    # pushed down into the layer below: the 0.2 R overlap's force (2000 N/m x 1 mm = 2 N on 1.3 g) moves
    # it mm in the 3 ms; 0.01 R only asks that the contact act at all
    assert part.positions()[top, 2] < z0 - 0.01 * R
