"""Device-side bookkeeping of a scene's mesh walls and beams.

:class:`WallSystem` owns the ``wp.Mesh`` objects, the beam BVH, the wall poses and
parameters, the per-sphere wall-contact history and the per-vertex reaction forces,
and plugs into the step pipeline of :class:`wdem.Simulation` as a force provider:

- ``after_rebuild(src)`` runs inside the list-rebuild branch: which spheres are near which
  static wall;
- ``accumulate(src)`` runs before the step kernel every step: wall poses from their motion
  curves (one thread per wall), then the contact kernel adds the wall forces and torques
  to the simulation's per-sphere accumulators (on several CPU threads in shares, with
  ``accumulate_head``, ``accumulate_part`` and ``accumulate_tail``: :mod:`wdem.feature`).

Physics: :mod:`wdem.coupling.mesh`.
"""

from __future__ import annotations

import logging

import numpy as np
import warp as wp

from ..curves import Curve
from ..neighbors import Status
from ..feature import Feature
from .mesh import face_bits_for, HISTORY_SLOTS, make_wall_kernels, make_wall_types, STREAM_ITEMS

__all__ = ["WallSystem", "WallLoad"]

log = logging.getLogger("wdem")


class WallLoad:
    """Total reaction on a wall during the last step: ``force`` [force] and ``torque``
    [force length] about ``point`` [length], world axes."""

    def __init__(self, force: np.ndarray, torque: np.ndarray, point: np.ndarray) -> None:
        self.force = force
        self.torque = torque
        self.point = point

    def __repr__(self) -> str:
        return f"WallLoad(force={self.force}, torque={self.torque}, point={self.point})"


