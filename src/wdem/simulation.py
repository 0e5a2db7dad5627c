"""The compiled simulation: device arrays and the step pipeline.

Per step, on the device and without host synchronisation:

1. ``pre_step`` (one thread): step counter, periodic rebuild flag (BSORT), halt on a
   non-finite state.
2. ``capture_if(REBUILD)``: rebuild the candidate-pair lists (:mod:`wdem.neighbors`):
   cell grid (fixed-capacity bins), count, row placement (atomic counter), fill with history
   carried over.
3. ``step``: forces and integration, ``src -> dst`` (:mod:`wdem.step`): a per-sphere gather
   over full lists (CUDA), or a pair pass over half lists plus ``integrate`` (CPU).

On CUDA the loop is captured into a CUDA graph (conditional nodes for step 2) and
replayed; the host looks at the small status array only every ``check_interval``
steps, to grow a list that overflowed (the steps it could not take are redone) or
to stop with the step and sphere index of a non-finite state.
"""

from __future__ import annotations

import logging
import math
import warnings
from dataclasses import dataclass

import numpy as np
import warp as wp

from .feature import Feature, StepContext
from .neighbors import BondRows, Status, cell_grid_type, make_neighbor_kernels
from .particles import pack_particles, particle_types
from .relax import make_relax_kernels
from .interactions.mechanics import history_type
from .interactions.tables import ContactTable
from .step import StepConfig, make_step_kernels
from .timestep import critical_time_step

__all__ = ["Simulation", "SimStats"]

log = logging.getLogger("wdem")


