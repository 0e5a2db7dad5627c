"""The CPU step on several threads (``Scene.build(threads=...)``, wdem.simulation.threads).

Reference: the serial half list. The threaded step computes each sphere's total force with the
same floating-point additions in the same order (wall and bond forces, the reactions of the
lower-index rows in ascending order, the sphere's own row), so every result must be bitwise
equal for 1, 2, 3 and 4 threads: ``np.array_equal`` on positions, velocities, spins and the
contact history, no tolerance. The scenes cover what the threaded step treats differently:
planes, rolling resistance and list rebuilds; mesh walls (their contact kernel in shares beside
the pair pass, the wall reactions streamed and added up in the near list's order);
liquid bridges; bonds; a particle source (a pool of slots); snapshots, a pair list that
overflows, a sphere whose state turns non-finite.
"""

from __future__ import annotations

import gc
import math
import os
import threading

import numpy as np
import pytest
import warp as wp

import wdem
from helpers import add_closed_box
from wdem.simulation.threads import MIN_SPHERES_PER_THREAD, resolve_threads, split_ranges

MAT = wdem.Material(density=2500.0, youngs_modulus=5e6, poisson_ratio=0.3)


def shaken_box(n_side=10, seed=0, contact=None, **build):
    """A dense box of 3-5 mm spheres with random velocities under gravity, six planes."""
    rng = np.random.default_rng(seed)
    pitch = 0.0105
    g = (np.arange(n_side) + 0.5) * pitch
    x = np.stack(np.meshgrid(g, g, g, indexing="ij"), -1).reshape(-1, 3)
    r = rng.uniform(0.003, 0.005, len(x))
    v = rng.normal(0, 0.5, x.shape)
    contact = contact or wdem.ContactModel(ndamp=0.2, tdamp=0.2, fric=0.4, fricr=0.01, normk=0.1)
    scene = wdem.Scene(contact=contact)
    scene.add_spheres(x, r, material=MAT, velocities=v)
    add_closed_box(scene, n_side * pitch)
    build.setdefault("half_list", True)
    return scene.build(**build)


def state_of(sim):
    out = [sim.positions(), sim.velocities()]
    if sim.rotational:
        out.append(sim.angular_velocities())
    if sim._history:
        owner, pos = sim._row_entries()  # every row's entries in row order (capacity-independent)
        out += [owner, sim.nbr.numpy()[pos], sim.hist.numpy()[pos].view(np.uint8)]
    return out


def assert_bitwise(a, b):
    assert len(a) == len(b)
    for p, q in zip(a, b):
        assert np.array_equal(p, q)


def test_threads_give_bitwise_the_serial_result_with_planes_rolling_and_rebuilds():
    runs = {}
    for threads in (1, 2, 3, 4):
        sim = shaken_box(threads=threads, checks="off")
        assert sim.threads == threads
        sim.step(400)
        assert sim.stats().list_builds > 3  # the shaken box rebuilds its lists several times
        runs[threads] = state_of(sim)
    for threads in (2, 3, 4):
        assert_bitwise(runs[1], runs[threads])


def test_list_builds_on_the_threads_match(monkeypatch):
    # from THREADED_BUILD_MIN spheres the list build's per-sphere kernels run over the threads
    import wdem.simulation.threads as th

    monkeypatch.setattr(th, "THREADED_BUILD_MIN", 0)
    ref = shaken_box(threads=1)
    ref.step(300)
    for threads in (2, 3):
        sim = shaken_box(threads=threads)
        sim.step(300)
        # recorded with its per-sphere kernels as phases on the threads
        assert any(kind == "phase" for kind, _ in sim._thread_plan().rebuild[0])
        assert sim.stats().list_builds > 3
        assert_bitwise(state_of(ref), state_of(sim))
    monkeypatch.setattr(th, "THREADED_BUILD_MIN", 10 ** 9)  # below it: one serial segment
    sim = shaken_box(threads=2)
    sim.step(300)
    assert [kind for kind, _ in sim._thread_plan().rebuild[0]] == ["serial"]
    assert_bitwise(state_of(ref), state_of(sim))


