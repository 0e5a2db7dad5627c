r"""The contact network of a simulation: every touching pair and wall contact with its force.

:meth:`wdem.Simulation.contacts` returns a :class:`ContactNetwork`, the per-contact output that
LIGGGHTS gives with ``compute pair/gran/local`` and ``compute wall/gran/local`` and DEM-Engine
with its contact-pair output: the force chains of a packing, the input of the contact part of
the coarse-grained stress (:mod:`wdem.analysis.coarse`) and of the macroscopic measures
(:mod:`wdem.analysis.measures`).

**Which forces.** A separate gather kernel re-evaluates, on the device, the same contact-law
functions as the step kernel (:mod:`wdem.step`, :mod:`wdem.coupling.plane`,
:mod:`wdem.interactions.capillary`) on the *current* state and the current contact history,
without writing the history. The central-difference scheme keeps the velocity at the half
step: the current state holds ``x_n`` and ``v_{n-1/2}``, from which the next step computes
its forces, so the network holds exactly the contact forces that the next call of
``sim.step()`` applies (the tests check that ``m (v_{n+1/2} - v_{n-1/2}) / dt - m g`` of every
sphere is the sum of its contact forces). Recording the forces inside the step kernel instead
would cost every step a write per contact (about half the step's memory traffic again) for an
output read every few thousand steps; the re-evaluation costs about two force passes when it is
asked for (measured in ``benchmarks/analysis_bench.py``).

**Layout.** The kernel runs in two passes over the pair rows: one thread per sphere counts its
contacts, an exclusive scan gives each sphere its place, and the second pass writes the records
compacted, in sphere order (each row's order is fixed at its build, so the order repeats bitwise). A pair appears once,
evaluated from the row of its lower index (a free sphere's row when the other is fixed). The
host reads the count and copies the compacted records once.

**What is a contact.** A pair or a sphere and a plane whose overlap is positive
(``d = r_i + r_j - |x_i - x_j| > 0``, plane: ``d = r_i - (x_i - p) . n > 0``), and, with
capillary bridges (CAP = 1), a wet pair whose bridge has not ruptured (``d`` then negative: the
gap is ``-d``). With the resolved contact scheme (the laws' default, :mod:`wdem.interactions.mechanics`)
also a plane or wall contact, and a pair of an unclamped law, whose gap closes within half a step
(``d + |v_n| dt / 2 > 0``, ``d`` then negative): the step applies its force. Intact bonds (:mod:`wdem.bonds`) are appended with ``bonded`` set; their forces
are the bond system's record of the last step (:meth:`wdem.bonds.system.BondSystem.bond_forces`),
not a re-evaluation. A sphere and a mesh wall or beam set (:mod:`wdem.coupling.mesh`) whose
overlap is positive (``d = r_i - |x_i - c|`` with ``c`` the closest point of the triangle, ``d =
r_i + r_b - |x_i - c|`` with ``c`` on a beam's axis), or a wet mesh contact, after the wall
kernel's one-contact-per-smooth-patch selection: the wall kernel itself
(:func:`wdem.coupling.mesh.make_wall_kernels`) runs in two gather modes that count and write the
records instead of adding forces, on the current state, wall poses (those of the next step's
time for moving walls) and wall history, writing none of them. Their forces are therefore those
the next step applies, and their sum over wall ``k`` is that step's
:meth:`wdem.Simulation.wall_load` force up to float rounding (the wall's load is summed from
per-vertex float atomics). Walls driven by a Python callable are evaluated at the pose of the last
step (the host sets the next pose only when it steps).

**Conventions** (per contact, on sphere ``i``):

- ``j >= 0``: the other sphere; ``j < 0``: a wall, numbered ``b = -1 - j`` over the planes
  first, then the mesh walls and beam sets: plane ``q`` (order of :meth:`wdem.Scene.add_plane`)
  has ``j = -1 - q`` (:func:`plane_code`, :func:`plane_index`); mesh wall or beam set ``k`` (the
  index of :meth:`wdem.Simulation.wall_load`: meshes in the order of :meth:`wdem.Scene.add_mesh`,
  then beam sets) has ``j = -1 - P - k`` with P the scene's planes
  (:func:`wall_code`, :func:`wall_index`, :meth:`ContactNetwork.wall`);
- ``normal`` [-]: the unit normal from ``j`` to ``i`` (for a plane, its normal);
- ``point`` [length]: the middle of the overlap on the line of centres,
  ``x_i - (r_i - d / 2) n``; for a plane, the foot of the sphere's centre on the plane; for a
  mesh wall, the closest point of the triangle (where the wall kernel splits the reaction over the
  vertices); for a beam, the point of the capsule's surface on the line from the axis to the centre;
- ``branch`` [length]: ``x_i - x_j`` for a pair, ``x_i - point`` for a wall (the branch vectors
  of the contact stress, Weinhart et al. 2012);
- ``force_n``, ``force_t`` [force]: the normal and tangential parts of the force on ``i``
  (``j`` receives the opposite); the normal part includes the dashpot and any capillary
  attraction (negative along ``n``);
- ``sliding``: the tangential force is at the Coulomb cap ``FRIC |F_n|`` (within ``1e-5``
  relative; always False in central-force scenes and for zero cap).
"""

