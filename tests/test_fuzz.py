"""Property-based tests (Hypothesis) of wdem's input boundary: the scene API, mesh walls and
beams, sources and active regions, bonds, packing meshes and the build options.

The property, for every generated input: wdem either accepts it (and what it stores is finite
and physically meaningful; where a simulation is built, a few steps leave a finite state) or
raises a ``ValueError`` / ``TypeError`` of its own, whose message names the call or the class
that was given the bad value. Anything else fails the test: a Warp error, a numpy, index or
division error, a Python ``TypeError`` from a comparison (its message names no wdem call), a
NaN in the stored description or the state, or a call that does not return within
``TIME_LIMIT`` seconds (a hang, e.g. a source of 10^12 cells).

Inputs mix plausible values (so that accepted cases are common) with hostile ones: NaN, +-inf,
zero, negative zero, 1e+-300, booleans, strings, None, complex numbers, containers of the wrong
shape or dtype. The runs are derandomised (a fixed seed: CI always tries the same cases);
``--runslow`` runs every property with ten times the examples. Most properties exercise the
validation only (no Warp kernels); the few that build a simulation use two compiled
configurations (linear law with friction, with and without a mesh wall), cached on disk after
their first compile.
"""

import contextlib
import functools
import math
import signal
import warnings

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

import wdem

TIME_LIMIT = 60.0  # [s] per generated case: a validation case takes milliseconds, a build ~1 s (once compiled)
CASES = {}  # property name -> cases run in this session (for the budget check at the end)


# ----------------------------------------------------------------------------- harness
@contextlib.contextmanager
def time_limit(seconds: float):
    """Fail (rather than hang) when the body runs longer than ``seconds`` (SIGALRM, main thread)."""

    def on_alarm(signum, frame):
        raise TimeoutError(f"a single case ran for more than {seconds} s (a hang?)")

    old = signal.signal(signal.SIGALRM, on_alarm)
    signal.setitimer(signal.ITIMER_REAL, seconds)
    try:
        yield
    finally:
        signal.setitimer(signal.ITIMER_REAL, 0.0)
        signal.signal(signal.SIGALRM, old)


def accepts(fn, *names):
    """Call ``fn()``: return its result, or None when it raised wdem's ValueError/TypeError
    whose message names one of ``names``; any other outcome fails the test."""
    try:
        with time_limit(TIME_LIMIT), warnings.catch_warnings():
            warnings.simplefilter("ignore")
            return fn()
    except (ValueError, TypeError) as e:
        # subclasses from libraries (numpy's AxisError is a ValueError and an IndexError,
        # scipy's and Warp's own errors) are not wdem's validation
        assert type(e) in (ValueError, TypeError) or type(e).__module__.startswith("wdem"), (
            f"{type(e).__module__}.{type(e).__name__}: {e}")
        msg = str(e)
        assert any(nm in msg for nm in names), f"{type(e).__name__} without wdem wording (want one of {names}): {msg}"
        return None


def budget(n_ci: int):
    """Register a property (a function of Hypothesis' ``data``) as a CI test with ``n_ci``
    derandomised cases and a ``--runslow`` test with ten times as many."""

    def deco(prop):
        name = prop.__name__

        def body(data):
            CASES[name] = CASES.get(name, 0) + 1
            prop(data)

        common = dict(derandomize=True, database=None, deadline=None, print_blob=True,
                      suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large,
                                             HealthCheck.filter_too_much])
        ci = settings(max_examples=n_ci, **common)(given(st.data())(body))
        slow = pytest.mark.slow(settings(max_examples=10 * n_ci, **common)(given(st.data())(body)))
        ci.__name__, slow.__name__ = f"test_{name}", f"test_{name}_large"
        ci.n_ci = n_ci
        return ci, slow

    return deco


# ----------------------------------------------------------------------------- strategies
HOSTILE = st.sampled_from([
    math.nan, math.inf, -math.inf, 0.0, -0.0, 1e-300, 1e300, -1.0, -1e300, True, False, None, "", "abc", "1.5",
    [1.0], (), [[1.0, 2.0]], {"a": 1}, 1j, np.float32(np.nan), np.array([1.0, 2.0]), np.array(2.0), b"x", object(),
])