def test_threads_match_with_direct_launches():
    # use_graph=False (profiling): every launch from Python, the passes too
    ref = shaken_box(n_side=8, threads=1)
    ref.step(200)
    sim = shaken_box(n_side=8, threads=2, use_graph=False)
    sim.step(200)
    assert_bitwise(state_of(ref), state_of(sim))


def test_threads_match_with_a_rotating_mesh_drum_and_hertz_mindlin():
    import trimesh

    drum = trimesh.creation.cylinder(radius=0.1, height=0.06, sections=24)
    drum.apply_transform(trimesh.transformations.rotation_matrix(math.pi / 2, [1, 0, 0]))
    g = np.linspace(-0.05, 0.05, 9)
    pos = np.array([[x, y, z] for x in g for y in (-0.015, 0.0, 0.015) for z in g - 0.02])
    pos = pos[np.linalg.norm(pos[:, [0, 2]], axis=1) < 0.085]

    def run(threads):
        scene = wdem.Scene(gravity=(0, 0, -9.81), contact=wdem.HertzMindlin(restitution=0.5, fric=0.4, fricr=0.02))
        scene.add_spheres(pos, 0.006, material=MAT)
        scene.add_mesh(drum, coupling=wdem.SurfaceCoupling(fric_s=0.5, fric_d=0.05, damp=0.3),
                       motion=wdem.RigidMotion(angular_velocity=2.0, axis=(0, 1, 0), center=(0, 0, 0)))
        sim = scene.build(half_list=True, threads=threads, record_wall_forces=True)
        sim.step(600)
        if threads > 1:  # the drum's contact kernel runs in shares on the threads (wdem.feature)
            assert sim._thread_plan().split is sim.walls
        load = sim.wall_load(0)
        return state_of(sim) + [sim.walls.vertex_forces(0), load.force, load.torque]

    ref = run(1)
    assert np.linalg.norm(ref[-2]) > 0.0  # the drum carries the spheres' weight
    assert_bitwise(ref, run(2))
    assert_bitwise(ref, run(4))


def bonded_block_scene(n_side: int):
    """A block of n_side^3 unit spheres on a 2-unit lattice 1.5 above z = 0, under gravity 50."""
    g = np.arange(n_side) * 2.0
    x = np.stack(np.meshgrid(g, g, g, indexing="ij"), -1).reshape(-1, 3) + np.array([0.0, 0.0, 1.5])
    mat = wdem.Material(density=1.0, youngs_modulus=1.0e3, poisson_ratio=0.25)
    scene = wdem.Scene(gravity=(0.0, 0.0, -50.0), contact=wdem.ContactModel(fric=0.3, ndamp=0.2, normk=200.0))
    return scene, scene.add_spheres(x, 1.0, mat)


def test_walls_stay_on_one_thread_when_bonds_add_forces_after_them():
    # the walls' shares run beside the pair pass, after every serial force: with bonds after the
    # walls in the feature list that would change the order of a sphere's additions, so the walls
    # stay serial there (and the results stay bitwise those of one thread)
    floor = (np.array([[-20, -20, 0], [30, -20, 0], [30, 30, 0], [-20, 30, 0]], float),
             np.array([[0, 1, 2], [0, 2, 3]]))

    def run(threads):
        scene, ids = bonded_block_scene(5)
        scene.add_bonds(ids, wdem.ParallelBond(1.0e3, 4.0e2, 2.0, 2.0, 1.0, 0.2, 0.01))
        scene.add_mesh(floor, coupling=wdem.SurfaceCoupling(fric_s=0.3, fric_d=0.3, damp=0.2))
        sim = scene.build(half_list=True, threads=threads, checks="off")
        sim.step(1500)
        if threads > 1:
            assert sim._thread_plan().split is None
        return state_of(sim) + [sim.walls.vertex_forces(0), sim.bonds.bond_forces().force]

    ref = run(1)
    assert np.abs(ref[-2]).max() > 0.0  # the block landed on the floor
    assert_bitwise(ref, run(2))


def test_threads_match_with_liquid_bridges():
    wet = wdem.ContactModel(ndamp=0.3, tdamp=0.3, fric=0.3, normk=0.1, cap=1, gamma=0.072, capvol=0.05, capang=0.2)
    a = shaken_box(n_side=8, contact=wet, threads=1)
    b = shaken_box(n_side=8, contact=wet, threads=2)
    a.step(300)
    b.step(300)
    assert (a.hist.numpy()["wet"] != 0).any()
    assert_bitwise(state_of(a), state_of(b))


