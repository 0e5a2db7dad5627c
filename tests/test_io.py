"""Outputs (wdem.io): USD point instancers, VTK files, restart snapshots, Simulation.run hooks.

All scenes are spheres in a closed box of six planes with friction and rolling resistance,
so that contact history matters; the 1000-sphere runs use the CPU half-list schedule, the
200-sphere restart runs both schedules.
"""

from __future__ import annotations

import subprocess
import sys
import xml.etree.ElementTree as ET

import numpy as np
import pytest

import wdem
from conftest import requires_cuda
from helpers import add_closed_box
from wdem.io import UsdWriter, VtkWriter, load_snapshot, save_snapshot

try:
    from pxr import Sdf, Usd, UsdGeom
except ImportError:  # the snapshot and run tests do not need USD
    Sdf = Usd = UsdGeom = None
requires_usd = pytest.mark.skipif(Usd is None, reason="needs usd-core (pxr)")

SPACING = 0.0085  # lattice spacing of the initial spheres [m]


def box_scene(n: int, seed: int = 1) -> wdem.Scene:
    """n spheres (r 3-4 mm) on a jittered lattice with random velocities, in a closed box."""
    mat = wdem.Material(density=2500.0, youngs_modulus=5e6, poisson_ratio=0.3, name="glass")
    scene = wdem.Scene(contact=wdem.ContactModel(ndamp=0.7, tdamp=0.4, fric=0.4, fricr=0.1))
    rng = np.random.default_rng(seed)
    m = int(np.ceil(n ** (1 / 3)))
    grid = np.stack(np.meshgrid(*[np.arange(m)] * 3, indexing="ij"), -1).reshape(-1, 3)[:n]
    pos = 0.005 + grid * SPACING + rng.uniform(-5e-4, 5e-4, (n, 3))
    scene.add_spheres(pos, rng.uniform(0.003, 0.004, n), material=mat, velocities=rng.normal(0.0, 0.05, (n, 3)))
    add_closed_box(scene, m * SPACING + 0.002)
    return scene


def instancer(stage) -> UsdGeom.PointInstancer:
    found = [p for p in stage.Traverse() if p.IsA(UsdGeom.PointInstancer)]
    assert len(found) == 1, f"expected one PointInstancer, found {[str(p.GetPath()) for p in found]}"
    return UsdGeom.PointInstancer(found[0])


def test_import_does_not_load_pxr_or_meshio():
    """`import wdem, wdem.io` leaves the optional output dependencies unloaded."""
    code = "import sys, wdem, wdem.io; print(sorted(m for m in ('pxr', 'meshio') if m in sys.modules))"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert out.strip().splitlines()[-1] == "[]"


@requires_usd
def test_usd_run_1000_spheres_100_frames(tmp_path):
    """(a) run(output=UsdWriter) of 1000 spheres for 100 frames: pxr reads back one PointInstancer
    with 100 time samples whose positions equal sim.positions() at those steps (float32), and
    the frame times, scales, ids, prototype indices and speeds of the simulation."""
    sim = box_scene(1000).build()
    k = 4
    recorded = {}

    def record(s):
        recorded[s.steps] = (s.positions().astype(np.float32), np.linalg.norm(s.velocities(), axis=1))

    path = tmp_path / "run.usdc"
    with UsdWriter.from_simulation(path, sim, fps=30) as writer:
        sim.run(99 * k * sim.dt, callbacks=[(k, record)], output=writer, output_every=k)
        assert writer.frames == 100
    assert sorted(recorded) == [k * f for f in range(100)]

    stage = Usd.Stage.Open(str(path))
    pi = instancer(stage)
    assert stage.GetTimeCodesPerSecond() == 30 and stage.GetEndTimeCode() == 99
    pos_attr = pi.GetPositionsAttr()
    assert pos_attr.GetTimeSamples() == [float(f) for f in range(100)]
    t_attr = stage.GetPrimAtPath("/World").GetAttribute("wdem:time")
    radii = sim.radii().astype(np.float32)
    for f in range(100):
        x, speed = recorded[k * f]
        got = np.asarray(pos_attr.Get(f))
        assert got.dtype == np.float32 and np.array_equal(got, x), f"frame {f}"
        assert t_attr.Get(f) == pytest.approx(k * f * sim.dt, rel=1e-12)
        np.testing.assert_allclose(np.asarray(pi.GetPrim().GetAttribute("primvars:speed").Get(f)), speed, rtol=1e-5)
        assert np.array_equal(np.asarray(pi.GetScalesAttr().Get(f))[:, 0], radii)
        assert np.array_equal(np.asarray(pi.GetIdsAttr().Get(f)), np.arange(1000))
        assert np.array_equal(np.asarray(pi.GetProtoIndicesAttr().Get(f)), np.zeros(1000))
    protos = pi.GetPrototypesRel().GetTargets()
    assert [p.name for p in protos] == ["glass"]
    assert stage.GetPrimAtPath(protos[0]).IsA(UsdGeom.Sphere)
    # ids and prototype indices do not change: written once (in the one clip), not per frame
    clip = Sdf.Layer.FindOrOpen(str(tmp_path / "run_clips" / "run.00000.usdc"))
    for name in ("ids", "protoIndices"):
        assert clip.ListTimeSamplesForPath(f"/World/particles.{name}") == [0.0], name
    assert len(clip.ListTimeSamplesForPath("/World/particles.scales")) == 100