from dataclasses import dataclass
from functools import lru_cache

import numpy as np
import warp as wp

from ..coupling.plane import make_plane_functions
from ..interactions.capillary import make_capillary_functions
from ..interactions.law import law_functions
from ..interactions.mechanics import make_fold_functions, storage_type
from ..neighbors import SHARE_SATURATED
from ..particles import make_struct, particle_functions

__all__ = ["ContactNetwork", "contact_cell_data", "contact_segments", "gather_contacts", "plane_code", "plane_index",
           "wall_code", "wall_index"]

SLIDING = 1
WET = 2
BONDED = 4


def plane_code(q) -> int:
    """The ``j`` code of plane ``q`` in a :class:`ContactNetwork` (``-1 - q``)."""
    return -1 - q


def plane_index(j):
    """The plane index of a wall code ``j < 0`` (``-1 - j``); works on arrays."""
    return -1 - j


def wall_code(k, n_planes: int) -> int:
    """The ``j`` code [-] of mesh wall or beam set ``k`` in a scene of ``n_planes`` planes (``-1 - n_planes - k``)."""
    return -1 - int(n_planes) - int(k)


def wall_index(j, n_planes: int):
    """The mesh-wall index ``k`` [-] of a wall code ``j`` (``-1 - n_planes - j``; planes give negative
    values); works on arrays."""
    return -1 - int(n_planes) - j