@functools.lru_cache(maxsize=None)
def number(lo: float, hi: float):
    """A plausible float in [lo, hi] (often), an int, or a hostile value."""
    return st.one_of(st.floats(lo, hi), st.floats(lo, hi), st.integers(int(math.floor(lo)), int(math.ceil(hi))),
                     HOSTILE, st.floats(allow_nan=True, allow_infinity=True))


@functools.lru_cache(maxsize=None)
def vector(n: int = 3, lo: float = -1.0, hi: float = 1.0):
    """An n-vector (often plausible), a wrong length, non-finite entries, strings, ragged lists."""
    good = st.lists(st.floats(lo, hi), min_size=n, max_size=n)
    return st.one_of(good, good.map(tuple), good.map(np.asarray),
                     st.lists(st.floats(allow_nan=True, allow_infinity=True), min_size=0, max_size=n + 2),
                     st.lists(HOSTILE, min_size=n, max_size=n), HOSTILE)


@functools.lru_cache(maxsize=None)
def array(tail: tuple, n=(0, 6), lo: float = -1.0, hi: float = 1.0):
    """An (n, *tail) array (often plausible) or one of the wrong shape, dtype or values; ``n`` a
    count or a (min, max) range of counts."""
    n = st.just(n) if isinstance(n, int) else st.integers(*n)
    def good(k):
        return hnp.arrays(np.float64, (k, *tail), elements=st.floats(lo, hi))

    def wild(k):
        shape = st.sampled_from([(k, *tail), (k,), (k, 2), (k, 4), (k, *tail, 1), (), (k, k)])
        dtype = st.sampled_from([np.float64, np.float32, np.int64, np.bool_, np.complex128])
        return st.tuples(dtype, shape).flatmap(lambda ds: hnp.arrays(ds[0], ds[1]))

    ragged = st.lists(st.lists(st.floats(lo, hi), min_size=0, max_size=4), min_size=1, max_size=4)
    strings = st.lists(st.lists(st.sampled_from(["a", "1", ""]), min_size=3, max_size=3), min_size=1, max_size=3)
    return n.flatmap(lambda k: st.one_of(good(k), good(k), good(k).map(lambda a: a.tolist()), wild(k), ragged,
                                         strings, HOSTILE))


_KEYWORDS = {}


def keywords(key: int, fields: dict):
    """A dict of some of ``fields`` (name -> strategy), sometimes with an unknown keyword
    (strategies are built once per ``key``: building them per case would cost more than the case)."""
    if key in _KEYWORDS:
        return _KEYWORDS[key]
    items = [st.one_of(st.just(None), s.map(lambda v, k=k: (k, v))) for k, s in fields.items()]
    extra = st.one_of(st.just(None), st.just(None), st.just(None), st.tuples(st.just("nadmp"), st.floats(0, 1)))
    _KEYWORDS[key] = st.tuples(*items, extra).map(lambda kv: dict(x for x in kv if x is not None))
    return _KEYWORDS[key]


def finite(*values) -> bool:
    return all(np.all(np.isfinite(np.asarray(v, dtype=np.float64))) for v in values)


MAT = wdem.Material(density=2500.0, youngs_modulus=5e6, poisson_ratio=0.3)
LAW = wdem.ContactModel(ndamp=0.5, tdamp=0.3, fric=0.3)


@functools.lru_cache(maxsize=None)
def material():
    return st.one_of(st.just(MAT), st.just(MAT), st.builds(wdem.Material, st.floats(1.0, 1e4), st.floats(1e3, 1e9),
                                                          st.floats(-0.9, 0.45)), HOSTILE)


# ----------------------------------------------------------------------------- materials, laws
@budget(150)
def fuzz_material(data):
    kw = data.draw(keywords(1, {"density": number(0.0, 1e4), "youngs_modulus": number(0.0, 1e10),
                             "poisson_ratio": number(-1.5, 1.0), "name": st.one_of(st.text(max_size=5), HOSTILE)}))
    kw.pop("nadmp", None)
    m = accepts(lambda: wdem.Material(**{"density": 1.0, "youngs_modulus": 1.0, "poisson_ratio": 0.0, **kw}),
                "Material")
    if m is not None:
        assert m.density > 0 and m.youngs_modulus > 0 and -1 < m.poisson_ratio < 0.5
        assert isinstance(m.name, str)
        assert math.isfinite(m.bulk_modulus) and m.bulk_modulus > 0
        hash(m)  # materials are dictionary keys (parts)


