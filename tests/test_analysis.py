"""Outputs for analysis (wdem.analysis): the contact network, coarse-grained fields, macroscopic measures.

The references:

- the contact network holds the forces the integrator applies: the next step's velocity change of
  every sphere is its summed contact force over its mass plus gravity (central differences);
- statics of a resting bed: the floor carries the weight of a bed between frictionless side walls,
  and the volume integral of the coarse-grained contact stress is minus the sum of force (x)
  branch vector over the contacts (Weinhart et al. 2012), whose zz part is the weight's first
  moment ``g sum m_i z_i`` for a floor at z = 0;
- the coarse-grained density integrates to the total mass; in the resting bed the vertical stress
  is the weight of the material above (the horizontal average of the static momentum balance);
- a mesh floor's contacts carry the weight of the bed on it and are minus the floor's load in the
  next step (``sim.wall_load``); a sphere in the cradle of two frictionless beams is in the
  statics of the symmetric cradle (each normal force ``W / (2 cos theta)``);
- Janssen (1895; Sperl 2006): the wall pressure of a silo fill with mobilised wall friction
  saturates with depth;
- the coordination number against an independent count of overlaps from the positions, and
  Lacey's (1954) index of segregated and random mixtures.

The bed: 1000 spheres (r = 5 mm, radii 0.9-1.0 r) dropped from a jittered lattice in a 10 x 10
column (benchmarks/bed.py's bed, 0.5 s of settling). Its outer columns are a second part that is
frictionless (with the side walls too), so that the side walls carry no shear: the floor then holds
the whole weight.
"""

import math
import sys
from pathlib import Path

import numpy as np
import pytest

import wdem
import wdem.io
from wdem.analysis import (Grid, coarse_grain, coordination_number, fit_janssen, force_distribution, lacey_index,
                           read_vti, wall_code, wall_pressure_profile, write_vti)

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))
from bed import E, NU, RHO, R, hooke_kn, lattice  # noqa: E402

G = 9.81


def _grid_mesh(lo, hi, cells, z=0.0):
    """A flat square grid of 2 cells^2 triangles at height z [length] (its edges and vertices
    meet under the bed, so the wall kernel's one-contact-per-patch rule is exercised)."""
    u = np.linspace(lo, hi, cells + 1)
    gx, gy = np.meshgrid(u, u, indexing="ij")
    v = np.stack([gx.ravel(), gy.ravel(), np.full(gx.size, z)], axis=1)
    f = []
    for a in range(cells):
        for b in range(cells):
            k = a * (cells + 1) + b
            f += [[k, k + cells + 1, k + cells + 2], [k, k + cells + 2, k + 1]]
    return v, np.asarray(f)


def _bed_scene(side=10, layers=10, frictionless_walls=True, fric=0.5, mesh_floor=False):
    x, rad, box = lattice(side)
    a = box / side
    x = x.reshape(side, side, side, 3)[:, :, :layers].reshape(-1, 3)
    rad = rad.reshape(side, side, side)[:, :, :layers].reshape(-1)
    inner = wdem.Material(density=RHO, youngs_modulus=E, poisson_ratio=NU, name="inner")
    contact = wdem.ContactModel(ndamp=0.215, tdamp=0.215, fric=fric, normk=-hooke_kn())
    scene = wdem.Scene(gravity=(0.0, 0.0, -G), contact=contact)
    if frictionless_walls:
        outer = wdem.Material(density=RHO, youngs_modulus=E, poisson_ratio=NU, name="outer")
        edge = (np.minimum(x[:, 0], box - x[:, 0]) < a) | (np.minimum(x[:, 1], box - x[:, 1]) < a)
        scene.add_spheres(x[~edge], rad[~edge], material=inner)
        scene.add_spheres(x[edge], rad[edge], material=outer,
                          contact=wdem.ContactModel(ndamp=0.9, fric=0.0, normk=-hooke_kn()))
        scene.set_pair_contact(inner, outer, contact)
    else:
        scene.add_spheres(x, rad, material=inner)
    if mesh_floor:
        # the floor as a mesh wall with the scene's own law (a plane and a mesh with contact= the
        # scene's law give the same contact), the side walls as planes
        scene.add_mesh(_grid_mesh(-0.01, box + 0.01, 4), coupling=wdem.SurfaceCoupling(contact=contact))
    else:
        scene.add_plane((0, 0, 0), (0, 0, 1))
    scene.add_plane((0, 0, 0), (1, 0, 0))
    scene.add_plane((box, 0, 0), (-1, 0, 0))
    scene.add_plane((0, 0, 0), (0, 1, 0))
    scene.add_plane((0, box, 0), (0, -1, 0))
    return scene, box


