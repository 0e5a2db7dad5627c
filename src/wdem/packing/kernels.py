"""Warp kernels of the sphere packers (float32, coordinates relative to the mesh's
bounding-box centre so that rounding stays near 1e-7 of the body size).

Signed distance
    ``s(x) = -sign * |x - c(x)|`` with ``c(x)`` the closest point on the triangle mesh
    and the sign from the generalised winding number
    (:func:`warp.mesh_query_point_sign_winding_number`; the pseudo-normal sign of
    :func:`warp.mesh_query_point_sign_normal` is cheaper but misjudges points that are
    equally far from many faces, such as the centre of a torus' hole);
    **positive inside**, as in ``trimesh.proximity.signed_distance`` [length].

Candidate lists (Verlet lists)
    Built from Warp's hash grid: sphere ``i``'s row holds every ``j`` with
    ``|x_i - x_j| < a_i + a_j + skin``. While no sphere has moved more than
    ``skin / 2`` since the build, no pair outside a row can have come into contact; the
    sweep reports the largest drift and the host rebuilds the rows when it passes that.
    (A stale row would only slow the relaxation: overlaps are measured on the hash grid.)

Relaxation sweep (Jacobi: every sphere reads the old positions, writes new ones)
    Sphere ``i`` of radius ``a_i = scale * r_i`` (``scale = 1 + p``, a small padding
    that aims the spheres slightly apart) moves by

        dx_i = omega * [ sum_j w_ij d_ij n_ij  +  d_w n_w ]  +  beta * dx_i(previous)

    with ``d_ij = a_i + a_j - |x_i - x_j|`` (> 0: overlap), ``n_ij`` the unit vector
    from ``j`` to ``i`` and ``w_ij = a_j^3 / (a_i^3 + a_j^3)`` (the lighter sphere
    moves more, so a lone pair is exactly separated at ``omega = 1``). The wall term
    ``d_w = a_i - s(x_i)`` (> 0: the sphere pokes through the surface) pushes along the
    inward normal ``n_w`` (from the closest surface point towards the centre, or
    back towards the surface for a centre outside). Without the last term this is
    gradient descent on the penalty energy ``E = 1/2 sum d^2``; the momentum term
    ``beta`` is kept only while it points along the current push
    (``dx_prev . push > 0``), a per-sphere restart.

Wall-distance cache
    A mesh query costs far more than a neighbour scan, so each sphere keeps the signed
    distance ``s_k`` it had at its last query and where it was (``x_k``). Since
    ``s`` is 1-Lipschitz, ``s(x) >= s_k - |x - x_k|``; while that bound exceeds the
    radius plus a margin ``m`` the sphere cannot touch the wall and the query is
    skipped. Otherwise the sweep asks only for faces within ``a_i + 3m`` (pseudo-normal
    sign, cheap and reliable near the surface); if there is none and the sphere was
    inside and has moved less than ``a_i + 3m``, it is still inside at a depth of at
    least ``a_i + 3m`` (and skips the next queries until it has moved ``2m``); if not,
    a full winding-number query decides. A sphere that has moved less than ``creep a_i``
    since a query that found the surface uses that query's tangent plane,
    ``s(x) ~ s_k + n_k . (x - x_k)`` (exact while the closest point stays on the same
    face); the figures it reports are then estimates, which the caller confirms with
    :func:`measure` (full queries) before it stops.

Reductions
    The sweep reports, with one atomic per quantity and a plain read first so that most
    threads skip it (on a GPU reduced over each block of threads first), the largest drift
    since the list build, the deepest overlap and protrusion of the positions it read, and
    the count of spheres over given bounds.
"""

from __future__ import annotations

import warp as wp

wp.set_module_options({"enable_backward": False})  # no gradients: half the code to compile

__all__ = [
    "signed_distance",
    "count_neighbors",
    "fill_neighbors",
    "relax_step",
    "measure",
    "offenders",
]


