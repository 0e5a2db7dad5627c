"""Numerical stability on hard cases. Each test states what "stable" means in numbers.

CI-sized versions; the long versions run with --runslow.
"""

import math

import numpy as np
import pytest

import wdem

MAT = wdem.Material(density=2500.0, youngs_modulus=5e6, poisson_ratio=0.3)


def boxed(scene, lo, hi, floor_only=False):
    scene.add_plane((0, 0, lo[2]), (0, 0, 1))
    if floor_only:
        return
    scene.add_plane((lo[0], 0, 0), (1, 0, 0))
    scene.add_plane((hi[0], 0, 0), (-1, 0, 0))
    scene.add_plane((0, lo[1], 0), (0, 1, 0))
    scene.add_plane((0, hi[1], 0), (0, -1, 0))


def rsa(radii, lo, hi, rng):
    """Random sequential addition without overlap (largest first)."""
    order = np.argsort(-radii)
    pos = np.zeros((len(radii), 3))
    placed = []
    for k in order:
        r = radii[k]
        for _ in range(100000):
            p = rng.uniform(np.asarray(lo) + r, np.asarray(hi) - r)
            if not placed or np.all(np.linalg.norm(pos[placed] - p, axis=1) > radii[placed] + r):
                break
        else:
            raise RuntimeError("rsa: no room")
        pos[k] = p
        placed.append(k)
    return pos


def settle(sim, t_max, chunk_time=0.01, threshold=1e-6):
    """Run until KE < threshold x peak; return (time settled, KE history, deepest transient floor overlap)."""
    chunk = max(1, int(round(chunk_time / sim.dt)))
    ke = []
    r = sim.radii()
    deepest = 0.0
    while sim.time < t_max:
        sim.step(chunk)
        x = sim.positions()
        assert np.all(np.isfinite(x))
        assert np.all(x[:, 2] > 0.0), "a sphere centre crossed the floor"
        deepest = max(deepest, float(np.max((r - x[:, 2]) / r)))
        ke.append(sim.kinetic_energy())
        if ke[-1] < threshold * max(ke):
            return sim.time, ke, deepest
    return None, ke, deepest


def test_polydisperse_10_to_1_bed():
    """8 spheres of 10 mm among 400 of 1 mm. Stable: settles (KE < 1e-6 of peak within 2 s), no
    centre crosses the floor, and the deepest resting overlap stays within 1.5x the static bound:
    a 10 mm sphere's weight (0.103 N) carried by a single 1 mm sphere, over the pair stiffness
    Kn = NORMK k r1 k r2 / (k r1 + k r2) = 379 N/m, i.e. 27% of the small radius."""
    rng = np.random.default_rng(11)
    radii = np.concatenate([np.full(8, 0.010), np.full(400, 0.001)])
    box = 0.045
    pos = rsa(radii, (0, 0, 0), (box, box, 0.08), rng)
    scene = wdem.Scene(contact=wdem.ContactModel(ndamp=0.7, tdamp=0.4, fric=0.4, fricr=0.01, normk=0.1))
    scene.add_spheres(pos, radii, material=MAT)
    boxed(scene, (0, 0, 0), (box, box, 0))
    sim = scene.build()
    t_settled, ke, _ = settle(sim, 2.0)
    assert t_settled is not None, f"KE/peak = {ke[-1] / max(ke):.2e} at 2 s"
    x = sim.positions()
    assert np.all((x[:, :2] > 0) & (x[:, :2] < box))
    k = MAT.bulk_modulus
    kn = 0.1 * (k * 0.001) * (k * 0.010) / (k * 0.001 + k * 0.010)
    weight = 4 / 3 * math.pi * 0.010**3 * MAT.density * 9.81
    assert sim.max_overlap() < 1.5 * weight / kn / 0.001


def test_heavy_sphere_on_light_ones():
    """A sphere 1000x denser than the nine it rests on. Stable: no NaN, it stays on top (centre more
    than one radius above the light layer's centres), overlaps stay below 3x the static value
    W / (n Kn cos) (~0.5% of r), and its oscillation decays (damping acts through m* ~ m_light, so
    slowly)."""
    r = 0.005
    g = (np.arange(3) - 1) * 2 * r
    layer = np.stack(np.meshgrid(g, g, indexing="ij"), -1).reshape(-1, 2)
    light = np.column_stack([layer, np.full(9, r)])
    heavy = np.array([[r, r, r + 2 * r * math.sqrt(0.5)]])  # touching the four below it
    contact = wdem.ContactModel(ndamp=0.5, tdamp=0.3, fric=0.5, normk=-1e5)
    scene = wdem.Scene(contact=contact)
    scene.add_spheres(light, r, material=MAT)
    scene.add_spheres(heavy, r, material=wdem.Material(2500.0 * 1000, 5e6, 0.3))
    scene.add_plane()
    sim = scene.build()
    m_h = sim.masses()[-1]
    w_static = m_h * 9.81 / (4 * 1e5 * math.sqrt(0.5))  # 4 contacts at 45 degrees
    ke_first, ke_last = None, None
    deepest = 0.0
    for k in range(50):
        sim.step(int(0.01 / sim.dt))
        x = sim.positions()
        assert np.all(np.isfinite(x))
        assert x[-1, 2] > r + r, "the heavy sphere sank through the layer"
        deepest = max(deepest, sim.max_overlap())
        if k == 5:
            ke_first = sim.kinetic_energy()
        ke_last = sim.kinetic_energy()
    assert deepest * r < 3 * w_static + 1e-9, (deepest * r, w_static)
    assert ke_last < ke_first