@pytest.fixture(scope="module")
def bed():
    scene, box = _bed_scene()
    sim = scene.build(device="cpu", dt=1e-4)
    sim.run(0.5)
    return sim, box


def test_contact_forces_are_the_forces_the_step_applies(bed):
    sim, _ = bed
    net = sim.contacts()
    assert len(net) > 2 * sim.n  # a packed bed: about three contacts per sphere and more
    # sphere-sphere rows are unique pairs, each evaluated once
    pair = net.j >= 0
    keys = np.minimum(net.i[pair], net.j[pair]) * sim.n + np.maximum(net.i[pair], net.j[pair])
    assert np.unique(keys).size == keys.size
    # positive overlaps, or (the resolved contact scheme) a gap that closes within half a step:
    # d > -|v_n| dt / 2, |v_n| at most twice the fastest sphere's speed
    v_max = 2.0 * np.linalg.norm(sim.velocities(), axis=1).max()
    assert np.all(net.overlap[~net.wet] > -0.5 * sim.dt * v_max)
    assert np.allclose(np.linalg.norm(net.normal, axis=1), 1.0, atol=1e-6)
    assert np.abs(np.einsum("ij,ij->i", net.force_t, net.normal)).max() <= 1e-6 * np.abs(net.fn).max()
    f_contacts = net.sphere_forces(sim.n)
    m = sim.masses()
    v0 = sim.velocities().astype(np.float64)
    sim.step(1)
    v1 = sim.velocities().astype(np.float64)
    f_step = m[:, None] * ((v1 - v0) / sim.dt - np.array([0.0, 0.0, -G]))
    # float32 state: a velocity change of a resting sphere is the difference of two nearby float32
    # numbers (v ~ 1e-4 m/s, dv = dt F / m), so compare on the scale of the largest force
    scale = np.abs(f_contacts).max()
    assert np.abs(f_step - f_contacts).max() < 1e-4 * scale
    # sliding contacts sit at the Coulomb cap FRIC |F_n| (fric 0.5 inside, 0 for the outer part)
    s = net.sliding & (net.fn > 0)
    if s.any():
        assert np.all(net.ft[s] <= 0.5 * net.fn[s] * (1 + 1e-4))


def test_statics_of_the_settled_bed(bed):
    sim, box = bed
    net = sim.contacts()
    m = sim.masses().astype(np.float64)
    weight = G * m.sum()
    # the floor carries the weight (the side walls are frictionless for the outer part, so they
    # hold almost no vertical load). The frictionless outer spheres keep rattling (kinetic energy
    # ~3e-4 J), which moves the instantaneous floor force by ~0.2%: the floor force is averaged
    # over 0.05 s (the momentum balance: its time average is the weight minus the change of the
    # bed's momentum over the window)
    vir = net.virial()
    grid = Grid((-0.03, -0.03, -0.03), (box + 0.03, box + 0.03, 0.15), (24, 24, 24))
    cg = coarse_grain(sim, grid, 0.005, contacts=net)
    floor, side, vir_zz, weight_z = [], [], [], []
    for _ in range(20):
        sample = sim.contacts()
        floor.append(sample.plane(0).fn.sum())
        side.append(sample.force[sample.j <= -2, 2].sum())
        vir_zz.append(sample.virial()[2, 2])
        weight_z.append(G * np.sum(m * sim.positions().astype(np.float64)[:, 2]))
        sim.step(25)
    assert abs(np.mean(side)) < 2e-3 * weight
    assert abs(np.mean(floor) / weight - 1.0) < 1e-3
    # the contact stress integrates to -sum f (x) b, exactly (Gaussian voxel averages)
    assert np.abs(cg.integral("contact_stress") + vir).max() < 1e-9 * np.abs(vir).max()
    # its vertical part balances the weight: for spheres at rest on a floor at z = 0,
    # sum f_z b_z = g sum m_i z_i (side-wall branch vectors are horizontal). The rattling outer
    # spheres move the instantaneous sum by up to 0.4%; its time average over the window balances
    # up to the virial theorem's kinetic term, 2 <sum m v_z^2> / (g sum m z) ~ 1e-5 here
    assert abs(np.mean(vir_zz) / np.mean(weight_z) - 1.0) < 2e-3