def test_threads_match_with_bonds_breaking():
    # a bonded block falling on a floor (bond forces are accumulated before the contact pass)
    def run(threads):
        scene, ids = bonded_block_scene(6)
        scene.add_bonds(ids[:100], wdem.ElasticBond(1.0, 1.0, 1.0e-3, 1.0e-3, 3.0, 0.2))
        scene.add_bonds(ids[100:], wdem.ParallelBond(1.0e3, 4.0e2, 2.0, 2.0, 1.0, 0.2, 0.01))
        scene.add_plane()
        sim = scene.build(half_list=True, threads=threads, checks="off")  # fragments fly off
        sim.step(2500)
        return state_of(sim) + [sim.bonds.broken_mask(), sim.bonds.bond_forces().force]

    ref = run(1)
    assert ref[-2].any()  # some bonds broke on impact
    assert_bitwise(ref, run(3))


def test_threads_match_with_a_particle_source():
    def run(threads):
        scene = wdem.Scene(gravity=(0, 0, -9.81), contact=wdem.ContactModel(ndamp=0.5, tdamp=0.3, fric=0.4))
        scene.add_injection(center=(0, 0, 0.15), size=(0.1, 0.1), mass_rate=2.0, rmin=0.004, rmax=0.005,
                            material=wdem.Material(density=2500.0, youngs_modulus=5e7, poisson_ratio=0.3),
                            velocity=(0, 0, -0.5), t_begin=0.0, t_end=0.2, seed=3)
        scene.add_plane((0, 0, 0), (0, 0, 1))
        sim = scene.build(half_list=True, threads=threads)
        sim.run(0.12)
        return [sim.count, *state_of(sim)]

    ref = run(1)
    assert ref[0] > 100
    assert_bitwise(ref, run(2))


def test_snapshot_moves_between_thread_counts(tmp_path):
    from wdem.io.snapshot import load_snapshot, save_snapshot

    ref = shaken_box(n_side=8, threads=2)
    ref.step(300)
    a = shaken_box(n_side=8, threads=2)
    a.step(150)
    path = save_snapshot(a, tmp_path / "s.npz")
    b = shaken_box(n_side=8, threads=1)
    load_snapshot(b, path)
    b.step(150)
    c = shaken_box(n_side=8, threads=3)
    load_snapshot(c, path)
    c.step(150)
    assert_bitwise(state_of(ref), state_of(b))
    assert_bitwise(state_of(ref), state_of(c))


def test_pair_list_overflow_on_threads_redoes_the_steps():
    from wdem.neighbors import Status

    ref = shaken_box(n_side=8, seed=2, threads=1)
    ref.step(300)
    sim = shaken_box(n_side=8, seed=2, threads=2)
    sim._allocate_lists(16)  # too small: the next rebuild overflows, the lists grow, steps are redone
    st = sim.status.numpy()
    st[Status.REBUILD] = 1
    sim.status.assign(st)
    sim.step(300)
    assert sim.capacity > 16 and sim.steps == 300
    assert_bitwise(state_of(ref), state_of(sim))


def test_a_non_finite_sphere_is_named_alike_on_any_thread_count():
    messages = []
    for threads in (1, 2):
        sim = shaken_box(n_side=8, threads=threads, checks="off")
        sim.step(20)
        st = sim._bufs[sim.steps % 2].numpy()
        st["v"][300] = np.nan
        sim._bufs[sim.steps % 2].assign(st)
        with pytest.raises(FloatingPointError, match="non-finite state") as err:
            sim.step(40)
        messages.append(str(err.value))
    assert messages[0] == messages[1]


def test_threads_none_uses_the_cores_for_large_scenes_only(monkeypatch):
    import wdem.simulation.threads as th

    monkeypatch.setattr(th, "available_cores", lambda: 8)
    assert resolve_threads(None, 3 * MIN_SPHERES_PER_THREAD, True, True) == 3
    assert resolve_threads(None, 100 * MIN_SPHERES_PER_THREAD, True, True) == 8
    assert resolve_threads(None, 1000, True, True) == 1
    assert resolve_threads(None, 10**6, False, False) == 1  # CUDA
    assert resolve_threads(None, 10**6, True, False) == 1  # the CPU's gather schedule
    sim = shaken_box(n_side=6)  # 216 spheres: one thread
    assert sim.threads == 1 and sim._team is None


