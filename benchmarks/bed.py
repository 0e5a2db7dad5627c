"""The settled-bed yardstick shared by the throughput benchmarks.

SIDE^3 spheres (r = 5 mm, radii uniform in [0.9, 1.0] r, rho = 2500 kg/m^3) on a
jittered lattice of spacing 2.2 r in a box of side SIDE x 2.2 r (five planes),
the same bed as the LIGGGHTS peer deck (``in.bed``): hooke contact with
tangential history, E = 5e6 Pa, nu = 0.3, friction 0.5, restitution 0.5.

The linear stiffness is set to LIGGGHTS' hooke value at its characteristic
velocity 1 m/s for two 4.75 mm spheres (about 2.9e3 N/m, NORMK < 0 = absolute), and
NDAMP = 0.215 is LIGGGHTS' damping ratio for e = 0.5 (linear spring-dashpot), so both
codes run the same physics with dt = 1e-5 s.
"""

from __future__ import annotations

import math
import time

import numpy as np
import warp as wp

import wdem

R = 0.005
RHO = 2500.0
E = 5e6
NU = 0.3


def hooke_kn(r1: float = 0.95 * R, r2: float = 0.95 * R, v_char: float = 1.0) -> float:
    """LIGGGHTS' ``model hooke`` normal stiffness [N/m] for two spheres at the characteristic velocity."""
    y_eff = E / (2.0 * (1.0 - NU * NU))
    r_eff = r1 * r2 / (r1 + r2)
    m1 = 4.0 / 3.0 * math.pi * r1**3 * RHO
    m2 = 4.0 / 3.0 * math.pi * r2**3 * RHO
    m_eff = m1 * m2 / (m1 + m2)
    return 16.0 / 15.0 * math.sqrt(r_eff) * y_eff * (15.0 * m_eff * v_char**2 / (16.0 * math.sqrt(r_eff) * y_eff)) ** 0.2


def lattice(side: int, seed: int = 1) -> tuple[np.ndarray, np.ndarray, float]:
    """Jittered lattice positions, radii and box side, as in the peer's make_bed.py."""
    a = 2.2 * R
    rng = np.random.default_rng(seed)
    g = np.arange(side) * a + a / 2
    x = np.stack(np.meshgrid(g, g, g, indexing="ij"), -1).reshape(-1, 3)
    x += rng.uniform(-0.08, 0.08, x.shape) * R
    rad = R * rng.uniform(0.9, 1.0, len(x))
    return x, rad, side * a


def bed_scene(positions: np.ndarray, radii: np.ndarray, box, velocities=None,
              angular_velocities=None, fric: float = 0.5, fricr: float = 0.0, law: str = "hooke",
              scheme: str = "resolved") -> wdem.Scene:
    """The bed's scene: ``law="hooke"`` (the linear law with the peer deck's hooke stiffness and
    damping) or ``"hertz"`` (Hertz-Mindlin with the deck's E, nu, restitution 0.5 and friction);
    ``scheme``: the laws' contact scheme (``"resolved"``, the default, or ``"plain"``). ``box``: the
    column's side [m], or its two sides (x, y) [m] for a tiled bed."""
    box_x, box_y = (float(box), float(box)) if np.ndim(box) == 0 else (float(box[0]), float(box[1]))
    mat = wdem.Material(density=RHO, youngs_modulus=E, poisson_ratio=NU)
    if law == "hertz":
        contact = wdem.HertzMindlin(restitution=0.5, fric=fric, fricr=fricr, scheme=scheme)
    elif law == "hooke":
        contact = wdem.ContactModel(ndamp=0.215, tdamp=0.215 if fric > 0 else 0.0, fric=fric, fricr=fricr,
                                    normk=-hooke_kn(), sheark=2.0 / 7.0, scheme=scheme)
    else:
        raise ValueError(f"bed_scene: law must be 'hooke' or 'hertz', got {law!r}")
    scene = wdem.Scene(gravity=(0.0, 0.0, -9.81), contact=contact)
    scene.add_spheres(positions, radii, material=mat, velocities=velocities, angular_velocities=angular_velocities)
    scene.add_plane((0, 0, 0), (0, 0, 1))
    scene.add_plane((0, 0, 0), (1, 0, 0))
    scene.add_plane((box_x, 0, 0), (-1, 0, 0))
    scene.add_plane((0, 0, 0), (0, 1, 0))
    scene.add_plane((0, box_y, 0), (0, -1, 0))
    return scene


def settled_bed(side: int, device: str = "cpu", settle_time: float = 0.4, fric: float = 0.5, fricr: float = 0.0):
    """Settle the lattice under gravity (dt = 1e-4 s, well inside the critical step) and
    return (positions, radii, box, velocities, angular velocities)."""
    x, rad, box = lattice(side)
    sim = bed_scene(x, rad, box, fric=fric, fricr=fricr).build(device=device, dt=1e-4)
    sim.run(settle_time)
    return sim.positions(), rad, box, sim.velocities(), sim.angular_velocities()


def settled_bed_cached(side: int, device: str, settle_time: float, fricr: float, cache: str | None = None):
    """:func:`settled_bed` (friction 0.5), read from the .npz ``cache`` if it holds this bed (same side,
    settling time and FRICR), else settled and written there: A/B runs then time the identical bed."""
    import os

    key = np.array([side, settle_time, fricr])
    if cache and os.path.exists(cache) and np.array_equal(np.load(cache)["key"], key):
        c = np.load(cache)
        return c["x"], c["rad"], float(c["box"]), c["v"], c["w"]
    x, rad, box, v, w = settled_bed(side, device=device, settle_time=settle_time, fricr=fricr)
    if cache:
        np.savez(cache, key=key, x=x, rad=rad, box=box, v=v, w=w)
    return x, rad, box, v, w


def contacts_per_sphere(positions: np.ndarray, radii: np.ndarray) -> float:
    """Mean number of touching neighbours per sphere (brute force over a KD-tree if scipy is there)."""
    try:
        from scipy.spatial import cKDTree
    except ImportError:  # pragma: no cover
        return float("nan")
    tree = cKDTree(positions)
    pairs = tree.query_pairs(2.0 * radii.max(), output_type="ndarray")
    d = np.linalg.norm(positions[pairs[:, 0]] - positions[pairs[:, 1]], axis=1)
    touching = d < radii[pairs[:, 0]] + radii[pairs[:, 1]]
    return 2.0 * float(touching.sum()) / len(positions)


def timed_rates(sim, steps: int, repeat: int) -> list[float]:
    """Particle-steps per second of ``repeat`` runs of ``steps`` steps each (wall time, the device
    synchronised after each run)."""
    rates = []
    for _ in range(repeat):
        t = time.perf_counter()
        sim.step(steps)
        wp.synchronize_device(sim.device)
        rates.append(sim.n * steps / (time.perf_counter() - t))
    return rates