def test_density_integrates_to_the_mass(bed):
    sim, box = bed
    m = sim.masses().astype(np.float64)
    v = sim.velocities().astype(np.float64)
    grid = Grid((-0.03, -0.03, -0.03), (box + 0.03, box + 0.03, 0.15), (20, 20, 20))
    net = sim.contacts()
    g = coarse_grain(sim, grid, 0.005, contacts=net)
    # Gaussian voxel averages are exact: the totals hold to float64 rounding
    assert abs(g.integral("density") / m.sum() - 1.0) < 1e-6
    assert np.abs(g.integral("momentum") - (m[:, None] * v).sum(axis=0)).max() < 1e-6 * np.abs(m[:, None] * v).sum()
    vol = 4.0 / 3.0 * math.pi * sim.radii().astype(np.float64) ** 3
    assert abs(g.integral("solid_fraction") / vol.sum() - 1.0) < 1e-6
    # Lucy's kernel at its voxel-centre values: the quadrature of a C2 kernel, c / h = 4 here
    # (measured 2e-3 at c / h = 2 and falling as about (h / c)^4)
    fine = Grid(grid.lo, grid.hi, (40, 40, 40))
    lucy = coarse_grain(sim, fine, 0.005, kernel="lucy", contacts=net)
    assert abs(lucy.integral("density") / m.sum() - 1.0) < 5e-4
    # point evaluation agrees with the voxel averages where the field is smooth (grid centres
    # in the bulk, 1.5 widths from the voxels' edge effects: O((h / w)^2 / 24) = 3%)
    # (the rms over 16 points; single points of a packing differ by up to ~8%)
    pts = grid.points()[8:12, 8:12, 6]
    gp = coarse_grain(sim, pts.reshape(-1, 3), 0.005, contacts=net)
    rel = gp.density / g.density[8:12, 8:12, 6].reshape(-1) - 1.0
    assert np.sqrt(np.mean(rel**2)) < 0.03
    assert np.abs(rel).max() < 0.1


def _brute_force_fields(sim, net, where, w, kernel):
    """The coarse-grained density, contact stress and fabric of the module's definitions, summed
    over every source for every voxel (point) with numpy: no binning, no cutoff shortcuts."""
    from scipy.special import erf

    x = sim.positions().astype(np.float64)
    m = sim.masses().astype(np.float64)
    vol = 4.0 / 3.0 * math.pi * sim.radii().astype(np.float64) ** 3
    b = net.branch.astype(np.float64)
    ns = np.clip(np.ceil(2.0 * np.linalg.norm(b, axis=1) / w), 1, 16).astype(int)
    k = np.repeat(np.arange(len(net)), ns)
    q = np.concatenate([np.arange(n) for n in ns])
    sx = x[net.i[k]] - ((q + 0.5) / ns[k])[:, None] * b[k]
    sval = -(net.force[k, :, None] * b[k, None, :]).reshape(-1, 9) / ns[k, None]
    pair = net.j >= 0
    fx = np.concatenate([x[net.i], x[net.j[pair]]])
    fn = np.concatenate([net.normal, net.normal[pair]])
    fv = np.concatenate([vol[net.i], vol[net.j[pair]]])
    fval = (fv[:, None, None] * fn[:, :, None] * fn[:, None, :]).reshape(-1, 9)
    if isinstance(where, Grid):
        h = where.spacing
        c = 3.0 * w

        def weights(p):  # (S, n_a) voxel means of the truncated Gaussian, per axis
            out = []
            for a in range(3):
                faces = where.lo[a] + np.arange(where.shape[a] + 1) * h[a]
                e = erf(np.clip(faces[None, :] - p[:, a, None], -c, c) / (math.sqrt(2.0) * w))
                out.append(np.diff(e, axis=1) / (2.0 * math.erf(3.0 / math.sqrt(2.0)) * h[a]))
            return out

        def field(p, val):
            wx, wy, wz = weights(p)
            return np.einsum("sa,sb,sc,sk->abck", wx, wy, wz, val, optimize=True)
    else:
        c = math.sqrt(12.0) * w

        def field(p, val):
            d2 = ((where[:, None, :] - p[None, :, :]) ** 2).sum(axis=2)
            s = np.sqrt(d2) / c
            phi = np.where(s < 1.0, 105.0 / (16.0 * math.pi * c**3) * (1 + s**2 * (-6 + s * (8 - 3 * s))), 0.0)
            return phi @ val

    return field(x, m[:, None])[..., 0], field(sx, sval), field(fx, fval)


