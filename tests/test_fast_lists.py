"""Fast lists (``Scene.build(fast_skin=...)``, wdem.neighbors): a sphere found fast at a list build
gets a list margin of its own, so that a few fast spheres do not rebuild every list.

References:

- **Verlet's half-skin argument, per sphere** (L. Verlet, Phys. Rev. 159, 98 (1967)): a pair is a
  candidate when ``|x_i - x_j| < r_i + r_j + skin + e_i + e_j`` at the build, and a sphere flags a
  rebuild once it has moved ``skin / 2 + e_i``. A pair left out then closes at most ``skin + e_i +
  e_j`` before the next build, so no contact is missed and the forces are those of one skin **bit
  for bit**: extra candidates out of contact add nothing, and each row sums its contacts in
  neighbour order either way. Checked without rolling resistance, whose limiter is shared by a
  sphere's candidates (``max(deg_i, deg_j)``) and so depends on the lists by design. No tolerance.
- **The rows are exactly the rule's pairs**: after a build with fast spheres, each sphere's row
  holds exactly the spheres within its cutoff, by brute force over all pairs (no tolerance: the
  same float32 comparisons on the same reference positions, up to ties at the cutoff, which the
  random scene does not have).
- **Fewer builds**: in the falling scene below, spheres thrown down at 3 m/s (and faster, under
  gravity; they stay in flight the whole run) cross the default half skin (0.1 r = 0.475 mm) in
  at most 15.8 steps, so one skin rebuilds at least 4000 / 15.8 = 252 times in 4,000 steps (the
  test asks for 240, for rounding). Fast lists give each of them the margin for ``FAST_STEPS`` =
  50 steps at its speed, so the lists last about 50 steps: at most 4000 / 50 = 80 builds, plus
  10% for the builds the slow spheres' impacts bring (measured: 250 against 83).
"""

from __future__ import annotations

import numpy as np
import pytest
import warp as wp

import wdem
from conftest import requires_cuda

MAT = wdem.Material(density=2500.0, youngs_modulus=1e7, poisson_ratio=0.3)
R = 0.005


def falling_scene(fricr: float = 0.0, mesh: bool = False, offset=(0.0, 0.0, 0.0)) -> wdem.Scene:
    """A 10 x 10 x 30 column of spheres (r = 5 mm) on a floor, its top third spread out and thrown
    down at 3 m/s: fast spheres through open space onto a slow pile. ``mesh``: a mesh floor
    (two triangles) under the plane's place instead of the plane. ``offset``: the whole scene moved
    by this vector [m]."""
    g = np.stack(np.meshgrid(np.arange(10), np.arange(10), np.arange(30), indexing="ij"), -1).reshape(-1, 3)
    x = g * (2.2 * R) + R
    top = g[:, 2] > 20
    x[:, 2] += np.where(top, 0.1 * (g[:, 2] - 20), 0.0)
    v = np.where(top[:, None], [0.0, 0.0, -3.0], [0.0, 0.0, 0.0])
    x = x + np.asarray(offset)
    scene = wdem.Scene(gravity=(0, 0, -9.81),
                       contact=wdem.ContactModel(normk=-2000, ndamp=0.3, fric=0.5, fricr=fricr))
    scene.add_spheres(x, np.full(len(x), R), material=MAT, velocities=v)
    if mesh:
        side = 10 * 2.2 * R
        verts = np.array([(0, 0, 0), (side, 0, 0), (side, side, 0), (0, side, 0)], dtype=float)
        scene.add_mesh((verts + np.asarray(offset), np.array([(0, 1, 2), (0, 2, 3)])),
                       coupling=wdem.SurfaceCoupling(fric_s=0.5, damp=0.2))
    else:
        scene.add_plane(tuple(offset), (0, 0, 1))
    return scene


def falling_runs(steps: int, option: str, values, mesh: bool = False, **build) -> list:
    """The falling scene built with each of ``values`` for the build option ``option`` (other build
    arguments ``build``), each run ``steps`` steps."""
    runs = []
    for value in values:
        sim = falling_scene(mesh=mesh).build(dt=1e-5, checks="off", **{option: value}, **build)
        sim.step(steps)
        runs.append(sim)
    return runs