class Simulation:
    """A scene compiled onto a Warp device. Create with :meth:`wdem.Scene.build`.

    Attributes:
        dt: time step [time].
        dt_critical: critical time-step estimate [time].
        skin: neighbour-list skin [length].
        bsort: periodic rebuild interval in steps (0: only when needed).
        device: the Warp device.
        rotational: whether spheres carry rotational DOF (FRIC > 0).
    """

    check_interval = 1000  # steps between host looks at the status array
    # the compact history backup starts at this fraction of the pair-list capacity: touching pairs
    # are about 70% of a settled bed's candidates at the default skin (0.2 r), fewer in looser flows
    BACKUP_FRACTION = 0.75
    graph_steps = 20  # steps per captured CUDA graph (even)

    def __init__(self, scene, device="cpu", dt=None, bsort=None, precision="float32", skin=None, safe=True,
                 dt_safety=0.2, use_graph=None, half_list=None, record_wall_forces=False, capacity=None,
                 orientations=False, fast_math=None) -> None:
        wp.init()
        self.device = wp.get_device(device)
        n_spheres = scene.num_spheres
        # half lists pay off on the CPU from about a thousand spheres (one launch more per step)
        self.half_list = (self.device.is_cpu and n_spheres >= 1000) if half_list is None else bool(half_list)
        # the contact laws, resolved and frozen now (later changes to the scene do not leak in)
        table = ContactTable.from_scene(scene)
        self.contacts = table
        self.contact = table.uniform_law()  # the law of a one-part scene (the scene's law otherwise)
        self.law_key = table.key
        self.precision = precision
        self.rotational = table.rotational
        # a per-sphere part index where pairs differ or a wall couples with some materials only
        selects = any(isinstance(w.coupling.spheres, tuple) for w in [*scene.meshes, *scene.beams])
        self.n_parts = table.n_parts if (not table.uniform or selects) else 0
        law_cls = table.key.law
        self.types = particle_types(precision, self.rotational, tuple(law_cls.sphere_fields(wp.float32)),
                                    self.n_parts > 0)
        spheres = scene.sphere_arrays()
        if scene.constraints:
            # tied spheres move with their wall (wdem.coupling.walls): fixed for the integrator
            spheres["fixed"] = spheres["fixed"].copy()
            for ids, _ in scene.constraints:
                spheres["fixed"][ids] = True
        # a living population (sources, active region): a pool of slots, the free ones inactive
        self.pooled = bool(scene.injections) or scene.active_region is not None
        n_initial = spheres["position"].shape[0]
        estimate = spheres  # what the time step and search sizes are estimated from
        if self.pooled:
            from .emitters.pool import pool_capacity, source_samples

            samples = source_samples(scene)
            estimate = {k: np.concatenate([spheres[k], samples[k]]) for k in spheres}
            spheres = _pad_spheres(spheres, pool_capacity(scene, n_initial, capacity))
        elif capacity is not None:
            raise ValueError("capacity= is for scenes with sources or an active region")
        self.n = n = spheres["position"].shape[0]
        self._fixed = spheres["fixed"].copy()
        self._radius = spheres["radius"].copy()
        self._mass = spheres["mass"].copy()
        self._inertia = spheres["inertia"].copy()
        self._material = spheres["material"].copy()
        self.materials = list(scene.materials)

        # ---- time step
        wall_scale = max([w.coupling.sfp for w in [*scene.meshes, *scene.beams]], default=1.0)
        self.dt_critical = min(law.critical_time_step(estimate, scene.materials, wall_scale) for law in table.laws)
        # bonds are created here, on the host, once (they are never searched for again)
        bond_plan = None
        if scene.bonds:
            from .bonds.system import plan_bonds

            bond_plan = plan_bonds(scene, spheres, self.rotational)
            self.dt_critical = min(self.dt_critical, bond_plan.critical_time_step())
        if not 0.0 < dt_safety <= 1.0:
            raise ValueError(f"dt_safety must lie in (0, 1], got {dt_safety!r}")
        v0 = float(np.sqrt((estimate["velocity"] ** 2).sum(axis=1)).max())
        r_min = float(estimate["radius"].min())
        if dt is None:
            if not math.isfinite(self.dt_critical):
                raise ValueError("every sphere is fixed: nothing moves, give dt explicitly")
            dt = dt_safety * self.dt_critical
            if v0 > 0.0:
                # no sphere moves more than 10% of the smallest radius per step at its initial speed
                dt = min(dt, 0.1 * r_min / v0)
        else:
            dt = float(dt)
            if not math.isfinite(dt) or dt <= 0.0:
                raise ValueError(f"dt must be finite and > 0, got {dt!r}")
            if dt > self.dt_critical:
                warnings.warn(
                    f"dt = {dt:.4g} exceeds the critical time-step estimate {self.dt_critical:.4g}: the explicit "
                    "scheme may be unstable; use a smaller dt or dt=None for the automatic choice",
                    stacklevel=3,
                )
            if v0 * dt > 0.5 * r_min:
                warnings.warn(
                    f"dt = {dt:.4g}: the fastest sphere ({v0:.4g} [length/time]) moves {v0 * dt / r_min:.2f} of the "
                    "smallest radius per step; contacts may be resolved poorly (tunnelling); reduce dt",
                    stacklevel=3,
                )
        self.dt = dt
        log.info("wdem: %d spheres, dt = %.4g (critical estimate %.4g)", n, dt, self.dt_critical)

        # ---- neighbour search parameters
        r = estimate["radius"]
        if skin is None:
            skin = 0.2 * float(np.median(r))
        skin = float(skin)
        if not math.isfinite(skin) or skin <= 0.0:
            raise ValueError(f"skin must be finite and > 0, got {skin!r}")
        self.skin = skin
        # wet pairs must stay in the lists up to the rupture gap beyond contact
        self.capillary = table.capillary
        self._s_crit = table.rupture_distance(float(r.max()), float(r.max())) if self.capillary else 0.0
        self._list_skin = skin + self._s_crit  # candidate cutoff beyond contact [length]
        if bsort is None:
            bsort = 0
        bsort = int(bsort)
        if bsort < 0:
            raise ValueError(f"bsort must be >= 1 (or None for automatic), got {bsort}")
        if not safe and bsort == 0:
            raise ValueError("safe=False needs an explicit bsort (the rebuild interval in steps)")
        self.bsort = bsort
        self.safe = bool(safe)
        self._r_max = float(r.max())

        # ---- device data
        F = self.types.F
        V = self.types.V
        self._np_float = self.types.np_float
        with wp.ScopedDevice(self.device):
            law_values = law_cls.sphere_values(spheres["radius"], scene.materials, spheres["material"])
            s0, self.props = pack_particles(self.types, spheres, self.device, law_values,
                                            spheres["material"] if self.n_parts else None)
            self._bufs = [s0, wp.empty_like(s0)]
            wp.copy(self._bufs[1], s0)
            self._steps = 0
            self.status = wp.zeros(Status.SIZE, dtype=wp.int32)
            st = np.zeros(Status.SIZE, dtype=np.int32)
            st[Status.NAN_INDEX] = n
            st[Status.REBUILD] = 1
            self.status.assign(st)
            self._rebuild_flag = self.status[Status.REBUILD:Status.REBUILD + 1]
            self.xref = wp.zeros(n, dtype=V)
            self.off = wp.zeros(n, dtype=wp.int32)
            self.cnt = wp.zeros(n, dtype=wp.int32)
            self._history = self.rotational or self.capillary
            self._H = history_type(self.types, self.law_key.epsd, self.capillary)
            self.history_type = self._H  # the per-contact history struct (wdem.interactions.mechanics)
            H = self._H
            planes = scene.planes
            self.n_planes = len(planes)
            pp = np.array([p.point for p in planes], dtype=self._np_float).reshape(-1, 3)
            pn = np.array([p.normal for p in planes], dtype=self._np_float).reshape(-1, 3)
            if self.n_planes == 0:
                pp = np.zeros((1, 3), self._np_float)
                pn = np.zeros((1, 3), self._np_float)
            self.plane_p = wp.array(pp, dtype=V)
            self.plane_n = wp.array(pn, dtype=V)
            self._f_ext = None
            self._dummy_v = wp.zeros(1, dtype=V)

            self._params = self.contact.params(F)
            # the per-pair table (one dummy entry when every pair has the same law)
            rows = table.table_params(F) if self.n_parts else [self._params]
            self._table = wp.array(rows, dtype=law_cls.params_struct(F))
            self._gravity = V(*scene.gravity)
            self._dt_w = F(dt)
            self._half_skin_sq = F((0.5 * skin) ** 2) if self.safe else F(np.finfo(self._np_float).max)
            self._v_cap = F(0.0)

            # bonds (wdem.bonds): device rows first, the pair-list kernels skip intact bonded pairs
            self.bonds = None
            if bond_plan is not None:
                from .bonds.system import BondSystem

                self.bonds = BondSystem(self, bond_plan)
                self._nk_extra = [self.bonds.rows]
                self._nk = make_neighbor_kernels(self.types, self._history, self.half_list, self._H, bonded=True,
                                                 pool=self.pooled, n_planes=self.n_planes)
            else:
                empty = BondRows()
                empty.off = empty.cnt = empty.j = empty.bond = empty.broken = wp.zeros(1, dtype=wp.int32)
                self._nk_extra = [empty]  # unused: the kernels compile without the bond test
                self._nk = make_neighbor_kernels(self.types, self._history, self.half_list, self._H, pool=self.pooled,
                                                n_planes=self.n_planes)
            self.deg = wp.zeros(n, dtype=wp.int32)  # sphere candidates per sphere (planes not counted)
            # per-sphere force/torque accumulators: the half-list pair pass and the force providers
            # (walls, bonds) add into them; the step kernel consumes and clears them
            accumulate = self.half_list or bool(scene.meshes or scene.beams) or bond_plan is not None
            self._f_acc = wp.zeros(n if accumulate else 1, dtype=V)
            self._t_acc = wp.zeros(n if (accumulate and self.rotational) else 1, dtype=V)
            extent = estimate["position"]
            if self.pooled:
                extent = np.vstack([extent, *[src.cell_centres() for src in scene.injections]]
                                   + ([scene.active_region.lo, scene.active_region.hi] if scene.active_region else []))
            self._grid_dims = self._choose_grid_dims(extent)
            # cell width: the largest reach of a pair (sources query one half skin further)
            self._cell = 2.0 * self._r_max + self._list_skin * (1.5 if self.pooled else 1.0)
            self._allocate_cells(8)
            if self.pooled:
                # free slots wait beyond the domain, one grid cell each (wdem.emitters.kernels.park)
                from .emitters.pool import park_positions

                self._park_origin = extent.max(axis=0) + 10.0 * self._cell
                st0 = s0.numpy()
                st0["x"][n_initial:] = park_positions(np.arange(n_initial, n), self._park_origin, self._cell,
                                                      self._grid_dims)
                s0.assign(st0)
                wp.copy(self._bufs[1], s0)

            # size the cell bins and the pair list from a first count
            wp.launch(self._nk.gather_positions, n, [s0, self.xref])
            while True:
                self._bin()
                need = int(self.status.numpy()[Status.BIN_NEED])
                if need <= self._grid.cap:
                    break
                self._allocate_cells(int(need * 1.5) + 1)
            wp.launch(self._nk.count_pairs, n, [self._grid, self.xref, self.props, F(self._r_max), F(self._list_skin),
                                                self.cnt, self.plane_p, self.plane_n, self.status] + self._nk_extra)
            needed = int(self.cnt.numpy().sum())
            self._allocate_lists(max(64, int(needed * 1.1) + 32))  # 10% margin: an overflow only redoes steps
            # CUDA fast math for the contact kernels (Scene.build(fast_math=...), throughput.py --fast-math)
            if fast_math is not None and not isinstance(fast_math, (bool, np.bool_)):
                raise TypeError(f"fast_math must be True, False or None (on for CUDA), got {fast_math!r}")
            self._fast_math = self.device.is_cuda if fast_math is None else bool(fast_math)
            # features: the parts of the step beyond the contact kernel, called in this order
            # (wdem.feature: sources first, then walls, bonds, orientations)
            self._user_forces = False  # a feature added with add_feature accumulates forces
            self._block_dim = 256  # CUDA threads per block of the step kernel (set_launch)
            self._max_registers = 0  # its register cap per thread, 0: the compiler's (set_launch)
            self.features = []
            self.context = StepContext(self)
            self.walls = None
            if scene.meshes or scene.beams:
                from .coupling.walls import WallSystem

                self.walls = WallSystem(self, scene.meshes, scene.beams, record=record_wall_forces,
                                        ties=scene.constraints)
                self.features.append(self.walls)
            if self.bonds is not None:
                self.features.append(self.bonds)
            self._orient = None
            if orientations:
                from .orientation import OrientationTracker

                self._orient = OrientationTracker(self)
                self.features.append(self._orient)
            self.pool = None
            if self.pooled:
                from .emitters.pool import ParticlePool

                self.pool = ParticlePool(self, scene, n_initial, self._park_origin, self._cell, self._grid_dims,
                                         self._material)
                self.pool.bind()
                self.features.insert(0, self.pool)
            self._rebuild(s0)  # a complete list from the start (cleared REBUILD flag)

        self._external = False
        self._compile()
        self.use_graph = self.device.is_cuda if use_graph is None else bool(use_graph)
        self._graph = None
        self.graph_launches = 0  # captured step graphs replayed (a count, for tests and profiling)
        self._check_status()

    # ----------------------------------------------------------------- set-up
    def _choose_grid_dims(self, pos: np.ndarray) -> tuple[int, int, int]:
        cell = 2.0 * self._r_max + self._list_skin
        ext = np.maximum(pos.max(axis=0) - pos.min(axis=0), cell)
        dims = np.clip(np.ceil(ext / cell).astype(np.int64) + 2, 4, 2048)
        limit = max(4096, 2 * self.n)
        while int(np.prod(dims)) > limit and dims.max() > 4:
            k = int(np.argmax(dims))
            dims[k] = max(4, dims[k] // 2)
        return int(dims[0]), int(dims[1]), int(dims[2])

    def _allocate_lists(self, capacity: int, keep: bool = False) -> None:
        V = self.types.V
        old = getattr(self, "nbr", None)
        self.capacity = int(capacity)
        with wp.ScopedDevice(self.device):
            self.nbr = wp.zeros(self.capacity, dtype=wp.int32)
            self.share = wp.zeros(self.capacity, dtype=wp.uint8)  # rolling shares per entry (wdem.neighbors)
            if self._history:
                prev_nbr, prev_hist = getattr(self, "old_nbr", None), getattr(self, "old_hist", None)
                self.hist = wp.zeros(self.capacity, dtype=self._H)
                if keep and prev_nbr is not None:
                    # the backup taken at the start of the failed rebuild holds the last valid list's
                    # springs (its entries without history are rebuilt by the rebuild that follows)
                    wp.copy(self.nbr, prev_nbr, count=prev_nbr.shape[0])
                    wp.copy(self.hist, prev_hist, count=prev_hist.shape[0])
                    wp.copy(self.off, self.old_off)
                    wp.copy(self.cnt, self.old_cnt)
                else:
                    self.old_off = wp.zeros(self.n, dtype=wp.int32)
                    self.old_cnt = wp.zeros(self.n, dtype=wp.int32)
                    self.cnt.zero_()  # a fresh list: no rows (and no springs) until the next build
                self._allocate_backup(max(getattr(self, "backup_capacity", 0),
                                          int(math.ceil(self.BACKUP_FRACTION * self.capacity))))
            else:
                self.hist = self._dummy_v
        del old
        self._graph = None  # a captured step graph holds the old arrays
        log.debug("wdem: pair-list capacity %d", self.capacity)

    def _allocate_backup(self, capacity: int) -> None:
        """(Re)allocate the compact history backup (:mod:`wdem.neighbors`) with ``capacity`` entries."""
        self.backup_capacity = int(min(max(capacity, 64), self.capacity))
        with wp.ScopedDevice(self.device):
            self.old_nbr = wp.zeros(self.backup_capacity, dtype=wp.int32)
            self.old_hist = wp.zeros(self.backup_capacity, dtype=self._H)
        self._graph = None
        log.debug("wdem: history backup capacity %d", self.backup_capacity)

    def _compile(self, speed_cap: bool = False) -> None:
        cfg = StepConfig(
            types=self.types,
            law=self.law_key,
            parts=self.n_parts,
            n_planes=self.n_planes,
            external_force=self._external,
            speed_cap=speed_cap,
            half_list=self.half_list,
            extra_forces=self.walls is not None or self.bonds is not None or self._user_forces,
            max_registers=self._max_registers,
            fast_math=self._fast_math and self.device.is_cuda,
        )
        self._pre_step, self._step_kernel, self._integrate_kernel = make_step_kernels(cfg)

    def _allocate_cells(self, cap: int) -> None:
        """(Re)allocate the cell grid's buckets with ``cap`` slots each (see :mod:`wdem.neighbors`)."""
        n_buckets = int(np.prod(self._grid_dims))
        g = cell_grid_type(self.types.F)()
        with wp.ScopedDevice(self.device):
            g.counts = wp.zeros(n_buckets, dtype=wp.int32)
            g.bins = wp.zeros(n_buckets * int(cap), dtype=wp.int32)
        g.cap = int(cap)
        g.dims = wp.vec3i(*self._grid_dims)
        g.inv_cell = self.types.F(1.0 / self._cell)
        self._grid = g
        self._graph = None
        log.debug("wdem: cell grid %s buckets x %d slots", self._grid_dims, cap)

    def _bin(self) -> None:
        self._grid.counts.zero_()
        wp.launch(self._nk.bin_points, self.n, [self.xref, self._grid, self.status], device=self.device)

    # -------------------------------------------------------------- pipeline
    def _rebuild(self, src) -> None:
        nk = self._nk
        F = self.types.F
        n = self.n
        for feat in self.features:
            feat.before_rebuild(src)  # freed slots are recycled, the active region retires (wdem.emitters)
        wp.launch(nk.gather_positions, n, [src, self.xref], device=self.device)
        self._bin()
        if self._history:
            # the entries with contact history, compacted (wdem.neighbors: history backup)
            wp.launch(nk.reset_word, 1, [self.status, Status.BACKUP_NEED], device=self.device)
            wp.launch(nk.backup_rows, n, [self.off, self.cnt, self.nbr, self.hist, self.status, self.backup_capacity,
                                          self.old_off, self.old_cnt, self.old_nbr, self.old_hist], device=self.device)
            wp.launch(nk.finalize_backup, 1, [self.status, self.backup_capacity], device=self.device)
        r_max, skin = F(self._r_max), F(self._list_skin)
        wp.launch(nk.count_pairs, n, [self._grid, self.xref, self.props, r_max, skin, self.cnt, self.plane_p,
                                      self.plane_n, self.status] + self._nk_extra, device=self.device)
        wp.launch(nk.reset_word, 1, [self.status, Status.NEEDED], device=self.device)
        wp.launch(nk.assign_rows, n, [self.cnt, self.status, self.off], device=self.device)
        wp.launch(nk.finalize_count, 1, [self.off, self.cnt, n, self.capacity, self.status, self._grid.cap],
                  device=self.device)
        args = [self._grid, self.xref, self.props, r_max, skin, self.off, self.cnt, self.status, self.nbr]
        if self._history:
            args += [self.hist, self.old_off, self.old_cnt, self.old_nbr, self.old_hist]
        else:
            args += [self._dummy_v, self.off, self.cnt, self.nbr, self._dummy_v]  # unused placeholders
        wp.launch(nk.fill_pairs, n, args + [self.plane_p, self.plane_n, self.deg] + self._nk_extra,
                  device=self.device)
        if self.half_list:
            self.deg.zero_()
            wp.launch(nk.degree, n, [self.off, self.cnt, self.nbr, self.status, self.deg], device=self.device)
        wp.launch(nk.pair_shares, n, [self.off, self.cnt, self.nbr, self.deg, self.status, self.share],
                  device=self.device)
        for feat in self.features:
            feat.after_rebuild(src)

    def _launch_one(self, parity: int) -> None:
        src, dst = self._bufs[parity], self._bufs[1 - parity]
        wp.launch(self._pre_step, 1, [self.status, self.n, self.bsort], device=self.device)
        for feat in self.features:
            feat.before_step(src)  # sources inject
        # the condition is the REBUILD word alone (a one-element view of the status array)
        wp.capture_if(self._rebuild_flag, on_true=lambda: self._rebuild(src))
        for feat in self.features:
            feat.accumulate(src)  # walls, bonds: forces into ctx.forces / ctx.torques
        f_ext = self._f_ext if self._external else self._dummy_v
        wp.launch(
            self._step_kernel,
            self.n,
            [src, dst, self.props, self.off, self.cnt, self.deg, self.nbr, self.share, self.hist, self.plane_p,
             self.plane_n,
             f_ext, self.xref, self._params, self._table, self._gravity, self._dt_w, self._half_skin_sq,
             self.status, self._v_cap, self._f_acc, self._t_acc],
            device=self.device,
            block_dim=self._block_dim,
        )
        if self._integrate_kernel is not None:
            wp.launch(
                self._integrate_kernel,
                self.n,
                [src, dst, self.props, self._f_acc, self._t_acc, f_ext, self.xref, self._gravity, self._dt_w,
                 self._half_skin_sq, self.status, self._v_cap],
                device=self.device,
            )
        for feat in self.features:
            feat.after_step(dst)  # tied spheres follow their walls, orientations advance

    def _capture(self) -> None:
        # make sure every module is loaded before capture
        with wp.ScopedCapture(device=self.device, force_module_load=True) as cap:
            for k in range(self.graph_steps):
                self._launch_one(k % 2)
        self._graph = cap.graph

    def _launch(self, nsteps: int) -> None:
        """Launch ``nsteps`` steps starting from parity ``self._steps % 2`` (no host sync)."""
        parity = self._steps % 2
        k = 0
        host = [f for f in self.features if f.needs_host]
        if host:
            # a Python callable drives a wall: the host updates it before every step (no graph)
            for k in range(nsteps):
                for p in host:
                    p.host_step(self._steps + k)
                self._launch_one((self._steps + k) % 2)
            return
        if self.use_graph and nsteps >= self.graph_steps:
            if parity == 1:
                self._launch_one(1)
                k += 1
            if self._graph is None:
                try:
                    self._capture()
                except RuntimeError as exc:  # e.g. a driver without conditional graph nodes
                    log.warning("wdem: CUDA graph capture failed (%s); stepping without graphs", exc)
                    self.use_graph = False
                    self._graph = None
                    while k < nsteps:
                        self._launch_one((self._steps + k) % 2)
                        k += 1
                    return
            while nsteps - k >= self.graph_steps:
                try:
                    wp.capture_launch(self._graph)
                    self.graph_launches += 1
                except RuntimeError as exc:  # the driver could not instantiate the graph
                    log.warning("wdem: CUDA graph launch failed (%s); stepping without graphs", exc)
                    self.use_graph = False
                    self._graph = None
                    break
                k += self.graph_steps
            parity = 0
        while k < nsteps:
            self._launch_one((self._steps + k) % 2)
            k += 1

    def _check_status(self) -> int:
        """Read the status words; handle overflow (returns steps to redo) and non-finite states."""
        st = self.status.numpy()
        grown = [feat.check_status(st) for feat in self.features]  # warnings; a feature's buffer that filled
        done = int(st[Status.STEPS])
        if st[Status.NAN_INDEX] < self.n:
            idx = int(st[Status.NAN_INDEX])
            self._steps = done
            raise FloatingPointError(
                f"wdem: non-finite state at step {done} (t = {done * self.dt:.6g}) for sphere {idx}; "
                f"dt = {self.dt:.4g} against a critical estimate of {self.dt_critical:.4g}: reduce dt, or check "
                "the input (initial overlaps, stiffness)"
            )
        if not st[Status.OVERFLOW]:
            if done != self._steps:
                raise RuntimeError(f"wdem: internal error: device ran {done} steps, host expected {self._steps}")
            return 0
        # an overflow: the device halted at step ``done``; grow what filled and redo the steps since
        if self._history and st[Status.BACKUP_NEED] > self.backup_capacity:
            # the history backup filled: the rebuild stopped before touching the lists, which stay
            need = int(st[Status.BACKUP_NEED])
            if need > self.capacity:
                raise RuntimeError(f"wdem: internal error: {need} springs to back up in a list of {self.capacity}")
            grown = max(int(need * 1.25) + 64, int(self.backup_capacity * 1.5))
            log.info("wdem: history backup from %d to %d entries", self.backup_capacity, min(grown, self.capacity))
            self._allocate_backup(grown)
        elif any(grown):
            pass  # a feature's buffer (static-wall candidates) filled at the rebuild and grew; it is redone
        else:
            if st[Status.BIN_NEED] > self._grid.cap:
                log.info("wdem: cell-grid buckets grow from %d to %d slots", self._grid.cap,
                         int(st[Status.BIN_NEED] * 1.5) + 1)
                self._allocate_cells(int(st[Status.BIN_NEED] * 1.5) + 1)
                st[Status.BIN_NEED] = 0
            # (a cell-bin overflow leaves ``needed`` short: the lists never shrink here)
            grown = max(self.capacity, int(st[Status.NEEDED] * 1.15) + 64)
            log.info("wdem: pair list from %d to %d entries", self.capacity, grown)
            self._allocate_lists(grown, keep=True)
        redo = self._steps - done
        self._steps = done
        st[Status.OVERFLOW] = 0
        st[Status.HALT] = 0
        st[Status.REBUILD] = 1
        self.status.assign(st)
        self._graph = None
        return redo

    # ------------------------------------------------------- integration API
    def invalidate_graph(self) -> None:
        """Drop the captured CUDA step graph: call after re-allocating or swapping a device array
        or changing a launch argument that the graph holds (it is captured again when needed)."""
        self._graph = None

    def add_feature(self, feature: Feature, forces: bool = True) -> None:
        """Join ``feature`` (a :class:`wdem.feature.Feature`) to the step pipeline, after the
        built-in ones: its hooks are called every step from now on (e.g. a coupling to a
        structural solver). ``forces``: it adds forces in ``accumulate`` (the step kernel then
        reads the accumulators; one recompilation)."""
        if not isinstance(feature, Feature):
            raise TypeError(f"add_feature: expected a wdem.feature.Feature, got {type(feature).__name__}")
        if feature in self.features:
            raise ValueError("add_feature: this feature is already part of the simulation")
        if forces and not (self.half_list or self.walls is not None or self.bonds is not None or self._user_forces):
            V = self.types.V
            self._f_acc = wp.zeros(self.n, dtype=V, device=self.device)
            self._t_acc = wp.zeros(self.n if self.rotational else 1, dtype=V, device=self.device)
        if forces and not self._user_forces:
            self._user_forces = True
            self._compile()
        self.features.append(feature)
        self._graph = None

    def capture_graph(self) -> None:
        """Capture the CUDA step graph now (it launches nothing), e.g. outside a timed region."""
        if self.device.is_cuda and self.use_graph and self._graph is None:
            self._capture()

    def set_launch(self, block_dim: int | None = None, max_registers: int | None = None,
                   fast_math: bool | None = None) -> None:
        """Launch options of the step kernel, for tuning and benchmarks (the defaults are tuned):
        CUDA threads per block, a register cap per thread (0: the compiler's choice) and fast
        math (see :meth:`wdem.Scene.build`). Recompiles as needed and drops the CUDA graph."""
        if block_dim is not None:
            if int(block_dim) < 1:
                raise ValueError(f"set_launch: block_dim must be >= 1, got {block_dim!r}")
            self._block_dim = int(block_dim)
        recompile = False
        if max_registers is not None and int(max_registers) != self._max_registers:
            if int(max_registers) < 0:
                raise ValueError(f"set_launch: max_registers must be >= 0, got {max_registers!r}")
            self._max_registers, recompile = int(max_registers), True
        if fast_math is not None:
            if not isinstance(fast_math, (bool, np.bool_)):
                raise TypeError(f"set_launch: fast_math must be True or False, got {fast_math!r}")
            if bool(fast_math) != self._fast_math:
                self._fast_math, recompile = bool(fast_math), True
        if recompile:
            self._compile()
        self._graph = None

    @property
    def launch_options(self) -> dict:
        """The step kernel's launch options (``block_dim``, ``max_registers``, ``fast_math``)."""
        return {"block_dim": self._block_dim, "max_registers": self._max_registers,
                "fast_math": self._fast_math and self.device.is_cuda}

    @property
    def step_kernel(self):
        """The compiled step kernel (for profiling, e.g. ``wp.get_cuda_kernel_properties``)."""
        return self._step_kernel

    def stats(self) -> "SimStats":
        """Named counters of the run so far (one host read of the status words)."""
        st = self.status.numpy()
        return SimStats(
            steps=self._steps,
            list_builds=int(st[Status.BUILDS]),
            pair_list_entries=int(st[Status.NEEDED]),
            pair_list_capacity=int(self.capacity),
            history_backup_capacity=int(getattr(self, "backup_capacity", 0)),
            cell_capacity=int(self._grid.cap),
            graph_launches=int(self.graph_launches),
            pool_full=bool(st[Status.POOL]),
        )

    def resize_lists(self, capacity: int, backup: int | None = None) -> None:
        """Re-allocate the pair lists with ``capacity`` entries (and the history backup with
        ``backup``), empty: for restoring a snapshot (:mod:`wdem.io.snapshot`)."""
        if int(capacity) != self.capacity:
            self._allocate_lists(int(capacity))
        if backup and self._history and int(backup) != self.backup_capacity:
            self._allocate_backup(int(backup))

    def restore_steps(self, steps: int) -> None:
        """Set the step count after the checkpoint arrays were restored (snapshots)."""
        steps = int(steps)
        if steps < 0:
            raise ValueError(f"restore_steps: steps must be >= 0, got {steps}")
        self._steps = steps
        self._graph = None

    # ----------------------------------------------------------------- public
    def step(self, n: int = 1) -> None:
        """Advance ``n`` time steps."""
        n = int(n)
        if n < 0:
            raise ValueError(f"step: n must be >= 0, got {n}")
        remaining = n
        while remaining > 0:
            chunk = min(remaining, self.check_interval)
            self._launch(chunk)
            self._steps += chunk
            remaining -= chunk
            remaining += self._check_status()

    def run(self, duration: float, progress: bool = False, callbacks: list | tuple = (), every: int | None = None,
            output: object = None, output_every: int | None = None) -> None:
        """Advance by ``duration`` [time] (rounded to whole steps), with an optional progress bar,
        callbacks and output frames.

        Args:
            duration: simulated time to advance [time], rounded to whole steps.
            progress: show a tqdm progress bar (in steps).
            callbacks: functions ``fn(sim)``, each called every ``every`` steps, or pairs
                ``(k, fn)``, called every ``k`` steps. A callback returning ``True`` ends the run
                at that step (the remaining steps are not taken).
            every: interval in steps of the callbacks given without one, and of the output when
                ``output_every`` is None.
            output: an object with ``write_frame(sim)`` (:class:`wdem.io.UsdWriter`,
                :class:`wdem.io.VtkWriter`, ...; the caller closes it), or a path whose suffix
                picks the writer (``.usdc``/``.usd``/``.usda``: USD; ``.pvd`` or a folder: VTK),
                opened and closed by this call (:func:`wdem.io.open_writer`).
            output_every: steps between output frames (default ``every``).

        Intervals count absolute steps: an interval ``k`` fires whenever ``sim.steps`` reaches a
        multiple of ``k``, and at the start if the run begins at step 0, so the initial state is
        recorded once and consecutive runs neither repeat nor skip a frame; an output opened
        from a path also gets the state at the start. At one step the callbacks run in order,
        then the output.
        """
        duration = float(duration)
        if not math.isfinite(duration) or duration < 0.0:
            raise ValueError(f"run: duration must be finite and >= 0, got {duration!r}")
        total = int(round(duration / self.dt))

        def interval(k, what: str) -> int:
            if k is None:
                raise ValueError(f"run: {what} needs an interval in steps: pass every= (or output_every=)")
            if isinstance(k, bool) or not isinstance(k, (int, np.integer)) or k < 1:
                raise ValueError(f"run: the interval of {what} must be an integer >= 1, got {k!r}")
            return int(k)

        events = []  # (interval, fn(sim)); the output last
        for cb in callbacks:
            if callable(cb):
                k, fn = every, cb
            elif isinstance(cb, (tuple, list)) and len(cb) == 2 and callable(cb[1]):
                k, fn = cb
            else:
                raise TypeError(f"run: a callback must be fn(sim) or a pair (k, fn(sim)), got {cb!r}")
            events.append((interval(k, f"callback {getattr(fn, '__name__', fn)!r}"), fn))
        writer, owned = None, False
        if output is not None:
            k_out = interval(output_every if output_every is not None else every, "the output")
            if callable(getattr(output, "write_frame", None)):
                writer = output
            elif isinstance(output, str) or hasattr(output, "__fspath__"):
                from .io import open_writer

                writer, owned = open_writer(output, self), True
            else:
                raise TypeError(f"run: output must have a write_frame(sim) method or be a path, got {output!r}")

            def write(sim) -> None:  # never ends the run, whatever write_frame returns
                writer.write_frame(sim)

            events.append((k_out, write))

        def fire() -> bool:
            s, stop = self._steps, False
            for k, fn in events:
                if s % k == 0 and fn(self) is True:
                    stop = True
            return stop

        bar = None
        try:
            if progress:
                from tqdm.auto import tqdm

                bar = tqdm(total=total, unit="step", desc="wdem")
            bar_chunk = max(1, min(self.check_interval, total // 100 or 1)) if progress else total
            end = self._steps + total
            stop = False
            if self._steps == 0:
                stop = fire()
            elif owned:
                writer.write_frame(self)  # a new file starts with the state at the start of the run
            while self._steps < end and not stop:
                s = self._steps
                nxt = min([end, s + bar_chunk] + [(s // k + 1) * k for k, _ in events])
                self.step(nxt - s)
                if bar is not None:
                    bar.update(nxt - s)
                stop = fire()
        finally:
            if bar is not None:
                bar.close()
            if owned:
                writer.close()

    def checkpoint_arrays(self) -> dict[str, wp.array]:
        """The device arrays that, with ``steps`` and ``capacity``, determine every later step.

        :mod:`wdem.io.snapshot` saves and restores exactly these (name -> array): a feature that
        adds device state registers its arrays here (a force provider through its ``arrays()``).
        Pair-list arrays have ``capacity`` entries: restore into them after
        ``resize_lists(capacity)``, and fetch this dict again after any re-allocation.
        Everything else (properties, planes, parameters, dt) follows from the scene and the
        build arguments.
        """
        arrays = {"state0": self._bufs[0], "state1": self._bufs[1], "status": self.status, "xref": self.xref,
                  "off": self.off, "cnt": self.cnt, "deg": self.deg, "nbr": self.nbr, "share": self.share,
                  "f_acc": self._f_acc,
                  "t_acc": self._t_acc}
        if self._history:
            arrays.update(hist=self.hist, old_off=self.old_off, old_cnt=self.old_cnt, old_nbr=self.old_nbr,
                          old_hist=self.old_hist)
        if self._f_ext is not None:
            arrays["f_ext"] = self._f_ext
        if self.pooled:
            # sources write sphere properties and read the cell bins between rebuilds
            arrays.update(props=self.props, cell_counts=self._grid.counts, cell_bins=self._grid.bins)
        for feat in self.features:  # walls, bonds: their own state, by unique names
            for name, arr in feat.checkpoint_arrays().items():
                if name in arrays:
                    raise RuntimeError(f"wdem: checkpoint array name {name!r} used twice")
                arrays[name] = arr
        return arrays

    def max_overlap(self) -> float:
        """Deepest current overlap, sphere-sphere or sphere-plane, as a fraction of the smaller radius."""
        _, kernel = make_relax_kernels(self.types, self.n_planes)
        out = wp.zeros(self.n, dtype=self.types.F, device=self.device)
        wp.launch(kernel, self.n, [self.state, self.props, self.off, self.cnt, self.nbr, self.plane_p, self.plane_n,
                                   out], device=self.device)
        return float(out.numpy().max())

    def resolve_overlaps(self, tolerance: float = 0.01, max_speed: float | None = None, max_steps: int = 200000,
                         check_every: int = 50) -> int:
        """Push overlapping spheres apart gently before a run (see :mod:`wdem.relax`).

        Args:
            tolerance: stop when the deepest overlap is below this fraction of the smaller radius.
            max_speed: speed cap during relaxation [length/time]; default ``0.01 r_min / dt``
                (a sphere moves at most 1% of the smallest radius per step).
            max_steps: give up (RuntimeError) after this many steps.
            check_every: steps between overlap checks.

        Returns the number of relaxation steps. Afterwards velocities and spins are zero,
        contact history is cleared and the clock is back at t = 0.
        """
        if self._steps != 0:
            raise RuntimeError("resolve_overlaps: call it before the first step")
        if not tolerance > 0.0:
            raise ValueError(f"resolve_overlaps: tolerance must be > 0, got {tolerance!r}")
        rest, _ = make_relax_kernels(self.types, self.n_planes)
        F, V = self.types.F, self.types.V
        v_max = float(max_speed) if max_speed is not None else 0.01 * float(self._radius.min()) / self.dt
        gravity, self._gravity = self._gravity, V(0.0, 0.0, 0.0)
        self._graph = None
        use_graph, self.use_graph = self.use_graph, False
        self._v_cap = F(v_max)
        self._compile(speed_cap=True)
        done = 0
        try:
            while self.max_overlap() > tolerance:
                if done >= max_steps:
                    raise RuntimeError(
                        f"resolve_overlaps: deepest overlap still {self.max_overlap():.3g} radii after {done} steps; "
                        "raise max_steps or max_speed, or start from a less overlapping configuration"
                    )
                self.step(check_every)
                done += check_every
        finally:
            self._gravity = gravity
            self.use_graph = use_graph
            self._v_cap = F(0.0)
            self._compile()
        # back to rest at t = 0, with the state in buffer 0
        wp.launch(rest, self.n, [self.state], device=self.device)
        if self._steps % 2:
            wp.copy(self._bufs[0], self._bufs[1])
        if self._history:
            self.hist.zero_()
        st = self.status.numpy()
        st[Status.STEPS] = 0
        st[Status.REBUILD] = 1
        self.status.assign(st)
        self._steps = 0
        self._graph = None
        log.info("wdem: overlaps resolved in %d steps", done)
        return done

    @property
    def time(self) -> float:
        """Simulated time [time]."""
        return self._steps * self.dt

    @property
    def steps(self) -> int:
        """Steps taken."""
        return self._steps

    @property
    def state(self) -> wp.array:
        """The current ``State`` device array (zero-copy). Buffers alternate every step:
        fetch this again after stepping."""
        return self._bufs[self._steps % 2]

    def _state_numpy(self) -> np.ndarray:
        return self.state.numpy()

    def _slots(self):
        """Pool scenes: the slots that hold a sphere (active or frozen), in slot order; else None."""
        if not self.pooled:
            return None
        return np.flatnonzero(self.props.numpy()["radius"] != 0.0)

    def _rows(self, a: np.ndarray) -> np.ndarray:
        idx = self._slots()
        return a if idx is None else a[idx]

    def _pool_props(self):
        """(radius, mass, inertia, fixed) of every slot, from the device (pool scenes). Frozen
        spheres keep their values with the sign flipped (radius and inverse mass < 0)."""
        pr = self.props.numpy()
        r = np.abs(np.asarray(pr["radius"], dtype=np.float64))
        inv_m = np.asarray(pr["inv_mass"], dtype=np.float64)
        safe_inv = np.where(inv_m != 0.0, np.abs(inv_m), 1.0)
        mass = np.where(inv_m != 0.0, 1.0 / safe_inv, self._mass)
        if self.rotational:
            inv_i = np.asarray(pr["inv_inertia"], dtype=np.float64)
            inertia = np.where(inv_i != 0.0, 1.0 / np.where(inv_i != 0.0, np.abs(inv_i), 1.0), self._inertia)
        else:
            inertia = 0.4 * mass * r * r
        return r, mass, inertia, inv_m <= 0.0

    def positions(self) -> np.ndarray:
        """Sphere centres, (N, 3) numpy [length]. With sources or an active region: the spheres that
        exist now (active and frozen) in slot order; :meth:`ids` names them."""
        return self._rows(np.array(self._state_numpy()["x"], dtype=self._np_float))

    def velocities(self) -> np.ndarray:
        """Velocities, (N, 3) numpy [length/time] (at the half step, as in central differences)."""
        return self._rows(np.array(self._state_numpy()["v"], dtype=self._np_float))

    def angular_velocities(self) -> np.ndarray:
        """Angular velocities, (N, 3) numpy [1/time]; zeros in a central-force scene (FRIC = 0)."""
        if not self.rotational:
            return self._rows(np.zeros((self.n, 3), dtype=self._np_float))
        return self._rows(np.array(self._state_numpy()["w"], dtype=self._np_float))

    def orientations(self) -> np.ndarray | None:
        """Unit quaternions ``(x, y, z, w)`` of the spheres, (N, 4) numpy, when the simulation was
        built with ``orientations=True`` (:mod:`wdem.orientation`); None otherwise."""
        if self._orient is None:
            return None
        return self._rows(np.array(self._orient.quat.numpy(), dtype=self._np_float))

    def ids(self) -> np.ndarray:
        """Sphere ids, (N,) int: the index in the scene for initial spheres, then in order of
        injection (pool scenes); the rows of :meth:`positions` and friends."""
        if not self.pooled:
            return np.arange(self.n)
        return self._rows(self.pool.ids.numpy().astype(np.int64))

    def material_indices(self) -> np.ndarray:
        """Index into ``sim.materials`` of every sphere (the rows of :meth:`positions`)."""
        if not self.pooled:
            return self._material.copy()
        return self._rows(self.pool.mats.numpy())

    @property
    def count(self) -> int:
        """Number of active spheres (pool scenes: not counting frozen ones or free slots)."""
        if not self.pooled:
            return self.n
        from .emitters.kernels import Counter

        return self.pool.counter(Counter.ACTIVE)

    def radii(self) -> np.ndarray:
        """Radii, (N,) numpy [length]."""
        if self.pooled:
            return self._rows(self._pool_props()[0])
        return self._radius.copy()

    def masses(self) -> np.ndarray:
        """Masses, (N,) numpy [mass] (of fixed spheres too, although they act as infinite)."""
        if self.pooled:
            return self._rows(self._pool_props()[1])
        return self._mass.copy()

    def inertias(self) -> np.ndarray:
        """Moments of inertia, (N,) numpy [mass length^2]."""
        if self.pooled:
            return self._rows(self._pool_props()[2])
        return self._inertia.copy()

    def fixed(self) -> np.ndarray:
        """Bool mask of fixed spheres (pool scenes: frozen ones too)."""
        if self.pooled:
            return self._rows(self._pool_props()[3])
        return self._fixed.copy()

    def kinetic_energy(self) -> float:
        """Translational plus rotational kinetic energy of the free spheres [energy] (float64)."""
        v = np.asarray(self.velocities(), dtype=np.float64)
        free = ~self.fixed()
        m, inertia = self.masses(), self.inertias()
        e = 0.5 * float(np.sum(m[free] * np.sum(v[free] ** 2, axis=1)))
        if self.rotational:
            w = np.asarray(self.angular_velocities(), dtype=np.float64)
            e += 0.5 * float(np.sum(inertia[free] * np.sum(w[free] ** 2, axis=1)))
        return e

    @property
    def external_forces(self) -> wp.array:
        """Per-sphere external force, a (N,) device array of vec3 [force] (zero-copy, writable from
        Warp code between steps). First access switches the feature on (one recompilation)."""
        if self._f_ext is None:
            self._f_ext = wp.zeros(self.n, dtype=self.types.V, device=self.device)
        if not self._external:
            self._external = True
            self._compile()
            self._graph = None
        return self._f_ext

    def set_external_forces(self, forces) -> None:
        """Set the per-sphere external force [force]: a (N, 3) array, kept until changed."""
        arr = np.asarray(forces, dtype=self._np_float)
        if arr.shape != (self.n, 3):
            raise ValueError(f"set_external_forces: expected shape ({self.n}, 3), got {arr.shape}")
        if not np.all(np.isfinite(arr)):
            raise ValueError(f"set_external_forces: row {int(np.argwhere(~np.isfinite(arr))[0][0])} is not finite")
        self.external_forces.assign(arr)

    def pair_list_size(self) -> int:
        """Entries in use in the candidate-pair list (directed pairs)."""
        return int(self.status.numpy()[Status.NEEDED])

    def _row_entries(self) -> tuple[np.ndarray, np.ndarray]:
        """(owner sphere, list position) of every entry in the pair rows (host copies)."""
        off, cnt = self.off.numpy(), self.cnt.numpy()
        total = int(cnt.sum())
        owner = np.repeat(np.arange(self.n), cnt)
        first = np.repeat(np.cumsum(cnt) - cnt, cnt)
        pos = np.repeat(off, cnt) + (np.arange(total) - first)
        return owner, pos

    def plane_history(self) -> np.ndarray | None:
        """Contact history of every (sphere, plane) pair, an (N, n_planes) numpy structured array
        (fields of the contact-history struct, e.g. ``xi`` the tangential spring [length]), or
        (N, n_planes, 3) when the history is the tangential spring alone; zero
        where a sphere has no entry for a plane (it is not near it). None without history
        (FRIC = 0 and no capillarity). Plane contacts are entries ``N + q`` of the pair rows."""
        if not self._history:
            return None
        hist = self.hist.numpy()
        out = np.zeros((self.n, self.n_planes) + hist.shape[1:], dtype=hist.dtype)
        owner, pos = self._row_entries()
        j = self.nbr.numpy()[pos]
        sel = j >= self.n
        out[owner[sel], j[sel] - self.n] = hist[pos[sel]]
        return out

    def device_bytes(self) -> int:
        """Bytes of device memory held by the simulation's arrays (cell grid included)."""
        arrays = [*self._bufs, self.props, self.xref, self.off, self.cnt, self.deg, self.nbr, self.share, self.status,
                  self._f_acc, self._t_acc, self._grid.bins, self._grid.counts]
        if self._history:
            arrays += [self.hist, self.old_nbr, self.old_hist, self.old_off, self.old_cnt]
        if self._f_ext is not None:
            arrays.append(self._f_ext)
        extra = sum(f.device_bytes() for f in self.features)
        return int(sum(a.capacity for a in arrays)) + int(extra)

    # ------------------------------------------------------------ mesh walls
    def _walls(self):
        if self.walls is None:
            raise ValueError("the scene has no mesh walls or beams (Scene.add_mesh, Scene.add_beams)")
        return self.walls

    def wall_load(self, k: int, point=None):
        """Total force [force] and torque [force length] about ``point`` (default the origin) of
        the spheres on mesh wall ``k`` during the last step, as a :class:`wdem.coupling.walls.WallLoad`
        (silo wall loads, drum torque)."""
        return self._walls().load(k, point)

    def beam_load(self, k: int, point=None):
        """Like :meth:`wall_load` for beam set ``k`` (:meth:`wdem.Scene.add_beams`)."""
        w = self._walls()
        return w.load(w.n_meshes + int(k), point)

    def wall_vertex_forces(self, k: int) -> np.ndarray:
        """Per-vertex reaction forces of the spheres on mesh wall ``k`` during the last step,
        (n_vertices, 3) numpy [force], world axes (they sum to ``wall_load(k).force``)."""
        return self._walls().vertex_forces(k)

    def wall_vertices(self, k: int) -> np.ndarray:
        """World vertex positions of mesh wall ``k`` at the time of the last step's forces [length]."""
        return self._walls().vertex_positions(k)

    def set_wall_vertices(self, k: int, points, velocities=None) -> None:
        """Deform mesh wall ``k`` (added with ``deformable=True``): new world vertex positions
        [length] and velocities [length/time] (default zero), kept until changed. Call between
        steps, e.g. from a structural solver coupling loop."""
        self._walls().set_vertices(k, points, velocities)


@dataclass(frozen=True)
class SimStats:
    """Counters of a simulation (:meth:`Simulation.stats`).

    Attributes:
        steps: steps taken.
        list_builds: pair-list builds so far.
        pair_list_entries: entries (directed candidate pairs and plane entries) of the last build.
        pair_list_capacity: entries the pair list holds before it grows.
        history_backup_capacity: entries of the compact contact-history backup.
        cell_capacity: slots per hash-grid bucket.
        graph_launches: captured CUDA step graphs replayed.
        pool_full: a source found no free slot (the pool capacity is too small).
    """

    steps: int
    list_builds: int
    pair_list_entries: int
    pair_list_capacity: int
    history_backup_capacity: int
    cell_capacity: int
    graph_launches: int
    pool_full: bool


def _pad_spheres(spheres: dict, capacity: int) -> dict:
    """The scene's spheres followed by free pool slots (radius 0, fixed)."""
    n0 = spheres["position"].shape[0]
    extra = capacity - n0
    out = {}
    for k, a in spheres.items():
        fill = {"fixed": True, "mass": 1.0, "inertia": 1.0}.get(k, 0)
        pad = np.full((extra, *a.shape[1:]), fill, dtype=a.dtype)
        out[k] = np.concatenate([a, pad])
    return out