def test_binned_gather_is_the_sum_over_all_sources(bed):
    sim, box = bed
    net = sim.contacts()
    w = 0.004
    # a grid that cuts through the bed (sources outside it whose support reaches in, and sources
    # out of reach on every side), anisotropic voxels: 4, 10 and 3 voxels of support window per
    # axis, so bins of one and of two first voxels
    grid = Grid((0.01, -0.02, 0.0), (0.08, 0.12, 0.06), (7, 47, 4))
    pts = np.random.default_rng(3).uniform((-0.01, -0.01, -0.01), (box + 0.01, box + 0.01, 0.12), (80, 3))
    for where, kernel in ((grid, "gaussian"), (pts, "lucy")):
        cg = coarse_grain(sim, where, w, kernel=kernel, contacts=net, fabric=True)
        rho, sig, fab = _brute_force_fields(sim, net, where, w, kernel)
        # the same sums in another order: float64 rounding, 1e-12 of the field's largest value
        for got, ref in ((cg.density, rho), (cg.contact_stress, sig), (cg.fabric, fab)):
            ref = ref.reshape(got.shape)
            assert np.abs(ref).max() > 0.0
            assert np.abs(got - ref).max() < 1e-12 * np.abs(ref).max(), kernel


def _stress_against_weight(sim, box):
    """The bed's horizontally averaged vertical stress and the weight above, at the depths away from
    the walls, the floor and the free surface: (grid, fields, z, -sigma_zz, weight above)."""
    w = 0.005
    h = 0.0025
    grid = Grid((0.0, 0.0, -0.02), (box, box, 0.15), (int(round(box / h)), int(round(box / h)), int(round(0.17 / h))))
    cg = coarse_grain(sim, grid, w)
    # away from the side walls (two diameters), averaged horizontally
    k = int(round(0.02 / h))
    szz = cg.stress[k:-k, k:-k, :, 2, 2].mean(axis=(0, 1))
    rho = cg.density[k:-k, k:-k, :].mean(axis=(0, 1))
    z = grid.centres(2)
    # g * integral of rho from the voxel centre z to the top (the midpoint rule: half of its own voxel)
    above = G * (np.cumsum(rho[::-1])[::-1] - 0.5 * rho) * h
    x = sim.positions()
    top = float(x[:, 2].max())
    # away from the floor (three diameters: the floor's contact lines and the first layer's
    # ordering) and the free surface (two diameters)
    depth_ok = (z > 6 * w) & (z < top - 4 * w)
    assert depth_ok.sum() >= 5
    return grid, cg, z[depth_ok], -szz[depth_ok], above[depth_ok]


def _section_force_against_weight(sim, box):
    """The vertical force through horizontal planes, the coarse-grained stress integrated over the
    whole cross-section (the grid reaches past the side walls), and the weight above: (z, -F_z,
    weight above) at the depths away from the floor and the free surface."""
    w = 0.005
    h = 0.0025
    pad = 0.02
    n_xy = int(round((box + 2 * pad) / h))
    grid = Grid((-pad, -pad, -0.02), (box + pad, box + pad, 0.15), (n_xy, n_xy, int(round(0.17 / h))))
    cg = coarse_grain(sim, grid, w)
    fz = cg.stress[:, :, :, 2, 2].sum(axis=(0, 1)) * h * h
    mass_per_height = cg.density.sum(axis=(0, 1)) * h * h
    z = grid.centres(2)
    above = G * (np.cumsum(mass_per_height[::-1])[::-1] - 0.5 * mass_per_height) * h
    top = float(sim.positions()[:, 2].max())
    ok = (z > 6 * w) & (z < top - 4 * w)
    return z[ok], -fz[ok], above[ok]


def test_vertical_stress_is_the_weight_above_in_a_wider_bed():
    # the project's target of 2%, in the core of a bed 20 spheres wide (4,000 spheres), away from the side
    # walls by two diameters. A static frictional packing is hyperstatic: how the load splits between
    # the core and the outer shell depends on the packing's history (Janssen-like arching one way or
    # the other). In the 10-wide bed of the other tests the core's deviation from the weight above
    # deviates by 1.2% to 6.7%, of either sign, across lattice seeds 1-4 (both contact schemes alike); at 20 wide
    # the shell's share halves and seeds 1 and 2 give 0.5% and 0.9%
    scene, box = _bed_scene(side=20)
    sim = scene.build(device="cpu", dt=1e-4)
    sim.run(0.5)
    _, _, _, szz, above = _stress_against_weight(sim, box)
    assert np.abs(szz - above).max() / above.max() < 0.02


