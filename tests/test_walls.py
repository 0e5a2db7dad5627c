"""Mesh walls, belts, moving and deforming surfaces, beams.

References (each test names its own):
- static equilibrium on a wall: F_n = m g and overlap d = m g / K_n, K_n = SFP NORMK k r
  (wdem.coupling.mesh), exactly one contact however many triangles share the point;
- rolling on an incline without slip: a = g sin(theta) / (1 + I / (m l^2)), l the lever of
  the contact point (l = r - d; 5/7 g sin(theta) for l -> r); sliding: a = g (sin - mu cos);
- wall restitution: the ODE of the clamped linear spring-dashpot (tests/helpers.py);
- action and reaction (Newton's third law) between the spheres and the wall's vertices.

All scenes share one contact model and one wall specialisation (friction on, per-sphere
wall forces recorded) so that the file compiles few kernels.
"""

import math

import numpy as np
import pytest

import wdem
from conftest import cpu_compiler_available, requires_cuda
from helpers import spring_dashpot_impact

DEVICES = ["cpu", pytest.param("cuda:0", marks=requires_cuda)]

R = 0.01
MAT = wdem.Material(density=2500.0, youngs_modulus=5e6, poisson_ratio=0.3)
STIFF = wdem.Material(density=2500.0, youngs_modulus=5e8, poisson_ratio=0.3)
CONTACT = wdem.ContactModel(ndamp=0.7, tdamp=0.4, fric=0.4, fricr=0.0)
G = 9.81


def grid(n: int, half: float, z: float = 0.0):
    """A flat square [-half, half]^2 at height z of n x n cells, each split into two triangles."""
    xs = np.linspace(-half, half, n + 1)
    verts = np.array([[x, y, z] for y in xs for x in xs])
    faces = []
    for j in range(n):
        for i in range(n):
            a = j * (n + 1) + i
            b, c, d = a + 1, a + n + 1, a + n + 2
            faces += [[a, b, d], [a, d, c]]
    return verts, np.array(faces)


def fan(sections: int, radius: float):
    """A flat disc of ``sections`` triangles meeting at its centre (a cylinder's cap as CAD tools
    tessellate it), at z = 0."""
    th = np.linspace(0.0, 2.0 * math.pi, sections, endpoint=False)
    verts = np.vstack([[0.0, 0.0, 0.0], np.column_stack([radius * np.cos(th), radius * np.sin(th), 0 * th])])
    faces = np.array([[0, 1 + k, 1 + (k + 1) % sections] for k in range(sections)])
    return verts, faces


def k_wall(mat, r, sfp=1.0):
    return sfp * CONTACT.normk * mat.bulk_modulus * r


def mass(mat, r):
    return 4.0 / 3.0 * math.pi * r**3 * mat.density


@pytest.mark.parametrize("device", DEVICES)
@pytest.mark.parametrize("where,cells", [("diagonal", 1), ("vertex", 4), ("fan 25", 96), ("fan 200", 96)])
def test_resting_on_shared_edge_and_vertex(where, cells, device):
    # 1 cell: the sphere sits on the shared diagonal of the two triangles (off-centre, on x = y);
    # 4x4 cells: on the grid's centre vertex, shared by six triangles; fan: 0.3 mm off the centre
    # of a disc of 96 triangles (at 25 and 200 degrees), all within the sphere's reach: more than
    # a sphere examines, so the nearest must be kept, and the face under the sphere must win the
    # tie against the edges of its neighbours 8e-9 m (1e-6 r) farther
    if where.startswith("fan"):
        ang = math.radians(float(where.split()[1]))
        x0 = (3e-4 * math.cos(ang), 3e-4 * math.sin(ang))
    else:
        x0 = (0.1, 0.1) if where == "diagonal" else (0.0, 0.0)
    m = mass(MAT, R)
    kn = k_wall(MAT, R)
    d_eq = m * G / kn
    scene = wdem.Scene(gravity=(0, 0, -G), contact=CONTACT)
    scene.add_spheres([[x0[0], x0[1], R - d_eq]], R, material=MAT)
    mesh = fan(cells, 0.5) if where.startswith("fan") else grid(cells, 0.5)
    scene.add_mesh(mesh, coupling=wdem.SurfaceCoupling(fric_s=0.4, damp=0.7))
    sim = scene.build(device=device, record_wall_forces=True)
    sim.run(0.15)
    x1 = sim.positions()[0]
    sim.run(0.1)
    x2 = sim.positions()[0]
    load = sim.wall_load(0)
    # weight within 0.1% (the project's target); the overlap tells one contact from several (six
    # contacts would each carry a sixth: d would be d_eq / 6)
    assert abs(-load.force[2] / (m * G) - 1.0) < 1e-3
    d = R - x2[2]
    assert abs(d / d_eq - 1.0) < 1e-3, f"overlap {d:.6g} vs m g / K_n = {d_eq:.6g}"
    # no lateral drift: below 1e-6 radius per second over the last 0.1 s (the project's target)
    drift = np.linalg.norm(x2[:2] - x1[:2]) / 0.1
    assert drift < 1e-6 * R
    assert np.linalg.norm(sim.velocities()[0, :2]) < 1e-6 * R
    # the per-vertex reactions sum to minus the sphere's wall force
    rec = sim.walls.rec_f.numpy()[0]
    np.testing.assert_allclose(sim.wall_vertex_forces(0).sum(axis=0), -rec, rtol=1e-5, atol=1e-9)