@pytest.mark.parametrize("bad", [0, -2, 1.5, True, "2"])
def test_threads_rejects_bad_values(bad):
    with pytest.raises(ValueError, match="threads must be an integer >= 1"):
        shaken_box(n_side=4, threads=bad)


def test_threads_need_the_cpu_and_the_half_list():
    with pytest.raises(ValueError, match="needs the half-list schedule"):
        shaken_box(n_side=4, threads=2, half_list=False)
    with pytest.raises(ValueError, match="applies to device='cpu' only"):
        resolve_threads(2, 1000, False, False)


def test_split_ranges_cover_every_sphere_once():
    for n, t in [(10, 3), (7, 7), (1000, 4), (5, 8)]:
        ranges = split_ranges(n, t)
        assert len(ranges) == t
        covered = np.concatenate([np.arange(b, b + c) for b, c in ranges])
        assert np.array_equal(covered, np.arange(n))


_FORKED = {}


def _step_in_child():
    sim = _FORKED["sim"]
    sim.step(100)
    return sim.positions()


@pytest.mark.skipif(not hasattr(os, "fork"), reason="needs os.fork")
def test_a_forked_process_starts_its_own_worker_threads():
    # a child forked after the build (a multiprocessing pool) has none of the parent's worker
    # threads; its first step starts its own, and its result is the parent's, bitwise
    import multiprocessing as mp

    sim = shaken_box(n_side=8, threads=2, checks="off")  # (no logging in the child)
    sim.step(20)
    _FORKED["sim"] = sim
    try:
        with mp.get_context("fork").Pool(1) as pool:
            child = pool.apply_async(_step_in_child).get(timeout=120)  # without its own workers it would hang
    finally:
        _FORKED.clear()
    sim.step(100)
    assert np.array_equal(child, sim.positions())


def test_worker_threads_end_with_their_simulation():
    gc.collect()  # simulations of earlier tests end first
    before = threading.active_count()
    for _ in range(3):
        sim = shaken_box(n_side=4, threads=3)
        sim.step(5)
        assert threading.active_count() >= before + 2
        del sim
        gc.collect()
    assert threading.active_count() == before


def test_the_team_runs_phases_in_order_after_parking_and_restores_the_switch_interval():
    # ThreadTeam: every thread's share of phase p ends before any share of phase p + 1 starts,
    # whether the threads spin or have parked on their locks (idle longer than SPIN_S); an error
    # in a worker reaches the caller; stepping() restores the interpreter's switch interval
    import sys
    import time

    from wdem.simulation.threads import ThreadTeam

    team = ThreadTeam(3)
    log = []

    def share(p, t):
        def run():
            log.append((p, t))
        return run

    saved = sys.getswitchinterval()
    with team.stepping():
        assert sys.getswitchinterval() == pytest.approx(min(saved, ThreadTeam.SWITCH_S))  # (kept in us)
        for rnd in range(3):
            log.clear()
            team.run([[share(p, t) for t in range(3)] for p in range(4)])
            assert [p for p, _ in log] == sorted(p for p, _ in log)  # phase by phase
            assert sorted(log) == [(p, t) for p in range(4) for t in range(3)]
            time.sleep(3 * ThreadTeam.SPIN_S)  # the workers park
    assert sys.getswitchinterval() == pytest.approx(saved)

    def fail():
        raise ValueError("boom")

    with pytest.raises(RuntimeError, match="worker thread failed"):
        team.run([[lambda: None, fail, lambda: None]])
    team.run([[share(9, t) for t in range(3)]])  # the team still works
    team.close()


def test_wdem_cpu_threads_caps_the_default(monkeypatch):
    # threads=None uses at most WDEM_CPU_THREADS cores (one process per core in a study)
    from wdem.simulation.threads import available_cores

    monkeypatch.setenv("WDEM_CPU_THREADS", "1")
    assert available_cores() == 1
    assert resolve_threads(None, 10 ** 6, True, True) == 1
    monkeypatch.setenv("WDEM_CPU_THREADS", "0")
    with pytest.raises(ValueError, match="WDEM_CPU_THREADS must be an integer >= 1"):
        available_cores()
    monkeypatch.delenv("WDEM_CPU_THREADS")
    assert available_cores() >= 1