def test_vertical_stress_is_the_weight_above(bed, tmp_path):
    sim, box = bed
    # statics: the vertical force through a horizontal plane is the weight above it (the side walls
    # are frictionless and carry none, the bed is at rest). The coarse-grained stress integrated
    # over the whole cross-section gives it to the rattling of the outer spheres (0.2% in the
    # instantaneous floor force) and the kernel's smoothing: 0.5%. (The local stress of the core
    # alone depends on the packing in so small a bed: test_vertical_stress_is_the_weight_above_in_a_
    # wider_bed.)
    z_f, f_z, weight_above = _section_force_against_weight(sim, box)
    assert np.abs(f_z - weight_above).max() / weight_above.max() < 5e-3
    grid, cg, z, szz, above = _stress_against_weight(sim, box)
    # the core's vertical stress rises linearly with depth: a straight line fits to 2% of its range
    fit = np.polyfit(z, szz, 1)
    resid = np.abs(np.polyval(fit, z) - szz).max() / szz.max()
    assert fit[0] < 0.0 and resid < 0.02
    # ParaView output round trip
    path = write_vti(tmp_path / "bed.vti", cg)
    back = read_vti(path)
    assert np.allclose(back["density"], cg.density) and np.allclose(back["stress"].reshape(cg.stress.shape),
                                                                     cg.stress)


def test_coordination_and_force_distribution(bed):
    from scipy.spatial import cKDTree

    sim, _ = bed
    net = sim.contacts()
    x = sim.positions().astype(np.float64)
    r = sim.radii().astype(np.float64)
    pairs = cKDTree(x).query_pairs(2 * r.max(), output_type="ndarray")
    touching = r[pairs[:, 0]] + r[pairs[:, 1]] > np.linalg.norm(x[pairs[:, 0]] - x[pairs[:, 1]], axis=1)
    z_ref = 2.0 * touching.sum() / sim.n
    c = coordination_number(net, sim.n)
    assert c.mean == pytest.approx(z_ref, rel=1e-12)
    assert c.histogram.sum() == sim.n and c.mechanical >= c.mean
    # a settled frictional bed: Z between 3 and 6 (loose to isostatic frictionless)
    assert 3.0 < c.mean < 6.0
    xs, pdf, mean = force_distribution(net, bins=50, range_max=5.0)
    dx = xs[1] - xs[0]
    # a probability density of f / <f>: it integrates to the fraction below 5 <f>, and its first
    # moment is 1 up to the mass above 5 <f> and the bin width
    assert 0.97 < pdf.sum() * dx <= 1.0 + 1e-12
    assert abs((xs * pdf).sum() * dx - 1.0) < 0.05
    assert mean == pytest.approx(net.fn[(net.j >= 0) & (net.fn > 0)].mean())


def test_contact_output_files(bed, tmp_path):
    import meshio
    from pxr import Usd, UsdGeom

    sim, _ = bed
    counts = []
    with wdem.io.VtkWriter(tmp_path / "vtk", contacts=True) as vw, \
            wdem.io.UsdWriter.from_simulation(tmp_path / "bed.usda", sim, chunk_frames=None, chunk_bytes=None,
                                              contacts=True) as uw:
        for _ in range(2):
            counts.append(len(sim.contacts()))
            vw.write_frame(sim)
            uw.write_frame(sim)
            sim.step(50)
        files = vw.contact_files
    assert len(files) == 2
    for path, n in zip(files, counts):
        mesh = meshio.read(path)
        lines = mesh.cells_dict["line"]
        assert lines.shape == (n, 2)
        assert mesh.cell_data["force_n"][0].shape == (n,)
    assert (tmp_path / "vtk" / "particles_contacts.pvd").exists()
    stage = Usd.Stage.Open(str(tmp_path / "bed.usda"))
    curves = UsdGeom.BasisCurves(stage.GetPrimAtPath("/World/contacts"))
    for frame, n in enumerate(counts):
        assert len(curves.GetCurveVertexCountsAttr().Get(frame)) == n
        assert len(curves.GetPointsAttr().Get(frame)) == 2 * n
        assert len(curves.GetWidthsAttr().Get(frame)) == n
    assert curves.GetWidthsInterpolation() == UsdGeom.Tokens.uniform