def assert_same_motion(a, b) -> None:
    """Positions, velocities and spins of two simulations equal bit for bit."""
    assert np.array_equal(a.positions(), b.positions())
    assert np.array_equal(a.velocities(), b.velocities())
    assert np.array_equal(a.angular_velocities(), b.angular_velocities())


@pytest.mark.parametrize("half_list,threads,mesh", [(True, 1, False), (True, 2, False), (False, 1, False),
                                                    (True, 1, True), (False, 1, True)])
def test_fast_lists_give_the_same_bits_with_fewer_builds(half_list, threads, mesh, monkeypatch):
    """Positions and velocities after 4,000 steps equal those of one skin bit for bit (the lists stay
    complete), with about 50 steps between builds instead of 16 (module notes; FAST_STEPS = 50, the
    horizon the bound is derived for)."""
    from wdem.simulation.core import Simulation

    monkeypatch.setattr(Simulation, "FAST_STEPS", 50)
    plain, fast = falling_runs(4000, "fast_skin", (None, True), mesh=mesh, half_list=half_list, threads=threads)
    assert fast.fast_skin == pytest.approx(R)
    assert_same_motion(plain, fast)
    assert plain.stats().list_builds >= 240
    assert fast.stats().list_builds <= 1.1 * 4000 / fast.fast_steps


@pytest.mark.parametrize("offset,steps", [((0.0, 0.0, 0.0), 300), ((300.0, -200.0, 100.0), 300)])
def test_fast_rows_are_exactly_the_rule_pairs(offset, steps):
    """After a build with fast spheres every row holds exactly the pairs within r_i + r_j + skin + e_i +
    e_j of the reference positions (full lists: both directions), by brute force; also 300 m from the
    origin, where float32 positions are 30 um apart and the hash grid wraps far from its first cells."""
    sim = falling_scene(offset=offset).build(dt=1e-5, fast_skin=True, half_list=False, checks="off")
    sim.step(steps)
    sim.rebuild_lists()
    e = sim._margin.numpy()
    n_fast = int((e > 0).sum())
    assert n_fast >= 100  # the thrown spheres (and what they hit) are fast at this build
    assert e.max() <= sim.fast_skin and e.max() > 0.5 * sim.skin  # |v| T - skin / 2 at 3 m/s: 1.0 mm
    assert_rows_are_the_rule(sim)


def test_a_fast_sphere_lists_the_slow_spheres_within_its_margin():
    """Fast spheres skimming a resting lattice, beyond the reach of one skin: the lattice spheres within
    r_i + r_j + skin + e_i lie in buckets that hold no fast sphere (whose margins the scans do not read),
    one of them two cells away (the bucket skip of a fast sphere's two-cell scan must keep it), yet the
    fast spheres' rows and theirs hold the pairs (brute force, both directions)."""
    g = np.stack(np.meshgrid(np.arange(8), np.arange(8), np.arange(2), indexing="ij"), -1).reshape(-1, 3)
    lattice = g * (2.0 * R) + R
    skin = 0.2 * R
    top = lattice[:, 2].max()
    # above the lattice, 0.5 r beyond one skin's reach of the sphere under it; and beside it, 3.1 r from the
    # last column's centres: two cells away along x (a bucket of the outer shell of its two-cell scan)
    fast = np.array([[7.3 * R, 7.1 * R, top + 2.0 * R + skin + 0.5 * R], [lattice[:, 0].max() + 3.1 * R, 7.0 * R, R]])
    x = np.vstack([lattice, fast])
    v = np.zeros_like(x)
    v[-2:] = (20.0, 0.0, 0.0)  # fast: their margins are fast_skin = r (capped)
    scene = wdem.Scene(gravity=(0.0, 0.0, 0.0), contact=wdem.ContactModel(normk=-2000, fric=0.5))
    scene.add_spheres(x, np.full(len(x), R), material=MAT, velocities=v)
    sim = scene.build(dt=1e-5, skin=skin, fast_skin=True, half_list=False, checks="off")
    sim.rebuild_lists()
    assert np.allclose(sim._margin.numpy()[-2:], R) and np.count_nonzero(sim._margin.numpy()) == 2
    for k in (-2, -1):  # each has lattice spheres beyond one skin, within its margin
        assert sim.cnt.numpy()[k] >= 1
    assert_rows_are_the_rule(sim)