def incline(theta_deg: float, fric: float, mode: str = "perimeter", mat=STIFF):
    """A sphere released at rest on a mesh plane tilted by theta about the y axis; returns
    (measured acceleration along the slope, final angular speed, sim)."""
    th = math.radians(theta_deg)
    v, f = grid(2, 1.0)
    rot = np.array([[math.cos(th), 0.0, math.sin(th)], [0.0, 1.0, 0.0], [-math.sin(th), 0.0, math.cos(th)]])
    v = v @ rot.T
    nrm = rot @ np.array([0.0, 0.0, 1.0])
    down = rot @ np.array([1.0, 0.0, 0.0])  # down the slope (the plane falls towards +x)
    m = mass(mat, R)
    d_eq = m * G * math.cos(th) / k_wall(mat, R)
    scene = wdem.Scene(gravity=(0, 0, -G), contact=CONTACT)
    scene.add_spheres([nrm * (R - d_eq)], R, material=mat)
    # perimeter: FRICD is rolling resistance (none here); node-to-surface: FD = FS
    fric_d = fric if mode == "node_to_surface" else 0.0
    scene.add_mesh((v, f), coupling=wdem.SurfaceCoupling(fric_s=fric, fric_d=fric_d, damp=0.7, mode=mode))
    sim = scene.build(device="cpu", record_wall_forces=True)
    sim.run(0.02)  # let the contact settle
    ts, ss = [], []
    for _ in range(10):
        sim.run(0.01)
        ts.append(sim.time)
        ss.append(float(sim.positions()[0] @ down))
    a = 2.0 * np.polyfit(ts, ss, 2)[0]
    return a, float(np.linalg.norm(sim.angular_velocities()[0])), sim, d_eq


def test_incline_rolls_at_five_sevenths():
    # tan(10 deg) = 0.18 < 7/2 mu = 1.4: rolling without slip. Reference with the model's lever
    # l = r - d (the contact point on the surface): a = g sin / (1 + 0.4 r^2 / l^2), 0.1% from
    # 5/7 g sin at this stiffness (d / r = 2.5e-4); 1% is the project's tolerance
    a, w, sim, d = incline(10.0, 0.4)
    ref = 5.0 / 7.0 * G * math.sin(math.radians(10.0))
    assert abs(a / ref - 1.0) < 0.01, f"a = {a:.5g}, 5/7 g sin = {ref:.5g}"
    assert w > 0.0


def test_incline_slides_when_steep():
    # tan(30 deg) = 0.577 > 7/2 mu = 0.35: sliding, a = g (sin - mu cos) (Coulomb); 1% (our tolerance)
    a, w, sim, d = incline(30.0, 0.1)
    th = math.radians(30.0)
    ref = G * (math.sin(th) - 0.1 * math.cos(th))
    assert abs(a / ref - 1.0) < 0.01, f"a = {a:.5g}, g (sin - mu cos) = {ref:.5g}"


def test_node_to_surface_never_rolls():
    # node-to-surface friction acts at the centre: no torque, no spin. At 10 deg with FS = 0.4
    # (tan < mu) the sphere stays put; at 30 deg with FS = FD = 0.1 it slides at g (sin - mu cos)
    a, w, sim, d = incline(10.0, 0.4, mode="node_to_surface")
    assert w == 0.0
    assert abs(a) < 1e-3 * G
    a, w, sim, d = incline(30.0, 0.1, mode="node_to_surface")
    th = math.radians(30.0)
    assert w == 0.0
    assert abs(a / (G * (math.sin(th) - 0.1 * math.cos(th))) - 1.0) < 0.01


@pytest.mark.parametrize("damp", [0.0, 0.3, 0.7])
def test_wall_restitution_matches_ode(damp):
    # normal impact on a mesh (no gravity) at 400 steps per contact: restitution vs the ODE of the
    # clamped spring-dashpot with K = NORMK k r, c = 2 DAMP sqrt(m K); 1% (our tolerance), the accuracy
    # tests/test_impact.py establishes for this step count
    m = mass(MAT, R)
    kn = k_wall(MAT, R)
    t_c = math.pi * math.sqrt(m / kn)
    v0 = 0.5
    scene = wdem.Scene(gravity=(0, 0, 0), contact=CONTACT)
    scene.add_spheres([[0.0, 0.0, R + 1e-4]], R, material=MAT, velocities=[[0.0, 0.0, -v0]])
    scene.add_mesh(grid(2, 0.5), coupling=wdem.SurfaceCoupling(fric_s=0.4, damp=damp))
    sim = scene.build(device="cpu", dt=t_c / 400, record_wall_forces=True)
    sim.run(3 * t_c)
    e = sim.velocities()[0, 2] / v0
    e_ref, _ = spring_dashpot_impact(kn, m, damp, v0, clamp=True)
    assert abs(e / e_ref - 1.0) < 0.01, f"e = {e:.5f}, ODE {e_ref:.5f}"


