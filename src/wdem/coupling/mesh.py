r"""Sphere-to-structure contact: triangle meshes and beams (paper 2.3).

``*DEFINE_DE_TO_SURFACE_COUPLING`` / ``*DEFINE_DE_TO_BEAM_COUPLING`` /
``*CONTACT_AUTOMATIC_NODES_TO_SURFACE`` for sphere i of radius ``r`` against a wall.

**Contact search.** For each wall near the sphere (a per-sphere bit mask refreshed with
the particle lists; deformable walls are searched every step), the
candidate triangles are those whose bounding boxes meet the sphere's (a ``wp.Mesh`` BVH
query, so the cost scales with the spheres near walls, not particles x triangles). A rigid
wall's candidates within ``r + skin + m`` are cached at each list rebuild, in the wall's own
frame, in a per-sphere row of a shared buffer (any number of them: the centre of a fan of
triangles, like a cylinder's cap, touches them all), so a step only reads its row; ``m`` is 0 for
static walls and one skin when a wall moves rigidly (``WallSystem.wall_margin``). They stay valid
while the sphere has moved at most half the skin (the particle lists' rule) and no point of a
moving wall has moved more than ``skin / 2 + m`` since the build: together they have then closed
at most the cached reach. A turning drum triggers a rebuild every ``(skin + 2 m) / (2 omega rho)``
of time (``rho`` its largest radius about the rotation centre) instead of searching its BVH for
every sphere in every step. On each candidate the closest point ``c_k`` [length] is found (face, edge or vertex region,
Ericson's *Real-Time Collision Detection* 5.1.5), with distance ``s_k = |x - c_k|``.
Shells are two-sided: the normal ``n_k = (x - c_k) / s_k`` points from the wall to the
sphere's centre. A candidate is a contact when ``s_k < r``. Of the candidates within reach the
16 nearest (``LOCAL_FACES``) are examined further; more than 16 distinct contacts at once
cannot happen for a sphere, and beyond 16 candidates (a fan's centre) the ones dropped are the
farthest.

**One contact per smooth patch.** Candidate k is dropped when a closer candidate a
(distances within ``1e-6 r`` tie; a tie goes to a face-region contact over an edge or vertex one,
then to the lower triangle index) has ``(c_k - c_a) . n_a <= tol``: ``c_k`` lies on or
behind the tangent plane of a's contact. Every point of triangle a lies in that plane,
so a sphere on a shared edge or vertex of coplanar (or convexly folded) triangles gets
exactly one contact, while a concave corner (floor and side wall) keeps both.
``tol = 1e-4 r``.

**Force law** (the wall as a sphere of infinite radius and mass):

- overlap ``d = r - s`` [length] (beams: ``d = r + r_b - s``, with ``c`` on the axis),
- normal stiffness ``K_n = SFP NORMK k_i r_i`` (``SFP |NORMK|`` for NORMK < 0)
  [force/length], ``K_t = SHEARK K_n``; damping ``2 DAMP sqrt(m_i K)`` on both (DAMP a
  ratio of critical), with the semi-implicit dashpots and the Coulomb-capped tangential
  spring of :mod:`wdem.interactions.mechanics`,
- wall velocity at the contact point ``v_w = V + Omega x (c - o(t))`` for rigid motion,
  the barycentric interpolation of vertex velocities for a deformed mesh, plus the
  tangential part of the belt velocity (LCVX/Y/Z),
- ``"perimeter"`` mode: the friction acts on the sphere's perimeter at ``x - r n``, as for
  planes and sphere pairs (:mod:`wdem.interactions.mechanics`), so a mesh and a plane give the
  same contact; relative velocity ``v_rel = v_i + w_i x (-r n) - v_w``; friction FRICS there
  (torque ``(-r n) x F_t``); rolling resistance FRICD, a torque of magnitude
  ``FRICD |F_n| r`` against ``w_i - Omega`` that cannot reverse it within a step,
- ``"node_to_surface"`` mode: ``v_rel = v_i - v_w`` at the centre, no torque,
  ``mu = FD + (FS - FD) exp(-DC |v_t|)``.
- the law's contact scheme (``scheme="resolved"``, :mod:`wdem.interactions.mechanics`): a
  candidate acts while ``r - s + |v_n| dt / 2 > 0`` (its gap closes within half a step; the
  search reach grows by ``dt / 2`` times the sphere's speed and the wall's translation speed),
  and each remembered contact keeps its rate memory ``wn`` with its spring.

**Reactions.** The force ``-F`` on the wall is split over the triangle's vertices with
the barycentric weights of ``c`` (over a segment's two end points for beams), so the
per-vertex forces [force] sum to the wall's total and their moments about any point sum
to the moment of the contact forces at ``c``. Rolling-resistance couples, and the moment
``(x - r n - c) x (-F)`` that carries the friction from the sphere's perimeter point to ``c``,
go into a per-wall couple [force length], so the wall's load is exactly minus what the spheres
feel (angular momentum is exchanged exactly). Both are per step (the last step), in world axes; float atomics
make their last bits order-dependent on the GPU. On the CPU (static and rigidly moving meshes) the
kernel writes each contact's vertex forces and couple as items into its sphere's own region of a
stream (four items per cached candidate triangle, so a region cannot overflow), and ``sum_stream``
adds them up in the near list's order: the sums of one task walking the near list, to the last
bit, however many threads computed the contacts (:mod:`wdem.simulation.threads`).

**History.** Each sphere keeps up to three wall contacts (wall index, normal, tangential
spring). A new contact takes the spring of the old contact of the same wall whose normal
is within 45 degrees, so it survives the change of closest triangle while a sphere rolls
over a tessellated surface.
"""


from functools import lru_cache
from types import SimpleNamespace

import warp as wp

from ..interactions.capillary import make_capillary_functions
from ..interactions.law import LawKey, law_functions
from ..neighbors import Status, flag_overflow
from ..particles import ParticleTypes, make_struct, particle_functions

__all__ = ["make_wall_types", "make_wall_kernels", "HISTORY_SLOTS"]

HISTORY_SLOTS = 3  # wall contacts remembered per sphere
STREAM_ITEMS = 4  # streamed reaction items per contact at most: three vertex forces and a couple
LOCAL_FACES = 16  # nearest candidate triangles within reach one sphere examines per wall and step
FACE_BITS = 26  # a cached candidate packs (wall << face_bits) | face; face_bits is 26 up to 31 walls
WALL_BIT_SHARED = 30  # walls from this index on share one bit of the per-sphere wall mask (bit 31: beams)


def face_bits_for(n_walls: int, max_faces: int) -> int:
    """Bits of a cached candidate's face index: 26 (up to 31 walls), else what the largest mesh
    needs, leaving the rest of 31 bits for the wall index; ValueError if both cannot fit."""
    if n_walls <= 31:
        return FACE_BITS
    need_face = max(1, int(max_faces - 1).bit_length())
    need_wall = max(1, int(n_walls - 1).bit_length())
    if need_face + need_wall > 31:
        raise ValueError(f"{n_walls} mesh walls with up to {max_faces} triangles each do not fit the 31-bit candidate "
                         "code; merge static meshes that share a coupling into one")
    return 31 - need_wall