def test_initial_overlaps_resolved_gently():
    """A lattice compressed so that neighbours overlap by 50% of the radius. Without treatment the
    springs shoot spheres apart (> 0.5 m/s within 200 steps); resolve_overlaps() brings the deepest
    overlap below 1% of the radius, leaves every sphere at rest, moves none much further than the
    uniform expansion to touching (pitch 1.5 r -> 2 r: the far corner moves 5 x 0.5 r x sqrt(3) =
    4.3 r; bound 5 r), and keeps every speed at the cap (1% of r per step) throughout."""
    r = 0.005
    g = np.arange(6) * 1.5 * r + r
    x0 = np.stack(np.meshgrid(g, g, g, indexing="ij"), -1).reshape(-1, 3)

    def build():
        scene = wdem.Scene(contact=wdem.ContactModel(ndamp=0.3, tdamp=0.3, fric=0.5))
        scene.add_spheres(x0, r, material=MAT)
        scene.add_plane()
        return scene.build()

    wild = build()
    wild.step(200)
    assert np.abs(wild.velocities()).max() > 0.5

    sim = build()
    assert sim.max_overlap() == pytest.approx(0.5, rel=1e-4)
    steps = sim.resolve_overlaps(tolerance=0.01)
    assert steps > 0 and sim.time == 0.0
    assert sim.max_overlap() < 0.01
    assert np.all(sim.velocities() == 0) and np.all(sim.angular_velocities() == 0)
    assert np.max(np.linalg.norm(sim.positions() - x0, axis=1)) < 5 * r
    # the cap held: nobody moved faster than 1% of r per step on average
    assert np.max(np.linalg.norm(sim.positions() - x0, axis=1)) <= steps * 0.01 * r * 1.0001
    sim.step(500)  # and the run continues quietly from rest under gravity
    assert np.abs(sim.velocities()).max() < 0.5


def test_fast_impact_on_bed_does_not_tunnel():
    """A steel sphere at 100 m/s onto a three-layer bed of glass beads on a floor. Stable: the
    impactor never passes the floor or more than one bead diameter into the bed's bottom layer,
    no centre crosses the floor, and no contact overlaps by more than 60% of a radius (the
    head-on bound v sqrt(m*/Kn) = 40% of r here)."""
    r = 0.002
    g = (np.arange(6) + 0.5) * 2.02 * r
    layer = np.stack(np.meshgrid(g, g, indexing="ij"), -1).reshape(-1, 2)
    bed = np.concatenate([np.column_stack([layer, np.full(len(layer), r + k * 2.02 * r)]) for k in range(3)])
    c = g.mean()
    impactor = np.array([[c, c, 6 * 2.02 * r + r]])
    glass = wdem.Material(2500.0, 7e10, 0.22)
    steel = wdem.Material(7800.0, 2.1e11, 0.3)
    scene = wdem.Scene(contact=wdem.ContactModel(ndamp=0.3, tdamp=0.3, fric=0.3, normk=0.1))
    scene.add_spheres(bed, r, material=glass)
    scene.add_spheres(impactor, r, material=steel, velocities=[[0, 0, -100.0]])
    scene.add_plane()
    sim = scene.build()
    assert 100.0 * sim.dt <= 0.1 * r * 1.0001  # the automatic dt resolves the impactor's motion
    deepest = 0.0
    for _ in range(400):
        sim.step(2)
        x = sim.positions()
        assert np.all(np.isfinite(x))
        assert np.all(x[:, 2] > 0.0)
        assert x[-1, 2] > r, "the impactor tunnelled through the bed"
        deepest = max(deepest, sim.max_overlap())
    assert deepest < 0.6, deepest


