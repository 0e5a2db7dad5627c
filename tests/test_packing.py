"""wdem.packing.fill: spheres inside the surface, no overlaps, packing fractions, holes
left empty, and the input checks.

References, all independent of the library's Warp kernels:

* signed distance to the triangle mesh: the exact closest point on any triangle
  (``trimesh.proximity.closest_point_naive``) signed by the generalised winding number
  (sum of the solid angles of the triangles, Van Oosterom & Strackee 1983; 1 inside a
  closed outward-wound mesh, 0 outside). ``trimesh.proximity.signed_distance`` gives
  the same numbers but needs the optional ``rtree`` package;
* pair overlaps: ``scipy.spatial.cKDTree`` in float64;
* packing fraction of a sub-box: the exact volume of each sphere inside the box (the
  area of a disk clipped to a rectangle in closed form, integrated over the height by
  adaptive quadrature to 1e-10), over the box volume.
"""

from __future__ import annotations

import math
import subprocess
import sys

import numpy as np
import pytest

trimesh = pytest.importorskip("trimesh")
from scipy.integrate import quad  # noqa: E402
from scipy.spatial import cKDTree  # noqa: E402

import wdem  # noqa: E402
from conftest import requires_cuda  # noqa: E402
from wdem import packing  # noqa: E402

DEVICE = "cpu"


# ---------------------------------------------------------------- references

def winding_number(tm, pts: np.ndarray, chunk: int = 256) -> np.ndarray:
    """Generalised winding number of ``tm`` at ``pts``: sum over triangles of the solid
    angle ``2 atan2(A.(B x C), |A||B||C| + (A.B)|C| + (A.C)|B| + (B.C)|A|) / (4 pi)``."""
    tri = np.asarray(tm.triangles, dtype=np.float64)
    out = np.empty(len(pts))
    for s in range(0, len(pts), chunk):
        p = pts[s:s + chunk, None, None, :]
        v = tri[None, :, :, :] - p  # (m, F, 3, 3)
        a, b, c = v[:, :, 0], v[:, :, 1], v[:, :, 2]
        la, lb, lc = (np.linalg.norm(u, axis=-1) for u in (a, b, c))
        num = np.einsum("mfi,mfi->mf", a, np.cross(b, c))
        den = (la * lb * lc + np.einsum("mfi,mfi->mf", a, b) * lc + np.einsum("mfi,mfi->mf", a, c) * lb
               + np.einsum("mfi,mfi->mf", b, c) * la)
        out[s:s + chunk] = 2.0 * np.arctan2(num, den).sum(axis=1) / (4.0 * math.pi)
    return out


def reference_signed_distance(tm, pts: np.ndarray) -> np.ndarray:
    """Distance to the nearest triangle, positive inside (trimesh's convention)."""
    _, dist, _ = trimesh.proximity.closest_point_naive(tm, pts)
    inside = winding_number(tm, pts) > 0.5
    return np.where(inside, dist, -dist)


def max_protrusion(tm, x: np.ndarray, r: np.ndarray) -> float:
    """max over spheres of (r - signed distance) / r: how far a sphere pokes out, per radius."""
    return float(np.max((r - reference_signed_distance(tm, x)) / r))


def max_overlap(x: np.ndarray, r: np.ndarray) -> float:
    """max over pairs of (r_i + r_j - |x_i - x_j|) / min(r_i, r_j) (float64); -inf if none touch."""
    pairs = cKDTree(x).query_pairs(2.0 * float(r.max()), output_type="ndarray")
    if len(pairs) == 0:
        return -math.inf
    i, j = pairs[:, 0], pairs[:, 1]
    d = np.linalg.norm(x[i] - x[j], axis=1)
    return float(np.max((r[i] + r[j] - d) / np.minimum(r[i], r[j])))


