"""wdem inside Newton scenes (wdem.newton): momentum exchange with a rigid body, a cloth hammock
carrying a pile, SolverDEM against the same scene built in wdem, and bad input.

References: Newton's laws (momentum of an isolated system; a resting pile's weight equals the
supporting force), and wdem itself for SolverDEM (the same spheres, law and ground).
"""

import math
import types

import numpy as np
import pytest

newton = pytest.importorskip("newton")
import warp as wp  # noqa: E402

import wdem  # noqa: E402
import wdem.newton as wn  # noqa: E402

MAT = wdem.Material(density=2500.0, youngs_modulus=1e7, poisson_ratio=0.3)


def box_model(v=(2.0, 0.3, 0.0), omega=(0.0, 0.0, 3.0)):
    b = newton.ModelBuilder(gravity=(0.0, 0.0, 0.0))
    body = b.add_body(xform=wp.transform((0.0, 0.0, 0.0), wp.quat_identity()))
    b.add_shape_box(body, hx=0.05, hy=0.05, hz=0.05, cfg=newton.ModelBuilder.ShapeConfig(density=2000.0))
    model = b.finalize(device="cpu")
    state = model.state()
    state.body_qd.assign(np.array([[*v, *omega]], dtype=np.float32))
    return model, body, state


def momenta(sim, model, state):
    """Total linear and angular momentum (about the origin) of spheres and body. Sphere
    velocities are wdem's half-step ones and the body's Newton's post-step ones: the pair that
    semi-implicit Euler conserves exactly."""
    m, x, v = sim.masses(), sim.positions(), sim.velocities()
    M = float(model.body_mass.numpy()[0])
    q = state.body_q.numpy()[0].astype(np.float64)
    qd = state.body_qd.numpy()[0].astype(np.float64)
    Ib = model.body_inertia.numpy()[0].astype(np.float64)  # a cube: isotropic, any frame
    P = (m[:, None] * v).sum(0) + M * qd[:3]
    L = (m[:, None] * np.cross(x, v)).sum(0) + M * np.cross(q[:3], qd[:3]) + Ib @ qd[3:]
    if sim.rotational:
        L = L + (sim.inertias()[:, None] * sim.angular_velocities()).sum(0)
    return P, L


@pytest.mark.parametrize("friction", [False, True])
def test_box_through_sphere_cloud_conserves_momentum(friction):
    # a free, spinning Newton box (no gravity) ploughs through wdem spheres, 4 DEM steps per
    # Newton step. The coupling passes the spheres' mean reactions (force, and torque about the
    # centre of mass at the step's start) to Newton's semi-implicit Euler, so momentum is
    # exchanged exactly; what remains is float32 rounding of the body's state (1e-7 per step)
    # over the 70 Newton steps of the run (about 1e-5 of the angular momentum). Frictional case: the spheres form one layer in the
    # box's path, 3 radii apart, so they meet the box (friction at the wall, with spin) but not
    # each other: a sphere-sphere friction force acts at the radius, not at the overlap's
    # middle, and does not conserve angular momentum exactly (LS-DYNA's and wdem's law).
    model, body, state = box_model()
    r = 0.01
    if friction:
        g = np.stack(np.meshgrid([0.0], np.arange(4), np.arange(4), indexing="ij"), -1).reshape(-1, 3) * 3.0 * r
        x = g + np.array([0.08, -0.045, -0.045])
        law = wdem.ContactModel(ndamp=0.3, tdamp=0.3, fric=0.3, normk=0.01)
        coupling = wdem.SurfaceCoupling(fric_s=0.4, fric_d=0.02, damp=0.3)
    else:
        g = np.stack(np.meshgrid(*(np.arange(4),) * 3, indexing="ij"), -1).reshape(-1, 3) * 2.2 * r
        x = g + np.array([0.09, -0.035, -0.035]) + np.random.default_rng(0).normal(0, 1e-4, g.shape)
        law = wdem.ContactModel(ndamp=0.3, fric=0.0, normk=0.01)
        coupling = wdem.SurfaceCoupling(damp=0.3)
    scene = wdem.Scene(gravity=(0.0, 0.0, 0.0), contact=law)
    scene.add_spheres(x, np.full(len(x), r), material=MAT)
    link = wn.NewtonCoupling(scene, model)
    link.add_body(body, coupling=coupling)
    sim = link.build(precision="float64")
    solver = newton.solvers.SolverSemiImplicit(model, angular_damping=0.0)
    h = 4 * sim.dt
    st0, st1 = state, model.state()
    P0, L0 = momenta(sim, model, st0)
    touched = 0.0
    for _ in range(70):
        st0.clear_forces()
        link.step(st0, h)
        touched = max(touched, float(np.linalg.norm(link.body_wrench(0)[0])))
        solver.step(st0, st1, None, None, h)
        st0, st1 = st1, st0
    P1, L1 = momenta(sim, model, st0)
    assert touched > 1.0  # the box did hit the spheres (N)
    assert np.abs(sim.velocities()).max() > 0.5  # and set them moving (m/s)
    assert np.linalg.norm(P1 - P0) / np.linalg.norm(P0) < 1e-5
    assert np.linalg.norm(L1 - L0) / np.linalg.norm(L0) < 1e-4


