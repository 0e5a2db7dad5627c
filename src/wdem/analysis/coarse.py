r"""Coarse-grained continuum fields of a particle state, after Goldhirsch (2010) and Weinhart et al. (2012).

Goldhirsch, I. (2010), "Stress, stress asymmetry and couple stress: from discrete particles to
continuous fields", *Granular Matter* 12, 239-252. Weinhart, T., Thornton, A. R., Luding, S. and
Bokhove, O. (2012), "From discrete particles to continuum fields near a boundary", *Granular
Matter* 14, 289-294. These are the fields that MercuryDPM's coarse graining gives and that DEM
results are compared with continuum models and experiments by.

With a coarse-graining kernel ``phi`` [1/length^3] that integrates to one, sphere i of mass
``m_i``, volume ``V_i = 4/3 pi r_i^3``, centre ``x_i`` and velocity ``v_i``:

- density ``rho(r) = sum_i m_i phi(r - x_i)`` [mass/length^3]; solid fraction
  ``nu(r) = sum_i V_i phi(r - x_i)`` [-] (the sphere's volume counted at its centre);
- momentum ``p(r) = sum_i m_i v_i phi(r - x_i)`` [mass/(length^2 time)] and velocity
  ``V = p / rho`` [length/time] (zero where ``rho = 0``);
- kinetic stress ``sigma_k(r) = -sum_i m_i v'_i (x) v'_i phi(r - x_i)`` with the fluctuation
  ``v'_i = v_i - V(r)``, evaluated as ``-(sum_i m_i v_i (x) v_i phi - p (x) p / rho)``
  [force/length^2];
- contact stress, pairs counted once with the force ``f`` on i and the branch vector
  ``b = x_i - x_j``, wall contacts with ``b = x_i - c`` (``c`` the contact point on the wall):
  ``sigma_c(r) = -sum_c f_c (x) b_c int_0^1 phi(r - x_i + s b_c) ds`` [force/length^2]: the
  force is spread along the branch, so ``sigma_c`` integrates over space to exactly
  ``-sum_c f_c (x) b_c``; the line integral is the midpoint rule with
  ``n_s = min(16, ceil(2 |b| / w))`` points (at least one), which keeps that integral exact;
- ``stress = sigma_k + sigma_c`` [force/length^2]. The sign is Cauchy's (tension positive, the
  convention of both papers): a resting bed has ``stress_zz < 0``; the pressure is
  ``-tr(stress) / 3``. The momentum balance reads ``d(rho V)/dt + div(rho V V) = div(stress) +
  rho g``;
- fabric tensor (``fabric=True``): ``F(r) = sum_i V_i sum_{c of i} n_c (x) n_c phi(r - x_i)`` [-],
  each contact counted at both of its spheres (at the sphere for a wall); ``tr F`` is the local
  solid fraction times the coordination number.

The contacts (:meth:`wdem.Simulation.contacts`) are the forces the next step applies from this
state: a static packing's ``sigma_c`` balances its weight exactly.

**Kernels** (``width = w`` [length] is the standard deviation along each axis for both):

- ``"gaussian"``: ``phi(r) = prod_a g(r_a)``, ``g(x) = exp(-x^2 / (2 w^2)) / (sqrt(2 pi) w
  erf(3 / sqrt 2))`` for ``|x| < 3 w``, 0 beyond: the isotropic Gaussian, cut off at three widths
  along each axis (a cube) and renormalised so that it integrates to one;
- ``"lucy"``: Lucy's (1977) polynomial ``phi(r) = 105 / (16 pi c^3) (1 + s^2 (-6 + s (8 - 3 s)))``
  for ``s = |r| / c < 1``, with the cutoff ``c = sqrt(12) w`` (then its standard deviation per
  axis is ``w``); it is twice continuously differentiable at the cutoff.

Weinhart et al. find fields independent of ``w`` for ``w`` between about a particle radius and a
diameter in a steady flow; smaller widths resolve layering, larger ones smooth gradients.

**Evaluation** (on the device, float64 accumulation). On a :class:`Grid` (voxels), the fields are
voxel averages: for the Gaussian the average of ``phi`` over each voxel is exact (a product of
erf differences), so the fields summed over the voxels times the voxel volume give the totals to
rounding (mass, momentum, ``-sum f (x) b``) when the kernel's support lies inside the grid. For
Lucy the voxel centre's value stands for the voxel (the totals then hold to the quadrature
error, about ``1e-4`` relative at ``c / h = 4`` and falling fast). At ``points``, the fields are
the kernel's point values. Each sphere, contact sample and fabric entry is scattered onto the
voxels (points) within the cutoff with atomic adds: the last bits of a CUDA result may vary from
run to run.

:func:`write_vti` writes the fields of a grid as VTK image data (``.vti``) for ParaView.
"""

