"""Particle sources and active regions (injected mass, no overlap, radii, active regions, and input checks).

References:
- injected mass: the source's definition, m(t) = RMASS (min(t, TEND) - TBEG); measured
  independently of the source's own bookkeeping, as the mass of the spheres with injected ids
  (no sphere leaves); tolerance max(one sphere's mass, 1%) (the project's target);
- no overlap: brute-force distances of every new sphere to all others at the step it appears;
- radii: Kolmogorov-Smirnov test against U(rmin, rmax) at the 1% level (scipy);
- active region: a frozen sphere takes no part in contact search, so a sphere thrown through
  it keeps its velocity exactly; deletion keeps the count within the pool.
"""

import math
import warnings

import numpy as np
import pytest
from scipy import stats

import wdem

MAT = wdem.Material(density=2500.0, youngs_modulus=5e7, poisson_ratio=0.3)
CONTACT = wdem.ContactModel(ndamp=0.5, tdamp=0.3, fric=0.4)
RMIN, RMAX = 0.004, 0.005


def stream_scene(rate=0.5, t_begin=0.02, t_end=0.3, floor=True, size=(0.1, 0.1), velocity=(0, 0, -0.5)):
    scene = wdem.Scene(gravity=(0, 0, -9.81), contact=CONTACT)
    scene.add_injection(center=(0, 0, 0.3), size=size, mass_rate=rate, rmin=RMIN, rmax=RMAX, material=MAT,
                        velocity=velocity, t_begin=t_begin, t_end=t_end, seed=3)
    if floor:
        scene.add_plane((0, 0, 0), (0, 0, 1))
    return scene


def test_injected_mass_follows_rate():
    rate, t0, t1 = 0.5, 0.02, 0.3
    sim = stream_scene(rate, t0, t1).build(device="cpu")
    m_max = 4.0 / 3.0 * math.pi * RMAX**3 * MAT.density
    worst = 0.0
    while sim.time < 0.4:
        sim.step(7)
        t = sim.time - sim.dt  # the state time the last rebuild injected at is at most one step back
        injected = float(sim.masses().sum())
        target = rate * min(max(sim.time - t0, 0.0), t1 - t0)
        tol = max(m_max, 0.01 * target)
        worst = max(worst, abs(injected - target) / tol)
        assert abs(injected - target) <= tol, f"t = {t:.4f}: injected {injected:.5g}, target {target:.5g}"
    assert abs(sim.pool.injected_mass(0) - float(sim.masses().sum())) < 1e-6 * rate * (t1 - t0)
    assert sim.count == len(sim.positions()) > 100
    print(f"largest lag / tolerance: {worst:.2f}")


def test_dense_stream_never_overlaps():
    # at the largest rate the rectangle accepts (a tenth below it), every new sphere is checked
    # against all others at the step it first appears
    scene = stream_scene(rate=1.0, t_begin=0.0, t_end=0.25, size=(0.06, 0.06), velocity=(0, 0, -1.0))
    inj = scene.injections[0]
    cells = inj.cells[0] * inj.cells[1]
    rate_max = cells * inj.mean_mass / inj.clearing_time(scene.gravity)
    scene.injections[0].mass_rate = 0.85 * rate_max
    sim = scene.build(device="cpu")
    seen: set[int] = set()
    checked = 0
    while sim.time < 0.25:
        sim.step(1)
        ids = sim.ids()
        new = np.flatnonzero(~np.isin(ids, list(seen)))
        if new.size:
            x, r = sim.positions().astype(np.float64), sim.radii()
            for i in new:
                d = np.linalg.norm(x - x[i], axis=1) - r - r[i]
                d[i] = np.inf
                assert d.min() >= -1e-7 * RMAX, f"new sphere {ids[i]} overlaps by {-d.min():.3g}"
            checked += new.size
        seen.update(ids.tolist())
    assert checked > 300