@wp.func
def _query(mesh: wp.uint64, x: wp.vec3, far: float):
    """Signed distance (positive inside) and inward unit normal at ``x``."""
    q = wp.mesh_query_point_sign_winding_number(mesh, x, far)
    s = -far
    n = wp.vec3(0.0, 0.0, 0.0)
    if q.result:
        c = wp.mesh_eval_position(mesh, q.face, q.u, q.v)
        d = x - c
        dist = wp.length(d)
        s = -q.sign * dist
        if dist > 1.0e-9:
            # from the surface towards x inside, from x back to the surface outside
            n = -q.sign * d / dist
        else:
            n = -wp.mesh_eval_face_normal(mesh, q.face)
    return s, n


@wp.func
def _query_near(mesh: wp.uint64, x: wp.vec3, reach: float):
    """Like :func:`_query` within ``reach`` of the surface only, with the cheaper
    pseudo-normal sign (reliable this close to the surface); ``found`` is False (and
    the distance unknown) when no face lies within ``reach``."""
    q = wp.mesh_query_point_sign_normal(mesh, x, reach)
    s = float(0.0)
    n = wp.vec3(0.0, 0.0, 0.0)
    if q.result:
        c = wp.mesh_eval_position(mesh, q.face, q.u, q.v)
        d = x - c
        dist = wp.length(d)
        s = -q.sign * dist
        if dist > 1.0e-9:
            n = -q.sign * d / dist
        else:
            n = -wp.mesh_eval_face_normal(mesh, q.face)
    return s, n, q.result


@wp.kernel
def signed_distance(mesh: wp.uint64, x: wp.array(dtype=wp.vec3), far: float, out: wp.array(dtype=float)):
    """``out[i] = s(x[i])`` [length], positive inside; ``-far`` if no face lies within ``far``."""
    i = wp.tid()
    s, n = _query(mesh, x[i], far)
    out[i] = s


@wp.kernel
def count_neighbors(
    grid: wp.uint64,
    x: wp.array(dtype=wp.vec3),
    r: wp.array(dtype=float),
    scale: float,
    skin: float,
    reach: float,
    cnt: wp.array(dtype=wp.int32),
):
    """``cnt[i]``: spheres ``j != i`` with ``|x_i - x_j| < scale (r_i + r_j) + skin``
    (``reach`` = ``2 scale r_max + skin``, the hash-grid query radius)."""
    i = wp.tid()
    xi = x[i]
    ai = scale * r[i]
    c = int(0)
    query = wp.hash_grid_query(grid, xi, reach)
    j = int(0)
    while wp.hash_grid_query_next(query, j):
        if j != i:
            lim = ai + scale * r[j] + skin
            d = xi - x[j]
            if wp.dot(d, d) < lim * lim:
                c += 1
    cnt[i] = c


@wp.kernel
def fill_neighbors(
    grid: wp.uint64,
    x: wp.array(dtype=wp.vec3),
    r: wp.array(dtype=float),
    scale: float,
    skin: float,
    reach: float,
    off: wp.array(dtype=wp.int32),
    nbr: wp.array(dtype=wp.int32),
    x_ref: wp.array(dtype=wp.vec3),
):
    """Write the candidates counted by :func:`count_neighbors` to ``nbr[off[i]:]``
    and remember the positions of this build in ``x_ref``."""
    i = wp.tid()
    xi = x[i]
    ai = scale * r[i]
    k = off[i]
    query = wp.hash_grid_query(grid, xi, reach)
    j = int(0)
    while wp.hash_grid_query_next(query, j):
        if j != i:
            lim = ai + scale * r[j] + skin
            d = xi - x[j]
            if wp.dot(d, d) < lim * lim:
                nbr[k] = j
                k += 1
    x_ref[i] = xi


NONE = wp.constant(-1.0e30)  # a reduction's neutral value (stats start there)


