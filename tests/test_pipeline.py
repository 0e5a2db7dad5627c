"""The neighbour-list pipeline: completeness, growth on overflow, determinism,
float64, external forces, non-finite states."""

import numpy as np
import pytest

import wdem
from wdem.neighbors import Status
from conftest import requires_cuda, requires_cuda_and_cpu
from helpers import add_closed_box

MAT = wdem.Material(density=2500.0, youngs_modulus=5e6, poisson_ratio=0.3)


def agitated_box(n_side=8, fric=0.4, seed=0, speed=0.5, precision="float32", bsort=None, safe=True,
                 device="cpu", half_list=None, fast_math=None):
    """A dense, shaken box: spheres of 3-5 mm, random velocities, gravity, six planes."""
    rng = np.random.default_rng(seed)
    pitch = 0.0105
    g = (np.arange(n_side) + 0.5) * pitch
    x = np.stack(np.meshgrid(g, g, g, indexing="ij"), -1).reshape(-1, 3)
    r = rng.uniform(0.003, 0.005, len(x))
    v = rng.normal(0, speed, x.shape)
    contact = wdem.ContactModel(ndamp=0.2, tdamp=0.2 if fric else 0.0, fric=fric, fricr=0.01 if fric else 0.0,
                                normk=0.1)
    scene = wdem.Scene(contact=contact)
    scene.add_spheres(x, r, material=MAT, velocities=v)
    add_closed_box(scene, n_side * pitch)
    return scene.build(precision=precision, bsort=bsort, safe=safe, device=device, half_list=half_list,
                       fast_math=fast_math)


# the CPU's two schedules and CUDA's (full lists, steps captured in CUDA graphs)
SCHEDULES = [("cpu", True), ("cpu", False), pytest.param("cuda:0", False, marks=requires_cuda)]

def touching_pairs(x, r):
    from scipy.spatial import cKDTree

    tree = cKDTree(x)
    pairs = tree.query_pairs(2 * r.max(), output_type="ndarray")
    d = np.linalg.norm(x[pairs[:, 0]] - x[pairs[:, 1]], axis=1)
    return pairs[d < r[pairs[:, 0]] + r[pairs[:, 1]]]


def listed(sim, i, j):
    off, cnt, nbr = sim.off.numpy(), sim.cnt.numpy(), sim.nbr.numpy()
    return j in nbr[off[i]: off[i] + cnt[i]]


@pytest.mark.parametrize("half_list", [True, False])
def test_no_contact_is_missed_between_rebuilds(half_list):
    """Safe mode: every touching pair is listed at every step (brute-force KD-tree check): in both
    spheres' rows for full lists, in the lower index's row for half lists; every sphere-plane
    contact is in the sphere's row."""
    sim = agitated_box(speed=1.0, half_list=half_list)
    for _ in range(150):
        sim.step(1)
        x = sim.positions().astype(np.float64)
        for i, j in touching_pairs(x, sim.radii()):
            i, j = min(i, j), max(i, j)
            if half_list:
                assert listed(sim, i, j) and not listed(sim, j, i), (sim.steps, i, j)
            else:
                assert listed(sim, i, j) and listed(sim, j, i), (sim.steps, i, j)
        # plane contacts are row entries N + q: every sphere touching a plane has its entry
        pp, pn = sim.plane_p.numpy().astype(np.float64), sim.plane_n.numpy().astype(np.float64)
        gap = np.einsum("iqk,qk->iq", x[:, None, :] - pp[None], pn) - sim.radii()[:, None]
        for i, q in zip(*np.nonzero(gap < 0.0)):
            assert listed(sim, i, sim.n + q), (sim.steps, i, q)
    assert sim.stats().list_builds > 3  # several rebuilds happened on the way