@dataclass
class ContactNetwork:
    """The contacts of one state of a simulation (numpy arrays of M rows, float64 values).

    See :mod:`wdem.analysis.contacts` for the conventions.

    Attributes:
        time: simulated time of the state [time].
        i: (M,) int64 id of sphere i (the row of :meth:`wdem.Simulation.positions` in scenes
            without sources, the id of :meth:`wdem.Simulation.ids` otherwise).
        j: (M,) int64 id of the other sphere, ``-1 - q`` for plane ``q``, ``-1 - n_planes - k``
            for mesh wall or beam set ``k``.
        point: (M, 3) contact point [length].
        normal: (M, 3) unit normal from j to i [-].
        overlap: (M,) overlap ``d`` [length] (negative: the gap of a capillary bridge, a bond, or a
            contact that closes within half a step).
        force_n: (M, 3) normal force on i [force].
        force_t: (M, 3) tangential force on i [force].
        branch: (M, 3) branch vector ``x_i - x_j`` (walls: ``x_i - point``) [length].
        sliding: (M,) bool, the tangential force is at the Coulomb cap.
        wet: (M,) bool, a liquid bridge acts (CAP = 1).
        bonded: (M,) bool, the row is an intact bond (its force is the bond force).
        n_planes: the scene's planes (wall codes below ``-n_planes`` are mesh walls and beams).
    """

    time: float
    i: np.ndarray
    j: np.ndarray
    point: np.ndarray
    normal: np.ndarray
    overlap: np.ndarray
    force_n: np.ndarray
    force_t: np.ndarray
    branch: np.ndarray
    sliding: np.ndarray
    wet: np.ndarray
    bonded: np.ndarray
    n_planes: int = 0

    def __len__(self) -> int:
        return int(self.i.shape[0])

    @property
    def force(self) -> np.ndarray:
        """(M, 3) total force on i [force] (``force_n + force_t``)."""
        return self.force_n + self.force_t

    @property
    def fn(self) -> np.ndarray:
        """(M,) signed normal force ``force_n . normal`` [force], > 0 when repulsive."""
        return np.einsum("ij,ij->i", self.force_n, self.normal)

    @property
    def ft(self) -> np.ndarray:
        """(M,) magnitude of the tangential force [force]."""
        return np.linalg.norm(self.force_t, axis=1)

    @property
    def is_wall(self) -> np.ndarray:
        """(M,) bool, the contact is with a wall (``j < 0``)."""
        return self.j < 0

    def select(self, mask) -> "ContactNetwork":
        """The contacts where ``mask`` (bool (M,) or indices) holds."""
        return ContactNetwork(self.time, *(getattr(self, f)[mask] for f in _ARRAYS), n_planes=self.n_planes)

    def plane(self, q: int) -> "ContactNetwork":
        """The contacts with plane ``q``."""
        return self.select(self.j == plane_code(int(q)))

    def wall(self, k: int) -> "ContactNetwork":
        """The contacts with mesh wall or beam set ``k`` (the index of :meth:`wdem.Simulation.wall_load`)."""
        return self.select(self.j == wall_code(int(k), self.n_planes))

    def pairs(self) -> "ContactNetwork":
        """The sphere-sphere contacts (bonds included)."""
        return self.select(self.j >= 0)

    def sphere_forces(self, n: int) -> np.ndarray:
        """(n, 3) sum of the network's forces on every sphere id ``< n`` [force] (reactions on j included)."""
        out = np.zeros((int(n), 3))
        f = self.force
        np.add.at(out, self.i, f)
        pair = self.j >= 0
        np.add.at(out, self.j[pair], -f[pair])
        return out

    def virial(self) -> np.ndarray:
        """(3, 3) ``sum over contacts of f (x) b`` [force length]: force on i times its branch vector
        (the volume integral of the contact stress is minus this, :mod:`wdem.analysis.coarse`)."""
        return np.einsum("ka,kb->ab", self.force, self.branch)


_ARRAYS = ("i", "j", "point", "normal", "overlap", "force_n", "force_t", "branch", "sliding", "wet", "bonded")


@lru_cache(maxsize=None)
def record_type(types):
    """The device record of one contact (specialised on the precision, named per particle types)."""
    F, V = types.F, types.V
    return make_struct(f"ContactRecord_{types.tag}", {
        "i": wp.int32, "j": wp.int32, "point": V, "normal": V, "overlap": F, "fn": V, "ft": V, "branch": V,
        "flags": wp.int32,
    }, __name__)