@requires_usd
def test_usd_changing_count(tmp_path):
    """(b) frames of 10, 50, 30 spheres with ids (then 30 others of another size): at every time
    sample, positions, protoIndices, ids, scales and the primvars have the frame's length and
    values, also in frames where ids and prototype indices are not re-written. Between frames
    (fractional time codes) every array keeps the earlier frame's length and integer arrays
    are held (USD interpolates same-length float arrays linearly there)."""
    rng = np.random.default_rng(2)
    frames = []
    for n, id0, r in ((10, 0, 0.1), (50, 0, 0.1), (30, 20, 0.1), (30, 20, 0.1), (30, 20, 0.1), (30, 500, 0.3)):
        frames.append(dict(pos=rng.random((n, 3)), r=np.full(n, r), ids=np.arange(id0, id0 + n),
                           proto=rng.integers(0, 2, n), vel=rng.normal(size=(n, 3)), bond=rng.random(n)))
    path = tmp_path / "count.usdc"
    with UsdWriter(path, ["a", "b"], chunk_frames=None, chunk_bytes=None) as w:
        for t, fr in enumerate(frames):
            w.write(0.5 * t, fr["pos"], fr["r"], ids=fr["ids"], proto_indices=fr["proto"], velocities=fr["vel"],
                    primvars={"bond": fr["bond"]})
    stage = Usd.Stage.Open(str(path))
    pi = instancer(stage)
    attrs = {name: pi.GetPrim().GetAttribute(name) for name in
             ("positions", "protoIndices", "ids", "scales", "primvars:speed", "primvars:bond")}
    samples = sorted(set().union(*(a.GetTimeSamples() for a in attrs.values())))
    assert pi.GetPositionsAttr().GetTimeSamples() == [0.0, 1.0, 2.0, 3.0, 4.0, 5.0]
    assert samples == [0.0, 1.0, 2.0, 3.0, 4.0, 5.0]
    for t in samples + [0.5, 1.5, 4.5]:
        fr = frames[int(t)]
        n = len(fr["ids"])
        lengths = {name: len(a.Get(t)) for name, a in attrs.items()}
        assert set(lengths.values()) == {n}, f"time {t}: {lengths}"
        assert np.array_equal(np.asarray(attrs["ids"].Get(t)), fr["ids"])
        assert np.array_equal(np.asarray(attrs["protoIndices"].Get(t)), fr["proto"])
        if t == int(t):
            scales = np.repeat(fr["r"][:, None], 3, axis=1).astype(np.float32)
            assert np.array_equal(np.asarray(attrs["scales"].Get(t)), scales)
            assert np.array_equal(np.asarray(attrs["positions"].Get(t)), fr["pos"].astype(np.float32))
            assert np.array_equal(np.asarray(attrs["primvars:bond"].Get(t)), fr["bond"].astype(np.float32))
    assert attrs["ids"].GetTimeSamples() == [0.0, 1.0, 2.0, 5.0]  # written when they change