def assert_rows_are_the_rule(sim) -> None:
    """Every row holds exactly the spheres within r_i + r_j + skin + e_i + e_j of the reference positions
    (``xref``; fast margins ``e``, zero without fast lists), each once, in the row order of wdem.neighbors
    (full lists: contacts first), then its planes: brute force over all pairs in float32, as the kernels
    compare."""
    xr = sim.xref.numpy()
    rad = sim.props.numpy()["radius"]
    F = np.float32
    e = sim._margin.numpy() if sim.fast_skin > 0 else np.zeros(sim.n, F)
    d = xr[:, None, :] - xr[None, :, :]
    dd = np.einsum("ijk,ijk->ij", d, d, dtype=F)
    reach = (rad[:, None] + rad[None, :] + F(sim._list_skin)).astype(F)
    reach = np.where(e[:, None] + e[None, :] > 0, (reach + (e[:, None] + e[None, :])).astype(F), reach)
    want = dd < reach * reach
    np.fill_diagonal(want, False)
    off, cnt, nbr = sim.off.numpy(), sim.cnt.numpy(), sim.nbr.numpy()
    for i in range(sim.n):
        row = nbr[off[i]:off[i] + cnt[i]]
        sph = row[row < sim.n]
        assert np.array_equal(np.sort(sph), np.flatnonzero(want[i])), i
        if sim._contacts_first():
            # full lists: the spheres in contact at the build first, then those apart, each by id
            dx = (xr[i] - xr[sph]).astype(F)
            apart = (dx * dx).sum(axis=1, dtype=F) >= ((rad[i] + rad[sph]).astype(F)) ** 2
            assert np.array_equal(np.lexsort((sph, apart)), np.arange(len(sph))), i
        else:
            assert np.all(np.diff(sph) > 0), i
        assert np.all(row[len(sph):] >= sim.n) and np.all(np.diff(row[len(sph):]) > 0), i


def test_fast_spheres_keep_their_margin_through_a_snapshot(tmp_path):
    """A snapshot saves each sphere's margin with the lists: the restored run continues bit for bit."""
    from wdem.io import load_snapshot, save_snapshot

    scene = falling_scene(fricr=0.05)
    a = scene.build(dt=1e-5, fast_skin=True, checks="off")
    a.step(700)
    path = save_snapshot(a, tmp_path / "snap.npz")
    a.step(700)
    b = scene.build(dt=1e-5, fast_skin=True, checks="off")
    load_snapshot(b, path)
    b.step(700)
    assert np.array_equal(a.positions(), b.positions())
    assert a.stats().list_builds == b.stats().list_builds


def test_fast_skin_is_checked():
    scene = falling_scene()
    with pytest.raises(ValueError, match="fast_skin must be a length"):
        scene.build(fast_skin=-1.0)
    with pytest.raises(ValueError, match="fast_skin must be a length"):
        scene.build(fast_skin=float("nan"))
    with pytest.raises(ValueError, match="fast_skin must be a length"):
        scene.build(fast_skin=2.0 * R + 0.001)  # beyond r_max + skin / 2: the two-cell scan would miss pairs
    with pytest.raises(TypeError, match="fast_skin"):
        scene.build(fast_skin="wide")
    with pytest.raises(ValueError, match="safe=True"):
        scene.build(fast_skin=True, safe=False, bsort=10)
    src = falling_scene()
    src.add_injection((0.05, 0.05, 0.5), (0.04, 0.04), mass_rate=0.1, rmin=R, rmax=R, material=MAT,
                      velocity=(0.0, 0.0, -1.0), t_end=0.1)
    with pytest.raises(ValueError, match="sources"):
        src.build(fast_skin=True)
    assert scene.build(fast_skin=False, checks="off").fast_skin == 0.0
    assert scene.build(fast_skin=0.5 * R, checks="off").fast_skin == pytest.approx(0.5 * R)


