"""Random dense packing by collective rearrangement (overlap relaxation).

Algorithm (the collective-rearrangement idea of Jodrey & Tory, Phys. Rev. A 32, 2347
(1985), with the overlaps removed by minimising a soft-sphere penalty energy as in
jamming studies, O'Hern et al., Phys. Rev. E 68, 011306 (2003)):

1. **Count.** For a target packing fraction ``phi`` and volume fractions ``f_k``
   of the radii ``r_k`` the class counts are

       N_k = round(f_k * phi * V_w / (4/3 pi r_k^3)),

   where ``V_w`` is the volume at a depth of at least ``alpha r*`` below the surface
   (``r* = sum_k f_k r_k``), estimated by Monte Carlo from uniform points in the
   bounding box (``V_w ~ V_box * share of points with s >= alpha r*``, ``s`` the signed
   distance). ``alpha`` sets how much of the wall layer counts as volume to fill: the
   relaxation presses spheres into a dense first layer at the wall, taking them from the
   interior. The interior solid fraction (the volume fraction of the core at least 4
   radii inside the surface) grows with ``N`` until the bulk nears jamming (about 0.64
   for equal spheres), and a body with more wall per volume needs relatively more
   spheres for the same interior; ``alpha = 0.3`` with ``phi = 0.625`` gives equal
   spheres an interior of 0.618 to 0.628 (mean 0.6226 over eight fills: cylinders of
   radius 12 and 14 radii, tori with tubes of 8 and 26 radii; measured with this
   algorithm; ``alpha = 0.45`` with ``phi = 0.62``, the earlier setting, gave 0.603 to
   0.617 on the 12-radii cylinder and both tori).
2. **Seed.** The same points, in random order, give the centres: a sphere of class
   ``k`` takes the next unused point with ``s >= r_k`` (largest spheres first). The
   seeds overlap freely. They are then listed in Z-order (:func:`wdem.spatial_order`),
   so that neighbours are close in memory.
3. **Relax.** Jacobi sweeps (:func:`wdem.packing.kernels.relax_step`) move each sphere by

       dx_i = omega * [ sum_j w_ij d_ij n_ij + d_w n_w ] + beta * dx_i(previous sweep),

   ``d_ij = (1 + p)(r_i + r_j) - |x_i - x_j|`` the (padded) overlap, ``n_ij`` the unit
   vector from ``j`` to ``i``, ``w_ij = r_j^3 / (r_i^3 + r_j^3)`` (the smaller sphere
   moves more), ``d_w = (1 + p) r_i - s(x_i)`` the overlap with the wall along its inward
   normal ``n_w``. This is gradient descent on the penalty energy ``E = 1/2 sum d^2``
   with heavy-ball momentum ``beta``; the momentum of a sphere is dropped whenever it
   points against the current push (a local restart, as in FIRE). The padding
   ``p = 5e-3`` aims the spheres 1% of a radius apart: the sweeps stop on the real
   overlaps, which fall below the tolerance long before the padded ones vanish (about
   a quarter fewer sweeps than with ``p = 5e-4``). Each sweep scans Verlet candidate
   lists (rebuilt from Warp's hash grid once a sphere has drifted half the skin; the
   skin, 0.3 ``r_max`` at first, grows by half when a list lasted fewer than 10 sweeps,
   as in the first sweeps from the random seeds, and shrinks back when one lasts more
   than 40) and queries the mesh only near the wall; a sphere that has crept less than
   1% of its radius since its last query uses that query's tangent plane (the queries
   were half the cost of a sweep). Each sweep also reports the deepest overlap and
   protrusion of the positions it read and how many spheres exceed 0.8 of a tolerance.
   The sweeps stop when none does (confirmed by a measurement with full mesh queries)
   or, in large packings, when at most ``2e-3 N`` do (those go in the clean-up, which
   lowers the solid fraction by at most 0.0013, by 0.0002 on the 1e5-sphere torus; it
   cuts the long tail of the relaxation, where a few spheres relax last: on 1e5 spheres
   the last 0.2% took a fifth of the sweeps).
   If the count over the tolerances has not fallen by 5% in 1,000 sweeps the packing is
   jammed (too many spheres for a small body): the worst tenth of them (at least one)
   is removed and the rest relax on. ``max_sweeps`` bounds the whole.

   Tried and not kept: FIRE (global restart and adaptive step; Bitzek et al., Phys.
   Rev. Lett. 97, 170201 (2006)) needed three times the sweeps on 1,500 spheres at
   ``phi = 0.65``; a Lubachevsky-Stillinger-like growth of the radii from 0.9 or 0.95 to
   1 over 300 to 1,000 sweeps before the relaxation saved none.
4. **Clean up.** Any sphere still protruding by more than 0.9 ``protrusion_tol``, or
   overlapping a higher-indexed sphere by more than 0.9 ``overlap_tol``, is removed
   (:func:`wdem.packing.kernels.offenders`); each offending pair loses at least one
   member, so the result meets both tolerances (float32 sweeps, float64 results).
   Radii are never changed.

Lengths are in the mesh's units [length]; fractions are dimensionless.
"""