@wp.struct
class Sweep:
    """The inputs of a relaxation sweep (:func:`relax_step`): the mesh, the positions read
    (``x``) and written (``x_out``), radii, the candidate rows ``nbr[off[i] : off[i] + cnt[i]]``
    built at ``x_ref``, ``scale`` = ``1 + p``, the step ``omega`` and momentum ``beta``, the far
    query distance and the wall cache's slack ``margin`` [length], the cache itself (``wall_s``,
    ``wall_x``, ``wall_n``), the tangent-plane ``creep`` share, the bounds a sphere is counted
    over (``bad_overlap``, ``bad_protrusion``) and the previous displacements ``vel``."""

    mesh: wp.uint64
    x: wp.array(dtype=wp.vec3)
    r: wp.array(dtype=float)
    off: wp.array(dtype=wp.int32)
    cnt: wp.array(dtype=wp.int32)
    nbr: wp.array(dtype=wp.int32)
    x_ref: wp.array(dtype=wp.vec3)
    scale: float
    omega: float
    beta: float
    far: float
    margin: float
    wall_s: wp.array(dtype=float)
    wall_x: wp.array(dtype=wp.vec3)
    wall_n: wp.array(dtype=wp.vec3)
    creep: float
    bad_overlap: float
    bad_protrusion: float
    vel: wp.array(dtype=wp.vec3)
    x_out: wp.array(dtype=wp.vec3)


@wp.func
def relax_sphere(i: int, a: Sweep):
    """Sphere ``i``'s move in a sweep (see :func:`relax_step`): writes its new position,
    displacement and wall cache; returns (its distance from the list's build position, its
    deepest overlap in contact or ``NONE``, its protrusion or ``NONE``, 1 if it is over a
    bound else 0), the values the sweep reduces."""
    x, r, off, cnt, nbr, x_ref, vel, x_out = a.x, a.r, a.off, a.cnt, a.nbr, a.x_ref, a.vel, a.x_out
    wall_s, wall_x, wall_n, mesh = a.wall_s, a.wall_x, a.wall_n, a.mesh
    scale, omega, beta, far, margin, creep = a.scale, a.omega, a.beta, a.far, a.margin, a.creep
    bad_overlap, bad_protrusion = a.bad_overlap, a.bad_protrusion
    xi = x[i]
    ri = r[i]
    ai = scale * ri
    ai3 = ai * ai * ai
    dx = wp.vec3(0.0, 0.0, 0.0)
    worst = float(-1.0)
    pr = float(NONE)
    bad = bool(False)
    start = off[i]
    for k in range(start, start + cnt[i]):
        j = nbr[k]
        rj = r[j]
        aj = scale * rj
        d = xi - x[j]
        contact = ai + aj
        dist2 = wp.dot(d, d)
        if dist2 < contact * contact:
            dist = wp.sqrt(dist2)
            n = wp.vec3(0.0, 0.0, 1.0)
            if dist > 1.0e-9 * contact:
                n = d / dist
            elif j < i:
                n = wp.vec3(0.0, 0.0, -1.0)
            aj3 = aj * aj * aj
            dx += (contact - dist) * aj3 / (ai3 + aj3) * n
            worst = wp.max(worst, (ri + rj - dist) / wp.min(ri, rj))
    # wall: query again only if the cached bound cannot exclude contact
    moved = wp.length(xi - wall_x[i])
    if wall_s[i] - moved < ai + margin:
        s = float(0.0)
        nw = wall_n[i]
        if moved < creep * ai and wp.length_sq(nw) > 0.0:
            # barely moved since a query that found the surface: its tangent plane
            s = wall_s[i] + wp.dot(nw, xi - wall_x[i])
        else:
            reach_w = ai + 3.0 * margin
            found = bool(False)
            s, nw, found = _query_near(mesh, xi, reach_w)
            if not found:
                nw = wp.vec3(0.0, 0.0, 0.0)
                if wall_s[i] > 0.0 and moved < reach_w:
                    # was inside, and no surface point on the way (it would lie within reach_w)
                    s = reach_w
                else:
                    s, nw = _query(mesh, xi, far)
            wall_s[i] = s
            wall_x[i] = xi
            wall_n[i] = nw
        if s < ai:
            dx += (ai - s) * nw
        if s < ri:
            pr = (ri - s) / ri
            if pr > bad_protrusion:
                bad = True
    # heavy-ball momentum, dropped where it opposes the current push
    step = omega * dx
    v = vel[i]
    if wp.dot(v, dx) > 0.0:
        step = step + beta * v
    vel[i] = step
    xn = xi + step
    x_out[i] = xn
    if worst <= -1.0:
        worst = NONE  # (no pair in contact)
    over = float(0.0)
    if bad or worst > bad_overlap:
        over = 1.0
    return wp.vec4(wp.length(xn - x_ref[i]), worst, pr, over)


