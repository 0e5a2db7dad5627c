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

**Evaluation** (on the device, float64 accumulation, no atomics). On a :class:`Grid` (voxels), the
fields are voxel averages: for the Gaussian the average of ``phi`` over each voxel is exact (a
product of erf differences), so the fields summed over the voxels times the voxel volume give the
totals to rounding (mass, momentum, ``-sum f (x) b``) when the kernel's support lies inside the
grid. For Lucy the voxel centre's value stands for the voxel (the totals then hold to the
quadrature error, about ``1e-4`` relative at ``c / h = 4`` and falling fast). At ``points``, the
fields are the kernel's point values.

The sources (spheres, contact-branch samples, fabric entries) are gathered, not scattered: one
thread per source writes its value, a bin key and, for the Gaussian on a grid, its three per-axis
tables of voxel weights (``K = floor(2 c / h) + 2`` voxels per axis from the voxel of ``x - c``,
erf differences at shared voxel faces, so ``K + 1`` erf evaluations per axis instead of one per
voxel touched); the keys are sorted with their source indices (a stable radix sort), the sorted
runs give each bin its sources, and one thread per voxel (or point) sums the sources of the bins
within its reach and writes its own sums. The bins are blocks of ``B = max(1, floor((K + 1) / 4))``
first voxels per axis on a grid (so a voxel visits at most ``ceil((K - 1) / B) + 1`` bins per axis
and rejects a source with three integer compares), cubes of half the cutoff around points. A
contact's branch samples are gathered in one pass per sample index (at most 16). The bins, and the
sources in a bin, are visited in a fixed order (source index within a bin), so a result repeats
bitwise from run to run on a device, and no float64 atomic is issued (they are slow and contended
on GPUs). The velocity, the kinetic stress and the symmetric tensors are finished on the device.
The cost is linear in the sources and the voxels (points) for a fixed ``c / h``; on the CPU the
gather takes about 0.6 of the time of a scatter onto the voxels (settled beds of 27,000 and
216,000 spheres on a grid of one voxel per sphere, ``w = r``).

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


BIG = 1.0e9  # clamp of the bin coordinate before its integer conversion (sources far outside)