def _adaptive_team(monkeypatch, window=6, backoff=10):
    from wdem.simulation.threads import ThreadTeam

    monkeypatch.setattr(ThreadTeam, "WINDOW", window)
    monkeypatch.setattr(ThreadTeam, "BACKOFF", backoff)
    return ThreadTeam(2, adaptive=True)


def test_an_adaptive_team_runs_alone_while_its_worker_is_held_up(monkeypatch):
    # A worker that the host does not schedule (simulated: a share that sleeps 3 ms whenever it
    # runs off the caller's thread) makes every phase wait for it; run on the caller alone the
    # phase takes microseconds. After its warm-up window, one window alone and one more on the team,
    # the team gives way; the shares still all run, in phase order; after the back-off it tries the
    # team again, stops that trial early (clearly slower) and runs alone twice as long
    import threading
    import time

    team = _adaptive_team(monkeypatch)
    main = threading.get_ident()
    log = []

    def share(p, t):
        def run():
            if threading.get_ident() != main:
                time.sleep(3e-3)
            log.append((p, t))
        return run

    for _ in range(6 + 6 + 6):  # warm-up, the window alone, a window on the team
        team.run([[share(p, t) for t in range(2)] for p in range(2)], timed=True)
    assert team.solo
    log.clear()
    team.run([[share(p, t) for t in range(2)] for p in range(2)], timed=True)
    assert log == [(0, 0), (0, 1), (1, 0), (1, 1)]  # alone: thread order within each phase
    runs = team.team_runs
    for _ in range(10 + 6):  # the back-off, then the team's trial
        team.run([[share(p, t) for t in range(2)] for p in range(2)], timed=True)
    assert team.solo and 0 < team.team_runs - runs < 6  # the trial stopped early
    assert team._ctl["backoff"] == 20
    team.close()


def test_an_adaptive_team_keeps_its_threads_while_they_pay(monkeypatch):
    # Shares that each take 20 ms of waiting (time.sleep releases the GIL, as a Warp launch does)
    # run side by side on the team (about 20 ms a phase) and one after another alone (about 40 ms):
    # the team stays (it would give way above ThreadTeam.GIVE_WAY = 1.5 times the run alone, 60 ms).
    # Untimed runs (list builds) follow the choice without counting. (Shares of 2 ms and then 5 ms
    # let host noise late in full CI runs, 10 ms or more in half of a window's runs, make the team
    # give way twice; with 20 ms shares that takes 40 ms of noise per run, and the garbage collector,
    # whose passes over a long test session's heap are one such source, is held off meanwhile)
    import gc
    import time

    team = _adaptive_team(monkeypatch)

    def share():
        time.sleep(20e-3)

    gc.disable()
    try:
        for _ in range(6 + 6 + 6):
            team.run([[share, share]], timed=True)
            team.run([[share, share]])  # untimed
    finally:
        gc.enable()
    assert not team.solo and team.solo_runs == 6  # alone only in the window that measured it
    team.close()


def test_threads_none_steps_bitwise_alike_whichever_way_the_team_runs(monkeypatch):
    # threads=None gives an adaptive team, which may run the passes on the caller alone (each
    # phase's shares one after another); the shares write disjoint spheres, so the result is
    # bitwise that of one thread however the runs alternate (a window alone every 10 steps here)
    import wdem.simulation.threads as th

    monkeypatch.setattr(th, "available_cores", lambda: 2)
    monkeypatch.setattr(th.ThreadTeam, "WINDOW", 3)
    monkeypatch.setattr(th.ThreadTeam, "RECHECK", 10)
    monkeypatch.setattr(th.ThreadTeam, "BACKOFF", 4)
    one = shaken_box(n_side=14, threads=1, checks="off")
    auto = shaken_box(n_side=14, threads=None, checks="off")
    named = shaken_box(n_side=14, threads=2, checks="off")
    assert auto.threads == 2 and auto._team.adaptive and not named._team.adaptive
    for sim in (one, auto, named):
        sim.step(300)
    assert one.stats().list_builds > 3
    assert auto._team.solo_runs > 0 and auto._team.team_runs > 0  # both ways were taken
    assert named._team.solo_runs == 0
    assert_bitwise(state_of(one), state_of(auto))
    assert_bitwise(state_of(one), state_of(named))


