"""wdem.Batch: K scenes stepped as one simulation.

Reference: a variant of a batch is the same computation as the scene built alone with the same
build options and time step, so on the CPU (deterministic kernels, no atomics in the order of
any sum) its positions and velocities must equal the single run's bit for bit
(``np.array_equal``, no tolerance). The bad-input tests check that each error is raised before
anything is built, with a message that names the variant.
"""

import math
import sys
from pathlib import Path

import numpy as np
import pytest

import wdem
from wdem import presets

from conftest import requires_cuda

EXAMPLES = Path(__file__).resolve().parents[1] / "examples"
sys.path.insert(0, str(EXAMPLES))


def _box_scene(contact, material, n_side=4, seed=0, with_mesh=False):
    """A small jittered lattice dropped onto a floor (and, optionally, into a mesh trough)."""
    rng = np.random.default_rng(seed)
    g = np.arange(n_side) * 2.2e-3
    pos = np.array([[x, y, 1.5e-3 + z] for x in g for y in g for z in g]) + rng.uniform(-1e-4, 1e-4, (n_side**3, 3))
    scene = wdem.Scene(gravity=(0.0, 0.0, -9.81), contact=contact)
    scene.add_spheres(pos, 1e-3, material=material)
    scene.add_plane(point=(0.0, 0.0, 0.0), normal=(0.0, 0.0, 1.0))
    if with_mesh:
        verts = np.array([[-5e-3, -5e-3, 0.0], [12e-3, -5e-3, 0.0], [12e-3, -5e-3, 12e-3], [-5e-3, -5e-3, 12e-3]])
        scene.add_mesh((verts, np.array([[0, 1, 2], [0, 2, 3]])), name="side")
    return scene


MAT_A = wdem.Material(density=2500.0, youngs_modulus=5e6, poisson_ratio=0.3)
MAT_B = wdem.Material(density=1200.0, youngs_modulus=2e6, poisson_ratio=0.25)


def test_two_different_variants_bitwise_equal_to_single_runs():
    # two variants with different contact laws (friction with EPSD rolling vs central forces),
    # materials and walls: each equals its single run at the batch's common dt, bit for bit
    a = _box_scene(wdem.ContactModel(ndamp=0.5, tdamp=0.3, fric=0.5, fricr=0.05, rolling="epsd"), MAT_A,
                   with_mesh=True)
    b = _box_scene(wdem.ContactModel(ndamp=0.2), MAT_B, n_side=3, seed=1)
    batch = wdem.Batch([a, b], names=["rough", "smooth"]).build(device="cpu")
    assert len(batch) == 2 and batch.names == ["rough", "smooth"]
    assert batch.dt == min(wdem.simulation.core.default_time_step(s) for s in (a, b))
    singles = [s.build(device="cpu", dt=batch.dt) for s in (a, b)]
    cap0 = batch.sim(0).capacity
    batch.run(0.02)
    batch.step(7)
    for k, single in enumerate(singles):
        single.run(0.02)
        single.step(7)
        assert batch.sim(k).steps == single.steps > 0
        assert np.array_equal(batch.positions(k), single.positions())
        assert np.array_equal(batch.velocities(k), single.velocities())
        assert batch.count(k) == single.count
    assert np.array_equal(batch.wall_load(0, 0).force, singles[0].wall_load(0).force)
    # the falling lattice compacts: variant 0's pair list overflowed and grew (its steps since
    # the last status read were redone inside the batch's lockstep loop, as in a single run)
    assert batch.sim(0).capacity > cap0
    # the spheres did move (the comparison is not of two untouched initial states)
    assert not np.array_equal(batch.positions(0), a.sphere_arrays()["position"])


def test_equal_variants_share_compiled_kernels():
    # the kernel factories are cached on their configuration: variants with the same
    # specialisation (here two frictions of one law family) reuse the same Warp kernels
    scenes = [_box_scene(wdem.ContactModel(ndamp=0.3, tdamp=0.3, fric=f), MAT_A, n_side=2) for f in (0.2, 0.6)]
    batch = wdem.Batch(scenes).build(device="cpu")
    s0, s1 = batch.simulations
    assert s0.step_kernel is s1.step_kernel
    assert s0._nk is s1._nk


def test_funnel_presets_batch_bitwise_equal_to_five_single_runs():
    # the funnel study's five presets (examples/funnel_study.py, tiny fill) as one batch with each
    # preset's own step (dt="own", as the example) equal the five single runs bit for bit
    import funnel_study

    made = [funnel_study.make_scene(name, 1) for name in presets.PRESETS]
    batch = wdem.Batch(made, names=list(presets.PRESETS)).build(device="cpu", dt="own")
    assert batch.dt is None and len(set(batch.dts)) > 1  # the presets' steps differ
    batch.run(10.0)
    for k, (scene, options) in enumerate(made):
        single = scene.build(device="cpu", **options)
        single.run(10.0)
        assert single.dt == batch.dts[k]
        assert np.array_equal(batch.positions(k), single.positions()), presets.PRESETS[k]
        assert np.array_equal(batch.velocities(k), single.velocities()), presets.PRESETS[k]
    with pytest.raises(ValueError, match="own time steps"):
        batch.step(1)


