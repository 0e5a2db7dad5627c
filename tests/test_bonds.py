"""Bonded particles (paper 2.4): BDFORM 1 parallel bonds, BDFORM 2 elastic bonds, pre-cracks.

References per test are stated in each docstring. Driving: a sphere made heavy (mass and
inertia 1e12 times the bond's scale) moves at a prescribed constant velocity or spin: the bond
forces change its velocity by less than 1e-12 relative over a test, so it acts as a kinematic
boundary condition. Quasi-static states are reached by dynamic relaxation with the bonds'
global (mass-proportional) damping set near critical for the slowest mode.
"""

import math

import numpy as np
import pytest

import wdem

HEAVY = 1.0e12


# ------------------------------------------------------------------------------------- helpers
def sc_lattice(nx: int, ny: int, nz: int, d: float) -> np.ndarray:
    """Simple cubic lattice sites, spacing d [length]."""
    g = np.stack(np.meshgrid(np.arange(nx), np.arange(ny), np.arange(nz), indexing="ij"), -1).reshape(-1, 3)
    return g.astype(np.float64) * d


def affine_fit(x0: np.ndarray, u: np.ndarray) -> np.ndarray:
    """Small strain tensor of the least-squares affine fit u = G x + c."""
    a = np.hstack([x0, np.ones((len(x0), 1))])
    g, *_ = np.linalg.lstsq(a, u, rcond=None)
    grad = g[:3].T
    return 0.5 * (grad + grad.T)


def two_spheres(model, velocity=(0.0, 0.0, 0.0), spin=(0.0, 0.0, 0.0), fric=0.3, r=0.01, gap=0.0):
    """Sphere 0 fixed at the origin, sphere 1 heavy at (2r + gap, 0, 0) moving/spinning kinematically."""
    mat = wdem.Material(density=1000.0, youngs_modulus=1.0e7, poisson_ratio=0.3)
    scene = wdem.Scene(gravity=(0.0, 0.0, 0.0), contact=wdem.ContactModel(fric=fric))
    ids = scene.add_spheres([[0.0, 0.0, 0.0], [2 * r + gap, 0.0, 0.0]], r, mat,
                            velocities=[[0.0, 0.0, 0.0], list(velocity)],
                            angular_velocities=[[0.0, 0.0, 0.0], list(spin)] if fric > 0 else None,
                            fixed=np.array([True, False]), mass=[1.0, HEAVY], inertia=[1.0, HEAVY])
    scene.add_bonds(ids, model)
    return scene


# --------------------------------------------------------------------------- BDFORM 1: modes
PBN, PBS, R1 = 2.0e9, 7.0e8, 0.01
A1, I1, J1 = math.pi * R1**2, math.pi * R1**4 / 4, math.pi * R1**4 / 2


@pytest.mark.parametrize("mode", ["stretch", "shear", "twist", "bend"])
def test_parallel_bond_stiffness_each_mode(mode):
    """Two bonded spheres, one fixed, the other driven at a constant small velocity (stretch
    along the bond, shear across it) or spin (twist about the bond, bend about a normal axis).
    Reference: Potyondy & Cundall's parallel bond with SFA = 1 (R = r): F_n = PBN A u,
    |F_s| = PBS A u, M_t = PBS J theta, |M_b| = PBN I theta, A = pi R^2, I = pi R^4 / 4,
    J = pi R^4 / 2. Tolerance 1e-4 relative (the brief's): float64, and the driven motion is
    1e-4 of the radius or 1e-3 rad, so the geometric effects of the turning bond axis are
    O(1e-8)."""
    dt = 1.0e-4
    steps = 1000
    speed = 1.0e-4 * R1 / (steps * dt)  # 1e-4 of the radius in total
    spin = 1.0e-3 / (steps * dt)
    drive = {"stretch": dict(velocity=(speed, 0, 0)), "shear": dict(velocity=(0, speed, 0)),
             "twist": dict(spin=(spin, 0, 0)), "bend": dict(spin=(0, 0, spin))}[mode]
    scene = two_spheres(wdem.ParallelBond(PBN, PBS, 0.0, 0.0, 1.0, 0.0, 1e-4), r=R1, **drive)
    sim = scene.build(precision="float64", dt=dt)
    assert sim.bonds.count == 1
    sim.step(steps)
    bf = sim.bonds.bond_forces()
    x = sim.positions()
    theta = 1.0e-3  # the total rotation (spin constant to 1e-12)
    if mode == "stretch":
        u = np.linalg.norm(x[1] - x[0]) - 2 * R1
        np.testing.assert_allclose(bf.normal[0], PBN * A1 * u, rtol=1e-4)
        np.testing.assert_allclose(bf.force[0], [PBN * A1 * u, 0, 0], rtol=1e-4, atol=1e-9 * PBN * A1 * u)
    elif mode == "shear":
        u = x[1, 1]
        np.testing.assert_allclose(np.linalg.norm(bf.shear[0]), PBS * A1 * u, rtol=1e-4)
        assert bf.shear[0, 1] > 0  # the fixed sphere is dragged along
    elif mode == "twist":
        np.testing.assert_allclose(bf.twist[0], PBS * J1 * theta, rtol=1e-4)
    else:
        np.testing.assert_allclose(np.linalg.norm(bf.bending[0]), PBN * I1 * theta, rtol=1e-4)
        np.testing.assert_allclose(bf.bending[0, 2], PBN * I1 * theta, rtol=1e-4)


