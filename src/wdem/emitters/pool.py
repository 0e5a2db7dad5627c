"""The particle pool of a simulation with sources or an active region (device bookkeeping).

:class:`ParticlePool` plugs into :class:`wdem.Simulation` as a provider: ``pre_step``
(every step, before the rebuild decision) injects, and ``pre_rebuild`` (first thing in
each rebuild) frees the slots retired at the previous rebuild and retires spheres outside
the active region. Algorithm and
policies: :mod:`wdem.emitters.kernels`.
"""

from __future__ import annotations

import logging
import math
import warnings

import numpy as np
import warp as wp

from ..feature import Feature
from .kernels import Counter, make_pool_kernels, source_structs

__all__ = ["ParticlePool", "pool_capacity", "source_samples"]

log = logging.getLogger("wdem")


def pool_capacity(scene, n_initial: int, capacity: int | None) -> int:
    """The pool size: ``capacity`` if given (checked), else initial spheres plus 1.2 times the
    spheres the sources inject over their (finite) active intervals, plus 64."""
    sources = scene.injections
    expected = sum(s.expected_count() for s in sources)
    if capacity is None:
        if not math.isfinite(expected):
            raise ValueError(
                "a source runs until t_end = inf, so the particle pool cannot be sized from it: give "
                "Scene.build(capacity=...) (with an active region deleting spheres, the pool only has to hold the "
                "spheres alive at one time)"
            )
        size = int(n_initial + math.ceil(1.2 * expected) + 64)
        if size >= 2**31:
            raise ValueError(f"the sources inject about {expected:.3g} spheres, more than int32 sphere indices "
                             "address: give Scene.build(capacity=...) (with an active region deleting spheres, the "
                             "pool only has to hold the spheres alive at one time) or a shorter t_end")
        return size
    if isinstance(capacity, (bool, np.bool_)) or not isinstance(capacity, (int, np.integer, float, np.floating)) \
            or not math.isfinite(capacity) or capacity != int(capacity):
        raise TypeError(f"capacity must be a whole number of sphere slots, got {capacity!r}")
    capacity = int(capacity)
    if capacity >= 2**31:
        raise ValueError(f"capacity {capacity} exceeds the 2^31 - 1 slots that int32 sphere indices address")
    if capacity < n_initial:
        raise ValueError(f"capacity {capacity} is smaller than the {n_initial} spheres the scene starts with")
    if math.isfinite(expected) and capacity < n_initial + expected and (
            scene.active_region is None or scene.active_region.outside != "delete"):
        warnings.warn(
            f"capacity {capacity} is below the {n_initial} initial plus about {expected:.0f} injected spheres and "
            "nothing deletes spheres: the sources will stop when the pool is full", stacklevel=4,
        )
    return capacity