def hammock(nx=12, cell=0.01, kd=1.0):
    b = newton.ModelBuilder(gravity=(0.0, 0.0, -9.81))
    L = nx * cell
    b.add_cloth_grid(pos=wp.vec3(-L / 2, -L / 2, 0.0), rot=wp.quat_identity(), vel=wp.vec3(0.0, 0.0, 0.0), dim_x=nx,
                     dim_y=nx, cell_x=cell, cell_y=cell, mass=0.002, tri_ke=200.0, tri_ka=200.0, tri_kd=kd,
                     edge_ke=0.0, edge_kd=0.0, particle_radius=0.002)
    for c in (0, nx, nx * (nx + 1), (nx + 1) ** 2 - 1):  # pinned corners
        b.particle_mass[c] = 0.0
    b.color()  # SolverVBD's particle colouring
    return b.finalize(device="cpu")


def cloth_height(model_q, tri, xy):
    """Height of the cloth surface above each point ``xy`` (barycentric interpolation over the
    triangle whose projection holds it); NaN where no triangle's projection does."""
    a, b, c = (model_q[tri[:, k]] for k in range(3))
    z = np.full(len(xy), np.nan)
    for n, p in enumerate(xy):
        v0, v1, v2 = b[:, :2] - a[:, :2], c[:, :2] - a[:, :2], p - a[:, :2]
        den = v0[:, 0] * v1[:, 1] - v1[:, 0] * v0[:, 1]
        u = (v2[:, 0] * v1[:, 1] - v1[:, 0] * v2[:, 1]) / den
        w = (v0[:, 0] * v2[:, 1] - v2[:, 0] * v0[:, 1]) / den
        inside = (u >= -1e-9) & (w >= -1e-9) & (u + w <= 1 + 1e-9)
        if inside.any():
            k = int(np.argmax(inside))
            z[n] = a[k, 2] + u[k] * (b[k, 2] - a[k, 2]) + w[k] * (c[k, 2] - a[k, 2])
    return z


