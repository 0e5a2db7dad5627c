"""Parameter studies (wdem.study): local runs and runs over a Dask cluster.

The references:

- a study's result is the list of its variants' results in the study's order, each equal to
  ``fn(**params)`` evaluated alone: Warp's CPU kernels are deterministic, so a variant run in a
  Dask worker process gives bitwise the result of the same variant run in this process;
- a variant whose worker process dies mid-study is run again from its parameters on a live
  worker (Dask's scheduler reschedules the tasks of a lost worker), so the study still returns
  every result, equal to the uninterrupted local run;
- a variant that raises is reported with its index; with ``retries`` a variant that raises once
  succeeds on its second attempt.

The scene: 27 spheres (r = 5 mm) dropped from a jittered 3 x 3 x 3 lattice onto a floor in a
small box, 200 steps (0.02 s) on the CPU: a few seconds for the six variants. The cluster
(``LocalCluster(n_workers=2, threads_per_worker=1, processes=True)``) is started once for the
module; every wait on it has a timeout so that a broken cluster fails the tests, not hangs them.
"""

import os
import signal
import sys
import time
from pathlib import Path

import numpy as np
import pytest

import wdem
from wdem import study

try:
    import distributed
except ImportError:  # the wdem[study] extra is missing: the local runs are still tested
    distributed = None

WAIT = 240.0  # the longest wait for one study on the cluster [s] (worker start-up, kernel loads)


def settle(fric: float, seed: int, steps: int = 200) -> dict:
    """27 spheres dropped into a box with friction ``fric`` and lattice jitter ``seed``; their state
    after ``steps`` steps of 1e-4 s."""
    r = 0.005
    g = (np.arange(3) + 0.5) * 2.4 * r
    x = np.stack(np.meshgrid(g, g, g + r, indexing="ij"), -1).reshape(-1, 3)
    x += np.random.default_rng(seed).uniform(-0.1, 0.1, x.shape) * r
    mat = wdem.Material(density=2500.0, youngs_modulus=5e6, poisson_ratio=0.3)
    scene = wdem.Scene(gravity=(0.0, 0.0, -9.81), contact=wdem.ContactModel(ndamp=0.3, fric=fric, normk=-3000.0))
    scene.add_spheres(x, r, material=mat)
    side = 3 * 2.4 * r
    scene.add_plane((0, 0, 0), (0, 0, 1))
    for p, n in (((0, 0, 0), (1, 0, 0)), ((side, 0, 0), (-1, 0, 0)), ((0, 0, 0), (0, 1, 0)), ((0, side, 0), (0, -1, 0))):
        scene.add_plane(p, n)
    sim = scene.build(device="cpu", dt=1e-4)
    sim.step(steps)
    v = sim.velocities()
    return {"positions": sim.positions(), "velocities": v, "kinetic": float(0.5 * np.sum(sim.masses() * (v * v).sum(1))),
            "time": sim.time}


def die_once(flag: str, fric: float, seed: int) -> dict:
    """:func:`settle`, but the first attempt kills its own worker process (SIGKILL, as a crash or
    the kernel's out-of-memory killer would) after writing its pid to ``flag``."""
    if not os.path.exists(flag):
        with open(flag, "w") as fh:
            fh.write(str(os.getpid()))
        os.kill(os.getpid(), signal.SIGKILL)
        time.sleep(60)  # not reached
    out = settle(fric, seed)
    out["pid"] = os.getpid()
    return out


def fail_once(flag: str, value: float) -> dict:
    """Raise on the first attempt (marked by the file ``flag``), return ``value`` after."""
    if not os.path.exists(flag):
        open(flag, "w").close()
        raise RuntimeError("a transient failure")
    return {"value": value}


def bad(value: float) -> dict:
    raise ValueError(f"no result for {value}")


def nap(seconds: float) -> dict:
    time.sleep(seconds)
    return {"slept": seconds}


def _variants(fn=settle, **fixed):
    return study.grid(fn, fixed=fixed, fric=[0.2, 0.6], seed=[0, 1, 2])


def _same(a: dict, b: dict) -> bool:
    keys = set(a) - {"pid"}
    return keys == set(b) - {"pid"} and all(np.array_equal(np.asarray(a[k]), np.asarray(b[k])) for k in keys)


@pytest.fixture(scope="module")
def local():
    """The study run in this process (also fills Warp's kernel cache for the workers)."""
    return study.run(_variants())


@pytest.fixture(scope="module")
def client(local):
    if distributed is None:
        pytest.skip("needs dask.distributed (pip install 'wdem[study]')")
    # the workers unpickle this module's functions by value: they need not import the tests
    import cloudpickle

    cloudpickle.register_pickle_by_value(sys.modules[__name__])
    cluster = distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None,
                                       timeout=WAIT)
    cl = distributed.Client(cluster, timeout=WAIT)
    cl.wait_for_workers(2, timeout=WAIT)
    yield cl
    cl.close(timeout=60)
    cluster.close(timeout=60)
    cloudpickle.unregister_pickle_by_value(sys.modules[__name__])