def resting_pile(fricr, seed=3, rolling="constant"):
    """150 spheres poured into a box onto a floor carpeted by fixed spheres (a rough base, so that
    the bed cannot slide as a block), settled."""
    rng = np.random.default_rng(seed)
    r = 0.004
    g = (np.arange(8) + 0.5) * 2 * r
    base = np.stack(np.meshgrid(g, g, indexing="ij"), -1).reshape(-1, 2)
    base = np.column_stack([base, np.full(len(base), r)])
    radii = rng.uniform(0.8, 1.0, 150) * r
    side = 16 * r
    loose = rsa(radii, (0, 0, 3 * r), (side, side, 0.07), rng)
    scene = wdem.Scene(contact=wdem.ContactModel(ndamp=0.7, tdamp=0.4, fric=0.5, fricr=fricr, normk=0.1,
                                                 rolling=rolling))
    scene.add_spheres(base, r, material=MAT, fixed=np.ones(len(base), dtype=bool))
    scene.add_spheres(loose, radii, material=MAT)
    boxed(scene, (0, 0, 0), (side, side, 0))
    sim = scene.build()
    t, ke, _ = settle(sim, 3.0, threshold=1e-5)
    assert t is not None, f"pile did not settle: KE/peak {ke[-1] / max(ke):.2e}"
    sim.run(1.0)  # let the last slow rearrangements finish before the rest phase
    return sim, max(ke)


def check_pile_at_rest(sim, ke_peak, steps):
    """No jitter: the kinetic energy never grows above its value at the start of the rest phase
    (x 1.5, for sampling noise) -- energy is not pumped in. No creep: the bed's mean height changes
    by < 1e-4 of a radius and 99% of the spheres move < 1e-3 of their radius over the run (a few
    rattlers -- spheres held by near-zero contact forces -- may keep a small spin: nothing in the
    model stops a sphere that barely touches its cage)."""
    free = ~sim.fixed()
    x0 = sim.positions().astype(np.float64)
    r = sim.radii()
    ke0 = sim.kinetic_energy()
    assert ke0 < 1e-5 * ke_peak
    chunk = steps // 10
    for _ in range(10):
        sim.step(chunk)
        assert sim.kinetic_energy() < 1.5 * ke0 + 1e-12 * ke_peak
    x1 = sim.positions().astype(np.float64)
    moved = (np.linalg.norm(x1 - x0, axis=1) / r)[free]
    assert np.percentile(moved, 99) < 1e-3, np.percentile(moved, 99)
    dz = abs(float(np.mean(x1[free, 2] - x0[free, 2]))) / float(np.mean(r[free]))
    assert dz < 1e-4, dz


def test_resting_pile_no_creep_no_jitter():
    # The poured pile's final packing is chaotic: a rounding-level change (e.g. the order in
    # which a sphere sums its contacts) yields another realisation. Seeds 1-4 all pass at the
    # commit that added this note; with plane forces summed into the pair sum instead of after
    # it, seeds 2 and 3 jittered (the constant-torque model's weakness, see the xfail below).
    sim, peak = resting_pile(fricr=0.01)
    check_pile_at_rest(sim, peak, 20000)


@pytest.mark.slow
def test_resting_pile_no_creep_no_jitter_1e5_steps():
    sim, peak = resting_pile(fricr=0.01)
    check_pile_at_rest(sim, peak, 100000)


@pytest.mark.xfail(strict=True, reason=(
    "known defect: the constant-torque rolling resistance cannot hold a resting sphere exactly. Its "
    "limiter (the torque may not reverse the relative spin within a step) is shared among a sphere's "
    "candidate contacts; per contact it overshot (141 of 150 resting spheres above 1e-5 m/s, kicks to "
    "0.07 m/s), shared it holds too little (about 65 of 150 above 1e-5 m/s, single spins creeping from "
    "0.14 to 0.2 rad/s over 1.5 s at FRICR = 0.1). The EPSD model (rolling=\"epsd\") holds it: "
    "test_epsd_rolling_pile_at_rest"))
def test_rolling_resistance_pile_at_rest():
    """FRICR = 0.1 (the constant-torque model, whose torque limiter must not make resting spheres
    rock back and forth): the pile neither creeps nor jitters (criteria as above), and no sphere
    spins faster than 0.01 rad/s at the end."""
    sim, peak = resting_pile(fricr=0.1)
    check_pile_at_rest(sim, peak, 20000)
    w = sim.angular_velocities()
    assert np.max(np.abs(w)) < 1e-2