@pytest.mark.parametrize("device", DEVICES)
@pytest.mark.parametrize("mode", ["perimeter", "node_to_surface"])
def test_belt_carries_spheres_at_belt_speed(mode, device):
    # a static mesh with belt velocity V: friction drags the spheres until their contact point
    # moves with the belt. With the perimeter law a free sphere first rolls (it would end at
    # 2/7 V without rolling resistance); FRICD removes the spin, so both modes end at V (1%, our tolerance)
    V = 0.3
    pos = [[x, 0.0, R + 0.002] for x in (-0.2, -0.1, 0.0)]
    scene = wdem.Scene(gravity=(0, 0, -G), contact=CONTACT)
    scene.add_spheres(pos, R, material=MAT)
    cpl = wdem.SurfaceCoupling(fric_s=0.5, fric_d=0.2 if mode == "perimeter" else 0.5, damp=0.5,
                               belt_velocity=(V, 0.0, 0.0), mode=mode)
    scene.add_mesh(grid(4, 1.0), coupling=cpl)
    sim = scene.build(device=device, record_wall_forces=True)
    x0 = sim.positions()[:, 0]
    sim.run(0.6)
    v = sim.velocities()
    np.testing.assert_allclose(v[:, 0], V, rtol=0.01)
    assert np.all(np.abs(v[:, 1]) < 1e-3 * V)
    assert np.all(sim.positions()[:, 0] - x0 > 0.1)  # carried


def drum_scene(n_side=4):
    """Spheres in a closed hexagonal-prism drum (axis y) turning at 2 rad/s."""
    import trimesh

    drum = trimesh.creation.cylinder(radius=0.1, height=0.06, sections=24)
    drum.apply_transform(trimesh.transformations.rotation_matrix(math.pi / 2, [1, 0, 0]))
    g = np.linspace(-0.04, 0.04, n_side)
    pos = np.array([[x, y, z] for x in g for y in (-0.012, 0.012) for z in g - 0.03])
    scene = wdem.Scene(gravity=(0, 0, -G), contact=CONTACT)
    scene.add_spheres(pos, 0.008, material=MAT)
    scene.add_mesh(drum, coupling=wdem.SurfaceCoupling(fric_s=0.5, fric_d=0.05, damp=0.3),
                   motion=wdem.RigidMotion(angular_velocity=2.0, axis=(0, 1, 0), center=(0, 0, 0)))
    return scene


@pytest.mark.parametrize("device", DEVICES)
@pytest.mark.parametrize("copies", [None, 4])
def test_drum_action_equals_reaction(device, copies, monkeypatch):
    # Newton's third law: the per-vertex reactions on the rotating drum sum to minus the sum of
    # the wall forces on the spheres, and their moment about the axis to minus the spheres'
    # (r x F + the contact torques); 1e-5 relative (our tolerance): float32 sums of a few hundred terms.
    # copies: the reactions spread over that many copies and summed after the contact kernel
    # (CUDA's default, forced here on any device)
    pytest.importorskip("trimesh")
    if copies is not None:
        from wdem.coupling.walls import WallSystem

        monkeypatch.setattr(WallSystem, "_copies", lambda self, dev: copies)
    sim = drum_scene().build(device=device, record_wall_forces=True)
    assert sim.walls.spread == (copies or sim.walls.spread)
    sim.run(0.3)
    for _ in range(3):
        sim.step(37)
        x = sim.positions()
        f = sim.walls.rec_f.numpy().astype(np.float64)
        t = sim.walls.rec_t.numpy().astype(np.float64)
        # rec_* belong to the state before the last step
        x_prev = x - sim.dt * sim.velocities()
        load = sim.wall_load(0, point=(0, 0, 0))
        f_sph = f.sum(axis=0)
        t_sph = (np.cross(x_prev, f) + t).sum(axis=0)
        assert np.linalg.norm(f_sph) > 0.5 * mass(MAT, 0.008) * G * len(x)  # the drum carries them
        np.testing.assert_allclose(load.force, -f_sph, rtol=1e-5, atol=1e-5 * np.linalg.norm(f_sph))
        np.testing.assert_allclose(load.torque[1], -t_sph[1], rtol=1e-5, atol=1e-5 * abs(t_sph[1]))
    # the drum lifts its charge: the bed's centre of mass moves with the rotation (about +y,
    # a point at -z moves towards -x... so the centre shifts to x < 0)
    assert sim.positions()[:, 0].mean() < -0.005
    if copies is not None:
        # the copies are summed when read (wall_load above); once device views are handed out
        # (wall_device_reactions, a coupled solver reads them on the device), after every step: the view
        # holds the last step's sum of the copies without any read in between (float32 sums, 1e-6)
        vf, _ = sim.wall_device_reactions(0)
        sim.step(25)
        spread = sim.walls.spread
        want = sim.walls._vf_copies.numpy().reshape(spread, -1, 3).sum(axis=0)[:vf.shape[0]]
        np.testing.assert_allclose(vf.numpy(), want, rtol=1e-6, atol=1e-6 * np.abs(want).max())