def test_local_run_is_in_order_and_equals_each_variant_alone(local):
    vs = _variants()
    assert len(local) == 6 and local.ok and local.where == "local"
    assert local.params == [v.params for v in vs]
    # variant 4 evaluated alone gives the same state, bitwise
    assert _same(local[4], settle(**vs[4].params))
    # the variants differ (friction and jitter matter), so the order is checked, not assumed
    assert not np.array_equal(local[0]["positions"], local[1]["positions"])
    assert local.column("time") == [pytest.approx(0.02)] * 6


def test_dask_study_equals_local_run(client, local):
    res = study.run(_variants(), client=client, timeout=WAIT)
    assert res.ok and len(res) == 6 and res.names == local.names
    assert all(_same(a, b) for a, b in zip(res, local))
    assert res.where.startswith("tcp://")


def test_study_survives_a_killed_worker(client, local, tmp_path):
    flag = str(tmp_path / "killed")
    vs = _variants(die_once, flag=flag)
    res = study.run(vs, client=client, timeout=WAIT, retries=0)
    # a worker died (its pid is in the flag), yet every variant came back, in order, each the
    # same state as the local run; the variants the dead worker ran were redone on live workers
    assert os.path.exists(flag)
    killed = int(open(flag).read())
    assert res.ok and len(res) == 6
    assert all(_same(a, b) for a, b in zip(res, local))
    assert killed not in res.column("pid")
    client.wait_for_workers(2, timeout=WAIT)  # the nanny restarted it


def test_failures_are_reported_with_their_index(client, tmp_path):
    vs = [study.Variant(nap, {"seconds": 0.0}), study.Variant(bad, {"value": 1.5}, name="broken"),
          study.Variant(nap, {"seconds": 0.01})]
    for cl in (None, client):
        with pytest.raises(study.StudyError, match=r"variant 1 \(broken\) failed: ValueError: no result for 1.5") as e:
            study.run(vs, client=cl, retries=0, timeout=WAIT if cl else None)
        assert [f.index for f in e.value.failures] == [1]
        assert e.value.result[0] == {"slept": 0.0} and e.value.result[2] == {"slept": 0.01}
        got = study.run(vs, client=cl, retries=0, errors="collect", timeout=WAIT if cl else None)
        assert isinstance(got[1], study.VariantFailure) and got[1].error == "ValueError" and not got.ok
        assert "bad" in got[1].traceback
    # a variant that raises once succeeds on Dask's retry
    res = study.run([study.Variant(fail_once, {"flag": str(tmp_path / "once"), "value": 2.0})], client=client,
                    retries=1, timeout=WAIT)
    assert res[0] == {"value": 2.0}


def test_bad_input_gets_clear_errors(client):
    ok = [study.Variant(nap, {"seconds": 0.0})]
    with pytest.raises(ValueError, match="no variants"):
        study.run([])
    with pytest.raises(TypeError, match="variant 1 is a int"):
        study.run([ok[0], 3])
    with pytest.raises(TypeError, match="not a single Variant"):
        study.run(ok[0])
    with pytest.raises(TypeError, match="client must be a dask.distributed.Client"):
        study.run(ok, client="tcp://127.0.0.1:8786")
    with pytest.raises(ValueError, match="retries"):
        study.run(ok, client=client, retries=-1)
    with pytest.raises(ValueError, match="errors"):
        study.run(ok, errors="ignore")
    with pytest.raises(ValueError, match="resources"):
        study.run(ok, resources={"GPU": 1})
    with pytest.raises(ValueError, match="both swept and fixed"):
        study.grid(nap, fixed={"seconds": 1.0}, seconds=[0.0])
    with pytest.raises(TypeError, match="callable"):
        study.Variant(3)
    import threading

    lock = threading.Lock()
    with pytest.raises(TypeError, match="variant 0 .* cannot be sent to the Dask workers"):
        study.run([study.Variant(nap, {"seconds": lock})], client=client)
    # a study that outlasts its timeout is cancelled with a clear error, not left hanging
    with pytest.raises(TimeoutError, match="did not finish within 0.5 s"):
        study.run([study.Variant(nap, {"seconds": 3.0})], client=client, timeout=0.5)
    closed = distributed.Client(client.scheduler.address, timeout=WAIT)
    closed.close()
    with pytest.raises(ValueError, match="closed"):
        study.run(ok, client=closed)


def test_parameter_study_example(tmp_path):
    # examples/parameter_study.py as a user runs it, two NDAMP variants locally: the plot, the
    # stage and the numbers are written; a sphere dropped onto a fixed one rebounds below its drop
    # height (0 < e < 1), and more damping gives a smaller restitution (the dashpot dissipates more)
    import json
    import subprocess

    example = Path(__file__).resolve().parents[1] / "examples" / "parameter_study.py"
    subprocess.run([sys.executable, str(example), "--device", "cpu", "--out", str(tmp_path), "--duration", "0.7",
                    "--ndamp", "0.3", "0.7"], check=True, capture_output=True, timeout=WAIT)
    rec = json.loads((tmp_path / "parameter_study.json").read_text())
    assert (tmp_path / "parameter_study.png").stat().st_size > 10_000
    assert (tmp_path / "parameter_study.usdc").stat().st_size > 0
    e = rec["restitution"]
    assert rec["ndamp"] == [0.3, 0.7] and rec["where"] == "local"
    assert 0.0 < e[1] < e[0] < 1.0