import base64
import math
import os
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path

import numpy as np
import warp as wp

__all__ = ["Grid", "CoarseFields", "coarse_grain", "write_vti"]

KERNELS = ("gaussian", "lucy")
GAUSS_CUT = 3.0  # the Gaussian's cutoff per axis [widths]
LUCY_CUT = math.sqrt(12.0)  # Lucy's cutoff radius [widths]

vec3d = wp.vec3d
vec11d = wp.types.vector(11, wp.float64)
vec9d = wp.types.vector(9, wp.float64)
vec6d = wp.types.vector(6, wp.float64)


@dataclass(frozen=True)
class Grid:
    """A box ``[lo, hi]`` [length] cut into ``shape = (nx, ny, nz)`` voxels.

    Voxel ``(a, b, c)`` spans ``lo + (a, b, c) h`` to ``lo + (a + 1, b + 1, c + 1) h`` with
    ``h = (hi - lo) / shape``; its centre is where the fields are drawn in ParaView.
    """

    lo: tuple
    hi: tuple
    shape: tuple

    def __post_init__(self) -> None:
        lo = tuple(float(v) for v in np.asarray(self.lo, dtype=np.float64).reshape(3))
        hi = tuple(float(v) for v in np.asarray(self.hi, dtype=np.float64).reshape(3))
        shape = np.asarray(self.shape).reshape(-1)
        if shape.size == 1:
            shape = np.repeat(shape, 3)
        shape = tuple(int(v) for v in shape)
        if len(shape) != 3 or min(shape) < 1:
            raise ValueError(f"Grid: shape must be three voxel counts >= 1, got {self.shape!r}")
        if not all(b > a for a, b in zip(lo, hi)) or not all(map(math.isfinite, lo + hi)):
            raise ValueError(f"Grid: need finite lo < hi on every axis, got lo={lo}, hi={hi}")
        object.__setattr__(self, "lo", lo)
        object.__setattr__(self, "hi", hi)
        object.__setattr__(self, "shape", shape)

    @property
    def spacing(self) -> np.ndarray:
        """Voxel size ``h`` along each axis [length]."""
        return (np.asarray(self.hi) - np.asarray(self.lo)) / np.asarray(self.shape)

    @property
    def voxel_volume(self) -> float:
        """Volume of one voxel [length^3]."""
        return float(np.prod(self.spacing))

    def centres(self, axis: int) -> np.ndarray:
        """Voxel-centre coordinates along ``axis`` [length]."""
        h = self.spacing[axis]
        return self.lo[axis] + (np.arange(self.shape[axis]) + 0.5) * h

    def points(self) -> np.ndarray:
        """(nx, ny, nz, 3) voxel centres [length]."""
        return np.stack(np.meshgrid(*(self.centres(a) for a in range(3)), indexing="ij"), axis=-1)


@dataclass
class CoarseFields:
    """Coarse-grained fields (:func:`coarse_grain`), numpy float64, on ``grid`` (arrays of shape
    ``(nx, ny, nz, ...)``) or at ``points`` (shape ``(P, ...)``); units in :mod:`wdem.analysis.coarse`.

    Attributes:
        density: mass density [mass/length^3].
        solid_fraction: [-].
        momentum: (..., 3) momentum density [mass/(length^2 time)].
        velocity: (..., 3) [length/time].
        kinetic_stress: (..., 3, 3) [force/length^2].
        contact_stress: (..., 3, 3) [force/length^2].
        fabric: (..., 3, 3) [-], or None.
        width: kernel width w [length]; kernel: its name; grid / points: where.
    """

    density: np.ndarray
    solid_fraction: np.ndarray
    momentum: np.ndarray
    velocity: np.ndarray
    kinetic_stress: np.ndarray
    contact_stress: np.ndarray
    fabric: "np.ndarray | None"
    width: float
    kernel: str
    grid: "Grid | None" = None
    points: "np.ndarray | None" = None

    @property
    def stress(self) -> np.ndarray:
        """(..., 3, 3) total stress, kinetic plus contact [force/length^2] (tension positive)."""
        return self.kinetic_stress + self.contact_stress

    @property
    def pressure(self) -> np.ndarray:
        """``-tr(stress) / 3`` [force/length^2] (compression positive)."""
        return -np.trace(self.stress, axis1=-2, axis2=-1) / 3.0

    def integral(self, name: str) -> np.ndarray:
        """A field summed over the grid times the voxel volume (its integral over the box)."""
        if self.grid is None:
            raise ValueError("CoarseFields.integral: the fields were evaluated at points, not on a grid")
        a = getattr(self, name) if name != "stress" else self.stress
        return a.sum(axis=(0, 1, 2)) * self.grid.voxel_volume