@pytest.mark.parametrize("half_list", [True, False])
def test_rows_hold_candidates_within_skin_only(half_list):
    sim = agitated_box(half_list=half_list)
    sim.step(10)
    x = sim.xref.numpy().astype(np.float64)
    r = sim.radii()
    off, cnt, nbr = sim.off.numpy(), sim.cnt.numpy(), sim.nbr.numpy()
    pp, pn = sim.plane_p.numpy().astype(np.float64), sim.plane_n.numpy().astype(np.float64)
    assert sim.n_planes > 0
    seen_plane = 0
    for i in range(0, sim.n, 37):
        full = nbr[off[i]: off[i] + cnt[i]]
        assert np.all(np.diff(full) > 0)  # sorted (the history merge relies on it), planes (N + q) last
        planes, row = full[full >= sim.n] - sim.n, full[full < sim.n]
        # a plane is listed exactly when the sphere's centre is within r + skin of it (or behind it)
        dist = np.einsum("qk,qk->q", x[i] - pp, pn)
        assert sorted(planes.tolist()) == np.flatnonzero(dist < r[i] + sim.skin * (1 + 1e-5)).tolist()
        seen_plane += len(planes)
        d = np.linalg.norm(x[row] - x[i], axis=1)
        assert np.all(d < r[row] + r[i] + sim.skin * (1 + 1e-5))
        assert len(set(row.tolist())) == len(row) and i not in row
        if half_list:
            assert np.all(row > i)
    assert seen_plane > 0  # the sample includes spheres near the walls


@pytest.mark.parametrize("device, half_list", SCHEDULES)
def test_list_grows_on_overflow_without_losing_steps(device, half_list):
    """A pair list sized too small grows; the result equals a run that never overflowed."""
    ref = agitated_box(seed=2, half_list=half_list, device=device)
    ref.step(300)
    sim = agitated_box(seed=2, half_list=half_list, device=device)
    sim._allocate_lists(16)  # force an overflow at the next rebuild
    st = sim.status.numpy()
    st[Status.REBUILD] = 1
    sim.status.assign(st)
    sim.step(300)
    assert sim.capacity > 16
    assert sim.steps == 300
    # the device halted at the full list and skipped the rest of its chunk: launched again (SimStats;
    # the agitated box's own lists also grow once or twice as it spreads, in both runs)
    assert sim.stats().steps_redone > ref.stats().steps_redone
    np.testing.assert_array_equal(sim.positions(), ref.positions())
    np.testing.assert_array_equal(sim.angular_velocities(), ref.angular_velocities())


@pytest.mark.parametrize("device, half_list", SCHEDULES)
def test_history_backup_grows_on_overflow_without_losing_steps(device, half_list):
    """The compact history backup (entries with a spring) sized too small for the contacts grows
    at the next rebuild (the steps are redone, the lists kept); the result equals a run whose
    backup was large enough, and the springs survive (a run that lost them would differ)."""
    ref = agitated_box(seed=5, half_list=half_list, device=device)
    ref.step(300)
    sim = agitated_box(seed=5, half_list=half_list, device=device)
    sim.step(100)
    hist = sim.hist.numpy()
    xi = hist["xi"] if hist.dtype.names else hist  # the spring (with the resolved scheme's rate folded in)
    springs = int(np.count_nonzero(np.linalg.norm(xi, axis=1)))
    assert springs > 64  # more than the smallest backup holds
    sim._allocate_backup(1)  # the minimum, 64 entries: the next (scheduled) rebuild overflows it
    assert sim.backup_capacity == 64
    sim.step(200)
    assert sim.backup_capacity > 64 and sim.steps == 300
    np.testing.assert_array_equal(sim.positions(), ref.positions())
    np.testing.assert_array_equal(sim.angular_velocities(), ref.angular_velocities())


def test_full_history_backup_grows_at_a_host_look_without_a_redo():
    """A history backup that the last build filled beyond GROW_AHEAD (here exactly) grows at the host's
    next look, ahead of an overflow at a later build, which would halt the device and redo the steps
    since the look; the run is bitwise the one whose backup never filled."""
    ref = agitated_box(seed=5, half_list=False)
    ref.step(300)
    sim = agitated_box(seed=5, half_list=False)
    sim.step(100)
    need = int(sim.status.numpy()[Status.BACKUP_NEED])
    assert need > 64  # springs were backed up at the last build (more than the smallest backup)
    sim._allocate_backup(need)  # the last build's springs fill it exactly
    redone = sim.stats().steps_redone
    sim.step(1)  # a look at the status words
    assert sim.backup_capacity > need and sim.stats().steps_redone == redone  # grown, not by an overflow
    sim.step(199)
    np.testing.assert_array_equal(sim.positions(), ref.positions())
    np.testing.assert_array_equal(sim.angular_velocities(), ref.angular_velocities())