@lru_cache(maxsize=None)
def make_wall_types(F):
    """Device structs of one precision: ``Pose``, ``Motion``, ``WallParams``, ``WallHist``."""
    V = wp.types.vector(3, F)
    Q = wp.types.quaternion(F)
    tag = "f32" if F is wp.float32 else "f64"
    t = SimpleNamespace()
    t.Pose = make_struct(f"WallPose_{tag}", {
        "q": Q,  # rotation since t = 0
        "shift": V,  # translation D(t) [length]
        "center": V,  # rotation centre at t = 0 [length]
        "vel": V,  # translation velocity [length/time]
        "omega": V,  # angular velocity vector [1/time]
    })
    t.Motion = make_struct(f"WallMotion_{tag}", {
        "t_off": wp.int32, "t_len": wp.int32,  # translation curve knots (len 0: none)
        "r_off": wp.int32, "r_len": wp.int32,  # angular-velocity curve knots (value in .x)
        "axis": V, "center": V,
        "d0": V,  # integral of the translation curve at t = 0 (subtracted)
        "th0": F,  # integral of the angular-velocity curve at t = 0
        "b_off": wp.int32, "b_len": wp.int32,  # belt-velocity curve knots (len 0: none)
    })
    t.WallParams = make_struct(f"WallParams_{tag}", {
        "fric_s": F, "fric_d": F, "decay": F,  # node-to-surface friction FS, FD, DC (the law's own: laws[w])
        "sel": wp.int32,  # SLAVE set: 0 every sphere, 1 by part (sel_parts row), 2 by sphere (sel_ids row)
        "sel_off": wp.int32,  # first entry of this wall's row in sel_parts or sel_ids
        "node": wp.int32,  # 1: node-to-surface mode
        "always": wp.int32,  # 1: searched every step (deformable; rigid motion keeps its cached candidates)
        "deform": wp.int32,  # 1: wall velocity from the mesh's vertex velocities
        "voff": wp.int32,  # first vertex in the global vertex-force array
        "belt": V,  # current belt velocity [length/time]
        "lo": V,  # the mesh's vertex bounds in its own frame [length] (lower and upper corner): the
        "hi": V,  # candidate search skips a wall whose bounds are out of a sphere's reach
    })
    # wn: the resolved contact scheme's rate memory [length/time] (wdem.interactions.mechanics)
    t.WallHist = make_struct(f"WallHist_{tag}", {"xi": V, "nrm": V, "wall": wp.int32, "wet": wp.int32, "wn": F})
    return t