@requires_usd
def test_usd_chunks_read_back_through_root(tmp_path):
    """(c) 30 frames in chunks of 10: three clip layers of 10 frames each, and the root layer
    alone gives all 30 frames, including a changing count and an animated mesh wall."""
    rng = np.random.default_rng(3)
    counts = [20 + (f % 7) for f in range(30)]
    pos = [rng.random((n, 3)) for n in counts]
    quad = np.array([[0.0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0]])
    path = tmp_path / "chunked.usdc"
    with UsdWriter(path, 1, chunk_frames=10, chunk_bytes=None) as w:
        w.write_mesh("floor", quad, [[0, 1, 2, 3]])  # static
        for f, x in enumerate(pos):
            w.write(0.01 * f, x, 0.02)
            w.write_mesh("lid", quad + [0, 0, 1 - 0.01 * f], [[0, 1, 2, 3]] if f == 0 else None, time=0.01 * f)
    clips = sorted((tmp_path / "chunked_clips").glob("chunked.0*.usdc"))
    assert len(clips) == 3
    for k, clip in enumerate(clips):
        layer = Sdf.Layer.FindOrOpen(str(clip))
        assert sorted(layer.ListTimeSamplesForPath("/World/particles.positions")) == list(range(10 * k, 10 * k + 10))

    stage = Usd.Stage.Open(str(path))
    pi = instancer(stage)
    assert pi.GetPositionsAttr().GetTimeSamples() == [float(f) for f in range(30)]
    lid = UsdGeom.Mesh(stage.GetPrimAtPath("/World/walls/lid"))
    floor = UsdGeom.Mesh(stage.GetPrimAtPath("/World/walls/floor"))
    for f in range(30):
        assert np.array_equal(np.asarray(pi.GetPositionsAttr().Get(f)), pos[f].astype(np.float32))
        assert len(pi.GetIdsAttr().Get(f)) == counts[f] == len(pi.GetScalesAttr().Get(f))
        assert np.asarray(lid.GetPointsAttr().Get(f))[0, 2] == pytest.approx(1 - 0.01 * f)
        assert np.array_equal(np.asarray(floor.GetPointsAttr().Get(f)), quad.astype(np.float32))
        assert stage.GetPrimAtPath("/World").GetAttribute("wdem:time").Get(f) == pytest.approx(0.01 * f)
    assert list(lid.GetFaceVertexCountsAttr().Get()) == [4]
    # a byte budget splits the run too
    with UsdWriter(tmp_path / "bytes.usdc", 1, chunk_frames=None, chunk_bytes=4000) as w:
        for f, x in enumerate(pos):
            w.write(0.01 * f, x, 0.02)
    assert len(list((tmp_path / "bytes_clips").glob("bytes.0*.usdc"))) > 3
    stage = Usd.Stage.Open(str(tmp_path / "bytes.usdc"))
    assert instancer(stage).GetPositionsAttr().GetTimeSamples() == [float(f) for f in range(30)]


@pytest.mark.parametrize("device,half_list", [("cpu", False), ("cpu", True),
                                              pytest.param("cuda:0", False, marks=requires_cuda)],
                         ids=["gather", "half-list+external", "cuda-graph"])
def test_restart_is_bit_for_bit(tmp_path, device, half_list):
    """(d) 300 steps straight equal 150 steps, snapshot, a new simulation from the same scene,
    load, 150 steps: positions, velocities and spins exactly equal (on CUDA with graph replay,
    whose captured graph the load drops). A restart that drops the contact history (the same
    snapshot with it cleared) differs: the history matters here."""
    scene = box_scene(200)
    forces = np.random.default_rng(4).normal(0.0, 1e-4, (200, 3))

    def build():
        sim = scene.build(device=device, half_list=half_list)
        assert sim.rotational and sim.half_list == half_list
        return sim

    a = build()
    if half_list:
        a.set_external_forces(forces)
    a.step(300)
    b = build()
    if half_list:
        b.set_external_forces(forces)
    b.step(150)
    snap = save_snapshot(b, tmp_path / "b")
    assert snap.name == "b.npz"
    c = build()
    c._allocate_lists(64)  # a different capacity: loading re-allocates to the saved one
    load_snapshot(c, snap)
    assert c.steps == 150 and c.capacity == b.capacity and c._graph is None
    assert (c._f_ext is not None) == half_list
    c.step(150)
    for name in ("positions", "velocities", "angular_velocities"):
        assert np.array_equal(getattr(a, name)(), getattr(c, name)()), name
    assert a.status.numpy().tolist() == c.status.numpy().tolist()

    d = build()
    load_snapshot(d, snap)
    d.hist.zero_()
    d.old_hist.zero_()
    d.step(150)
    assert not np.array_equal(a.angular_velocities(), d.angular_velocities())