@lru_cache(maxsize=None)
def _kernels(kind: str):
    """Scatter kernels of one coarse-graining kernel (grid and point variants, three value sizes)."""
    gauss = kind == "gaussian"
    zero = wp.float64(0.0)
    one = wp.float64(1.0)

    @wp.func
    def g_cdf(u: wp.float64, w: wp.float64, c: wp.float64):
        # erf of the clipped offset: differences give the truncated Gaussian's voxel mass
        return wp.erf(wp.clamp(u, -c, c) / (wp.float64(1.4142135623730951) * w))

    @wp.func
    def axis_weight(x: wp.float64, a: wp.float64, h: wp.float64, w: wp.float64, c: wp.float64, e2h: wp.float64):
        # mean of the 1D truncated Gaussian centred at x over the voxel [a, a + h]
        return (g_cdf(a + h - x, w, c) - g_cdf(a - x, w, c)) * e2h

    @wp.func
    def lucy(r2: wp.float64, c: wp.float64, norm: wp.float64):
        s2 = r2 / (c * c)
        out = zero
        if s2 < one:
            s = wp.sqrt(s2)
            out = norm * (one + s2 * (wp.float64(-6.0) + s * (wp.float64(8.0) - wp.float64(3.0) * s)))
        return out

    @wp.func
    def point_weight(d: vec3d, w: wp.float64, c: wp.float64, norm: wp.float64):
        out = zero
        if wp.static(gauss):
            if wp.abs(d[0]) < c and wp.abs(d[1]) < c and wp.abs(d[2]) < c:
                out = norm * wp.exp(-wp.dot(d, d) / (wp.float64(2.0) * w * w))
        else:
            out = lucy(wp.dot(d, d), c, norm)
        return out

    @wp.func
    def voxel_range(x: wp.float64, lo: wp.float64, h: wp.float64, c: wp.float64, n: int):
        a = int(wp.floor((x - c - lo) / h))
        b = int(wp.floor((x + c - lo) / h))
        return wp.max(a, 0), wp.min(b, n - 1)

    def make(Vk):
        @wp.func
        def splat_grid(acc: wp.array(dtype=Vk), x: vec3d, val: Vk, lo: vec3d, h: vec3d, dims: wp.vec3i,
                       w: wp.float64, c: wp.float64, norm: wp.float64):
            # norm: 1 / (2 erf(c / (sqrt 2 w)) h_a)^(per axis) folded into e2h for the Gaussian; Lucy's constant
            x0, x1 = voxel_range(x[0], lo[0], h[0], c, dims[0])
            y0, y1 = voxel_range(x[1], lo[1], h[1], c, dims[1])
            z0, z1 = voxel_range(x[2], lo[2], h[2], c, dims[2])
            for ix in range(x0, x1 + 1):
                ax = lo[0] + wp.float64(ix) * h[0]
                wx = one
                if wp.static(gauss):
                    wx = axis_weight(x[0], ax, h[0], w, c, norm / h[0])
                for iy in range(y0, y1 + 1):
                    ay = lo[1] + wp.float64(iy) * h[1]
                    wy = one
                    if wp.static(gauss):
                        wy = axis_weight(x[1], ay, h[1], w, c, norm / h[1])
                    for iz in range(z0, z1 + 1):
                        az = lo[2] + wp.float64(iz) * h[2]
                        wt = zero
                        if wp.static(gauss):
                            wt = wx * wy * axis_weight(x[2], az, h[2], w, c, norm / h[2])
                        else:
                            half = wp.float64(0.5)
                            d = vec3d(ax + half * h[0], ay + half * h[1], az + half * h[2]) - x
                            wt = lucy(wp.dot(d, d), c, norm)
                        if wt != zero:
                            wp.atomic_add(acc, (ix * dims[1] + iy) * dims[2] + iz, wt * val)

        @wp.func
        def splat_points(acc: wp.array(dtype=Vk), x: vec3d, val: Vk, grid: wp.uint64, pts: wp.array(dtype=vec3d),
                         w: wp.float64, c: wp.float64, norm: wp.float64, reach: float):
            xq = wp.vec3(wp.float32(x[0]), wp.float32(x[1]), wp.float32(x[2]))
            for k in wp.hash_grid_query(grid, xq, reach):
                wt = point_weight(pts[k] - x, w, c, norm)
                if wt != zero:
                    wp.atomic_add(acc, k, wt * val)

        return splat_grid, splat_points

    g11, p11 = make(vec11d)
    g9, p9 = make(vec9d)
    g6, p6 = make(vec6d)

    @wp.func
    def particle_value(m: wp.float64, vol: wp.float64, v: vec3d):
        out = vec11d()
        out[0] = m
        out[1] = vol
        out[2] = m * v[0]
        out[3] = m * v[1]
        out[4] = m * v[2]
        out[5] = m * v[0] * v[0]
        out[6] = m * v[1] * v[1]
        out[7] = m * v[2] * v[2]
        out[8] = m * v[0] * v[1]
        out[9] = m * v[0] * v[2]
        out[10] = m * v[1] * v[2]
        return out

    @wp.func
    def samples(b: vec3d, w: wp.float64):
        ns = int(wp.ceil(wp.float64(2.0) * wp.length(b) / w))
        return wp.clamp(ns, 1, 16)

    @wp.func
    def contact_value(f: vec3d, b: vec3d, scale: wp.float64):
        out = vec9d()
        for a in range(3):
            for q in range(3):
                out[a * 3 + q] = -scale * f[a] * b[q]
        return out

    @wp.func
    def fabric_value(nrm: vec3d, vol: wp.float64):
        out = vec6d()
        out[0] = vol * nrm[0] * nrm[0]
        out[1] = vol * nrm[1] * nrm[1]
        out[2] = vol * nrm[2] * nrm[2]
        out[3] = vol * nrm[0] * nrm[1]
        out[4] = vol * nrm[0] * nrm[2]
        out[5] = vol * nrm[1] * nrm[2]
        return out

    @wp.kernel(module="unique", enable_backward=False)
    def particles_grid(x: wp.array(dtype=vec3d), v: wp.array(dtype=vec3d), m: wp.array(dtype=wp.float64),
                       vol: wp.array(dtype=wp.float64), lo: vec3d, h: vec3d, dims: wp.vec3i, w: wp.float64,
                       c: wp.float64, norm: wp.float64, acc: wp.array(dtype=vec11d)):
        i = wp.tid()
        g11(acc, x[i], particle_value(m[i], vol[i], v[i]), lo, h, dims, w, c, norm)

    @wp.kernel(module="unique", enable_backward=False)
    def particles_points(x: wp.array(dtype=vec3d), v: wp.array(dtype=vec3d), m: wp.array(dtype=wp.float64),
                         vol: wp.array(dtype=wp.float64), grid: wp.uint64, pts: wp.array(dtype=vec3d), w: wp.float64,
                         c: wp.float64, norm: wp.float64, reach: float, acc: wp.array(dtype=vec11d)):
        i = wp.tid()
        p11(acc, x[i], particle_value(m[i], vol[i], v[i]), grid, pts, w, c, norm, reach)

    @wp.kernel(module="unique", enable_backward=False)
    def contacts_grid(xi: wp.array(dtype=vec3d), b: wp.array(dtype=vec3d), f: wp.array(dtype=vec3d), lo: vec3d,
                      h: vec3d, dims: wp.vec3i, w: wp.float64, c: wp.float64, norm: wp.float64,
                      acc: wp.array(dtype=vec9d)):
        k = wp.tid()
        bk = b[k]
        ns = samples(bk, w)
        val = contact_value(f[k], bk, one / wp.float64(ns))
        for q in range(ns):
            s = (wp.float64(q) + wp.float64(0.5)) / wp.float64(ns)
            g9(acc, xi[k] - s * bk, val, lo, h, dims, w, c, norm)

    @wp.kernel(module="unique", enable_backward=False)
    def contacts_points(xi: wp.array(dtype=vec3d), b: wp.array(dtype=vec3d), f: wp.array(dtype=vec3d),
                        grid: wp.uint64, pts: wp.array(dtype=vec3d), w: wp.float64, c: wp.float64, norm: wp.float64,
                        reach: float, acc: wp.array(dtype=vec9d)):
        k = wp.tid()
        bk = b[k]
        ns = samples(bk, w)
        val = contact_value(f[k], bk, one / wp.float64(ns))
        for q in range(ns):
            s = (wp.float64(q) + wp.float64(0.5)) / wp.float64(ns)
            p9(acc, xi[k] - s * bk, val, grid, pts, w, c, norm, reach)

    @wp.kernel(module="unique", enable_backward=False)
    def fabric_grid(x: wp.array(dtype=vec3d), nrm: wp.array(dtype=vec3d), vol: wp.array(dtype=wp.float64), lo: vec3d,
                    h: vec3d, dims: wp.vec3i, w: wp.float64, c: wp.float64, norm: wp.float64,
                    acc: wp.array(dtype=vec6d)):
        k = wp.tid()
        g6(acc, x[k], fabric_value(nrm[k], vol[k]), lo, h, dims, w, c, norm)

    @wp.kernel(module="unique", enable_backward=False)
    def fabric_points(x: wp.array(dtype=vec3d), nrm: wp.array(dtype=vec3d), vol: wp.array(dtype=wp.float64),
                      grid: wp.uint64, pts: wp.array(dtype=vec3d), w: wp.float64, c: wp.float64, norm: wp.float64,
                      reach: float, acc: wp.array(dtype=vec6d)):
        k = wp.tid()
        p6(acc, x[k], fabric_value(nrm[k], vol[k]), grid, pts, w, c, norm, reach)

    return dict(particles_grid=particles_grid, particles_points=particles_points, contacts_grid=contacts_grid,
                contacts_points=contacts_points, fabric_grid=fabric_grid, fabric_points=fabric_points)