def test_deforming_mesh_pushes_spheres():
    # the user raises a deformable floor at 0.05 m/s; the resting sphere rides on it, and the
    # per-vertex forces sum to minus the sphere's wall force (1e-5)
    m = mass(MAT, R)
    d_eq = m * G / k_wall(MAT, R)
    verts, faces = grid(2, 0.2)
    scene = wdem.Scene(gravity=(0, 0, -G), contact=CONTACT)
    scene.add_spheres([[0.01, 0.02, R - d_eq]], R, material=MAT)
    scene.add_mesh((verts, faces), coupling=wdem.SurfaceCoupling(fric_s=0.4, damp=0.7), deformable=True)
    sim = scene.build(device="cpu", record_wall_forces=True)
    sim.run(0.05)
    u = 0.05
    z0 = sim.positions()[0, 2]
    t0 = sim.time
    vel = np.tile([0.0, 0.0, u], (len(verts), 1))
    for _ in range(300):
        lift = u * (sim.time - t0)
        sim.set_wall_vertices(0, verts + [0.0, 0.0, lift], velocities=vel)
        sim.step(1)
    lifted = u * (sim.time - t0)
    dz = sim.positions()[0, 2] - z0
    assert abs(dz - lifted) < 0.05 * lifted + 2e-5, f"sphere rose {dz:.4g}, floor {lifted:.4g}"
    rec = sim.walls.rec_f.numpy()[0]
    np.testing.assert_allclose(sim.wall_vertex_forces(0).sum(axis=0), -rec, rtol=1e-5, atol=1e-9)
    assert rec[2] > 0.5 * m * G


@pytest.mark.parametrize("offset", [0.0, 0.002, -0.002])
def test_sphere_on_beam(offset):
    # a sphere on a horizontal capsule (axis x, radius rb): centred it carries its weight
    # (F = m g within 0.1%); released off-centre (y = +-2 mm) it rolls off to that side
    rb = 0.005
    m = mass(MAT, R)
    d_eq = m * G / k_wall(MAT, R)
    pts = np.array([[-0.2, 0.0, 0.0], [0.0, 0.0, 0.0], [0.2, 0.0, 0.0]])
    segs = np.array([[0, 1], [1, 2]])
    y = offset
    z = math.sqrt(max((R + rb - d_eq) ** 2 - y * y, 0.0))
    scene = wdem.Scene(gravity=(0, 0, -G), contact=CONTACT)
    scene.add_spheres([[0.05, y, z]], R, material=MAT)
    scene.add_beams(pts, segs, rb, coupling=wdem.SurfaceCoupling(fric_s=0.4, damp=0.7))
    sim = scene.build(device="cpu", record_wall_forces=True)
    if offset == 0.0:
        sim.run(0.2)
        load = sim.beam_load(0)
        assert abs(-load.force[2] / (m * G) - 1.0) < 1e-3
        assert abs(sim.positions()[0, 1]) < 1e-9
    else:
        sim.run(0.4)
        x = sim.positions()[0]
        assert np.sign(x[1]) == np.sign(offset) and abs(x[1]) > R + rb
        assert x[2] < 0.0  # fell past the beam


def test_rigid_motion_from_curves_and_callable():
    # the device evaluates piecewise-linear velocity curves and their exact integral: the wall's
    # vertices follow p0 + int_0^t v (translation) and the rotation by int_0^t omega; a Python
    # callable giving the same velocities (trapezoidal rule on the host) agrees to O(dt^2)
    verts, faces = grid(1, 0.1)
    vel = wdem.Curve([0.0, 0.05, 0.1], [[0.0, 0.0, 0.0], [0.2, 0.0, 0.1], [0.2, 0.0, 0.1]])
    om = wdem.Curve([0.0, 0.1], [0.0, 4.0])
    motions = [
        wdem.RigidMotion(velocity=vel, angular_velocity=om, axis=(0, 0, 1), center=(0.05, 0, 0)),
        wdem.RigidMotion(function=lambda t: (vel(t), om(t)), axis=(0, 0, 1), center=(0.05, 0, 0)),
    ]
    got = []
    for motion in motions:
        scene = wdem.Scene(gravity=(0, 0, 0), contact=CONTACT)
        scene.add_spheres([[5.0, 5.0, 5.0]], R, material=MAT)
        scene.add_mesh((verts, faces), coupling=wdem.SurfaceCoupling(fric_s=0.4), motion=motion)
        sim = scene.build(device="cpu", dt=1e-4, record_wall_forces=True)
        sim.step(1200)
        t = (sim.steps - 1) * sim.dt  # the pose of the last step's forces
        got.append(sim.wall_vertices(0))
    d, th = motions[0].pose(t)
    c = np.array([0.05, 0.0, 0.0])
    rot = np.array([[math.cos(th), -math.sin(th), 0], [math.sin(th), math.cos(th), 0], [0, 0, 1]])
    ref = (verts - c) @ rot.T + c + d
    np.testing.assert_allclose(got[0], ref, atol=2e-6)  # float32 pose
    np.testing.assert_allclose(got[1], ref, atol=1e-5)  # trapezoidal rule, dt = 1e-4