LAW_FIELDS = {"fric": number(0.0, 1.0), "fricr": number(0.0, 0.1), "rolling": st.one_of(
    st.sampled_from(["constant", "epsd"]), HOSTILE), "rolling_damping": number(0.0, 1.0),
    "cap": st.one_of(st.sampled_from([0, 1]), HOSTILE), "gamma": number(0.0, 0.1), "capvol": number(0.0, 0.1),
    "capang": number(0.0, 2.0), "clamp_normal": st.one_of(st.booleans(), HOSTILE)}


def check_law(law):
    """An accepted law gives finite parameters and a finite, positive critical step."""
    import warp as wp

    law.params(wp.float32)
    spheres = {"position": np.zeros((2, 3)), "velocity": np.zeros((2, 3)), "angular_velocity": np.zeros((2, 3)),
               "radius": np.array([0.01, 0.02]), "mass": np.array([1e-2, 8e-2]), "kappa": np.full(2, MAT.bulk_modulus),
               "material": np.zeros(2, np.int32), "fixed": np.zeros(2, bool), "inertia": np.array([4e-7, 1.3e-5])}
    dt = law.critical_time_step(spheres, [MAT], 1.0)
    assert math.isfinite(dt) and dt > 0.0
    for name in ("fric", "fricr", "gamma", "capvol", "capang", "rolling_damping"):
        assert math.isfinite(getattr(law, name))
    wdem.Scene(contact=law)


@budget(200)
def fuzz_contact_model(data):
    kw = data.draw(keywords(2, {"ndamp": number(0.0, 1.0), "tdamp": number(0.0, 1.0), "normk": number(-1e6, 1.0),
                             "sheark": number(0.0, 1.0), "mxnsc": number(0, 100), "frics": number(0.0, 1.0),
                             **LAW_FIELDS}))
    law = accepts(lambda: wdem.ContactModel(**kw), "ContactModel", "unexpected keyword")
    if law is not None:
        check_law(law)


@budget(100)
def fuzz_hertz_mindlin(data):
    kw = data.draw(keywords(3, {"restitution": number(0.0, 1.0), "tdamp": st.one_of(st.none(), number(0.0, 1.0)),
                             **LAW_FIELDS}))
    kw.setdefault("fric", 0.3)
    law = accepts(lambda: wdem.HertzMindlin(**{"restitution": 0.5, **kw}), "HertzMindlin", "unexpected keyword")
    if law is not None:
        check_law(law)


# ----------------------------------------------------------------------------- scene, spheres, planes
@budget(250)
def fuzz_add_spheres(data):
    scene = accepts(lambda: wdem.Scene(gravity=data.draw(vector(3, -10, 10)), contact=data.draw(
        st.one_of(st.just(LAW), st.just(wdem.ContactModel()), HOSTILE))), "Scene")
    if scene is None:
        return
    assert finite(scene.gravity)
    n = data.draw(st.integers(0, 5))
    kw = data.draw(keywords(4, {
        "velocities": array((3,), n), "angular_velocities": array((3,), n),
        "fixed": st.one_of(hnp.arrays(np.bool_, (n,)), array((), n)),
        "mass": st.one_of(st.floats(1e-3, 1.0), array((), n, 1e-3, 1.0)),
        "inertia": st.one_of(st.floats(1e-6, 1.0), array((), n, 1e-6, 1.0)),
        "volume_form": st.one_of(st.booleans(), HOSTILE), "contact": st.one_of(st.just(LAW), HOSTILE),
    }))
    kw.pop("nadmp", None)
    pos = data.draw(array((3,), n))
    rad = data.draw(st.one_of(number(1e-3, 0.1), array((), n, 1e-3, 0.1)))
    mat = data.draw(material())
    ids = accepts(lambda: scene.add_spheres(pos, rad, material=mat, **kw), "add_spheres", "Material")
    if ids is None:
        assert scene.num_spheres == 0  # nothing half-added
        return
    assert list(ids) == list(range(len(ids))) and scene.num_spheres == len(ids) > 0
    a = scene.sphere_arrays()
    assert finite(*a.values())
    assert np.all(a["radius"] > 0) and np.all(a["mass"] > 0) and np.all(a["inertia"] > 0)
    assert a["fixed"].dtype == bool