def _sym(a: np.ndarray) -> np.ndarray:
    """(..., 6) xx, yy, zz, xy, xz, yz -> (..., 3, 3)."""
    out = np.empty(a.shape[:-1] + (3, 3))
    for k, (p, q) in enumerate([(0, 0), (1, 1), (2, 2), (0, 1), (0, 2), (1, 2)]):
        out[..., p, q] = a[..., k]
        out[..., q, p] = a[..., k]
    return out


def _rows_of_ids(sim) -> "np.ndarray | None":
    """Map sphere ids (as in a ContactNetwork) to rows of ``sim.positions()`` (None: the identity)."""
    if not sim.pooled:
        return None
    ids = sim.ids()
    inv = np.full(int(ids.max(initial=-1)) + 1, -1, dtype=np.int64)
    inv[ids] = np.arange(len(ids))
    return inv


def coarse_grain(sim, where, width: float, kernel: str = "gaussian", *, contacts=None, fabric: bool = False,
                 device=None) -> CoarseFields:
    """Coarse-grained fields of ``sim``'s current state (see :mod:`wdem.analysis.coarse`).

    Args:
        sim: a :class:`wdem.Simulation`.
        where: a :class:`Grid` (voxel averages) or an (P, 3) array of points [length].
        width: the kernel's standard deviation per axis ``w`` [length], > 0 (the Gaussian is cut
            off at ``3 w`` per axis, Lucy's kernel at ``sqrt(12) w``).
        kernel: ``"gaussian"`` or ``"lucy"``.
        contacts: the :class:`wdem.analysis.ContactNetwork` of this state (default:
            ``sim.contacts()``).
        fabric: also the fabric tensor.
        device: Warp device of the evaluation (default the simulation's).

    Returns:
        :class:`CoarseFields`.
    """
    if kernel not in KERNELS:
        raise ValueError(f"coarse_grain: kernel must be one of {KERNELS}, got {kernel!r}")
    w = float(width)
    if not (math.isfinite(w) and w > 0.0):
        raise ValueError(f"coarse_grain: width must be finite and > 0 [length], got {width!r}")
    dev = wp.get_device(device if device is not None else sim.device)
    k = _kernels(kernel)
    gauss = kernel == "gaussian"
    c = (GAUSS_CUT if gauss else LUCY_CUT) * w
    if gauss:
        e = math.erf(GAUSS_CUT / math.sqrt(2.0))
        norm_pt = 1.0 / (math.sqrt(2.0 * math.pi) * w * e) ** 3
        norm_grid = 1.0 / (2.0 * e)  # per axis, divided by h in the kernel
    else:
        norm_pt = norm_grid = 105.0 / (16.0 * math.pi * c**3)

    if isinstance(where, Grid):
        grid, pts = where, None
        n_out = int(np.prod(grid.shape))
        geo = [vec3d(*grid.lo), vec3d(*grid.spacing), wp.vec3i(*grid.shape)]
        tail = [wp.float64(w), wp.float64(c), wp.float64(norm_grid)]
        mode = "grid"
    else:
        pts = np.ascontiguousarray(where, dtype=np.float64)
        if pts.ndim != 2 or pts.shape[1] != 3 or not np.all(np.isfinite(pts)):
            raise ValueError(f"coarse_grain: where must be a Grid or finite points of shape (P, 3), got {pts.shape}")
        grid = None
        n_out = pts.shape[0]
        d_pts = wp.array(pts, dtype=vec3d, device=dev)
        reach = c * (math.sqrt(3.0) if gauss else 1.0)
        cell = max(reach, 1e-12)
        hg = wp.HashGrid(64, 64, 64, device=dev)
        hg.build(wp.array(pts.astype(np.float32), dtype=wp.vec3, device=dev), float(cell))
        geo = [hg.id, d_pts]
        tail = [wp.float64(w), wp.float64(c), wp.float64(norm_pt), float(reach * (1.0 + 1e-6) + 1e-7 * cell)]
        mode = "points"

    def run(name, dim, inputs, vec):
        acc = wp.zeros(n_out, dtype=vec, device=dev)
        if dim:
            if mode == "grid":
                wp.launch(k[f"{name}_grid"], dim, inputs + geo + tail + [acc], device=dev)
            else:
                wp.launch(k[f"{name}_points"], dim, inputs + geo + tail + [acc], device=dev)
        return acc

    x = np.asarray(sim.positions(), dtype=np.float64)
    v = np.asarray(sim.velocities(), dtype=np.float64)
    m = np.asarray(sim.masses(), dtype=np.float64)
    r = np.asarray(sim.radii(), dtype=np.float64)
    vol = 4.0 / 3.0 * math.pi * r**3
    d_x = wp.array(x, dtype=vec3d, device=dev)
    d_vol = wp.array(vol, dtype=wp.float64, device=dev)
    acc_p = run("particles", len(x), [d_x, wp.array(v, dtype=vec3d, device=dev), wp.array(m, dtype=wp.float64,
                                                                                       device=dev), d_vol], vec11d)
    net = sim.contacts() if contacts is None else contacts
    rows = _rows_of_ids(sim)
    ri = net.i if rows is None else rows[net.i]
    xi = x[ri] if len(net) else np.zeros((0, 3))
    acc_c = run("contacts", len(net), [wp.array(xi, dtype=vec3d, device=dev),
                                      wp.array(net.branch, dtype=vec3d, device=dev),
                                      wp.array(net.force, dtype=vec3d, device=dev)], vec9d)
    fab = None
    if fabric:
        pair = net.j >= 0
        rj = net.j[pair] if rows is None else rows[net.j[pair]]
        fx = np.concatenate([xi, x[rj]]) if len(net) else np.zeros((0, 3))
        fn = np.concatenate([net.normal, net.normal[pair]])
        fv = np.concatenate([vol[ri], vol[rj]]) if len(net) else np.zeros(0)
        acc_f = run("fabric", len(fx), [wp.array(fx, dtype=vec3d, device=dev), wp.array(fn, dtype=vec3d, device=dev),
                                        wp.array(fv, dtype=wp.float64, device=dev)], vec6d)
        fab = acc_f.numpy()
    P = acc_p.numpy()
    C = acc_c.numpy()
    shape = grid.shape if grid is not None else (n_out,)
    rho = P[:, 0]
    mom = P[:, 2:5]
    with np.errstate(invalid="ignore", divide="ignore"):
        vel = np.where(rho[:, None] > 0.0, mom / np.where(rho > 0.0, rho, 1.0)[:, None], 0.0)
    mvv = _sym(P[:, 5:11])
    kin = -(mvv - np.einsum("pa,pb->pab", mom, vel))
    out = CoarseFields(
        density=rho.reshape(shape), solid_fraction=P[:, 1].reshape(shape), momentum=mom.reshape(shape + (3,)),
        velocity=vel.reshape(shape + (3,)), kinetic_stress=kin.reshape(shape + (3, 3)),
        contact_stress=C.reshape(shape + (3, 3)), fabric=None if fab is None else _sym(fab).reshape(shape + (3, 3)),
        width=w, kernel=kernel, grid=grid, points=pts,
    )
    return out