@pytest.mark.slow  # heavy (a minute or more on 2 cores); the plane floor's statics run in CI in test_statics_of_the_settled_bed
def test_mesh_floor_contacts_carry_the_weight_and_are_the_wall_load():
    # the bed of the plane tests on a mesh floor of 32 triangles (4 x 4 cells; spheres sit on
    # shared edges and vertices): frictionless side planes and outer part, so the floor holds the
    # whole weight; 6 x 6 x 4 spheres (the CI-sized bed)
    scene, box = _bed_scene(side=6, layers=4, mesh_floor=True)
    sim = scene.build(device="cpu", dt=1e-4)
    sim.run(0.6)
    weight = G * sim.masses().astype(np.float64).sum()
    code = wall_code(0, sim.n_planes)
    assert sim.n_planes == 4 and code == -5
    m = sim.masses().astype(np.float64)
    p0 = float((m * sim.velocities()[:, 2]).sum())  # the bed's vertical momentum (half-step velocities)
    worst, impulse, sides, steps = 0.0, 0.0, 0.0, 0
    for k in range(250):
        net = sim.contacts()
        w = net.wall(0)
        assert np.all(net.j[net.j < 0] >= code) and np.all(w.j == code)
        total = w.force.sum(axis=0)
        sides += sum(float(net.plane(q).force[:, 2].sum()) for q in range(4)) * sim.dt
        sim.step(1)
        load = sim.wall_load(0).force
        # the network holds the forces the next step applies: the wall's load of that step is
        # minus their sum (float32 per-vertex atomics: rounding, 1e-6 of the load)
        worst = max(worst, float(np.abs(total + load).max() / np.abs(load).max()))
        impulse -= float(load[2]) * sim.dt  # the floor's push on the bed over that step
        steps += 1
    assert worst < 1e-5
    # statics: the floor's normal forces carry the weight. Over the 0.025 s the floor's and the
    # side planes' vertical impulses are the weight's plus the bed's momentum change (Newton's
    # second law for the bed, exact up to float32 rounding of the loads and velocities: 1e-4 of the
    # weight bounds it). The side planes carry 0.1-0.2% (friction on the spheres touching them); the
    # momentum change comes from the outer spheres' rattling and depends on the run's rounding: at
    # 1e-9 m perturbations of the start the mean floor force moved by -0.04% to +1.55% of the weight
    # (8 runs before the folded history record, 5 with it), so 2% bounds the floor's share
    p1 = float((m * sim.velocities()[:, 2]).sum())
    span = steps * sim.dt
    mean_floor = impulse / span
    assert abs(mean_floor + sides / span - weight - (p1 - p0) / span) < 1e-4 * weight
    assert abs(mean_floor / weight - 1.0) < 2e-2
    # one contact per sphere on the flat floor (one per smooth patch, across edges and vertices),
    # on the floor (z = 0), with the branch vector from the contact point up to the centre
    net = sim.contacts()
    w = net.wall(0)
    assert np.unique(w.i).size == len(w)
    assert np.allclose(w.normal, [0.0, 0.0, 1.0], atol=1e-6)
    assert np.abs(w.point[:, 2]).max() < 1e-7
    x = sim.positions().astype(np.float64)
    r = sim.radii().astype(np.float64)
    assert np.allclose(w.branch[:, 2], x[w.i, 2], atol=1e-7)
    assert np.allclose(w.overlap, r[w.i] - x[w.i, 2], atol=1e-7)
    assert np.all(w.overlap > 0.0)
    # the network's bookkeeping of walls after planes: the side planes keep their codes
    assert set(np.unique(net.j[net.j < 0])) <= {-1, -2, -3, -4, code}


@pytest.mark.slow  # heavy (about 10 s or more on 2 cores); beams in CI: test_walls.py::test_sphere_on_beam; the network: the bed tests above
def test_beam_contacts_in_the_network():
    # a sphere resting in the cradle of two parallel horizontal beams (one beam set, after a
    # mesh wall that it never touches): statics of the symmetric cradle, each contact's normal
    # force is W / (2 cos theta) along the line from the beam's axis to the centre
    r, rb, half = 0.01, 0.004, 0.008  # sphere, beam radius, half spacing of the beams [m]
    mat = wdem.Material(density=RHO, youngs_modulus=E, poisson_ratio=NU)
    contact = wdem.ContactModel(ndamp=0.5, tdamp=0.5, fric=0.5, normk=-hooke_kn())
    scene = wdem.Scene(gravity=(0.0, 0.0, -G), contact=contact)
    h = math.sqrt((r + rb) ** 2 - half ** 2)  # the centre's height above the axes at touch
    scene.add_spheres([[0.0, 0.0, h]], r, material=mat)
    scene.add_plane((0, 0, -0.5), (0, 0, 1))
    scene.add_mesh(_grid_mesh(-0.05, 0.05, 1, z=-0.3), coupling=wdem.SurfaceCoupling(contact=contact))
    pts = np.array([[-0.05, -half, 0.0], [0.05, -half, 0.0], [-0.05, half, 0.0], [0.05, half, 0.0]])
    # frictionless beams: with friction the split of the weight into normal and tangential forces
    # would depend on the springs stored while settling (statically indeterminate)
    scene.add_beams(pts, [[0, 1], [2, 3]], rb, coupling=wdem.SurfaceCoupling(damp=0.5))
    sim = scene.build(device="cpu", dt=2e-5)
    sim.run(0.03)
    net = sim.contacts()
    b = net.wall(1)
    assert len(b) == 2 and len(net) == 2 and np.all(b.j == wall_code(1, 1)) and np.all(b.j == -3)
    x = sim.positions().astype(np.float64)[0]
    weight = G * float(sim.masses()[0])
    # geometry: the normal from each axis to the centre, the point on the capsule's surface
    b = b.select(np.argsort(b.point[:, 1]))  # the beam at y = -half first
    for k in range(2):
        axis_pt = np.array([x[0], pts[2 * k, 1], 0.0])
        d = x - axis_pt
        n = d / np.linalg.norm(d)
        assert np.allclose(b.normal[k], n, atol=1e-5)
        assert np.allclose(b.point[k], axis_pt + rb * n, atol=1e-7)
        assert b.overlap[k] == pytest.approx(r + rb - np.linalg.norm(d), abs=1e-8)
    # statics (at rest after 0.03 s: the damped cradle oscillation decays in ~1 ms): the two
    # contacts carry the weight, 1e-4 (float32 state of a resting sphere)
    cos_t = b.normal[:, 2]
    assert np.all(b.ft == 0.0) and not b.sliding.any()
    assert b.force.sum(axis=0)[2] == pytest.approx(weight, rel=1e-4)
    assert np.allclose(b.fn, weight / (2.0 * cos_t), rtol=1e-3)
    # and they are the load on the beam set in the next step
    total = b.force.sum(axis=0)
    sim.step(1)
    assert np.allclose(-total, sim.wall_load(1).force, rtol=1e-5, atol=1e-6 * weight)


