r"""Device kernels of the particle pool: injection and active-region retirement.

The pool holds ``capacity`` slots. A slot is *active* (no flag), *frozen*
(``ParticleFlags.FROZEN``: it keeps its properties for output, stays where it is and takes
no part in contact search) or *free* (``ParticleFlags.FREE``, radius 0). Free slots are on a stack; slots retired at a list rebuild wait on a
*pending* stack until the next rebuild, so that no new sphere can inherit the contact
history of the sphere that had its slot (the lists built in between no longer hold it).

Everything runs on the device inside the step loop (capturable in a CUDA graph); the
host only reads counters.

**Injection** (``*DEFINE_DE_INJECTION``). The rectangle is divided into cells of pitch at
least ``2.1 r_max``. The k-th sphere of a source has its radius and its jitter inside a
cell from a counter-based random stream ``rand_init(seed, k)``: uniform in
``[r_min, r_max]`` or a Gaussian truncated to it (by resampling). Before every step one
thread walks the cells round-robin and places spheres while the injected mass lags the
target ``RMASS (min(t, TEND) - TBEG)`` by at least half the next sphere's mass, so the
injected mass follows the target within about one sphere's mass. A cell is skipped unless
the new sphere keeps a gap of at least the list skin to every existing sphere (hash-grid
query of the last build, distances from the current positions; brute force over the
spheres injected since that build). That gap keeps the lists valid without a rebuild:
the new sphere enters them at the next rebuild, which safe mode triggers before anything
can close a gap of one skin (the new sphere's reference position is where it was
placed). A sphere placed within one list skin of a plane requests a list rebuild before
the step's forces (plane contacts are entries of the pair rows). Its mesh-wall candidate cache is marked stale, so it queries the wall BVH every
step until then. Spheres of one pass sit in distinct cells and cannot touch.

**Retirement** (``*DEFINE_DE_ACTIVE_REGION``). At every list rebuild, before the lists
are built, a sphere whose centre lies outside the box plus margins is deleted (slot to
pending) or frozen. It is then in no contact list. Every feature then clears the freed slots'
per-sphere state (``Feature.reset_slots``: bonds break, orientations reset).
"""


from functools import lru_cache
from types import SimpleNamespace

import warp as wp

from ..neighbors import Status, make_cell_functions
from ..interactions.law import law_functions
from ..particles import ParticleFlags, ParticleTypes, make_struct

__all__ = ["Counter", "make_pool_kernels", "source_structs"]


class Counter:
    """Indices into the pool's int32 counter array."""

    FREE = 0  # free slots on the stack
    PENDING = 1  # slots retired at the last rebuild (free from the next one)
    ACTIVE = 2  # active spheres
    NEXT_ID = 3  # the id the next new sphere gets
    FROZEN = 4  # frozen spheres
    RECENT = 5  # spheres injected since the last list build (their slots in ``recent``)
    SIZE = 8


@lru_cache(maxsize=None)
def source_structs(F):
    V = wp.types.vector(3, F)
    tag = "f32" if F is wp.float32 else "f64"
    s = SimpleNamespace()
    s.Source = make_struct(f"Source_{tag}", {
        "center": V, "u": V, "v": V, "vel": V,
        "nu": wp.int32, "nv": wp.int32, "pu": F, "pv": F, "xl": F, "yl": F,
        "rate": wp.float64, "t_begin": wp.float64, "t_end": wp.float64,
        "rmin": F, "rmax": F, "gauss": wp.int32, "mean": F, "sigma": F, "seed": wp.int32,
        "rho": F, "m_max": wp.float64, "mat": wp.int32,  # mat: the material (part) index
    })
    s.SourceState = make_struct("SourceState", {
        "injected": wp.float64,  # mass injected so far [mass]
        "drawn": wp.int32,  # spheres injected so far (index of the next one's random stream)
        "cursor": wp.int32,  # next cell to try
        "last_try": wp.int32,  # step of the last rebuild request
    })
    return s


