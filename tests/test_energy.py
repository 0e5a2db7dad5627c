"""Energy conservation of an undamped, frictionless gas in a closed box.

Reference: with NDAMP = 0 and FRIC = 0 the system is conservative, so the total energy
E = sum 1/2 m v^2 + sum_contacts 1/2 Kn d^2 is constant up to the integrator's
bounded (non-secular) error. Velocities are at half steps; the kinetic energy is
evaluated with v_n = (v_{n-1/2} + v_{n+1/2}) / 2 from two consecutive steps.
Criterion: drift |E(t) - E(0)| / E(0) < 0.5% over 20000 steps (the project's target), at
dt = 0.1 of the critical-step estimate (31 steps per contact). The error of each
collision is O((omega dt)^2) of its energy and does not cancel exactly; the drift of this
chaotic gas varies with the trajectory: 0.1-0.7% at 0.2 of the estimate (the default),
about 0.1% at 0.1 (benchmarks/speed_vs_error.md).
"""

import math

import numpy as np
from scipy.spatial import cKDTree

import wdem
from helpers import add_closed_box, pair_energy

R = 0.005
L = 0.1  # box side [m]
MAT = wdem.Material(density=2500.0, youngs_modulus=5e6, poisson_ratio=0.3)


def total_energy(sim, kn_pair, kn_wall, planes):
    x0 = sim.positions().astype(np.float64)
    v0 = sim.velocities().astype(np.float64)
    sim.step(1)
    v1 = sim.velocities().astype(np.float64)
    v = 0.5 * (v0 + v1)
    m = sim.masses()
    ke = 0.5 * float(np.sum(m * np.sum(v * v, axis=1)))
    pe = pair_energy(x0, sim.radii(), lambda i, j: np.full(len(i), kn_pair),
                     [(p, n, np.full(sim.n, kn_wall)) for p, n in planes])
    return ke + pe


def test_elastic_gas_energy_drift():
    rng = np.random.default_rng(3)
    side = 8  # 512 spheres on a lattice, 27% solid fraction
    g = (np.arange(side) + 0.5) * (L / side)
    x = np.stack(np.meshgrid(g, g, g, indexing="ij"), -1).reshape(-1, 3)
    x += rng.uniform(-0.1, 0.1, x.shape) * R
    v = rng.normal(0.0, 0.1, x.shape)  # max overlap ~ v sqrt(m*/Kn) ~ 5% of r
    contact = wdem.ContactModel(ndamp=0.0, fric=0.0)
    scene = wdem.Scene(gravity=(0.0, 0.0, 0.0), contact=contact)
    scene.add_spheres(x, R, material=MAT, velocities=v)
    planes = add_closed_box(scene, L)
    sim = scene.build(precision="float64", dt_safety=0.1)
    assert sim.n >= 500
    kn_pair = contact.normk * MAT.bulk_modulus * R / 2.0
    kn_wall = contact.normk * MAT.bulk_modulus * R
    e0 = total_energy(sim, kn_pair, kn_wall, planes)
    speed0 = np.linalg.norm(sim.velocities(), axis=1)
    drift, touching = [], []
    for _ in range(10):
        sim.step(2000)
        drift.append(total_energy(sim, kn_pair, kn_wall, planes) / e0 - 1.0)
        touching.append(len(cKDTree(sim.positions()).query_pairs(2.0 * R)))
    assert sim.steps >= 20000
    assert max(abs(d) for d in drift) < 5e-3, drift
    # The gas really collided (the drift above is then that of colliding spheres, not of free
    # flight). Reference: kinetic theory of hard spheres of diameter 2R (Chapman & Cowling): a
    # sphere collides z = g sqrt(2) n pi (2R)^2 <|v|> times per unit time, <|v|> = sqrt(8/pi) sigma_v
    # for Maxwellian components of deviation sigma_v; each collision lasts t_c = pi sqrt(m*/K_n)
    # (the undamped linear spring's half period), so about N z t_c / 2 pairs touch at any time.
    # The dilute gas (g = 1, n = N / L^3) is a lower bound: centres reach only (L - 2R)^3 and a
    # dense gas collides more often. Enskog's dense gas (n = N / (L - 2R)^3 and the
    # Carnahan-Starling contact value g = (1 - phi/2) / (1 - phi)^3 = 2.2 at the solid fraction
    # phi = 0.27) is an upper bound for soft spheres, which overlap (a smaller effective diameter and
    # contact value); 10% on top for the scatter of 10 samples of ~150 pairs.
    m_eff = 0.5 * float(sim.masses()[0])
    t_c = math.pi * math.sqrt(m_eff / kn_pair)
    z_dilute = math.sqrt(2.0) * (sim.n / L**3) * math.pi * (2 * R) ** 2 * math.sqrt(8 / math.pi) * 0.1
    phi = sim.n * 4.0 / 3.0 * math.pi * R**3 / L**3
    z_enskog = z_dilute * (L / (L - 2 * R)) ** 3 * (1.0 - 0.5 * phi) / (1.0 - phi) ** 3
    low, high = 0.5 * sim.n * z_dilute * t_c, 0.5 * sim.n * z_enskog * t_c
    print(f"pairs touching: {np.mean(touching):.0f} on average; kinetic theory {low:.0f} (dilute) to {high:.0f} "
          "(Enskog)")
    assert low < np.mean(touching) < 1.1 * high, (touching, low, high)
    # Collisions, unlike elastic wall bounces, change the spheres' speeds: after ~100 collisions
    # each a sphere's speed is drawn afresh from the Maxwell distribution f, and lands within 5% of
    # its initial one with probability 0.1 int s f(s)^2 ds = 0.2 / pi = 6.4%; so 93.6% change by
    # more (binomial deviation 1.1% over 512 spheres): at least 90% must.
    changed = np.abs(np.linalg.norm(sim.velocities(), axis=1) - speed0) > 0.05 * speed0
    print(f"spheres whose speed changed by more than 5%: {changed.mean():.3f}")
    assert changed.mean() > 0.9, changed.mean()
    x = sim.positions()
    assert np.all((x > 0) & (x < L))