def test_mesh_input_validation():
    verts, faces = grid(1, 0.1)
    scene = wdem.Scene(contact=CONTACT)
    with pytest.raises(ValueError, match="empty"):
        scene.add_mesh((np.zeros((0, 3)), np.zeros((0, 3), int)))
    bad = verts.copy()
    bad[1, 2] = np.nan
    with pytest.raises(ValueError, match="vertex 1 is not finite"):
        scene.add_mesh((bad, faces))
    with pytest.raises(ValueError, match="shape"):
        scene.add_mesh((verts[:, :2], faces))
    with pytest.raises(ValueError, match="indices"):
        scene.add_mesh((verts, faces + 10))
    with pytest.warns(UserWarning, match="degenerate"):
        scene.add_mesh((verts, np.vstack([faces, [[0, 0, 1]]])))
    assert scene.meshes[-1].faces.shape == (2, 3)
    with pytest.raises(ValueError, match="damp"):
        wdem.SurfaceCoupling(damp=1.5)
    with pytest.raises(ValueError, match="mode"):
        wdem.SurfaceCoupling(mode="nodes")
    with pytest.raises(ValueError, match="strictly increasing"):
        wdem.Curve([0.0, 0.0], [1.0, 2.0])
    with pytest.raises(ValueError, match="not both"):
        scene.add_mesh((verts, faces), motion=wdem.RigidMotion(), deformable=True)
    with pytest.raises(ValueError, match="radius"):
        scene.add_beams([[0, 0, 0], [1, 0, 0]], [[0, 1]], -1.0)


def test_tied_spheres_follow_their_wall():
    # *CONTACT_CONSTRAINT_NODES_TO_SURFACE: a sphere tied to a drum turning at 2 rad/s about y keeps
    # its place on the drum: after time t it sits at its start rotated by 2 t, with the drum's
    # velocity there (float32 pose and positions: 2e-6 m, 1e-5 m/s)
    pytest.importorskip("trimesh")
    scene = drum_scene(n_side=2)
    ids = scene.add_spheres([[0.0, 0.0, -0.1 + 0.008]], 0.008, material=MAT)
    scene.add_constraint(ids, 0)
    sim = scene.build(device="cpu", record_wall_forces=True)
    x0 = sim.positions()[ids[0]].astype(np.float64)
    sim.run(0.5)
    th = 2.0 * sim.time
    rot = np.array([[math.cos(th), 0, math.sin(th)], [0, 1, 0], [-math.sin(th), 0, math.cos(th)]])
    np.testing.assert_allclose(sim.positions()[ids[0]], rot @ x0, atol=2e-6)
    np.testing.assert_allclose(sim.velocities()[ids[0]], np.cross([0, 2.0, 0], rot @ x0), atol=1e-5)
    with pytest.raises(ValueError, match="one wall only"):
        scene.add_constraint(ids, 0)


def test_wall_api_input_errors():
    # clear errors for bad input to the wall APIs: each names what to change
    verts, faces = grid(1, 0.1)
    with pytest.raises(ValueError, match="axis"):
        wdem.RigidMotion(axis=(0, 0, 0))
    with pytest.raises(ValueError, match="shape"):
        wdem.Curve([0.0, 1.0], [[1.0, 2.0], [3.0, 4.0]])
    with pytest.raises(TypeError, match="SurfaceCoupling"):
        wdem.Scene(contact=CONTACT).add_mesh((verts, faces), coupling=0.3)
    scene = wdem.Scene(contact=CONTACT)
    ids = scene.add_spheres([[0.0, 0.0, R]], R, material=MAT)
    scene.add_mesh((verts, faces), coupling=wdem.SurfaceCoupling(fric_s=0.4))
    with pytest.raises(ValueError, match="sphere ids"):
        scene.add_constraint([5], 0)
    with pytest.raises(ValueError, match="not a mesh wall"):
        scene.add_constraint(ids, 3)
    sim = scene.build(device="cpu")
    with pytest.raises(ValueError, match="deformable"):
        sim.set_wall_vertices(0, verts)
    with pytest.raises(IndexError, match="out of range"):
        sim.wall_load(4)


@pytest.mark.parametrize("device", DEVICES)
def test_wall_candidate_buffer_grows_without_losing_steps(device):
    """The cached static-wall candidates (per-sphere rows of one buffer) sized too small grow at
    the next rebuild (the steps are redone); the result equals a run whose buffer was large
    enough. Spheres rain onto a fan floor (a sphere over its centre has all 48 triangles as
    candidates) and a grid."""
    from wdem.neighbors import Status

    def build():
        rng = np.random.default_rng(3)
        pos = np.column_stack([rng.uniform(-0.05, 0.05, (40, 2)), rng.uniform(0.012, 0.08, 40)])
        pos[0] = (1e-3, 5e-4, 0.0052)  # just above the fan's centre
        scene = wdem.Scene(gravity=(0, 0, -G), contact=CONTACT)
        scene.add_spheres(pos, 0.005, material=MAT, velocities=rng.normal(0.0, 0.2, pos.shape))
        scene.add_mesh(fan(48, 0.3), coupling=wdem.SurfaceCoupling(fric_s=0.4, damp=0.5))
        scene.add_mesh(grid(8, 0.3, z=0.1), coupling=wdem.SurfaceCoupling(fric_s=0.4, damp=0.5))
        return scene.build(device=device, bsort=25)

    ref = build()
    ref.step(300)
    sim = build()
    assert sim.walls.cand_capacity > 48  # sized from the first search
    sim.walls.allocate_candidates(4)  # the next (scheduled) rebuild overflows it
    sim.step(300)
    assert sim.walls.cand_capacity > 48 and sim.steps == 300
    assert int(sim.status.numpy()[Status.WALL_NEED]) >= 48
    np.testing.assert_array_equal(sim.positions(), ref.positions())
    np.testing.assert_array_equal(sim.angular_velocities(), ref.angular_velocities())