@requires_cuda
def test_fast_lists_on_cuda_give_the_same_bits(monkeypatch):
    """On CUDA (full lists, CUDA graphs): the same bits as one skin, with fewer builds (module notes;
    FAST_STEPS = 50 as there: at CUDA's default of 150 the fastest spheres' margins reach the cap of one
    radius, 4.5 mm at 3 m/s and more under gravity, so their lists last less than 150 steps)."""
    from wdem.simulation.core import Simulation

    monkeypatch.setattr(Simulation, "FAST_STEPS", 50)
    plain, fast = falling_runs(4000, "fast_skin", (False, True), mesh=True, device="cuda:0")
    assert not plain.fast_lists
    assert_same_motion(plain, fast)
    assert plain.stats().list_builds >= 240
    assert fast.stats().list_builds <= 1.1 * 4000 / fast.fast_steps


@pytest.mark.parametrize("fast", [None, True])
def test_list_kernels_without_unrolled_loops_give_the_same_bits(fast, monkeypatch):
    """The list count and fill compiled without unrolling their bucket loops (CUDA's form,
    ``Simulation.LIST_UNROLL = 1``: fewer registers per thread) build the same rows as unrolled ones:
    3,000 steps of the falling scene on full lists, the motion equal bit for bit, the rows the rule's
    (brute force)."""
    runs = []
    for unroll in (16, 1):
        monkeypatch.setattr(wdem.Simulation, "LIST_UNROLL", unroll)
        runs.append(falling_runs(3000, "fast_skin", (fast,), half_list=False)[0])
    assert runs[0]._nk.count_pairs is not runs[1]._nk.count_pairs  # (two compiled forms)
    assert runs[0].stats().list_builds == runs[1].stats().list_builds > 10
    assert_same_motion(*runs)
    assert_rows_are_the_rule(runs[1])


@pytest.mark.parametrize("bad", [0, -3, 2.5, True, "1"])
def test_list_unroll_is_checked(bad, monkeypatch):
    """``Simulation.LIST_UNROLL`` must be None or an int >= 1: anything else is refused at the build,
    with the attribute named (Warp would otherwise take it as its loop-unrolling limit)."""
    monkeypatch.setattr(wdem.Simulation, "LIST_UNROLL", bad)
    with pytest.raises(ValueError, match="LIST_UNROLL"):
        falling_scene().build(dt=1e-5, half_list=False, checks="off")


def _springs(sim) -> dict:
    """Each row entry's contact history (as stored), keyed by (sphere, neighbour)."""
    from wdem.simulation.lists import row_entries

    off, cnt, nbr, hist = sim.off.numpy(), sim.cnt.numpy(), sim.nbr.numpy(), sim.hist.numpy()
    own, pos = row_entries(off[:sim.n], cnt[:sim.n])
    return {(int(i), int(j)): hist[k].tobytes() for i, j, k in zip(own, nbr[pos], pos)}


def _late_contacts(sim) -> int:
    """Entries in contact with history in a row's second ascending run whose neighbour id is below
    one of the first run's: a merge that assumes one sorted run would miss their springs."""
    off, cnt, nbr, hist = sim.off.numpy(), sim.cnt.numpy(), sim.nbr.numpy(), sim.hist.numpy()
    late = 0
    for i in range(sim.n):
        row, h = nbr[off[i]:off[i] + cnt[i]], hist[off[i]:off[i] + cnt[i]]
        down = np.flatnonzero(np.diff(row) < 0)
        if len(down):
            b = down[0] + 1
            late += sum(1 for k in range(b, len(row)) if any(h[k].tobytes()) and row[:b].max() > row[k])
    return late


def test_springs_carry_over_between_row_orders(tmp_path, monkeypatch):
    """Full lists carry every spring over at a build whichever order the old rows have (contacts first,
    ``Simulation.CONTACTS_FIRST``, or by id alone). The agitated box with contacts first, after 83
    steps, has springs of contacts made since its last build in its rows' second runs, below ids of the
    first runs (checked); a snapshot of it is restored into a build with rows by id alone, whose lists
    are rebuilt at once at the same positions. Reference: the snapshot's own rows. Exact: every pair
    with a non-zero history holds the same bytes after the build."""
    from test_pipeline import agitated_box
    from wdem.io import load_snapshot, save_snapshot

    monkeypatch.setattr(wdem.Simulation, "CONTACTS_FIRST", True)
    a = agitated_box(seed=3, speed=1.0, half_list=False)
    a.step(83)
    assert _late_contacts(a) > 0
    path = save_snapshot(a, tmp_path / "snap.npz")
    before = {k: h for k, h in _springs(a).items() if any(h)}
    monkeypatch.setattr(wdem.Simulation, "CONTACTS_FIRST", False)
    b = agitated_box(seed=3, speed=1.0, half_list=False)
    load_snapshot(b, path)
    b.rebuild_lists()
    after = _springs(b)
    assert all(after.get(k) == h for k, h in before.items())
    assert_rows_are_the_rule(b)