@lru_cache(maxsize=None)
def make_contact_kernels(types, law, parts: int, n_planes: int, half: bool, folded: bool = False):
    """``(count, fill)`` kernels of one specialisation (the step kernel's: :class:`wdem.step.StepConfig`)."""
    F, V = types.F, types.V
    State, Props = types.State, types.Props
    rot = types.rotational
    cap = law.cap
    lf = law_functions(types, law)
    pf = make_plane_functions(types, law)
    capf = make_capillary_functions(F)
    Params, H = lf.Params, lf.H
    # the resolved contact scheme (wdem.interactions.mechanics): a contact acts while its gap closes
    # within half a step, and a central-force contact reads its history too
    resolved = dict(law.options).get("scheme") == "resolved"
    # the rows' stored form of the history (folded into one vector where it is the spring and the
    # rate memory alone: wdem.interactions.mechanics.storage_type), read as the step kernel reads it
    HS = storage_type(types, law.epsd, cap, resolved, folded)
    fold_f = make_fold_functions(types) if folded else None
    pfn = particle_functions(types)
    Rec = record_type(types)
    zero = F(0.0)
    one = F(1.0)
    half_f = F(0.5)
    tol = F(1.0 - 1e-5)

    @wp.func
    def pair_record(i: int, j: int, s: State, p: Props, sj: State, pj: Props, h: H, n_share: F, prm: Params,
                    dt: F):
        # the step kernel's pair() (wdem.step) without the history write; returns (emit, record)
        rec = Rec()
        dx = s.x - sj.x
        reach = p.radius + pj.radius
        dist_sq = wp.dot(dx, dx)
        geometric = dist_sq < reach * reach
        dist = wp.sqrt(dist_sq)
        touching = geometric
        if wp.static(resolved and not law.clamp):
            if not geometric and dist > zero:
                touching = reach - dist + half_f * dt * wp.abs(wp.dot(s.v - sj.v, dx)) / dist > zero
        nrm = dx * (one / dist)
        d = reach - dist
        f = V(zero, zero, zero)
        ft = V(zero, zero, zero)
        flags = int(0)
        fric = prm.fric
        if touching:
            inv_m = p.inv_mass + pj.inv_mass
            m_eff = one / inv_m
            r_eff = p.radius * pj.radius / reach
            if wp.static(rot):
                v_rel = s.v - sj.v - wp.cross(p.radius * s.w + pj.radius * sj.w, nrm)
                inv_m_t = inv_m + p.radius * p.radius * p.inv_inertia + pj.radius * pj.radius * pj.inv_inertia
                fij, ftt, troll, h_new = lf.pair(nrm, d, v_rel, s.w - sj.w, m_eff, inv_m, inv_m_t, r_eff,
                                                 (p.inv_inertia + pj.inv_inertia) * n_share, p, pj, h, prm, dt)
                f = fij
                ft = ftt
            else:
                if wp.static(resolved):
                    fnc, hc = lf.pair_central_h(nrm, d, s.v - sj.v, m_eff, inv_m, r_eff, p, pj, h, prm, dt)
                    f = fnc * nrm
                else:
                    f = lf.pair_central(nrm, d, s.v - sj.v, m_eff, inv_m, r_eff, p, pj, prm, dt) * nrm
        emit = touching
        if wp.static(cap):
            wet = h.wet
            if geometric:
                wet = 1
            if wet != 0:
                fc, alive = capf.pair_force(p.radius, pj.radius, dist - reach, prm.gamma, prm.cos_ang, prm.vfac,
                                            prm.crit)
                if alive:
                    f = f - (fc / dist) * dx
                    flags = flags | wp.static(WET)
                    emit = True
        if emit:
            fn_vec = f - ft
            if wp.static(rot):
                cap_t = fric * wp.abs(wp.dot(fn_vec, nrm))
                if cap_t > zero and wp.length(ft) >= tol * cap_t:
                    flags = flags | wp.static(SLIDING)
            rec.i = i
            rec.j = j
            rec.normal = nrm
            rec.overlap = d
            rec.point = s.x - (p.radius - half_f * d) * nrm
            rec.fn = fn_vec
            rec.ft = ft
            rec.branch = dx
            rec.flags = flags
        return emit, rec

    @wp.func
    def plane_record(i: int, q: int, s: State, p: Props, pp: V, pn: V, h: H, n_share: F, prm: Params, dt: F):
        # the step kernel's plane() (wdem.step) without the history write
        rec = Rec()
        f = V(zero, zero, zero)
        ft = V(zero, zero, zero)
        dist = wp.dot(s.x - pp, pn)
        d = p.radius - dist
        touching = d > zero
        if wp.static(resolved):
            touching = d + half_f * dt * wp.abs(wp.dot(s.v, pn)) > zero
        flags = int(0)
        if wp.static(rot):
            if touching:
                inv_m = p.inv_mass
                r = p.radius
                v_rel = s.v - wp.cross(r * s.w, pn)
                fw, ftt, troll, hq = lf.wall(pn, d, v_rel, s.w, one / inv_m, inv_m, inv_m + r * r * p.inv_inertia, r,
                                             p.inv_inertia * n_share, p, h, prm, dt)
                f = fw
                ft = ftt
        elif wp.static(resolved):
            f, hc = pf.central_h(s.x, s.v, p, pp, pn, h, prm, dt)
        else:
            f = pf.central(s.x, s.v, p, pp, pn, prm, dt)
        emit = touching
        if wp.static(cap):
            gap = dist - p.radius
            wet = h.wet
            if gap < zero:
                wet = 1
            if wet != 0:
                fc, alive = capf.wall_force(p.radius, gap, prm.gamma, prm.cos_ang, prm.vfac, prm.crit)
                if alive:
                    f -= fc * pn
                    flags = flags | wp.static(WET)
                    emit = True
        if emit:
            fn_vec = f - ft
            if wp.static(rot):
                cap_t = prm.fric * wp.abs(wp.dot(fn_vec, pn))
                if cap_t > zero and wp.length(ft) >= tol * cap_t:
                    flags = flags | wp.static(SLIDING)
            foot = s.x - dist * pn
            rec.i = i
            rec.j = -1 - q
            rec.normal = pn
            rec.overlap = d
            rec.point = foot
            rec.fn = fn_vec
            rec.ft = ft
            rec.branch = s.x - foot
            rec.flags = flags
        return emit, rec

    @wp.func
    def entry(i: int, k: int, j: int, n: int, s: State, p: Props, deg_i: int, src: wp.array(dtype=State),
              props: wp.array(dtype=Props), deg: wp.array(dtype=wp.int32), share: wp.array(dtype=wp.uint8),
              hist: wp.array(dtype=HS), plane_p: wp.array(dtype=V), plane_n: wp.array(dtype=V), prm: Params,
              table: wp.array(dtype=Params), dt: F):
        emit = False
        rec = Rec()
        h = H()
        if wp.static(folded):
            # unfolded with the normal it was stored with (the step kernel's pair() and plane())
            if j >= n:
                h = fold_f.unfold(hist[k], plane_n[j - n], dt)
            else:
                sj = src[j]
                h = fold_f.unfold_pair(hist[k], s.x - sj.x, s.v - sj.v, dt)
        elif wp.static(rot or cap or resolved):
            h = hist[k]
        if wp.static(n_planes > 0) and j >= n:
            q = j - n
            prm_q = prm
            if wp.static(parts > 0):
                prm_q = table[p.part * wp.static(parts + 1)]
            emit, rec = plane_record(i, q, s, p, plane_p[q], plane_n[q], h, F(deg_i + wp.static(n_planes)), prm_q,
                                     dt)
        else:
            pj = props[j]
            wanted = j > i
            if wp.static(not half):
                wanted = wanted or not pfn.moves(pj)  # a fixed sphere's row is empty: i reports the pair
            if wanted:
                sh = int(share[k] & wp.uint8(SHARE_SATURATED))  # (the top bit: LIVE_MARK)
                if sh >= wp.static(SHARE_SATURATED):
                    sh = wp.max(wp.max(deg_i, deg[j]), 1)
                prm_ij = prm
                if wp.static(parts > 0):
                    prm_ij = table[p.part * wp.static(parts) + pj.part]
                emit, rec = pair_record(i, j, s, p, src[j], pj, h, F(sh + wp.static(n_planes)), prm_ij, dt)
        return emit, rec

    @wp.kernel(module="unique", enable_backward=False)
    def count(src: wp.array(dtype=State), props: wp.array(dtype=Props), off: wp.array(dtype=wp.int32),
              cnt: wp.array(dtype=wp.int32), deg: wp.array(dtype=wp.int32), nbr: wp.array(dtype=wp.int32),
              share: wp.array(dtype=wp.uint8), hist: wp.array(dtype=HS), plane_p: wp.array(dtype=V),
              plane_n: wp.array(dtype=V), prm: Params, table: wp.array(dtype=Params), dt: F, stride: int,
              counts: wp.array(dtype=wp.int32)):
        i = wp.tid()
        s = src[i]
        p = props[i]
        n = src.shape[0]
        c = int(0)
        start = off[i]
        for k in range(start, start + cnt[i] * stride, stride):  # (stride: sliced rows, wdem.neighbors)
            emit, rec = entry(i, k, nbr[k], n, s, p, deg[i], src, props, deg, share, hist, plane_p, plane_n, prm,
                              table, dt)
            if emit:
                c += 1
        counts[i] = c

    @wp.kernel(module="unique", enable_backward=False)
    def total(counts: wp.array(dtype=wp.int32), first: wp.array(dtype=wp.int32), out: wp.array(dtype=wp.int32)):
        n = counts.shape[0]
        out[0] = first[n - 1] + counts[n - 1]

    @wp.kernel(module="unique", enable_backward=False)
    def fill(src: wp.array(dtype=State), props: wp.array(dtype=Props), off: wp.array(dtype=wp.int32),
             cnt: wp.array(dtype=wp.int32), deg: wp.array(dtype=wp.int32), nbr: wp.array(dtype=wp.int32),
             share: wp.array(dtype=wp.uint8), hist: wp.array(dtype=HS), plane_p: wp.array(dtype=V),
             plane_n: wp.array(dtype=V), prm: Params, table: wp.array(dtype=Params), dt: F, stride: int,
             first: wp.array(dtype=wp.int32), records: wp.array(dtype=Rec)):
        i = wp.tid()
        s = src[i]
        p = props[i]
        n = src.shape[0]
        c = first[i]
        start = off[i]
        for k in range(start, start + cnt[i] * stride, stride):  # (stride: sliced rows, wdem.neighbors)
            emit, rec = entry(i, k, nbr[k], n, s, p, deg[i], src, props, deg, share, hist, plane_p, plane_n, prm,
                              table, dt)
            if emit:
                records[c] = rec
                c += 1

    return count, total, fill


