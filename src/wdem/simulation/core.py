"""The :class:`Simulation` facade: building the device arrays from a scene, and the features.

The step itself is described in :mod:`wdem.simulation`; the facade's other jobs live beside
it (lists, pipeline, runner, frames)."""

from __future__ import annotations

import logging
import math
import warnings

import numpy as np
import warp as wp

from ..feature import StepContext
from ..interactions.mechanics import folds, storage_type
from ..interactions.tables import ContactTable
from ..neighbors import PART_ALL, BondRows, Status
from ..particles import pack_particles, particle_types
from .frames import FramesMixin
from .lists import ListsMixin, sliced_offsets
from .pipeline import PipelineMixin, SimStats
from .reorder import ReorderMixin, check_sort_every
from .runner import RunnerMixin
from .threads import NativeBarrier, ThreadTeam, resolve_threads, split_ranges

__all__ = ["Simulation", "SimStats"]

log = logging.getLogger("wdem")


class Simulation(ListsMixin, PipelineMixin, RunnerMixin, FramesMixin, ReorderMixin):
    """A scene compiled onto a Warp device. Create with :meth:`wdem.Scene.build`.

    Attributes:
        dt: time step [time].
        dt_critical: critical time-step estimate [time].
        skin: neighbour-list skin [length].
        bsort: periodic rebuild interval in steps (0: only when needed).
        device: the Warp device.
        rotational: whether spheres carry rotational DOF (FRIC > 0).
        sort_every: steps between Z-order re-sorts of the spheres (0: never; :mod:`.reorder`).
        sorts: re-sorts done so far.
    """

    check_interval = 1000  # steps between host looks at the status array
    # the compact history backup starts at this fraction of the pair-list capacity: touching pairs
    # are about 70% of a settled bed's candidates at the default skin (0.2 r), fewer in looser flows
    BACKUP_FRACTION = 0.75
    graph_steps = 20  # steps per captured CUDA graph (even)

    def __init__(self, scene, device="cpu", dt=None, bsort=None, precision="float32", skin=None, safe=True,
                 dt_safety=0.2, use_graph=None, half_list=None, record_wall_forces=False, capacity=None,
                 orientations=False, fast_math=None, checks="warn", threads=None, sort_every=0,
                 fast_skin=None, partial_builds=None) -> None:
        wp.init()
        check_sort_every(sort_every)
        self.device = _get_device(device)
        # what rebuilds this simulation (checkpoints: wdem.io.checkpoint)
        self.scene = scene
        self.build_options = dict(device=str(device), dt=dt, bsort=bsort, precision=precision, skin=skin, safe=safe,
                                  dt_safety=dt_safety, use_graph=use_graph, half_list=half_list,
                                  record_wall_forces=record_wall_forces, capacity=capacity,
                                  orientations=orientations, fast_math=fast_math, checks=checks, threads=threads,
                                  sort_every=sort_every, fast_skin=fast_skin, partial_builds=partial_builds)
        n_spheres = scene.num_spheres
        # half lists pay off on the CPU from about a thousand spheres (one launch more per step)
        self.half_list = (self.device.is_cpu and n_spheres >= 1000) if half_list is None else bool(half_list)
        # CPU threads of the step (wdem.simulation.threads): the split half list over sphere ranges
        self.threads = resolve_threads(threads, n_spheres, self.device.is_cpu, self.half_list)
        # the contact laws, resolved and frozen now (later changes to the scene do not leak in)
        table = ContactTable.from_scene(scene)
        self.contact_table = table  # the per-part laws (wdem.interactions.tables.ContactTable)
        self.contact = table.uniform_law()  # the law of a one-part scene (the scene's law otherwise)
        self.law_key = table.key
        self.precision = precision
        self.rotational = table.rotational
        # a per-sphere part index where pairs differ or a wall couples with some materials only
        selects = any(isinstance(w.coupling.spheres, tuple) for w in [*scene.meshes, *scene.beams])
        self.n_parts = table.n_parts if (not table.uniform or selects) else 0
        law_cls = table.key.law
        # a living population (sources, active region): a pool of slots, the free ones flagged
        self.pooled = bool(scene.injections) or scene.active_region is not None
        self.types = particle_types(precision, self.rotational, tuple(law_cls.sphere_fields(wp.float32)),
                                    self.n_parts > 0, self.pooled)
        spheres, estimate, n_initial = _build_spheres(scene, capacity)
        self.n = n = spheres["position"].shape[0]
        self._fixed = spheres["fixed"].copy()
        self._radius = spheres["radius"].copy()
        self._mass = spheres["mass"].copy()
        self._inertia = spheres["inertia"].copy()
        self._material = spheres["material"].copy()
        self.materials = list(scene.materials)

        # ---- time step
        # bonds are created here, on the host, once (they are never searched for again)
        self.dt_critical, bond_plan = _critical_time_step(scene, table, spheres, estimate)
        if not 0.0 < dt_safety <= 1.0:
            raise ValueError(f"dt_safety must lie in (0, 1], got {dt_safety!r}")
        v0 = float(np.sqrt((estimate["velocity"] ** 2).sum(axis=1)).max())
        r_min = float(estimate["radius"].min())
        if dt is None:
            dt = _automatic_time_step(self.dt_critical, estimate, dt_safety)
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
        # fast lists (wdem.neighbors): the extra list margin of spheres found fast at a build [length]
        self.fast_skin = self._fast_skin_option(fast_skin)
        self._fast_lists = self.fast_skin > 0.0
        # fast_skin=None: on CUDA the simulation switches fast lists on by itself (ListsMixin.FAST_AUTO_BUILDS)
        self._fast_auto = (fast_skin is None and self.device.is_cuda and self.safe and not self.pooled)
        self._fast_mark = (0, 0)  # (steps, list builds) at the last look for fast lists
        self._fast_counts = None  # the fast-share count's device words (allocated at its first use)
        # partial builds (wdem.neighbors): only the rows of moved spheres and of the spheres near them
        self._partial = self._partial_option(partial_builds)
        # sliced rows (wdem.neighbors, "Sliced rows"): the stride of a row's entries
        self.row_stride = self._row_stride_option()
        self.slice_window = self._slice_window_option()  # (0: slices of consecutive spheres)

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
            st[Status.FULL_BUILD] = 1  # (partial builds: the first build lists every sphere)
            self.status.assign(st)
            self._rebuild_flag = self.status[Status.REBUILD:Status.REBUILD + 1]
            self.xref = wp.zeros(n, dtype=V)
            self.off = wp.zeros(n, dtype=wp.int32)
            self.cnt = wp.zeros(n, dtype=wp.int32)
            self.slice_order = None  # sliced rows in windows: a build's scratch (ListsMixin._place_slice_order)
            # the resolved contact scheme keeps a rate per contact, central-force scenes too
            resolved = dict(self.law_key.options).get("scheme") == "resolved"
            self._history = self.rotational or self.capillary or resolved
            # the per-contact history as the rows store it (wdem.interactions.mechanics.storage_type:
            # the law's struct, or the spring and rate memory folded into one vector)
            self.history_folded = folds(self.types, self.law_key.epsd, self.capillary, resolved,
                                        cuda=self.device.is_cuda)
            self._H = storage_type(self.types, self.law_key.epsd, self.capillary, resolved, self.history_folded)
            self.history_type = self._H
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

            # the list build's count keeps up to this many sphere candidates per sphere for the fill
            # (wdem.neighbors; half rows hold about 7 in a packing): the CPU always; CUDA scans twice
            # until the builds come often (ListsMixin.KEEP_BUILDS), then keeps KEEP_CUDA
            self._keep = (16 if self.half_list else 32) if self.device.is_cpu else 0
            self._build_mark = (0, 0)  # (steps, list builds) at the last look at the build rate
            self._keep_later = self.device.is_cuda and not self._keep  # keep once builds come often
            # bonds (wdem.bonds): device rows first, the pair-list kernels skip intact bonded pairs
            if self._partial and bond_plan is not None:
                raise ValueError("partial_builds is not available with bonds (a broken bond's pair must join "
                                 "rows that a partial build may copy); leave partial_builds=None")
            self.bonds = None
            if bond_plan is not None:
                from ..bonds.system import BondSystem

                self.bonds = BondSystem(self, bond_plan)
                self._nk_extra = [self.bonds.rows]
            else:
                empty = BondRows()
                empty.off = empty.cnt = empty.j = empty.bond = empty.broken = wp.zeros(1, dtype=wp.int32)
                self._nk_extra = [empty]  # unused: the kernels compile without the bond test
            self._make_list_kernels(self._keep, at_launch=self._keep_later)
            self.deg = wp.zeros(n, dtype=wp.int32)  # sphere candidates per sphere (planes not counted)
            # per-sphere force/torque accumulators: the half-list pair pass and the force providers
            # (walls, bonds) add into them; the step consumes them (cleared before the next step's adds)
            accumulate = self.half_list or bool(scene.meshes or scene.beams) or bond_plan is not None
            self._f_acc = wp.zeros(n if accumulate else 1, dtype=V)
            self._t_acc = wp.zeros(n if (accumulate and self.rotational) else 1, dtype=V)
            self._team = None
            if self.threads > 1:
                # the split half list's per-sphere arrays (per-entry ones: _allocate_lists)
                self._toff = wp.zeros(n, dtype=wp.int32)
                self._tcnt = wp.zeros(n, dtype=wp.int32)
                self._f_own = wp.zeros(n, dtype=V)
                self._t_own = wp.zeros(n if self.rotational else 1, dtype=V)
                self._ranges = split_ranges(n, self.threads)
                # the pair pass's range bounds, moved while stepping to balance the threads' work
                self._pair_bounds = wp.array(np.array([b for b, _ in self._ranges] + [n], dtype=np.int32),
                                             dtype=wp.int32)
                self._pair_view = self._pair_bounds.numpy()  # (a view on the CPU)
                # threads=None: the team may run the passes on one thread while that is faster (a host
                # whose cores are busy with other work); a count the user names is kept
                self._team = ThreadTeam(self.threads, adaptive=threads is None)
                self._barrier = NativeBarrier(self.threads, self.device)
                log.info("wdem: the CPU step runs on %d threads", self.threads)
            extent = estimate["position"]
            if self.pooled:
                extent = np.vstack([extent, *[src.cell_centres() for src in scene.injections]]
                                   + ([scene.active_region.lo, scene.active_region.hi] if scene.active_region else []))
            self._grid_dims = self._choose_grid_dims(extent)
            # cell width: the largest reach of a pair (sources query one half skin further)
            self._cell = 2.0 * self._r_max + self._list_skin * (1.5 if self.pooled else 1.0)
            self._allocate_cells()
            self._allocate_fast(extent)  # fast lists' margins and grid (placeholders without them)
            self._allocate_partial()  # partial builds' flags (placeholders without them)
            if self.pooled:
                # free slots wait beyond the domain, one grid cell each (wdem.emitters.kernels.park)
                from ..emitters.pool import park_positions

                self._park_origin = extent.max(axis=0) + 10.0 * self._cell
                st0 = s0.numpy()
                st0["x"][n_initial:] = park_positions(np.arange(n_initial, n), self._park_origin, self._cell,
                                                      self._grid_dims)
                s0.assign(st0)
                wp.copy(self._bufs[1], s0)

            # size the pair list from a first count
            wp.launch(self._nk.gather_positions, n, [s0, self.xref])
            self._bin()
            wp.launch(self._nk.count_pairs, n, [self._grid, self.xref, self.props, F(self._r_max), F(self._list_skin),
                                                self.cnt, self.plane_p, self.plane_n, self.status, self._kept,
                                                self._keep] + self._list_extra() + [self._moved_ids, PART_ALL, 0])
            # the slots the rows take (sliced rows pad each slice), and the entries per slot, for the
            # history backup's size
            cnt0 = self.cnt.numpy()
            needed = sliced_offsets(cnt0, self.row_stride, self.slice_window)[1]
            self._entry_share = float(np.maximum(cnt0, 0).sum()) / needed if needed > 0 else 1.0
            self._allocate_lists(max(64, int(needed * 1.1) + 32))  # 10% margin: an overflow only redoes steps
            # CUDA fast math for the contact kernels (Scene.build(fast_math=...), throughput.py --fast-math)
            if fast_math is not None and not isinstance(fast_math, (bool, np.bool_)):
                raise TypeError(f"fast_math must be True, False or None (on for CUDA), got {fast_math!r}")
            self._fast_math = self.device.is_cuda if fast_math is None else bool(fast_math)
            # features: the parts of the step beyond the contact kernel, called in this order
            # (wdem.feature: sources first, then walls, bonds, orientations)
            self._user_forces = False  # a feature added with add_feature accumulates forces
            self._block_dim = None  # CUDA threads per block of the step kernel (set_launch; None: by registers)
            self._step_block = 256  # the block size in use (chosen when the step kernel compiles)
            self._live_marks = self.device.is_cuda  # wdem.step: apart histories cleared under LIVE_MARK only
            # its register cap per thread, 0: the compiler's (set_launch); sliced rows: SLICED_REGISTERS
            self._max_registers = self.SLICED_REGISTERS if (self.device.is_cuda and self.row_stride > 1) else 0
            self.features = []
            self.context = StepContext(self)
            self.walls = None
            if scene.meshes or scene.beams:
                from ..coupling.walls import WallSystem

                self.walls = WallSystem(self, scene.meshes, scene.beams, record=record_wall_forces,
                                        ties=scene.constraints)
                self.features.append(self.walls)
            if self.bonds is not None:
                self.features.append(self.bonds)
            self._orient = None
            if orientations:
                from ..orientation import OrientationTracker

                self._orient = OrientationTracker(self)
                self.features.append(self._orient)
            self.pool = None
            if self.pooled:
                from ..emitters.pool import ParticlePool

                self.pool = ParticlePool(self, scene, n_initial, self._park_origin, self._cell, self._grid_dims,
                                         self._material)
                self.pool.bind()
                self.features.insert(0, self.pool)
            self._init_reorder(sort_every, extent.min(axis=0))  # re-sorting in flowing scenes (wdem.simulation.reorder)
            self._rebuild(s0)  # a complete list from the start (cleared REBUILD flag)

        self._external = False
        self._compile()
        # the step loop replays as a captured graph on CUDA and on the CPU (Warp records CPU
        # launches too): one native call per graph_steps steps instead of a Python launch per kernel
        self.use_graph = True if use_graph is None else bool(use_graph)
        self._graph = None
        self.graph_launches = 0  # captured step graphs replayed (a count, for tests and profiling)
        self.steps_redone = 0  # steps launched again after a buffer filled and grew (stats())
        self.health = None
        self._check_status()
        # build-time and run-time health checks (wdem.health)
        from ..health import HealthMonitor, check_setup

        self.health = HealthMonitor(self, checks)
        check_setup(self, self.health)

    def contacts(self, bonds: bool = True):
        """The contact network of the current state: every touching pair, plane, mesh-wall and beam
        contact and liquid bridge with its contact point, normal, overlap [length], normal and tangential force on
        sphere i [force] and state (sliding, wet, bonded), as a
        :class:`wdem.analysis.contacts.ContactNetwork` of numpy arrays.

        The forces are re-evaluated on the device from the current state and contact history
        with the step's own contact-law functions (the history is not written): they are exactly
        the contact forces the next :meth:`step` applies. ``bonds``: append the intact bonds
        (their forces as recorded in the last step). Mesh walls and beams are included (the wall
        kernel in its gather modes; wall ``k`` coded ``j = -1 - n_planes - k``,
        :func:`wdem.analysis.wall_code`): their sum over wall ``k`` is the next step's
        :meth:`wall_load` force. One kernel pair (two more with walls), one read of the count and
        one copy of the compacted records per call.
        """
        from ..analysis.contacts import gather_contacts

        return gather_contacts(self, self._table, bonds=bonds)