@budget(100)
def fuzz_add_plane(data):
    scene = wdem.Scene(contact=LAW)
    point, normal = data.draw(vector(3, -10, 10)), data.draw(vector(3, -1, 1))
    k = accepts(lambda: scene.add_plane(point, normal), "add_plane")
    if k is not None:
        p = scene.planes[k]
        assert finite(p.point, p.normal) and abs(np.linalg.norm(p.normal) - 1.0) < 1e-12


@budget(80)
def fuzz_active_region(data):
    scene = wdem.Scene(contact=LAW)
    lo, hi = data.draw(vector(3, -1, 0.5)), data.draw(vector(3, -0.5, 1))
    margins, outside = data.draw(vector(3, -0.1, 0.2)), data.draw(st.one_of(st.sampled_from(["delete", "freeze"]),
                                                                            HOSTILE))
    if accepts(lambda: scene.add_active_region(lo, hi, margins, outside), "add_active_region") is None:
        return
    r = scene.active_region
    if r is not None:
        assert finite(r.lo, r.hi, r.margins) and np.all(r.hi > r.lo) and np.all(r.margins >= 0)


# ----------------------------------------------------------------------------- mesh walls, beams, motion
@functools.lru_cache(maxsize=None)
def triangles():
    """(vertices, faces): plausible small meshes, degenerate ones and wrong ones."""
    def mesh(nv):
        v = st.one_of(hnp.arrays(np.float64, (nv, 3), elements=st.floats(-1, 1)), array((3,), nv))
        f = st.one_of(hnp.arrays(np.int64, st.tuples(st.integers(0, 6), st.just(3)), elements=st.integers(0, nv - 1)),
                      hnp.arrays(np.int64, st.tuples(st.integers(0, 6), st.just(3)), elements=st.integers(-2, nv + 1)),
                      array((3,), (0, 4), 0, nv), st.just([[0, 0, 0]]), st.just([[0, 1, 1]]))
        return st.tuples(v, f)

    box = st.just(None).map(lambda _: _trimesh_box())
    return st.one_of(st.integers(1, 6).flatmap(mesh), box.map(lambda m: (m.vertices, m.faces)), box,
                     st.just((np.zeros((3, 3)), np.array([[0, 1, 2]]))), HOSTILE, st.just("no_such_file.stl"))


@functools.lru_cache(maxsize=None)
def _trimesh_box():
    """A unit cube (one object: the calls that take it do not change it)."""
    import trimesh

    return trimesh.creation.box(extents=(1.0, 1.0, 1.0))


@functools.lru_cache(maxsize=None)
def curve(dim=3):
    return st.one_of(
        st.integers(1, 4).flatmap(lambda k: st.tuples(array((), k, 0, 2), array((dim,) if dim == 3 else (), k)))
        .map(lambda tv: ("curve", tv)),
        st.just(("curve", ([0.0, 1.0], [[0, 0, 0], [1, 0, 0]] if dim == 3 else [0.0, 1.0]))),
    )


def make_curve(spec):
    return wdem.Curve(*spec[1]) if isinstance(spec, tuple) and spec and spec[0] == "curve" else spec


@functools.lru_cache(maxsize=None)
def coupling_kwargs():
    return keywords(5, {"fric_s": number(0.0, 1.0), "fric_d": number(0.0, 1.0), "damp": number(0.0, 1.0),
                     "bsort": st.one_of(st.none(), number(0, 100)), "belt_velocity": st.one_of(vector(3), curve(3)),
                     "mode": st.one_of(st.sampled_from(["perimeter", "node_to_surface"]), HOSTILE),
                     "sfp": number(0.0, 10.0), "decay": number(0.0, 10.0),
                     "contact": st.one_of(st.just(LAW), HOSTILE), "spheres": st.one_of(
                         array((), (0, 4), 0, 3), st.just(MAT), st.lists(st.integers(-2, 5)), HOSTILE)})


@budget(150)
def fuzz_surface_coupling(data):
    kw = data.draw(coupling_kwargs())
    if "belt_velocity" in kw:
        kw["belt_velocity"] = accepts(lambda: make_curve(kw["belt_velocity"]), "Curve")
    c = accepts(lambda: wdem.SurfaceCoupling(**kw), "SurfaceCoupling", "belt_velocity", "unexpected keyword")
    if c is not None:
        assert c.sfp > 0 and 0 <= c.damp <= 1 and c.fric_s >= 0 and c.fric_d >= 0 and c.decay >= 0
        hash(c)


