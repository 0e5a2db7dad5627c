"""A polydisperse bed settles on a plane (issue 2 acceptance 5).

2000+ spheres with radius ratio 3:1 (half the volume in each size) are poured onto a
plane inside four side walls, with the issue's example contact model (NDAMP 0.7,
TDAMP 0.4, FRIC 0.41, FRICR 0.001). Criteria (the issue's): the kinetic energy
(translational + rotational) falls below 1e-6 of its peak and stays there for a
further 0.5 s; no sphere centre ever crosses the plane, and the deepest wall
penetration stays below 5% of a radius (the penalty overlap of a resting bed is
(weight of the column) / Kn, about 2% here).
"""

import numpy as np
import pytest

import wdem


def poured_bed(n_small=1800, n_large=225, r_small=0.003, seed=5):
    rng = np.random.default_rng(seed)
    r_large = 3 * r_small
    box = 0.12
    # place on a loose cubic lattice above the floor, large spheres first, shuffled
    radii = np.concatenate([np.full(n_large, r_large), np.full(n_small, r_small)])
    rng.shuffle(radii)
    pitch = 2 * r_large * 1.05
    per_layer = int(box / pitch) ** 2
    pos = []
    k = 0
    layer = 0
    while k < len(radii):
        g = (np.arange(int(box / pitch)) + 0.5) * pitch
        xy = np.stack(np.meshgrid(g, g, indexing="ij"), -1).reshape(-1, 2)
        for p in xy[: min(per_layer, len(radii) - k)]:
            pos.append([p[0], p[1], r_large + layer * pitch + 0.002])
            k += 1
        layer += 1
    pos = np.array(pos) + rng.uniform(-0.2, 0.2, (len(radii), 3)) * r_small
    return pos, radii, box


def test_polydisperse_bed_settles():
    pos, radii, box = poured_bed()
    assert len(radii) >= 2000 and radii.max() / radii.min() == pytest.approx(3.0)
    mat = wdem.Material(density=2500.0, youngs_modulus=5e6, poisson_ratio=0.3)
    contact = wdem.ContactModel(ndamp=0.7, tdamp=0.4, fric=0.41, fricr=0.001, normk=0.01, sheark=2 / 7)
    scene = wdem.Scene(gravity=(0.0, 0.0, -9.81), contact=contact)
    scene.add_spheres(pos, radii, material=mat)
    scene.add_plane((0, 0, 0), (0, 0, 1))
    scene.add_plane((0, 0, 0), (1, 0, 0))
    scene.add_plane((box, 0, 0), (-1, 0, 0))
    scene.add_plane((0, 0, 0), (0, 1, 0))
    scene.add_plane((0, box, 0), (0, -1, 0))
    sim = scene.build()
    chunk = int(round(0.02 / sim.dt))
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
        if settled_at is None and ke[-1] < 1e-6 * peak:
            settled_at = sim.time
        if settled_at is not None:
            assert ke[-1] < 1e-6 * peak, f"kinetic energy rose again at t = {sim.time:.3f} s: {ke[-1] / peak:.2e}"
            if sim.time >= settled_at + 0.5:
                break
    assert settled_at is not None, f"not settled by t = {sim.time:.2f} s: KE/peak = {ke[-1] / max(ke):.2e}"
    assert sim.time >= settled_at + 0.5
    assert min_gap > -0.05, f"deepest wall penetration {-min_gap:.3f} radii"