from __future__ import annotations

import functools
import logging
import math
from dataclasses import dataclass

import numpy as np
import warp as wp

from . import kernels
from ..ordering import spatial_order
from ..simulation.threads import MIN_SPHERES_PER_THREAD, ThreadTeam, available_cores, split_ranges
from .geometry import Surface

__all__ = ["DenseOptions", "pack_dense"]

log = logging.getLogger(__name__)

# the clean-up removes at this share of the tolerances: float32 sweeps, float64 results
_SAFETY = 0.9
# the sweeps stop once the deepest overlap and protrusion are below this share of the tolerances
_STOP = 0.8
# a sphere near the wall that has moved less than this share of its radius since its last mesh
# query uses that query's tangent plane
_CREEP = 0.01
# skin of the candidate lists [r_max]: from, to; widened when a list lasts fewer sweeps than the first
# number, narrowed when it lasts more than the second
_SKIN = (0.3, 1.0)
_LIST_LIFE = (10, 40)
# sweeps before a failed confirmation is tried again
_RECHECK = 10
# sweeps launched back to back on a GPU between two host reads (each read waits for the GPU); the
# jam rule's checks ask for DenseOptions.check_every (25) at a time
_BATCH = 25
# CUDA threads per block of a sweep (its reductions are made per block: kernels.relax_step_blocks)
_BLOCK = 256
# share of the spheres that may stay over 0.8 of the bounds when the sweeps stop (the clean-up removes
# those over 0.9): cuts the long tail of the relaxation of large packings
_ALLOW = 2e-3
# jam detection: no check for _STALL sweeps has cut the count of spheres over the bounds below
# _PROGRESS of its best; then the worst _JAM_SHARE of those (at least one) are removed
_STALL = 1000
_PROGRESS = 0.95
_JAM_SHARE = 0.1
# more spheres than this are refused (the seeding alone would need tens of GB)
_MAX_SPHERES = 200_000_000


@dataclass(frozen=True)
class DenseOptions:
    """Settings of :func:`pack_dense`.

    Attributes:
        packing_fraction: ``phi``, the packing fraction of the volume to fill (0 < phi < 0.7;
            for equal spheres the interior comes out at about ``phi - 0.003``).
        wall_layer: ``alpha``, the depth (in radii) below the surface at which the
            volume to fill starts.
        max_sweeps: most relaxation sweeps before the clean-up.
        omega: step of a sweep (0 < omega <= 1).
        beta: momentum (0 <= beta < 1).
        pad: radii are padded by ``1 + pad`` during the sweeps.
        check_every: sweeps between two checks of the jamming rule (the stopping rule is
            checked after every sweep, from the figures the sweep itself reports).
        overlap_tol: guaranteed bound on overlap / smaller radius.
        protrusion_tol: guaranteed bound on protrusion through the surface / radius.
        threads: CPU threads of the sweeps (None: every core the process may use, as far as
            there are 1250 spheres per thread). The result does not depend on it: a sweep moves
            each sphere from the previous positions only.
    """

    packing_fraction: float = 0.625
    wall_layer: float = 0.3
    max_sweeps: int = 20000
    omega: float = 0.5
    beta: float = 0.8
    pad: float = 5e-3
    check_every: int = 25
    overlap_tol: float = 1e-3
    protrusion_tol: float = 1e-2
    threads: int | None = None

    def __post_init__(self):
        if self.threads is not None and (isinstance(self.threads, bool) or not isinstance(self.threads, int)
                                         or self.threads < 1):
            raise ValueError(f"DenseOptions.threads must be an integer >= 1 or None (all cores), got {self.threads!r}")
        checks = [
            ("packing_fraction", 0.0 < self.packing_fraction < 0.7, "in (0, 0.7)"),
            ("wall_layer", 0.0 <= self.wall_layer <= 2.0, "in [0, 2]"),
            ("max_sweeps", self.max_sweeps >= 0, ">= 0"),
            ("omega", 0.0 < self.omega <= 1.0, "in (0, 1]"),
            ("beta", 0.0 <= self.beta < 1.0, "in [0, 1)"),
            ("pad", 0.0 <= self.pad < 0.1, "in [0, 0.1)"),
            ("check_every", self.check_every >= 1, ">= 1"),
            ("overlap_tol", self.overlap_tol > 0.0, "> 0"),
            ("protrusion_tol", self.protrusion_tol > 0.0, "> 0"),
        ]
        for name, ok, want in checks:
            if not ok:
                raise ValueError(f"DenseOptions.{name} must be {want}, got {getattr(self, name)!r}")