def test_the_native_barrier_orders_the_phases_of_three_threads_and_gives_up_on_a_missing_one():
    # NativeBarrier: no party passes the e-th wait before all three have made it (each party's
    # count, written before its wait, is seen by the others after it); a wait whose partner never
    # comes returns after its spin limit and check() raises; a party count or limit below 1 is refused
    from wdem.simulation.threads import NativeBarrier

    bar = NativeBarrier(3, "cpu")
    counts = [0, 0, 0]
    seen = []

    def party(k):
        for e in range(1, 101):
            counts[k] = e
            bar.waits[k]()
            seen.append(min(counts) == e)
            bar.waits[k]()  # (nobody writes the next count before every party has looked)

    workers = [threading.Thread(target=party, args=(k,)) for k in (1, 2)]
    for w in workers:
        w.start()
    party(0)
    for w in workers:
        w.join()
    assert len(seen) == 300 and all(seen)
    bar.check()
    for bad in ({"parties": 0}, {"parties": 2.0}, {"parties": 2, "spins": 0}, {"parties": 2, "spins": True}):
        with pytest.raises(ValueError, match="NativeBarrier"):
            NativeBarrier(device="cpu", **bad)
    lone = NativeBarrier(2, "cpu", spins=3000)  # (a few ms of looks)
    lone.waits[0]()  # its partner never comes
    with pytest.raises(RuntimeError, match="did not reach"):
        lone.check()


def test_the_pair_pass_bounds_move_to_balance_the_threads_and_change_no_bit():
    # the pair pass's range bounds are read at each launch and moved by the measured times
    # (PipelineMixin._balance_pair_pass): started lopsided (thread 0 with 10 of 1000 spheres,
    # ten times faster), they move toward the middle within a few windows, and the run is
    # bitwise the serial half list's
    ref = shaken_box(threads=1, checks="off")
    ref.step(400)
    sim = shaken_box(threads=2, checks="off")
    sim.BALANCE_STEPS = 10
    sim._pair_view[1] = 10
    sim.step(400)
    assert sim._pair_view[1] > 100  # far from the lopsided start (the balanced bound is near 500)
    assert_bitwise(state_of(ref), state_of(sim))


def test_batched_steps_match_one_thread_and_a_hand_over_a_step(monkeypatch):
    # Simulation.THREAD_BATCH: the other threads replay recorded batches of steps (one native call
    # each, kept in step with thread 0 by native barriers). A batch ends early at a step with a list
    # build, at the end of a run and when the adaptive team runs alone: the rest of the recorded
    # steps is passed over with the halt word set. Runs of odd lengths end batches midway; the
    # shaken box rebuilds its lists every few dozen steps. Reference: one thread, bit for bit, and
    # the same threads with one hand-over a step (THREAD_BATCH = 1)
    from wdem.simulation.core import Simulation
    from wdem.simulation.pipeline import PipelineMixin

    ends = []
    real = PipelineMixin._run_batch

    def counted(self, step0, nsteps, plan):
        done, build = real(self, step0, nsteps, plan)
        ends.append((done, build, nsteps))
        return done, build

    monkeypatch.setattr(PipelineMixin, "_run_batch", counted)
    monkeypatch.setattr(Simulation, "THREAD_BATCH", 8)
    ref = shaken_box(threads=1, checks="off")
    sims = {t: shaken_box(threads=t, checks="off") for t in (2, 3)}
    each = shaken_box(threads=2, checks="off")
    each.THREAD_BATCH = 1  # (read when the steps are recorded, at the first step)
    for n in (7, 50, 1, 33, 109, 200):
        for sim in (ref, each, *sims.values()):
            sim.step(n)
    assert ref.stats().list_builds > 5
    assert each._thread_plan().batch == [] and all(s._thread_plan().batch for s in sims.values())
    assert any(build for _, build, _ in ends)  # batches ended at a build
    assert all(build or done == min(8, left) for done, build, left in ends)  # (a named team never runs alone)
    assert any(done == left < 8 for done, _, left in ends)  # and at the end of a run
    assert any(done == 8 for done, _, _ in ends)  # full batches
    for sim in (each, *sims.values()):
        assert sim.status.numpy()[1] == 0  # (Status.HALT: restored after each batch)
        assert_bitwise(state_of(ref), state_of(sim))