def run_hammock(dem_steps, n_sub=2, damping=20.0):
    """A 16 x 16-cell VBD cloth (1 cm cells, pinned at its corners), first sagged alone under
    gravity, then loaded by a 48-sphere pile dropped from just above it. The cloth carries a
    mass-proportional viscous damping ``-damping m v`` [1/s] (air drag; Newton's VBD cloth is
    nearly undamped). Returns the history of (Newton step, coupling force z / pile weight,
    spheres below the fabric, spheres off the cloth), the final kinetic energy and the weight."""
    model = hammock(nx=16, kd=0.01)
    solver = newton.solvers.SolverVBD(model, iterations=5)
    st0, st1 = model.state(), model.state()

    def damp(st):
        wn.apply_drag(model, st, damping)

    h = n_sub * 6.0e-4
    for _ in range(400):  # the cloth sags and settles alone (1 s)
        st0.clear_forces()
        damp(st0)
        solver.step(st0, st1, None, None, h)
        st0, st1 = st1, st0
    model.particle_q.assign(st0.particle_q)
    model.particle_qd.zero_()
    r = 0.006
    g = np.stack(np.meshgrid(np.arange(4), np.arange(4), np.arange(3), indexing="ij"), -1).reshape(-1, 3)
    top = float(st0.particle_q.numpy()[:, 2].min())
    x = (g - [1.5, 1.5, 0.0]) * 2.2 * r + [0.0, 0.0, top + 1.5 * r]
    x = x + np.random.default_rng(0).normal(0.0, 1e-4, x.shape)
    mat = wdem.Material(density=2500.0, youngs_modulus=5e6, poisson_ratio=0.3)
    scene = wdem.Scene(gravity=(0.0, 0.0, -9.81),
                       contact=wdem.ContactModel(ndamp=0.7, tdamp=0.4, fric=0.5, fricr=0.05, normk=0.01))
    scene.add_spheres(x, np.full(len(x), r), material=mat)
    link = wn.NewtonCoupling(scene, model)
    link.add_cloth(coupling=wdem.SurfaceCoupling(fric_s=0.5, fric_d=0.05, damp=0.7))
    sim = link.build(dt=h / n_sub)
    weight = sim.masses().sum() * 9.81
    tri = model.tri_indices.numpy().reshape(-1, 3)
    hist = []
    steps = dem_steps // n_sub
    for k in range(steps):
        st0.clear_forces()
        damp(st0)
        link.step(st0, h)
        solver.step(st0, st1, None, None, h)
        st0, st1 = st1, st0
        if k % 25 == 0 or k == steps - 1:
            pos = sim.positions()
            zc = cloth_height(st0.particle_q.numpy().astype(np.float64), tri, pos[:, :2])
            below = int(np.sum(pos[:, 2] < zc))  # centre under the fabric: passed through
            off = int(np.sum(np.isnan(zc)))
            hist.append((k, -link.cloth_forces(0)[:, 2].sum() / weight, below, off))
    return np.array(hist), sim.kinetic_energy(), weight


@pytest.mark.slow
def test_hammock_carries_the_pile():
    # a resting pile: the coupling forces on the cloth sum to its weight (Newton's third law,
    # the spheres at rest; 0.5%: the residual motion of the settled pile on the sagging
    # fabric); no sphere ever gets below the fabric or off it in 1e4 DEM steps (2 per
    # Newton step; at 4 the staggered coupling chatters: see wdem.newton.coupling)
    hist, ke, weight = run_hammock(10_000)
    assert hist[:, 2].max() == 0, "a sphere passed through the fabric"
    assert hist[:, 3].max() == 0, "a sphere left the cloth"
    tail = hist[hist[:, 0] >= hist[-1, 0] * 0.8]
    assert abs(tail[:, 1].mean() - 1.0) < 5e-3
    assert ke < 1e-3 * weight * 0.006  # kinetic energy below a thousandth of the weight times a radius


def test_hammock_catches_the_pile():
    # the CI version: the first 1500 DEM steps, while the pile lands and loads the cloth: no sphere
    # passes through or leaves, and the fabric carries a load of the order of the weight
    hist, _, _ = run_hammock(1500)
    assert hist[:, 2].max() == 0 and hist[:, 3].max() == 0
    assert 0.3 < hist[-1, 1] < 3.0


def particle_block_model(device="cpu"):
    b = newton.ModelBuilder(gravity=(0.0, 0.0, -9.81))
    b.add_ground_plane()
    r = 0.005
    b.add_particle_grid(pos=wp.vec3(-0.015, -0.015, 0.03), rot=wp.quat_identity(), vel=wp.vec3(0.0, 0.0, 0.0),
                        dim_x=4, dim_y=4, dim_z=3, cell_x=2.05 * r, cell_y=2.05 * r, cell_z=2.05 * r,
                        mass=2500.0 * 4.0 / 3.0 * math.pi * r ** 3, jitter=0.0, radius_mean=r)
    return b.finalize(device=device)