def _rained_column(box, layers, per_layer, seed=5):
    """Random positions in horizontal layers of a square column of side ``box``: each layer up to
    ``per_layer`` spheres placed at random without overlap (random sequential addition, 20000
    tries per layer: near its jamming coverage a layer may hold fewer), 2.2 R apart vertically.
    Released at once, the layers land one after another on the growing fill (a rain)."""
    rng = np.random.default_rng(seed)
    pos = []
    for k in range(layers):
        layer = []
        for _ in range(20000):
            if len(layer) == per_layer:
                break
            p = rng.uniform(R, box - R, 2)
            if all(np.hypot(*(p - q)) > 2.05 * R for q in layer):
                layer.append(p)
        pos += [[p[0], p[1], R + 2.2 * R * k + rng.uniform(0.0, 0.1 * R)] for p in layer]
    return np.asarray(pos), R * rng.uniform(0.9, 1.0, len(pos))


@pytest.mark.slow
def test_janssen_silo():
    # Janssen (1895; English translation Sperl 2006): in a silo of hydraulic radius R_h whose
    # wall friction is mobilised, the wall pressure saturates with depth z below the surface,
    # p(z) = p_inf (1 - exp(-z / lambda)), p_inf = rho_b g R_h / mu_w, lambda = R_h / (mu_w K).
    # The fill: 1125 spheres rained into a square silo (side a = 6.6 cm, R_h = a / 4) of
    # frictional plane walls (the scene's law, FRIC 0.5), settled for 0.5 s. A poured fill alone
    # mobilises little wall friction (measured: traction ratio ~0.04, a linear, hydrostatic-like
    # profile): as in the experiments that test Janssen's law (Vanel and Clement 1999; Ovarlez,
    # Fond and Clement 2003), the fill is then moved down along the walls, here by lowering the
    # floor (a mesh wall) 2.9 mm (0.3 diameters) at 1 cm/s, and settled again.
    box = 6 * 2.2 * R
    pos, radii = _rained_column(box, 44, 28)
    assert len(pos) == 1125
    mat = wdem.Material(density=RHO, youngs_modulus=E, poisson_ratio=NU)
    contact = wdem.ContactModel(ndamp=0.215, tdamp=0.215, fric=0.5, normk=-hooke_kn())
    scene = wdem.Scene(gravity=(0.0, 0.0, -G), contact=contact)
    scene.add_spheres(pos, radii, material=mat)
    v = np.array([[-0.01, -0.01, 0.0], [box + 0.01, -0.01, 0.0], [box + 0.01, box + 0.01, 0.0],
                  [-0.01, box + 0.01, 0.0]])
    down = wdem.Curve([0.0, 0.5, 0.51, 0.79, 0.8], [[0, 0, 0], [0, 0, 0], [0, 0, -0.01], [0, 0, -0.01], [0, 0, 0]])
    scene.add_mesh((v, np.array([[0, 1, 2], [0, 2, 3]])), coupling=wdem.SurfaceCoupling(contact=contact),
                   motion=wdem.RigidMotion(velocity=down))
    for p, n in [((0, 0, 0), (1, 0, 0)), ((box, 0, 0), (-1, 0, 0)), ((0, 0, 0), (0, 1, 0)),
                 ((0, box, 0), (0, -1, 0))]:
        scene.add_plane(p, n)
    sim = scene.build(device="cpu", dt=1e-4)
    sim.run(0.9)
    assert sim.kinetic_energy() < 1e-4  # at rest (the rain's impacts had ~0.7 J)
    net = sim.contacts()
    x = sim.positions().astype(np.float64)
    floor_z = float(sim.wall_vertices(0)[:, 2].mean())
    assert floor_z == pytest.approx(-0.0029, abs=2e-4)
    # the surface: the mean height of the top layer's worth of spheres plus a radius
    top = float(np.sort(x[:, 2])[-14:].mean()) + R
    height = top - floor_z
    # 2 cm bins (about 20 wall contacts each over the four walls), down to 1.5 cm above the floor
    edges = np.arange(0.0, height - 0.015, 0.02)
    prof = [wall_pressure_profile(net, q, 2, box, edges, top=top) for q in range(4)]
    depth = prof[0].position
    p = np.mean([pr.pressure for pr in prof], axis=0)
    shear = np.mean([pr.shear for pr in prof], axis=0)
    rho_b = sim.masses().astype(np.float64).sum() / (box * box * height)
    fit = fit_janssen(depth, p, bulk_density=rho_b, gravity=G, hydraulic_radius=box / 4)
    mu_traction = shear.sum() / p.sum()  # the mobilised friction measured directly (upward shear / pressure)
    print(f"Janssen: K = {fit.k:.3f}, mu_w = {fit.wall_friction:.3f} (traction ratio {mu_traction:.3f}, FRIC 0.5), "
          f"lambda = {fit.length:.4f} m, fill {height:.3f} m, p_inf = {fit.p_inf:.1f} Pa, rms {fit.rms:.3f}")
    # the profile follows Janssen's law: rms residual below 15% of p_inf (the bins' noise: ~20
    # contacts per bin with exponentially distributed forces scatter a bin by ~1/sqrt(20) = 22%;
    # measured 11%), and it saturates: the decay length is below 0.6 of the fill height (so
    # p(H) > 0.81 p_inf; measured 0.48) and the deepest three bins are within 30% of p_inf (two
    # standard deviations of their mean, 13%; measured 21% below)
    assert fit.rms < 0.15
    assert fit.length < 0.6 * height
    assert abs(p[-3:].mean() / fit.p_inf - 1.0) < 0.3
    # well below the hydrostatic K rho g z with the fitted K
    assert p[-3:].mean() < 0.7 * fit.k * rho_b * G * depth[-3:].mean()
    # the mobilised wall friction cannot exceed the walls' Coulomb coefficient 0.5 (spheres roll
    # along the walls: measured ~0.2), and Janssen's mu_w = rho_b g R_h / p_inf agrees with the
    # measured traction ratio (within 35%: the fit's p_inf and the ratio's bin noise); K of a fill
    assert 0.05 < mu_traction < 0.5 and 0.0 < fit.wall_friction <= 0.5 * 1.1
    assert abs(fit.wall_friction / mu_traction - 1.0) < 0.35
    assert 0.2 < fit.k < 1.5
    # the floor holds what the walls do not: floor + wall friction = weight; the walls hold most
    weight = G * sim.masses().astype(np.float64).sum()
    assert abs(net.force[net.j < 0, 2].sum() / weight - 1.0) < 5e-3
    assert net.wall(0).fn.sum() < 0.5 * weight