@pytest.mark.parametrize("distribution", ["uniform", "gaussian"])
def test_radii_distribution(distribution):
    scene = wdem.Scene(gravity=(0, 0, -9.81), contact=CONTACT)
    scene.add_injection(center=(0, 0, 0.5), size=(0.3, 0.3), mass_rate=2.0, rmin=RMIN, rmax=RMAX, material=MAT,
                        velocity=(0, 0, -1.0), t_end=0.3, distribution=distribution, seed=11)
    sim = scene.build(device="cpu")
    sim.run(0.3)
    r = sim.radii()
    assert r.size > 500
    assert r.min() >= RMIN * (1 - 1e-6) and r.max() <= RMAX * (1 + 1e-6)
    if distribution == "uniform":
        p = stats.kstest(r, stats.uniform(loc=RMIN, scale=RMAX - RMIN).cdf).pvalue
        print(f"KS p-value {p:.3f} over {r.size} radii")
        assert p > 0.01
    else:
        mean, sd = 0.5 * (RMIN + RMAX), (RMAX - RMIN) / 4
        a, b = (RMIN - mean) / sd, (RMAX - mean) / sd
        p = stats.kstest(r, stats.truncnorm(a, b, loc=mean, scale=sd).cdf).pvalue
        assert p > 0.01


def test_frozen_spheres_take_no_part():
    # sphere 0 starts outside the region and is frozen; sphere 1 flies through its position
    scene = wdem.Scene(gravity=(0, 0, 0), contact=CONTACT)
    scene.add_spheres([[0.3, 0.0, 0.0], [0.2, 0.0, 0.0]], RMAX, material=MAT,
                      velocities=[[0, 0, 0], [1.0, 0, 0]])
    scene.add_active_region((-0.1, -0.1, -0.1), (0.25, 0.1, 0.1), outside="freeze")
    sim = scene.build(device="cpu", dt=1e-5)
    sim.run(0.2)  # sphere 1 passes x = 0.3 (it leaves the region itself at x = 0.25 and freezes)
    x = sim.positions()
    assert np.allclose(x[0], [0.3, 0, 0])
    assert sim.count == 0 and len(x) == 2
    # frozen where it left (at most a skin later); it never touched sphere 0 on its way
    assert 0.25 <= x[1, 0] < 0.26 and np.allclose(x[1, 1:], 0.0)
    assert np.all(sim.velocities() == 0.0)


def test_deleting_region_keeps_pool_bounded():
    # a source injecting ten times the pool's capacity into free fall; the region deletes what
    # leaves it: the active count stays within the pool, no overflow, slots are reused
    capacity = 120
    scene = stream_scene(rate=0.5, t_begin=0.0, t_end=math.inf, floor=False)
    scene.add_active_region((-0.2, -0.2, 0.1), (0.2, 0.2, 0.4))
    sim = scene.build(device="cpu", capacity=capacity)
    counts = []
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # a full pool would warn
        while sim.pool.injected_count(0) < 10 * capacity:
            sim.run(0.05)
            counts.append(sim.count)
    assert max(counts) <= capacity
    assert sim.ids().max() >= 10 * capacity - 1
    assert np.all(sim.positions()[:, 2] > 0.1 - 0.05)


def test_source_validation():
    scene = wdem.Scene(contact=CONTACT)
    with pytest.raises(ValueError, match="rmin"):
        scene.add_injection((0, 0, 0), (0.1, 0.1), 1.0, rmin=0.006, rmax=0.005, material=MAT)
    with pytest.raises(ValueError, match="holds no sphere"):
        scene.add_injection((0, 0, 0), (0.005, 0.1), 1.0, rmin=0.004, rmax=0.005, material=MAT)
    scene.add_injection((0, 0, 0.3), (0.1, 0.1), 1e3, rmin=RMIN, rmax=RMAX, material=MAT, t_end=1.0)
    with pytest.raises(ValueError, match="more than the rectangle can deliver"):
        scene.build(device="cpu")
    scene = stream_scene(t_end=math.inf)
    with pytest.raises(ValueError, match="capacity"):
        scene.build(device="cpu")
    scene = stream_scene(t_end=0.3)
    with pytest.warns(UserWarning, match="pool"):
        scene.build(device="cpu", capacity=20)
    with pytest.raises(ValueError, match="lo < hi"):
        scene.add_active_region((0, 0, 0), (1, -1, 1))