@wp.func
def reduce_into(stats: wp.array(dtype=float), q: wp.vec4):
    # a plain read first: most threads skip the atomic (a float atomic max is a CAS loop)
    for k in range(3):
        if q[k] > stats[k]:
            wp.atomic_max(stats, k, q[k])
    if q[3] > 0.0:
        wp.atomic_add(stats, 3, q[3])


@wp.kernel
def relax_step(
    a: Sweep,
    stats: wp.array(dtype=float),
    base: int,
    gate: wp.array(dtype=wp.int32),
):
    """One Jacobi sweep (see the module docstring) with the inputs ``a`` (:class:`Sweep`),
    the displacements ``a.vel`` updated. Reduced into ``stats`` (set to -1e30 before the launch):
    ``stats[0]``, the largest distance a sphere has moved since the build (the lists
    hold every contact while it is below half the skin); ``stats[1]``, the deepest
    unpadded overlap of the positions read, ``max (r_i + r_j - |x_i - x_j|) /
    min(r_i, r_j)`` over the pairs in contact at the padded radii (every pair that
    overlaps, while the lists are fresh; the value is < 0 where nothing touches);
    ``stats[2]``, the deepest protrusion ``(r_i - s(x_i)) / r_i`` among the spheres the
    wall cache cannot clear (the others lie at least ``a_i + margin`` inside). ``base``: the
    first sphere of the launch (CPU threads sweep ranges of spheres, each into its own
    ``stats``; a sphere's update reads only the previous positions, so the result does not
    depend on the split). ``gate[0] != 0``: the sweeps of this batch have stopped
    (:func:`sweep_end`), and the sweep does nothing."""
    if gate[0] != 0:
        return
    i = wp.tid() + base
    reduce_into(stats, relax_sphere(i, a))


@wp.kernel
def relax_step_blocks(
    a: Sweep,
    stats: wp.array(dtype=float),
    n: int,
    gate: wp.array(dtype=wp.int32),
):
    """:func:`relax_step` over ``n`` spheres launched in blocks (``wp.launch_tiled``, one
    thread per sphere): the four reductions are made over each block first (tile
    reductions), so one thread per block, not per sphere, meets the atomics. On a GPU the
    per-sphere float atomic max (a compare-and-swap loop on one address) made the 1e5
    spheres' sweep wait on each other. Same result: maxima and a count of whole numbers
    do not depend on the order."""
    if gate[0] != 0:
        return
    blk, lane = wp.tid()
    i = blk * wp.block_dim() + lane
    q = wp.vec4(NONE, NONE, NONE, 0.0)
    if i < n:
        q = relax_sphere(i, a)
    m0 = wp.tile_max(wp.tile(q[0]))
    m1 = wp.tile_max(wp.tile(q[1]))
    m2 = wp.tile_max(wp.tile(q[2]))
    c3 = wp.tile_sum(wp.tile(q[3]))
    if lane == 0:
        reduce_into(stats, wp.vec4(m0[0], m1[0], m2[0], c3[0]))


@wp.kernel
def sweep_end(stats: wp.array(dtype=float), half_skin: float, stop_overlap: float, stop_protrusion: float,
              allow: float, gate: wp.array(dtype=wp.int32), kept: wp.array(dtype=float)):
    """After a sweep of a batch launched without host reads (one thread): unless the batch has
    stopped, count the sweep (``gate[1]``), keep its ``stats`` in ``kept``, and stop the batch
    (``gate[0]``) at the sweep whose read positions meet the bounds (2: ``stats[1] <=
    stop_overlap`` and ``stats[2] <= stop_protrusion``, or at most ``allow`` spheres over them)
    or after a sweep that left a sphere more than ``half_skin`` from its list's build (1:
    the lists must be rebuilt), or after ``gate[2]`` sweeps (3: a graph of more sweeps than
    asked for). The sweeps after a stop return at once. ``stats`` is reset for
    the next sweep (so that a batch can be replayed as one captured graph)."""
    if gate[0] != 0:
        return
    gate[1] = gate[1] + 1
    for k in range(4):
        kept[k] = stats[k]
    if (stats[1] <= stop_overlap and stats[2] <= stop_protrusion) or stats[3] <= allow:
        gate[0] = 2
    elif stats[0] > half_skin:
        gate[0] = 1
    elif gate[1] >= gate[2]:
        gate[0] = 3
    # the next sweep's reductions start afresh
    for k in range(3):
        stats[k] = -1.0e30
    stats[3] = 0.0