@budget(100)
def fuzz_rigid_motion(data):
    kw = data.draw(keywords(6, {"velocity": st.one_of(vector(3), curve(3)), "angular_velocity": st.one_of(
        number(-10, 10), curve(1)), "axis": vector(3), "center": vector(3), "function": st.one_of(
        st.just(lambda t: ((0, 0, 0), 0.0)), HOSTILE)}))
    kw.pop("nadmp", None)
    for k in ("velocity", "angular_velocity"):
        if k in kw:
            kw[k] = accepts(lambda: make_curve(kw[k]), "Curve")
    m = accepts(lambda: wdem.RigidMotion(**kw), "RigidMotion", "velocity")
    if m is not None:
        assert abs(np.linalg.norm(m.axis) - 1.0) < 1e-12 and finite(m.center)
        d, th = m.pose(0.5)
        assert finite(d, th)


@budget(200)
def fuzz_add_mesh(data):
    scene = wdem.Scene(contact=LAW)
    mesh = data.draw(triangles())
    coupling = data.draw(st.one_of(st.none(), st.just(wdem.SurfaceCoupling(fric_s=0.3)), HOSTILE))
    motion = data.draw(st.one_of(st.none(), st.just(wdem.RigidMotion(velocity=(0, 0, 1.0))), HOSTILE))
    deformable = data.draw(st.one_of(st.booleans(), HOSTILE))
    k = accepts(lambda: scene.add_mesh(mesh, coupling=coupling, motion=motion, deformable=deformable), "add_mesh")
    if k is not None:
        w = scene.meshes[k]
        assert w.vertices.ndim == 2 and w.vertices.shape[1] == 3 and finite(w.vertices)
        assert w.faces.shape[0] > 0 and w.faces.min() >= 0 and w.faces.max() < w.vertices.shape[0]
        a, b, c = (w.vertices[w.faces[:, i]] for i in range(3))
        assert np.all(np.linalg.norm(np.cross(b - a, c - a), axis=1) > 0)  # degenerate ones removed


@budget(120)
def fuzz_add_beams(data):
    scene = wdem.Scene(contact=LAW)
    nv = data.draw(st.integers(0, 5))
    points = data.draw(array((3,), nv))
    segments = data.draw(st.one_of(hnp.arrays(np.int64, st.tuples(st.integers(0, 4), st.just(2)),
                                              elements=st.integers(-1, max(nv, 1))), array((2,), (0, 3))))
    radius = data.draw(st.one_of(number(0.0, 0.1), array((), (0, 4), 0.0, 0.1)))
    k = accepts(lambda: scene.add_beams(points, segments, radius), "add_beams")
    if k is not None:
        b = scene.beams[k]
        assert finite(b.points, b.radius) and np.all(b.radius > 0)
        assert np.all(np.linalg.norm(b.points[b.segments[:, 1]] - b.points[b.segments[:, 0]], axis=1) > 0)


@budget(80)
def fuzz_curve(data):
    times = data.draw(array((), (0, 4), 0, 2))
    values = data.draw(st.one_of(array((), (0, 4)), array((3,), (0, 4))))
    c = accepts(lambda: wdem.Curve(times, values), "Curve")
    if c is not None:
        assert np.all(np.diff(c.times) > 0) and finite(c(0.5), c.integral(3.0))