def test_conveyor_example_runs(tmp_path):
    # the conveyor example at a tiny size: the belt carries the source's spheres off its end, the
    # region deletes them; the count is finite, bounded by the pool and by what was injected
    import json
    import subprocess
    import sys
    from pathlib import Path

    script = Path(__file__).resolve().parents[1] / "examples" / "conveyor.py"
    subprocess.run([sys.executable, str(script), "--device", "cpu", "--out", str(tmp_path), "--duration", "0.3",
                    "--frames", "6"], check=True, capture_output=True)
    assert (tmp_path / "conveyor.png").stat().st_size > 10_000
    res = json.loads((tmp_path / "conveyor.json").read_text())
    assert len(res["count"]) == 7 and 0 < res["count"][-1] <= min(res["injected"], 4000)


def test_sphere_injected_at_a_plane_is_in_its_row_at_once():
    """Plane contacts are entries N + q of the pair rows, made at list rebuilds; a sphere injected
    within one list skin of a plane requests a rebuild before the step's forces, so from its
    first step its row holds the plane (without it, the sphere would overlap the floor unseen
    until the next rebuild: safe mode waits for half a skin of motion)."""
    scene = wdem.Scene(gravity=(0, 0, -9.81), contact=CONTACT)
    scene.add_injection(center=(0, 0, 1.05 * RMAX), size=(0.1, 0.1), mass_rate=0.5, rmin=RMAX, rmax=RMAX,
                        material=MAT, velocity=(0, 0, -0.01), t_begin=0.0, t_end=0.02, seed=1)
    scene.add_plane((0, 0, 0), (0, 0, 1))
    sim = scene.build(capacity=200)
    while sim.count == 0:
        sim.step(1)
    slot = int(np.flatnonzero(sim.props.numpy()["radius"] > 0)[0])
    off, cnt, nbr = sim.off.numpy(), sim.cnt.numpy(), sim.nbr.numpy()
    assert sim.n + 0 in nbr[off[slot]: off[slot] + cnt[slot]]


def test_count_means_the_same_with_and_without_sources():
    """``sim.count`` counts the spheres free to move in every scene: fixed spheres (a row of
    supports) are not counted, with or without a source, and neither are frozen ones; ``ids()``
    lists every sphere that exists. Reference: counting by hand (4 fixed, 3 loose, then 3 loose
    plus the injected ones the pool reports)."""
    def scene(source: bool):
        s = wdem.Scene(gravity=(0, 0, -9.81), contact=CONTACT)
        s.add_spheres([[0.02 * k, 0.0, RMAX] for k in range(4)], RMAX, material=MAT, fixed=np.ones(4, bool))
        s.add_spheres([[0.02 * k, 0.05, RMAX] for k in range(3)], RMAX, material=MAT)
        if source:
            s.add_injection(center=(0, 0, 0.2), size=(0.05, 0.05), mass_rate=0.05, rmin=RMIN, rmax=RMAX,
                            material=MAT, t_end=0.05)
        return s

    plain = scene(False).build(device="cpu")
    assert plain.count == 3 and len(plain.ids()) == 7
    pooled = scene(True).build(device="cpu")
    assert pooled.count == 3 and len(pooled.ids()) == 7
    pooled.run(0.06)
    injected = pooled.pool.injected_count(0)
    assert injected > 0
    assert pooled.count == 3 + injected and len(pooled.ids()) == 7 + injected


def test_snapshot_of_a_source_scene_with_the_old_cell_grid_is_refused(tmp_path):
    """A snapshot of a scene with sources carries its cell bins (the sources read them between builds).
    One written before the bins were compact lacks the buckets' starts, and its bins cannot be read: the
    load says so and what to do, instead of the generic "arrays differ"."""
    from wdem.io import load_snapshot, save_snapshot

    sim = stream_scene().build(device="cpu")
    sim.step(50)
    path = save_snapshot(sim, tmp_path / "s")
    with np.load(path) as z:
        old = {k: z[k] for k in z.files if k != "array__cell_start"}
    np.savez(tmp_path / "old.npz", **old)
    load_snapshot(stream_scene().build(device="cpu"), path)  # (the new layout loads)
    with pytest.raises(ValueError, match="fixed capacity.*restart the run from its scene"):
        load_snapshot(stream_scene().build(device="cpu"), tmp_path / "old.npz")
