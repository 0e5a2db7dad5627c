"""Device survey of a state for the health monitor (:mod:`wdem.health`).

One thread per sphere reads the state of the current step. With ``detail`` (the build-time
checks, and a run-time survey that found an overlap beyond ``limit``) it writes per sphere:

- ``ratio[i]``: the deepest overlap of sphere i, as a fraction of the smaller radius [-]:
  ``(r_i + r_j - |x_i - x_j|) / min(r_i, r_j)`` over the candidates of its neighbour row,
  ``(r_i - (x_i - p_q) . n_q) / r_i`` over the planes, ``(r_i - s) / r_i`` over the mesh walls
  (``s`` the distance to the closest point of the wall);
- ``partner[i]``: who gives that overlap: a sphere index ``j >= 0``, or ``-1 - q`` for plane
  ``q``, or ``-1 - n_planes - k`` for mesh wall ``k`` (the wall code of
  :func:`wdem.analysis.wall_code`); ``-(1 << 30)`` when sphere i touches nothing;
- ``touch[i]``: its number of contacts (pairs counted in its own row only);

and always:

- ``sums``: ``[KE, PE]`` over the moving spheres [energy], ``KE = 1/2 m v^2 + 1/2 I w^2``,
  ``PE = -m g . x``, as float64 atomic adds into ``SUM_SLOTS`` pairs of partial sums (sphere i into
  pair ``i mod SUM_SLOTS``; the host adds the pairs), as a million spheres adding into one pair of
  words queue up at it;
- ``flags``: counts and the lowest sphere index of each fault (``FLAG_*``): a centre behind a
  plane (the sphere went through it: planes push from their front side only); a centre that
  crossed a mesh wall while in contact with it (the side of the closest face, recorded at the
  previous survey, changed); a centre outside the monitored box; an overlap deeper than ``limit``
  (``FLAG_DEEP``: the host then surveys again with ``detail`` to name the deepest; otherwise a
  run-time survey writes and reads nothing per sphere).

Mesh-wall sides: bit ``k`` of ``side_known[i]`` says sphere i was in contact with mesh wall ``k``
at the last survey, with its centre on the face normal's side given by bit ``k`` of
``side_pos[i]``. Only contacts whose closest point lies inside a face (all barycentric weights
above ``1e-3``) record a side, so a sphere rolling over a shell's free edge is not taken for one
passing through it. Walls from index 31 on are not tracked.
"""

from functools import lru_cache

import warp as wp

from ..particles import ParticleTypes, particle_functions

__all__ = ["make_health_kernels", "NONE", "FLAG_BEHIND", "FLAG_CROSSED", "FLAG_OUTSIDE", "FLAG_DEEP", "FLAG_WORDS",
           "SUM_SLOTS"]

NONE = -(1 << 30)  # partner code of a sphere touching nothing
BIG = 2147483647
# flags: (count, lowest index, the wall's index) per fault
FLAG_BEHIND = 0  # centre behind a plane
FLAG_CROSSED = 3  # centre passed through a mesh wall while touching it
FLAG_OUTSIDE = 6  # centre outside the monitored box
FLAG_DEEP = 9  # an overlap deeper than the survey's limit
FLAG_WORDS = 12
SUM_SLOTS = 1024  # pairs of partial energy sums (a power of two)