def _quadrant_area(a: float, b: float, rho: float) -> float:
    """Area of the disk |p| < rho intersected with {x < a, y < b} (closed form)."""
    if rho <= 0.0 or b <= -rho or a <= -rho:
        return 0.0
    a = min(a, rho)

    def G(t):  # antiderivative of h(t) = sqrt(rho^2 - t^2)
        t = max(-rho, min(rho, t))
        return 0.5 * (t * math.sqrt(max(rho * rho - t * t, 0.0)) + rho * rho * math.asin(t / rho))

    def I(t1, t2):  # integral of h over [t1, min(t2, a)]
        t2 = min(t2, a)
        return G(t2) - G(t1) if t2 > t1 else 0.0

    def L(t1, t2):
        t2 = min(t2, a)
        return t2 - t1 if t2 > t1 else 0.0

    if b >= rho:
        return 2.0 * I(-rho, rho)
    c = math.sqrt(rho * rho - b * b)
    # |x| < c: the chord is cut at y = b (length b + h); |x| >= c: whole chord (b > 0) or nothing
    area = b * L(-c, c) + I(-c, c)
    if b > 0.0:
        area += 2.0 * (I(-rho, -c) + I(c, rho))
    return area


def disk_rect_area(cx, cy, rho, x0, x1, y0, y1) -> float:
    """Area of the disk of centre (cx, cy) and radius rho inside [x0, x1] x [y0, y1]."""
    F = lambda a, b: _quadrant_area(a - cx, b - cy, rho)  # noqa: E731
    return F(x1, y1) - F(x0, y1) - F(x1, y0) + F(x0, y0)


def sphere_box_volume(c: np.ndarray, r: float, lo: np.ndarray, hi: np.ndarray) -> float:
    """Volume of the ball (c, r) inside the box [lo, hi]."""
    if np.all(c - r >= lo) and np.all(c + r <= hi):
        return 4.0 / 3.0 * math.pi * r**3
    za, zb = max(lo[2], c[2] - r), min(hi[2], c[2] + r)
    if za >= zb or np.any(c[:2] + r <= lo[:2]) or np.any(c[:2] - r >= hi[:2]):
        return 0.0

    def area(z):
        rho = math.sqrt(max(r * r - (z - c[2]) ** 2, 0.0))
        return disk_rect_area(c[0], c[1], rho, lo[0], hi[0], lo[1], hi[1])

    # kinks where the slice's disk starts touching a side of the rectangle
    kinks = []
    for dist in (c[0] - lo[0], hi[0] - c[0], c[1] - lo[1], hi[1] - c[1]):
        if abs(dist) < r:
            h = math.sqrt(r * r - dist * dist)
            kinks += [c[2] - h, c[2] + h]
    kinks = sorted(k for k in kinks if za < k < zb)
    val, _ = quad(area, za, zb, points=kinks or None, limit=200, epsabs=1e-10 * r**3, epsrel=1e-10)
    return val


