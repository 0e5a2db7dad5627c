"""Sphere orientations for output (``Scene.build(orientations=True)``, wdem.orientation).

Reference: a free sphere spinning at a constant angular velocity w (no contacts, no gravity) is
turned by |w| t about w / |w|: q(t) = (sin(|w| t / 2) w / |w|, cos(|w| t / 2)). The update is
the exact rotation per step, so the only error is float32 rounding accumulated over the steps
(1e-5 after a few thousand steps)."""

import math

import numpy as np

import wdem

MAT = wdem.Material(density=2500.0, youngs_modulus=5e6, poisson_ratio=0.3)


def test_constant_spin_orientation_and_usd(tmp_path):
    w = np.array([0.0, 3.0, 4.0])  # |w| = 5 rad/s
    scene = wdem.Scene(gravity=(0, 0, 0), contact=wdem.ContactModel(fric=0.3))
    scene.add_spheres([[0, 0, 0], [1, 0, 0]], 0.01, material=MAT, angular_velocities=[w, [0, 0, 0]])
    sim = scene.build(device="cpu", dt=1e-3, orientations=True)
    sim.step(2000)
    t = sim.time
    axis = w / np.linalg.norm(w)
    ref = np.concatenate([math.sin(5.0 * t / 2) * axis, [math.cos(5.0 * t / 2)]])
    q = sim.orientations()
    # q and -q are the same rotation
    assert min(np.abs(q[0] - ref).max(), np.abs(q[0] + ref).max()) < 1e-5
    np.testing.assert_allclose(q[1], [0, 0, 0, 1], atol=1e-7)
    assert scene.build(device="cpu", dt=1e-3).orientations() is None
    # the USD writer takes them from the simulation
    pytest_pxr = __import__("importlib").util.find_spec("pxr")
    if pytest_pxr is not None:
        from pxr import Usd, UsdGeom

        from wdem.io import UsdWriter

        path = tmp_path / "spin.usdc"
        with UsdWriter.from_simulation(path, sim, chunk_frames=None, chunk_bytes=None) as writer:
            writer.write_frame(sim)
        stage = Usd.Stage.Open(str(path))
        inst = next(UsdGeom.PointInstancer(p) for p in stage.Traverse() if p.IsA(UsdGeom.PointInstancer))
        got = inst.GetOrientationsAttr().Get(inst.GetOrientationsAttr().GetTimeSamples()[0])
        assert len(got) == 2
        g0 = np.array([*got[0].GetImaginary(), got[0].GetReal()], dtype=np.float64)
        assert min(np.abs(g0 - ref).max(), np.abs(g0 + ref).max()) < 2e-3  # half precision