def test_the_folded_history_matches_the_struct_and_snapshots_move_between_them(tmp_path, monkeypatch):
    """On CUDA the rows store the spring and the rate memory folded into one vector
    (wdem.interactions.mechanics.storage_type); the CPU keeps the struct (xi, wn). Run on the CPU
    both ways (FOLD_ON_CPU), the agitated box's 300 steps agree up to the fold's rounding: the
    positions differ by less than 1% of what dropping the contact history halfway does (measured
    1.5e-4 of it). A snapshot of either form loads into the other, converted with the normals the
    next step reads the history with, and the run goes on within the same bound; the contact
    network of a converted state equals the original's."""
    from wdem.interactions import mechanics

    scene = box_scene(200)
    ref = scene.build()
    assert not ref.history_folded and ref.hist.dtype != ref.types.V  # the CPU's default: the struct
    ref.step(150)
    snap_struct = save_snapshot(ref, tmp_path / "struct.npz")
    dropped = scene.build()
    load_snapshot(dropped, snap_struct)
    dropped.hist.zero_()
    dropped.old_hist.zero_()
    monkeypatch.setattr(mechanics, "FOLD_ON_CPU", True)
    fold = scene.build()
    assert fold.history_folded and fold.hist.dtype == fold.types.V
    fold.step(150)
    snap_fold = save_snapshot(fold, tmp_path / "fold.npz")
    struct_into_fold = scene.build()
    load_snapshot(struct_into_fold, snap_struct)
    monkeypatch.setattr(mechanics, "FOLD_ON_CPU", False)
    fold_into_struct = scene.build()
    load_snapshot(fold_into_struct, snap_fold)
    assert np.count_nonzero(ref.hist.numpy()["wn"]) > 100
    # the contact network reads the folded record as the step does: the same contacts and forces
    # from the same state (to float32 rounding of the fold, 1e-5 of the largest force)
    a, b = ref.contacts(), struct_into_fold.contacts()
    assert np.array_equal(a.i, b.i) and np.array_equal(a.j, b.j)
    np.testing.assert_allclose(b.force, a.force, rtol=0, atol=1e-5 * np.abs(a.force).max())
    for sim in (ref, dropped, fold, struct_into_fold, fold_into_struct):
        sim.step(150)
    x = ref.positions()
    bound = 1e-2 * np.abs(dropped.positions() - x).max()
    for sim in (fold, struct_into_fold, fold_into_struct):
        assert np.abs(sim.positions() - x).max() < bound


def wall_scene() -> wdem.Scene:
    """The 200-sphere box with a static floor mesh and a rising, frictional ramp mesh."""
    scene = box_scene(200)
    quad = np.array([[0.0, 0.0, 0.0], [0.05, 0.0, 0.0], [0.05, 0.05, 0.0], [0.0, 0.05, 0.0]])
    faces = np.array([[0, 1, 2], [0, 2, 3]])
    scene.add_mesh((quad + [0, 0, 0.001], faces), name="floor")
    ramp = quad + np.array([0.0, 0.0, 0.01]) + np.outer(quad[:, 0], [0.0, 0.0, 0.2])
    scene.add_mesh((ramp, faces), coupling=wdem.SurfaceCoupling(fric_s=0.4, fric_d=0.05, damp=0.3),
                   motion=wdem.RigidMotion(velocity=(0.0, 0.0, 0.01)), name="ramp")
    return scene


@requires_usd
def test_restart_and_output_with_mesh_walls(tmp_path):
    """Mesh-wall state (contact history, poses) is in the snapshot: a restart continues bit for
    bit. write_frame writes the simulation's walls: the static floor once, the moving ramp's
    points every frame, equal to sim.wall_vertices; the same in the VTK output."""
    meshio = pytest.importorskip("meshio")
    scene = wall_scene()
    a = scene.build()
    a.step(300)
    b = scene.build()
    usd = UsdWriter.from_simulation(tmp_path / "walls.usdc", b)
    vtk = VtkWriter(tmp_path / "vtk")
    ramp = []

    class Both:
        @staticmethod
        def write_frame(s):
            usd.write_frame(s)
            vtk.write_frame(s)

    b.run(150 * b.dt, callbacks=[(50, lambda s: ramp.append(s.wall_vertices(1)))], output=Both, output_every=50)
    usd.close()
    vtk.close()
    snap = save_snapshot(b, tmp_path / "b.npz")
    c = scene.build()
    load_snapshot(c, snap)
    c.step(150)
    for name in ("positions", "velocities", "angular_velocities"):
        assert np.array_equal(getattr(a, name)(), getattr(c, name)()), name
    assert np.array_equal(a.wall_vertex_forces(1), c.wall_vertex_forces(1))

    stage = Usd.Stage.Open(str(tmp_path / "walls.usdc"))
    floor = UsdGeom.Mesh(stage.GetPrimAtPath("/World/walls/floor"))
    moving = UsdGeom.Mesh(stage.GetPrimAtPath("/World/walls/ramp"))
    assert floor.GetPointsAttr().GetNumTimeSamples() == 0
    assert np.array_equal(np.asarray(floor.GetPointsAttr().Get()), b.wall_vertices(0).astype(np.float32))
    assert moving.GetPointsAttr().GetTimeSamples() == [0.0, 1.0, 2.0, 3.0]
    for f, pts in enumerate(ramp):
        assert np.array_equal(np.asarray(moving.GetPointsAttr().Get(f)), pts.astype(np.float32))
    assert ramp[-1][0, 2] > ramp[0][0, 2]  # it rose
    assert (tmp_path / "vtk" / "floor.vtu").exists() and not (tmp_path / "vtk" / "floor_000000.vtu").exists()
    np.testing.assert_array_equal(meshio.read(tmp_path / "vtk" / "ramp_000003.vtu").points, ramp[-1])
    assert len(ET.parse(tmp_path / "vtk" / "ramp.pvd").getroot().find("Collection")) == 4


