"""The specialised step kernels: contact forces and integration.

Two schedules of the same physics (``StepConfig.half_list``):

- gather (default on CUDA): one thread per sphere reads the state of step n
  (``src``), sums the forces and torques of its full neighbour row (every contact
  is in both spheres' rows; the planes near it are entries of the row too), and writes its own state of step
  n + 1 (``dst``): buffers ping-pong, one launch is a whole step, no atomics
  (deterministic).
- half list (default on the CPU, where Warp runs a kernel launch on one thread): each
  contact is in the row of its lower-index sphere only and is computed once; the
  pair kernel adds the force to both spheres' accumulators, then an integration
  kernel advances every sphere. Half the contact arithmetic, serial, deterministic. On the
  CPU (``StepConfig.cpu_loop``) one kernel launched with one task walks every sphere in index
  order, as a launch over N tasks would (the same sums, without Warp's copy of the kernel's
  argument block for every task), and advances each sphere right after its row: by then the
  lower rows have scattered onto it and no later row names it.
- split half list (``StepConfig.split``, the CPU on several threads,
  :mod:`wdem.simulation.threads`): the same half list in two passes that each write only
  their own spheres and entries, so index ranges of spheres run on concurrent threads. The
  pair pass stores each entry's reaction on ``j`` (force ``-f_ij`` and torque ``t_j``, one
  record per entry in its slot of a transposed layout: the slots of the entries naming a
  sphere are contiguous, in ascending owner order, built at each list build) and each row's
  own sum; the gather pass adds, per sphere, the accumulated wall and bond forces, the
  reactions in its slots and its own row sum, then integrates. That is the serial half
  list's order of additions term by term, so the results are bitwise those of one thread.

Integration is the explicit central-difference (leapfrog / symplectic Euler)
scheme LS-DYNA uses, with the velocity living at half steps:

    v_{n+1/2} = v_{n-1/2} + dt (F_n / m + g)         [length/time]
    x_{n+1}   = x_n + dt v_{n+1/2}                   [length]
    w_{n+1/2} = w_{n-1/2} + dt T_n / I               [1/time]

Spheres are isotropic (``I`` scalar) so no orientation is needed for the dynamics.
Fixed spheres (inverse mass 0) never move.

The kernel also flags a list rebuild when a sphere has moved more than half the
skin since the last build (safe mode) and records the smallest index of a sphere
whose state became non-finite.

A candidate entry out of contact gets a zero history (the spring is gone). On CUDA
(``StepConfig.live_marks``) the kernel writes it only while the entry's ``LIVE_MARK``
(:mod:`wdem.neighbors`) says the history may be non-zero: about a third of a settled bed's
entries are apart, and sparing their writes made the H100 step 10-13% faster. The CPU
writes every time (the write is cheaper there than the test); the results are the same bits.
"""


from dataclasses import dataclass
from functools import lru_cache

import warp as wp

from .coupling.plane import make_plane_functions
from .interactions.capillary import make_capillary_functions
from .interactions.law import LawKey, law_functions
from .interactions.mechanics import make_fold_functions, storage_type
from .neighbors import LIVE_MARK, SHARE_SATURATED, Status
from .particles import ParticleTypes, make_struct, particle_functions

__all__ = ["StepConfig", "make_step_kernels", "reaction_type"]


@lru_cache(maxsize=None)
def reaction_type(types: ParticleTypes):
    """The split half list's per-entry record: the reaction force on the row's neighbour ``j``
    (``f`` [force]) and, with rotation, its torque (``t`` [force length]); one record per entry
    keeps the pair pass's scattered write and the gather's read to one place."""
    fields = {"f": types.V}
    if types.rotational:
        fields["t"] = types.V
    tag = f"{'f32' if types.F is wp.float32 else 'f64'}_{'rot' if types.rotational else 'pt'}"
    return make_struct(f"Reaction_{tag}", fields)