class WallSystem(Feature):
    """Mesh walls and beams of a compiled simulation (created by :class:`wdem.Simulation`)."""

    def __init__(self, sim, meshes, beams, record: bool = False, ties=()) -> None:
        self.sim = sim
        self._need_prev = None  # the candidates the last look's build needed (check_status)
        types = sim.types
        F, V = types.F, types.V
        self.F, self.V = F, V
        ctx = sim.context
        npf = ctx.np_float
        self.meshes = list(meshes)
        self.beams = list(beams)
        self.n_meshes = len(self.meshes)
        self.n_walls = self.n_meshes + len(self.beams)
        contact = sim.contact
        self.friction = any(w.coupling.frictional for w in [*self.meshes, *self.beams])
        # SLAVE sets (SurfaceCoupling.spheres): walls that touch some spheres only
        sel = [w.coupling.spheres for w in [*self.meshes, *self.beams] if w.coupling.spheres is not None]
        self.selective = (1 if any(isinstance(x, tuple) for x in sel) else 0) | (
            2 if any(not isinstance(x, tuple) for x in sel) else 0)
        self.record = bool(record)
        self.cap = contact.capillary
        # liquid bridges reach s_crit beyond contact (the sphere's own bridge volume, r_max)
        self._extra = (contact.rupture_distance(ctx.r_max, 0.0) if self.cap else 0.0)
        # the resolved contact scheme keeps each wall contact's rate memory (wdem.interactions.mechanics)
        self.hist_on = self.friction or self.cap or dict(sim.law_key.options).get("scheme") == "resolved"
        wt = make_wall_types(F)
        self._wt = wt
        self.types = wt  # the wall structs (Pose, Motion, WallParams, WallHist)
        self._make_kernels()
        dev = sim.device
        n = sim.n
        # the CPU streams the wall reactions (wdem.coupling.mesh, stream mode) so that the threaded
        # step's threads can each take a share of the near list with the same sums to the last bit;
        # beams, deformed meshes and spheres injected between list builds are searched per step
        # and have no bounded region in the stream, so those scenes add them directly on one thread
        self.streamed = (dev.is_cpu and not self.beams and not sim.pooled
                         and not any(getattr(w, "deformable", False) for w in self.meshes))
        self._host_motion = []  # walls with a Python callable: (index, motion)
        # CUDA threads per block of the contact kernel (silo.py, flowing.py --wall-block-dim): 128, a few
        # blocks per multiprocessor for its few thousand threads (on the 1M hopper with fast lists, 128
        # against 256 raised the whole run's rate 1.7% on an H100; the kernel 10-30% faster on an H200)
        self.block_dim = 128
        # CUDA threads of the contact kernel, striding over the near list (a few per multiprocessor:
        # the spheres near a wall are a few % of a large scene)
        self.cuda_threads = min(n, self.CUDA_THREADS_PER_SM * max(1, getattr(dev, "sm_count", 1) or 1)) or 1
        with wp.ScopedDevice(dev):
            # meshes in their rest frame (rigid motion is applied to the spheres' query points)
            self._wp_meshes = []
            voff = []
            nv = 0
            for w in self.meshes:
                pts = wp.array(w.vertices.astype(np.float32), dtype=wp.vec3)
                vel = wp.zeros(w.vertices.shape[0], dtype=wp.vec3)
                idx = wp.array(w.faces.reshape(-1).astype(np.int32), dtype=wp.int32)
                self._wp_meshes.append(wp.Mesh(points=pts, indices=idx, velocities=vel, support_winding_number=False))
                voff.append(nv)
                nv += w.vertices.shape[0]
            for b in self.beams:
                voff.append(nv)
                nv += b.points.shape[0]
            self._voff = voff
            self._nv = nv
            ids = [m.id for m in self._wp_meshes] or [0]
            self.mesh_ids = wp.array(np.array(ids, dtype=np.uint64), dtype=wp.uint64)
            # beams: one BVH over all segments (each knows its wall)
            self._r_beam_max = 0.0
            if self.beams:
                pts, seg, rad, wall = [], [], [], []
                off = 0
                for k, b in enumerate(self.beams):
                    pts.append(b.points)
                    seg.append(b.segments + off)
                    rad.append(b.radius)
                    wall.append(np.full(b.segments.shape[0], self.n_meshes + k, np.int32))
                    off += b.points.shape[0]
                pts, seg, rad, wall = (np.concatenate(pts), np.concatenate(seg), np.concatenate(rad),
                                       np.concatenate(wall))
                lo = np.minimum(pts[seg[:, 0]], pts[seg[:, 1]]) - rad[:, None]
                hi = np.maximum(pts[seg[:, 0]], pts[seg[:, 1]]) + rad[:, None]
                self._bvh_lo = wp.array(lo.astype(np.float32), dtype=wp.vec3)
                self._bvh_hi = wp.array(hi.astype(np.float32), dtype=wp.vec3)
                self._bvh = wp.Bvh(self._bvh_lo, self._bvh_hi)
                self.beam_bvh = self._bvh.id
                self.beam_pts = wp.array(pts.astype(npf), dtype=V)
                self.beam_seg = wp.array(seg.astype(np.int32), dtype=wp.vec2i)
                self.beam_rad = wp.array(rad.astype(npf), dtype=F)
                self.beam_wall = wp.array(wall, dtype=wp.int32)
                self._r_beam_max = float(rad.max())
                self._beam_points_host = pts
            else:
                self.beam_bvh = wp.uint64(0)
                self.beam_pts = wp.zeros(1, dtype=V)
                self.beam_seg = wp.zeros(1, dtype=wp.vec2i)
                self.beam_rad = wp.zeros(1, dtype=F)
                self.beam_wall = wp.zeros(1, dtype=wp.int32)

            # parameters, motion curves, poses
            knots_t, knots_v, knots_c = [], [], []

            def add_curve(c) -> tuple[int, int]:
                if c is None:
                    return 0, 0
                if not isinstance(c, Curve):
                    val = np.atleast_1d(np.asarray(c, dtype=np.float64))
                    c = Curve([0.0], [val if val.size == 3 else [val[0], 0.0, 0.0]])
                vals = c.values if c.dim == 3 else np.hstack([c.values, np.zeros((c.values.shape[0], 2))])
                cum = c.cumulative()
                cum = cum if c.dim == 3 else np.hstack([cum, np.zeros((cum.shape[0], 2))])
                off = len(knots_t)
                knots_t.extend(c.times.tolist())
                knots_v.extend(vals.tolist())
                knots_c.extend(cum.tolist())
                return off, c.times.size

            prms, motions, poses, laws = [], [], [], []
            walls = [*self.meshes, *self.beams]
            sel_parts, sel_ids = [], []
            self._sel_id_rows = []  # offsets of the per-sphere selection rows in sel_ids (re-sorting)
            for k, w in enumerate(walls):
                cp = w.coupling
                laws.append(contact.wall_params(cp, F))  # the law against this wall
                q = wt.WallParams()
                q.sel, q.sel_off = 0, 0
                if isinstance(cp.spheres, tuple):  # by material (part)
                    q.sel, q.sel_off = 1, len(sel_parts)
                    row = np.zeros(max(1, sim.n_parts), dtype=np.int32)
                    for m in cp.spheres:
                        if m in sim.materials:
                            row[sim.materials.index(m)] = 1
                    sel_parts.extend(row.tolist())
                elif cp.spheres is not None:  # by sphere id
                    if sim.pooled:
                        raise ValueError(f"wall {w.name or k}: SurfaceCoupling(spheres=ids) in a scene with sources or "
                                         "an active region: select by material instead (spheres=material)")
                    if cp.spheres.size and cp.spheres.max() >= n:
                        raise ValueError(f"wall {w.name or k}: SurfaceCoupling.spheres names sphere "
                                         f"{int(cp.spheres.max())}, but the scene has {n} spheres")
                    q.sel, q.sel_off = 2, len(sel_ids)
                    self._sel_id_rows.append(len(sel_ids))
                    row = np.zeros(n, dtype=np.uint8)
                    row[cp.spheres] = 1
                    sel_ids.extend(row.tolist())
                q.fric_s = F(cp.fric_s)
                q.fric_d = F(cp.fric_d)
                q.decay = F(cp.decay)
                q.node = 1 if cp.node_to_surface else 0
                motion = getattr(w, "motion", None)
                deformable = getattr(w, "deformable", False)
                q.always = 1 if deformable else 0  # (rigid motion: cached candidates, wdem.coupling.mesh)
                q.deform = 1 if deformable else 0
                q.voff = voff[k]
                if k < self.n_meshes:  # the vertex bounds as the BVH holds them (float32)
                    v32 = w.vertices.astype(np.float32).astype(npf)
                    q.lo, q.hi = V(*v32.min(axis=0)), V(*v32.max(axis=0))
                belt = cp.belt_velocity
                m = wt.Motion()
                m.b_off, m.b_len = 0, 0
                if isinstance(belt, Curve):
                    m.b_off, m.b_len = add_curve(belt)
                    q.belt = V(*belt(0.0))
                elif belt is not None:
                    q.belt = V(*belt)
                m.axis = V(0.0, 0.0, 1.0)
                m.center = V(0.0, 0.0, 0.0)
                pose = wt.Pose()
                pose.q = wp.types.quaternion(F)(0.0, 0.0, 0.0, 1.0)
                if motion is not None:
                    m.axis = V(*motion.axis)
                    m.center = V(*motion.center)
                    pose.center = V(*motion.center)
                    if motion.function is not None:
                        self._host_motion.append((k, motion))
                        vel, om = motion.function(0.0)
                        m.t_off, m.t_len = add_curve(np.asarray(vel, dtype=np.float64))
                        m.r_off, m.r_len = add_curve(float(om))
                        self._host_pose = {k: (np.zeros(3), 0.0, np.asarray(vel, float), float(om))}
                    else:
                        m.t_off, m.t_len = add_curve(motion.velocity)
                        m.r_off, m.r_len = add_curve(motion.angular_velocity)
                        d0, th0 = _integral_at_zero(motion)
                        m.d0 = V(*d0)
                        m.th0 = F(th0)
                prms.append(q)
                motions.append(m)
                poses.append(pose)
            if not knots_t:
                knots_t, knots_v, knots_c = [0.0], [[0.0, 0.0, 0.0]], [[0.0, 0.0, 0.0]]
            # rigidly moving walls: the largest distance of a vertex from the rotation centre, for the
            # rebuild when the wall has moved half the skin since the last build (-1: a fixed or a
            # deformable wall, which that test skips)
            rho = []
            for k, w in enumerate(walls):
                motion = getattr(w, "motion", None)
                if motion is None or getattr(w, "deformable", False):  # (beams do not move)
                    rho.append(-1.0)
                else:
                    rho.append(float(np.linalg.norm(w.vertices - np.asarray(motion.center), axis=1).max()))
            self._rigid_moving = any(v >= 0.0 for v in rho)
            # a rigidly moving wall's candidates are cached this much farther out [length], and the
            # lists are rebuilt once a point of it has moved half the skin plus this much: a sphere
            # moves at most half the skin between builds, so sphere and wall together stay within
            # the cached reach; a turning drum then rebuilds (1 + 2 WALL_MARGIN) times less often
            self.wall_margin = self.WALL_MARGIN * sim.skin if self._rigid_moving else 0.0
            self.rho = wp.array(np.asarray(rho, dtype=npf), dtype=F)
            self.kt = wp.array(np.asarray(knots_t, dtype=npf), dtype=F)
            self.kv = wp.array(np.asarray(knots_v, dtype=npf), dtype=V)
            self.kc = wp.array(np.asarray(knots_c, dtype=npf), dtype=V)
            self.prms = wp.array(prms, dtype=wt.WallParams)
            self.laws = wp.array(laws, dtype=sim.law_key.law.params_struct(F))
            self.sel_parts = wp.array(np.asarray(sel_parts or [0], dtype=np.int32), dtype=wp.int32)
            self.sel_ids = wp.array(np.asarray(sel_ids or [0], dtype=np.uint8), dtype=wp.uint8)
            self.motions = wp.array(motions, dtype=wt.Motion)
            self.poses = wp.array(poses, dtype=wt.Pose)
            self.built_poses = wp.array(poses, dtype=wt.Pose)  # the poses at the last list build
            self._moving = any(getattr(w, "motion", None) is not None or isinstance(w.coupling.belt_velocity, Curve)
                               for w in walls)
            self.mask = wp.zeros(n, dtype=wp.int32)
            self.near_list = wp.zeros(n, dtype=wp.int32)  # spheres near a wall (set at list rebuilds)
            self.near_count = wp.zeros(1, dtype=wp.int32)
            # static walls' candidate triangles: per-sphere rows in one buffer, sized from a first
            # count (``rebuild`` with no room only counts) and grown on overflow (Simulation)
            self.cand_off = wp.zeros(n, dtype=wp.int32)
            self.ncand = wp.zeros(n, dtype=wp.int32)
            self.allocate_candidates(0)
            self.hist = wp.zeros(n * HISTORY_SLOTS if self.hist_on else 1, dtype=wt.WallHist)
            if self.hist_on:
                h = self.hist.numpy()
                h["wall"] = -1
                self.hist.assign(h)
            self.vert_force = wp.zeros(max(1, nv), dtype=V)
            self.couples = wp.zeros(max(1, self.n_walls), dtype=V)
            # CUDA: the contact kernel adds the reactions into SPREAD copies (fewer threads on one
            # atomic address; measured on the 1M hopper's 8-vertex floor: see benchmarks/RESULTS.md),
            # summed into vert_force and couples after it; the CPU adds into them directly
            self.spread = self._copies(sim.device)
            # the copies are summed when read (load, vertex_forces, a snapshot), not after every step, until
            # device views of the sums are handed out (device_reactions: a coupled solver reads them on the
            # device after each step); on the 1M hopper the two sums took 0.02 ms of a 0.37 ms step (H200)
            self._sum_each_step = False
            if self.spread > 1:
                self._vf_copies = wp.zeros(self.spread * self.vert_force.shape[0], dtype=V)
                self._cp_copies = wp.zeros(self.spread * self.n_walls, dtype=V)
            else:
                self._vf_copies, self._cp_copies = self.vert_force, self.couples
            self.rec_f = wp.zeros(n if self.record else 1, dtype=V)
            self.rec_t = wp.zeros(n if self.record else 1, dtype=V)
            # the contact-network gather (contact_records): its per-sphere counts, allocated on first use
            self._no_counts = wp.zeros(1, dtype=wp.int32)
            self._no_records = wp.zeros(1, dtype=self.kernels.Rec)
            self._g_counts = None
            self._g_first = None
            # spheres tied to walls (*CONTACT_CONSTRAINT_NODES_TO_SURFACE)
            self.ties = list(ties)
            if self.ties:
                t_ids = np.concatenate([np.asarray(ids, dtype=np.int32) for ids, _ in self.ties])
                t_walls = np.concatenate([np.full(len(ids), k, np.int32) for ids, k in self.ties])
                self.tie_ids = wp.array(t_ids, dtype=wp.int32)
                self.tie_walls = wp.array(t_walls, dtype=wp.int32)
                self.tie_faces = wp.zeros(len(t_ids), dtype=wp.int32)
                self.tie_bary = wp.zeros(len(t_ids), dtype=V)
                self.tie_offset = wp.zeros(len(t_ids), dtype=V)
                self.poses_next = wp.array(poses, dtype=wt.Pose)
                wp.launch(self.kernels.tie_setup, len(t_ids),
                          [sim.state, self.tie_ids, self.tie_walls, self.mesh_ids, self.poses, self.tie_faces,
                           self.tie_bary, self.tie_offset])
            # a first pose evaluation (t = 0)
            if self._moving:
                wp.launch(self.kernels.update_motion, self.n_walls,
                          [sim.status, sim.context.dt, self.motions, self.kt, self.kv, self.kc, self.poses, self.prms, 0])
            # size the candidate buffer: a search with no room only counts (and flags the overflow,
            # undone here); the simulation's first list build then fills it
            before = sim.status.numpy().copy()  # (a view of the array on the CPU)
            self.after_rebuild(sim.state)
            need = int(sim.status.numpy()[Status.WALL_NEED])
            sim.status.assign(before)
            self.allocate_candidates(int(need * 1.25) + 64)

    def _copies(self, device) -> int:
        """Copies of the wall reactions the contact kernel spreads its atomic adds over: 1 on the
        CPU (one task walks the near list), up to SPREAD on CUDA."""
        if not device.is_cuda:
            return 1
        return int(min(self.SPREAD, max(1, self.SPREAD_ENTRIES // self.vert_force.shape[0])))

    def allocate_candidates(self, capacity: int, keep: bool = False) -> None:
        """(Re)allocate the buffer of cached static-wall candidates (``capacity`` entries, at least 1)
        and, on the CPU, the reaction stream that their regions index. ``keep``: the cached
        candidates are copied over (growing between list builds; capacity at least the current)."""
        old = self.cand if keep else None
        if old is not None and int(capacity) < self.cand_capacity:
            raise ValueError(f"allocate_candidates: keeping the candidates needs a capacity of at least "
                             f"{self.cand_capacity}, got {capacity}")
        self.cand_capacity = int(capacity)
        dev = self.sim.device
        self.cand = wp.zeros(max(1, self.cand_capacity), dtype=wp.int32, device=dev)
        if old is not None:
            wp.copy(self.cand, old, count=old.shape[0])
        items = STREAM_ITEMS * self.cand_capacity if self.streamed else 0
        self.s_idx = wp.zeros(max(1, items), dtype=wp.int32, device=dev)
        self.s_val = wp.zeros(max(1, items), dtype=self.V, device=dev)
        self.s_cnt = wp.zeros(self.sim.n if self.streamed else 1, dtype=wp.int32, device=dev)
        self.sim.invalidate_graph()  # a captured step graph holds the old buffer
        log.debug("wdem: wall candidate buffer %d entries", self.cand_capacity)

    def check_status(self, st: np.ndarray) -> bool:
        """At a host look: after an overflow, grow the candidate buffer if it was the one that filled
        (the steps since are redone); otherwise grow it now, the cached candidates kept, if the need
        is growing and the next look's builds may need more than :attr:`GROW_AHEAD` of it (the last
        build's need plus its growth since the previous look: a fill settling onto a wall)."""
        need = int(st[Status.WALL_NEED])
        prev = self._need_prev if self._need_prev is not None else need
        self._need_prev = need
        if need > self.cand_capacity:
            grown = max(2 * need + 64, 2 * self.cand_capacity)
            log.info("wdem: wall candidate buffer from %d to %d entries", self.cand_capacity, grown)
            self.allocate_candidates(grown)
            return True
        expected = need + max(need - prev, 0)
        if need > prev and expected > self.GROW_AHEAD * self.cand_capacity:
            grown = max(2 * expected + 64, 2 * self.cand_capacity)
            log.info("wdem: wall candidate buffer from %d to %d entries (ahead of an overflow: %d needed, %d "
                     "expected)", self.cand_capacity, grown, need, expected)
            self.allocate_candidates(grown, keep=True)
        return False

    # ------------------------------------------------------------- pipeline
    supports_reorder = True
    SPREAD = 32  # copies of the wall reactions on CUDA (at most)
    SPREAD_ENTRIES = 1 << 20  # and at most this many vertex entries in all the copies
    WALL_MARGIN = 1.0  # a rigidly moving wall's extra candidate reach, in skins (see wall_margin)
    # grow the candidate buffer (to twice the expected need) at a host look once the need is growing and
    # the next builds may need more than this share of it: a turning drum's loose fill settling onto its
    # wall overflowed the buffer, grown by 1.5 at each overflow, five times in its first 0.04 s, each
    # overflow redoing up to 1000 steps (2,507 of the side-20 drum's first 6,000 steps on the CPU, 9 now;
    # the 1M drum's 7,860 of its first 5,000 on an H100). At 0.5 a hopper's buffer, sized at 1.25 times its
    # first need, doubled at its first look for a need grown by 1%
    GROW_AHEAD = 0.8
    CUDA_THREADS_PER_SM = 1024  # threads of the CUDA contact kernel per multiprocessor (cuda_threads)

    def reorder(self, perm, inv) -> None:
        """The spheres were re-sorted (wdem.simulation.reorder): their wall contact histories,
        selections and recorded wall forces follow them, tied spheres are renamed; the candidate
        rows and the near list are rebuilt with the lists."""
        from ..simulation.reorder import permute, rename

        n = self.sim.n
        permute(self.hist, perm, block=HISTORY_SLOTS)
        for o in self._sel_id_rows:
            permute(self.sel_ids[o:o + n], perm)
        permute(self.rec_f, perm)
        permute(self.rec_t, perm)
        if self.ties:
            rename(self.tie_ids, inv)

    @property
    def needs_host(self) -> bool:
        """Whether a Python callable drives a wall (the host updates it every step, no graph)."""
        return bool(self._host_motion)

    def host_step(self, step: int) -> None:
        """Before step ``step``: integrate the callable motions to the step's time (midpoint rule)
        and load them as one-knot curves."""
        dt = self.sim.dt
        t = step * dt
        kt = self.kt.numpy()
        kv = self.kv.numpy()
        kc = self.kc.numpy()
        ms = self.motions.numpy()
        for k, motion in self._host_motion:
            d, th, vel, om = self._host_pose[k]
            vel_new, om_new = motion.function(t)
            vel_new = np.asarray(vel_new, dtype=np.float64)
            if step > 0:
                d = d + 0.5 * dt * (vel + vel_new)
                th = th + 0.5 * dt * (om + float(om_new))
            self._host_pose[k] = (d, th, vel_new, float(om_new))
            m = ms[k]
            to, ro = int(m["t_off"]), int(m["r_off"])
            kt[to], kv[to], kc[to] = t, vel_new, 0.0
            kt[ro], kv[ro], kc[ro] = t, (float(om_new), 0.0, 0.0), 0.0
            m["d0"] = -d
            m["th0"] = -th
        self.kt.assign(kt)
        self.kv.assign(kv)
        self.kc.assign(kc)
        self.motions.assign(ms)

    def after_step(self, dst) -> None:
        """After the integration: tied spheres take their wall point's position and velocity at the
        new time."""
        if not self.ties:
            return
        sim = self.sim
        if self._moving:
            wp.launch(self.kernels.update_motion, self.n_walls,
                      [sim.status, sim.context.dt, self.motions, self.kt, self.kv, self.kc, self.poses_next, self.prms, 1],
                      device=sim.device)
        wp.launch(self.kernels.tie_step, self.tie_ids.shape[0],
                  [dst, self.tie_ids, self.tie_walls, self.tie_faces, self.tie_bary, self.tie_offset, self.mesh_ids,
                   self.poses_next if self._moving else self.poses, self.prms, sim.status, sim.xref,
                   sim.context.half_skin_sq], device=sim.device)

    def _make_kernels(self) -> None:
        sim = self.sim
        self.kernels = make_wall_kernels(sim.types, sim.law_key, sim.n_planes, self.n_meshes > 0,
                                         len(self.beams) > 0, self.friction, self.record, self.cap,
                                         sim.launch_options["fast_math"],
                                         face_bits_for(self.n_meshes, max([w.faces.shape[0] for w in self.meshes],
                                                                          default=1)),
                                         self.selective, sim.fast_lists)

    def lists_changed(self) -> None:
        # fast lists switched on or off: the near list reaches each sphere's margin further, or not
        # (wdem.coupling.mesh)
        self._make_kernels()

    def after_rebuild(self, src) -> None:
        sim = self.sim
        if self._rigid_moving:
            wp.copy(self.built_poses, self.poses)  # the candidates below are cached at these poses
        self.near_count.zero_()
        sim.context.reset_word(Status.WALL_NEED)
        wp.launch(self.kernels.near, sim.n,
                  [sim.xref, sim.props, self.F(sim.skin + self.wall_margin), self.n_meshes, self.mesh_ids, self.poses,
                   self.prms,
                   self.beam_bvh, self.F(self._r_beam_max), self.mask, self.cand, self.cand_off, self.ncand,
                   self.cand_capacity, sim.status, self.F(self._extra), self.near_list, self.near_count, self.hist,
                   sim.context.margins], device=sim.device)
        wp.launch(self.kernels.finalize_near, 1, [sim.status, self.cand_capacity], device=sim.device)

    def accumulate(self, src) -> None:
        self.accumulate_head(src)
        if self.streamed:
            self.accumulate_part(src, 0, 1)
        else:
            # CUDA: threads striding over the near list (the kernel's ``parts``); the CPU without the
            # stream: one task walks it
            if self.sim.device.is_cpu:
                self._launch_contacts(src, self.kernels.contacts_loop, 1, 0, 1)
            else:
                self._launch_contacts(src, self.kernels.contacts, self.cuda_threads, 0, self.cuda_threads)
        self.accumulate_tail(src)

    def accumulate_head(self, src) -> None:
        """The part of :meth:`accumulate` before the contact kernel: wall poses, the moved-wall
        rebuild test, the reactions zeroed."""
        sim = self.sim
        if self._moving:
            wp.launch(self.kernels.update_motion, self.n_walls,
                      [sim.status, sim.context.dt, self.motions, self.kt, self.kv, self.kc, self.poses, self.prms, 0],
                      device=sim.device)
        if self._rigid_moving:
            # a rigid wall that moved half the skin plus its margin since the build: rebuild first
            wp.launch(self.kernels.wall_moved, self.n_walls,
                      [self.poses, self.built_poses, self.rho, self.F(0.5 * sim.skin + self.wall_margin), sim.status],
                      device=sim.device)
        self._vf_copies.zero_()
        self._cp_copies.zero_()
        if self.record:
            self.rec_f.zero_()
            self.rec_t.zero_()

    @property
    def splits(self) -> bool:
        """Whether the threaded CPU step may run the contact kernel in shares
        (:meth:`accumulate_part`) on its threads: the reactions are streamed."""
        return self.streamed

    def accumulate_part(self, src, part: int, parts: int) -> None:
        """Streamed contact kernel (CPU) over share ``part`` of ``parts`` of the near list: the
        spheres' wall forces, histories and reaction items, each sphere writing only its own; the
        reactions are added up by :meth:`accumulate_tail`."""
        self._launch_contacts(src, self.kernels.contacts_stream, 1, part, parts)

    def accumulate_tail(self, src) -> None:
        """The part of :meth:`accumulate` after the contact kernel(s): the reactions summed."""
        sim = self.sim
        if self.streamed:
            wp.launch(self.kernels.sum_stream, 1,
                      [sim.status, self.near_list, self.near_count, self.cand_off, self.s_idx, self.s_val, self.s_cnt,
                       self._vf_copies, self._cp_copies], device=sim.device)
        if self._sum_each_step:
            self._sum_copies()

    def _sum_copies(self) -> None:
        """The reactions' copies (CUDA) summed into ``vert_force`` and ``couples``."""
        if self.spread > 1:
            sim = self.sim
            wp.launch(self.kernels.sum_copies, self.vert_force.shape[0], [self._vf_copies, self.vert_force],
                      device=sim.device)
            wp.launch(self.kernels.sum_copies, self.n_walls, [self._cp_copies, self.couples], device=sim.device)

    def _launch_contacts(self, src, kernel, dim: int, part: int, parts: int) -> None:
        sim = self.sim
        wp.launch(kernel, dim,
                  [src, sim.props, sim.status, sim.deg, self.mask, self.cand, self.cand_off, self.ncand, self.n_meshes,
                   self.mesh_ids, self.poses, self.prms,
                   self.beam_bvh, self.beam_pts, self.beam_seg, self.beam_rad, self.beam_wall,
                   self.F(self._r_beam_max), self.hist, self._vf_copies, self._cp_copies, sim.context.forces,
                   sim.context.torques, self.rec_f, self.rec_t, sim.context.dt, sim.context.params, self.laws,
                   self.sel_parts, self.sel_ids, self.F(self._extra), self.near_list, self.near_count, 0,
                   self._no_counts, self._no_counts, self._no_records, self.s_idx, self.s_val, self.s_cnt, part, parts],
                  device=sim.device, block_dim=self.block_dim)

    def contact_records(self, code0: int) -> np.ndarray:
        """The wall contacts the next step applies, as contact records (:mod:`wdem.analysis.contacts`;
        wall ``k`` coded ``j = code0 - k``), in sphere order: the step's contact kernel in its gather
        modes on the current state, wall poses and wall history, writing none of them."""
        sim = self.sim
        dev = sim.device
        n = sim.n
        k = self.kernels
        poses, prms = self.poses, self.prms
        if self._moving:
            # the poses of the next step's time (lag 1: the step counter has not moved yet)
            poses = wp.clone(self.poses)
            prms = wp.clone(self.prms)
            wp.launch(k.update_motion, self.n_walls,
                      [sim.status, sim.context.dt, self.motions, self.kt, self.kv, self.kc, poses, prms, 1],
                      device=dev)
        if self._g_counts is None or self._g_counts.shape[0] != n:
            self._g_counts = wp.zeros(n, dtype=wp.int32, device=dev)
            self._g_first = wp.zeros(n, dtype=wp.int32, device=dev)
        counts, first = self._g_counts, self._g_first
        counts.zero_()

        def args(mode_out):
            return [sim.state, sim.props, sim.status, sim.deg, self.mask, self.cand, self.cand_off, self.ncand,
                    self.n_meshes, self.mesh_ids, poses, prms, self.beam_bvh, self.beam_pts, self.beam_seg,
                    self.beam_rad, self.beam_wall, self.F(self._r_beam_max), self.hist, self.vert_force, self.couples,
                    sim.context.forces, sim.context.torques, self.rec_f, self.rec_t, sim.context.dt,
                    sim.context.params, self.laws, self.sel_parts, self.sel_ids, self.F(self._extra), self.near_list,
                    self.near_count, int(code0), counts, first, mode_out, self.s_idx, self.s_val, self.s_cnt, 0, n]

        wp.launch(k.gather_count, n, args(self._no_records), device=dev)
        wp.utils.array_scan(counts, first, inclusive=False)
        c = counts.numpy()
        m = int(c.sum())
        if m == 0:
            return np.zeros(0, dtype=k.Rec.numpy_dtype())
        records = wp.empty(m, dtype=k.Rec, device=dev)
        wp.launch(k.gather_fill, n, args(records), device=dev)
        return records.numpy()

    def checkpoint_arrays(self) -> dict:
        """Device arrays that determine the next steps (for snapshots) or take memory."""
        if not self._sum_each_step:
            self._sum_copies()  # (the last step's reactions, as a snapshot records them)
        return self._arrays()

    def _arrays(self) -> dict:
        """The arrays of :meth:`checkpoint_arrays`, the reactions as last summed."""
        return {"wall_mask": self.mask, "wall_near_list": self.near_list, "wall_near_count": self.near_count,
                "wall_cand": self.cand, "wall_cand_off": self.cand_off, "wall_ncand": self.ncand, "wall_hist": self.hist, "wall_poses": self.poses, "wall_prms": self.prms,
                "wall_built_poses": self.built_poses,
                "wall_kt": self.kt, "wall_kv": self.kv, "wall_kc": self.kc, "wall_motions": self.motions,
                "wall_vert_force": self.vert_force, "wall_couples": self.couples}

    # ---------------------------------------------------------------- output
    def _check(self, k: int) -> int:
        k = int(k)
        if not 0 <= k < self.n_walls:
            raise IndexError(f"wall index {k} out of range: the scene has {self.n_walls} mesh walls and beam sets")
        return k

    def _nverts(self, k: int) -> int:
        walls = [*self.meshes, *self.beams]
        w = walls[k]
        return w.vertices.shape[0] if k < self.n_meshes else w.points.shape[0]

    def vertex_forces(self, k: int) -> np.ndarray:
        """Per-vertex reaction forces on wall ``k`` during the last step, (n_vertices, 3) [force]."""
        k = self._check(k)
        if not self._sum_each_step:
            self._sum_copies()
        o = self._voff[k]
        return np.array(self.vert_force.numpy()[o:o + self._nverts(k)], dtype=np.float64)

    def vertex_positions(self, k: int) -> np.ndarray:
        """World positions of wall ``k``'s vertices at the time of the last step's forces [length]."""
        k = self._check(k)
        if k >= self.n_meshes:
            return self.beams[k - self.n_meshes].points.copy()
        w = self.meshes[k]
        if w.deformable:
            return np.array(self._wp_meshes[k].points.numpy(), dtype=np.float64)
        pose = self.poses.numpy()[k]
        q = np.asarray(pose["q"], dtype=np.float64)
        c = np.asarray(pose["center"], dtype=np.float64)
        return _rotate(q, w.vertices - c) + c + np.asarray(pose["shift"], dtype=np.float64)

    def load(self, k: int, point=None) -> WallLoad:
        """Total force and torque (about ``point``, default the origin) of the spheres on wall ``k``."""
        k = self._check(k)
        if not self._sum_each_step:
            self._sum_copies()
        fv = self.vertex_forces(k)
        pts = self.vertex_positions(k)
        o = np.zeros(3) if point is None else np.asarray(point, dtype=np.float64)
        force = fv.sum(axis=0)
        torque = np.cross(pts - o, fv).sum(axis=0) + np.asarray(self.couples.numpy()[k], dtype=np.float64)
        return WallLoad(force, torque, o)

    def set_vertices(self, k: int, points, velocities=None) -> None:
        """Move the vertices of deformable mesh wall ``k`` (world positions [length]) and set their
        velocities [length/time] (default zero); the BVH is refitted. Call between steps."""
        k = self._check(k)
        if k >= self.n_meshes or not self.meshes[k].deformable:
            raise ValueError(f"wall {k} was not added with deformable=True")
        m = self._wp_meshes[k]
        nv = self.meshes[k].vertices.shape[0]
        p = np.asarray(points, dtype=np.float64)
        if p.shape != (nv, 3) or not np.all(np.isfinite(p)):
            raise ValueError(f"set_wall_vertices: points must be finite with shape ({nv}, 3), got {p.shape}")
        m.points.assign(p.astype(np.float32))
        if velocities is None:
            m.velocities.zero_()
        else:
            v = np.asarray(velocities, dtype=np.float64)
            if v.shape != (nv, 3) or not np.all(np.isfinite(v)):
                raise ValueError(f"set_wall_vertices: velocities must be finite with shape ({nv}, 3)")
            m.velocities.assign(v.astype(np.float32))
        m.refit()

    def device_mesh(self, k: int) -> wp.Mesh:
        """The Warp mesh of deformable wall ``k``: its ``points`` [length] and ``velocities``
        [length/time] (float32 vec3, world axes) may be written on the device between steps,
        followed by ``refit()`` (graph-safe)."""
        k = self._check(k)
        if k >= self.n_meshes or not self.meshes[k].deformable:
            raise ValueError(f"wall {k} was not added with deformable=True")
        return self._wp_meshes[k]

    def device_reactions(self, k: int) -> tuple[wp.array, wp.array]:
        """Device views of wall ``k``'s reactions during the last step: the per-vertex forces
        (n_vertices, vec3 [force]) and the one-entry couple [force length] (world axes). From the first call
        on, the reactions are summed after every step (a captured step graph is captured again)."""
        k = self._check(k)
        if not self._sum_each_step:
            self._sum_each_step = True
            self.sim.invalidate_graph()
            self._sum_copies()
        o = self._voff[k]
        return self.vert_force[o:o + self._nverts(k)], self.couples[k:k + 1]

    def device_bytes(self) -> int:
        arrays = list(self._arrays().values()) + [self.rec_f, self.rec_t]
        if self.spread > 1:
            arrays += [self._vf_copies, self._cp_copies]
        if self.streamed:
            arrays += [self.s_idx, self.s_val, self.s_cnt]
        return int(sum(a.capacity for a in arrays))


def _integral_at_zero(motion) -> tuple[np.ndarray, float]:
    """Integrals from the first knot to t = 0 of the motion curves (so that D(0) = 0, theta(0) = 0)."""
    v, w = motion.velocity, motion.angular_velocity
    d0 = _from_first(v, 0.0) if isinstance(v, Curve) else np.zeros(3)  # a constant is one knot at t = 0
    th0 = float(_from_first(w, 0.0)[0]) if isinstance(w, Curve) else 0.0
    return np.asarray(d0, dtype=np.float64).reshape(3), th0


def _from_first(c: Curve, t: float) -> np.ndarray:
    """``int_{t_0}^t c`` per component, as the device evaluates it."""
    from ..curves import _integral

    return np.array([_integral(c.times, c.values[:, k], t) for k in range(c.dim)])


def _rotate(q: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Rotate rows of v by the unit quaternion q = (x, y, z, w)."""
    u, s = q[:3], q[3]
    t = 2.0 * np.cross(u, v)
    return v + s * t + np.cross(u, t)