@lru_cache(maxsize=None)
def _kernels(kind: str):
    """Binning and gather kernels of one coarse-graining kernel (grid and point variants, three
    value sizes): sources (spheres, contact-branch samples, fabric entries) are keyed by bin, sorted,
    and one thread per output voxel (point) gathers the sources of the bins in its reach."""
    gauss = kind == "gaussian"
    zero = wp.float64(0.0)
    one = wp.float64(1.0)
    half = wp.float64(0.5)

    @wp.func
    def g_cdf(u: wp.float64, w: wp.float64, c: wp.float64):
        # erf of the clipped offset: differences give the truncated Gaussian's voxel mass
        return wp.erf(wp.clamp(u, -c, c) / (wp.float64(1.4142135623730951) * w))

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
    def ifloor(u: wp.float64):
        return int(wp.floor(wp.clamp(u, wp.float64(-BIG), wp.float64(BIG))))

    @wp.func
    def first_voxels(p: vec3d, lo: vec3d, h: vec3d, c: wp.float64):
        # the first voxel of the source's support along each axis (the voxel of p - c)
        return wp.vec3i(ifloor((p[0] - c - lo[0]) / h[0]), ifloor((p[1] - c - lo[1]) / h[1]),
                        ifloor((p[2] - c - lo[2]) / h[2]))

    @wp.func
    def grid_key(p: vec3d, lo: vec3d, h: vec3d, c: wp.float64, dims: wp.vec3i, K: wp.vec3i, B: wp.vec3i,
                 nb: wp.vec3i, sentinel: int):
        # bin of the shifted first voxel u = k0 + K - 1 in [0, n + K - 2], B voxels per bin and axis;
        # a source whose window of K voxels misses the grid gets the sentinel (sorted last, never read)
        k0 = first_voxels(p, lo, h, c)
        key = int(0)
        ok = True
        for a in range(3):
            u = k0[a] + K[a] - 1
            if u < 0 or k0[a] > dims[a] - 1:
                ok = False
            else:
                key = key * nb[a] + u // B[a]
        if not ok:
            key = sentinel
        return key, k0

    @wp.func
    def point_key(p: vec3d, plo: vec3d, s: wp.float64, nb: wp.vec3i, sentinel: int):
        key = int(0)
        ok = True
        for a in range(3):
            q = ifloor((p[a] - plo[a]) / s)
            if q < 0 or q > nb[a] - 1:
                ok = False
            else:
                key = key * nb[a] + q
        if not ok:
            key = sentinel
        return key

    @wp.func
    def axis_table(table: wp.array(dtype=wp.float64), row: int, p: wp.float64, k0: int, Ka: int, lo: wp.float64,
                   h: wp.float64, w: wp.float64, c: wp.float64, e2h: wp.float64):
        # voxel means of the 1D truncated Gaussian centred at p over voxels k0 .. k0 + Ka - 1: erf
        # differences at shared voxel faces (exactly zero beyond the cutoff)
        e0 = g_cdf(lo + wp.float64(k0) * h - p, w, c)
        for o in range(Ka):
            e1 = g_cdf(lo + wp.float64(k0 + o + 1) * h - p, w, c)
            table[row + o] = (e1 - e0) * e2h
            e0 = e1

    @wp.func
    def key_source(i: int, p: vec3d, live: bool, points: int, lo: vec3d, h: vec3d, dims: wp.vec3i, K: wp.vec3i,
                   B: wp.vec3i, nb: wp.vec3i, sentinel: int, w: wp.float64, c: wp.float64, norm: wp.float64,
                   s: wp.float64, spos: wp.array(dtype=vec3d), keys: wp.array(dtype=int), ids: wp.array(dtype=int),
                   k0s: wp.array(dtype=wp.vec3i), table: wp.array(dtype=wp.float64)):
        # points: plo = lo, bin side s; grid: voxel lattice lo, h, dims with windows K and bins B
        spos[i] = p
        ids[i] = i
        key = sentinel
        if live:
            if points != 0:
                key = point_key(p, lo, s, nb, sentinel)
            else:
                key, k0 = grid_key(p, lo, h, c, dims, K, B, nb, sentinel)
                if wp.static(gauss):
                    if key != sentinel:
                        k0s[i] = k0
                        row = i * (K[0] + K[1] + K[2])
                        axis_table(table, row, p[0], k0[0], K[0], lo[0], h[0], w, c, norm / h[0])
                        axis_table(table, row + K[0], p[1], k0[1], K[1], lo[1], h[1], w, c, norm / h[1])
                        axis_table(table, row + K[0] + K[1], p[2], k0[2], K[2], lo[2], h[2], w, c, norm / h[2])
        keys[i] = key

    @wp.kernel(module="unique", enable_backward=False)
    def particles_src(x: wp.array(dtype=vec3d), v: wp.array(dtype=vec3d), m: wp.array(dtype=wp.float64),
                      vol: wp.array(dtype=wp.float64), points: int, lo: vec3d, h: vec3d, dims: wp.vec3i,
                      K: wp.vec3i, B: wp.vec3i, nb: wp.vec3i, sentinel: int, w: wp.float64, c: wp.float64,
                      norm: wp.float64, s: wp.float64, spos: wp.array(dtype=vec3d), keys: wp.array(dtype=int),
                      ids: wp.array(dtype=int), k0s: wp.array(dtype=wp.vec3i), table: wp.array(dtype=wp.float64),
                      vals: wp.array(dtype=vec11d)):
        i = wp.tid()
        mi = m[i]
        vi = v[i]
        out = vec11d()
        out[0] = mi
        out[1] = vol[i]
        out[2] = mi * vi[0]
        out[3] = mi * vi[1]
        out[4] = mi * vi[2]
        out[5] = mi * vi[0] * vi[0]
        out[6] = mi * vi[1] * vi[1]
        out[7] = mi * vi[2] * vi[2]
        out[8] = mi * vi[0] * vi[1]
        out[9] = mi * vi[0] * vi[2]
        out[10] = mi * vi[1] * vi[2]
        vals[i] = out
        key_source(i, x[i], True, points, lo, h, dims, K, B, nb, sentinel, w, c, norm, s, spos, keys, ids, k0s,
                   table)

    @wp.func
    def samples(b: vec3d, w: wp.float64):
        ns = int(wp.ceil(wp.float64(2.0) * wp.length(b) / w))
        return wp.clamp(ns, 1, 16)

    @wp.kernel(module="unique", enable_backward=False)
    def max_samples(b: wp.array(dtype=vec3d), w: wp.float64, out: wp.array(dtype=int)):
        k = wp.tid()
        ns = samples(b[k], w)
        if ns > out[0]:  # a stale read only costs an extra atomic; the atomic max decides
            wp.atomic_max(out, 0, ns)

    @wp.kernel(module="unique", enable_backward=False)
    def contacts_src(x: wp.array(dtype=vec3d), ri: wp.array(dtype=int), b: wp.array(dtype=vec3d),
                     f: wp.array(dtype=vec3d), q: int, points: int, lo: vec3d, h: vec3d, dims: wp.vec3i,
                     K: wp.vec3i, B: wp.vec3i, nb: wp.vec3i, sentinel: int, w: wp.float64, c: wp.float64,
                     norm: wp.float64, s: wp.float64, spos: wp.array(dtype=vec3d), keys: wp.array(dtype=int),
                     ids: wp.array(dtype=int), k0s: wp.array(dtype=wp.vec3i), table: wp.array(dtype=wp.float64),
                     vals: wp.array(dtype=vec9d)):
        # sample q of contact k's branch line: x_i - (q + 1/2) / n_s b, carrying -f (x) b / n_s
        k = wp.tid()
        bk = b[k]
        fk = f[k]
        ns = samples(bk, w)
        scale = one / wp.float64(ns)
        out = vec9d()
        for a in range(3):
            for e in range(3):
                out[a * 3 + e] = -scale * fk[a] * bk[e]
        vals[k] = out
        t = (wp.float64(q) + half) / wp.float64(ns)
        key_source(k, x[ri[k]] - t * bk, q < ns, points, lo, h, dims, K, B, nb, sentinel, w, c, norm, s, spos,
                   keys, ids, k0s, table)

    @wp.kernel(module="unique", enable_backward=False)
    def fabric_src(x: wp.array(dtype=vec3d), vol: wp.array(dtype=wp.float64), ri: wp.array(dtype=int),
                   rj: wp.array(dtype=int), nrm: wp.array(dtype=vec3d), n_c: int, points: int, lo: vec3d, h: vec3d,
                   dims: wp.vec3i, K: wp.vec3i, B: wp.vec3i, nb: wp.vec3i, sentinel: int, w: wp.float64,
                   c: wp.float64, norm: wp.float64, s: wp.float64, spos: wp.array(dtype=vec3d),
                   keys: wp.array(dtype=int), ids: wp.array(dtype=int), k0s: wp.array(dtype=wp.vec3i),
                   table: wp.array(dtype=wp.float64), vals: wp.array(dtype=vec6d)):
        # entry e < n_c: contact e at its sphere i; e >= n_c: contact e - n_c at sphere j (pairs only)
        e = wp.tid()
        k = e
        row = int(0)
        live = True
        if e < n_c:
            row = ri[k]
        else:
            k = e - n_c
            row = rj[k]
            if row < 0:
                live = False
                row = 0
        nk = nrm[k]
        vi = vol[row]
        out = vec6d()
        out[0] = vi * nk[0] * nk[0]
        out[1] = vi * nk[1] * nk[1]
        out[2] = vi * nk[2] * nk[2]
        out[3] = vi * nk[0] * nk[1]
        out[4] = vi * nk[0] * nk[2]
        out[5] = vi * nk[1] * nk[2]
        vals[e] = out
        key_source(e, x[row], live, points, lo, h, dims, K, B, nb, sentinel, w, c, norm, s, spos, keys, ids, k0s,
                   table)

    @wp.kernel(module="unique", enable_backward=False)
    def bin_ranges(keys: wp.array(dtype=int), n: int, start: wp.array(dtype=int), end: wp.array(dtype=int)):
        # the sorted keys' runs: bin k holds sorted entries start[k] .. end[k] - 1 (empty: 0 .. -1)
        i = wp.tid()
        k = keys[i]
        if i == 0:
            start[k] = i
        elif keys[i - 1] != k:
            start[k] = i
        if i == n - 1:
            end[k] = i + 1
        elif keys[i + 1] != k:
            end[k] = i + 1

    def make(Vk):
        @wp.kernel(module="unique", enable_backward=False)
        def gather_grid(start: wp.array(dtype=int), end: wp.array(dtype=int), ids: wp.array(dtype=int),
                        spos: wp.array(dtype=vec3d), k0s: wp.array(dtype=wp.vec3i),
                        table: wp.array(dtype=wp.float64), vals: wp.array(dtype=Vk), lo: vec3d, h: vec3d,
                        dims: wp.vec3i, K: wp.vec3i, B: wp.vec3i, nb: wp.vec3i, c: wp.float64, norm: wp.float64,
                        acc: wp.array(dtype=Vk)):
            # one thread per voxel: the sources whose window of K voxels holds it lie in the bins of
            # u = ix .. ix + K - 1 per axis; bins and each bin's sources (by index) in a fixed order
            vid = wp.tid()
            iz = vid % dims[2]
            iy = (vid // dims[2]) % dims[1]
            ix = vid // (dims[1] * dims[2])
            rl = K[0] + K[1] + K[2]
            ctr = vec3d(lo[0] + (wp.float64(ix) + half) * h[0], lo[1] + (wp.float64(iy) + half) * h[1],
                        lo[2] + (wp.float64(iz) + half) * h[2])
            tot = Vk()
            for bx in range(ix // B[0], wp.min((ix + K[0] - 1) // B[0], nb[0] - 1) + 1):
                for by in range(iy // B[1], wp.min((iy + K[1] - 1) // B[1], nb[1] - 1) + 1):
                    for bz in range(iz // B[2], wp.min((iz + K[2] - 1) // B[2], nb[2] - 1) + 1):
                        cell = (bx * nb[1] + by) * nb[2] + bz
                        for j in range(start[cell], end[cell]):
                            src = ids[j]
                            wt = zero
                            if wp.static(gauss):
                                k0 = k0s[src]
                                ox = ix - k0[0]
                                oy = iy - k0[1]
                                oz = iz - k0[2]
                                if ox >= 0 and ox < K[0] and oy >= 0 and oy < K[1] and oz >= 0 and oz < K[2]:
                                    row = src * rl
                                    wt = table[row + ox] * table[row + K[0] + oy] * table[row + K[0] + K[1] + oz]
                            else:
                                d = ctr - spos[src]
                                wt = lucy(wp.dot(d, d), c, norm)
                            if wt != zero:
                                tot = tot + wt * vals[src]
            acc[vid] = acc[vid] + tot

        @wp.kernel(module="unique", enable_backward=False)
        def gather_points(start: wp.array(dtype=int), end: wp.array(dtype=int), ids: wp.array(dtype=int),
                          spos: wp.array(dtype=vec3d), vals: wp.array(dtype=Vk), pts: wp.array(dtype=vec3d),
                          plo: vec3d, s: wp.float64, nb: wp.vec3i, w: wp.float64, c: wp.float64, norm: wp.float64,
                          acc: wp.array(dtype=Vk)):
            # one thread per point: the bins within c of it (a small margin against rounding)
            k = wp.tid()
            p = pts[k]
            r = c + wp.float64(1e-9) * s
            b0 = wp.vec3i()
            b1 = wp.vec3i()
            for a in range(3):
                b0[a] = wp.max(ifloor((p[a] - r - plo[a]) / s), 0)
                b1[a] = wp.min(ifloor((p[a] + r - plo[a]) / s), nb[a] - 1)
            tot = Vk()
            for bx in range(b0[0], b1[0] + 1):
                for by in range(b0[1], b1[1] + 1):
                    for bz in range(b0[2], b1[2] + 1):
                        cell = (bx * nb[1] + by) * nb[2] + bz
                        for j in range(start[cell], end[cell]):
                            src = ids[j]
                            wt = point_weight(p - spos[src], w, c, norm)
                            if wt != zero:
                                tot = tot + wt * vals[src]
            acc[k] = acc[k] + tot

        return gather_grid, gather_points

    g11, p11 = make(vec11d)
    g9, p9 = make(vec9d)
    g6, p6 = make(vec6d)
    return dict(particles_src=particles_src, contacts_src=contacts_src, fabric_src=fabric_src,
                max_samples=max_samples, bin_ranges=bin_ranges, gather_grid={11: g11, 9: g9, 6: g6},
                gather_points={11: p11, 9: p9, 6: p6})


@lru_cache(maxsize=None)
def _finalize_kernels():
    """Per-voxel (point) fields from the accumulated sums, on the device: velocity ``p / rho`` and
    kinetic stress ``-(sum m v (x) v phi - p (x) V)`` from the particle sums, the symmetric fabric."""
    zero = wp.float64(0.0)

    @wp.func
    def sym(a: wp.float64, b: wp.float64, c: wp.float64, d: wp.float64, e: wp.float64, f: wp.float64):
        # xx, yy, zz, xy, xz, yz -> the symmetric 3 x 3 tensor
        return wp.mat33d(a, d, e, d, b, f, e, f, c)

    @wp.kernel(module="unique", enable_backward=False)
    def particle_fields(acc: wp.array(dtype=vec11d), rho: wp.array(dtype=wp.float64),
                        nu: wp.array(dtype=wp.float64), mom: wp.array(dtype=vec3d), vel: wp.array(dtype=vec3d),
                        kin: wp.array(dtype=wp.mat33d)):
        k = wp.tid()
        a = acc[k]
        r = a[0]
        p = vec3d(a[2], a[3], a[4])
        v = vec3d()
        if r > zero:
            v = vec3d(p[0] / r, p[1] / r, p[2] / r)
        mvv = sym(a[5], a[6], a[7], a[8], a[9], a[10])
        rho[k] = r
        nu[k] = a[1]
        mom[k] = p
        vel[k] = v
        kin[k] = -(mvv - wp.outer(p, v))

    @wp.kernel(module="unique", enable_backward=False)
    def fabric_fields(acc: wp.array(dtype=vec6d), fab: wp.array(dtype=wp.mat33d)):
        k = wp.tid()
        a = acc[k]
        fab[k] = sym(a[0], a[1], a[2], a[3], a[4], a[5])

    return particle_fields, fabric_fields


def _rows_of_ids(sim) -> "np.ndarray | None":
    """Map sphere ids (as in a ContactNetwork) to rows of ``sim.positions()`` (None: the identity)."""
    if not sim.pooled:
        return None
    ids = sim.ids()
    inv = np.full(int(ids.max(initial=-1)) + 1, -1, dtype=np.int64)
    inv[ids] = np.arange(len(ids))
    return inv


def _bins_for_grid(grid: Grid, c: float) -> dict:
    """Bin layout of a grid evaluation: per axis the window ``K`` of voxels a source's support can
    touch (``2 c / h`` rounded down, plus two), ``B`` shifted first voxels per bin and ``nb`` bins."""
    h = grid.spacing
    K = [int(math.floor(2.0 * c / h[a])) + 2 for a in range(3)]
    B = [max(1, (k + 1) // 4) for k in K]
    nb = [-(-(grid.shape[a] + K[a] - 1) // B[a]) for a in range(3)]
    return dict(K=K, B=B, nb=nb)


def _bins_for_points(pts: np.ndarray, c: float, n_sources: int) -> dict:
    """Bin layout of a point evaluation: cubes of side ``s`` (half the cutoff, coarser where the
    points' box would need too many) over the points' box grown by the cutoff."""
    lo = pts.min(axis=0) - c
    span = pts.max(axis=0) + c - lo
    cap = max(1 << 20, 4 * (n_sources + len(pts)))
    s = max(0.5 * c, float(np.cbrt(np.prod(span + c) / cap)))
    nb = [int(math.floor(span[a] / s)) + 1 for a in range(3)]
    return dict(lo=lo, s=s, nb=nb)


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

    net = sim.contacts() if contacts is None else contacts
    n_c = len(net)
    x = np.asarray(sim.positions(), dtype=np.float64)
    if isinstance(where, Grid):
        grid, pts = where, None
        n_out = int(np.prod(grid.shape))
        lay = _bins_for_grid(grid, c)
        lo, h, dims = vec3d(*grid.lo), vec3d(*grid.spacing), wp.vec3i(*grid.shape)
        K, B, nb = wp.vec3i(*lay["K"]), wp.vec3i(*lay["B"]), wp.vec3i(*lay["nb"])
        s = 1.0
        norm = norm_grid
        rowlen = sum(lay["K"]) if gauss else 0
        mode = 0
    else:
        pts = np.ascontiguousarray(where, dtype=np.float64)
        if pts.ndim != 2 or pts.shape[1] != 3 or not np.all(np.isfinite(pts)):
            raise ValueError(f"coarse_grain: where must be a Grid or finite points of shape (P, 3), got {pts.shape}")
        grid = None
        n_out = pts.shape[0]
        lay = _bins_for_points(pts, c, max(len(x), 2 * n_c)) if n_out else dict(lo=np.zeros(3), s=1.0, nb=[1, 1, 1])
        lo, h, dims = vec3d(*lay["lo"]), vec3d(1.0, 1.0, 1.0), wp.vec3i(1, 1, 1)
        K, B, nb = wp.vec3i(1, 1, 1), wp.vec3i(1, 1, 1), wp.vec3i(*lay["nb"])
        s = lay["s"]
        norm = norm_pt
        rowlen = 0
        mode = 1
        d_pts = wp.array(pts, dtype=vec3d, device=dev)
    n_bins = int(np.prod(lay["nb"]))
    if n_bins >= 2**31 - 1:
        raise ValueError(f"coarse_grain: the evaluation needs {n_bins} bins; use fewer voxels or a wider kernel")
    geo = [mode, lo, h, dims, K, B, nb, n_bins, wp.float64(w), wp.float64(c), wp.float64(norm), wp.float64(s)]
    start = wp.empty(n_bins + 1, dtype=int, device=dev)
    end = wp.empty(n_bins + 1, dtype=int, device=dev)
    dummy_i = wp.empty(1, dtype=wp.vec3i, device=dev)
    dummy_f = wp.empty(1, dtype=wp.float64, device=dev)

    def accumulate(name, n_src, inputs, vec, acc, passes=1):
        """Key, sort and bin ``n_src`` sources, then gather them into ``acc`` (``passes`` source sets)."""
        if n_src == 0 or n_out == 0:
            return
        if n_src * max(rowlen, 1) >= 2**31 - 1 or 2 * n_src >= 2**31 - 1:
            raise ValueError(f"coarse_grain: {n_src} sources with {rowlen} weights each exceed the 2^31 entries of "
                             "a Warp array; use fewer voxels per kernel width (a coarser grid or a smaller width)")
        keys = wp.empty(2 * n_src, dtype=int, device=dev)
        ids = wp.empty(2 * n_src, dtype=int, device=dev)
        spos = wp.empty(n_src, dtype=vec3d, device=dev)
        vals = wp.empty(n_src, dtype=vec, device=dev)
        k0s = wp.empty(n_src, dtype=wp.vec3i, device=dev) if rowlen else dummy_i
        table = wp.empty(n_src * rowlen, dtype=wp.float64, device=dev) if rowlen else dummy_f
        gather = k["gather_grid" if mode == 0 else "gather_points"][vec._length_]
        for q in range(passes):
            pass_in = inputs + ([q] if name == "contacts_src" else [])
            wp.launch(k[name], n_src, pass_in + geo + [spos, keys, ids, k0s, table, vals], device=dev)
            wp.utils.radix_sort_pairs(keys, ids, n_src, 0, max(1, int(n_bins).bit_length()))
            start.zero_()
            end.zero_()
            wp.launch(k["bin_ranges"], n_src, [keys, n_src, start, end], device=dev)
            if mode == 0:
                wp.launch(gather, n_out, [start, end, ids, spos, k0s, table, vals, lo, h, dims, K, B, nb,
                                          wp.float64(c), wp.float64(norm), acc], device=dev)
            else:
                wp.launch(gather, n_out, [start, end, ids, spos, vals, d_pts, lo, wp.float64(s), nb, wp.float64(w),
                                          wp.float64(c), wp.float64(norm), acc], device=dev)

    v = np.asarray(sim.velocities(), dtype=np.float64)
    m = np.asarray(sim.masses(), dtype=np.float64)
    r = np.asarray(sim.radii(), dtype=np.float64)
    vol = 4.0 / 3.0 * math.pi * r**3
    d_x = wp.array(x, dtype=vec3d, device=dev)
    d_vol = wp.array(vol, dtype=wp.float64, device=dev)
    acc_p = wp.zeros(n_out, dtype=vec11d, device=dev)
    accumulate("particles_src", len(x), [d_x, wp.array(v, dtype=vec3d, device=dev),
                                         wp.array(m, dtype=wp.float64, device=dev), d_vol], vec11d, acc_p)
    rows = _rows_of_ids(sim)
    acc_c = wp.zeros(n_out, dtype=vec9d, device=dev)
    fab = None
    if n_c:
        ri = np.ascontiguousarray(net.i if rows is None else rows[net.i], dtype=np.int32)
        d_ri = wp.array(ri, dtype=int, device=dev)
        d_b = wp.array(np.ascontiguousarray(net.branch, dtype=np.float64), dtype=vec3d, device=dev)
        n_s = wp.zeros(1, dtype=int, device=dev)
        wp.launch(k["max_samples"], n_c, [d_b, wp.float64(w), n_s], device=dev)
        accumulate("contacts_src", n_c, [d_x, d_ri, d_b, wp.array(np.ascontiguousarray(net.force, dtype=np.float64),
                                                                   dtype=vec3d, device=dev)],
                   vec9d, acc_c, passes=int(n_s.numpy()[0]))
    if fabric:
        acc_f = wp.zeros(n_out, dtype=vec6d, device=dev)
        if n_c:
            j = np.asarray(net.j)
            rj = np.where(j >= 0, j if rows is None else rows[np.maximum(j, 0)], -1).astype(np.int32)
            accumulate("fabric_src", 2 * n_c, [d_x, d_vol, d_ri, wp.array(rj, dtype=int, device=dev),
                                               wp.array(np.ascontiguousarray(net.normal, dtype=np.float64),
                                                        dtype=vec3d, device=dev), n_c], vec6d, acc_f)
        fab = wp.empty(n_out, dtype=wp.mat33d, device=dev)
        if n_out:
            wp.launch(_finalize_kernels()[1], n_out, [acc_f, fab], device=dev)
        fab = fab.numpy()
    rho, nu = (wp.empty(n_out, dtype=wp.float64, device=dev) for _ in range(2))
    mom, vel = (wp.empty(n_out, dtype=vec3d, device=dev) for _ in range(2))
    kin = wp.empty(n_out, dtype=wp.mat33d, device=dev)
    if n_out:
        wp.launch(_finalize_kernels()[0], n_out, [acc_p, rho, nu, mom, vel, kin], device=dev)
    del acc_p
    shape = grid.shape if grid is not None else (n_out,)
    out = CoarseFields(
        density=rho.numpy().reshape(shape), solid_fraction=nu.numpy().reshape(shape),
        momentum=mom.numpy().reshape(shape + (3,)), velocity=vel.numpy().reshape(shape + (3,)),
        kinetic_stress=kin.numpy().reshape(shape + (3, 3)), contact_stress=acc_c.numpy().reshape(shape + (3, 3)),
        fabric=None if fab is None else fab.reshape(shape + (3, 3)), width=w, kernel=kernel, grid=grid, points=pts,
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