class _Buffers:
    """Device scratch of one simulation's gathers (kept between calls, grown as needed)."""

    def __init__(self) -> None:
        self.counts = None
        self.first = None
        self.total = None
        self.records = None


_scratch: "dict[int, tuple]" = {}


def gather_contacts(sim, table, bonds: bool = True) -> ContactNetwork:
    """The contact network of ``sim``'s current state (:meth:`wdem.Simulation.contacts` calls this).

    Args:
        sim: a :class:`wdem.Simulation`.
        table: its per-pair parameter table (a device array of the law's parameter struct).
        bonds: append the intact bonds (``bonded`` rows) of a bonded scene.
    """
    types = sim.types
    count, total, fill = make_contact_kernels(types, sim.law_key, int(sim.n_parts), int(sim.n_planes),
                                              bool(sim.half_list), bool(getattr(sim, "history_folded", False)))
    Rec = record_type(types)
    n = sim.n
    dev = sim.device
    key = id(sim)
    entry = _scratch.get(key)
    if entry is None or entry[0]() is not sim:
        import weakref

        buf = _Buffers()
        _scratch[key] = (weakref.ref(sim, lambda _r, k=key: _scratch.pop(k, None)), buf)
    else:
        buf = entry[1]
    if buf.counts is None:
        buf.counts = wp.zeros(n, dtype=wp.int32, device=dev)
        buf.first = wp.zeros(n, dtype=wp.int32, device=dev)
        buf.total = wp.zeros(1, dtype=wp.int32, device=dev)
    src = sim.state
    ctx = sim.context
    hist = sim.hist
    args = [src, sim.props, sim.off, sim.cnt, sim.deg, sim.nbr, sim.share, hist, sim.plane_p, sim.plane_n,
            ctx.params, table, ctx.dt, sim.row_stride]
    wp.launch(count, n, args + [buf.counts], device=dev)
    wp.utils.array_scan(buf.counts, buf.first, inclusive=False)
    wp.launch(total, 1, [buf.counts, buf.first, buf.total], device=dev)
    m = int(buf.total.numpy()[0])
    if buf.records is None or buf.records.shape[0] < m:
        buf.records = wp.empty(max(64, int(m * 1.25)), dtype=Rec, device=dev)
    wp.launch(fill, n, args + [buf.first, buf.records], device=dev)
    rec = buf.records[:m].numpy() if m else np.zeros(0, dtype=Rec.numpy_dtype())
    if sim.walls is not None:
        rec = np.concatenate([rec, sim.walls.contact_records(wall_code(0, sim.n_planes))])
    ids = sim.slot_sphere_ids()  # pool scenes and re-sorted ones (wdem.simulation.reorder): the slots' sphere ids
    net = _from_records(sim.time, rec, ids, int(sim.n_planes))
    if bonds and sim.bonds is not None:
        net = _append_bonds(net, sim, ids)
    return net