@lru_cache(maxsize=None)
def make_wall_kernels(types: ParticleTypes, law: LawKey, n_planes: int, has_meshes: bool,
                      has_beams: bool, friction: bool, record: bool, cap: bool = False, fast_math: bool = False,
                      face_bits: int = FACE_BITS, selective: int = 0, margins: bool = False):
    """Kernels of one specialisation: ``update_motion``, ``near``, ``contacts`` (see module notes).
    ``selective``: SLAVE sets compiled in, bit 1 by part, bit 2 by sphere id. ``margins``: fast lists
    (:mod:`wdem.neighbors`): a sphere's wall candidates reach its own extra margin further.
    ``fast_math``: the CUDA contact kernel with approximate division and roots (the candidate
    search stays IEEE-rounded)."""
    F = types.F
    V = types.V
    State = types.State
    Props = types.Props
    rot = types.rotational
    pfn = particle_functions(types)
    wt = make_wall_types(F)
    Pose, Motion, WallParams, WallHist = wt.Pose, wt.Motion, wt.WallParams, wt.WallHist
    # the scene's law against a wall: constant-torque rolling resistance (FRICD), the spring alone
    # in the wall history (capillary bridges are handled here)
    lf = law_functions(types, LawKey(law.law, law.clamp, True, False, False, law.options))
    Params = lf.Params
    H = lf.H
    capf = make_capillary_functions(F)
    # contact onset and release resolved inside the step (the law's scheme): a contact is evaluated
    # while its gap closes within half a step, and it keeps its rate memory wn
    resolved = dict(law.options).get("scheme") == "resolved"
    hist_on = friction or cap or resolved  # wall-contact slots are kept
    K = HISTORY_SLOTS
    M3 = wp.mat33f if F is wp.float32 else wp.mat33d  # K = 3 remembered springs, one per row
    zero = F(0.0)
    one = F(1.0)
    half = F(0.5)

    @wp.func
    def curve(off: int, n: int, t: F, kt: wp.array(dtype=F), kv: wp.array(dtype=V), kc: wp.array(dtype=V)):
        """Value and integral from the first knot of a piecewise-linear end-constant curve."""
        val = kv[off]
        integ = kv[off] * (t - kt[off])
        last = off + n - 1
        if t >= kt[last]:
            val = kv[last]
            integ = kc[last] + kv[last] * (t - kt[last])
        elif t > kt[off]:
            for k in range(off, last):
                if t < kt[k + 1]:
                    tau = t - kt[k]
                    slope = (kv[k + 1] - kv[k]) / (kt[k + 1] - kt[k])
                    val = kv[k] + slope * tau
                    integ = kc[k] + kv[k] * tau + half * tau * tau * slope
                    break
        return val, integ

    @wp.kernel(module="unique", enable_backward=False)
    def update_motion(status: wp.array(dtype=wp.int32), dt: F, motions: wp.array(dtype=Motion),
                      kt: wp.array(dtype=F), kv: wp.array(dtype=V), kc: wp.array(dtype=V),
                      poses: wp.array(dtype=Pose), prms: wp.array(dtype=WallParams), lag: int):
        # one thread per wall: pose and velocities at the time of the state being stepped
        # (lag 0), or of the state the step produces (lag 1: tied spheres)
        w = wp.tid()
        m = motions[w]
        t = F(status[Status.STEPS] - 1 + lag) * dt
        p = poses[w]
        if m.t_len > 0:
            v, d = curve(m.t_off, m.t_len, t, kt, kv, kc)
            p.vel = v
            p.shift = d - m.d0
        if m.r_len > 0:
            om, th = curve(m.r_off, m.r_len, t, kt, kv, kc)
            p.omega = om[0] * m.axis
            p.q = wp.quat_from_axis_angle(m.axis, th[0] - m.th0)
        poses[w] = p
        if m.b_len > 0:
            b, unused = curve(m.b_off, m.b_len, t, kt, kv, kc)
            q = prms[w]
            q.belt = b
            prms[w] = q

    @wp.kernel(module="unique", enable_backward=False)
    def wall_moved(poses: wp.array(dtype=Pose), built: wp.array(dtype=Pose), rho: wp.array(dtype=F),
                   half_skin: F, status: wp.array(dtype=wp.int32)):
        # one thread per wall: a rigidly moving wall keeps the candidate triangles cached at the last
        # list build (in its own frame) while no point of it has moved more than half the skin since
        # (as a sphere's list entries): |(R(q) - R(q_b)) (p - c)| <= 2 |vec(q_b^-1 q)| |p - c| plus the
        # translation; rho[w] = max |p - c| over the wall's vertices (-1: a fixed or deformable wall)
        w = wp.tid()
        if rho[w] < zero:
            return
        p = poses[w]
        b = built[w]
        dq = wp.mul(wp.quat_inverse(b.q), p.q)
        turn = F(2.0) * wp.length(V(dq[0], dq[1], dq[2])) * rho[w]
        if turn + wp.length(p.shift - b.shift) > half_skin:
            status[Status.REBUILD] = 1

    @wp.func
    def to_local(p: Pose, x: V):
        return wp.quat_rotate_inv(p.q, x - p.shift - p.center) + p.center

    @wp.func
    def to_world(p: Pose, c: V):
        return wp.quat_rotate(p.q, c - p.center) + p.center + p.shift

    @wp.func
    def closest_on_triangle(x: V, a: V, b: V, c: V):
        """Closest point of triangle abc to x and its barycentric weights (wa, wb, wc)."""
        ab = b - a
        ac = c - a
        ap = x - a
        d1 = wp.dot(ab, ap)
        d2 = wp.dot(ac, ap)
        if d1 <= zero and d2 <= zero:
            return a, V(one, zero, zero)
        bp = x - b
        d3 = wp.dot(ab, bp)
        d4 = wp.dot(ac, bp)
        if d3 >= zero and d4 <= d3:
            return b, V(zero, one, zero)
        vc = d1 * d4 - d3 * d2
        if vc <= zero and d1 >= zero and d3 <= zero:
            s = d1 / (d1 - d3)
            return a + s * ab, V(one - s, s, zero)
        cp = x - c
        d5 = wp.dot(ab, cp)
        d6 = wp.dot(ac, cp)
        if d6 >= zero and d5 <= d6:
            return c, V(zero, zero, one)
        vb = d5 * d2 - d1 * d6
        if vb <= zero and d2 >= zero and d6 <= zero:
            s = d2 / (d2 - d6)
            return a + s * ac, V(one - s, zero, s)
        va = d3 * d6 - d5 * d4
        if va <= zero and (d4 - d3) >= zero and (d5 - d6) >= zero:
            s = (d4 - d3) / ((d4 - d3) + (d5 - d6))
            return b + s * (c - b), V(zero, one - s, s)
        den = one / (va + vb + vc)
        sv = vb * den
        sw = vc * den
        return a + sv * ab + sw * ac, V(one - sv - sw, sv, sw)

    @wp.func
    def tri_indices(mid: wp.uint64, face: int):
        return (wp.mesh_get_index(mid, 3 * face + 0), wp.mesh_get_index(mid, 3 * face + 1),
                wp.mesh_get_index(mid, 3 * face + 2))

    @wp.func
    def tri(mid: wp.uint64, face: int):
        i0, i1, i2 = tri_indices(mid, face)
        # mesh_get_point takes a face-vertex index (a position in the index buffer)
        return (i0, i1, i2, V(wp.mesh_get_point(mid, 3 * face + 0)), V(wp.mesh_get_point(mid, 3 * face + 1)),
                V(wp.mesh_get_point(mid, 3 * face + 2)))

    @wp.func
    def contact_normal(x: V, c: V, s: F, fallback: V):
        if s > zero:
            return (x - c) / s
        return fallback

    snap = F(1.0 - 5e-7)  # cos(1e-3)

    @wp.func
    def triangle_contact(x: V, a: V, b: V, c: V):
        """Closest point, barycentric weights, distance, normal (towards x) and whether that normal
        is the face's, for a triangle. A normal within 1e-3 rad of the face normal is snapped to
        it: on a flat patch the direction from an edge point, rounded in float32 at large
        coordinates, would tilt."""
        cl, bary = closest_on_triangle(x, a, b, c)
        fn = wp.normalize(wp.cross(b - a, c - a))
        rel = x - cl
        if wp.dot(rel, fn) < zero:
            fn = -fn
        dist = wp.length(rel)
        nl = contact_normal(x, cl, dist, fn)
        flat = int(0)
        if wp.dot(nl, fn) > snap:
            nl = fn
            dist = wp.dot(x - a, fn)
            flat = 1
        return cl, bary, dist, nl, flat

    @wp.func
    def closest_on_segment(x: V, a: V, b: V):
        ab = b - a
        u = wp.clamp(wp.dot(x - a, ab) / wp.dot(ab, ab), zero, one)
        return a + u * ab, u

    @wp.func
    def law_history(xi: V, wn: F):
        h = H()
        if wp.static(resolved):
            if wp.static(rot):
                h.xi = xi
            h.wn = wn
        else:
            h = xi
        return h

    @wp.func
    def force_law(
        s: State, p: Props, c: V, nrm: V, d: F, v_wall: V, om_wall: V, wp_: WallParams, prm_w: Params, xi: V,
        wn: F, share: F, dt: F
    ):
        """Force and torque on the sphere, the new spring and rate memory, and the couple on the wall
        (``prm_w``: the law's parameters against this wall)."""
        m = one / p.inv_mass
        prm = prm_w
        f = V(zero, zero, zero)
        t = V(zero, zero, zero)
        couple = V(zero, zero, zero)
        xi_new = V(zero, zero, zero)
        wn_new = zero
        f_t = V(zero, zero, zero)
        mu = zero
        if wp.static(friction):
            lever = -p.radius * nrm  # the contact point on the perimeter, as for planes and pairs
            v_rel = s.v - v_wall
            inv_m_t = p.inv_mass
            w_rel = V(zero, zero, zero)
            perimeter = wp_.node == 0 and wp.static(rot)
            if perimeter:
                if wp.static(rot):
                    v_rel = v_rel + wp.cross(s.w, lever)
                    inv_m_t = p.inv_mass + wp.dot(lever, lever) * p.inv_inertia
                    w_rel = s.w - om_wall
            else:
                prm.fricr = zero  # friction at the centre: no rolling resistance
                vt = v_rel - wp.dot(v_rel, nrm) * nrm
                prm.fric = wp_.fric_d + (wp_.fric_s - wp_.fric_d) * wp.exp(-wp_.decay * wp.length(vt))
            inv_i = zero
            if wp.static(rot):
                inv_i = p.inv_inertia * share
            fc, ft, troll, h = lf.wall(nrm, d, v_rel, w_rel, m, p.inv_mass, inv_m_t, p.radius, inv_i, p,
                                       law_history(xi, wn), prm, dt)
            f = fc
            f_t = ft
            mu = prm.fric
            if wp.static(resolved):
                if wp.static(rot):
                    xi_new = h.xi
                wn_new = h.wn
            else:
                xi_new = h
            if perimeter:
                t = wp.cross(lever, ft) + troll
                # on the wall: the rolling couple, and the moment that moves the reaction from the
                # perimeter point x - r n to c (where the vertex forces act): (x - r n - c) x (-f)
                couple = -troll + wp.cross(lever - (c - s.x), -f)
        else:
            if wp.static(resolved):
                fn, hc = lf.wall_central_h(nrm, d, s.v - v_wall, m, p.inv_mass, p.radius, p, law_history(xi, wn), prm,
                                           dt)
                f = fn * nrm
                wn_new = hc.wn
            else:
                f = lf.wall_central(nrm, d, s.v - v_wall, m, p.inv_mass, p.radius, p, prm, dt) * nrm
        return f, t, xi_new, wn_new, couple, f_t, mu

    @wp.func
    def take_history(w: int, nrm: V, old_x: M3, old_n: M3, old_w: wp.vec3i):
        xi = V(zero, zero, zero)
        slot = int(-1)
        for q in range(K):
            if old_w[q] == w and slot < 0:
                if wp.dot(old_n[q], nrm) > F(0.7071):
                    slot = q
        if slot >= 0:
            xi = old_x[slot]
        return xi, slot

    @wp.func
    def in_slave_set(wpr: WallParams, i: int, p: Props, sel_parts: wp.array(dtype=wp.int32),
                sel_ids: wp.array(dtype=wp.uint8)):
        """Does the wall touch sphere i (its SLAVE set, ``SurfaceCoupling.spheres``)?"""
        ok = True
        if wp.static(selective & 1):  # by part (Props.part)
            if wpr.sel == 1:
                ok = sel_parts[wpr.sel_off + p.part] != 0
        if wp.static(selective & 2):  # by sphere id
            if wpr.sel == 2:
                ok = sel_ids[wpr.sel_off + i] != wp.uint8(0)
        return ok

    tie_rel = F(1e-6)
    tol_rel = F(1e-4)
    L = LOCAL_FACES
    Faces = wp.types.vector(length=LOCAL_FACES, dtype=wp.int32)
    FaceV = wp.types.matrix(shape=(LOCAL_FACES, 3), dtype=F)  # one vec3 per candidate (rows)
    FaceF = wp.types.vector(length=LOCAL_FACES, dtype=F)
    face_mask = (1 << face_bits) - 1

    @wp.func
    def keep_contact(hist: wp.array(dtype=WallHist), i: int, n_new: int, xi: V, nrm: V, w: int, wet: int, wn: F):
        """Remember a wall contact of sphere i in its next free slot; returns the slots used."""
        if n_new < K:
            hn = WallHist()
            hn.xi = xi
            hn.nrm = nrm
            hn.wall = w
            hn.wet = wet
            hn.wn = wn
            hist[i * K + n_new] = hn
            return n_new + 1
        return n_new

    @wp.func
    def clear_slots(hist: wp.array(dtype=WallHist), i: int, first: int):
        for q in range(first, K):
            hn = WallHist()
            hn.wall = -1
            hist[i * K + q] = hn

    @wp.func
    def add_couple(couples: wp.array(dtype=V), w: int, wpr: WallParams, ck: V):
        # the couple on the wall (perimeter mode: rolling resistance, the friction's lever)
        if wp.static(rot and friction):
            if wp.length_sq(ck) > zero:
                wp.atomic_add(couples, w, ck)

    @wp.func
    def push_item(s_idx: wp.array(dtype=wp.int32), s_val: wp.array(dtype=V), pos: int, e: int, val: V):
        # a streamed reaction item (stream mode): vertex force entry e gets val
        s_idx[pos] = e
        s_val[pos] = val
        return pos + 1

    @wp.func
    def push_couple(s_idx: wp.array(dtype=wp.int32), s_val: wp.array(dtype=V), pos: int, w: int, wpr: WallParams,
                    ck: V):
        # add_couple's streamed form: item -1 - c for couple entry c
        if wp.static(rot and friction):
            if wp.length_sq(ck) > zero:
                return push_item(s_idx, s_val, pos, -1 - w, ck)
        return pos

    pad = F(1.0 + 1e-5)

    @wp.func
    def in_bounds(xl: V, lo: V, hi: V, reach: F):
        """Is the wall-frame point xl within ``reach`` of the box [lo, hi] (padded by 1e-5 of the reach
        and the corners, so that rounding never drops a triangle the search below would find)?
        Most spheres are far from a given wall; the test spares them its BVH query."""
        ok = True
        for k in range(3):
            r = reach * pad + F(1e-5) * (wp.abs(lo[k]) + wp.abs(hi[k]))
            if xl[k] < lo[k] - r or xl[k] > hi[k] + r:
                ok = False
        return ok

    @wp.func
    def static_candidates(i: int, xi: V, reach: F, n_meshes: int, mesh_ids: wp.array(dtype=wp.uint64),
                          poses: wp.array(dtype=Pose), prms: wp.array(dtype=WallParams), write: bool, o: int,
                          cand: wp.array(dtype=wp.int32)):
        """Count (and with ``write`` store from ``cand[o]`` on) the triangles of the static walls
        within ``reach`` of xi, in each wall's frame at its current pose; returns the count and the
        mask of walls met (deformable walls always)."""
        bits = int(0)
        m = int(0)
        ext = wp.vec3f(wp.float32(reach), wp.float32(reach), wp.float32(reach))
        for w in range(n_meshes):
            if prms[w].always != 0:
                bits = bits | (1 << wp.min(w, WALL_BIT_SHARED))  # deformed: searched every step
            else:
                xl = to_local(poses[w], xi)
                if in_bounds(xl, prms[w].lo, prms[w].hi, reach):
                    mid = mesh_ids[w]
                    xf = wp.vec3f(xl)
                    qa = wp.mesh_query_aabb(mid, xf - ext, xf + ext)
                    face = int(0)
                    while wp.mesh_query_aabb_next(qa, face):
                        i0, i1, i2, a, b, c = tri(mid, face)
                        cl, bary = closest_on_triangle(xl, a, b, c)
                        if wp.length(xl - cl) < reach:
                            if write:
                                cand[o + m] = (w << face_bits) | face
                            m += 1
                            bits = bits | (1 << wp.min(w, WALL_BIT_SHARED))
        return m, bits

    @wp.kernel(module="unique", enable_backward=False)
    def near(
        xref: wp.array(dtype=V), props: wp.array(dtype=Props), skin: F, n_meshes: int,
        mesh_ids: wp.array(dtype=wp.uint64), poses: wp.array(dtype=Pose), prms: wp.array(dtype=WallParams),
        beam_bvh: wp.uint64, beam_r_max: F, mask: wp.array(dtype=wp.int32), cand: wp.array(dtype=wp.int32),
        cand_off: wp.array(dtype=wp.int32), ncand: wp.array(dtype=wp.int32), cand_cap: int,
        status: wp.array(dtype=wp.int32), extra: F, near_list: wp.array(dtype=wp.int32),
        near_count: wp.array(dtype=wp.int32), hist: wp.array(dtype=WallHist), margin: wp.array(dtype=F),
    ):
        # static walls: cache the triangles within r + skin of the sphere (safe mode rebuilds the
        # lists before a sphere moves skin / 2; fast lists: skin / 2 plus its margin, which the reach
        # then adds) in its row cand[cand_off[i] : cand_off[i] + ncand[i]], placed by an atomic counter
        # (WALL_NEED); a full buffer flags an overflow (the host grows it and redoes the steps).
        # Beams: bit 31 of mask marks a sphere near a beam.
        i = wp.tid()
        r = props[i].radius
        reach = r + skin + extra
        if wp.static(margins):
            reach = reach + margin[i]
        bits = int(0)
        m = int(0)
        if wp.static(has_meshes):
            m, bits = static_candidates(i, xref[i], reach, n_meshes, mesh_ids, poses, prms, False, 0, cand)
            o = int(0)
            if m > 0:
                o = wp.atomic_add(status, Status.WALL_NEED, m)
                if o + m <= cand_cap:
                    static_candidates(i, xref[i], reach, n_meshes, mesh_ids, poses, prms, True, o, cand)
            cand_off[i] = o
        ncand[i] = m
        if wp.static(has_beams):
            rb = wp.vec3f(wp.float32(reach + beam_r_max), wp.float32(reach + beam_r_max),
                          wp.float32(reach + beam_r_max))
            xf = wp.vec3f(xref[i])
            bq = wp.bvh_query_aabb(beam_bvh, xf - rb, xf + rb)
            b = int(0)
            if wp.bvh_query_next(bq, b):
                bits = bits | (1 << 31)
        mask[i] = bits
        # the spheres the contact kernel looks at (compacted: its threads stay converged)
        if bits != 0 and pfn.moves(props[i]):
            near_list[wp.atomic_add(near_count, 0, 1)] = i
        elif wp.static(hist_on):
            clear_slots(hist, i, 0)

    @wp.kernel(module="unique", enable_backward=False)
    def finalize_near(status: wp.array(dtype=wp.int32), cand_cap: int):
        if status[Status.WALL_NEED] > cand_cap:
            flag_overflow(status)

    # the contact-network gather (wdem.analysis.contacts): the same kernel in three modes, 0 the
    # step (forces, history, reactions), 1 count and 2 fill the per-sphere records of the contacts
    # the step would apply, from the current state and wall history (nothing else is written)
    from ..analysis.contacts import SLIDING, WET, record_type

    Rec = record_type(types)
    slide_tol = F(1.0 - 1e-5)

    @wp.func
    def wall_record(i: int, j: int, x: V, c: V, nrm: V, d: F, fk: V, ftk: V, mu: F, wet: int):
        """A wall contact's record (:mod:`wdem.analysis.contacts`): point c on the wall, branch x - c."""
        rec = Rec()
        fn_vec = fk - ftk
        flags = int(0)
        cap_t = mu * wp.abs(wp.dot(fn_vec, nrm))
        if cap_t > zero and wp.length(ftk) >= slide_tol * cap_t:
            flags = flags | wp.static(SLIDING)
        if wet != 0:
            flags = flags | wp.static(WET)
        rec.i = i
        rec.j = j
        rec.point = c
        rec.normal = nrm
        rec.overlap = d
        rec.fn = fn_vec
        rec.ft = ftk
        rec.branch = x - c
        rec.flags = flags
        return rec

    def contacts_kernel(mode: int, loop: bool = False, stream: bool = False):
        # loop (CPU): one task walks the near list (launched with dim 1); otherwise ``parts``
        # threads stride over it (CUDA: WallSystem.cuda_threads; the contact network's gathers: one
        # thread per sphere, parts = N). Warp copies a CPU kernel's argument block for every task,
        # about 36 ns here, which a launch over all N spheres paid for every sphere away from the walls.
        # stream (CPU, mode 0): the task walks share ``part`` of ``parts`` of the near list and
        # writes the wall reactions as items (vertex entry, or -1 - couple entry; value) into each sphere's region
        # of the stream, which sum_stream adds up in the near list's order afterwards: the CPU
        # step's threads each walk a share, and the sums are those of one task walking them all
        @wp.func
        def sphere_contacts(
            t_id: int,
            src: wp.array(dtype=State), props: wp.array(dtype=Props), status: wp.array(dtype=wp.int32),
            deg: wp.array(dtype=wp.int32), mask: wp.array(dtype=wp.int32), cand: wp.array(dtype=wp.int32),
            cand_off: wp.array(dtype=wp.int32), ncand: wp.array(dtype=wp.int32), n_meshes: int,
            mesh_ids: wp.array(dtype=wp.uint64), poses: wp.array(dtype=Pose), prms: wp.array(dtype=WallParams),
            beam_bvh: wp.uint64, beam_pts: wp.array(dtype=V), beam_seg: wp.array(dtype=wp.vec2i),
            beam_rad: wp.array(dtype=F), beam_wall: wp.array(dtype=wp.int32), beam_r_max: F,
            hist: wp.array(dtype=WallHist), vert_force: wp.array(dtype=V), couples: wp.array(dtype=V),
            f_acc: wp.array(dtype=V), t_acc: wp.array(dtype=V), rec_f: wp.array(dtype=V), rec_t: wp.array(dtype=V),
            dt: F, cprm: Params, laws: wp.array(dtype=Params), sel_parts: wp.array(dtype=wp.int32),
            sel_ids: wp.array(dtype=wp.uint8), extra: F, near_list: wp.array(dtype=wp.int32), near_count: wp.array(dtype=wp.int32),
            code0: int, counts: wp.array(dtype=wp.int32), first: wp.array(dtype=wp.int32), records: wp.array(dtype=Rec),
            s_idx: wp.array(dtype=wp.int32), s_val: wp.array(dtype=V), s_cnt: wp.array(dtype=wp.int32),
        ):
            if status[Status.HALT] != 0 or t_id >= near_count[0]:
                return
            # the wall reactions go to one of ``spread`` copies of the vertex forces and couples
            # (their sizes over the walls' count): on CUDA thousands of spheres on a few vertices
            # would otherwise queue on the same atomic addresses (WallSystem sums the copies)
            spread = couples.shape[0] // prms.shape[0]
            copy = t_id % spread
            v_base = copy * (vert_force.shape[0] // spread)
            c_base = copy * prms.shape[0]
            i = near_list[t_id]
            p = props[i]
            bits = mask[i]
            if not pfn.moves(p):  # fixed, frozen or a free pool slot
                return
            s = src[i]
            r = p.radius
            tie = tie_rel * r
            tol = tol_rel * r
            share = F(deg[i] + wp.static(n_planes + K))
            old_x = M3()
            old_n = M3()
            old_w = wp.vec3i(-1, -1, -1)
            old_wet = wp.vec3i(0, 0, 0)
            old_wn = V(zero, zero, zero)
            if wp.static(hist_on):
                for q in range(K):
                    h = hist[i * K + q]
                    old_x[q] = h.xi
                    old_n[q] = h.nrm
                    old_w[q] = h.wall
                    old_wet[q] = h.wet
                    old_wn[q] = h.wn
            reach = r + extra  # mechanical contact below r, a liquid bridge up to r + s_crit
            hh = half * dt
            if wp.static(resolved):
                # a contact whose gap closes within half a step acts (bounded by the sphere's speed
                # and a rigid wall's translation; the exact test uses the normal rate below)
                reach = reach + hh * wp.length(s.v)
            n_new = int(0)
            f = V(zero, zero, zero)
            t = V(zero, zero, zero)
            c_out = int(0)  # gather: records of this sphere so far (fill: its next record's place)
            if wp.static(mode == 2):
                c_out = first[i]
            # stream mode: this sphere's reaction items go to its own region of the stream, STREAM_ITEMS
            # per cached candidate from its row's offset (a contact is a candidate: the region holds them)
            s_pos = int(0)
            if wp.static(stream):
                s_pos = wp.static(STREAM_ITEMS) * cand_off[i]
            s_first = s_pos
            if wp.static(has_meshes):
                for w in range(n_meshes):
                    wpr = prms[w]
                    if wpr.always == 0 and (bits & (1 << wp.min(w, WALL_BIT_SHARED))) == 0:
                        continue
                    if not in_slave_set(wpr, i, p, sel_parts, sel_ids):
                        continue
                    pose = poses[w]
                    mid = mesh_ids[w]
                    xl = to_local(pose, s.x)
                    reach_w = reach
                    if wp.static(resolved):
                        reach_w = reach + hh * wp.length(pose.vel)
                    # this wall's candidate triangles, from the cache (static walls) or a BVH query (moving
                    # walls; a sphere injected since the last rebuild, ncand = -1): pass 1, the closest
                    # feature of every candidate, once; the L nearest within reach are kept
                    kept = Faces()
                    flats = Faces()  # 1: the contact normal is the face normal (a face-region contact)
                    cls = FaceV()
                    nls = FaceV()
                    barys = FaceV()
                    dists = FaceF()
                    m = int(0)
                    nc = ncand[i]
                    cached = wpr.always == 0 and nc >= 0
                    o = cand_off[i]
                    ext = wp.vec3f(wp.float32(reach_w), wp.float32(reach_w), wp.float32(reach_w))
                    xf = wp.vec3f(xl)
                    if not cached:
                        qa = wp.mesh_query_aabb(mid, xf - ext, xf + ext)  # (only read on this path)
                    k = int(0)
                    g = int(0)
                    far = int(0)  # once the table is full: the slot of its farthest entry
                    more = bool(True)
                    while more:
                        face = int(-1)
                        if cached:
                            if k < nc:
                                e = cand[o + k]
                                if (e >> face_bits) == w:
                                    face = e & face_mask
                                k += 1
                            else:
                                more = False
                        else:
                            more = wp.mesh_query_aabb_next(qa, g)
                            if more:
                                face = g
                        if face < 0:
                            continue
                        i0, i1, i2, a, b, c = tri(mid, face)
                        cl, bary, dist, nl, flat = triangle_contact(xl, a, b, c)
                        if dist >= reach_w:
                            continue
                        slot = m
                        if m == L:
                            # full: this one replaces the farthest kept if it is nearer
                            slot = -1
                            if dist < dists[far]:
                                slot = far
                        else:
                            m += 1
                        if slot >= 0:
                            cls[slot] = cl
                            nls[slot] = nl
                            barys[slot] = bary
                            dists[slot] = dist
                            kept[slot] = face
                            flats[slot] = flat
                            if m == L:
                                # the farthest kept entry, found again only when the table changed
                                far = int(0)
                                for q in range(1, L):
                                    if dists[q] > dists[far]:
                                        far = q
                    # pass 2: one contact per smooth patch: is there a closer contact whose plane holds cl?
                    for k in range(m):
                        face = kept[k]
                        cl = cls[k]
                        dist = dists[k]
                        dominated = bool(False)
                        for k2 in range(m):
                            g = kept[k2]
                            if g == face:
                                continue
                            d2 = dists[k2]
                            # a tie (distances within rounding) goes to a face-region contact over an
                            # edge or vertex one, then to the lower triangle index
                            preferred = flats[k2] > flats[k] or (flats[k2] == flats[k] and g < face)
                            if d2 < dist - tie or (wp.abs(d2 - dist) <= tie and preferred):
                                if wp.dot(cl - cls[k2], nls[k2]) <= tol:
                                    dominated = True
                                    break
                        if dominated:
                            continue
                        nl = nls[k]
                        bary = barys[k]
                        i0, i1, i2 = tri_indices(mid, face)
                        # world frame
                        cw = to_world(pose, cl)
                        nrm = wp.quat_rotate(pose.q, nl)
                        v_wall = pose.vel + wp.cross(pose.omega, cw - pose.center - pose.shift)
                        if wpr.deform != 0:
                            v_wall = (bary[0] * V(wp.mesh_get_velocity(mid, 3 * face + 0))
                                      + bary[1] * V(wp.mesh_get_velocity(mid, 3 * face + 1))
                                      + bary[2] * V(wp.mesh_get_velocity(mid, 3 * face + 2)))
                        belt = wpr.belt
                        v_wall = v_wall + belt - wp.dot(belt, nrm) * nrm
                        xi, slot = take_history(w, nrm, old_x, old_n, old_w)
                        wet = int(0)
                        wn = zero
                        if slot >= 0:
                            old_w[slot] = -2
                            wet = old_wet[slot]
                            wn = old_wn[slot]
                        geometric = dist < r
                        touching = geometric
                        if wp.static(resolved):
                            touching = r - dist + hh * wp.abs(wp.dot(s.v - v_wall, nrm)) > zero
                        fk = V(zero, zero, zero)
                        tk = V(zero, zero, zero)
                        xk = V(zero, zero, zero)
                        ck = V(zero, zero, zero)
                        ftk = V(zero, zero, zero)
                        muk = zero
                        wk = zero
                        if touching:
                            fk, tk, xk, wk, ck, ftk, muk = force_law(s, p, cw, nrm, r - dist, v_wall, pose.omega, wpr,
                                                                     laws[w], xi, wn, share, dt)
                        if wp.static(cap):
                            # wet wall (interactions/capillary.py): forms on touch, lives to s_crit
                            if geometric:
                                wet = 1
                            if wet != 0:
                                fcap, alive = capf.wall_force(r, dist - r, cprm.gamma, cprm.cos_ang, cprm.vfac, cprm.crit)
                                if alive:
                                    fk = fk - fcap * nrm
                                else:
                                    wet = 0
                        if not touching and wet == 0:
                            continue
                        if wp.static(mode == 0):
                            f += fk
                            t += tk
                            if wp.static(hist_on):
                                n_new = keep_contact(hist, i, n_new, xk, nrm, w, wet, wk)
                            vo = v_base + wpr.voff
                            if wp.static(stream):
                                s_pos = push_item(s_idx, s_val, s_pos, vo + i0, -bary[0] * fk)
                                s_pos = push_item(s_idx, s_val, s_pos, vo + i1, -bary[1] * fk)
                                s_pos = push_item(s_idx, s_val, s_pos, vo + i2, -bary[2] * fk)
                                s_pos = push_couple(s_idx, s_val, s_pos, c_base + w, wpr, ck)
                            else:
                                wp.atomic_add(vert_force, vo + i0, -bary[0] * fk)
                                wp.atomic_add(vert_force, vo + i1, -bary[1] * fk)
                                wp.atomic_add(vert_force, vo + i2, -bary[2] * fk)
                                add_couple(couples, c_base + w, wpr, ck)
                        else:
                            if wp.static(mode == 2):
                                records[c_out] = wall_record(i, code0 - w, s.x, cw, nrm, r - dist, fk, ftk, muk, wet)
                            c_out += 1
            if wp.static(has_beams and not stream):  # (no stream kernel is made for beams)
                if (bits & (1 << 31)) != 0:
                    r_b = r  # the reach of a contact (resolved scheme: closing within half a step)
                    if wp.static(resolved):
                        r_b = r + hh * wp.length(s.v)
                    ext = wp.vec3f(wp.float32(r_b + beam_r_max), wp.float32(r_b + beam_r_max),
                                   wp.float32(r_b + beam_r_max))
                    xf = wp.vec3f(s.x)
                    # (its own name: a mesh query above has another type)
                    q_beam = wp.bvh_query_aabb(beam_bvh, xf - ext, xf + ext)
                    e = int(0)
                    while wp.bvh_query_next(q_beam, e):
                        sg = beam_seg[e]
                        rb = beam_rad[e]
                        cl, u = closest_on_segment(s.x, beam_pts[sg[0]], beam_pts[sg[1]])
                        dist = wp.length(s.x - cl)
                        if dist >= r_b + rb or dist <= zero:
                            continue
                        if wp.static(resolved):
                            if r + rb - dist + hh * wp.abs(wp.dot(s.v, s.x - cl)) / dist <= zero:
                                continue
                        w = beam_wall[e]
                        if not in_slave_set(prms[w], i, p, sel_parts, sel_ids):
                            continue
                        nrm = (s.x - cl) / dist
                        dominated = bool(False)
                        qb = wp.bvh_query_aabb(beam_bvh, xf - ext, xf + ext)
                        g = int(0)
                        while wp.bvh_query_next(qb, g):
                            if g == e or beam_wall[g] != w:
                                continue
                            sg2 = beam_seg[g]
                            cl2, u2 = closest_on_segment(s.x, beam_pts[sg2[0]], beam_pts[sg2[1]])
                            d2 = wp.length(s.x - cl2) - beam_rad[g]
                            de = dist - rb
                            if d2 >= r or d2 + beam_rad[g] <= zero:
                                continue
                            if d2 < de - tie or (wp.abs(d2 - de) <= tie and g < e):
                                n2 = (s.x - cl2) / (d2 + beam_rad[g])
                                if wp.dot((cl + rb * nrm) - (cl2 + beam_rad[g] * n2), n2) <= tol:
                                    dominated = True
                                    break
                        if dominated:
                            continue
                        wpr = prms[w]
                        cs = cl + rb * nrm  # contact point on the capsule's surface
                        v_wall = wpr.belt - wp.dot(wpr.belt, nrm) * nrm
                        xi, slot = take_history(w, nrm, old_x, old_n, old_w)
                        wn = zero
                        if slot >= 0:
                            old_w[slot] = -2
                            wn = old_wn[slot]
                        fk, tk, xk, wk, ck, ftk, muk = force_law(s, p, cs, nrm, r + rb - dist, v_wall, V(zero, zero, zero),
                                                                 wpr, laws[w], xi, wn, share, dt)
                        if wp.static(mode == 0):
                            f += fk
                            t += tk
                            if wp.static(hist_on):
                                n_new = keep_contact(hist, i, n_new, xk, nrm, w, 0, wk)
                            vo = v_base + wpr.voff
                            wp.atomic_add(vert_force, vo + sg[0], -(one - u) * fk)
                            wp.atomic_add(vert_force, vo + sg[1], -u * fk)
                            add_couple(couples, c_base + w, wpr, ck)
                        else:
                            if wp.static(mode == 2):
                                records[c_out] = wall_record(i, code0 - w, s.x, cs, nrm, r + rb - dist, fk, ftk, muk, 0)
                            c_out += 1
            if wp.static(mode == 0):
                if wp.static(hist_on):
                    clear_slots(hist, i, n_new)
                if wp.static(stream):
                    s_cnt[t_id] = s_pos - s_first
                f_acc[i] = f_acc[i] + f
                if wp.static(rot):
                    t_acc[i] = t_acc[i] + t
                if wp.static(record):
                    rec_f[i] = f
                    rec_t[i] = t
            if wp.static(mode == 1):
                counts[i] = c_out

        @wp.kernel(module="unique", enable_backward=False, module_options={"fast_math": True} if fast_math else None)
        def contacts(
            src: wp.array(dtype=State), props: wp.array(dtype=Props), status: wp.array(dtype=wp.int32),
            deg: wp.array(dtype=wp.int32), mask: wp.array(dtype=wp.int32), cand: wp.array(dtype=wp.int32),
            cand_off: wp.array(dtype=wp.int32), ncand: wp.array(dtype=wp.int32), n_meshes: int,
            mesh_ids: wp.array(dtype=wp.uint64), poses: wp.array(dtype=Pose), prms: wp.array(dtype=WallParams),
            beam_bvh: wp.uint64, beam_pts: wp.array(dtype=V), beam_seg: wp.array(dtype=wp.vec2i),
            beam_rad: wp.array(dtype=F), beam_wall: wp.array(dtype=wp.int32), beam_r_max: F,
            hist: wp.array(dtype=WallHist), vert_force: wp.array(dtype=V), couples: wp.array(dtype=V),
            f_acc: wp.array(dtype=V), t_acc: wp.array(dtype=V), rec_f: wp.array(dtype=V), rec_t: wp.array(dtype=V),
            dt: F, cprm: Params, laws: wp.array(dtype=Params), sel_parts: wp.array(dtype=wp.int32),
            sel_ids: wp.array(dtype=wp.uint8), extra: F, near_list: wp.array(dtype=wp.int32), near_count: wp.array(dtype=wp.int32),
            code0: int, counts: wp.array(dtype=wp.int32), first: wp.array(dtype=wp.int32), records: wp.array(dtype=Rec),
            s_idx: wp.array(dtype=wp.int32), s_val: wp.array(dtype=V), s_cnt: wp.array(dtype=wp.int32),
            part: int, parts: int,
        ):
            if wp.static(loop):
                lo = int(0)
                hi = near_count[0]
                if wp.static(stream):
                    lo = part * hi // parts
                    hi = (part + 1) * hi // parts
                for t_id in range(lo, hi):
                    if wp.static(stream):
                        s_cnt[t_id] = 0  # (a sphere that returns early adds nothing)
                    sphere_contacts(t_id, src, props, status, deg, mask, cand, cand_off, ncand, n_meshes,
                                    mesh_ids, poses, prms, beam_bvh, beam_pts, beam_seg, beam_rad, beam_wall,
                                    beam_r_max, hist, vert_force, couples, f_acc, t_acc, rec_f, rec_t, dt, cprm, laws,
                                    sel_parts, sel_ids, extra, near_list, near_count, code0, counts, first, records,
                                    s_idx, s_val, s_cnt)
            else:
                # CUDA: ``parts`` threads stride over the near list (launched with dim = parts). With
                # it the 1M drum's wall kernel took 0.046 ms per step on an H100 where one thread
                # per sphere, each calling sphere_contacts once, took 0.22 ms (benchmarks/RESULTS.md)
                t_id = wp.tid()
                hi = near_count[0]
                while t_id < hi:
                    sphere_contacts(t_id, src, props, status, deg, mask, cand, cand_off, ncand, n_meshes, mesh_ids,
                                    poses, prms, beam_bvh, beam_pts, beam_seg, beam_rad, beam_wall, beam_r_max, hist,
                                    vert_force, couples, f_acc, t_acc, rec_f, rec_t, dt, cprm, laws, sel_parts,
                                    sel_ids, extra, near_list, near_count, code0, counts, first, records, s_idx,
                                    s_val, s_cnt)
                    t_id += parts

        return contacts

    contacts = contacts_kernel(0)

    @wp.kernel(module="unique", enable_backward=False)
    def sum_copies(acc: wp.array(dtype=V), out: wp.array(dtype=V)):
        # out[k] = the sum of the acc copies of entry k (the spread wall reactions, see sphere_contacts)
        k = wp.tid()
        m = out.shape[0]
        total = V(zero, zero, zero)
        for c in range(acc.shape[0] // m):
            total += acc[c * m + k]
        out[k] = total
    contacts_loop = contacts_kernel(0, loop=True)  # the CPU's (one task over the near list)
    # the CPU's with the reactions streamed (static and rigidly moving meshes only: a sphere's items
    # then fit the region of its cached candidates; beams and deformed meshes are searched per step)
    contacts_stream = None if has_beams else contacts_kernel(0, loop=True, stream=True)

    @wp.kernel(module="unique", enable_backward=False)
    def sum_stream(status: wp.array(dtype=wp.int32), near_list: wp.array(dtype=wp.int32),
                   near_count: wp.array(dtype=wp.int32), cand_off: wp.array(dtype=wp.int32),
                   s_idx: wp.array(dtype=wp.int32), s_val: wp.array(dtype=V), s_cnt: wp.array(dtype=wp.int32),
                   vert_force: wp.array(dtype=V), couples: wp.array(dtype=V)):
        # one task: the streamed reactions added in the near list's order, each sphere's in its own
        # order (the sequence of adds of contacts_loop, so the same sums to the last bit)
        if status[Status.HALT] != 0:
            return
        for t_id in range(near_count[0]):
            base = wp.static(STREAM_ITEMS) * cand_off[near_list[t_id]]
            for k in range(s_cnt[t_id]):
                e = s_idx[base + k]
                if e >= 0:
                    vert_force[e] = vert_force[e] + s_val[base + k]
                else:
                    couples[-1 - e] = couples[-1 - e] + s_val[base + k]

    @wp.kernel(module="unique", enable_backward=False)
    def tie_setup(state: wp.array(dtype=State), ids: wp.array(dtype=wp.int32), walls: wp.array(dtype=wp.int32),
                  mesh_ids: wp.array(dtype=wp.uint64), poses: wp.array(dtype=Pose), face_out: wp.array(dtype=wp.int32),
                  bary_out: wp.array(dtype=V), offset_out: wp.array(dtype=V)):
        # a tied sphere keeps its closest point on the wall (face, barycentric weights) and its
        # offset from it, in the wall's frame
        k = wp.tid()
        w = walls[k]
        mid = mesh_ids[w]
        xl = to_local(poses[w], state[ids[k]].x)
        q = wp.mesh_query_point_no_sign(mid, wp.vec3f(xl), wp.float32(1e30))
        i0, i1, i2, a, b, c = tri(mid, q.face)
        cl, bary = closest_on_triangle(xl, a, b, c)
        face_out[k] = q.face
        bary_out[k] = bary
        offset_out[k] = xl - cl

    @wp.kernel(module="unique", enable_backward=False)
    def tie_step(dst: wp.array(dtype=State), ids: wp.array(dtype=wp.int32), walls: wp.array(dtype=wp.int32),
                 faces: wp.array(dtype=wp.int32), bary: wp.array(dtype=V), offset: wp.array(dtype=V),
                 mesh_ids: wp.array(dtype=wp.uint64), poses: wp.array(dtype=Pose), prms: wp.array(dtype=WallParams),
                 status: wp.array(dtype=wp.int32), xref: wp.array(dtype=V), half_skin_sq: F):
        # *CONTACT_CONSTRAINT_NODES_TO_SURFACE: the sphere follows its point of the wall
        k = wp.tid()
        if status[Status.HALT] != 0:
            return
        w = walls[k]
        mid = mesh_ids[w]
        pose = poses[w]
        f = faces[k]
        b = bary[k]
        i0, i1, i2, a, bb, c = tri(mid, f)
        cl = b[0] * a + b[1] * bb + b[2] * c
        x = to_world(pose, cl + offset[k])
        v = pose.vel + wp.cross(pose.omega, x - pose.center - pose.shift)
        if prms[w].deform != 0:
            v = (b[0] * V(wp.mesh_get_velocity(mid, 3 * f + 0)) + b[1] * V(wp.mesh_get_velocity(mid, 3 * f + 1))
                 + b[2] * V(wp.mesh_get_velocity(mid, 3 * f + 2)))
        i = ids[k]
        s = dst[i]
        s.x = x
        s.v = v
        if wp.static(rot):
            s.w = pose.omega
        dst[i] = s
        moved = x - xref[i]
        if wp.dot(moved, moved) > half_skin_sq:
            status[Status.REBUILD] = 1  # safe mode, as for integrated spheres

    out = SimpleNamespace()
    out.update_motion = update_motion
    out.wall_moved = wall_moved
    out.tie_setup = tie_setup
    out.tie_step = tie_step
    out.near = near
    out.finalize_near = finalize_near
    out.contacts = contacts
    out.contacts_loop = contacts_loop
    out.sum_copies = sum_copies
    out.contacts_stream = contacts_stream
    out.sum_stream = sum_stream
    out.gather_count = contacts_kernel(1)
    out.gather_fill = contacts_kernel(2)
    out.Rec = Rec
    out.types = wt
    return out