def test_parallel_bond_breaks_at_strength_and_returns_to_contact():
    """Stretching at constant speed: sigma = F_n / A = PBN u reaches PBN_S at u* = PBN_S / PBN;
    the bond breaks in the step where u crosses u* (tolerance: one step of travel, 1e-3 u*).
    While intact, the touching pair is not in the contact lists; once broken it is. A bond with
    strength 0 never breaks (same drive, 20 u*)."""
    dt = 1.0e-4
    sigma_c = 2.0e4
    u_star = sigma_c / PBN
    speed = u_star / (1000 * dt)
    scene = two_spheres(wdem.ParallelBond(PBN, PBS, sigma_c, 0.0, 1.0, 0.0, 1e-4), velocity=(speed, 0, 0), r=R1)
    sim = scene.build(precision="float64", dt=dt)
    assert sim.pair_list_size() == 0  # touching, but bonded
    sim.step(995)
    assert sim.bonds.broken_count() == 0
    sim.step(10)
    assert sim.bonds.broken_count() == 1
    u_break = None
    # find the breaking step more precisely: redo with single steps
    sim2 = scene.build(precision="float64", dt=dt)
    sim2.step(995)
    for _ in range(10):
        sim2.step(1)
        if sim2.bonds.broken_count():
            u_break = np.linalg.norm(np.diff(sim2.positions(), axis=0)) - 2 * R1
            break
    assert u_break is not None
    assert abs(u_break - u_star) <= speed * dt * 1.0001
    assert np.all(sim2.bonds.bond_forces().force == 0.0)
    np.testing.assert_array_equal(sim2.bonds.intact_fraction()[1], 0.0)
    sim2.step(1)
    assert sim2.pair_list_size() >= 1  # the broken pair is a contact candidate again
    # strength 0: unbreakable
    scene0 = two_spheres(wdem.ParallelBond(PBN, PBS, 0.0, 0.0, 1.0, 0.0, 1e-4), velocity=(speed, 0, 0), r=R1)
    sim0 = scene0.build(precision="float64", dt=dt)
    sim0.step(20000)
    assert sim0.bonds.broken_count() == 0
    np.testing.assert_allclose(sim0.bonds.bond_forces().normal[0], PBN * A1 * 20 * u_star, rtol=1e-4)


def test_parallel_bond_shear_strength():
    """Shear drive: tau = |F_s| / A = PBS u reaches PBS_S at u* = PBS_S / PBS (tolerance one step
    of travel), while the tensile strength is never reached."""
    dt = 1.0e-4
    tau_c = 1.0e4
    u_star = tau_c / PBS
    speed = u_star / (1000 * dt)
    scene = two_spheres(wdem.ParallelBond(PBN, PBS, 1.0e12, tau_c, 1.0, 0.0, 1e-4), velocity=(0, speed, 0), r=R1)
    sim = scene.build(precision="float64", dt=dt)
    sim.step(998)
    assert sim.bonds.broken_count() == 0
    sim.step(4)
    assert sim.bonds.broken_count() == 1


def test_parallel_bond_creation_gap_rule():
    """MAXGAP > 0: bonded when the surface gap <= MAXGAP min(r1, r2); < 0: absolute gap."""
    mat = wdem.Material(density=1000.0, youngs_modulus=1.0e7, poisson_ratio=0.3)
    scene = wdem.Scene(gravity=(0, 0, 0), contact=wdem.ContactModel(fric=0.3))
    r = 1.0
    # gaps 0.05, 0.15, 0.3 between consecutive spheres along x
    x = np.array([[0, 0, 0], [2.05, 0, 0], [4.2, 0, 0], [6.5, 0, 0]], dtype=float)
    ids = scene.add_spheres(x, r, mat)
    scene.add_bonds(ids, wdem.ParallelBond(1e6, 1e6, 0, 0, 1.0, 0.0, 0.1))
    sim = scene.build()
    np.testing.assert_array_equal(sim.bonds.bond_pairs(), [[0, 1]])
    scene.bonds.clear()
    scene.add_bonds(ids, wdem.ParallelBond(1e6, 1e6, 0, 0, 1.0, 0.0, -0.2))
    np.testing.assert_array_equal(scene.build().bonds.bond_pairs(), [[0, 1], [1, 2]])