@dataclass(frozen=True)
class StepConfig:
    """What a step kernel is specialised on (each combination compiles once)."""

    types: ParticleTypes
    law: LawKey  # the contact law and its compiled options (wdem.interactions.law)
    n_planes: int
    external_force: bool
    speed_cap: bool = False  # cap speeds at v_cap (overlap relaxation only)
    half_list: bool = False  # half neighbour list with scatter (CPU) instead of the gather
    # force providers (walls, bonds, user features) add into f_acc / t_acc before the step. The half
    # list's integration takes and clears them; the gather schedule only reads them, and the pipeline
    # clears both with a memset before the providers run: clearing them in the CUDA step kernel (two
    # 12 B stores per sphere) made it 1.6x slower on an H100 (benchmarks/RESULTS.md)
    extra_forces: bool = False
    parts: int = 0  # > 0: per-pair parameters from a parts x parts table (Props.part), else one set
    max_registers: int = 0  # CUDA: registers per thread of the step kernel (0: the compiler's choice)
    fast_math: bool = False  # CUDA: compile the step kernel with fast math (approximate division and roots)
    split: bool = False  # half list in two range-parallel passes (CPU threads), see the module docstring
    cpu_loop: bool = False  # half list on the CPU: one task walks every sphere, advancing each after its row
    live_marks: bool = False  # clear an apart entry's history only under LIVE_MARK (CUDA: +10-13% on an H100)
    fold_history: bool = False  # the rows store the spring and rate memory folded (mechanics.storage_type)
    margins: bool = False  # fast lists (wdem.neighbors): a sphere's rebuild threshold has its own extra margin
    row_stride: int = 1  # sliced rows (wdem.neighbors): entry e of sphere i's row at off[i] + e * row_stride