def test_crowded_buckets_list_every_candidate_without_a_redo():
    """The compact cell bins hold any number of spheres per bucket (wdem.neighbors): a 6 x 6 x 6 lattice
    binned with cells as wide as a large sphere's reach puts dozens of spheres in a bucket. Reference:
    the directed candidate pairs counted by brute force, |x_i - x_j| < r_i + r_j + skin (full lists list
    each pair twice); exact (integer counts), and no step is redone."""
    g = (np.arange(6) + 0.5) * 0.0108  # (at rest: gaps of 0.8 mm, within the 1 mm skin)
    x = np.stack(np.meshgrid(g, g, g, indexing="ij"), -1).reshape(-1, 3)
    scene = wdem.Scene(gravity=(0.0, 0.0, 0.0), contact=wdem.ContactModel(normk=0.1))
    scene.add_spheres(x, 0.005, material=MAT)
    scene.add_spheres(np.array([[0.5, 0.5, 0.5]]), 0.04, material=MAT)  # (far off: cells of about 8 spacings)
    sim = scene.build(half_list=False, checks="off")
    sim.step(10)
    counts = sim._grid.counts.numpy()[:-1]
    assert counts.max() >= 27 and counts.sum() == sim.n
    pos, rad = sim.positions(), sim.radii()
    d = np.linalg.norm(pos[:, None] - pos[None], axis=2)
    reach = rad[:, None] + rad[None] + sim.skin
    expected = int(np.sum((d < reach) & ~np.eye(sim.n, dtype=bool)))
    assert sim.pair_list_size() == expected
    assert sim.stats().steps_redone == 0 and sim.stats().cell_capacity == sim.n


@pytest.mark.parametrize("device, half_list", SCHEDULES)
def test_results_do_not_depend_on_the_hash_grid_buckets(device, half_list):
    """A grid wrapped onto the fewest buckets (4 per axis: distant cells share buckets, which then hold
    many spheres each) lists the same candidates as the grid the build chooses; rows are sorted, so the
    trajectories agree bit for bit."""
    ref = agitated_box(seed=4, half_list=half_list, device=device)
    ref.step(300)
    sim = agitated_box(seed=4, half_list=half_list, device=device)
    assert np.prod(sim._grid_dims) > 64
    sim._grid_dims = (4, 4, 4)
    sim._allocate_cells()
    st = sim.status.numpy()
    st[Status.REBUILD] = 1
    sim.status.assign(st)
    sim.step(300)
    assert sim._grid.counts.numpy()[:-1].max() > 8
    np.testing.assert_array_equal(sim.positions(), ref.positions())
    np.testing.assert_array_equal(sim.velocities(), ref.velocities())


def test_history_survives_rebuild():
    """A sphere resting on another under a sideways load keeps its tangential spring across
    rebuilds: with BSORT = 1 (rebuild every step) the result equals BSORT = None."""
    results = []
    for bsort in (None, 1):
        contact = wdem.ContactModel(ndamp=0.5, tdamp=0.5, fric=0.5, normk=0.1)
        scene = wdem.Scene(gravity=(0, 0, -9.81), contact=contact)
        scene.add_spheres([[0, 0, 0], [0.002, 0, 0.0099]], 0.005, material=MAT, fixed=np.array([True, False]))
        sim = scene.build(bsort=bsort)
        sim.step(3000)
        results.append(sim.positions())
        if bsort == 1:
            assert sim.stats().list_builds >= 3000
    np.testing.assert_array_equal(results[0], results[1])