@wp.kernel
def measure(
    grid: wp.uint64,
    mesh: wp.uint64,
    x: wp.array(dtype=wp.vec3),
    r: wp.array(dtype=float),
    reach: float,
    far: float,
    wall_s: wp.array(dtype=float),
    wall_x: wp.array(dtype=wp.vec3),
    wall_n: wp.array(dtype=wp.vec3),
    overlap: wp.array(dtype=float),
    protrusion: wp.array(dtype=float),
    stats: wp.array(dtype=float),
):
    """Per sphere: the deepest overlap with a neighbour as a fraction of the smaller
    radius, ``max_j (r_i + r_j - |x_i - x_j|) / min(r_i, r_j)`` over the neighbours
    closer than ``1.5 (r_i + r_j)`` (negative: a gap; -1 with no such neighbour),
    and an upper bound of the protrusion through the surface as a fraction of its
    radius, ``(r_i - s(x_i)) / r_i`` (exact where the cached bound of ``s`` is below
    ``r_i``, a bound <= 0 elsewhere; ``reach`` = ``2 r_max``). ``stats[0]``,
    ``stats[1]``: their maxima over all spheres."""
    i = wp.tid()
    xi = x[i]
    ri = r[i]
    worst = float(-1.0)
    query = wp.hash_grid_query(grid, xi, reach)
    j = int(0)
    while wp.hash_grid_query_next(query, j):
        if j != i:
            rj = r[j]
            contact = ri + rj
            d = xi - x[j]
            dist2 = wp.dot(d, d)
            if dist2 < 2.25 * contact * contact:  # near neighbours: gaps count too (negative)
                worst = wp.max(worst, (contact - wp.sqrt(dist2)) / wp.min(ri, rj))
    moved = wp.length(xi - wall_x[i])
    s = wall_s[i] - moved
    if s < ri:
        s, nw = _query(mesh, xi, far)
        wall_s[i] = s
        wall_x[i] = xi
        wall_n[i] = nw
    p = (ri - s) / ri
    overlap[i] = worst
    protrusion[i] = p
    if worst > stats[0]:  # (a plain read first, as in relax_step)
        wp.atomic_max(stats, 0, worst)
    if p > stats[1]:
        wp.atomic_max(stats, 1, p)


@wp.kernel
def offenders(
    grid: wp.uint64,
    x: wp.array(dtype=wp.vec3),
    r: wp.array(dtype=float),
    reach: float,
    overlap_tol: float,
    protrusion: wp.array(dtype=float),
    protrusion_tol: float,
    out: wp.array(dtype=wp.int32),
):
    """``out[i] = 1`` where sphere ``i`` must go so that the rest satisfy both
    tolerances: it protrudes by more than ``protrusion_tol`` of its radius, or it
    overlaps a sphere ``j > i`` (that does not protrude) by more than
    ``overlap_tol`` of the smaller radius. Each offending pair loses at least its lower
    index, so removing the flagged spheres leaves no offending pair."""
    i = wp.tid()
    out[i] = 0
    ri = r[i]
    if protrusion[i] > protrusion_tol:
        out[i] = 1
        return
    xi = x[i]
    query = wp.hash_grid_query(grid, xi, reach)
    j = int(0)
    while wp.hash_grid_query_next(query, j):
        if j > i and protrusion[j] <= protrusion_tol:
            rj = r[j]
            d = xi - x[j]
            lim = ri + rj - overlap_tol * wp.min(ri, rj)
            if wp.dot(d, d) < lim * lim:
                out[i] = 1