@pytest.mark.parametrize("device", DEVICES)
def test_wall_candidate_buffer_grows_ahead_with_its_candidates(device, monkeypatch):
    """Spheres raining one after another onto a fine mesh floor need ever more cached wall candidates.
    At a host look the buffer grows once the need grows toward 0.8 of it
    (``WallSystem.GROW_AHEAD``), the cached candidates copied over: the run equals one whose buffer
    was large from the start, bit for bit (reference: that run), and redoes fewer steps than
    growing only at overflows (each overflow redoes the steps since the last look)."""
    from wdem.coupling.walls import WallSystem

    def build():
        rng = np.random.default_rng(5)
        # 300 spheres at random heights over the floor, falling at 1 m/s: they land one after another
        pos = np.column_stack([rng.uniform(-0.055, 0.055, (300, 2)), rng.uniform(0.006, 0.06, 300)])
        scene = wdem.Scene(gravity=(0, 0, -G), contact=CONTACT)
        scene.add_spheres(pos, 0.005, material=MAT, velocities=np.tile([0.0, 0.0, -1.0], (len(pos), 1)))
        scene.add_mesh(grid(24, 0.06), coupling=wdem.SurfaceCoupling(fric_s=0.4, damp=0.5))
        return scene.build(device=device, checks="off", dt=1e-5)

    def run(sim):
        for _ in range(12):
            sim.step(250)
        return sim

    kept = []
    allocate = WallSystem.allocate_candidates

    def counting(self, capacity, keep=False):
        kept.append(keep)
        allocate(self, capacity, keep)

    ref = build()
    ref.walls.allocate_candidates(100_000)
    run(ref)
    monkeypatch.setattr(WallSystem, "allocate_candidates", counting)
    sim = run(build())
    assert True in kept  # grown ahead at least once
    np.testing.assert_array_equal(sim.positions(), ref.positions())
    np.testing.assert_array_equal(sim.angular_velocities(), ref.angular_velocities())
    monkeypatch.setattr(WallSystem, "GROW_AHEAD", 1e9)  # only at overflows
    late = run(build())
    np.testing.assert_array_equal(late.positions(), ref.positions())
    assert sim.stats().steps_redone < late.stats().steps_redone
    with pytest.raises(ValueError, match="at least"):
        sim.walls.allocate_candidates(1, keep=True)


def _records(sim):
    rec = sim.walls.contact_records(-1)
    order = np.lexsort((rec["j"], rec["i"]))
    return rec[order]


def turntable():
    """Eight spheres resting without friction on a turning fan of 24 triangles (2 rad/s)."""
    verts, faces = fan(24, 0.1)
    scene = wdem.Scene(gravity=(0.0, 0.0, -G), contact=wdem.ContactModel(ndamp=0.7, fric=0.0))
    ang = np.linspace(0.0, 2.0 * math.pi, 8, endpoint=False)
    pos = np.column_stack([0.06 * np.cos(ang), 0.06 * np.sin(ang), np.full(8, R)])
    scene.add_spheres(pos, R, material=MAT)
    scene.add_mesh((verts, faces), coupling=wdem.SurfaceCoupling(fric_s=0.0, damp=0.7),
                   motion=wdem.RigidMotion(angular_velocity=2.0, axis=(0, 0, 1), center=(0, 0, 0)))
    return scene.build(dt=2e-4)


def test_a_snapshot_without_wall_build_poses_rebuilds_on_load(tmp_path):
    # snapshots written before rigid moving walls cached their candidates have no build poses:
    # loading one rebuilds the lists at the next step, and the spheres stay carried
    from wdem.io.snapshot import load_snapshot, save_snapshot

    ref = turntable()
    ref.step(1500)
    path = save_snapshot(ref, tmp_path / "s.npz")
    with np.load(path) as z:
        old = {k: z[k] for k in z.files if k != "array__wall_built_poses"}
    np.savez(tmp_path / "old.npz", **old)
    sim = turntable()
    load_snapshot(sim, tmp_path / "old.npz")
    assert sim.status.numpy()[0] == 1  # Status.REBUILD
    sim.step(1500)
    ref.step(1500)
    assert np.abs(sim.positions() - ref.positions()).max() < 1e-6
    assert np.abs(sim.velocities()).max() < 1e-3