@pytest.mark.parametrize("device, half_list", SCHEDULES)
def test_determinism(device, half_list):
    """The same scene run twice on the same device gives bitwise identical states (no atomics in
    the gather; the CPU runs serially)."""
    a = agitated_box(seed=4, half_list=half_list, device=device)
    b = agitated_box(seed=4, half_list=half_list, device=device)
    a.step(400)
    b.step(400)
    for fa, fb in ((a.positions, b.positions), (a.velocities, b.velocities),
                   (a.angular_velocities, b.angular_velocities)):
        assert np.array_equal(fa(), fb())


def test_half_list_matches_full_list():
    """The two schedules compute the same forces (summed in another order): float64 states agree
    to rounding after 200 steps of an agitated box with friction and rolling."""
    a = agitated_box(seed=5, precision="float64", half_list=True)
    b = agitated_box(seed=5, precision="float64", half_list=False)
    a.step(200)
    b.step(200)
    np.testing.assert_allclose(a.positions(), b.positions(), atol=1e-9)
    np.testing.assert_allclose(a.angular_velocities(), b.angular_velocities(), atol=1e-5)


def test_float64_matches_float32():
    a = agitated_box(seed=6, precision="float32")
    b = agitated_box(seed=6, precision="float64")
    assert b.positions().dtype == np.float64
    a.step(50)
    b.step(50)
    np.testing.assert_allclose(a.positions(), b.positions(), atol=1e-5)


def test_fast_math_must_be_a_bool_or_none():
    """A misspelt flag (a string is truthy) is refused with the accepted values, not taken as True."""
    scene = wdem.Scene(contact=wdem.ContactModel())
    scene.add_spheres([[0, 0, 0]], 0.01, material=MAT)
    with pytest.raises(TypeError, match="fast_math must be True, False or None"):
        scene.build(fast_math="no")
    assert not scene.build(fast_math=None)._fast_math  # the CPU default: IEEE math


def test_external_force_acts():
    """A constant external force F on a free sphere: x(t) = x0 + F t^2 / (2 m) (leapfrog is exact
    for constant force up to the half-step offset x0 + F dt t / (2m))."""
    scene = wdem.Scene(gravity=(0, 0, 0), contact=wdem.ContactModel())
    scene.add_spheres([[0, 0, 0]], 0.01, material=MAT)
    sim = scene.build(dt=1e-4, precision="float64")
    m = sim.masses()[0]
    sim.set_external_forces([[1e-3, 0, 0]])
    sim.step(1000)
    t = sim.time
    a = 1e-3 / m
    assert sim.positions()[0, 0] == pytest.approx(0.5 * a * t * t + 0.5 * a * sim.dt * t, rel=1e-9)
    assert isinstance(sim.external_forces, type(sim.state))  # a device array, zero-copy


@pytest.mark.parametrize("device", ["cpu", pytest.param("cuda:0", marks=requires_cuda)])
def test_nan_stops_with_step_and_index(device):
    """A non-finite state halts at its step with the sphere's index (on CUDA with the default fast
    math too: it approximates division and roots but keeps IEEE infinities and NaNs)."""
    scene = wdem.Scene(gravity=(0, 0, 0), contact=wdem.ContactModel())
    scene.add_spheres([[0, 0, 0], [1, 0, 0]], 0.01, material=MAT)
    sim = scene.build(dt=1e-4, device=device)
    sim.step(5)
    forces = np.zeros((2, 3))
    forces[1, 0] = np.finfo(np.float32).max
    sim.set_external_forces(forces)
    sim.external_forces.assign(np.array([[0, 0, 0], [np.inf, 0, 0]], dtype=np.float32))
    with pytest.raises(FloatingPointError, match=r"step 6 .*sphere 1"):
        sim.step(10)


@requires_cuda_and_cpu
def test_cpu_and_cuda_agree():
    """The same scene on the CPU (half lists) and CUDA (full-list gather, CUDA graphs): 100 float32
    steps of an agitated frictional box. Reference: the CPU run. Tolerance: 1e-5 m on positions of
    ~0.08 m (1e-4 relative: float32 rounding, summed in another order, grown over 100 steps of
    colliding spheres) and 5e-4 m/s on velocities of ~0.5 m/s."""
    a = agitated_box(seed=8, device="cpu")
    b = agitated_box(seed=8, device="cuda:0")
    a.step(100)
    b.step(100)
    np.testing.assert_allclose(a.positions(), b.positions(), atol=1e-5)
    np.testing.assert_allclose(a.velocities(), b.velocities(), atol=5e-4)