class _Relaxer:
    """Device buffers and the sweep loop for a fixed set of spheres."""

    def __init__(self, surface: Surface, x: np.ndarray, r: np.ndarray, team=None):
        dev = surface.device
        self.surface = surface
        self.device = dev
        self.n = len(x)
        self.r_max = float(r.max())
        self.x = wp.array(x.astype(np.float32), dtype=wp.vec3, device=dev)
        self.x_next = wp.empty_like(self.x)
        self.vel = wp.zeros_like(self.x)
        self.r = wp.array(r.astype(np.float32), dtype=float, device=dev)
        self.wall_s = wp.full(self.n, -surface.far, dtype=float, device=dev)  # forces a first query
        self.wall_x = wp.array(x.astype(np.float32), dtype=wp.vec3, device=dev)
        self.wall_n = wp.zeros(self.n, dtype=wp.vec3, device=dev)
        self.overlap = wp.empty(self.n, dtype=float, device=dev)
        self.protrusion = wp.empty(self.n, dtype=float, device=dev)
        self.stats = wp.empty(4, dtype=float, device=dev)
        # CUDA: sweeps in batches launched without a host read each (kernels.sweep_end)
        self.batched = dev.is_cuda
        self.gate = wp.zeros(3, dtype=wp.int32, device=dev)
        self.open_gate = wp.zeros(3, dtype=wp.int32, device=dev)  # (always 0: the unbatched sweeps')
        self.kept = wp.zeros(4, dtype=float, device=dev)
        self.use_graphs = dev.is_cuda  # the batches replayed as captured graphs (_sweep_batched)
        self.block_reduce = dev.is_cuda  # the batched sweeps' reductions made per block first
        self._graphs = {}
        # the sweeps on CPU threads (wdem.simulation.threads.ThreadTeam): contiguous ranges of spheres
        self.team = team if (team is not None and dev.is_cpu and self.n >= team.threads) else None
        if self.team is not None:
            self._ranges = split_ranges(self.n, self.team.threads)
            self._range_stats = [wp.empty(4, dtype=float, device=dev) for _ in self._ranges]
        self.last = (math.inf, math.inf)
        self.bad = self.n
        self._stats0 = wp.array(np.array([-1.0e30, -1.0e30, -1.0e30, 0.0], dtype=np.float32), dtype=float, device=dev)
        self.flags = wp.empty(self.n, dtype=wp.int32, device=dev)
        ext = surface.hi - surface.lo
        cells = np.clip(np.ceil(ext / (2.0 * self.r_max)), 1, 128).astype(int)
        self.grid = wp.HashGrid(int(cells[0]), int(cells[1]), int(cells[2]), device=dev)
        self.cnt = wp.zeros(self.n, dtype=wp.int32, device=dev)
        self.off = wp.zeros(self.n, dtype=wp.int32, device=dev)
        self.nbr = wp.zeros(max(1, 16 * self.n), dtype=wp.int32, device=dev)
        self.x_ref = wp.empty_like(self.x)
        self.skin = 0.0
        self.skin_next = _SKIN[0] * self.r_max
        self.built_at = 0
        self.stale = True
        self.sweeps = 0
        self.builds = 0

    def build(self, scale: float, skin: float) -> None:
        """Candidate rows for radii ``scale r`` and the given skin [length]."""
        reach = 2.0 * scale * self.r_max + skin
        self.grid.build(self.x, reach)
        args = [self.grid.id, self.x, self.r, scale, skin, reach]
        wp.launch(kernels.count_neighbors, dim=self.n, inputs=args, outputs=[self.cnt], device=self.device)
        wp.utils.array_scan(self.cnt, self.off, inclusive=False)
        total = int(self.off.numpy()[-1] + self.cnt.numpy()[-1]) if self.n else 0
        if total > len(self.nbr):
            self.nbr = wp.zeros(int(1.25 * total) + 1, dtype=wp.int32, device=self.device)
            self._graphs.clear()  # (captured with the old rows)
        wp.launch(kernels.fill_neighbors, dim=self.n, inputs=args + [self.off], outputs=[self.nbr, self.x_ref],
                  device=self.device)
        self.skin = skin
        self.stale = False
        self.builds += 1

    def sweep(self, scale: float, omega: float, beta: float, count: int, stop_overlap: float = -math.inf,
              stop_protrusion: float = -math.inf, allow: int = -1) -> bool:
        """Up to ``count`` sweeps; stops early, keeping the positions that met them, once the
        deepest overlap (of the smaller radius) and protrusion (of the radius) that a sweep
        reads are at most ``stop_overlap`` and ``stop_protrusion``. Returns whether it did."""
        margin = 0.25 * self.r_max
        if self.batched:
            return self._sweep_batched(scale, omega, beta, count, stop_overlap, stop_protrusion, allow, margin)
        for _ in range(count):
            self._rebuild_if_stale(scale)
            inputs = self._inputs(scale, omega, beta, margin, stop_overlap, stop_protrusion, self.x, self.x_next)
            if self.team is None:
                self.stats.assign(self._stats0)
                wp.launch(kernels.relax_step, dim=self.n, inputs=inputs + [self.stats, 0, self.open_gate],
                          device=self.device)
                drift, ov, pr, bad = (float(v) for v in self.stats.numpy())
            else:
                # CPU threads, a range of spheres each, each range into its own stats (a host view)
                for st in self._range_stats:
                    st.assign(self._stats0)
                self.team.run([[functools.partial(wp.launch, kernels.relax_step, count, inputs + [st, base,
                                                                                                  self.open_gate],
                                                  device=self.device)
                                for (base, count), st in zip(self._ranges, self._range_stats)]])
                parts = np.array([st.numpy() for st in self._range_stats], dtype=np.float64)
                drift, ov, pr = (float(v) for v in parts[:, :3].max(axis=0))
                bad = float(parts[:, 3].sum())
            self.x, self.x_next = self.x_next, self.x
            self.sweeps += 1
            self.stale = drift > 0.5 * self.skin
            self.last = (ov, pr)
            self.bad = int(bad)
            if (ov <= stop_overlap and pr <= stop_protrusion) or self.bad <= allow:
                # the positions this sweep read meet the bounds: keep them
                self.x, self.x_next = self.x_next, self.x
                return True
        return False

    def _rebuild_if_stale(self, scale: float) -> None:
        if self.stale:
            # a list that lasted few sweeps gets a wider skin next time (the early sweeps
            # move spheres far), one that lasted long a narrower one (fewer candidates)
            life = self.sweeps - self.built_at
            if self.builds and life < _LIST_LIFE[0]:
                self.skin_next = min(1.5 * self.skin_next, _SKIN[1] * self.r_max)
            elif life > _LIST_LIFE[1]:
                self.skin_next = max(self.skin_next / 1.5, _SKIN[0] * self.r_max)
            self.build(scale, self.skin_next)
            self.built_at = self.sweeps

    def _inputs(self, scale, omega, beta, margin, stop_overlap, stop_protrusion, x, x_out) -> list:
        a = kernels.Sweep()
        a.mesh, a.x, a.r, a.off, a.cnt, a.nbr, a.x_ref = self.surface.mesh.id, x, self.r, self.off, self.cnt, self.nbr, \
            self.x_ref
        a.scale, a.omega, a.beta, a.far, a.margin, a.creep = scale, omega, beta, self.surface.far, margin, _CREEP
        a.wall_s, a.wall_x, a.wall_n, a.vel, a.x_out = self.wall_s, self.wall_x, self.wall_n, self.vel, x_out
        a.bad_overlap, a.bad_protrusion = stop_overlap, stop_protrusion
        return [a]

    def _sweep_batched(self, scale, omega, beta, count, stop_overlap, stop_protrusion, allow, margin) -> bool:
        """:meth:`sweep` in batches of up to :data:`_BATCH` sweeps launched back to back, each
        followed by ``kernels.sweep_end``, which stops the batch on the device (at a list that
        needs rebuilding, at the sweep that meets the bounds, or after the sweeps asked for); one
        host read per batch instead of one per sweep. A batch of :data:`_BATCH` sweeps is
        captured once as a graph (per order of the two position buffers and per skin) and
        replayed for every batch, its sweeps past the count asked for returning at once: on an
        H200 a sweep of 1e5 spheres takes about 45 us of GPU time, a Python launch of its two
        kernels longer. The same sweeps and decisions as the loop of :meth:`sweep`, so the same
        packing."""
        left = count
        while left > 0:
            self._rebuild_if_stale(scale)
            batch = min(left, _BATCH)
            # gate: [stop, sweeps done, sweeps allowed]; a graph always holds _BATCH sweeps, and
            # those past the allowed count return at once (the callers ask for fewer: check_every)
            self.gate.assign(np.array([0, 0, batch], dtype=np.int32))
            self.stats.assign(self._stats0)  # (then reset by each sweep_end)
            bufs = (self.x, self.x_next)
            key = (id(self.x), self.skin, scale, omega, beta, margin, stop_overlap, stop_protrusion, allow)

            def launch_batch(sweeps):
                for j in range(sweeps):
                    inputs = self._inputs(scale, omega, beta, margin, stop_overlap, stop_protrusion,
                                          bufs[j % 2], bufs[(j + 1) % 2])
                    if self.block_reduce:  # the reductions made per block first (one atomic per block)
                        b = _BLOCK if (self.device.is_cuda or wp.config.enable_cpu_blocks) else 1
                        wp.launch_tiled(kernels.relax_step_blocks, dim=[(self.n + b - 1) // b],
                                        inputs=inputs + [self.stats, self.n, self.gate], block_dim=b,
                                        device=self.device)
                    else:
                        wp.launch(kernels.relax_step, dim=self.n, inputs=inputs + [self.stats, 0, self.gate],
                                  device=self.device)
                    wp.launch(kernels.sweep_end, 1, [self.stats, 0.5 * self.skin, stop_overlap, stop_protrusion,
                                                     float(allow), self.gate, self.kept], device=self.device)

            graph = None
            if self.use_graphs:
                graph = self._graphs.get(key)
                if graph is None:
                    try:
                        with wp.ScopedCapture(device=self.device, force_module_load=None) as cap:
                            launch_batch(_BATCH)
                        graph = self._graphs[key] = cap.graph
                    except RuntimeError as exc:  # e.g. a driver that cannot capture: launch directly
                        log.warning("dense packing: graph capture failed (%s); sweeping without graphs", exc)
                        self.use_graphs = False
                        self.gate.assign(np.array([0, 0, batch], dtype=np.int32))  # (nothing ran)
                        self.stats.assign(self._stats0)
            if graph is not None:
                wp.capture_launch(graph)
            else:
                launch_batch(batch)
            gate = self.gate.numpy()
            drift, ov, pr, bad = (float(v) for v in self.kept.numpy())
            done = int(gate[1])  # the sweeps that ran
            self.sweeps += done
            left -= done
            self.last = (ov, pr)
            self.bad = int(bad)
            self.stale = drift > 0.5 * self.skin
            if gate[0] == 2:
                # the positions the last sweep read meet the bounds: keep them
                self.x, self.x_next = bufs[(done - 1) % 2], bufs[done % 2]
                return True
            self.x, self.x_next = bufs[done % 2], bufs[(done + 1) % 2]
        return False

    def measure(self) -> tuple[float, float]:
        """(deepest overlap / smaller radius, deepest protrusion / radius)."""
        reach = 2.0 * self.r_max
        self.grid.build(self.x, reach)
        self.stats.fill_(-1.0e30)
        wp.launch(
            kernels.measure,
            dim=self.n,
            inputs=[self.grid.id, self.surface.mesh.id, self.x, self.r, reach, self.surface.far, self.wall_s,
                    self.wall_x, self.wall_n],
            outputs=[self.overlap, self.protrusion, self.stats],
            device=self.device,
        )
        s = self.stats.numpy()
        return float(s[0]), float(s[1])

    def offenders(self, overlap_tol: float, protrusion_tol: float) -> np.ndarray:
        """Boolean mask of the spheres to remove (call right after :meth:`measure`)."""
        reach = 2.0 * self.r_max
        wp.launch(
            kernels.offenders,
            dim=self.n,
            inputs=[self.grid.id, self.x, self.r, reach, overlap_tol, self.protrusion, protrusion_tol],
            outputs=[self.flags],
            device=self.device,
        )
        return self.flags.numpy().astype(bool)


def _seed(surface: Surface, radii: np.ndarray, fractions: np.ndarray, phi: float, wall_layer: float,
          rng: np.random.Generator, pad: float) -> tuple[np.ndarray, np.ndarray]:
    """Steps 1 and 2: class counts and seed centres (shifted coordinates) and their radii."""
    lo, hi = surface.lo, surface.hi
    v_box = float(np.prod(hi - lo))
    r_eff = float(np.sum(fractions * radii))
    n_guess = phi * surface.volume / (4.0 / 3.0 * math.pi * r_eff**3)
    share_guess = max(surface.volume / v_box, 1e-3)
    m0 = int(min(max(20000, 1.5 * n_guess / share_guess), 2e7))
    pts = rng.uniform(lo, hi, size=(m0, 3))
    sd = surface.signed_distance(pts)
    deepest = float(sd.max())
    if deepest < radii.max() * (1.0 + pad):
        raise ValueError(
            f"radius {radii.max():.6g} is too large for the volume: no sampled point lies that deep inside "
            f"(deepest found: {deepest:.6g}). Use smaller spheres or a larger body."
        )
    v_eroded = v_box * float(np.mean(sd >= wall_layer * r_eff))
    vol_k = 4.0 / 3.0 * math.pi * radii**3
    counts = np.rint(fractions * phi * v_eroded / vol_k).astype(np.int64)
    if counts.sum() == 0:
        raise ValueError(
            f"radius {radii.max():.6g} is too large for the volume: not even one sphere fits at packing fraction "
            f"{phi:g} (eroded volume {v_eroded:.6g}). Use smaller spheres."
        )
    if counts.sum() > _MAX_SPHERES:
        raise ValueError(
            f"the packing would need {int(counts.sum()):,} spheres (more than {_MAX_SPHERES:,}); "
            "use larger radii or split the body"
        )
    for k in np.nonzero((counts == 0) & (fractions > 0))[0]:
        log.warning("radius %g gets no sphere (its volume share %g is too small for this body)", radii[k], fractions[k])
    # assign points, largest spheres first, from a random order of the samples
    xs, rs = [], []
    used = np.zeros(len(pts), dtype=bool)
    for k in np.argsort(-radii):
        need = int(counts[k])
        while need > 0:
            ok = np.nonzero(~used & (sd >= radii[k] * (1.0 + pad)))[0]
            take = ok[:need]
            used[take] = True
            xs.append(pts[take])
            rs.append(np.full(len(take), radii[k]))
            need -= len(take)
            if need > 0:  # more samples
                extra = rng.uniform(lo, hi, size=(max(need * 4, 10000), 3))
                pts = np.concatenate([pts, extra])
                sd = np.concatenate([sd, surface.signed_distance(extra)])
                used = np.concatenate([used, np.zeros(len(extra), dtype=bool)])
    x = np.concatenate(xs)
    r = np.concatenate(rs)
    order = rng.permutation(len(x))
    log.info("dense packing: %d spheres (%s), eroded volume %.6g of %.6g", len(x),
             ", ".join(f"{int(c)} x r={rk:g}" for c, rk in zip(counts, radii)), v_eroded, surface.volume)
    return x[order], r[order]


def pack_dense(surface: Surface, radii: np.ndarray, fractions: np.ndarray, rng: np.random.Generator,
               options: DenseOptions = DenseOptions()) -> tuple[np.ndarray, np.ndarray]:
    """Random dense packing of ``surface`` (see the module docstring).

    Args:
        surface: the closed surface on its device.
        radii: the distinct radii ``r_k`` [length].
        fractions: their shares of the solid volume (summing to 1).
        rng: random source of the seeds.
        options: algorithm settings.

    Returns:
        centres (N, 3) in the surface's shifted coordinates [length] and radii (N,) [length].
    """
    o = options
    x0, r = _seed(surface, radii, fractions, o.packing_fraction, o.wall_layer, rng, o.pad)
    order = spatial_order(x0, cell=2.0 * float(r.max()))  # neighbours close in memory: faster sweeps
    x0, r = x0[order], r[order]
    threads = o.threads if o.threads is not None else min(available_cores(), len(x0) // MIN_SPHERES_PER_THREAD)
    team = ThreadTeam(threads) if (surface.device.is_cpu and threads > 1) else None
    try:
        return _relax(surface, x0, r, o, team)
    finally:
        if team is not None:
            team.close()


def _relax(surface: Surface, x0: np.ndarray, r: np.ndarray, o: DenseOptions, team) -> tuple[np.ndarray, np.ndarray]:
    """The sweeps, the jam rule and the clean-up of :func:`pack_dense` from the seeds ``x0``."""
    rel = _Relaxer(surface, x0, r, team)
    scale = 1.0 + o.pad
    stop_ov, stop_pr = _STOP * o.overlap_tol, _STOP * o.protrusion_tol
    allow = int(_ALLOW * rel.n)  # spheres that may stay over the bounds (the clean-up removes them)
    done = False
    best, best_at, removed = rel.n + 1, 0, 0
    while rel.sweeps < o.max_sweeps and not done:
        done = rel.sweep(scale, o.omega, o.beta, min(o.check_every, o.max_sweeps - rel.sweeps), stop_ov, stop_pr,
                         allow)
        log.debug("dense packing: %d sweeps, deepest overlap %.3g, protrusion %.3g, %d over", rel.sweeps, *rel.last,
                  rel.bad)
        if done:  # the sweep's own figures say so (tangent planes at the wall): confirm with full queries
            ov, pr = rel.measure()
            bad = int(np.count_nonzero((rel.overlap.numpy() > stop_ov) | (rel.protrusion.numpy() > stop_pr)))
            done = bad <= allow
            if not done:
                log.debug("dense packing: not yet (deepest overlap %.3g, protrusion %.3g, %d over)", ov, pr, bad)
                rel.sweep(scale, o.omega, o.beta, min(_RECHECK, o.max_sweeps - rel.sweeps))
            continue
        if rel.bad < _PROGRESS * best:
            best, best_at = rel.bad, rel.sweeps
        elif rel.sweeps - best_at > _STALL and rel.sweeps < o.max_sweeps:
            # jammed: take out the worst offenders and relax the rest from where they are
            rel.measure()
            score = np.maximum(rel.overlap.numpy() / stop_ov, rel.protrusion.numpy() / stop_pr)
            k = max(1, int(math.ceil(_JAM_SHARE * rel.bad)))
            keep = np.sort(np.argsort(-score, kind="stable")[k:])
            log.info("dense packing: jammed after %d sweeps (%d spheres over the bounds): removing the %d worst",
                     rel.sweeps, rel.bad, k)
            x_now = rel.x.numpy().astype(np.float64)
            r = r[keep]
            sweeps = rel.sweeps
            rel = _Relaxer(surface, x_now[keep], r, team)
            rel.sweeps = sweeps
            removed += k
            best, best_at = rel.n + 1, sweeps
    ov, pr = rel.measure()
    log.info("dense packing: %d sweeps, deepest overlap %.3g, protrusion %.3g", rel.sweeps, ov, pr)
    x = rel.x.numpy().astype(np.float64)
    # remove what still breaks a tolerance (with a margin for float32 rounding)
    safe_ov, safe_pr = _SAFETY * o.overlap_tol, _SAFETY * o.protrusion_tol
    if ov > safe_ov or pr > safe_pr:
        bad = rel.offenders(safe_ov, safe_pr)
        if bad.sum() <= max(allow, 1):
            log.info("dense packing: removing %d of %d spheres that still overlap or protrude", int(bad.sum()), len(x))
        else:
            level = logging.WARNING if bad.sum() > 0.01 * len(x) else logging.INFO
            log.log(level, "dense packing: removing %d of %d spheres that still overlap or protrude "
                    "(packing_fraction %g may be above jamming, or max_sweeps too few)", int(bad.sum()), len(x),
                    o.packing_fraction)
        x, r = x[~bad], r[~bad]
    return x, r