def write_vti(path: "str | os.PathLike", fields: CoarseFields) -> Path:
    """Write grid fields as a VTK XML image (``.vti``, point data at the voxel centres) for ParaView:
    ``density``, ``solid_fraction``, ``velocity``, ``pressure``, ``stress``, ``contact_stress``,
    ``kinetic_stress`` (nine components, row-major) and ``fabric`` when present, in the
    simulation's units (origin and spacing [length], stress [force/length^2]). Returns the path."""
    if fields.grid is None:
        raise ValueError("write_vti: the fields were evaluated at points; give coarse_grain a Grid")
    g = fields.grid
    path = Path(path)
    nx, ny, nz = g.shape
    h = g.spacing
    origin = np.asarray(g.lo) + 0.5 * h
    arrays = {"density": fields.density, "solid_fraction": fields.solid_fraction, "velocity": fields.velocity,
              "pressure": fields.pressure, "stress": fields.stress, "contact_stress": fields.contact_stress,
              "kinetic_stress": fields.kinetic_stress}
    if fields.fabric is not None:
        arrays["fabric"] = fields.fabric
    parts = []
    for name, a in arrays.items():
        comps = int(np.prod(a.shape[3:])) if a.ndim > 3 else 1
        # VTK image points run x fastest: (nz, ny, nx, comps) in C order
        flat = np.ascontiguousarray(np.moveaxis(a.reshape(nx, ny, nz, comps), (0, 1, 2), (2, 1, 0)), dtype="<f8")
        raw = flat.tobytes()
        blob = base64.b64encode(np.uint64(len(raw)).tobytes() + raw).decode("ascii")
        parts.append(f'        <DataArray type="Float64" Name="{name}" NumberOfComponents="{comps}" '
                     f'format="binary">\n{blob}\n        </DataArray>\n')
    extent = f"0 {nx - 1} 0 {ny - 1} 0 {nz - 1}"
    text = ('<?xml version="1.0"?>\n'
            '<VTKFile type="ImageData" version="1.0" byte_order="LittleEndian" header_type="UInt64">\n'
            f'  <ImageData WholeExtent="{extent}" Origin="{" ".join(repr(float(v)) for v in origin)}" '
            f'Spacing="{" ".join(repr(float(v)) for v in h)}">\n'
            f'    <Piece Extent="{extent}">\n      <PointData Scalars="density">\n'
            + "".join(parts) + '      </PointData>\n    </Piece>\n  </ImageData>\n</VTKFile>\n')
    path.write_text(text)
    return path


def read_vti(path: "str | os.PathLike") -> dict:
    """Read back a :func:`write_vti` file: ``{name: (nx, ny, nz[, comps]) array}`` plus ``origin`` and
    ``spacing`` (for checks and scripts without VTK)."""
    import xml.etree.ElementTree as ET

    root = ET.parse(path).getroot()
    img = root.find("ImageData")
    ext = [int(v) for v in img.get("WholeExtent").split()]
    nx, ny, nz = ext[1] + 1, ext[3] + 1, ext[5] + 1
    out = {"origin": np.array(img.get("Origin").split(), float), "spacing": np.array(img.get("Spacing").split(), float)}
    for da in img.iter("DataArray"):
        raw = base64.b64decode(da.text.strip())
        size = int(np.frombuffer(raw[:8], "<u8")[0])
        comps = int(da.get("NumberOfComponents"))
        a = np.frombuffer(raw[8:8 + size], "<f8").reshape(nz, ny, nx, comps)
        a = np.moveaxis(a, (0, 1, 2), (2, 1, 0))
        out[da.get("Name")] = a[..., 0] if comps == 1 else a
    return out