def test_fast_steps_default_by_device_and_checked(monkeypatch):
    """Simulation.FAST_STEPS None: 50 on the CPU (150 on CUDA, where a build is dear next to a step);
    a number is used as given; anything but None or an int >= 1 is refused, naming the constant."""
    from wdem.simulation.core import Simulation

    sim = falling_scene().build(dt=1e-5, fast_skin=True, checks="off")
    assert Simulation.FAST_STEPS is None and sim.fast_steps == 50
    monkeypatch.setattr(Simulation, "FAST_STEPS", 120)
    assert sim.fast_steps == 120
    # a sphere is fast when it would use its half skin in fewer steps: skin / (2 T dt)
    assert sim.fast_speed == pytest.approx(0.5 * sim.skin / (120 * 1e-5), rel=1e-12)
    for bad in (0, 2.5, True, "50"):
        monkeypatch.setattr(Simulation, "FAST_STEPS", bad)
        with pytest.raises(ValueError, match="FAST_STEPS"):
            sim.fast_steps


def stepped(sim, steps: int, chunk: int = 250):
    """``steps`` steps in calls of ``chunk`` (a look at the status words after each)."""
    for _ in range(steps // chunk):
        sim.step(chunk)
    return sim


@pytest.mark.parametrize("half_list,mesh,threads", [(True, False, 1), (False, True, 1), (True, True, 2)])
def test_fast_lists_switched_on_while_running_give_the_same_bits(half_list, mesh, threads, monkeypatch):
    """``sim.enable_fast_lists()`` after 1,500 steps of one skin: the rows in place stay valid (every
    margin 0 until the next build), so the next 2,500 steps give the bits of one skin throughout
    (module notes), with fewer builds than one skin in the same steps: one skin rebuilds at least every
    15.8 steps, fast lists about every 50 (module notes), so under 0.6 of one skin's builds leaves room
    for the builds the slow spheres' impacts bring. With a mesh floor the wall kernels compile again
    with the margins."""
    from wdem.simulation.core import Simulation

    monkeypatch.setattr(Simulation, "FAST_STEPS", 50)
    plain, switched = (falling_scene(mesh=mesh).build(dt=1e-5, checks="off", fast_skin=False, half_list=half_list,
                                                      threads=threads) for _ in range(2))
    stepped(plain, 1500)
    stepped(switched, 1500)
    assert not switched.fast_lists
    b_plain, b_switched = plain.stats().list_builds, switched.stats().list_builds
    switched.enable_fast_lists()
    assert switched.fast_lists and switched.fast_skin == pytest.approx(R)
    stepped(plain, 2500)
    stepped(switched, 2500)
    assert_same_motion(plain, switched)
    assert switched.stats().list_builds - b_switched < 0.6 * (plain.stats().list_builds - b_plain)
    switched.enable_fast_lists()  # (on already: nothing changes)
    assert switched.fast_lists


@pytest.mark.parametrize("share,expect", [(0.5, True), (0.05, False)])
def test_fast_lists_switch_on_by_themselves_when_builds_come_often_and_few_spheres_are_fast(share, expect,
                                                                                             monkeypatch):
    """``fast_skin=None`` (on CUDA by default; here forced on the CPU): at a look at the status words,
    with builds at least ``FAST_AUTO_BUILDS`` per 1000 steps (the falling scene: one every 16 steps or
    sooner) and at most ``FAST_AUTO_SHARE`` of the moving spheres fast (a third of them are thrown
    down at 3 m/s, three times the CPU's v_fast = skin / (2 x 50 dt) = 1 m/s, so the share is above
    0.05 and below 0.5), the simulation switches fast lists on; the bits stay those of one skin. After
    the switch (at the first look, step 1000) the builds come about every 50 steps instead of every 16
    or sooner, so the whole run has under 0.75 of one skin's builds (1000 / 16 + 3000 / 50 = 123
    against 250 expected)."""
    from wdem.simulation.core import Simulation

    monkeypatch.setattr(Simulation, "FAST_STEPS", 50)
    monkeypatch.setattr(Simulation, "FAST_AUTO_SHARE", share)
    plain = falling_scene().build(dt=1e-5, checks="off", fast_skin=False)
    auto = falling_scene().build(dt=1e-5, checks="off")
    assert not plain._fast_auto and not auto._fast_auto  # (off on the CPU by default)
    auto._fast_auto = True
    stepped(plain, 4000)
    stepped(auto, 4000)
    assert auto.fast_lists is expect
    assert_same_motion(plain, auto)
    if expect:
        assert auto.stats().list_builds < 0.75 * plain.stats().list_builds
    else:
        assert auto.stats().list_builds == plain.stats().list_builds


def test_fast_lists_switched_on_by_the_rule_go_off_when_most_spheres_are_fast(monkeypatch):
    """The rule's fast lists go off again at a look where at least ``FAST_AUTO_OFF_SHARE`` of the moving
    spheres are fast (a drum whose fill starts to tumble). In the falling scene a third of the spheres
    stay fast (above the CPU's v_fast = 1 m/s) through the run: with ``FAST_AUTO_SHARE`` = 0.5 the rule
    switches on at the first look (step 1000), and with the off share lowered to 0.2 it switches off at
    the next (step 2000). The rows in place are a superset of one skin's, so the run keeps one skin's
    bits throughout; after the off-switch it rebuilds as often as one skin does (within one build: the
    build that the switch's step may add or spare)."""
    from wdem.simulation.core import Simulation

    monkeypatch.setattr(Simulation, "FAST_STEPS", 50)
    monkeypatch.setattr(Simulation, "FAST_AUTO_SHARE", 0.5)
    monkeypatch.setattr(Simulation, "FAST_AUTO_OFF_SHARE", 0.2)
    plain = falling_scene().build(dt=1e-5, checks="off", fast_skin=False)
    auto = falling_scene().build(dt=1e-5, checks="off")
    auto._fast_auto = True  # (off on the CPU by default)
    stepped(plain, 1250)
    stepped(auto, 1250)
    assert auto.fast_lists
    stepped(plain, 1000)
    stepped(auto, 1000)
    assert not auto.fast_lists
    assert_same_motion(plain, auto)
    # (the on-rule's share back below the scene's 0.3, so that it stays off: the two shares of this test
    # would switch it on and off at every look)
    monkeypatch.setattr(Simulation, "FAST_AUTO_SHARE", 0.1)
    b_plain, b_auto = plain.stats().list_builds, auto.stats().list_builds
    stepped(plain, 1750)
    stepped(auto, 1750)
    assert not auto.fast_lists
    assert_same_motion(plain, auto)
    assert abs((auto.stats().list_builds - b_auto) - (plain.stats().list_builds - b_plain)) <= 1


def test_fast_lists_switched_off_by_hand_give_the_same_bits(monkeypatch):
    """``sim.disable_fast_lists()`` after 1,500 steps with fast lists: every threshold is the plain half
    skin again and the rows in place (each sphere's candidates within its margin) stay valid, so the
    next 2,000 steps give the bits of one skin throughout (fast lists change when the rows are built,
    never the motion: module notes). After the switch the run rebuilds as often as one skin (within one
    build: the build that the switch's step may add or spare); the simulation's own rule stays off."""
    from wdem.simulation.core import Simulation

    monkeypatch.setattr(Simulation, "FAST_STEPS", 50)
    plain = falling_scene().build(dt=1e-5, checks="off", fast_skin=False)
    fast = falling_scene().build(dt=1e-5, checks="off", fast_skin=True)
    stepped(plain, 1500)
    stepped(fast, 1500)
    fast.disable_fast_lists()
    assert not fast.fast_lists and fast.fast_skin == 0.0
    b_plain, b_fast = plain.stats().list_builds, fast.stats().list_builds
    stepped(plain, 2000)
    stepped(fast, 2000)
    assert_same_motion(plain, fast)
    assert abs((fast.stats().list_builds - b_fast) - (plain.stats().list_builds - b_plain)) <= 1
    fast.disable_fast_lists()  # (off already: nothing changes)
    assert not fast.fast_lists and not fast._fast_auto


def test_a_snapshot_carries_fast_lists_switched_on_while_running(tmp_path, monkeypatch):
    """A snapshot of a run whose fast lists were switched on while running loads into a new build of
    the same scene (one skin so far): fast lists come on there too, and the run continues bit for bit.
    A snapshot of one skin loads into a run with fast lists (its margins 0 until the next build): that
    run and one of one skin then agree to 1e-9 m after 500 steps (2e-7 of a radius: rounding only,
    since rolling resistance, FRICR = 0.05 here, shares its limiter among a sphere's candidates and
    the fast rows hold more of them; module notes)."""
    from wdem.io import load_snapshot, save_snapshot
    from wdem.simulation.core import Simulation

    monkeypatch.setattr(Simulation, "FAST_STEPS", 50)
    a = falling_scene(fricr=0.05).build(dt=1e-5, checks="off", fast_skin=False)
    stepped(a, 500)
    one_skin = save_snapshot(a, tmp_path / "one.npz")
    a.enable_fast_lists()
    stepped(a, 500)
    path = save_snapshot(a, tmp_path / "fast.npz")
    stepped(a, 500)
    b = falling_scene(fricr=0.05).build(dt=1e-5, checks="off", fast_skin=False)
    load_snapshot(b, path)
    assert b.fast_lists
    stepped(b, 500)
    assert_same_motion(a, b)
    c = falling_scene(fricr=0.05).build(dt=1e-5, checks="off", fast_skin=True)
    d = falling_scene(fricr=0.05).build(dt=1e-5, checks="off", fast_skin=False)
    load_snapshot(c, one_skin)
    load_snapshot(d, one_skin)
    stepped(c, 500)
    stepped(d, 500)
    assert np.allclose(c.positions(), d.positions(), atol=1e-9)  # (rolling resistance: see the module notes)


def test_enable_fast_lists_is_checked():
    sim = falling_scene().build(dt=1e-5, checks="off", safe=False, bsort=10)
    with pytest.raises(ValueError, match="safe=True"):
        sim.enable_fast_lists()
    sim = falling_scene().build(dt=1e-5, checks="off")
    with pytest.raises(ValueError, match="fast_skin must be a length"):
        sim.enable_fast_lists(-1.0)
    with pytest.raises(ValueError, match="fast_skin must be a length"):
        sim.enable_fast_lists(False)
    with pytest.raises(TypeError, match="fast_skin must be a length"):
        sim.enable_fast_lists("wide")
    assert not sim.fast_lists


def test_builds_a_moving_wall_brings_do_not_switch_fast_lists_on(monkeypatch):
    """Builds that come from a turning wall (its points move half the skin between builds) while the
    spheres rest are not the spheres' doing: the fastest sphere moves far less than a quarter of the
    skin between two builds, so fast lists, which lengthen only fast spheres' margins, stay off (as in
    a drum starting to turn, benchmarks/RESULTS.md)."""
    from wdem.simulation.core import Simulation

    monkeypatch.setattr(Simulation, "FAST_AUTO_SHARE", 1.0)
    g = np.stack(np.meshgrid(np.arange(8), np.arange(8), np.arange(3), indexing="ij"), -1).reshape(-1, 3)
    scene = wdem.Scene(gravity=(0, 0, 0), contact=wdem.ContactModel(normk=-2000, ndamp=0.3, fric=0.5))
    scene.add_spheres(g * (2.2 * R) + R, np.full(len(g), R), material=MAT)
    blade = np.array([(0.3, -0.01, -0.01), (0.3, 0.01, -0.01), (0.3, 0.0, 0.01)])
    scene.add_mesh((blade, np.array([(0, 1, 2)])), coupling=wdem.SurfaceCoupling(fric_s=0.5, damp=0.2),
                   motion=wdem.RigidMotion(angular_velocity=20.0, axis=(0.0, 0.0, 1.0), center=(0.0, 0.0, 0.0)))
    sim = scene.build(dt=1e-5, checks="off")
    sim._fast_auto = True
    stepped(sim, 3000)
    assert sim.stats().list_builds >= 30  # (10 per 1000 steps: the wall's trigger, 6 m/s at 0.3 m)
    assert not sim.fast_lists