@lru_cache(maxsize=None)
def make_step_kernels(cfg: StepConfig):
    """Return ``(pre_step, step, integrate)``: for the gather schedule ``step`` is the whole
    step and ``integrate`` is None; for the half list ``step`` computes the pair forces into
    accumulators and ``integrate`` advances the spheres; for the split half list ``step`` is
    the pair pass and ``integrate`` the gather pass, both over ``dim`` spheres from ``base``."""
    types = cfg.types
    F = types.F
    V = types.V
    State = types.State
    Props = types.Props
    rot = types.rotational
    cap = cfg.law.cap
    lf = law_functions(types, cfg.law)
    pf = make_plane_functions(types, cfg.law)
    capf = make_capillary_functions(F)
    history = rot or cap  # per-contact history is stored
    Params = lf.Params
    H = lf.H
    parts = cfg.parts
    pfn = particle_functions(types)
    n_planes = cfg.n_planes
    ext = cfg.external_force
    zero = F(0.0)
    one = F(1.0)
    half_f = F(0.5)
    # contact onset and release resolved inside the step (interactions/mechanics.py): a pair is
    # evaluated while it overlaps, as in the plain scheme (a late onset's first dashpot part is added
    # to its first step), or, unclamped, while its gap closes within half a step, d + |v_n| dt / 2 > 0
    resolved = dict(cfg.law.options).get("scheme") == "resolved"
    history = history or resolved
    # the rows store the history folded into one vector where it is the spring and the rate memory
    # alone (interactions/mechanics.py: storage_type); pair() and plane() unfold and fold it
    folded = cfg.fold_history
    HS = storage_type(types, cfg.law.epsd, cap, resolved, folded)
    fold_f = make_fold_functions(types) if folded else None

    @wp.kernel(module="unique", enable_backward=False)
    def pre_step(status: wp.array(dtype=wp.int32), n: int, bsort: int):
        # one thread: book-keeping between two steps (no other kernel runs meanwhile)
        if status[Status.HALT] != 0 or status[Status.NAN_INDEX] < n:
            # halted: no rebuild either (it would overwrite the last valid list)
            status[Status.HALT] = 1
            status[Status.REBUILD] = 0
            return
        s = status[Status.STEPS]
        if bsort > 0:
            if s % bsort == 0:
                status[Status.REBUILD] = 1
        status[Status.STEPS] = s + 1

    @wp.func
    def pair(s: State, p: Props, sj: State, pj: Props, dx: V, reach: F, hs: HS, n_share: F, prm: Params, dt: F):
        """Contact of sphere i (s, p) with j (dx = x_i - x_j, reach = r_i + r_j): force on i,
        torques on i and j, new history (as stored)."""
        f = V(zero, zero, zero)
        ti = V(zero, zero, zero)
        tj = V(zero, zero, zero)
        hn = H()
        n_new = V(zero, zero, zero)  # (folded: the normal the new history is stored with)
        h = H()
        if wp.static(not folded):
            h = hs
        dist_sq = wp.dot(dx, dx)
        geometric = dist_sq < reach * reach
        touching = geometric
        if wp.static(resolved and not cfg.law.clamp):
            # unclamped: the gap may close within half a step (the onset and the pulling release
            # are resolved inside it); with the clamp a pair is evaluated once it overlaps and a
            # late onset's first dashpot part is added to its first step (interactions/mechanics.py)
            if not geometric and dist_sq > zero:
                dist0 = wp.sqrt(dist_sq)
                touching = reach - dist0 + half_f * dt * wp.abs(wp.dot(s.v - sj.v, dx)) / dist0 > zero
        if touching:
            if wp.static(folded):
                # unfolded with the normal it was written with, the offset one step back (read only
                # for touching pairs, like the neighbour's velocity)
                h = fold_f.unfold_pair(hs, dx, s.v - sj.v, dt)
            dist = wp.sqrt(dist_sq)
            nrm = dx * (one / dist)
            d = reach - dist
            inv_m = p.inv_mass + pj.inv_mass
            m_eff = one / inv_m
            r_eff = p.radius * pj.radius / reach
            if wp.static(rot):
                v_rel = s.v - sj.v - wp.cross(p.radius * s.w + pj.radius * sj.w, nrm)
                inv_m_t = inv_m + p.radius * p.radius * p.inv_inertia + pj.radius * pj.radius * pj.inv_inertia
                fij, ft, troll, h_new = lf.pair(
                    nrm, d, v_rel, s.w - sj.w, m_eff, inv_m, inv_m_t, r_eff,
                    (p.inv_inertia + pj.inv_inertia) * n_share, p, pj, h, prm, dt,
                )
                f = fij
                lever = wp.cross(nrm, ft)
                ti = -p.radius * lever + troll
                tj = -pj.radius * lever - troll
                hn = h_new
                n_new = nrm
            else:
                if wp.static(resolved):
                    fn, h_new = lf.pair_central_h(nrm, d, s.v - sj.v, m_eff, inv_m, r_eff, p, pj, h, prm, dt)
                    f = fn * nrm
                    hn = h_new
                else:
                    f = lf.pair_central(nrm, d, s.v - sj.v, m_eff, inv_m, r_eff, p, pj, prm, dt) * nrm
        if wp.static(cap):
            # liquid bridge: forms on touch, attracts until the rupture gap (interactions/capillary.py)
            wet = h.wet
            if geometric:
                wet = 1
            if wet != 0:
                dist = wp.sqrt(dist_sq)
                fc, alive = capf.pair_force(p.radius, pj.radius, dist - reach, prm.gamma, prm.cos_ang, prm.vfac,
                                            prm.crit)
                if alive:
                    f = f - (fc / dist) * dx
                else:
                    wet = 0
            hn.wet = wet
        if wp.static(folded):
            return f, ti, tj, fold_f.fold(hn, n_new, dt)
        else:
            return f, ti, tj, hn

    @wp.func
    def plane(s: State, p: Props, pp: V, pn: V, hs: HS, n_share: F, prm: Params, dt: F):
        """Contact of sphere i (s, p) with the plane through pp with normal pn: force, torque, new
        history (as stored)."""
        f = V(zero, zero, zero)
        t = V(zero, zero, zero)
        hq = H()
        h = H()
        if wp.static(folded):
            h = fold_f.unfold(hs, pn, dt)  # (a plane's normal does not turn: read exactly)
        else:
            h = hs
        if wp.static(rot):
            f, t, hq = pf.frictional(s.x, s.v, s.w, p, p.inv_inertia * n_share, pp, pn, h, prm, dt)
        elif wp.static(resolved):
            f, hq = pf.central_h(s.x, s.v, p, pp, pn, h, prm, dt)
        else:
            f = pf.central(s.x, s.v, p, pp, pn, prm, dt)
        if wp.static(cap):
            # wet wall: r_bar = 2 r, the sphere's own bridge volume
            gap = wp.dot(s.x - pp, pn) - p.radius
            wet = h.wet
            if gap < zero:
                wet = 1
            if wet != 0:
                fc, alive = capf.wall_force(p.radius, gap, prm.gamma, prm.cos_ang, prm.vfac, prm.crit)
                if alive:
                    f -= fc * pn
                else:
                    wet = 0
            hq.wet = wet
        if wp.static(folded):
            return f, t, fold_f.fold(hq, pn, dt)
        else:
            return f, t, hq

    slack = F(1.0 - 1e-6)  # a fast sphere's threshold just inside its margin (rounding of the root)

    @wp.func
    def advance(
        i: int, s: State, p: Props, f: V, t: V, dst: wp.array(dtype=State), xref: wp.array(dtype=V),
        margin: wp.array(dtype=F), gravity: V, dt: F, half_skin_sq: F, status: wp.array(dtype=wp.int32), v_cap: F,
    ):
        """Leapfrog update of sphere i from its total force and torque; flags and checks."""
        v = s.v + dt * (f * p.inv_mass + gravity)
        if wp.static(cfg.speed_cap):
            speed = wp.length(v)
            if speed > v_cap:
                v = v * (v_cap / speed)
        x = s.x + dt * v
        out = State()
        out.x = x
        out.v = v
        finite = wp.isfinite(x) and wp.isfinite(v)
        if wp.static(rot):
            w = s.w + dt * (t * p.inv_inertia)
            if wp.static(cfg.speed_cap):
                spin = wp.length(w) * p.radius
                if spin > v_cap:
                    w = w * (v_cap / spin)
            out.w = w
            finite = finite and wp.isfinite(w)
        dst[i] = out
        moved = x - xref[i]
        moved_sq = wp.dot(moved, moved)
        if moved_sq > half_skin_sq:
            over = True
            if wp.static(cfg.margins):
                # fast lists: half the skin plus this sphere's extra margin (read only past the half skin)
                e = margin[i]
                if e > zero:
                    limit = (wp.sqrt(half_skin_sq) + e) * slack
                    over = moved_sq > limit * limit
            if over:
                status[Status.REBUILD] = 1
        if not finite:
            wp.atomic_min(status, Status.NAN_INDEX, i)

    half = cfg.half_list
    split = cfg.split and half
    loop = cfg.cpu_loop and half and not split
    Reaction = reaction_type(types)
    RB = Reaction if split else V  # the reaction buffer's type (the serial kernels pass f_acc, unused)

    @wp.func
    def take_accumulated(i: int, f_acc: wp.array(dtype=V), t_acc: wp.array(dtype=V)):
        """Sphere i's accumulated force and torque (pair scatter, walls, bonds), cleared for the next step."""
        f = f_acc[i]
        f_acc[i] = V(zero, zero, zero)
        t = V(zero, zero, zero)
        if wp.static(rot):
            t = t_acc[i]
            t_acc[i] = V(zero, zero, zero)
        return f, t

    @wp.func
    def read_accumulated(i: int, f_acc: wp.array(dtype=V), t_acc: wp.array(dtype=V)):
        """Sphere i's accumulated wall and bond force and torque (the gather schedule: the step
        clears the accumulators with a memset before the force providers add into them, see
        ``StepConfig.extra_forces``)."""
        f = f_acc[i]
        t = V(zero, zero, zero)
        if wp.static(rot):
            t = t_acc[i]
        return f, t

    @wp.func
    def plane_entry(
        k: int, q: int, s: State, p: Props, deg_i: int, plane_p: wp.array(dtype=V), plane_n: wp.array(dtype=V),
        hist: wp.array(dtype=HS), prm: Params, table: wp.array(dtype=Params), dt: F,
    ):
        """Row entry k of sphere i: plane q. Force and torque on i; the history is updated."""
        prm_q = prm
        if wp.static(parts > 0):
            prm_q = table[p.part * wp.static(parts + 1)]  # the sphere's own part against a wall
        fq, tq, hq = plane(s, p, plane_p[q], plane_n[q], hist[k], F(deg_i + wp.static(n_planes)), prm_q, dt)
        if wp.static(history):
            hist[k] = hq
        return fq, tq

    @wp.func
    def pair_entry(
        k: int, j: int, s: State, p: Props, dxj: V, reach_j: F, deg_i: int, src: wp.array(dtype=State),
        props: wp.array(dtype=Props), deg: wp.array(dtype=wp.int32), share: wp.array(dtype=wp.uint8),
        hist: wp.array(dtype=HS), prm: Params, table: wp.array(dtype=Params), dt: F, f_acc: wp.array(dtype=V),
        t_acc: wp.array(dtype=V), tpos: wp.array(dtype=wp.int32), rbuf: wp.array(dtype=RB),
    ):
        """Row entry k of sphere i: sphere j, dx = x_i - x_j, reach = r_i + r_j. Force and torque on i;
        the history is updated (half list: the reaction is scattered onto j)."""
        # the rolling-torque limiter is shared among the contacts of either sphere (its sphere
        # candidates and every plane; max(deg_i, deg_j, 1) is stored with the entry)
        sh = int(share[k] & wp.uint8(SHARE_SATURATED))
        if sh >= wp.static(SHARE_SATURATED):
            sh = wp.max(wp.max(deg_i, deg[j]), 1)
        n_share = F(sh + wp.static(n_planes))
        pj = props[j]
        prm_ij = prm
        if wp.static(parts > 0):
            prm_ij = table[p.part * wp.static(parts) + pj.part]  # per-pair parameters (Scene.set_pair_contact)
        fij, ti, tj, h = pair(s, p, src[j], pj, dxj, reach_j, hist[k], n_share, prm_ij, dt)
        if wp.static(history):
            hist[k] = h
            if wp.static(cfg.live_marks):
                raw = share[k]  # (read again: keeping the first read live costs registers)
                if (raw & wp.uint8(LIVE_MARK)) == wp.uint8(0):
                    share[k] = raw | wp.uint8(LIVE_MARK)  # (a contact begins: its history may now be non-zero)
        if wp.static(split):
            # split: the reaction, in its slot of the transposed layout
            r = Reaction()
            r.f = -fij
            if wp.static(rot):
                r.t = tj
            rbuf[tpos[k]] = r
        elif wp.static(half):
            wp.atomic_add(f_acc, j, -fij)
            if wp.static(rot):
                wp.atomic_add(t_acc, j, tj)
        return fij, ti

    @wp.func
    def row_sum(
        i: int, s: State, p: Props, src: wp.array(dtype=State), props: wp.array(dtype=Props),
        off: wp.array(dtype=wp.int32), cnt: wp.array(dtype=wp.int32), deg: wp.array(dtype=wp.int32),
        nbr: wp.array(dtype=wp.int32), share: wp.array(dtype=wp.uint8), hist: wp.array(dtype=HS),
        plane_p: wp.array(dtype=V), plane_n: wp.array(dtype=V), prm: Params, table: wp.array(dtype=Params), dt: F,
        f_acc: wp.array(dtype=V), t_acc: wp.array(dtype=V), tpos: wp.array(dtype=wp.int32), rbuf: wp.array(dtype=RB),
    ):
        """Force and torque on sphere i (state s, properties p) from the entries of its row, summed
        in row order; the history is updated (half list: reactions scattered onto the accumulators;
        split: stored in the transposed layout, slot tpos[k])."""
        f = V(zero, zero, zero)
        t = V(zero, zero, zero)
        start = off[i]
        deg_i = deg[i]
        n = src.shape[0]
        end = start + cnt[i] * wp.static(cfg.row_stride)
        for k in range(start, end, wp.static(cfg.row_stride)):
            j = nbr[k]
            if wp.static(n_planes > 0) and j >= n:
                # plane j - N (its entries come last in the row; only free spheres have them)
                fq, tq = plane_entry(k, j - n, s, p, deg_i, plane_p, plane_n, hist, prm, table, dt)
                f += fq
                t += tq
            else:
                # a candidate that does not touch (about a third of a settled bed's entries) reads
                # only the neighbour's position and radius, not its state, properties or history
                dxj = s.x - src[j].x
                reach_j = p.radius + props[j].radius
                d2 = wp.dot(dxj, dxj)
                near = d2 < reach_j * reach_j
                if wp.static(resolved and not cfg.law.clamp):
                    if not near:
                        # the gap may close within half a step (unclamped: resolved inside it)
                        reach_t = reach_j + half_f * dt * wp.length(s.v - src[j].v)
                        near = d2 < reach_t * reach_t
                if wp.static(cap) or near:
                    fij, ti = pair_entry(k, j, s, p, dxj, reach_j, deg_i, src, props, deg, share, hist, prm, table, dt,
                                         f_acc, t_acc, tpos, rbuf)
                    f += fij
                    t += ti
                else:
                    if wp.static(history and cfg.live_marks):
                        # apart: the spring is gone; cleared only when it may be non-zero (LIVE_MARK),
                        # which spares the write of a third of a settled bed's entries every step
                        # (CUDA; on the CPU the plain write is cheaper than the test)
                        raw = share[k]
                        if (raw & wp.uint8(LIVE_MARK)) != wp.uint8(0):
                            hist[k] = HS()
                            share[k] = raw & wp.uint8(SHARE_SATURATED)
                    elif wp.static(history):
                        hist[k] = HS()  # apart: the spring is gone
                    if wp.static(split):
                        # no reaction: -0, the identity of floating-point addition (bitwise the serial sum)
                        r = Reaction()
                        r.f = wp.neg(V(zero, zero, zero))
                        if wp.static(rot):
                            r.t = wp.neg(V(zero, zero, zero))
                        rbuf[tpos[k]] = r
        return f, t

    @wp.func
    def finish(
        i: int, s: State, p: Props, f: V, t: V, f_ext: wp.array(dtype=V), dst: wp.array(dtype=State),
        xref: wp.array(dtype=V), margin: wp.array(dtype=F), gravity: V, dt: F, half_skin_sq: F,
        status: wp.array(dtype=wp.int32), v_cap: F,
    ):
        """Sphere i's new state from its total contact, wall and bond force f and torque t: the
        external force added and the leapfrog update, or unchanged if it does not move."""
        if pfn.moves(p):
            if wp.static(ext):
                f += f_ext[i]
            advance(i, s, p, f, t, dst, xref, margin, gravity, dt, half_skin_sq, status, v_cap)
        else:  # fixed, frozen or a free pool slot
            dst[i] = s

    @wp.func
    def integrate_sphere(
        i: int, src: wp.array(dtype=State), dst: wp.array(dtype=State), props: wp.array(dtype=Props),
        f_acc: wp.array(dtype=V), t_acc: wp.array(dtype=V), f_ext: wp.array(dtype=V), xref: wp.array(dtype=V),
        margin: wp.array(dtype=F), gravity: V, dt: F, half_skin_sq: F, status: wp.array(dtype=wp.int32), v_cap: F,
    ):
        """The half list's integration of sphere i from its accumulated force and torque."""
        f, t = take_accumulated(i, f_acc, t_acc)
        finish(i, src[i], props[i], f, t, f_ext, dst, xref, margin, gravity, dt, half_skin_sq, status, v_cap)

    @wp.kernel(module="unique", enable_backward=False, cuda_max_registers=cfg.max_registers or None,
               module_options={"fast_math": True} if cfg.fast_math else None)
    def step(
        src: wp.array(dtype=State),
        dst: wp.array(dtype=State),
        props: wp.array(dtype=Props),
        off: wp.array(dtype=wp.int32),
        cnt: wp.array(dtype=wp.int32),
        deg: wp.array(dtype=wp.int32),
        nbr: wp.array(dtype=wp.int32),
        share: wp.array(dtype=wp.uint8),
        hist: wp.array(dtype=HS),
        plane_p: wp.array(dtype=V),
        plane_n: wp.array(dtype=V),
        f_ext: wp.array(dtype=V),
        xref: wp.array(dtype=V),
        margin: wp.array(dtype=F),
        prm: Params,
        table: wp.array(dtype=Params),
        gravity: V,
        dt: F,
        half_skin_sq: F,
        status: wp.array(dtype=wp.int32),
        v_cap: F,
        f_acc: wp.array(dtype=V),
        t_acc: wp.array(dtype=V),
    ):
        # gather: the whole step for sphere i; half list: pair forces into f_acc, t_acc (zero on
        # entry), integration in the next kernel
        if wp.static(loop):
            # the CPU's half list (launched with dim 1): one task walks every sphere in index order,
            # as the tasks of a launch over N would (the same sums); Warp copies a CPU kernel's
            # argument block for every task, about a tenth of a settled-bed sphere's row
            if status[Status.HALT] != 0:
                return
            for i in range(src.shape[0]):
                f, t = row_sum(i, src[i], props[i], src, props, off, cnt, deg, nbr, share, hist, plane_p, plane_n,
                               prm, table, dt, f_acc, t_acc, nbr, f_acc)  # (tpos, rbuf: unused)
                wp.atomic_add(f_acc, i, f)
                if wp.static(rot):
                    wp.atomic_add(t_acc, i, t)
                # sphere i's sum is complete: the rows before it have scattered onto it, the rows after
                # it never name it (a pair is in its lower index's row). So it advances now, with the
                # additions of a separate integration pass (the same bits), its data still in cache
                integrate_sphere(i, src, dst, props, f_acc, t_acc, f_ext, xref, margin, gravity, dt, half_skin_sq,
                                 status, v_cap)
            return
        i = wp.tid()
        if status[Status.HALT] != 0:
            return
        s = src[i]
        p = props[i]
        free = pfn.moves(p)  # not fixed, not a free pool slot, not frozen
        if wp.static(not half):
            if not free:
                dst[i] = s  # (its accumulated force, if any, is cleared before the next step's providers)
                return
        f, t = row_sum(i, s, p, src, props, off, cnt, deg, nbr, share, hist, plane_p, plane_n, prm, table, dt,
                       f_acc, t_acc, nbr, f_acc)  # (tpos, rbuf: unused without the split)
        if wp.static(half):
            wp.atomic_add(f_acc, i, f)
            if wp.static(rot):
                wp.atomic_add(t_acc, i, t)
        else:
            if wp.static(ext):
                f += f_ext[i]
            if wp.static(cfg.extra_forces):
                # walls, bonds: computed by their own kernels before this one
                fa, ta = read_accumulated(i, f_acc, t_acc)
                f += fa
                t += ta
            advance(i, s, p, f, t, dst, xref, margin, gravity, dt, half_skin_sq, status, v_cap)

    if not half:
        return pre_step, step, None

    if split:

        @wp.kernel(module="unique", enable_backward=False)
        def pair_pass(
            src: wp.array(dtype=State),
            props: wp.array(dtype=Props),
            off: wp.array(dtype=wp.int32),
            cnt: wp.array(dtype=wp.int32),
            deg: wp.array(dtype=wp.int32),
            nbr: wp.array(dtype=wp.int32),
            share: wp.array(dtype=wp.uint8),
            hist: wp.array(dtype=HS),
            plane_p: wp.array(dtype=V),
            plane_n: wp.array(dtype=V),
            prm: Params,
            table: wp.array(dtype=Params),
            dt: F,
            status: wp.array(dtype=wp.int32),
            tpos: wp.array(dtype=wp.int32),
            rbuf: wp.array(dtype=RB),
            f_own: wp.array(dtype=V),
            t_own: wp.array(dtype=V),
            bounds: wp.array(dtype=wp.int32),
            part: int,
        ):
            # split half list, first pass (one task, dim 1): the rows of spheres bounds[part] ..
            # bounds[part + 1] (read at launch: the host moves them to balance the threads' work),
            # each entry's reaction on j into its slot of rbuf and each row's own sum into f_own,
            # t_own (no scatter). One task walks the range: Warp copies a CPU kernel's argument
            # block for every task, which costs about a tenth of a sphere's row here
            if status[Status.HALT] != 0:
                return
            for i in range(bounds[part], bounds[part + 1]):
                f, t = row_sum(i, src[i], props[i], src, props, off, cnt, deg, nbr, share, hist, plane_p, plane_n,
                               prm, table, dt, f_own, f_own, tpos, rbuf)  # (f_acc, t_acc: unused)
                f_own[i] = f
                if wp.static(rot):
                    t_own[i] = t

        @wp.kernel(module="unique", enable_backward=False)
        def gather_pass(
            src: wp.array(dtype=State),
            dst: wp.array(dtype=State),
            props: wp.array(dtype=Props),
            f_acc: wp.array(dtype=V),
            t_acc: wp.array(dtype=V),
            toff: wp.array(dtype=wp.int32),
            tcnt: wp.array(dtype=wp.int32),
            rbuf: wp.array(dtype=RB),
            f_own: wp.array(dtype=V),
            t_own: wp.array(dtype=V),
            f_ext: wp.array(dtype=V),
            xref: wp.array(dtype=V),
            margin: wp.array(dtype=F),
            gravity: V,
            dt: F,
            half_skin_sq: F,
            status: wp.array(dtype=wp.int32),
            v_cap: F,
            base: int,
            count: int,
        ):
            # split half list, second pass (one task over base .. base + count): sphere i's total in
            # the serial half list's order (walls and bonds, then the reactions from lower-index rows
            # in ascending order, then its own row), then the leapfrog update
            if status[Status.HALT] != 0:
                return
            for i in range(base, base + count):
                s = src[i]
                p = props[i]
                f = V(zero, zero, zero)
                t = V(zero, zero, zero)
                if wp.static(cfg.extra_forces):
                    f, t = take_accumulated(i, f_acc, t_acc)  # walls, bonds (+0 otherwise: the same sums)
                e = toff[i]
                end = e + tcnt[i]
                while e < end:
                    r = rbuf[e]
                    f += r.f
                    if wp.static(rot):
                        t += r.t
                    e += 1
                f += f_own[i]
                if wp.static(rot):
                    t += t_own[i]
                finish(i, s, p, f, t, f_ext, dst, xref, margin, gravity, dt, half_skin_sq, status, v_cap)

        return pre_step, pair_pass, gather_pass

    @wp.kernel(module="unique", enable_backward=False)
    def integrate(
        src: wp.array(dtype=State),
        dst: wp.array(dtype=State),
        props: wp.array(dtype=Props),
        f_acc: wp.array(dtype=V),
        t_acc: wp.array(dtype=V),
        f_ext: wp.array(dtype=V),
        xref: wp.array(dtype=V),
        margin: wp.array(dtype=F),
        gravity: V,
        dt: F,
        half_skin_sq: F,
        status: wp.array(dtype=wp.int32),
        v_cap: F,
    ):
        if status[Status.HALT] != 0:
            return
        integrate_sphere(wp.tid(), src, dst, props, f_acc, t_acc, f_ext, xref, margin, gravity, dt, half_skin_sq,
                         status, v_cap)

    if loop:
        return pre_step, step, None  # (the loop integrates each sphere after its row)
    return pre_step, step, integrate