def test_graph_replay_matches_direct_launches():
    """The captured step loop (capture_if for the rebuild, ping-pong buffers, 20 steps per graph)
    replays exactly what direct launches do. Warp captures on the CPU too, so this checks the
    capture logic the CUDA path uses; 50 steps also cover the odd-parity entry and the tail."""
    a = agitated_box(seed=12, half_list=False)
    b = agitated_box(seed=12, half_list=False)
    b.use_graph = True
    a.step(1)
    b.step(1)  # odd parity before the first graph
    a.step(49)
    b.step(49)
    assert b.graph_launches >= 2  # replayed (a list overflow on the way recaptures it)
    assert np.array_equal(a.positions(), b.positions())
    assert np.array_equal(a.angular_velocities(), b.angular_velocities())


def test_rolling_shares_stored_with_the_rows():
    """Each sphere entry k of row i stores max(deg_i, deg_j, 1) (uint8), saturated at 255: a
    sphere of radius 15 r ringed by ~450 small ones has a degree above 255, and entries that
    reach it hold 255 (the step kernel then reads the degrees itself)."""
    from wdem.neighbors import SHARE_SATURATED

    rng = np.random.default_rng(0)
    small, big = 0.001, 0.015
    d = rng.normal(size=(6000, 3))
    d /= np.linalg.norm(d, axis=1)[:, None]
    shell = d * (big + small * 1.02)
    keep = [0]
    for k in range(1, len(shell)):  # a non-overlapping shell of small spheres
        if np.min(np.linalg.norm(shell[keep] - shell[k], axis=1)) > 2.05 * small:
            keep.append(k)
    x = np.vstack([[0.0, 0.0, 0.0], shell[keep]])
    r = np.r_[big, np.full(len(keep), small)]
    contact = wdem.ContactModel(ndamp=0.2, tdamp=0.2, fric=0.4, fricr=0.01, normk=0.1)
    scene = wdem.Scene(gravity=(0, 0, 0), contact=contact)
    scene.add_spheres(x, r, material=MAT)
    for half_list in (True, False):
        sim = scene.build(half_list=half_list)
        sim.step(2)
        off, cnt, nbr, deg = sim.off.numpy(), sim.cnt.numpy(), sim.nbr.numpy(), sim.deg.numpy()
        share = sim.share.numpy()
        assert deg[0] > SHARE_SATURATED
        saturated = 0
        for i in range(sim.n):
            for k in range(off[i], off[i] + cnt[i]):
                j = nbr[k]
                want = min(max(deg[i], deg[j], 1), SHARE_SATURATED)
                assert share[k] == want, (i, j)
                saturated += want == SHARE_SATURATED
        assert saturated > 0


@requires_cuda
def test_cuda_fast_math_matches_ieee_math():
    """CUDA's default fast math (approximate division and square roots, within 2 ulp of float32)
    against IEEE-rounded math: 100 steps of the agitated frictional box. Reference: the IEEE run.
    Tolerance as for the CPU-CUDA comparison (1e-5 m, 5e-4 m/s): rounding differences of a few
    ulp, grown over 100 steps of colliding spheres."""
    a = agitated_box(seed=8, device="cuda:0")
    b = agitated_box(seed=8, device="cuda:0", fast_math=False)
    assert a._fast_math and not b._fast_math
    a.step(100)
    b.step(100)
    np.testing.assert_allclose(a.positions(), b.positions(), atol=1e-5)
    np.testing.assert_allclose(a.velocities(), b.velocities(), atol=5e-4)