@lru_cache(maxsize=None)
def make_pool_kernels(types: ParticleTypes, hist_type, n_planes: int, wall_hist_type,
                      wall_slots: int, has_walls: bool = False, law=None, parts: bool = False):
    """Kernels ``inject`` (before each step), ``recycle`` and ``retire`` (at list rebuilds)."""
    F = types.F
    V = types.V
    State = types.State
    Props = types.Props
    rot = types.rotational
    st = source_structs(F)
    lf = law_functions(types, law)  # the law fills a new sphere's material fields (init_sphere)
    Row = lf.Row
    Source, SourceState = st.Source, st.SourceState
    H = hist_type
    WH = wall_hist_type if wall_hist_type is not None else wp.int32
    walls = wall_hist_type is not None
    zero = F(0.0)
    cells = make_cell_functions(F)
    Grid = cells.Grid
    four_thirds_pi = wp.float64(4.18879020478639)

    @wp.func
    def draw_radius(d: Source, k: int):
        rng = wp.rand_init(d.seed, k)
        r = d.rmin + (d.rmax - d.rmin) * F(wp.randf(rng))
        if d.gauss != 0:
            r = d.mean + d.sigma * F(wp.randn(rng))
            tries = int(0)
            while (r < d.rmin or r > d.rmax) and tries < 64:
                r = d.mean + d.sigma * F(wp.randn(rng))
                tries += 1
            r = wp.clamp(r, d.rmin, d.rmax)
        ju = F(wp.randf(rng)) - F(0.5)
        jv = F(wp.randf(rng)) - F(0.5)
        return r, ju, jv

    @wp.kernel(module="unique", enable_backward=False)
    def inject(
        status: wp.array(dtype=wp.int32), dt: wp.float64, n_src: int, defs: wp.array(dtype=Source),
        states: wp.array(dtype=SourceState), grid: Grid, state: wp.array(dtype=State),
        props: wp.array(dtype=Props), ids: wp.array(dtype=wp.int32), mats: wp.array(dtype=wp.int32),
        rows: wp.array(dtype=Row), counters: wp.array(dtype=wp.int32),
        free: wp.array(dtype=wp.int32), recent: wp.array(dtype=wp.int32), xref: wp.array(dtype=V), r_max: F,
        skin: F, plane_p: wp.array(dtype=V), plane_n: wp.array(dtype=V), wall_hist: wp.array(dtype=WH), wall_mask: wp.array(dtype=wp.int32),
        wall_ncand: wp.array(dtype=wp.int32), wall_near: wp.array(dtype=wp.int32), wall_near_count: wp.array(dtype=wp.int32),
    ):
        # one thread, before every step
        if status[Status.HALT] != 0:
            return
        top = counters[Counter.FREE]
        n_recent = counters[Counter.RECENT]
        t = wp.float64(status[Status.STEPS] - 1) * dt
        for s in range(n_src):
            d = defs[s]
            q = states[s]
            if t >= d.t_begin:
                target = d.rate * (wp.min(t, d.t_end) - d.t_begin)
                ncell = d.nu * d.nv
                tried = int(0)
                while tried < ncell:
                    r, ju, jv = draw_radius(d, q.drawn)
                    m = wp.float64(d.rho) * four_thirds_pi * wp.float64(r) * wp.float64(r) * wp.float64(r)
                    if q.injected + wp.float64(0.5) * m > target:
                        break
                    cell = q.cursor % ncell
                    q.cursor = (q.cursor + 1) % ncell
                    tried += 1
                    iu = cell % d.nu
                    iv = cell / d.nu
                    # jitter inside the cell, keeping the sphere inside it
                    fu = (F(iu) + F(0.5)) * d.pu - F(0.5) * d.xl + ju * (d.pu - F(2.0) * r)
                    fv = (F(iv) + F(0.5)) * d.pv - F(0.5) * d.yl + jv * (d.pv - F(2.0) * r)
                    pos = d.center + fu * d.u + fv * d.v
                    # a gap of one list skin to every sphere (see the module notes)
                    blocked = bool(False)
                    for qb in range(27):
                        if not blocked:
                            b = cells.bucket(grid, pos, qb)
                            b0 = grid.start[b]
                            for e in range(grid.counts[b]):
                                j = grid.bins[b0 + e]
                                rj = props[j].radius  # free slots 0; frozen spheres are obstacles too
                                if rj > zero:
                                    dd = pos - state[j].x
                                    if wp.dot(dd, dd) < (r + rj + skin) * (r + rj + skin):
                                        blocked = True
                    for k in range(n_recent):
                        if not blocked:
                            jr = recent[k]
                            dd = pos - state[jr].x
                            reach = r + props[jr].radius + skin
                            if wp.dot(dd, dd) < reach * reach:
                                blocked = True
                    if blocked:
                        continue
                    if n_recent >= recent.shape[0]:
                        status[Status.REBUILD] = 1  # too many since the last build: rebuild first
                        break
                    if top == 0:
                        status[Status.POOL] = 1  # the host warns: capacity too small
                        break
                    top -= 1
                    slot = free[top]
                    ns = State()
                    ns.x = pos
                    ns.v = d.vel
                    state[slot] = ns
                    xref[slot] = pos
                    recent[n_recent] = slot
                    n_recent += 1
                    mf = F(m)
                    np_ = Props()
                    np_.radius = r
                    np_.inv_mass = F(1.0) / mf
                    if wp.static(rot):
                        np_.inv_inertia = F(1.0) / (F(0.4) * mf * r * r)
                    np_ = lf.init_sphere(np_, r, rows[d.mat])
                    if wp.static(parts):
                        np_.part = d.mat
                    props[slot] = np_
                    ids[slot] = counters[Counter.NEXT_ID]
                    mats[slot] = d.mat
                    counters[Counter.NEXT_ID] = counters[Counter.NEXT_ID] + 1
                    counters[Counter.ACTIVE] = counters[Counter.ACTIVE] + 1
                    for pl in range(wp.static(n_planes)):
                        # plane contacts live in the pair rows: one near a plane needs its row now
                        if wp.dot(pos - plane_p[pl], plane_n[pl]) < r + skin:
                            status[Status.REBUILD] = 1
                    if wp.static(walls):
                        for ws in range(wp.static(wall_slots)):
                            h = WH()
                            h.wall = -1
                            wall_hist[slot * wp.static(wall_slots) + ws] = h
                    if wp.static(has_walls):
                        wall_mask[slot] = -1  # every wall
                        wall_ncand[slot] = -1  # stale cache: BVH query until the next rebuild
                        wall_near[wall_near_count[0]] = slot  # examined by the wall kernel from now
                        wall_near_count[0] = wall_near_count[0] + 1
                    q.injected = q.injected + m
                    q.drawn = q.drawn + 1
            states[s] = q
        counters[Counter.FREE] = top
        counters[Counter.RECENT] = n_recent

    @wp.kernel(module="unique", enable_backward=False)
    def recycle(counters: wp.array(dtype=wp.int32), free: wp.array(dtype=wp.int32),
                pending: wp.array(dtype=wp.int32)):
        # one thread, first in a list rebuild: slots retired at the previous rebuild become free
        # (the lists built since hold none of them); the new build will hold the recent spheres
        top = counters[Counter.FREE]
        for k in range(counters[Counter.PENDING]):
            free[top] = pending[k]
            top += 1
        counters[Counter.FREE] = top
        counters[Counter.PENDING] = 0
        counters[Counter.RECENT] = 0

    @wp.func
    def park(i: int, origin: V, cell: F, dims: wp.vec3i):
        """Where free slot i waits: its own cell beyond the domain, so that free slots spread over
        the hash grid's buckets instead of crowding one."""
        a = i % dims[0]
        b = (i / dims[0]) % dims[1]
        c = (i / (dims[0] * dims[1])) % dims[2]
        return origin + cell * V(F(a), F(b), F(c))

    @wp.kernel(module="unique", enable_backward=False)
    def retire(state: wp.array(dtype=State), props: wp.array(dtype=Props), counters: wp.array(dtype=wp.int32),
               pending: wp.array(dtype=wp.int32), lo: V, hi: V, freeze: int, origin: V, cell: F, dims: wp.vec3i):
        i = wp.tid()
        p = props[i]
        if p.flags == 0 and p.radius > zero:
            x = state[i].x
            if x[0] < lo[0] or x[1] < lo[1] or x[2] < lo[2] or x[0] > hi[0] or x[1] > hi[1] or x[2] > hi[2]:
                s = state[i]
                s.v = V(zero, zero, zero)
                if wp.static(rot):
                    s.w = V(zero, zero, zero)
                state[i] = s
                if freeze != 0:
                    # frozen: kept with its properties for output; no motion, no contact search
                    p.flags = wp.static(int(ParticleFlags.FROZEN))
                    wp.atomic_add(counters, Counter.FROZEN, 1)
                else:
                    p.radius = zero
                    p.inv_mass = zero
                    if wp.static(rot):
                        p.inv_inertia = zero
                    p.flags = wp.static(int(ParticleFlags.FREE))
                    s.x = park(i, origin, cell, dims)
                    state[i] = s
                    k = wp.atomic_add(counters, Counter.PENDING, 1)
                    pending[k] = i
                props[i] = p
                wp.atomic_add(counters, Counter.ACTIVE, -1)

    out = SimpleNamespace()
    out.inject = inject
    out.park = park
    out.recycle = recycle
    out.retire = retire
    return out