# ----------------------------------------------------------------------------- sources
@budget(200)
def fuzz_add_injection(data):
    scene = wdem.Scene(contact=LAW)
    kw = data.draw(keywords(7, {"velocity": vector(3, -2, 2), "orientation": st.one_of(
        st.none(), vector(3), st.just(np.eye(3)), st.just(np.ones((3, 3))), array((3,), 3)),
        "t_begin": number(0.0, 1.0), "t_end": number(0.0, 2.0), "distribution": st.one_of(
        st.sampled_from(["uniform", "gaussian"]), HOSTILE), "sigma": st.one_of(st.none(), number(0.0, 0.01)),
        "seed": st.one_of(st.integers(0, 10), HOSTILE)}))
    kw.pop("nadmp", None)
    args = dict(center=data.draw(vector(3)), size=data.draw(vector(2, 0.0, 1.0)), mass_rate=data.draw(number(0, 10)),
                rmin=data.draw(number(0.0, 0.05)), rmax=data.draw(number(0.0, 0.05)), material=data.draw(material()))
    k = accepts(lambda: scene.add_injection(**args, **kw), "add_injection")
    if k is None:
        assert not scene.injections
        return
    from wdem.emitters.pool import pool_capacity, source_samples

    src = scene.injections[k]
    assert 0 < src.rmin <= src.rmax and src.mass_rate > 0 and src.cells[0] >= 1 and src.cells[1] >= 1
    assert finite(src.center, src.velocity, src.axes, src.mean_mass, src.sigma)
    capacity = data.draw(st.one_of(st.none(), number(0, 10_000)))
    # what Scene.build does on the host before any device array: the rate check, the pool size
    # and the spheres the time step is estimated from
    accepts(lambda: src.check_deliverable(scene.gravity), "add_injection")
    cap = accepts(lambda: pool_capacity(scene, 0, capacity), "capacity", "t_end")
    if cap is not None:
        assert 0 <= cap < 10_000_000
    assert finite(*source_samples(scene).values())
    assert src.cell_centres().shape == (src.cells[0] * src.cells[1], 3)


# ----------------------------------------------------------------------------- bonds
@budget(120)
def fuzz_bond_models(data):
    if data.draw(st.booleans()):
        kw = data.draw(keywords(8, {"pbn": number(0.0, 1e6), "pbs": number(0.0, 1e6), "pbn_s": number(0.0, 1e3),
                                 "pbs_s": number(0.0, 1e3), "sfa": number(0.0, 2.0), "alpha": number(0.0, 1.0),
                                 "maxgap": number(-0.1, 0.1)}))
        m = accepts(lambda: wdem.ParallelBond(**{"pbn": 1.0, "pbs": 1.0, **kw}), "ParallelBond", "unexpected keyword")
    else:
        kw = data.draw(keywords(9, {"pbk_sf": number(0.0, 2.0), "pbs_sf": number(0.0, 2.0), "fenrgk": number(0.0, 1.0),
                                 "fenrgs": number(0.0, 1.0), "bondr": number(0.0, 1.0), "alpha": number(0.0, 1.0),
                                 "precrack": st.one_of(st.none(), triangles())}))
        m = accepts(lambda: wdem.ElasticBond(**{"bondr": 0.3, **kw}), "ElasticBond", "unexpected keyword")
    if m is not None:
        assert finite(*(getattr(m, f) for f in m.__dataclass_fields__ if f != "precrack"))


def bond_scene(data):
    """A few spheres, sometimes coincident, collinear or coplanar (hard cases for tessellations)."""
    n = data.draw(st.integers(1, 12))
    kind = data.draw(st.sampled_from(["random", "line", "plane", "same", "grid"]))
    rng = np.random.default_rng(data.draw(st.integers(0, 2**16)))
    x = rng.uniform(-1, 1, (n, 3))
    if kind == "line":
        x[:, 1:] = 0.0
    elif kind == "plane":
        x[:, 2] = 0.0
    elif kind == "same":
        x[:] = x[0]
    elif kind == "grid":
        x = 0.2 * np.stack(np.meshgrid(*[np.arange(3)] * 3), axis=-1).reshape(-1, 3)[:n]
    r = data.draw(st.floats(0.01, 0.2))
    scene = wdem.Scene(contact=LAW)
    scene.add_spheres(x, r, material=MAT)
    return scene