def test_cpu_steps_replay_as_graphs_by_default():
    """On the CPU the step loop replays as Warp's recorded graph by default (one native call per
    ``graph_steps`` steps, no Python launch per kernel). Reference: the same run launched kernel by
    kernel. Half lists (the CPU's schedule from 1000 spheres), 61 steps: an odd first step, three
    graphs with rebuilds inside, a tail. Bitwise: the replay runs the very same kernels in the same
    order on the same arrays."""
    a = agitated_box(seed=5, speed=1.0, half_list=True)
    b = agitated_box(seed=5, speed=1.0, half_list=True)
    b.use_graph = False
    assert a.use_graph  # the default
    for sim in (a, b):
        sim.step(1)
        sim.step(60)
    assert a.graph_launches >= 2 and b.graph_launches == 0
    assert a.stats().list_builds == b.stats().list_builds > 1
    assert np.array_equal(a.positions(), b.positions())
    assert np.array_equal(a.velocities(), b.velocities())
    assert np.array_equal(a.angular_velocities(), b.angular_velocities())


@pytest.mark.parametrize("half_list", [True, False])
def test_rows_on_a_wrapped_grid_match_brute_force(half_list):
    """The 27-bucket scan on a hash grid that wraps: spheres spread over 3 m (negative coordinates
    too) while the grid has far fewer cells along x, so each bucket holds several distant cells.
    Reference: every pair with |x_i - x_j| < r_i + r_j + skin by a KD-tree (the definition of a
    candidate); the rows must hold exactly these (both rows for full lists, the lower index's for
    half lists). Exact: a set comparison."""
    from scipy.spatial import cKDTree

    rng = np.random.default_rng(3)
    r0 = 0.003
    pts = rng.uniform((-1.5, 0.0, -0.02), (1.5, 0.03, 0.01), (6000, 3))
    tree = cKDTree(pts)
    keep = np.ones(len(pts), bool)
    for i, j in tree.query_pairs(2.02 * r0):  # no initial overlaps: drop one of each close pair
        if keep[i] and keep[j]:
            keep[j] = False
    x = pts[keep]
    r = np.full(len(x), r0)
    scene = wdem.Scene(gravity=(0, 0, 0), contact=wdem.ContactModel(ndamp=0.2, tdamp=0.2, fric=0.3, normk=0.1))
    scene.add_spheres(x, r, material=MAT)
    sim = scene.build(half_list=half_list)
    assert sim._grid_dims[0] * sim._cell < 0.5 * 3.0  # the grid wraps along x several times
    xr = sim.xref.numpy().astype(np.float64)
    want = {tuple(p) for p in cKDTree(xr).query_pairs(2 * r0 + sim.skin, output_type="ndarray")
            if np.linalg.norm(xr[p[0]] - xr[p[1]]) < 2 * r0 + sim.skin}
    assert len(want) > 100
    off, cnt, nbr = sim.off.numpy(), sim.cnt.numpy(), sim.nbr.numpy()
    got = set()
    for i in range(sim.n):
        for j in nbr[off[i]:off[i] + cnt[i]]:
            got.add((i, int(j)))
    if half_list:
        assert got == want
    else:
        assert got == want | {(j, i) for i, j in want}