def test_snapshot_rejects_other_build(tmp_path):
    """A snapshot only loads into a simulation built the same way (same dt, same scene)."""
    scene = box_scene(200)
    sim = scene.build()
    snap = save_snapshot(sim, tmp_path / "s.npz")
    with pytest.raises(ValueError, match="dt"):
        load_snapshot(scene.build(dt=0.5 * sim.dt), snap)
    with pytest.raises(ValueError, match="props"):
        load_snapshot(box_scene(200, seed=5).build(dt=sim.dt), snap)


def test_vtk_frames_read_back_with_meshio(tmp_path):
    """(e) VtkWriter: each .vtu reads back with meshio with the frame's points, radius, velocity
    and id data; the .pvd index lists the frames with their times."""
    meshio = pytest.importorskip("meshio")
    sim = box_scene(1000).build()
    out = tmp_path / "vtk"
    states = []
    with VtkWriter(out) as w:
        sim.run(20 * sim.dt, callbacks=[(10, lambda s: states.append((s.time, s.positions(), s.velocities())))],
                output=w, output_every=10)
        w.write(1.0, np.zeros((5, 3)), 0.1, ids=[7, 8, 9, 10, 11])  # a frame of another count
        w.write_mesh("lid", [[0, 0, 1], [1, 0, 1], [0, 1, 1]], [[0, 1, 2]], time=1.0)
    assert len(w.files) == 4
    for path, (t, x, v) in zip(w.files, states):
        mesh = meshio.read(path)
        assert mesh.points.shape == (1000, 3)
        np.testing.assert_array_equal(mesh.points, x.astype(np.float64))
        np.testing.assert_array_equal(mesh.point_data["radius"], sim.radii().astype(np.float32))
        np.testing.assert_array_equal(mesh.point_data["velocity"], v)
        np.testing.assert_array_equal(mesh.point_data["id"], np.arange(1000))
    last = meshio.read(w.files[-1])
    assert last.points.shape == (5, 3) and last.point_data["id"].tolist() == [7, 8, 9, 10, 11]
    entries = ET.parse(w.pvd_path).getroot().find("Collection").findall("DataSet")
    assert [e.get("file") for e in entries] == [p.name for p in w.files]
    assert [float(e.get("timestep")) for e in entries] == [s[0] for s in states] + [1.0]
    assert meshio.read(out / "lid_000000.vtu").cells_dict["triangle"].tolist() == [[0, 1, 2]]


@requires_usd
def test_run_callbacks_and_path_output(tmp_path):
    """Simulation.run: bare callbacks every `every` steps, (k, fn) pairs, absolute-step intervals
    over consecutive runs, a callback returning True stops the run, and an output path opens
    (and closes) the writer its suffix names."""
    sim = box_scene(1000).build()
    seen, pairs = [], []
    sim.run(30 * sim.dt, callbacks=[lambda s: seen.append(s.steps), (7, lambda s: pairs.append(s.steps))], every=10)
    assert seen == [0, 10, 20, 30] and pairs == [0, 7, 14, 21, 28]
    sim.run(25 * sim.dt, callbacks=[lambda s: seen.append(s.steps)], every=10,
            output=tmp_path / "more.usda", output_every=5)
    assert seen[4:] == [40, 50] and sim.steps == 55
    stage = Usd.Stage.Open(str(tmp_path / "more.usda"))
    times = stage.GetPrimAtPath("/World").GetAttribute("wdem:time")
    steps = [round(times.Get(f) / sim.dt) for f in times.GetTimeSamples()]
    assert steps == [30, 35, 40, 45, 50, 55]  # the start state, then every 5 steps
    sim.run(100 * sim.dt, callbacks=[(3, lambda s: s.steps >= 61)])
    assert sim.steps == 63
    with pytest.raises(ValueError, match="interval"):
        sim.run(sim.dt, callbacks=[lambda s: None])
    with pytest.raises(TypeError):
        sim.run(sim.dt, callbacks=[(2, 3)])
