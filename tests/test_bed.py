"""A polydisperse bed settles on a plane.

2000 spheres with radius ratio 3:1 (100 of 15 mm, 1900 of 5 mm: 58% / 42% of the
volume) are poured from a loose random column (30% solid) onto a plane inside four side
walls, with the README's example contact model (NDAMP 0.7, TDAMP 0.4, FRIC 0.41, FRICR
0.001) except NORMK = 0.1 (with E = 5e6 Pa and NORMK = 0.01 a sphere arriving at 2 m/s
would overlap the floor by half its radius). Criteria (the project's targets): the kinetic energy
(translational + rotational) falls below 1e-6 of its peak and stays there for a
further 0.5 s; no sphere centre ever crosses the plane (checked every 10 ms). Impact
overlaps: a lone sphere landing at v has d / r = v sqrt(rho / (NORMK kappa)) = 0.15 at
2 m/s, and spheres landing on it add to that, so the transient bound is 50% of a radius.
At rest the penalty overlap is (load carried) / Kn: the largest local load, a 15 mm
sphere with its column (~1.3 N) on a single 5 mm sphere on the floor (Kn = 2085 N/m),
gives 12% of the small radius, so the resting bound is 25%.
"""

import numpy as np
import pytest

import wdem


def poured_bed(n_small=1900, n_large=100, r_small=0.005, box=0.2, seed=5):
    """Random sequential addition of non-overlapping spheres (large ones first) in a
    box x box column about 30% full, above the floor."""
    rng = np.random.default_rng(seed)
    radii = np.concatenate([np.full(n_large, 3 * r_small), np.full(n_small, r_small)])
    vol = float(np.sum(4 / 3 * np.pi * radii**3))
    height = vol / 0.3 / box**2
    pos = np.zeros((len(radii), 3))
    for k, r in enumerate(radii):
        while True:
            p = rng.uniform([r, r, r], [box - r, box - r, height - r])
            if k == 0 or np.all(np.linalg.norm(pos[:k] - p, axis=1) > radii[:k] + r):
                pos[k] = p
                break
    return pos, radii, box


@pytest.mark.slow  # heavy (a minute or more on 2 cores); a polydisperse bed settles in CI in test_stability.py::test_polydisperse_10_to_1_bed
def test_polydisperse_bed_settles():
    pos, radii, box = poured_bed()
    assert len(radii) >= 2000 and radii.max() / radii.min() == pytest.approx(3.0)
    assert np.all(pos[:, 2] > radii)
    mat = wdem.Material(density=2500.0, youngs_modulus=5e6, poisson_ratio=0.3)
    contact = wdem.ContactModel(ndamp=0.7, tdamp=0.4, fric=0.41, fricr=0.001, normk=0.1, sheark=2 / 7)
    scene = wdem.Scene(gravity=(0.0, 0.0, -9.81), contact=contact)
    scene.add_spheres(pos, radii, material=mat)
    scene.add_plane((0, 0, 0), (0, 0, 1))
    scene.add_plane((0, 0, 0), (1, 0, 0))
    scene.add_plane((box, 0, 0), (-1, 0, 0))
    scene.add_plane((0, 0, 0), (0, 1, 0))
    scene.add_plane((0, box, 0), (0, -1, 0))
    sim = scene.build()
    chunk = int(round(0.01 / sim.dt))  # KE sampled every 10 ms
    ke, t = [], []
    min_gap = np.inf
    settled_at = None
    while sim.time < 4.0:
        sim.step(chunk)
        x = sim.positions()
        min_gap = min(min_gap, float(np.min((x[:, 2] - radii) / radii)))
        assert np.all(x[:, 2] > 0.0), "a sphere centre crossed the plane"
        ke.append(sim.kinetic_energy())
        t.append(sim.time)
        peak = max(ke)
        if ke[-1] < 1e-6 * peak:
            if settled_at is None:
                settled_at = sim.time
            elif sim.time >= settled_at + 0.5:
                break
        else:
            settled_at = None  # a transient dip below the threshold: not yet settled
    assert settled_at is not None, f"not settled by t = {sim.time:.2f} s: KE/peak = {ke[-1] / max(ke):.2e}"
    assert sim.time >= settled_at + 0.5
    assert ke[-1] < 1e-6 * max(ke)
    assert min_gap > -0.5, f"deepest transient wall penetration {-min_gap:.3f} radii"
    x = sim.positions()
    resting = float(np.max((radii - x[:, 2]) / radii))
    assert resting < 0.25, f"resting wall penetration {resting:.3f} radii"