def _from_records(time: float, rec: np.ndarray, ids, n_planes: int = 0) -> ContactNetwork:
    i = rec["i"].astype(np.int64)
    j = rec["j"].astype(np.int64)
    if ids is not None:
        i = ids[i]
        j = np.where(j >= 0, ids[np.maximum(j, 0)], j)
    flags = rec["flags"]

    def vec(name):
        return np.asarray(rec[name], dtype=np.float64).reshape(-1, 3)

    return ContactNetwork(
        time=float(time), i=i, j=j, point=vec("point"), normal=vec("normal"),
        overlap=np.asarray(rec["overlap"], dtype=np.float64), force_n=vec("fn"), force_t=vec("ft"),
        branch=vec("branch"), sliding=(flags & SLIDING) != 0, wet=(flags & WET) != 0, bonded=(flags & BONDED) != 0,
        n_planes=int(n_planes),
    )


def _append_bonds(net: ContactNetwork, sim, ids) -> ContactNetwork:
    """The intact bonds as ``bonded`` rows (force: the bond system's record of the last step)."""
    bs = sim.bonds
    pairs = bs.bond_pairs()
    if len(pairs) == 0:
        return net
    alive = ~bs.broken_mask()
    pairs = pairs[alive]
    f = bs.bond_forces().force[alive]
    state = sim.state.numpy()
    x = np.asarray(state["x"], dtype=np.float64)
    r = np.asarray(sim.props.numpy()["radius"], dtype=np.float64)
    a, b = pairs[:, 0], pairs[:, 1]
    dx = x[a] - x[b]
    dist = np.linalg.norm(dx, axis=1)
    nrm = dx / np.where(dist > 0, dist, 1.0)[:, None]
    d = r[a] + r[b] - dist
    fn = np.einsum("ij,ij->i", f, nrm)[:, None] * nrm
    point = x[a] - (r[a] - 0.5 * d)[:, None] * nrm
    ia, ib = (a, b) if ids is None else (ids[a], ids[b])
    k = len(a)
    extra = ContactNetwork(net.time, ia.astype(np.int64), ib.astype(np.int64), point, nrm, d, fn, f - fn, dx,
                           np.zeros(k, bool), np.zeros(k, bool), np.ones(k, bool))
    return ContactNetwork(net.time, *(np.concatenate([getattr(net, f_), getattr(extra, f_)]) for f_ in _ARRAYS),
                          n_planes=net.n_planes)