def test_parallel_bond_plane_stress_section():
    """dim=2: the bond section is a square of side 2R (a monolayer plate as thick as the bond is
    wide): normal stiffness PBN 4 R^2, bending about the plate normal PBN (2R)^4 / 12. A third,
    unbonded sphere makes the selection span the plate (z = 0). Tolerance 1e-4 as above."""
    dt, steps = 1.0e-4, 1000
    speed = 1.0e-4 * R1 / (steps * dt)
    spin = 1.0e-3 / (steps * dt)
    mat = wdem.Material(density=1000.0, youngs_modulus=1.0e7, poisson_ratio=0.3)
    scene = wdem.Scene(gravity=(0.0, 0.0, 0.0), contact=wdem.ContactModel(fric=0.3))
    ids = scene.add_spheres([[0, 0, 0], [2 * R1, 0, 0], [0, 6 * R1, 0]], R1, mat,
                            velocities=[[0, 0, 0], [speed, 0, 0], [0, 0, 0]],
                            angular_velocities=[[0, 0, 0], [0, 0, spin], [0, 0, 0]],
                            fixed=np.array([True, False, True]), mass=[1.0, HEAVY, 1.0], inertia=[1.0, HEAVY, 1.0])
    scene.add_bonds(ids, wdem.ParallelBond(PBN, PBS, 0.0, 0.0, 1.0, 0.0, 1e-4), dim=2)
    sim = scene.build(precision="float64", dt=dt)
    np.testing.assert_array_equal(sim.bonds.bond_pairs(), [[0, 1]])
    sim.step(steps)
    bf = sim.bonds.bond_forces()
    x = sim.positions()
    u = np.linalg.norm(x[1] - x[0]) - 2 * R1
    np.testing.assert_allclose(bf.normal[0], PBN * 4 * R1**2 * u, rtol=1e-4)
    np.testing.assert_allclose(bf.bending[0, 2], PBN * (2 * R1) ** 4 / 12 * 1.0e-3, rtol=1e-4)


def test_bonded_run_is_deterministic():
    """The bond forces are gathered per sphere in row order (no atomics): two runs of a bonded
    block falling on a floor, with contacts, bond failure and list rebuilds, are bitwise equal."""
    x = sc_lattice(5, 5, 5, 2.0) + np.array([0.0, 0.0, 1.5])
    mat = wdem.Material(density=1.0, youngs_modulus=1.0e3, poisson_ratio=0.25)

    def run():
        scene = wdem.Scene(gravity=(0.0, 0.0, -50.0), contact=wdem.ContactModel(fric=0.3, ndamp=0.2))
        ids = scene.add_spheres(x, 1.0, mat)
        scene.add_bonds(ids[:60], wdem.ElasticBond(1.0, 1.0, 1.0e-3, 1.0e-3, 3.0, 0.2))
        scene.add_bonds(ids[60:], wdem.ParallelBond(1.0e3, 4.0e2, 2.0, 2.0, 1.0, 0.2, 0.01))
        scene.add_plane()
        sim = scene.build()
        sim.step(3000)
        return sim.positions(), sim.bonds.broken_mask(), sim.bonds.bond_forces().force

    a, b = run(), run()
    assert a[1].any()  # some bonds broke on impact
    for p, q in zip(a, b):
        np.testing.assert_array_equal(p, q)