def test_lacey_index_limits():
    rng = np.random.default_rng(3)
    x = rng.uniform(0.0, 1.0, (20000, 3))
    segregated = x[:, 0] < 0.5
    # cells of 0.1: the interface x = 0.5 lies on cell faces, every cell holds one species
    assert lacey_index(x, segregated, 0.1) == pytest.approx(0.0, abs=1e-12)
    # a random assignment has the binomial variance: M = 1 up to sampling noise (1000 cells of
    # about 20 spheres: the variance estimate scatters by sqrt(2/1000) = 4.5%)
    m = lacey_index(x, rng.uniform(size=len(x)) < 0.3, 0.1)
    assert abs(m - 1.0) < 0.15
    with pytest.raises(ValueError, match="cell"):
        lacey_index(x, segregated, 0.0)


def test_bad_input_gets_clear_errors(bed):
    sim, box = bed
    with pytest.raises(ValueError, match="kernel"):
        coarse_grain(sim, Grid((0, 0, 0), (1, 1, 1), 4), 0.01, kernel="box")
    with pytest.raises(ValueError, match="width"):
        coarse_grain(sim, Grid((0, 0, 0), (1, 1, 1), 4), -1.0)
    with pytest.raises(ValueError, match="lo < hi"):
        Grid((0, 0, 0), (0, 1, 1), 4)