def contact_segments(net: ContactNetwork, sim) -> np.ndarray:
    """(M, 2, 3) end points of every contact's branch [length]: the centre of sphere i, and the
    centre of sphere j or, for a wall, the contact point (the force chains' line segments)."""
    x = np.asarray(sim.positions(), dtype=np.float64)
    if sim.pooled:
        ids = sim.ids()
        rows = np.full(int(ids.max(initial=-1)) + 1, -1, dtype=np.int64)
        rows[ids] = np.arange(len(ids))
    else:
        rows = None
    ri = net.i if rows is None else rows[net.i]
    start = x[ri] if len(net) else np.zeros((0, 3))
    end = start - net.branch
    return np.stack([start, end], axis=1)


def contact_cell_data(net: ContactNetwork) -> dict:
    """Per-contact arrays by name, for writers: ``force_n`` (signed normal force [force]),
    ``force_t`` (tangential magnitude [force]), ``force`` ((M, 3) [force]), ``overlap`` [length],
    ``sliding``, ``wet``, ``bonded`` (0/1), ``j`` (the other sphere, or a wall's code ``< 0``)."""
    return {"force_n": net.fn, "force_t": net.ft, "force": net.force, "overlap": net.overlap,
            "sliding": net.sliding.astype(np.int32), "wet": net.wet.astype(np.int32),
            "bonded": net.bonded.astype(np.int32), "i": net.i, "j": net.j}