def box_fraction(x: np.ndarray, r: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> float:
    """Sphere volume inside the box / box volume (exact up to the quadrature's 1e-10)."""
    near = np.all(x + r[:, None] > lo, axis=1) & np.all(x - r[:, None] < hi, axis=1)
    solid = sum(sphere_box_volume(x[k], float(r[k]), lo, hi) for k in np.nonzero(near)[0])
    return solid / float(np.prod(hi - lo))


def cylinder_core_box(radius: float, height: float, margin: float) -> tuple[np.ndarray, np.ndarray]:
    """The largest axis-aligned box inside a z-cylinder centred at the origin, ``margin`` off every wall."""
    h = (radius - margin) / math.sqrt(2.0)
    z = 0.5 * height - margin
    return np.array([-h, -h, -z]), np.array([h, h, z])


def covered_fraction(x: np.ndarray, r: np.ndarray, pts: np.ndarray) -> float:
    """Share of the points ``pts`` that lie inside at least one sphere (float64 KD-tree):
    for uniform random points of a region, an unbiased estimate of its solid fraction with
    standard error sqrt(phi (1 - phi) / M) for M points."""
    d, idx = cKDTree(x).query(pts, k=8, distance_upper_bound=float(r.max()))
    rk = np.where(idx < len(x), r[np.minimum(idx, len(x) - 1)], 0.0)
    return float(np.mean(np.any(d < rk, axis=1)))


def torus_core_points(major: float, tube: float, margin: float, count: int, seed: int = 0) -> np.ndarray:
    """``count`` uniform random points at least ``margin`` inside the ideal torus (major
    radius ``major``, tube radius ``tube``, axis z): distance to the tube's centre circle
    at most ``tube - margin``."""
    rng = np.random.default_rng(seed)
    b = tube - margin
    out, have = [], 0
    while have < count:
        p = rng.uniform([-major - b, -major - b, -b], [major + b, major + b, b], size=(count, 3))
        p = p[np.hypot(np.hypot(p[:, 0], p[:, 1]) - major, p[:, 2]) <= b]
        out.append(p)
        have += len(p)
    return np.concatenate(out)[:count]


def max_protrusion_near(tm, x: np.ndarray, r: np.ndarray, ideal_depth: np.ndarray, sag: float) -> float:
    """:func:`max_protrusion` for a mesh inscribed in an ideal body (its surface within
    ``sag`` of the ideal one, inside it): the mesh's signed distance lies within ``sag``
    below the ideal one, so only spheres with ideal depth below ``r + sag`` can poke
    out, and a centre deeper than ``sag`` is inside the mesh (its signed distance is
    then the plain distance to the nearest triangle: no winding number needed)."""
    idx = np.nonzero(ideal_depth < r + sag)[0]
    worst = -1.0
    for s in range(0, len(idx), 200):  # in chunks: the naive closest point holds points x faces
        k = idx[s:s + 200]
        if np.all(ideal_depth[k] > sag):
            _, dist, _ = trimesh.proximity.closest_point_naive(tm, x[k])
            worst = max(worst, float(np.max((r[k] - dist) / r[k])))
        else:
            worst = max(worst, max_protrusion(tm, x[k], r[k]))
    return worst


# ---------------------------------------------------------------- shapes and packings

R_CYL, H_CYL = 12.0, 24.0  # cylinder of 12 radii: the core box below holds ~300 spheres


@pytest.fixture(scope="module")
def cylinder():
    return trimesh.creation.cylinder(radius=R_CYL, height=H_CYL, sections=64)


@pytest.fixture(scope="module")
def dense_mono(cylinder):
    return packing.fill(cylinder, radius=1.0, method="dense", seed=1, device=DEVICE)


@pytest.fixture(scope="module")
def lattice_mono(cylinder):
    return packing.fill(cylinder, radius=1.0, method="lattice", device=DEVICE)


MIX_RADII = [1.5, 1.0, 0.6]
MIX_FRACTIONS = [0.5, 0.3, 0.2]


@pytest.fixture(scope="module")
def dense_mix(cylinder):
    return packing.fill(cylinder, radii=MIX_RADII, fractions=MIX_FRACTIONS, seed=2, device=DEVICE)


# ---------------------------------------------------------------- the reference helpers themselves

def test_sphere_box_volume_exact_cases():
    """The sub-box measure against closed forms: a ball centred on a box face, edge and
    corner keeps 1/2, 1/4, 1/8 of its volume; a ball cut by one face at depth h keeps the
    cap pi h^2 (3r - h) / 3 (plus the rest); a box inside the ball gives the box volume.
    Tolerance 1e-8 relative: the quadrature's own error (1e-10) with room to spare."""
    r = 1.3
    v = 4.0 / 3.0 * math.pi * r**3
    lo, hi = np.zeros(3), np.full(3, 10.0)
    assert sphere_box_volume(np.array([5.0, 5.0, 0.0]), r, lo, hi) == pytest.approx(v / 2, rel=1e-8)
    assert sphere_box_volume(np.array([5.0, 0.0, 0.0]), r, lo, hi) == pytest.approx(v / 4, rel=1e-8)
    assert sphere_box_volume(np.array([0.0, 0.0, 0.0]), r, lo, hi) == pytest.approx(v / 8, rel=1e-8)
    assert sphere_box_volume(np.array([0.0, 0.0, 5.0]), r, lo, hi) == pytest.approx(v / 4, rel=1e-8)
    for h in (0.2, 0.9, 2.1):  # depth of the ball poking out through x = 0
        c = np.array([r - h, 5.0, 5.0])
        cap = math.pi * h * h * (3 * r - h) / 3.0
        assert sphere_box_volume(c, r, lo, hi) == pytest.approx(v - cap, rel=1e-8)
        c = np.array([5.0, 10.0 - r + h, 5.0])  # through y = 10
        assert sphere_box_volume(c, r, lo, hi) == pytest.approx(v - cap, rel=1e-8)
    small = np.array([0.3, 0.2, 0.25])
    assert sphere_box_volume(np.array([5.0, 5.0, 5.0]), r, 5.0 - small, 5.0 + small) == pytest.approx(
        float(np.prod(2 * small)), rel=1e-8)


def test_reference_signed_distance_on_a_box():
    """The winding-number sign and naive closest point against a cube's exact signed
    distance (min over faces inside; Euclidean distance to the box outside) at random
    points; tolerance 1e-9 (float64 arithmetic on unit-size numbers)."""
    box = trimesh.creation.box(extents=(2.0, 3.0, 4.0))
    rng = np.random.default_rng(0)
    p = rng.uniform(-3.0, 3.0, size=(300, 3))
    half = np.array([1.0, 1.5, 2.0])
    q = np.abs(p) - half
    exact = -(np.linalg.norm(np.maximum(q, 0.0), axis=1) + np.minimum(q.max(axis=1), 0.0))
    np.testing.assert_allclose(reference_signed_distance(box, p), exact, atol=1e-9)


# ---------------------------------------------------------------- inside, no overlap, fractions

@pytest.mark.parametrize("which", ["dense_mono", "lattice_mono", "dense_mix"])
def test_spheres_inside_and_apart(which, cylinder, request):
    """Inside and apart, on a 64-sided cylinder: every sphere protrudes through the mesh
    by at most 1% of its radius (reference signed distance), and no two overlap by more
    than 1e-3 of the smaller radius (float64 KD-tree). Both bounds are the guarantees of
    ``fill``; the lattice keeps spheres to within 0.1% of the radius (its clip tolerance)."""
    x, r = request.getfixturevalue(which)
    assert x.shape == (len(r), 3) and x.dtype == np.float64 and r.dtype == np.float64
    assert len(r) > 500
    assert max_protrusion(cylinder, x, r) <= (1e-3 if which == "lattice_mono" else 1e-2)
    assert max_overlap(x, r) <= 1e-3


def test_dense_interior_fraction(dense_mono):
    """Dense packing of equal spheres, cylinder: the solid fraction of the core box two
    diameters (4 radii) off every wall, measured exactly, is at least 0.62 (the project's
    bound, between random loose packing, about 0.60, and random close packing, 0.64)
    and at most 0.66 (no random packing is denser: the measure is sound)."""
    x, r = dense_mono
    lo, hi = cylinder_core_box(R_CYL, H_CYL, margin=4.0)
    phi = box_fraction(x, r, lo, hi)
    assert 0.62 <= phi <= 0.66, phi


def test_covered_fraction_matches_exact_box(dense_mono):
    """The Monte Carlo interior measure used for curved cores (share of random points
    inside a sphere) against the exact box measure on the same core box: they agree
    within 4 standard errors of the estimate (4 sqrt(phi (1 - phi) / M), 0.003 for
    M = 1e5 points)."""
    x, r = dense_mono
    lo, hi = cylinder_core_box(R_CYL, H_CYL, margin=4.0)
    m = 100_000
    pts = np.random.default_rng(5).uniform(lo, hi, size=(m, 3))
    exact = box_fraction(x, r, lo, hi)
    est = covered_fraction(x, r, pts)
    assert abs(est - exact) <= 4.0 * math.sqrt(exact * (1.0 - exact) / m), (est, exact)


def _torus_interior_case(major: float, tube: float, rad: float, sections: tuple[int, int], seed: int,
                         margin_radii: float = 4.0, points: int = 200_000):
    """Dense fill of a torus: (sphere count, interior fraction 4 radii in, deepest
    overlap, deepest protrusion), all against the float64 references."""
    tm = trimesh.creation.torus(major_radius=major, minor_radius=tube, major_sections=sections[0],
                                minor_sections=sections[1])
    x, r = packing.fill(tm, radius=rad, method="dense", seed=seed, device=DEVICE)
    phi = covered_fraction(x, r, torus_core_points(major, tube, margin_radii * rad, points))
    depth = tube - np.hypot(np.hypot(x[:, 0], x[:, 1]) - major, x[:, 2])
    # chord sag of the tube's and the ring's polygons: the mesh lies within it of the ideal torus
    sag = tube * (1.0 - math.cos(math.pi / sections[1])) + (major + tube) * (1.0 - math.cos(math.pi / sections[0]))
    return len(r), phi, max_overlap(x, r), max_protrusion_near(tm, x, r, depth, sag)


def test_dense_interior_fraction_torus():
    """Dense packing of equal spheres, torus (major radius 20, tube radius 8, r = 1:
    ~3,500 spheres): the solid fraction of the core tube 4 radii in from the wall (share
    of 2e5 random points inside a sphere, standard error 0.001) is at least 0.62; every
    sphere inside (1%) and apart (1e-3) by the float64 references."""
    n, phi, ov, pr = _torus_interior_case(20.0, 8.0, 1.0, (64, 24), seed=1)
    assert n > 3000
    assert 0.62 <= phi <= 0.66, phi
    assert ov <= 1e-3
    assert pr <= 1e-2


@pytest.mark.slow
def test_dense_interior_fraction_large_torus():
    """As above for the benchmark's torus (major radius 2, tube radius 1) with ~5e4
    spheres (r = 0.0493, the tube 20 radii wide): core fraction >= 0.62, the bounds
    hold."""
    n, phi, ov, pr = _torus_interior_case(2.0, 1.0, 0.0493, (100, 50), seed=0, points=1_000_000)
    assert n > 40_000
    assert 0.62 <= phi <= 0.66, phi
    assert ov <= 1e-3
    assert pr <= 1e-2


def test_lattice_interior_fraction(lattice_mono):
    """Packing fraction, lattice: the core box's exact packing fraction is at least 0.70.
    An unbroken HCP lattice fills pi / (3 sqrt 2) = 0.7405; a box of ~10 layers catches
    part of a layer at each face, worth at most ~0.01, so 0.70 to 0.78 is the window."""
    x, r = lattice_mono
    lo, hi = cylinder_core_box(R_CYL, H_CYL, margin=4.0)
    phi = box_fraction(x, r, lo, hi)
    assert 0.70 <= phi <= 0.78, phi
    assert packing.LATTICE_PACKING_FRACTION == pytest.approx(0.7404804896930609, rel=1e-12)


def test_lattice_neighbours_touch(lattice_mono):
    """Lattice spheres in the core have twelve neighbours at exactly 2r (the close-packed
    lattice's contact number), to float64 rounding (1e-12)."""
    x, r = lattice_mono
    tree = cKDTree(x)
    core = np.nonzero(np.linalg.norm(x[:, :2], axis=1) < R_CYL - 5.0)[0]
    core = core[np.abs(x[core, 2]) < 0.5 * H_CYL - 5.0]
    assert len(core) > 50
    d, _ = tree.query(x[core], k=14)
    np.testing.assert_allclose(d[:, 1:13], 2.0, atol=1e-12)
    assert np.all(d[:, 13] > 2.8)  # the next shell is at 2 sqrt(2) r = 2.83 r


def test_mixture_volume_fractions(dense_mix):
    """Packing fraction, mixture: each radius' share of the solid volume is within 5%
    (relative) of the requested fraction (class counts are rounded to whole spheres and
    a few may be removed in the clean-up; hundreds per class make both small)."""
    x, r = dense_mix
    vol = r**3
    for rk, fk in zip(MIX_RADII, MIX_FRACTIONS):
        share = vol[r == rk].sum() / vol.sum()
        assert share == pytest.approx(fk, rel=0.05), (rk, share)
    assert set(np.unique(r)) == set(MIX_RADII)
    lo, hi = cylinder_core_box(R_CYL, H_CYL, margin=2.0 * 2 * max(MIX_RADII))
    assert box_fraction(x, r, lo, hi) >= 0.58


# ---------------------------------------------------------------- holes

@pytest.mark.parametrize("method", ["dense", "lattice"])
def test_torus(method):
    """Holes, torus (major radius 10, tube radius 4, r = 0.8): all spheres inside
    (1%) and apart (1e-3); no sphere reaches into the hole, i.e. its inner edge stays
    beyond the hole radius 6 less the mesh's chord sag (48 x 24 sections: 0.04); and the
    ring is filled all round (each eighth of it holds 1/8 of the spheres within 25%)."""
    R0, a, rad = 10.0, 4.0, 0.8
    tm = trimesh.creation.torus(major_radius=R0, minor_radius=a, major_sections=48, minor_sections=24)
    x, r = packing.fill(tm, radius=rad, method=method, seed=3, device=DEVICE)
    assert len(r) > 200
    assert max_protrusion(tm, x, r) <= 1e-2
    assert max_overlap(x, r) <= 1e-3
    rho = np.hypot(x[:, 0], x[:, 1])
    assert np.all(rho - r >= R0 - a - 0.05)
    assert np.all(np.hypot(rho - R0, x[:, 2]) <= a - r * 0.99 + 1e-9)
    sector = np.floor((np.arctan2(x[:, 1], x[:, 0]) + math.pi) / (math.pi / 4)).astype(int) % 8
    counts = np.bincount(sector, minlength=8)
    assert np.all(np.abs(counts - len(r) / 8) <= 0.25 * len(r) / 8), counts


@pytest.mark.parametrize("method", ["dense", "lattice"])
def test_hollow_cylinder(method):
    """Holes, hollow cylinder (radii 4 and 12, height 12, 48 sections, r = 1): all
    spheres inside (1%) and apart (1e-3); every centre stays one radius off the bore (the
    inner wall's flat faces lie at 4 cos(pi/48) from the axis) and off the outer wall;
    the bore holds no sphere and the wall is filled up to near its inner face."""
    r_in, r_out, h, rad = 4.0, 12.0, 12.0, 1.0
    tm = trimesh.creation.annulus(r_min=r_in, r_max=r_out, height=h, sections=48)
    x, r = packing.fill(tm, radius=rad, method=method, seed=4, device=DEVICE)
    assert len(r) > 300
    assert max_protrusion(tm, x, r) <= 1e-2
    assert max_overlap(x, r) <= 1e-3
    rho = np.hypot(x[:, 0], x[:, 1])
    assert np.all(rho >= r_in * math.cos(math.pi / 48) + 0.99 * r)
    assert np.all(rho <= r_out - 0.99 * r)
    assert np.min(rho) < r_in + 2.0 * rad  # spheres sit against the bore's wall


def test_concrete_cylinder_api():
    """The concrete cylinder of paper Fig. 15 (examples/concrete_cylinder.py), radius 20 and height 100 with
    radii 1.5 and 1.0, fills in one call with the default settings; bounds as above, and
    the solid fraction of the whole body (walls included) above 0.5."""
    tm = trimesh.creation.cylinder(radius=20, height=100)
    x, r = wdem.packing.fill(tm, radii=[1.5, 1.0], fractions=[0.6, 0.4], device=DEVICE)
    assert max_overlap(x, r) <= 1e-3
    assert max_protrusion(tm, x, r) <= 1e-2
    assert np.sum(4.0 / 3.0 * math.pi * r**3) / tm.volume > 0.5
    stats = packing.measure(tm, x, r, device=DEVICE)
    assert stats.count == len(r)
    # the library's float32 measure agrees with the float64 references to ~1e-5 (body size 100 x 1e-7)
    assert stats.max_overlap == pytest.approx(max_overlap(x, r), abs=1e-4)


@requires_cuda
def test_cuda(cylinder, lattice_mono):
    """The same packings on a CUDA device: dense (equal spheres and the mixture) within
    the same bounds (protrusion 1%, overlap 1e-3, core fraction >= 0.58, shares within
    5%) -- the centres differ from the CPU's, since the float32 sums run in another
    order; the lattice is the CPU's site for site (same float64 sites, and no site lies
    within float32 rounding of the clip threshold)."""
    x, r = packing.fill(cylinder, radius=1.0, seed=1, device="cuda:0")
    assert max_protrusion(cylinder, x, r) <= 1e-2 and max_overlap(x, r) <= 1e-3
    assert box_fraction(x, r, *cylinder_core_box(R_CYL, H_CYL, margin=4.0)) >= 0.58
    x, r = packing.fill(cylinder, radii=MIX_RADII, fractions=MIX_FRACTIONS, seed=2, device="cuda:0")
    assert max_protrusion(cylinder, x, r) <= 1e-2 and max_overlap(x, r) <= 1e-3
    for rk, fk in zip(MIX_RADII, MIX_FRACTIONS):
        assert (r[r == rk] ** 3).sum() / (r**3).sum() == pytest.approx(fk, rel=0.05)
    x, _ = packing.fill(cylinder, radius=1.0, method="lattice", device="cuda:0")
    np.testing.assert_array_equal(x, lattice_mono[0])


# ---------------------------------------------------------------- behaviour

def test_seed_is_reproducible(cylinder):
    """Same seed, same packing (the sweeps are Jacobi, so order-independent); another
    seed gives other centres."""
    small = trimesh.creation.cylinder(radius=5.0, height=8.0, sections=32)
    a = packing.fill(small, radius=0.8, seed=7, device=DEVICE)
    b = packing.fill(small, radius=0.8, seed=7, device=DEVICE)
    c = packing.fill(small, radius=0.8, seed=8, device=DEVICE)
    np.testing.assert_array_equal(a[0], b[0])
    assert len(a[0]) != len(c[0]) or not np.allclose(a[0], c[0])


def test_mesh_from_path(tmp_path):
    """A mesh file path works like the mesh (the STL's duplicated vertices are merged by
    trimesh.load); the lattice is anchored at the bounding-box centre, so both give the
    same spheres to float32 rounding of the signed distance."""
    tm = trimesh.creation.box(extents=(6.0, 6.0, 6.0))
    tm.apply_translation([10.0, -3.0, 2.0])
    path = tmp_path / "box.stl"
    tm.export(path)
    xa, _ = packing.fill(tm, radius=1.0, method="lattice", device=DEVICE)
    xb, _ = packing.fill(str(path), radius=1.0, method="lattice", device=DEVICE)
    assert len(xa) > 10
    np.testing.assert_allclose(np.sort(xa, axis=0), np.sort(xb, axis=0), atol=1e-9)
    with pytest.raises(FileNotFoundError):
        packing.fill(str(tmp_path / "missing.stl"), radius=1.0)


def test_import_wdem_does_not_import_trimesh():
    """wdem's core must import without trimesh: a fresh interpreter imports wdem (and
    wdem.packing) and trimesh is not loaded."""
    code = "import sys, wdem, wdem.packing; assert 'trimesh' not in sys.modules, 'trimesh imported'"
    res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert res.returncode == 0, res.stderr


# ---------------------------------------------------------------- input checks

def _holed(tm):
    m = tm.copy()
    m.update_faces(np.arange(1, len(m.faces)))
    return m


def _flipped_face(tm):
    m = tm.copy()
    f = m.faces.copy()
    f[0] = f[0][::-1]
    m.faces = f
    return m


def _inverted(tm):
    m = tm.copy()
    m.invert()
    return m


@pytest.mark.parametrize("broken, hint", [
    (_holed, "fill_holes"),
    (_flipped_face, "fix_normals"),
    (_inverted, "fix_normals"),
])
def test_bad_mesh_errors_say_how_to_fix(broken, hint):
    """A mesh with a hole, one face wound the wrong way, or all normals inwards is
    refused with a ValueError that names the trimesh repair."""
    tm = broken(trimesh.creation.cylinder(radius=3.0, height=4.0, sections=16))
    with pytest.raises(ValueError, match=hint):
        packing.fill(tm, radius=0.5, device=DEVICE)


@pytest.mark.parametrize("kwargs, err, match", [
    (dict(radius=0.0), ValueError, "> 0"),
    (dict(radius=-1.0), ValueError, "> 0"),
    (dict(radius=float("nan")), ValueError, "finite"),
    (dict(radius=float("inf")), ValueError, "finite"),
    (dict(radius=[1.0, 0.5]), TypeError, "radii="),
    (dict(), ValueError, "either radius"),
    (dict(radius=1.0, radii=[1.0]), ValueError, "either radius"),
    (dict(radii=[1.0, 0.5]), ValueError, "need fractions"),
    (dict(radii=[1.0, 0.5], fractions=[0.5, 0.4]), ValueError, "sum to 0.9"),
    (dict(radii=[1.0, 0.5], fractions=[1.0]), ValueError, "one volume fraction per radius"),
    (dict(radii=[1.0, 0.5], fractions=[1.2, -0.2]), ValueError, ">= 0"),
    (dict(radii=[1.0, 1.0], fractions=[0.5, 0.5]), ValueError, "repeat"),
    (dict(radii=[1.0, -0.5], fractions=[0.5, 0.5]), ValueError, "> 0"),
    (dict(radius=1.0, method="random"), ValueError, "unknown method"),
    (dict(radii=[1.0, 0.5], fractions=[0.5, 0.5], method="lattice"), ValueError, "method='dense'"),
    (dict(radius=1.0, method="lattice", lattice="bcc"), ValueError, "unknown lattice"),
    (dict(radius=1.0, packing_fraction=0.8), ValueError, "packing_fraction"),
])
def test_bad_arguments(kwargs, err, match):
    """Each malformed argument is refused with a message that says what to give."""
    tm = trimesh.creation.cylinder(radius=3.0, height=4.0, sections=16)
    with pytest.raises(err, match=match):
        packing.fill(tm, device=DEVICE, **kwargs)


@pytest.mark.parametrize("method", ["dense", "lattice"])
def test_radius_too_large(method):
    """Spheres wider than the body (radius 2 in a cylinder of radius 1.5) are refused
    with a message that says the radius is too large for the volume."""
    tm = trimesh.creation.cylinder(radius=1.5, height=10.0, sections=16)
    with pytest.raises(ValueError, match="too large for the volume"):
        packing.fill(tm, radius=2.0, method=method, device=DEVICE)


def test_wrong_mesh_type():
    """Anything but a Trimesh or a path is refused with a TypeError naming what to give."""
    with pytest.raises(TypeError, match="trimesh.Trimesh"):
        packing.fill(np.zeros((3, 3)), radius=1.0)


@pytest.fixture(scope="module")
def serial_dense(cylinder):
    """The reference of the bitwise tests below: the dense fill of the cylinder on one CPU thread,
    each sweep a per-sphere kernel with a host read after it."""
    one = packing.fill(cylinder, radius=1.0, device="cpu", options=packing.DenseOptions(threads=1))
    assert len(one[0]) > 1000
    return one


def fill_with_relaxer(cylinder, monkeypatch, **attrs):
    """The dense fill of the cylinder on one CPU thread with the relaxer's schedule switches set to
    ``attrs`` (wdem.packing.dense._Relaxer: batched, use_graphs, block_reduce)."""
    from wdem.packing import dense

    class Relaxer(dense._Relaxer):
        def __init__(self, *args, **kwargs):
            super().__init__(*args, **kwargs)
            for name, value in attrs.items():
                setattr(self, name, value)

    monkeypatch.setattr(dense, "_Relaxer", Relaxer)
    return packing.fill(cylinder, radius=1.0, device="cpu", options=packing.DenseOptions(threads=1))


def test_dense_sweeps_on_threads_give_the_serial_packing(cylinder, serial_dense):
    # the Jacobi sweeps move each sphere from the previous positions only, so splitting them over
    # CPU threads (DenseOptions.threads) must give bitwise the same packing as one thread
    one = serial_dense
    two = packing.fill(cylinder, radius=1.0, device="cpu", options=packing.DenseOptions(threads=2))
    three = packing.fill(cylinder, radius=1.0, device="cpu", options=packing.DenseOptions(threads=3))
    for got in (two, three):
        assert np.array_equal(one[0], got[0]) and np.array_equal(one[1], got[1])
    with pytest.raises(ValueError, match="threads must be an integer >= 1"):
        packing.DenseOptions(threads=0)


def test_dense_sweeps_in_device_batches_give_the_same_packing(cylinder, serial_dense, monkeypatch):
    # on a GPU the sweeps run in batches that stop on the device (wdem.packing.kernels.sweep_end:
    # at a stale list, or at the sweep that meets the bounds) with one host read per batch; the
    # same sweeps and decisions as the loop with a read after each, so the same packing, bitwise
    # (run here on the CPU, where the loop is the default; CPU graphs stand for the captured
    # batches of a GPU, replayed)
    from wdem.packing import dense

    monkeypatch.setattr(dense, "_BATCH", 7)  # batches that end between the loop's checks too
    got = fill_with_relaxer(cylinder, monkeypatch, batched=True, use_graphs=True)
    assert np.array_equal(serial_dense[0], got[0]) and np.array_equal(serial_dense[1], got[1])


def test_dense_sweeps_reduced_per_block_give_the_same_packing(cylinder, serial_dense, monkeypatch):
    # on a GPU a sweep's four reductions (drift, overlap, protrusion: maxima; spheres over the
    # bounds: a count) are made over each block of threads with tile reductions before one atomic
    # per block (kernels.relax_step_blocks); maxima and whole-number counts do not depend on the
    # order, so the packing is bitwise the per-sphere kernel's. Run here on the CPU with real
    # blocks of 64 threads (Warp's CPU blocks), the last block partly past the spheres.
    import warp as wp

    from wdem.packing import dense

    monkeypatch.setattr(dense, "_BLOCK", 64)
    monkeypatch.setattr(wp.config, "enable_cpu_blocks", True)
    got = fill_with_relaxer(cylinder, monkeypatch, batched=True, use_graphs=False, block_reduce=True)
    assert len(serial_dense[0]) % 64 != 0
    assert np.array_equal(serial_dense[0], got[0]) and np.array_equal(serial_dense[1], got[1])