@budget(150)
def fuzz_add_bonds(data):
    from wdem.bonds.system import plan_bonds

    scene = bond_scene(data)
    n = scene.num_spheres
    model = data.draw(st.one_of(st.just(wdem.ParallelBond(pbn=1e6, pbs=1e6, pbn_s=1e3, pbs_s=1e3, maxgap=0.5)),
                                st.just(wdem.ElasticBond(bondr=0.5, fenrgk=1.0, fenrgs=1.0)),
                                st.just(wdem.ElasticBond(bondr=0.5, precrack=(np.array([[-1.0, -1, 0], [1, -1, 0],
                                                                                         [0, 1, 0]]),
                                                                              np.array([[0, 1, 2]])))), HOSTILE))
    selection = data.draw(st.one_of(st.just(np.arange(n)), hnp.arrays(np.bool_, (n,)),
                                    array((), (0, n + 1), -1, n), st.lists(st.integers(-2, n + 1)),
                                    HOSTILE))
    dim = data.draw(st.one_of(st.sampled_from([2, 3]), HOSTILE))
    volume = data.draw(st.one_of(st.none(), number(0.0, 10.0)))
    k = accepts(lambda: scene.add_bonds(selection, model, dim, volume=volume), "add_bonds")
    if k is None:
        return
    # bond creation, as at build, on the host (no kernels)
    plan = accepts(lambda: plan_bonds(scene, scene.sphere_arrays(), True), "add_bonds", "bond", "BONDR", "bondr")
    if plan is not None:
        pairs = plan.pairs
        assert np.all(pairs[:, 0] < pairs[:, 1]) and (pairs.size == 0 or pairs.max() < n)
        dt = plan.critical_time_step()
        assert dt > 0 and not math.isnan(dt)


# ----------------------------------------------------------------------------- packing meshes
@budget(40)
def fuzz_packing_mesh(data):
    """``packing.fill`` needs a closed, outward-wound surface: open, inverted, degenerate or
    non-finite meshes must be refused before any packing is tried."""
    import trimesh

    box = _trimesh_box()
    v, f = np.array(box.vertices), np.array(box.faces)
    damage = data.draw(st.sampled_from(["open", "inverted", "nan", "degenerate", "flat", "ok"]))
    if damage == "open":
        f = f[data.draw(st.integers(1, len(f) - 1)):]
    elif damage == "inverted":
        f = f[:, ::-1]
    elif damage == "nan":
        v[data.draw(st.integers(0, len(v) - 1))] = np.nan
    elif damage == "degenerate":
        v[:] = 0.0
    elif damage == "flat":
        v[:, 2] = 0.0
    mesh = trimesh.Trimesh(v, f, process=False)
    radius = data.draw(st.one_of(st.floats(0.25, 0.6), HOSTILE))
    out = accepts(lambda: wdem.packing.fill(mesh, radius=radius, method="lattice", device="cpu"), "mesh", "radius",
                  "volume", "watertight", "wound", "closed")
    if out is not None:
        assert damage == "ok"
        x, r = out
        assert finite(x, r) and np.all(r > 0)