def default_time_step(scene, dt_safety: float = 0.2, capacity: int | None = None) -> float:
    """The time step [time] that ``scene.build(dt=None, dt_safety=dt_safety, capacity=capacity)``
    chooses, computed on the host without allocating anything on a device (the same functions
    as :class:`Simulation`'s constructor): ``dt_safety`` times the critical step estimate, and
    at most the step in which the fastest initial sphere moves 10% of the smallest radius.
    :class:`wdem.Batch` uses it to pick one step for all its variants."""
    if not 0.0 < dt_safety <= 1.0:
        raise ValueError(f"dt_safety must lie in (0, 1], got {dt_safety!r}")
    table = ContactTable.from_scene(scene)
    spheres, estimate, _ = _build_spheres(scene, capacity)
    dt_critical, _ = _critical_time_step(scene, table, spheres, estimate)
    return _automatic_time_step(dt_critical, estimate, dt_safety)


def sphere_slots(scene, capacity: int | None = None) -> int:
    """The number of sphere slots ``scene.build(capacity=capacity)`` allocates: the scene's spheres,
    plus the free pool slots of a scene with sources or an active region (host only)."""
    n0 = scene.num_spheres
    if bool(scene.injections) or scene.active_region is not None:
        from ..emitters.pool import pool_capacity

        return int(pool_capacity(scene, n0, capacity))
    return int(n0)