def test_solver_dem_matches_wdem():
    # SolverDEM over a Newton particle block dropped on Newton's ground plane: the same spheres,
    # law and plane built directly in wdem give the same bounce and resting state to 1e-6
    # (the step is bitwise the same; 1e-6 m allows for float32 position round trips)
    model = particle_block_model()
    law = wdem.ContactModel(ndamp=0.5, tdamp=0.3, fric=0.4, fricr=0.01, normk=0.01)
    mat = wdem.Material(density=2500.0, youngs_modulus=5e6, poisson_ratio=0.3)
    solver = wn.SolverDEM(model, contact=law, material=mat)
    dt = solver.sim.dt * 5
    st0, st1 = model.state(), model.state()
    zs = []
    for _ in range(300):
        st0.clear_forces()
        solver.step(st0, st1, None, None, dt)
        st0, st1 = st1, st0
        zs.append(st0.particle_q.numpy()[:, 2].min())
    # the same scene in wdem alone
    q = model.particle_q.numpy().astype(np.float64)
    r = model.particle_radius.numpy().astype(np.float64)
    m = model.particle_mass.numpy().astype(np.float64)
    scene = wdem.Scene(gravity=(0.0, 0.0, -9.81), contact=law)
    scene.add_spheres(q, r, material=mat, mass=m, inertia=0.4 * m * r * r)
    scene.add_plane(point=(0.0, 0.0, 0.0), normal=(0.0, 0.0, 1.0))
    sim = scene.build(dt=solver.sim.dt)
    zw = []
    for _ in range(300):
        sim.step(5)
        zw.append(sim.positions()[:, 2].min())
    zs, zw = np.array(zs), np.array(zw)
    assert zs.min() < 0.006 and zs[-1] > 0.004  # it fell, touched the ground and rests on it
    np.testing.assert_allclose(zs, zw, atol=1e-6)
    np.testing.assert_allclose(st0.particle_q.numpy(), sim.positions(), atol=1e-6)


def test_bad_input():
    model, body, _ = box_model()
    scene = wdem.Scene(gravity=(0.0, 0.0, 0.0))
    scene.add_spheres([[0.2, 0.0, 0.0]], [0.01], material=MAT)
    link = wn.NewtonCoupling(scene, model)
    with pytest.raises(ValueError, match="no triangles"):
        link.add_cloth()  # a rigid-body model given as cloth
    with pytest.raises(ValueError, match="out of range"):
        link.add_body(5)
    link.add_body(body)
    # mismatched devices: the model claims another device than the simulation's
    other = types.SimpleNamespace(**{k: getattr(model, k) for k in ("particle_count", "body_count", "body_com",
                                                                     "body_q", "body_qd")})
    other.device = "cuda:0"
    link2 = wn.NewtonCoupling(wdem.Scene(gravity=(0.0, 0.0, 0.0)), other)
    link2.scene.add_spheres([[0.2, 0.0, 0.0]], [0.01], material=MAT)
    link2.bodies = link.bodies
    sim2 = link2.scene.build(device="cpu")
    with pytest.raises(ValueError, match="one device"):
        link2.bind(sim2)
    sim = link.build()
    state = model.state()
    with pytest.raises(ValueError, match="whole multiple"):
        link.step(state, 2.5 * sim.dt)
    with pytest.raises(ValueError, match="whole multiple"):
        wn.SolverDEM(particle_block_model(), dt=1e-4).step(state, state, None, None, 2.5e-4)
    with pytest.raises(ValueError, match="float32"):
        wn.SolverDEM(particle_block_model(), precision="float64")
    with pytest.raises(TypeError, match="device"):
        wn.SolverDEM(particle_block_model(), device="cpu")
    with pytest.raises(ValueError, match="no particles"):
        wn.SolverDEM(model)  # the box model has a body but no particles


def test_bag_filling_example_runs(tmp_path):
    # the example at its tiny size: spheres poured into the hanging Newton bag end up inside it,
    # load it (it bulges outwards: a positive radial displacement), and the plot, numbers and
    # animated USD stage are written
    import json
    import subprocess
    import sys
    from pathlib import Path

    ex = Path(__file__).resolve().parents[1] / "examples" / "bag_filling.py"
    subprocess.run([sys.executable, str(ex), "--device", "cpu", "--out", str(tmp_path), "--small", "--materials",
                    "dry_sand"], check=True, capture_output=True)
    res = json.loads((tmp_path / "bag_filling.json").read_text())["materials"][0]
    f = res["final"]
    assert f["count"] > 0.8 * res["spheres"] and res["spheres"] > 0
    assert f["mass_kg"] > 0.0 and f["bulge_mm"] > 0.0
    assert (tmp_path / "bag_filling.png").stat().st_size > 10_000
    assert (tmp_path / "bag_filling_dry_sand.usdc").stat().st_size > 0