# ------------------------------------------------------------------------------- validation
def test_validation_messages():
    """Clear errors that say what to change: empty selection, BONDR below the spacing, nu outside
    the supported range, a non-planar dim=2 selection, a pair bonded twice, bad parameters."""
    mat = wdem.Material(density=1.0, youngs_modulus=1.0e3, poisson_ratio=0.3)
    x = sc_lattice(3, 3, 3, 2.0)

    def scene_with(model, sel=None, material=mat, dim=3, pos=x):
        scene = wdem.Scene(gravity=(0, 0, 0))
        ids = scene.add_spheres(pos, 1.0, material)
        scene.add_bonds(ids if sel is None else sel, model, dim=dim)
        return scene

    with pytest.raises(ValueError, match="selection is empty"):
        scene_with(wdem.ElasticBond(bondr=3.0), sel=np.array([], dtype=np.int64))
    with pytest.raises(ValueError, match="selection is empty"):
        scene_with(wdem.ElasticBond(bondr=3.0), sel=np.zeros(27, dtype=bool))
    with pytest.raises(ValueError, match=r"no two selected spheres have centres within bondr.*bondr=3"):
        scene_with(wdem.ElasticBond(bondr=1.5)).build()
    with pytest.raises(ValueError, match="bondr must be > 0"):
        wdem.ElasticBond(bondr=0.0)
    with pytest.raises(ValueError, match=r"poisson_ratio 0.49, outside the range"):
        scene_with(wdem.ElasticBond(bondr=3.0),
                   material=wdem.Material(density=1.0, youngs_modulus=1e3, poisson_ratio=0.49)).build()
    with pytest.raises(ValueError, match="must lie in one plane"):
        scene_with(wdem.ElasticBond(bondr=3.0), dim=2).build()
    with pytest.raises(ValueError, match="dim must be 3"):
        scene_with(wdem.ElasticBond(bondr=3.0), dim=1)
    scene = scene_with(wdem.ParallelBond(1.0, 1.0))
    scene.add_bonds(np.arange(27), wdem.ParallelBond(1.0, 1.0, maxgap=0.1))
    with pytest.raises(ValueError, match="bonded twice"):
        scene.build()
    with pytest.raises(ValueError, match=r"pbn must be > 0"):
        wdem.ParallelBond(0.0, 1.0)
    with pytest.raises(ValueError, match=r"alpha must be <= 1"):
        wdem.ParallelBond(1.0, 1.0, alpha=2.0)
    with pytest.raises(ValueError, match="out of range"):
        scene_with(wdem.ElasticBond(bondr=3.0), sel=np.array([0, 99]))
    with pytest.raises(ValueError, match="no two selected spheres are within the bonding gap"):
        scene_with(wdem.ParallelBond(1.0, 1.0, maxgap=-0.5), pos=x * 2.0).build()


# ------------------------------------------------------------------- BDFORM 2: elastic solid
def elastic_bar(nx: int, nz: int, nu: float, e_mod: float = 1.0e3, d: float = 2.0, bondr_factor: float = 1.5,
                strain: float = 1.0e-3, periods: float = 3.0, positions=None, radius=None, volume=None,
                precision: str = "float64"):
    """Uniaxial tension of a bar (axis z) by equal and opposite uniform forces on its end layers,
    relaxed to rest; returns (apparent E, nu) from the interior strain (middle 40% of the length):
    E = (F / A) / eps_zz, nu = -eps_xx / eps_zz (mean of x and y)."""
    x = sc_lattice(nx, nx, nz, d) if positions is None else positions
    r = 0.5 * d if radius is None else radius
    mat = wdem.Material(density=1.0, youngs_modulus=e_mod, poisson_ratio=nu)
    scene = wdem.Scene(gravity=(0.0, 0.0, 0.0), contact=wdem.ContactModel(fric=0.0))
    ids = scene.add_spheres(x, r, mat)
    scene.add_bonds(ids, wdem.ElasticBond(1.0, 1.0, 0.0, 0.0, bondr_factor * d, 0.3), volume=volume)
    sim = scene.build(precision=precision, dt_safety=1.0)
    z = x[:, 2]
    lo, hi = z.min(), z.max()
    width = np.ptp(x[:, 0]) + d if positions is None else np.ptp(x[:, 0]) + 2 * r
    area = width**2
    layer = 0.5 * d
    top, bot = z > hi - layer, z < lo + layer
    force = strain * e_mod * area
    f = np.zeros_like(x)
    f[top, 2] = force / top.sum()
    f[bot, 2] = -force / bot.sum()
    sim.set_external_forces(f)
    rho_b = float(sim.masses().sum() / sim.bonds.volumes().sum())
    omega1 = math.pi * math.sqrt(e_mod / rho_b) / (hi - lo + d)
    sim.bonds.global_damping = 2.0 * omega1
    sim.step(int(periods * 2 * math.pi / omega1 / sim.dt))
    mid = (z > lo + 0.3 * (hi - lo)) & (z < hi - 0.3 * (hi - lo))
    eps = affine_fit(x[mid], sim.positions()[mid] - x[mid])
    return (force / area) / eps[2, 2] / e_mod, -0.5 * (eps[0, 0] + eps[1, 1]) / eps[2, 2], sim


@pytest.mark.parametrize("nu", [0.2, 0.3])
def test_elastic_bar_tension_modulus_and_poisson(nu):
    """BDFORM 2 bar (simple cubic, 8 x 8 x 20 spheres, BONDR = 1.5 spacings: 18 bonds per inner
    sphere) in quasi-static tension. Reference: the material's E and nu (linear elasticity,
    uniaxial stress). Tolerances (the brief's): E within 5%, nu within 0.03. Expected error: the
    interior of this lattice is exact for the model (isotropic, affine); the free lateral
    surfaces are slightly stiff (module doc: +2.5% at 10 x 10, +5% at 6 x 6 sections), so E
    comes out ~3% high here."""
    e_app, nu_app, _ = elastic_bar(8, 20, nu)
    assert abs(e_app - 1.0) < 0.05, e_app
    assert abs(nu_app - nu) < 0.03, nu_app