def park_positions(slots: np.ndarray, origin: np.ndarray, cell: float, dims) -> np.ndarray:
    """Host twin of the ``park`` kernel function: where free slots wait (beyond the domain, one
    hash-grid cell each)."""
    a = slots % dims[0]
    b = (slots // dims[0]) % dims[1]
    c = (slots // (dims[0] * dims[1])) % dims[2]
    return origin + cell * np.column_stack([a, b, c]).astype(np.float64)


def source_samples(scene) -> dict[str, np.ndarray]:
    """Representative spheres of every source (smallest and largest, at the source's velocity),
    for the time-step estimate and the search sizes."""
    rows = []
    for s in scene.injections:
        for r in (s.rmin, s.rmax):
            m = 4.0 / 3.0 * math.pi * r**3 * s.material.density
            rows.append((s.center, s.velocity, r, m, 0.4 * m * r * r, s.material.bulk_modulus,
                         scene.materials.index(s.material)))
    return {
        "position": np.array([r[0] for r in rows]).reshape(-1, 3),
        "velocity": np.array([r[1] for r in rows]).reshape(-1, 3),
        "angular_velocity": np.zeros((len(rows), 3)),
        "radius": np.array([r[2] for r in rows]),
        "mass": np.array([r[3] for r in rows]),
        "inertia": np.array([r[4] for r in rows]),
        "fixed": np.zeros(len(rows), dtype=bool),
        "material": np.array([r[6] for r in rows], dtype=np.int32),
        "kappa": np.array([r[5] for r in rows]),
    }


class ParticlePool(Feature):
    """Sources and the active region of a compiled simulation."""

    def __init__(self, sim, scene, n_initial: int, park_origin, park_cell: float, park_dims,
                 initial_materials: np.ndarray) -> None:
        self.sim = sim
        self.n_initial = n_initial
        self.park_origin, self.park_cell, self.park_dims = np.asarray(park_origin), float(park_cell), park_dims
        F = sim.types.F
        self.F = F
        self.sources = list(scene.injections)
        self.region = scene.active_region
        for s in self.sources:
            s.check_deliverable(scene.gravity)
            if self.region is not None and not np.all(self.region.contains(s.cell_centres())):
                warnings.warn("add_injection: part of the rectangle lies outside the active region; spheres "
                              "injected there are retired at once", stacklevel=4)
        n = sim.n
        st = source_structs(F)
        V = sim.types.V
        defs = []
        for k, s in enumerate(self.sources):
            d = st.Source()
            u, v, _ = s.axes
            d.center, d.u, d.v, d.vel = V(*s.center), V(*u), V(*v), V(*s.velocity)
            d.nu, d.nv = s.cells
            d.xl, d.yl = F(s.size[0]), F(s.size[1])
            d.pu, d.pv = F(s.size[0] / s.cells[0]), F(s.size[1] / s.cells[1])
            d.rate, d.t_begin, d.t_end = s.mass_rate, s.t_begin, min(s.t_end, 1e300)
            d.rmin, d.rmax = F(s.rmin), F(s.rmax)
            d.gauss = 1 if s.distribution == "gaussian" else 0
            d.mean, d.sigma = F(0.5 * (s.rmin + s.rmax)), F(s.sigma)
            d.seed = (int(s.seed) * 7919 + k) % 2_147_483_647  # an int32 on the device
            d.rho = F(s.material.density)
            d.m_max = s.max_mass
            d.mat = scene.materials.index(s.material)
            defs.append(d)
        dev = sim.device
        with wp.ScopedDevice(dev):
            self.defs = wp.array(defs or [st.Source()], dtype=st.Source)
            law = sim.law_key.law
            rows = [law.material_row(m, F) for m in scene.materials]
            self.rows = wp.array(rows, dtype=law.material_struct(F)) if rows else None
            self.states = wp.zeros(max(1, len(defs)), dtype=st.SourceState)
            self.ids = wp.array(np.arange(n, dtype=np.int32), dtype=wp.int32)
            mats = np.zeros(n, dtype=np.int32)
            mats[:n_initial] = initial_materials[:n_initial]
            self.mats = wp.array(mats, dtype=wp.int32)
            counters = np.zeros(Counter.SIZE, dtype=np.int32)
            counters[Counter.FREE] = n - n_initial
            counters[Counter.ACTIVE] = n_initial
            counters[Counter.NEXT_ID] = n_initial
            self.counters = wp.array(counters, dtype=wp.int32)
            # the free stack pops from the top: the lowest free slots first
            self.free = wp.array(np.arange(n - 1, n_initial - 1, -1, dtype=np.int32).tolist() + [0] * n_initial,
                                 dtype=wp.int32) if n > 0 else wp.zeros(1, dtype=wp.int32)
            self.pending = wp.zeros(max(1, n), dtype=wp.int32)
            # spheres injected since the last list build (a full buffer asks for a rebuild)
            self.recent = wp.zeros(max(64, min(n, 8192)), dtype=wp.int32)
        self._kernels = None
        self._warned_full = False

    def bind(self) -> None:
        """Compile against the simulation's history layouts (called once the walls exist)."""
        sim = self.sim
        walls = sim.walls
        wall_ht = walls.types.WallHist if (walls is not None and walls.hist_on) else None
        from ..coupling.mesh import HISTORY_SLOTS

        self._kernels = make_pool_kernels(sim.types, sim.history_type, sim.n_planes, wall_ht, HISTORY_SLOTS, walls is not None,
                                          sim.law_key, sim.n_parts > 0)
        dummy = wp.zeros(1, dtype=wp.int32, device=sim.device)
        self._wall_hist = walls.hist if wall_ht is not None else dummy
        self._wall_mask = walls.mask if walls is not None else dummy
        self._wall_ncand = walls.ncand if walls is not None else dummy
        self._wall_near = walls.near_list if walls is not None else dummy
        self._wall_near_count = walls.near_count if walls is not None else dummy
        lo = hi = np.zeros(3)
        if self.region is not None:
            lo = self.region.lo - self.region.margins
            hi = self.region.hi + self.region.margins
        self._lo, self._hi = sim.types.V(*lo), sim.types.V(*hi)

    # ------------------------------------------------------------- pipeline
    name = "sources"

    def before_step(self, src) -> None:
        sim = self.sim
        ctx = sim.context
        if self.sources:
            wp.launch(self._kernels.inject, 1,
                      [sim.status, wp.float64(sim.dt), len(self.sources), self.defs, self.states, ctx.grid, src,
                       sim.props, self.ids, self.mats, self.rows, self.counters, self.free, self.recent, sim.xref,
                       self.F(ctx.r_max), self.F(ctx.list_skin), sim.plane_p, sim.plane_n, self._wall_hist, self._wall_mask,
                       self._wall_ncand, self._wall_near, self._wall_near_count], device=sim.device)

    def before_rebuild(self, src) -> None:
        sim = self.sim
        wp.launch(self._kernels.recycle, 1, [self.counters, self.free, self.pending], device=sim.device)
        if self.region is not None:
            wp.launch(self._kernels.retire, sim.n,
                      [src, sim.props, self.counters, self.pending, self._lo, self._hi,
                       1 if self.region.outside == "freeze" else 0, sim.types.V(*self.park_origin),
                       self.F(self.park_cell), wp.vec3i(*self.park_dims)], device=sim.device)
            # the freed slots' per-sphere state of every other feature is cleared (bonds, orientations)
            for feat in sim.features:
                if feat is not self:
                    feat.reset_slots(self.pending, self.counters, Counter.PENDING)

    def checkpoint_arrays(self) -> dict:
        return {"pool_ids": self.ids, "pool_mats": self.mats, "pool_counters": self.counters, "pool_free": self.free,
                "pool_pending": self.pending, "pool_states": self.states, "pool_recent": self.recent}

    def device_bytes(self) -> int:
        return int(sum(a.capacity for a in self.checkpoint_arrays().values()) + self.defs.capacity)

    # ---------------------------------------------------------------- host
    def check_status(self, status: np.ndarray) -> bool:
        from ..neighbors import Status

        if status[Status.POOL] and not self._warned_full:
            self._warned_full = True
            msg = (f"wdem: the particle pool is full ({self.sim.n} slots): sources stopped injecting; build with a "
                   "larger capacity= or delete spheres with an active region")
            log.warning(msg)
            warnings.warn(msg, stacklevel=4)
        return False

    def counter(self, k: int) -> int:
        return int(self.counters.numpy()[k])

    def injected_mass(self, k: int = 0) -> float:
        """Mass injected so far by source ``k`` [mass]."""
        if not 0 <= int(k) < len(self.sources):
            raise IndexError(f"source {k} out of range ({len(self.sources)} sources)")
        return float(self.states.numpy()[int(k)]["injected"])

    def injected_count(self, k: int = 0) -> int:
        return int(self.states.numpy()[int(k)]["drawn"])