def test_a_turntable_keeps_its_cached_candidates_complete():
    # A rigidly moving wall caches its candidate triangles at each list build, in its own frame,
    # and the lists are rebuilt once any point of it has moved half the skin (wdem.coupling.mesh).
    # Spheres rest without friction on a turning fan of 24 triangles: they do not move, so only
    # the wall's motion can refresh the cache, while the triangle under each sphere changes every
    # 15 degrees. Reference: the per-step BVH search of every sphere (WallParams.always = 1, the
    # deformable walls' path). At 10 states over 115 degrees of turn the contact records of the
    # current state agree (the same spheres, forces equal to 1e-5 relative: the same law on the same
    # closest points, float32), and every sphere is still carried (its weight, to 1e-3).
    sim = turntable()
    sim.step(250)  # settle onto the table
    prms = sim.walls.prms.numpy()
    assert prms["always"][0] == 0  # rigid motion: cached
    builds = sim.stats().list_builds
    for _ in range(10):
        sim.step(500)  # 0.1 s, 11.5 degrees
        cached = _records(sim)
        searched = prms.copy()
        searched["always"] = 1
        sim.walls.prms.assign(searched)
        full = _records(sim)
        sim.walls.prms.assign(prms)
        assert np.array_equal(cached["i"], np.arange(8)) and np.array_equal(full["i"], np.arange(8))
        f_c, f_s = np.asarray(cached["fn"], float), np.asarray(full["fn"], float)
        np.testing.assert_allclose(f_c, f_s, rtol=1e-5, atol=1e-5 * np.abs(f_s).max())
        np.testing.assert_allclose(f_c[:, 2], mass(MAT, R) * G, rtol=1e-3)
    assert sim.stats().list_builds - builds > 20  # rebuilt by the table's motion (spheres at rest)
    # at rest: without those rebuilds the spheres drop off stale triangles (0.04 m/s here)
    assert np.abs(sim.velocities()).max() < 1e-3


def test_a_turning_drum_triggers_list_builds_by_its_own_motion():
    # Spheres at rest without gravity, far from the wall: only the drum moves. Its points move
    # half the skin plus the wall's margin m (WallSystem.wall_margin, its candidates' extra reach)
    # each (skin + 2 m) / (2 omega rho) of time (rho: its largest vertex distance from the axis),
    # so the lists are rebuilt that often: T 2 omega rho / (skin + 2 m) builds in time T (+- 1,
    # and the first build).
    pytest.importorskip("trimesh")
    import trimesh

    drum = trimesh.creation.cylinder(radius=0.1, height=0.06, sections=24)
    drum.apply_transform(trimesh.transformations.rotation_matrix(math.pi / 2, [1, 0, 0]))
    scene = wdem.Scene(gravity=(0.0, 0.0, 0.0), contact=CONTACT)
    scene.add_spheres(np.array([[0.0, 0.0, 0.0], [0.03, 0.0, 0.0]]), 0.008, material=MAT)
    omega = 2.0
    scene.add_mesh(drum, coupling=wdem.SurfaceCoupling(fric_s=0.5, damp=0.3),
                   motion=wdem.RigidMotion(angular_velocity=omega, axis=(0, 1, 0), center=(0, 0, 0)))
    sim = scene.build(dt=1e-4)
    rho = float(np.linalg.norm(drum.vertices, axis=1).max())
    sim.step(2000)
    assert sim.walls.wall_margin == pytest.approx(sim.walls.WALL_MARGIN * sim.skin) and sim.walls.wall_margin > 0
    expected = sim.time * 2.0 * omega * rho / (sim.skin + 2.0 * sim.walls.wall_margin)
    builds = sim.stats().list_builds - 1
    assert abs(builds - expected) <= 1.5, (builds, expected)
    assert np.array_equal(sim.velocities(), np.zeros((2, 3)))


@pytest.mark.skipif(not cpu_compiler_available(), reason="runs CUDA's launch shape on the CPU: needs Warp's CPU compiler")
def test_the_cuda_launch_of_the_wall_kernel_matches_the_near_list_loop():
    # On CUDA a few threads per multiprocessor stride over the spheres near a wall (WallSystem.
    # cuda_threads); here that launch runs on the CPU with 3 threads over a near list of dozens, so
    # each thread takes several spheres. Every sphere's own wall force, torque, history and recorded
    # force come from the same function with the same inputs as in the CPU's one-task loop:
    # bitwise equal. The wall's vertex reactions are float sums in another order: 1e-5 relative
    # (float32 sums of a few hundred terms, as in the action-reaction test above).
    import warp as wp

    pytest.importorskip("trimesh")
    sim = drum_scene(n_side=6).build(device="cpu", record_wall_forces=True)
    sim.run(0.2)
    W = sim.walls
    near = int(W.near_count.numpy()[0])
    assert near >= 12  # (at least 4 spheres per thread)
    src = sim.state
    hist0 = wp.clone(W.hist)
    outputs = (sim.context.forces, sim.context.torques, W.hist, W.rec_f, W.rec_t, W.vert_force, W.couples)

    def run(launch):
        W.hist.assign(hist0)
        sim.context.forces.zero_()
        sim.context.torques.zero_()
        launch()
        return [a.numpy().copy() for a in outputs]

    loop = run(lambda: W.accumulate(src))
    streamed = W.streamed
    W.streamed = False  # (the strided kernel adds its reactions directly: nothing to sum from a stream)
    try:
        def cuda_shape():
            W.accumulate_head(src)
            W._launch_contacts(src, W.kernels.contacts, 3, 0, 3)
            W.accumulate_tail(src)

        strided = run(cuda_shape)
    finally:
        W.streamed = streamed
    assert np.abs(loop[0]).max() > 0.0  # the drum carries the spheres
    for a, b in zip(loop[:5], strided[:5]):
        assert np.array_equal(a, b)
    for a, b in zip(loop[5:], strided[5:]):
        np.testing.assert_allclose(b, a, rtol=1e-5, atol=1e-5 * np.abs(a).max())