def test_common_dt_is_the_smallest_automatic_step():
    # dt=None: every variant steps with the smallest automatic step (each within its own limit)
    soft = _box_scene(wdem.ContactModel(ndamp=0.3), MAT_B, n_side=2)
    stiff = _box_scene(wdem.ContactModel(ndamp=0.3), MAT_A, n_side=2)
    own = [s.build(device="cpu").dt for s in (soft, stiff)]
    assert [wdem.simulation.core.default_time_step(s) for s in (soft, stiff)] == own
    batch = wdem.Batch([soft, stiff]).build(device="cpu")
    assert batch.dts == [min(own)] * 2
    fixed = wdem.Batch([soft, stiff]).build(device="cpu", dt=0.5 * min(own))
    assert fixed.dt == 0.5 * min(own)


def test_bad_input():
    scene = _box_scene(wdem.ContactModel(ndamp=0.3), MAT_A, n_side=2)
    with pytest.raises(ValueError, match="empty"):
        wdem.Batch([])
    with pytest.raises(TypeError, match="variant 1"):
        wdem.Batch([scene, "not a scene"])
    with pytest.raises(TypeError, match="sequence of scenes"):
        wdem.Batch(scene)
    with pytest.raises(TypeError, match="unknown Scene.build options"):
        wdem.Batch([(scene, {"dtt": 1e-4})])
    # all variants live on one device
    with pytest.raises(ValueError, match="variant 1 .*device"):
        wdem.Batch([scene, (scene, {"device": "cuda:0"})]).build(device="cpu")
    with pytest.raises(ValueError, match="dt"):
        wdem.Batch([scene]).build(device="cpu", dt="smallest")
    with pytest.raises(ValueError, match="own dt"):
        wdem.Batch([(scene, {"dt": 1e-5})]).build(device="cpu", dt=2e-5)


def test_too_large_variant_is_refused_before_allocation(monkeypatch):
    # the estimate (sphere slots x bytes per slot) against the free memory, before any build:
    # with 1 MiB "free", a 1000-sphere variant (about 0.4 MiB) fits alone but three do not
    import wdem.batch as wb

    monkeypatch.setattr(wb, "_free_bytes", lambda dev: 2**20)
    built = []
    monkeypatch.setattr(wdem.Scene, "build", lambda self, **kw: built.append(self))
    small = _box_scene(wdem.ContactModel(ndamp=0.3), MAT_A, n_side=2)
    big = _box_scene(wdem.ContactModel(ndamp=0.3), MAT_A, n_side=10)
    with pytest.raises(ValueError, match=r"variant 1 \(big\) is too large .*2744 sphere slots"):
        wdem.Batch([small, _box_scene(wdem.ContactModel(ndamp=0.3), MAT_A, n_side=14)],
                   names=["small", "big"]).build(device="cpu")
    with pytest.raises(ValueError, match="variants 0 to 2 need"):
        wdem.Batch([big, big, big]).build(device="cpu")
    assert built == []  # nothing was built
    est = wdem.Batch([big]).estimate_bytes("cpu")[0]
    assert est == 1000 * wb.BYTES_PER_SPHERE["cpu"]


@requires_cuda
def test_cuda_batch_on_streams_matches_single_runs():
    # on CUDA each variant replays its own step graph on its own stream, concurrently: every
    # variant agrees with its single run on the same device. Tolerance 1e-3 radii: the sphere
    # gather sums in a fixed order, but mesh walls add their forces with atomics (float rounding
    # in a varying order, grown over 0.02 s of a settling bed); a race between streams would be
    # off by whole overlaps
    scenes = [_box_scene(wdem.ContactModel(ndamp=0.3, tdamp=0.3, fric=f, fricr=0.02, rolling="epsd"), MAT_A,
                         n_side=5, seed=k, with_mesh=bool(k % 2)) for k, f in enumerate((0.2, 0.4, 0.6))]
    batch = wdem.Batch(scenes).build(device="cuda:0")
    assert batch._streams is not None
    batch.run(0.02)
    for k, scene in enumerate(scenes):
        single = scene.build(device="cuda:0", dt=batch.dt)
        single.run(0.02)
        assert single.graph_launches > 0 and batch.sim(k).graph_launches > 0
        assert np.allclose(batch.positions(k), single.positions(), rtol=0.0, atol=1e-6), k


def test_a_variant_that_re_sorts_its_spheres_matches_its_single_run():
    # Scene.build(sort_every=...) in a batch: the lockstep loop re-sorts when due, as
    # Simulation.step does, so the variant equals its single run bitwise (CPU)
    a = _box_scene(wdem.ContactModel(ndamp=0.5, tdamp=0.3, fric=0.5), MAT_A)
    batch = wdem.Batch([(a, {"sort_every": 40})]).build(device="cpu")
    single = a.build(device="cpu", dt=batch.dt, sort_every=40)
    batch.step(130)
    single.step(130)
    assert batch.sim(0).sorts == single.sorts == 3
    assert np.array_equal(batch.positions(0), single.positions())
    assert np.array_equal(batch.velocities(0), single.velocities())