def _build_spheres(scene, capacity):
    """The per-sphere arrays a simulation is built from (tied spheres fixed; a pool padded with
    free slots), the arrays its time step and search sizes are estimated from (a pool: with
    samples of what its sources inject) and the number of initial spheres."""
    spheres = scene.sphere_arrays()
    if scene.constraints:
        # tied spheres move with their wall (wdem.coupling.walls): fixed for the integrator
        spheres["fixed"] = spheres["fixed"].copy()
        for ids, _ in scene.constraints:
            spheres["fixed"][ids] = True
    n_initial = spheres["position"].shape[0]
    estimate = spheres  # what the time step and search sizes are estimated from
    if bool(scene.injections) or scene.active_region is not None:
        from ..emitters.pool import pool_capacity, source_samples

        samples = source_samples(scene)
        estimate = {k: np.concatenate([spheres[k], samples[k]]) for k in spheres}
        spheres = _pad_spheres(spheres, pool_capacity(scene, n_initial, capacity))
    elif capacity is not None:
        raise ValueError("capacity= is for scenes with sources or an active region")
    return spheres, estimate, n_initial


def _critical_time_step(scene, table, spheres, estimate):
    """The critical time-step estimate [time] of the contact laws (and of the bonds), and the
    bond plan (None without bonds)."""
    wall_scale = max([w.coupling.sfp for w in [*scene.meshes, *scene.beams]], default=1.0)
    dt_critical = min(law.critical_time_step(estimate, scene.materials, wall_scale) for law in table.laws)
    bond_plan = None
    if scene.bonds:
        from ..bonds.system import plan_bonds

        bond_plan = plan_bonds(scene, spheres, table.rotational)
        dt_critical = min(dt_critical, bond_plan.critical_time_step())
    return dt_critical, bond_plan


def _automatic_time_step(dt_critical: float, estimate: dict, dt_safety: float) -> float:
    """``dt_safety`` times the critical step, and at most the step in which the fastest initial
    sphere moves 10% of the smallest radius [time]."""
    if not math.isfinite(dt_critical):
        raise ValueError("every sphere is fixed: nothing moves, give dt explicitly")
    dt = dt_safety * dt_critical
    v0 = float(np.sqrt((estimate["velocity"] ** 2).sum(axis=1)).max())
    if v0 > 0.0:
        # no sphere moves more than 10% of the smallest radius per step at its initial speed
        dt = min(dt, 0.1 * float(estimate["radius"].min()) / v0)
    return dt


def _get_device(device):
    """``wp.get_device`` with a wdem error that says what to pass instead."""
    try:
        return wp.get_device(device)
    except (RuntimeError, ValueError) as exc:
        have = [str(d) for d in wp.get_devices()]
        hint = "pass device='cpu'" if not wp.is_cuda_available() else f"pass one of {have}"
        raise ValueError(
            f"device {device!r} is not available on this machine (Warp: {exc}); its devices are {have}: {hint}"
            + ("" if wp.is_cuda_available() else " (no CUDA driver or GPU was found)")
        ) from None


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