@pytest.mark.parametrize("nu", [0.2, 0.3])
def test_elastic_random_packing_tension(nu):
    """The same tension test on a random dense packing (wdem.packing.fill of a 16 x 16 x 48 box
    with r = 1, ~1500 spheres, BONDR = 1.5 mean spacings 2r: ~12 bonds per sphere), the box's
    volume given as the body's volume. Reference and tolerances as above. Expected (module doc):
    E within 1%, nu 0.01 low (non-affine relaxation of the disordered network)."""
    trimesh = pytest.importorskip("trimesh")
    box = trimesh.creation.box(extents=[16.0, 16.0, 48.0])
    x, r = wdem.packing.fill(box, radius=1.0, method="dense", device="cpu")
    x = x - x.min(axis=0) + 1.0
    e_app, nu_app, _ = elastic_bar(0, 0, nu, d=2.0, positions=x, radius=1.0, volume=box.volume)
    assert abs(e_app - 1.0) < 0.05, e_app
    assert abs(nu_app - nu) < 0.03, nu_app


def beam_deflection(nh: int, nu: float = 0.3, e_mod: float = 1.0e4, g: float = 1.0, span_ratio: int = 10,
                    periods: float = 4.0):
    """Paper Fig. 14: a beam of nh x nh x (span_ratio nh + 1) simple-cubic spheres (spacing d = 1,
    BONDR = 1.5) on two roller supports (fixed spheres under the end columns, frictionless
    contact) under gravity, relaxed to rest. Returns (mid-span deflection relative to the
    supports, Euler-Bernoulli, Timoshenko) [length]."""
    d, r = 1.0, 0.5
    n_len = span_ratio * nh + 1
    x = sc_lattice(n_len, nh, nh, d)
    mat = wdem.Material(density=1.0, youngs_modulus=e_mod, poisson_ratio=nu)
    scene = wdem.Scene(gravity=(0.0, 0.0, -g), contact=wdem.ContactModel(normk=0.5))
    ids = scene.add_spheres(x, r, mat)
    span = (n_len - 1) * d
    sup = np.array([[xs, y * d, -d] for xs in (0.0, span) for y in range(nh)])
    scene.add_spheres(sup, r, mat, fixed=np.ones(len(sup), dtype=bool))
    scene.add_bonds(ids, wdem.ElasticBond(1.0, 1.0, 0.0, 0.0, 1.5 * d, 0.5))
    sim = scene.build(precision="float64", dt_safety=1.0)
    n = len(x)
    rho_b = float(sim.masses()[:n].sum() / sim.bonds.volumes()[:n].sum())
    b = h = nh * d
    inertia = b * h**3 / 12
    omega1 = (math.pi / span) ** 2 * math.sqrt(e_mod * inertia / (rho_b * b * h))
    sim.bonds.global_damping = 2.0 * omega1
    sim.step(int(periods * 2 * math.pi / omega1 / sim.dt))
    u = sim.positions()[:n] - x
    mid = np.isclose(x[:, 0], (n_len - 1) // 2 * d)
    ends = np.isclose(x[:, 2], 0.0) & (np.isclose(x[:, 0], 0.0) | np.isclose(x[:, 0], span))
    delta = u[ends, 2].mean() - u[mid, 2].mean()
    q = rho_b * g * b * h
    shear_mod = e_mod / (2 * (1 + nu))
    k_shear = 10 * (1 + nu) / (12 + 11 * nu)  # Cowper's coefficient of a rectangle
    eb = 5 * q * span**4 / (384 * e_mod * inertia)
    return delta, eb, eb + q * span**2 / (8 * k_shear * shear_mod * b * h)


@pytest.mark.slow  # heavy (a minute or more on 2 cores); the bonded beam's deflection against Timoshenko runs in CI in test_examples.py::test_bonded_beam_example
def test_beam_on_two_supports():
    """Fig. 14: sections of 2 x 2, 3 x 3 and 4 x 4 spheres (span 10 h). Reference: Timoshenko's
    mid-span deflection 5 q L^4 / (384 E I) + q L^2 / (8 k G A) of the simply supported beam
    (Cowper's k; Euler-Bernoulli is 2.4% less here). Measured: delta / Timoshenko = 1.31, 1.10,
    1.04 (and 0.997 at 6 x 6, slow test): coarse sections are all surface, where the model is
    slightly soft (the gravity load acts at the sphere centres, the cut families are anisotropic).
    The error must fall with refinement and be within 5% at the finest level (the brief's)."""
    err = []
    for nh in (2, 3, 4):
        delta, _, timo = beam_deflection(nh)
        err.append(abs(delta / timo - 1.0))
    assert err[0] > err[1] > err[2], err
    assert err[2] < 0.05, err


@pytest.mark.slow
def test_beam_on_two_supports_fine():
    """Fig. 14 at 6 x 6 spheres (2200 spheres): within 2% of Timoshenko (measured 0.997)."""
    delta, _, timo = beam_deflection(6)
    assert abs(delta / timo - 1.0) < 0.02, delta / timo


def test_longitudinal_wave_speed():
    """Free-free bar (simple cubic 6 x 6 x 40, BONDR 1.5 spacings, undamped) started in its
    first longitudinal mode, v_z = v0 cos(pi z / L): the end displacement oscillates with
    half-period L / c. Reference: the bar velocity c = sqrt(E / rho_bulk), rho_bulk the mass per
    represented volume (here rho pi / 6). Tolerance 5% (the brief's). Expected: +2.5% (the
    slightly stiff surface of a 6 x 6 section: E +5%); the lateral-inertia (Rayleigh-Love)
    correction nu^2 pi^2 (r_g / lambda)^2 is 4e-4, lattice dispersion at this wavelength 1e-3."""
    d, nx, nz = 1.0, 6, 40
    e_mod, nu = 1.0e4, 0.25
    x = sc_lattice(nx, nx, nz, d)
    length = nz * d
    zeta = x[:, 2] + 0.5 * d  # from the body's end face
    v0 = 1.0e-4 * math.sqrt(e_mod)
    vel = np.zeros_like(x)
    vel[:, 2] = v0 * np.cos(math.pi * zeta / length)
    mat = wdem.Material(density=1.0, youngs_modulus=e_mod, poisson_ratio=nu)
    scene = wdem.Scene(gravity=(0.0, 0.0, 0.0), contact=wdem.ContactModel())
    ids = scene.add_spheres(x, 0.5 * d, mat, velocities=vel)
    scene.add_bonds(ids, wdem.ElasticBond(1.0, 1.0, 0.0, 0.0, 1.5 * d, 0.0))
    sim = scene.build(precision="float64", dt_safety=1.0)
    rho_b = float(sim.masses().sum() / sim.bonds.volumes().sum())
    np.testing.assert_allclose(rho_b, math.pi / 6, rtol=1e-9)
    c_ref = math.sqrt(e_mod / rho_b)
    end = x[:, 2] == x[:, 2].max()
    every = 5
    t, u = [], []
    while sim.time < 2.2 * length / c_ref:
        sim.step(every)
        t.append(sim.time)
        u.append(float((sim.positions()[end, 2] - x[end, 2]).mean()))
    t, u = np.array(t), np.array(u)
    # the end moves as -A sin(omega t) (cos mode: the top end starts moving towards -z): zero
    # crossings (linear interpolation) at multiples of L / c
    s = np.flatnonzero(np.sign(u[1:]) != np.sign(u[:-1]))
    crossings = t[s] - u[s] * (t[s + 1] - t[s]) / (u[s + 1] - u[s])
    assert len(crossings) >= 2, crossings
    c = length / float(np.mean(np.diff(crossings)))
    assert abs(c / c_ref - 1.0) < 0.05, c / c_ref


def pulled_block(x: np.ndarray, d: float, g_c: float, e_mod: float = 1.0e4, nu: float = 0.25,
                 transits: float = 40.0, volume=None, radius=None, grip: float = 1.6, alpha: float = 0.5):
    """Pull a bonded block apart along z: spheres within ``grip`` d of the bottom are fixed, those
    within ``grip`` d of the top are heavy and move up at constant speed, slowly (the load rises
    over ``transits`` wave transit times), until the block has come apart. FENRGK = FENRGS = g_c.
    Returns the simulation, the external work on the top grip [energy] and the cross-section
    area [length^2]."""
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components

    r = 0.5 * d if radius is None else radius
    z = x[:, 2]
    lo, hi = z.min(), z.max()
    bottom, top = z < lo + grip * d, z > hi - grip * d
    mat = wdem.Material(density=1.0, youngs_modulus=e_mod, poisson_ratio=nu)
    height = hi - lo + 2 * r
    rho_b = 4.0 / 3.0 * math.pi * r**3 / d**3
    c = math.sqrt(e_mod / rho_b)
    # a critical strain estimate from the bond energy ~ E s^2 l^2 / 2 per bond (order of magnitude)
    s_c = math.sqrt(2.0 * g_c / (e_mod * d))
    duration = transits * height / c
    speed = 3.0 * s_c * height / duration
    vel = np.zeros_like(x)
    vel[top, 2] = speed
    mass = np.where(top, HEAVY, 4.0 / 3.0 * math.pi * r**3)
    scene = wdem.Scene(gravity=(0.0, 0.0, 0.0), contact=wdem.ContactModel())
    ids = scene.add_spheres(x, r, mat, velocities=vel, fixed=bottom, mass=mass,
                            inertia=0.4 * mass * r**2)
    scene.add_bonds(ids, wdem.ElasticBond(1.0, 1.0, g_c, g_c, 1.5 * d, alpha), volume=volume)
    # dt from the light spheres' bond frequency (the automatic estimate sees only the heavy grip when
    # every sphere is in a grip); no global damping: it would brake the grip
    sim = scene.build(precision="float64", dt=0.1 * d / c)
    pairs = sim.bonds.bond_pairs()
    n = len(x)
    work = 0.0
    every = 10
    f_prev = 0.0
    parts = 1
    while sim.time < 2.0 * duration:
        sim.step(every)
        f_top = float(sim.bonds.sphere_forces()[top, 2].sum())
        work += -0.5 * (f_top + f_prev) * speed * every * sim.dt  # the grip pulls against the bond force
        f_prev = f_top
        if sim.bonds.broken_count():
            ok = ~sim.bonds.broken_mask()
            graph = coo_matrix((np.ones(int(ok.sum())), (pairs[ok, 0], pairs[ok, 1])), shape=(n, n))
            parts, labels = connected_components(graph, directed=False)
            if labels[np.flatnonzero(top)[0]] != labels[np.flatnonzero(bottom)[0]]:
                break
    area = (np.ptp(x[:, 0]) + 2 * r) * (np.ptp(x[:, 1]) + 2 * r)
    return sim, work, area, parts


def test_fracture_energy_of_a_separated_block():
    """A bonded block pulled apart across its mid-plane, quasi-statically: every sphere below the
    plane is fixed, every one above moves up at a constant slow speed, so only bonds crossing the
    plane deform and all the external work goes into them. Reference: FENRGK (= FENRGS here: the
    mixed-mode rule then releases exactly the critical energy per bond). The external work on the
    moving grip until the block is in two pieces, per unit cross-section, must be within 20% of
    FENRGK (the brief's tolerance). Expected: simple cubic 8 x 8 x 6 (d = 1): 0.90 FENRGK (a
    lattice plane is crossed by 5 bonds per d^2 in the bulk against the isotropic N_A = 5.74 / d^2
    of the calibration, fewer at the block's edges, where the spheres' own N_A is smaller);
    random dense packing of a 12^3 box (r = 1): 1.17 FENRGK (the wall layer's spheres have fewer
    bonds, so a larger critical energy each). The fracture energy the library reports (the
    broken bonds' works) must agree with the external work to 5% (time-integration error of the
    works, first order in the load step)."""
    trimesh = pytest.importorskip("trimesh")
    g_c = 0.05
    x = sc_lattice(8, 8, 6, 1.0)
    sim, work, area, parts = pulled_block(x, 1.0, g_c, grip=2.6, alpha=0.0)
    pairs = sim.bonds.bond_pairs()[sim.bonds.broken_mask()]
    assert parts == 2
    np.testing.assert_allclose(0.5 * (x[pairs[:, 0], 2] + x[pairs[:, 1], 2]), 2.5)  # the mid-plane only
    assert abs(work / area / g_c - 1.0) < 0.2, work / area / g_c
    np.testing.assert_allclose(sim.bonds.fracture_energy(), work, rtol=0.05)

    box = trimesh.creation.box(extents=[12.0, 12.0, 12.0])
    x, _ = wdem.packing.fill(box, radius=1.0, method="dense", device="cpu")
    x = x - x.min(axis=0) + 1.0
    half = 0.25 * (x[:, 2].max() - x[:, 2].min()) + 1e-9  # grips: the lower and the upper half
    sim, work, area, parts = pulled_block(x, 2.0, g_c, grip=half, alpha=0.0, volume=box.volume, radius=1.0)
    assert parts == 2
    assert abs(work / area / g_c - 1.0) < 0.2, work / area / g_c
    np.testing.assert_allclose(sim.bonds.fracture_energy(), work, rtol=0.05)


def hex_plate(nx: int, ny: int, d: float) -> np.ndarray:
    """A monolayer (z = 0) of spheres on a hexagonal lattice, spacing d."""
    j, i = np.meshgrid(np.arange(ny), np.arange(nx), indexing="ij")
    x = (i + 0.5 * (j % 2)) * d
    y = j * (math.sqrt(3.0) / 2.0) * d
    return np.stack([x.ravel(), y.ravel(), np.zeros(x.size)], axis=1).astype(np.float64)


def test_precrack_no_bond_crosses_and_fracture_starts_at_tip():
    """Paper Fig. 16a: a plane-stress plate (dim=2, hexagonal monolayer 40 x 24) with a central
    pre-crack (a shell rectangle crossing the plate, 10 spacings long, normal to the load). (1) No
    bond crosses the shell (checked against an independent segment-plane intersection). (2)
    Pulled apart slowly, the plate starts breaking at a crack tip: the first broken bonds lie
    within 2 BONDR of a tip (the stress concentration of a sharp crack; an uncracked plate
    starts elsewhere)."""
    d = 1.0
    x = hex_plate(40, 24, d)
    y_c = 11.5 * math.sqrt(3.0) / 2.0 * d
    x0, x1 = 14.8, 25.2
    verts = np.array([[x0, y_c, -1.0], [x1, y_c, -1.0], [x1, y_c, 1.0], [x0, y_c, 1.0]])
    faces = np.array([[0, 1, 2], [0, 2, 3]])
    e_mod, nu, g_c = 1.0e4, 0.25, 0.02
    y = x[:, 1]
    bottom, top = y < 1.5 * d, y > y.max() - 1.5 * d
    rho_b = float(4.0 / 3.0 * math.pi * 0.125 / (math.sqrt(3.0) / 2.0 * d * d * d))
    c = math.sqrt(e_mod / rho_b)
    height = float(np.ptp(y))
    speed = 2.0e-4 * c
    vel = np.zeros_like(x)
    vel[top, 1] = speed
    mass = np.where(top, HEAVY, 4.0 / 3.0 * math.pi * 0.125)
    mat = wdem.Material(density=1.0, youngs_modulus=e_mod, poisson_ratio=nu)

    def build(precrack):
        scene = wdem.Scene(gravity=(0.0, 0.0, 0.0), contact=wdem.ContactModel())
        ids = scene.add_spheres(x, 0.5 * d, mat, velocities=vel, fixed=bottom, mass=mass, inertia=0.1 * mass)
        scene.add_bonds(ids, wdem.ElasticBond(1.0, 1.0, g_c, g_c, 1.5 * d, 0.7, precrack=precrack), dim=2)
        return scene.build(precision="float64", dt=0.1 * d / c)

    sim = build((verts, faces))
    pairs = sim.bonds.bond_pairs()
    pa, pb = x[pairs[:, 0]], x[pairs[:, 1]]
    across = (pa[:, 1] - y_c) * (pb[:, 1] - y_c) < 0
    t = (y_c - pa[across, 1]) / (pb[across, 1] - pa[across, 1])
    xc = pa[across, 0] + t * (pb[across, 0] - pa[across, 0])
    assert np.sum(across) > 0
    assert not np.any((xc > x0) & (xc < x1)), "a bond crosses the pre-crack"
    uncut = build(None)
    assert uncut.bonds.count - sim.bonds.count == 20  # 10 spacings x 2 bonds each across the line

    def first_breaks(s):
        while s.bonds.broken_count() == 0:
            s.step(50)
            assert s.steps < 20000, "no bond broke"
        br = s.bonds.bond_pairs()[s.bonds.broken_mask()]
        return 0.5 * (x[br[:, 0]] + x[br[:, 1]])

    mids = first_breaks(sim)
    tips = np.array([[x0, y_c], [x1, y_c]])
    dist = np.min(np.linalg.norm(mids[:, None, :2] - tips[None], axis=2), axis=1)
    assert np.all(dist < 2 * 1.5 * d), dist
    mids_uncut = first_breaks(uncut)
    dist_uncut = np.min(np.linalg.norm(mids_uncut[:, None, :2] - tips[None], axis=2), axis=1)
    assert np.min(dist_uncut) > 2 * 1.5 * d, dist_uncut


@pytest.mark.slow  # heavy (about 10 s or more on 2 cores); the elastic bar's modulus and Poisson ratio run in CI in test_elastic_bar_tension_modulus_and_poisson
def test_elastic_bar_float32_at_millimetre_radii_in_si_units():
    """BDFORM 2 in float32 with r = 1 mm in SI units: the shape tensor K ~ V r^2 ~ 1e-15 m^5 has a
    determinant ~ 1e-45, below float32's range, unless scaled first (before, the first step was
    non-finite). Reference: the float64 run of the same bar; the apparent modulus and Poisson ratio
    agree to 1%: float32 positions near x = 2 cm hold 1e-9 m (half an ulp), against displacements
    of 2e-5 m at this strain, and each of the relaxation's ~370 steps rounds its update by up to
    that, 5e-5 relative: between a random walk (sqrt(370) x 5e-5 = 1e-3) and coherent rounding
    (370 x 5e-5 = 1.9e-2); measured 2.7e-3."""
    runs = [elastic_bar(4, 10, 0.2, e_mod=3.0e10, d=2.0e-3, periods=2.0, precision=p)[:2]
            for p in ("float64", "float32")]
    (e64, nu64), (e32, nu32) = runs
    assert np.isfinite(e32) and np.isfinite(nu32)
    assert abs(e32 / e64 - 1.0) < 1e-2, (e32, e64)
    assert abs(nu32 - nu64) < 1e-2, (nu32, nu64)