@pytest.mark.slow
def test_body_in_bed_example_runs(tmp_path):
    # the example at its tiny size: the driven Newton plate meets the settled bed, the beads push
    # back on it (upward resisting force) once its edge is below the surface, and the files appear
    import json
    import subprocess
    import sys
    from pathlib import Path

    ex = Path(__file__).resolve().parents[1] / "examples" / "body_in_bed.py"
    subprocess.run([sys.executable, str(ex), "--device", "cpu", "--out", str(tmp_path), "--small"], check=True,
                   capture_output=True)
    res = json.loads((tmp_path / "body_in_bed.json").read_text())
    d, f = np.array(res["depth_m"]), np.array(res["force_N"])
    assert d[-1] > 0.002 and np.all(np.isfinite(f))
    assert f.min() >= 0.0 and f[-1] > 0.0  # the beads push back (upward), never pull
    assert f[d > 0.5 * d[-1]].mean() > f[d <= 0.5 * d[-1]].mean()  # and more deeper in
    assert (tmp_path / "body_in_bed.png").stat().st_size > 10_000
    assert (tmp_path / "body_in_bed.usdc").stat().st_size > 0


@pytest.mark.slow
def test_fabric_conveyor_example_runs(tmp_path):
    # the example at its tiny size: the fed spheres land on the belt and ride with it (their mean
    # x velocity is forward, towards the far roller), the belt sags under them, files appear
    import json
    import subprocess
    import sys
    from pathlib import Path

    ex = Path(__file__).resolve().parents[1] / "examples" / "fabric_conveyor.py"
    subprocess.run([sys.executable, str(ex), "--device", "cpu", "--out", str(tmp_path), "--small"], check=True,
                   capture_output=True)
    res = json.loads((tmp_path / "fabric_conveyor.json").read_text())
    x = np.array(res["final_x"])
    assert len(x) > 20 and np.all(np.isfinite(x))
    assert x[:, 0].mean() > -0.35 * 300.0  # carried forward of the source's centre (x = -105 mm)
    assert res["sag_mm"][-1] > res["sag_mm"][0] > 0.0  # the fabric sags, more so under the load
    assert (tmp_path / "fabric_conveyor.png").stat().st_size > 10_000
    assert (tmp_path / "fabric_conveyor.usdc").stat().st_size > 0


@pytest.mark.slow
def test_bag_filling_capillarity_changes_the_fill(tmp_path):
    # the example at its default size (paper Fig. 13's comparison): fresh concrete (strong
    # capillary bridges, GAMMA 2e-6 kN/mm) heaps in the middle and spreads less than dry sand.
    # Measured: heap slope +0.32 against -0.13, spread 0.614 against 0.663 of the bag radius;
    # the margins below are half of those differences. Wet sand (water, GAMMA 7.2e-8 kN/mm, a
    # capillary force about 0.7 of a grain's weight, and a tenth of dry sand's FRICR) fills
    # like dry sand at this size: not asserted.
    import json
    import subprocess
    import sys
    from pathlib import Path

    ex = Path(__file__).resolve().parents[1] / "examples" / "bag_filling.py"
    subprocess.run([sys.executable, str(ex), "--device", "cpu", "--out", str(tmp_path), "--no-usd", "--materials",
                    "dry_sand", "fresh_concrete"], check=True, capture_output=True)
    res = {r["material"]: r["final"] for r in json.loads((tmp_path / "bag_filling.json").read_text())["materials"]}
    dry, wet = res["dry_sand"], res["fresh_concrete"]
    assert wet["count"] == dry["count"] > 500  # everything poured is inside
    assert wet["slope"] > dry["slope"] + 0.22
    assert wet["spread"] < dry["spread"] - 0.025