# ----------------------------------------------------------------------------- build options
@functools.lru_cache(maxsize=None)
def warm_up(config: str) -> None:
    """Build and step one scene of each compiled configuration once, outside the per-case time
    limit: the first build compiles Warp kernels (tens of seconds on a cold cache)."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        scene = tiny_scene()
        if config != "plain":
            box = _trimesh_box().copy()
            box.apply_scale(0.2)
            motion = wdem.RigidMotion(angular_velocity=1.0, axis=(0, 0, 1)) if config == "moving" else None
            scene.add_mesh(box, coupling=wdem.SurfaceCoupling(fric_s=0.3, damp=0.2), motion=motion)
        scene.build(device="cpu").step(2)


def tiny_scene():
    scene = wdem.Scene(contact=LAW)
    scene.add_spheres([[0.0, 0.0, 0.011], [0.0, 0.0, 0.035]], 0.01, material=MAT)
    scene.add_plane()
    return scene


@budget(60)
def fuzz_build_options(data):
    """Build options: invalid ones are refused before compiling; valid ones (one compiled
    configuration: the switches that change the generated code are kept at their defaults
    when they are valid) build and step to a finite state."""
    warm_up("plain")
    scene = tiny_scene()
    kw = data.draw(keywords(10, {
        "dt": st.one_of(st.none(), number(0.0, 1e-4)), "bsort": st.one_of(st.none(), number(0, 50)),
        "skin": st.one_of(st.none(), number(0.0, 0.01)), "safe": st.one_of(st.just(True), HOSTILE),
        "dt_safety": number(0.0, 1.0), "capacity": st.one_of(st.none(), number(0, 100)),
        "precision": st.one_of(st.just("float32"), st.sampled_from(["float16", "double", "f32"]), HOSTILE),
        "use_graph": st.one_of(st.none(), HOSTILE), "half_list": st.one_of(st.just(False), HOSTILE),
        "orientations": st.one_of(st.just(False), HOSTILE), "record_wall_forces": st.one_of(st.just(False), HOSTILE),
        "fast_math": st.one_of(st.none(), HOSTILE), "device": st.one_of(st.just("cpu"), HOSTILE),
    }))
    kw.pop("nadmp", None)
    kw.setdefault("device", "cpu")
    sim = accepts(lambda: scene.build(**kw), "build", "dt", "bsort", "skin", "safe", "capacity", "precision",
                  "use_graph", "half_list", "orientations", "record_wall_forces", "fast_math", "device")
    if sim is None:
        return
    if sim.dt > sim.dt_critical:
        # beyond the stability limit (warned at build) the run may blow up; it must then stop
        # with wdem's error naming the step (FloatingPointError, or the health monitor's)
        try:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                sim.step(5)
        except (FloatingPointError, RuntimeError) as e:
            assert str(e).startswith("wdem"), e
            return
    else:
        sim.step(5)
    assert finite(sim.positions(), sim.velocities())


# ----------------------------------------------------------------------------- built scenes
@budget(20)
def fuzz_built_scene(data):
    """Random valid scenes: spheres on a jittered lattice (no initial overlap), random radii,
    velocities, fixed flags and a floor, sometimes a mesh box with a rigid motion; a few
    steps leave every position and velocity finite."""
    for config in ("plain", "static", "moving"):
        warm_up(config)
    n = data.draw(st.integers(1, 8))
    rng = np.random.default_rng(data.draw(st.integers(0, 2**16)))
    r = rng.uniform(0.003, 0.01, n)
    x = 0.025 * np.stack(np.unravel_index(np.arange(n), (2, 2, 2)), axis=1) + rng.uniform(-0.002, 0.002, (n, 3))
    x[:, 2] += 0.012
    v = rng.normal(0.0, data.draw(st.sampled_from([0.0, 0.1, 2.0])), (n, 3))
    fixed = rng.random(n) < 0.2
    v[fixed] = 0.0
    scene = wdem.Scene(gravity=data.draw(st.sampled_from([(0, 0, -9.81), (0, 0, 0), (3, -2, -20)])), contact=LAW)
    scene.add_spheres(x, r, material=data.draw(material().filter(lambda m: isinstance(m, wdem.Material))),
                      velocities=v, fixed=fixed)
    scene.add_plane(normal=data.draw(st.sampled_from([(0, 0, 1), (0.1, 0, 1)])))
    if data.draw(st.booleans()):
        box = _trimesh_box().copy()
        box.apply_scale(0.2)
        motion = data.draw(st.sampled_from([None, wdem.RigidMotion(angular_velocity=1.0, axis=(0, 0, 1))]))
        scene.add_mesh(box, coupling=wdem.SurfaceCoupling(fric_s=0.3, damp=0.2), motion=motion)
    dt = data.draw(st.one_of(st.none(), st.floats(1e-7, 1e-5)))
    sim = accepts(lambda: scene.build(device="cpu", dt=dt), "build", "dt")
    if sim is None:
        return
    with time_limit(TIME_LIMIT), warnings.catch_warnings():
        warnings.simplefilter("ignore")
        sim.step(20)
    assert finite(sim.positions(), sim.velocities(), sim.angular_velocities())


# ----------------------------------------------------------------------------- registration
PROPERTIES = [fuzz_material, fuzz_contact_model, fuzz_hertz_mindlin, fuzz_add_spheres, fuzz_add_plane,
              fuzz_active_region, fuzz_surface_coupling, fuzz_rigid_motion, fuzz_add_mesh, fuzz_add_beams, fuzz_curve,
              fuzz_add_injection, fuzz_bond_models, fuzz_add_bonds, fuzz_packing_mesh, fuzz_build_options,
              fuzz_built_scene]
for _ci, _slow in PROPERTIES:
    globals()[_ci.__name__] = _ci
    globals()[_slow.__name__] = _slow
CI_BUDGET = sum(ci.n_ci for ci, _ in PROPERTIES)


def test_fuzz_budget():
    """At least 2,000 generated cases run in CI; when every property ran in this session (the
    whole file), they really did (Hypothesis stops early only when a strategy is exhausted)."""
    assert CI_BUDGET >= 2000
    names = [ci.__name__[len("test_"):] for ci, _ in PROPERTIES]
    if all(nm in CASES for nm in names):
        assert sum(CASES[nm] for nm in names) >= 2000, CASES
