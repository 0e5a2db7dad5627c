"""Checkpoints and resuming: a run killed with SIGKILL and resumed from its checkpoints ends
bitwise equal to the uninterrupted run on the CPU (the step is deterministic there, and a
checkpoint holds every device array that determines the next steps); a kill inside a
checkpoint write never leaves a half-written checkpoint under its final name.
"""

import os
import signal
import subprocess
import sys
import textwrap
import time

import numpy as np
import pytest

import wdem
from wdem.io.checkpoint import checkpoints

SCENE = textwrap.dedent('''
    import numpy as np
    import wdem

    def scene():
        # 300 frictional spheres raining onto a plane: contacts, history and list rebuilds
        rng = np.random.default_rng(3)
        g = np.stack(np.meshgrid(np.arange(10), np.arange(10), np.arange(3), indexing="ij"), -1).reshape(-1, 3)
        x = (g * 0.0023 + [0.0, 0.0, 0.002]) + rng.uniform(-1e-4, 1e-4, g.shape)
        s = wdem.Scene(gravity=(0.0, 0.0, -9.81),
                       contact=wdem.ContactModel(ndamp=0.5, tdamp=0.3, fric=0.4, fricr=0.02, normk=0.01))
        s.add_spheres(x, np.full(len(x), 0.001), material=wdem.Material(2500.0, 5e6, 0.3))
        s.add_plane(point=(0, 0, 0), normal=(0, 0, 1))
        return s
''')
STEPS = 3000


def _write_module(tmp_path):
    (tmp_path / "ckpt_scene.py").write_text(SCENE)
    sys.path.insert(0, str(tmp_path))
    import importlib

    import ckpt_scene

    importlib.reload(ckpt_scene)
    return ckpt_scene


def _child(tmp_path, body: str) -> subprocess.Popen:
    code = textwrap.dedent(f'''
        import sys
        sys.path.insert(0, {str(tmp_path)!r})
        import ckpt_scene, wdem
        sim = ckpt_scene.scene().build(device="cpu", dt=2e-5)
    ''') + textwrap.dedent(body)
    return subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE, stderr=subprocess.PIPE)


def _reference(mod):
    sim = mod.scene().build(device="cpu", dt=2e-5)
    sim.step(STEPS)
    return sim.positions(), sim.velocities(), sim.angular_velocities()


def _finish(directory):
    sim = wdem.resume(directory)
    assert 0 < sim.steps < STEPS
    sim.step(STEPS - sim.steps)
    return sim


def test_killed_run_resumes_bitwise(tmp_path):
    mod = _write_module(tmp_path)
    d = tmp_path / "ck"
    proc = _child(tmp_path, f'''
        sim.run({STEPS} * 2e-5, checkpoint_every=200 * 2e-5, checkpoint_dir={str(d)!r}, checkpoint_keep=2)
    ''')
    t0 = time.time()
    while len(checkpoints(d)) < 2 and time.time() - t0 < 300 and proc.poll() is None:
        time.sleep(0.05)
    proc.send_signal(signal.SIGKILL)  # mid-run, between or during chunks
    proc.wait()
    assert proc.returncode == -signal.SIGKILL, proc.stderr.read().decode()[-2000:]
    assert 1 <= len(checkpoints(d)) <= 2  # rotation keeps the newest two
    sim = _finish(d)
    x, v, w = _reference(mod)
    assert np.array_equal(sim.positions(), x)
    assert np.array_equal(sim.velocities(), v)
    assert np.array_equal(sim.angular_velocities(), w)


def test_kill_inside_a_checkpoint_write_leaves_no_partial_checkpoint(tmp_path):
    mod = _write_module(tmp_path)
    d = tmp_path / "ck"
    # the third checkpoint write dies half-way through writing its file (SIGKILL from inside
    # numpy's writer, after half the arrays)
    proc = _child(tmp_path, f'''
        import os, signal
        import numpy as np
        import wdem.io.snapshot as snap
        calls = []
        real = np.savez
        def dying_savez(path, **entries):
            calls.append(path)
            if len(calls) == 3:
                keys = list(entries)
                real(path, **{{k: entries[k] for k in keys[: len(keys) // 2]}})  # a partial file...
                os.kill(os.getpid(), signal.SIGKILL)  # ...and the process dies inside the write
            return real(path, **entries)
        snap.np.savez = dying_savez
        sim.run({STEPS} * 2e-5, checkpoint_every=200 * 2e-5, checkpoint_dir={str(d)!r}, checkpoint_keep=5)
    ''')
    proc.wait(timeout=600)
    assert proc.returncode == -signal.SIGKILL, proc.stderr.read().decode()[-2000:]
    done = checkpoints(d)
    assert [p.name for p in done] == ["ckpt_000000000200.npz", "ckpt_000000000400.npz"]
    assert list(d.glob("*.tmp.npz"))  # the half-written file kept its temporary name
    for p in done:  # every checkpoint under a final name is complete
        with np.load(p) as z:
            assert "array__state0" in z.files and "meta__steps" in z.files
    sim = _finish(d)
    x, v, w = _reference(mod)
    assert np.array_equal(sim.positions(), x) and np.array_equal(sim.velocities(), v)


def test_checkpoint_arguments_are_checked(tmp_path):
    s = wdem.Scene()
    s.add_spheres([[0.0, 0.0, 0.1]], [0.01], material=wdem.Material(2500.0, 1e7, 0.3))
    sim = s.build()
    with pytest.raises(ValueError, match="both"):
        sim.run(1e-3, checkpoint_every=1e-4)
    with pytest.raises(ValueError, match="time > 0"):
        sim.run(1e-3, checkpoint_every=-1.0, checkpoint_dir=tmp_path)
    with pytest.raises(FileNotFoundError, match="no complete checkpoint"):
        wdem.resume(tmp_path / "nothing")