def test_an_aborted_native_barrier_releases_its_waiting_party():
    # NativeBarrier.abort (a thread that stops a batch midway): a party waiting for one that never comes
    # returns at once, and every later wait too, until reset
    import time

    from wdem.simulation.threads import NativeBarrier

    bar = NativeBarrier(2, "cpu")
    back = []
    waiter = threading.Thread(target=lambda: (bar.waits[1](), back.append(time.perf_counter())))
    waiter.start()
    time.sleep(0.05)
    assert not back and not bar.gave_up()
    t = time.perf_counter()
    bar.abort()
    waiter.join(timeout=5.0)
    assert back and back[0] - t < 1.0 and bar.gave_up()
    bar.waits[0]()  # returns at once: aborted
    with pytest.raises(RuntimeError, match="did not reach"):
        bar.check()
    bar.reset()
    assert not bar.gave_up()


@pytest.mark.skipif(not os.sys.platform.startswith("linux"), reason="the range clock reads Linux's clock_gettime")
def test_the_range_clock_times_a_bracketed_launch():
    # RangeClock (the pair shares' times inside recorded batches): a 20 ms sleep between the two
    # stamps of slot 1 reads as 20 ms (+ the launches' microseconds; a sleep overshoots, never
    # undershoots), slot 0 as nothing; take() clears the totals
    import time

    import warp as wp

    from wdem.simulation.threads import RangeClock

    clock = RangeClock(2, wp.get_device("cpu"))
    clock.launch(1, True)
    time.sleep(0.02)
    clock.launch(1, False)
    t = clock.take()
    assert t[0] == 0.0 and 0.02 <= t[1] < 0.2
    assert clock.take() == [0.0, 0.0]


def test_thread_batch_is_checked_and_kept_as_recorded(monkeypatch):
    # Simulation.THREAD_BATCH: None or an int >= 1 (1: a hand-over a step); anything else is refused when
    # the steps are recorded, naming it. A value changed after the recording does not reach the running
    # batches (the other threads replay what was recorded, and thread 0 passes that many steps): the
    # run stays bitwise the one-thread run. Reference: the serial half list
    from wdem.simulation.core import Simulation

    for bad in (0, 2.5, True):
        sim = shaken_box(n_side=6, threads=2, checks="off")
        monkeypatch.setattr(Simulation, "THREAD_BATCH", bad)
        with pytest.raises(ValueError, match="THREAD_BATCH"):
            sim.step(1)
        monkeypatch.undo()
    monkeypatch.setattr(Simulation, "THREAD_BATCH", None)
    sim = shaken_box(n_side=6, threads=2, checks="off")
    sim.step(1)
    assert sim._thread_plan().batch_steps == 32
    ref = shaken_box(threads=1, checks="off")
    sim = shaken_box(threads=2, checks="off")
    monkeypatch.setattr(Simulation, "THREAD_BATCH", 8)
    sim.step(20)
    assert sim._thread_plan().batch_steps == 8
    monkeypatch.setattr(Simulation, "THREAD_BATCH", 5)  # (not recorded again: same arrays)
    sim.step(180)
    ref.step(200)
    assert_bitwise(state_of(ref), state_of(sim))


def test_cpu_only_kernels_compile_for_cuda():
    """The barrier and clock kernels are for the CPU, but a CUDA graph capture with
    ``force_module_load`` (Warp's default, e.g. ``wp.ScopedCapture``) builds every loaded module for
    the device: their native snippets must compile with NVRTC too (there to a stub). Compiled ahead of
    time for an sm_90 GPU, which needs Warp's NVRTC but no GPU."""
    import tempfile

    from wdem.simulation import threads

    with tempfile.TemporaryDirectory() as d:
        paths = wp.compile_aot_module(threads._barrier_kernel.module, arch=90, use_ptx=False, module_dir=d)
        assert paths and all(os.path.getsize(p) > 0 for p in paths)