@lru_cache(maxsize=None)
def make_health_kernels(types: ParticleTypes, n_planes: int, n_meshes: int, pose_type):
    """The survey kernel of one specialisation (planes and mesh walls compiled in or not)."""
    F = types.F
    V = types.V
    State = types.State
    Props = types.Props
    rot = types.rotational
    pfn = particle_functions(types)
    Pose = pose_type
    zero = F(0.0)
    one = F(1.0)
    tracked = min(n_meshes, 31)

    @wp.func
    def to_local(p: Pose, x: V):
        return wp.quat_rotate_inv(p.q, x - p.shift - p.center) + p.center

    @wp.func
    def flag(flags: wp.array(dtype=wp.int32), k: int, i: int, wall: int):
        wp.atomic_add(flags, k, 1)
        old = wp.atomic_min(flags, k + 1, i)
        if i < old:
            flags[k + 2] = wall  # the wall of the lowest index (races only between equal i: none)

    @wp.kernel(module="unique", enable_backward=False)
    def survey(
        state: wp.array(dtype=State),
        props: wp.array(dtype=Props),
        off: wp.array(dtype=wp.int32),
        cnt: wp.array(dtype=wp.int32),
        nbr: wp.array(dtype=wp.int32),
        plane_p: wp.array(dtype=V),
        plane_n: wp.array(dtype=V),
        mesh_ids: wp.array(dtype=wp.uint64),
        poses: wp.array(dtype=Pose),
        side_known: wp.array(dtype=wp.int32),
        side_pos: wp.array(dtype=wp.int32),
        lo: V,
        hi: V,
        gravity: V,
        ratio: wp.array(dtype=F),
        partner: wp.array(dtype=wp.int32),
        touch: wp.array(dtype=wp.int32),
        sums: wp.array(dtype=wp.float64),
        flags: wp.array(dtype=wp.int32),
        stride: int,
        limit: F,
        detail: int,
    ):
        # (stride: the pair rows' entry stride, wdem.neighbors "Sliced rows"; detail: write the per-sphere
        # ratio, partner and touch, else they are one-element placeholders)
        i = wp.tid()
        p = props[i]
        if detail != 0:
            ratio[i] = zero
            partner[i] = NONE
            touch[i] = 0
        if not pfn.moves(p):
            return  # fixed spheres and free pool slots
        s = state[i]
        xi = s.x
        ri = p.radius
        worst = zero
        who = int(NONE)
        n_touch = int(0)
        n = state.shape[0]
        start = off[i]
        for k in range(start, start + cnt[i] * stride, stride):
            j = nbr[k]
            if j < n:  # plane entries (j >= N) are measured below
                rj = props[j].radius
                d = ri + rj - wp.length(xi - state[j].x)
                if d > zero:
                    n_touch += 1
                    q = d / wp.min(ri, rj)
                    if q > worst:
                        worst = q
                        who = j
        for q in range(wp.static(n_planes)):
            h = wp.dot(xi - plane_p[q], plane_n[q])
            d = ri - h
            if d > zero:
                n_touch += 1
                if d / ri > worst:
                    worst = d / ri
                    who = -1 - q
            if h < zero:
                flag(flags, FLAG_BEHIND, i, q)
        if wp.static(n_meshes > 0):
            known = side_known[i]
            pos = side_pos[i]
            new_known = int(0)
            new_pos = int(0)
            for m in range(wp.static(n_meshes)):
                mid = mesh_ids[m]
                xl = to_local(poses[m], xi)
                qr = wp.mesh_query_point_no_sign(mid, wp.vec3f(xl), wp.float32(ri))
                if qr.result:
                    cp = V(wp.mesh_eval_position(mid, qr.face, qr.u, qr.v))
                    dist = wp.length(xl - cp)
                    d = ri - dist
                    if d > zero:
                        n_touch += 1
                        if d / ri > worst:
                            worst = d / ri
                            who = -1 - wp.static(n_planes) - m
                        w3 = one - F(qr.u) - F(qr.v)
                        if m < wp.static(tracked) and F(qr.u) > F(1e-3) and F(qr.v) > F(1e-3) and w3 > F(1e-3):
                            nf = V(wp.mesh_eval_face_normal(mid, qr.face))
                            bit = int(1) << m
                            above = int(0)
                            if wp.dot(xl - cp, nf) > zero:
                                above = bit
                            new_known = new_known | bit
                            new_pos = new_pos | above
                            if (known & bit) != 0 and (pos & bit) != above:
                                flag(flags, FLAG_CROSSED, i, m)
            side_known[i] = new_known
            side_pos[i] = new_pos
        if detail != 0:
            ratio[i] = worst
            partner[i] = who
            touch[i] = n_touch
        if worst > limit:
            flag(flags, FLAG_DEEP, i, 0)
        outside = False
        for a in range(3):
            if xi[a] < lo[a] or xi[a] > hi[a]:
                outside = True
        if outside:
            flag(flags, FLAG_OUTSIDE, i, 0)
        m_i = one / p.inv_mass
        ke = F(0.5) * m_i * wp.dot(s.v, s.v)
        if wp.static(rot):
            if p.inv_inertia > zero:
                ke += F(0.5) * wp.dot(s.w, s.w) / p.inv_inertia
        k = 2 * (i & wp.static(SUM_SLOTS - 1))
        wp.atomic_add(sums, k, wp.float64(ke))
        wp.atomic_add(sums, k + 1, wp.float64(-m_i * wp.dot(gravity, xi)))

    return survey