def test_wall_forces_are_consumed_once_per_step_in_the_gather_schedule():
    # The gather schedule (CUDA's, and the CPU's below 1000 spheres) reads the walls' accumulated
    # forces without clearing them; the step clears them before the walls add the next ones.
    # Reference: the half-list schedule, which takes and clears them in its integration. With no
    # sphere-sphere contact both add the same terms (row sum 0 + wall force), so two bouncing
    # spheres (normal and oblique, with spin) and a fixed one pressed into the mesh must follow
    # bitwise the same trajectories; a wall force left over from a step would add again in the next
    # (the bounce's rebound and the free flight after it would differ).
    def run(half):
        scene = wdem.Scene(gravity=(0, 0, -G), contact=CONTACT)
        scene.add_spheres([[-0.2, 0.0, R + 1e-3], [0.0, 0.0, R + 2e-3], [0.2, 0.0, 0.99 * R]], R, material=MAT,
                          velocities=[[0.0, 0.0, -0.4], [0.3, 0.0, -0.5], [0.0, 0.0, 0.0]],
                          fixed=[False, False, True])
        scene.add_mesh(grid(4, 0.5), coupling=wdem.SurfaceCoupling(fric_s=0.4, damp=0.3))
        sim = scene.build(device="cpu", half_list=half, threads=1)
        out = []
        for _ in range(30):
            sim.step(50)
            out.append(np.concatenate([sim.positions(), sim.velocities(), sim.angular_velocities()]))
        return sim, np.array(out)

    sim_gather, gather = run(False)
    sim_half, half = run(True)
    assert not sim_gather.half_list and sim_half.half_list
    np.testing.assert_array_equal(gather, half)
    assert np.all(gather[:, 3:5, 2].max(axis=0) > 0.0)  # both free spheres have bounced (moving up)
    assert np.all(gather[:, 2] == gather[0, 2])  # the fixed sphere stays put


@pytest.mark.filterwarnings("ignore::wdem.health.HealthWarning")  # (the probes overlap each other)
@pytest.mark.parametrize("device", DEVICES)
def test_the_wall_search_finds_every_triangle_within_reach_off_its_bounds(device):
    # The candidate search skips a wall whose vertex bounds are out of a sphere's reach (r + skin)
    # before its BVH query. Reference: the exact distance from each centre to a tilted triangle
    # (the nearest point a vertex or an edge point, off each of the six sides of its bounds): a
    # sphere at 0.999 of the reach has the triangle as its one candidate, one at 1.001 none. The
    # 1e-3 margin is far above float32 rounding of these coordinates (1e-7 relative).
    a, b, c = np.array([0.0, 0.0, 0.0]), np.array([0.04, 0.01, 0.02]), np.array([0.01, 0.05, 0.03])
    mesh = (np.array([a, b, c]), np.array([[0, 1, 2]]))
    r, skin = 0.002, 0.0004
    reach = r + skin
    lo, hi = np.minimum.reduce([a, b, c]), np.maximum.reduce([a, b, c])
    pos, want = [], []
    for k in range(3):
        for side, corner in ((-1.0, lo), (1.0, hi)):
            ext = [v[k] for v in (a, b, c)]
            vert = [a, b, c][int(np.argmin(ext) if side < 0 else np.argmax(ext))]
            for f, inside in ((0.999, 1), (1.001, 0)):
                p = vert.copy()
                p[k] = corner[k] + side * f * reach
                pos.append(p)
                want.append(inside)
    pos = np.array(pos)
    # the nearest point of the triangle to each centre is the extreme vertex on that axis (checked)
    for p, w in zip(pos, want):
        s = np.linspace(0.0, 1.0, 201)
        u, v = np.meshgrid(s, s)
        keep = u + v <= 1.0
        tri = a + u[keep, None] * (b - a) + v[keep, None] * (c - a)
        d_min = np.linalg.norm(tri - p, axis=1).min()
        assert (d_min < reach) == bool(w), (p, d_min / reach)
    # (the probes overlap each other: only their wall candidates are read, after one step)
    scene = wdem.Scene(gravity=(0.0, 0.0, 0.0), contact=CONTACT)
    scene.add_spheres(pos, r, material=MAT)
    scene.add_mesh(mesh, coupling=wdem.SurfaceCoupling(fric_s=0.4, damp=0.5))
    sim = scene.build(device=device, skin=skin)
    sim.step(1)
    np.testing.assert_array_equal(sim.walls.ncand.numpy(), np.array(want, dtype=np.int32))