@pytest.mark.parametrize("device", ["cpu", pytest.param("cuda:0", marks=requires_cuda)])
def test_list_builds_keep_their_candidates_once_they_come_often(device):
    # CUDA scans the 27 cells twice per list build (count, then fill) until the builds come at
    # least KEEP_BUILDS times per 1000 steps; then the count keeps its candidates for the fill (the
    # same kernels, the number kept given at launch). The
    # rows are the same bit for bit either way (each row is sorted), so the run must be bitwise the
    # one that kept them from the start. On the CPU: its full lists, started without keeping and
    # with the CUDA rule switched on. Spheres falling fast through a sparse column rebuild the
    # lists every few tens of steps.
    from wdem.simulation.lists import ListsMixin

    rng = np.random.default_rng(3)
    r = 0.002
    pos = np.column_stack([rng.uniform(0, 0.05, 300), rng.uniform(0, 0.05, 300), rng.uniform(0.01, 0.3, 300)])
    keep = pos[np.argsort(pos[:, 2])]
    ok = [0]
    for k in range(1, len(keep)):  # no initial overlaps
        if np.min(np.linalg.norm(keep[ok] - keep[k], axis=1)) > 2.2 * r:
            ok.append(k)
    pos = keep[ok]

    def scene():
        s = wdem.Scene(gravity=(0, 0, -9.81), contact=wdem.ContactModel(ndamp=0.3, fric=0.4))
        s.add_spheres(pos, r, material=wdem.Material(density=2500.0, youngs_modulus=1e7, poisson_ratio=0.3),
                      velocities=np.tile([0.0, 0.0, -3.0], (len(pos), 1)))
        s.add_plane((0, 0, 0), (0, 0, 1))
        return s

    ref = scene().build(device=device, half_list=False, dt=2e-5)
    sim = scene().build(device=device, half_list=False, dt=2e-5)
    if device == "cpu":
        assert ref._keep > 0  # (the CPU keeps them always)
        sim._make_list_kernels(0, at_launch=True)  # (CUDA's kernels: the number kept given at launch)
        sim._keep_later = True
    else:
        ref._keep_candidates(ListsMixin.KEEP_CUDA)  # kept from the start
        ref._keep_later = False
    assert sim._keep == 0 and sim._keep_later
    kernels = sim._nk
    for s in (ref, sim):
        s.step(3000)
    assert sim._keep == ListsMixin.KEEP_CUDA, "the builds came often: the count keeps its candidates"
    assert sim._nk is kernels, "the switch compiles nothing: the same kernels, another launch argument"
    assert sim.stats().list_builds * 1000 >= ListsMixin.KEEP_BUILDS * 3000
    np.testing.assert_array_equal(sim.positions(), ref.positions())
    np.testing.assert_array_equal(sim.velocities(), ref.velocities())
    # a bed at rest keeps scanning twice (no scratch)
    rest = wdem.Scene(gravity=(0, 0, -9.81), contact=wdem.ContactModel(ndamp=0.3, fric=0.4))
    rest.add_spheres([[0.0, 0.0, r * 0.999]], r, material=wdem.Material(density=2500.0, youngs_modulus=1e7,
                                                                       poisson_ratio=0.3))
    rest.add_plane((0, 0, 0), (0, 0, 1))
    calm = rest.build(device=device, half_list=False)
    if device == "cpu":
        calm._make_list_kernels(0, at_launch=True)
        calm._keep_later = True
    calm.step(3000)
    assert calm._keep == 0


def test_pair_list_grows_ahead_of_an_overflow_with_the_same_bits():
    """A compacting packing (a loose 12^3 lattice, gaps of 0.6 r, squeezed towards its centre at 6 /s
    times the distance from it, up to 0.74 m/s) needs ever more pair-list entries. An overflow halts the device and redoes every step
    since the host's last look at the status (``check_interval``); growing the list at a look when
    the next build may fill it (``ListsMixin.GROW_AHEAD``: the last need plus its growth since the
    look before) redoes fewer steps. Results are bitwise the same: the rows do not depend on the
    capacity (no tolerance). Measured over 6,000 steps: 1,124 steps redone without, 416 with."""
    import wdem as _w

    g = np.stack(np.meshgrid(*[np.arange(12)] * 3, indexing="ij"), -1).reshape(-1, 3).astype(float)
    r = 0.005
    x = g * 2.6 * r
    c = x.mean(axis=0)
    v = -6.0 * (x - c)
    runs = {}
    for ahead in (float("inf"), _w.Simulation.GROW_AHEAD):
        scene = _w.Scene(gravity=(0, 0, 0), contact=_w.ContactModel(normk=-2000, ndamp=0.3, fric=0.5))
        scene.add_spheres(x, np.full(len(x), r), material=_w.Material(density=2500.0, youngs_modulus=1e7,
                                                                      poisson_ratio=0.3), velocities=v)
        sim = scene.build(dt=1e-5, checks="off")
        sim.GROW_AHEAD = ahead
        sim.step(6000)
        runs[ahead] = sim
    late, ahead = runs[float("inf")], runs[_w.Simulation.GROW_AHEAD]
    assert np.array_equal(late.positions(), ahead.positions())
    assert late.stats().steps_redone > 0
    assert ahead.stats().steps_redone < late.stats().steps_redone