def test_dt_at_0_9_of_the_estimate():
    """dt = 0.9 x the critical estimate on an agitated, damped, frictional box under gravity.
    Stable: no NaN, and the total energy (kinetic + gravitational + elastic is dissipated, never
    created): KE + m g z never exceeds its initial value by more than 1%."""
    rng = np.random.default_rng(2)
    n_side = 6
    pitch = 0.0105
    g = (np.arange(n_side) + 0.5) * pitch
    x = np.stack(np.meshgrid(g, g, g, indexing="ij"), -1).reshape(-1, 3)
    r = rng.uniform(0.004, 0.005, len(x))
    v = rng.normal(0, 0.3, x.shape)
    contact = wdem.ContactModel(ndamp=0.5, tdamp=0.5, fric=0.5, fricr=0.01, normk=0.1)
    scene = wdem.Scene(contact=contact)
    scene.add_spheres(x, r, material=MAT, velocities=v)
    L = n_side * pitch
    boxed(scene, (0, 0, 0), (L, L, 0))
    dt_crit = wdem.critical_time_step(scene.sphere_arrays(), contact)
    sim = scene.build(dt=0.9 * dt_crit)
    m = sim.masses()

    def energy():
        p = sim.positions().astype(np.float64)
        return sim.kinetic_energy() + float(np.sum(m * 9.81 * p[:, 2]))

    e0 = energy()
    for _ in range(20):
        sim.step(100)
        assert np.all(np.isfinite(sim.positions()))
        assert energy() < e0 * 1.01


@pytest.mark.parametrize("fricr", [0.1, 0.3])
def test_epsd_rolling_pile_at_rest(fricr):
    """The EPSD rolling model (a rolling spring per contact) holds a resting pile: no creep, no
    jitter (criteria of check_pile_at_rest), and spins below 0.01 rad/s at the end."""
    sim, peak = resting_pile(fricr=fricr, rolling="epsd")
    check_pile_at_rest(sim, peak, 20000)
    assert np.max(np.abs(sim.angular_velocities())) < 1e-2


def pour_pile(law, dt_scale, until=1.2):
    """150 spheres (r = 4 mm) poured into a 40 x 40 mm box from up to 120 mm, run for ``until``
    seconds at ``dt_scale`` times the default step. Stable: no sphere leaves the box or moves
    faster than the free fall from the top (sqrt(2 g h), 1.5 m/s). Returns the simulation and the
    starting heights of the sphere bottoms above the floor [m]."""
    rng = np.random.default_rng(7)
    r = 0.004
    lo, hi = (0.0, 0.0, 0.0), (0.04, 0.04, 0.12)
    pos = rsa(np.full(150, r), lo, hi, rng)
    scene = wdem.Scene(gravity=(0.0, 0.0, -9.81), contact=law)
    scene.add_spheres(pos, r, material=MAT)
    boxed(scene, lo, hi)
    sim = scene.build(dt=dt_scale * scene.build().dt)
    v_cap = math.sqrt(2.0 * 9.81 * hi[2])
    while sim.time < until:
        sim.step(500)
        x, v = sim.positions(), sim.velocities()
        assert np.all(np.isfinite(x)) and np.abs(v).max() < v_cap
        assert np.all(x >= np.array(lo) - r) and np.all(x <= np.array(hi) + r)
    return sim, pos[:, 2] - r


@pytest.mark.parametrize("ndamp", [0.5, 0.9])
def test_unclamped_linear_pile_settles_and_holds_its_weight(ndamp):
    """The plain (unclamped) linear law follows the exact motion of its spring-dashpot
    (``wdem.interactions.mechanics``; friction 0.4, TDAMP 0.3): the poured pile comes to rest at the
    default step (every speed below 1e-3 m/s after 1.2 s; measured 1e-4 and 6e-4 m/s) and, the
    resting contact keeping F = K d, the floor and walls carry its weight: their normal and
    friction forces summed against m g within 1e-3 (the residual speeds' share)."""
    law = wdem.ContactModel(ndamp=ndamp, tdamp=0.3, fric=0.4, clamp_normal=False)
    sim, _ = pour_pile(law, 1.0)
    assert np.abs(sim.velocities()).max() < 1e-3
    weight = 150 * MAT.density * 4.0 / 3.0 * math.pi * 0.004**3 * 9.81
    net = sim.contacts()
    on_planes = net.j < 0
    support = (net.force_n[on_planes, 2] + net.force_t[on_planes, 2]).sum()
    assert support == pytest.approx(weight, rel=1e-3)


@pytest.mark.parametrize("scheme", ["plain", "resolved"])
def test_default_law_pile_settles_at_two_and_a_half_default_steps(scheme):
    """The default (clamped) law, NDAMP 0.5, friction 0.4, at 2.5x the default step (0.5 of the
    critical estimate): the poured pile is at rest after 1.5 s, its rms speed below 2 cm/s
    (measured: plain 4.6 mm/s, its rattlers; resolved 1.7 mm/s). The resolved scheme predicts a
    contact's rate from what the other forces did to it over the last steps
    (``wdem.interactions.mechanics``): taken from the last step alone, that prediction kept this
    pile jittering at 6 cm/s rms (3 cm/s frictionless) at this step; filtered it settles."""
    law = wdem.ContactModel(ndamp=0.5, tdamp=0.3, fric=0.4, scheme=scheme)
    sim, _ = pour_pile(law, 2.5, until=1.5)
    v = sim.velocities()
    assert math.sqrt((v**2).sum(axis=1).mean()) < 0.02
