"""Candidate-pair lists from a binned cell grid, with contact history carried across rebuilds.

Cell grid (:func:`cell_grid_type`): space is cut into cubic cells of width ``2 r_max +
skin``, hashed (wrapped) onto ``dims`` buckets. The bins are compact, bucket by bucket: bucket b's
spheres are ``bins[start[b] : start[b] + counts[b]]``, so the bins take one slot per sphere and
no bucket can overflow. Binning is three kernels of atomic increments, with no sort and no
temporary memory, which lets them run inside a CUDA graph's conditional node: the spheres are
counted per bucket (``bin_count``), each run of ``BIN_CHUNK`` buckets takes its share of the
bins from a running total (``bin_starts``; the runs' order, like the order of a bucket's spheres,
is not deterministic on the GPU: only which spheres a bucket holds matters, as the rows are sorted
below), and each sphere writes itself into its bucket's share (``bin_scatter``). Against
fixed-capacity buckets (up to ``cap`` spheres each, JAX-MD style) the grid takes 4 B per sphere and
8 B per bucket instead of ``4 (cap + 1)`` B per bucket: 8.9 B per sphere instead of 22 for the 1M
settled bed of ``benchmarks/throughput.py`` (0.61 buckets per sphere, cap 8), and no full bucket
halts a build to be grown and redone. A sphere's candidates lie in the 27 buckets around its cell.

Layout (rows in one fixed-capacity buffer, JAX-MD style, with an overflow flag): sphere i's row of
candidate neighbours ``j`` is ``nbr[off[i] : off[i] + cnt[i]]``. Full lists (CUDA): every
contact appears twice, once in each sphere's row (directed pairs), so the force pass is
a per-sphere gather with no atomics; rows of fixed spheres are empty. Half lists (CPU):
a pair is only in the row of its lower index (none if both are fixed), computed once.
``deg[i]`` counts sphere i's sphere candidates in both directions (plane entries not included);
``share[k]`` (uint8, next to the row) holds ``max(deg_i, deg_j, 1)`` for entry k in its low 7 bits, saturated at 127;
its top bit (``LIVE_MARK``) is set while the entry's contact history may be non-zero, so that the
CUDA step kernel clears the history of an entry out of contact only when there is something to clear
(the CPU's step clears it every step and leaves the bit as the list build set it).
A pair is a candidate when ``|x_i - x_j| < r_i + r_j + skin`` at build time.

Plane walls share the rows: a free sphere whose signed distance to plane ``q`` is below
``r_i + skin`` at build time (behind the plane too) has an entry for it in its
row, with that contact's history next to it. Only spheres near a plane carry plane
history (a per-sphere slot for every plane would cost 12 B per plane and sphere), and a
step evaluates only the planes a sphere is near. Plane entries are ``j = N + q`` (N spheres):
they sort after every sphere, in plane order, so a sphere sums its contacts as before planes
joined the rows (pairs, then planes in order).

Each row is sorted by ``j`` (bins fill in a nondeterministic order on the GPU; sorted rows
keep the force sums bitwise repeatable). When contact history is on, each new entry takes
the spring of the same pair in the previous list (a merge of the two rows), so contact
history survives a rebuild; new pairs start with a zero spring.

Row order (``contacts_first``, full lists without partial builds): a row lists first the spheres
it touches at the build (``|x_i - x_j| < r_i + r_j`` at the reference positions), then the
spheres apart, each part by ``j``, then its planes. A thread of the CUDA step walks its row in
order and a warp runs the contact branch for entry ``k`` if any of its threads has a contact
there: with sorted rows that is nearly every entry of the warp's longest row (about a third of a
settled bed's entries are apart, spread over the row), with contacts first about the warp's
largest contact count. The history merge of full lists takes each of the new row's (at most) two
ascending runs against both runs of the old row, so rows of either order carry their springs
over. The order is a function of the reference positions alone, so
the sums stay bitwise repeatable.

The list stays valid while no sphere has moved more than ``skin / 2`` since the
build (two spheres then closed a gap of at most ``skin``): the step kernel flags a
rebuild as soon as one has (safe mode).

Fast lists (``fast=True``, ``Scene.build(fast_skin=...)``): Verlet's rule rebuilds every list as
soon as the fastest sphere has used its half skin, so a few fast spheres (a stream falling from a
hopper's orifice, ejected spheres) rebuild all N rows every few steps. With fast lists each sphere
has a margin of its own: at a build, a free sphere faster than ``v_fast = skin / (2 T)`` gets
the margin it needs to travel for the time ``T`` at its speed, ``m_i = |v_i| T = skin / 2 + e_i``
(``margin[i] = e_i``, the extra margin, at most ``e``), every other ``m_i = skin / 2``
(``margin[i] = 0``). A
pair is a candidate when ``|x_i - x_j| < r_i + r_j + skin + e_i + e_j`` and a sphere flags a
rebuild once it has moved ``m_i``: a pair left out then still closes at most ``m_i + m_j < skin +
e_i + e_j``, so the lists are as safe as with one skin (the half-skin argument of Verlet, L. Verlet,
Phys. Rev. 159, 98 (1967), per sphere). The cell width stays ``2 r_max + skin``; a fast sphere scans
the 125 buckets within two cells (which cover its reach for ``e <= r_max + skin / 2``), and the
other spheres find the fast ones beyond their 27 buckets in a second grid (``fgrid``, cell ``2 r_max
+ skin + e``) that holds the fast spheres only. The pair grid's buckets that hold a fast sphere are
flagged at each build (``fcells``): a bucket without one is scanned at the plain reach, without reading
margins, and a fast sphere's two-cell scan skips the buckets whose cell lies beyond its reach to a slow
sphere (``r_i + r_max + skin + e_i``) unless they hold a fast sphere within the widest reach. With no
fast sphere at a build the rows are those of the plain rule, bit for bit. Fast lists may also be
switched on between two builds (``Simulation.enable_fast_lists``; on CUDA the simulation does it by
itself when its builds come often from a few fast spheres, ``Simulation.FAST_AUTO_BUILDS``): the rows
in place were built with every margin 0, which is the plain rule, so they stay valid until the next
build gives the fast spheres their margins. Switched off (``Simulation.disable_fast_lists``, or by the
simulation once most spheres are fast), the rows in place hold each sphere's candidates within its
margin, a superset of the plain rule's, so they stay valid too.

Partial builds (``partial=True``, ``Scene.build(partial_builds=True)``, full lists only): a build
rebuilds the rows of the spheres that moved and of the spheres near them, and copies the others. Each
sphere keeps the reference position ``xref[i]`` of the build that last moved it; a build takes a sphere
as moved when it is ``PARTIAL_SHARE`` of its margin ``m_i`` (the half skin plus ``e_i``) or more from its
reference, gives it its position now as the new reference (and, with fast lists, a new margin), and
marks the spheres of its old row as near it. The moved spheres' rows are counted first, marking their new
candidates as near too; then the rows of the near spheres are counted again, and every other row is
copied with its history from the previous lists (a copy of them taken first). Both counts run over
compact lists of their spheres (``moved_ids``, ``near_ids``, placed by atomic counters: a row does not
depend on the thread that builds it), so that on a GPU a warp is not held up by one sphere to rebuild
among 31 to copy. The rule is the one above
with per-sphere references, ``|X_i - X_j| < r_i + r_j + skin + e_i + e_j``, and the step still flags a
build once a sphere is ``m_i`` from ``X_i``: a pair left out closes at most ``m_i + m_j`` before the next
build, as with full builds. A copied row's pairs are those the rule gives: neither sphere of such a pair
has a new reference (a pair with a moved sphere lies in both rows, before or after, so its other sphere
is near and rebuilt). In a hopper most of the bed is at rest while the flow near the orifice rebuilds
the lists: only the flowing part's rows are rebuilt. ``Status.FULL_BUILD`` (at the start, after a
re-sort, an overflow or a restore) takes every sphere as moved, as does a fixed sphere moved from outside
(``sim.state`` written): its row is empty, so the rows holding it cannot be found from it.

Bonded scenes (``bonded=True``): a pair joined by an intact bond (:mod:`wdem.bonds`) is not a
contact candidate: the count and fill kernels scan sphere i's short bond row (:class:`BondRows`,
sorted by partner) for j. When a bond breaks the bond kernel sets REBUILD, and the pair returns to
the lists at the next build. Other scenes pass empty rows and compile without the test.

Sliced rows (``row_stride`` S > 1, ``Simulation.ROW_SLICE``, opt-in; full lists without partial
builds): the rows of S consecutive spheres share one block of slots, S times as wide as
their longest row, and entry e of sphere i lies at ``off[i] + e S`` (``off[i]`` = the block's base +
``i mod S``; blocks placed by an atomic counter, one per slice). A thread of the CUDA step walks its own
row, so with rows in consecutive slots a warp's load of its threads' e-th entries touches 32 scattered
sectors, each of which must stay in L1 until the thread has read its other entries there; sliced, the
load reads whole sectors that are done with at once. The L1 the rows no longer hold then takes more
resident warps (the step kernel is capped at 64 registers with sliced rows): on an H100 the 1M settled
bed steps 12% faster (3.83e9 against 3.40e9 particle-steps/s), for 29 B per sphere of padding (425
against 396 B; slices of 2: 3.50e9 at 397 B). The 1M discharging hopper with fast lists, whose rows are
longer and more uneven, ran 3% slower with them (2.62e9 against 2.70e9), so they are not the default
(benchmarks/RESULTS.md). Every kernel that walks a row steps
by S; the history backup stays compact. Where a row lies does not change the sums, so the results are
bitwise those of consecutive rows (``tests/test_sliced_rows.py``).

Slices in windows (``slice_window`` W, ``Simulation.SLICE_WINDOW``, 32 by default with sliced rows): a
slice of S consecutive spheres is as wide as its longest row, and rows differ in length (a settled bed's
from 1 to 12 entries, 7.3 on average), so about a fifth of the slots were padding. The ``order_slices``
kernel ranks the spheres of each window of W consecutive ones by decreasing row count (ties by index),
and the slices are formed from that order: S spheres of about one row length. A window is at most a
CUDA warp (32 threads, 32 consecutive spheres), so a warp's load of its threads' e-th entries still
touches only the sectors of its own slices, fewer of them once its short rows have ended. On the side-30
settled bed slices of 8 take 7.89 slots per sphere for 7.30 entries in windows of 32, against 8.97
without; on an H200 the 1M bed stepped at 4.17e9 particle-steps/s in 411 B per sphere, against 4.10e9 in
426 B without windows. Wider windows would need the step's threads to take the spheres in slice order; with windows of
128 that ran 4% slower on an H200 (a warp's spheres, and their neighbours, spread over four times the
room), though it padded less (7.49 slots) and evened the warps' loop lengths.

History backup: a rebuild first copies the entries that carry contact history (a
non-zero spring, rolling spring or liquid bridge: the touching pairs and live bridges,
about 70% of a settled bed's candidates) into a compact backup, rows sorted as before;
the new rows merge their springs from it. Entries without history need no backup (their
spring is zero either way), so the backup is smaller than the lists (``Simulation``
sizes it at 75% of their capacity and grows it when it fills).

Overflow: if the rows (or the backup) need more than the capacity, nothing is written past
it, the ``OVERFLOW`` and ``HALT`` status words are set and the step counter is rolled back;
the later kernels of the rebuild leave the lists alone after a backup overflow; the host
grows the buffers and redoes the step (see ``Simulation``).
"""


from functools import lru_cache
from types import SimpleNamespace

import warp as wp

from .particles import ParticleTypes, particle_functions, make_struct

__all__ = ["BondRows", "KEEP_AT_LAUNCH", "LIVE_MARK", "PART_ALL", "PART_MOVED", "PART_NEAR", "SHARE_SATURATED", "Status", "cell_grid_type", "fast_share_kernel", "make_cell_functions", "make_neighbor_kernels"]


class Status:
    """Indices into the int32 status array shared by the pipeline's kernels."""

    REBUILD = 0  # 1: rebuild the lists before the next force pass
    HALT = 1  # 1: stop stepping (overflow or non-finite state); set only between launches
    OVERFLOW = 2  # 1: the pair list needed more than its capacity
    NEEDED = 3  # entries the last build needed
    STEPS = 4  # steps completed on the device
    NAN_INDEX = 5  # smallest index of a sphere with a non-finite state (N when none)
    BUILDS = 6  # number of list builds that fitted their buffers (one that overflowed is redone, counted once)
    POOL = 7  # 1: a source found no free slot in the particle pool (capacity too small)
    # (8: unused; it held the fullest bucket of the fixed-capacity cell grid)
    BACKUP_NEED = 9  # entries with contact history at the last rebuild (the backup's size)
    WALL_NEED = 10  # static-wall candidate triangles cached at the last rebuild (wdem.coupling.walls)
    FAST_COUNT = 11  # spheres given the wider list margin at the last build (fast lists, see the module notes)
    # (12: unused; it held the fast grid's fullest bucket)
    FULL_BUILD = 13  # 1: the next build rebuilds every row (partial builds, see the module notes); 0 once one fitted
    MOVED_COUNT = 14  # partial builds: spheres taken as moved at the last build (listed in ``moved_ids``)
    NEAR_COUNT = 15  # partial builds: the other spheres near one at the last build (listed in ``near_ids``)
    SIZE = 16


KEEP_AT_LAUNCH = -1  # make_neighbor_kernels: the count's kept candidates per sphere given at launch
# the ``part`` argument of the count (partial builds): every sphere, the moved spheres, the others near them
PART_ALL = 0
PART_MOVED = 1
PART_NEAR = 2
SHARE_SATURATED = 127  # per-entry rolling shares (the share byte's low 7 bits) at or above this are read from the degrees
LIVE_MARK = 128  # the share byte's top bit: the entry's contact history may be non-zero (wdem.step)


@wp.struct
class BondRows:
    """Per-sphere bond rows (CSR): sphere i's partners ``j[off[i] : off[i] + cnt[i]]`` sorted
    ascending, their bond ids in ``bond``, and ``broken[bond id]`` (1 once failed)."""

    off: wp.array(dtype=wp.int32)
    cnt: wp.array(dtype=wp.int32)
    j: wp.array(dtype=wp.int32)
    bond: wp.array(dtype=wp.int32)
    broken: wp.array(dtype=wp.int32)


@wp.func
def bond_intact(i: int, j: int, rows: BondRows):
    """Is there an intact bond between i and j? (scan of i's sorted bond row)"""
    found = int(0)
    start = rows.off[i]
    for k in range(start, start + rows.cnt[i]):
        jj = rows.j[k]
        if jj >= j:
            if jj == j and rows.broken[rows.bond[k]] == 0:
                found = 1
            break
    return found != 0


@wp.func
def flag_overflow(status: wp.array(dtype=wp.int32)):
    """A buffer filled during a rebuild: halt, and roll the step counter back once (the host grows
    the buffer and redoes the steps)."""
    if status[Status.OVERFLOW] == 0:
        status[Status.STEPS] = status[Status.STEPS] - 1
    status[Status.OVERFLOW] = 1
    status[Status.HALT] = 1


BIN_CHUNK = 8  # buckets per thread of bin_starts (one atomic on the running total per run)


@lru_cache(maxsize=None)
def cell_grid_type(F):
    """The cell-grid struct of one precision (see the module notes)."""
    name = f"CellGrid_{'f32' if F is wp.float32 else 'f64'}"
    return make_struct(name, {
        "bins": wp.array(dtype=wp.int32),  # bucket b's spheres: bins[start[b] : start[b] + counts[b]]
        "start": wp.array(dtype=wp.int32),  # per bucket
        "counts": wp.array(dtype=wp.int32),  # per bucket, then the bins' running total (bin_starts)
        "dims": wp.vec3i,
        "inv_cell": F,  # 1 / cell width [1/length]
    }, __name__)


@lru_cache(maxsize=None)
def make_cell_functions(F):
    """``bucket(grid, x, k)``: the k-th (0..26) bucket around position x; the binning kernels
    ``bin_count``, ``bin_starts`` and ``bin_scatter`` (see the module notes)."""
    V = wp.types.vector(3, F)
    Grid = cell_grid_type(F)

    @wp.func
    def bucket(g: Grid, x: V, k: int):
        cx = int(wp.floor(x[0] * g.inv_cell)) + (k % 3) - 1
        cy = int(wp.floor(x[1] * g.inv_cell)) + ((k / 3) % 3) - 1
        cz = int(wp.floor(x[2] * g.inv_cell)) + (k / 9) - 1
        bx = ((cx % g.dims[0]) + g.dims[0]) % g.dims[0]
        by = ((cy % g.dims[1]) + g.dims[1]) % g.dims[1]
        bz = ((cz % g.dims[2]) + g.dims[2]) % g.dims[2]
        return bx + g.dims[0] * (by + g.dims[1] * bz)

    @wp.func
    def home(g: Grid, x: V):
        """The wrapped bucket coordinates of the cell holding x (``bucket(g, x, 13)`` unflattened)."""
        cx = int(wp.floor(x[0] * g.inv_cell))
        cy = int(wp.floor(x[1] * g.inv_cell))
        cz = int(wp.floor(x[2] * g.inv_cell))
        return wp.vec3i(((cx % g.dims[0]) + g.dims[0]) % g.dims[0], ((cy % g.dims[1]) + g.dims[1]) % g.dims[1],
                        ((cz % g.dims[2]) + g.dims[2]) % g.dims[2])

    @wp.func
    def shift(c: int, q: int, n: int):
        """Bucket coordinate c (in [0, n)) moved by q - 1 (q in 0..2), wrapped: one compare, no modulo."""
        b = c + q - 1
        if b < 0:
            b += n
        elif b >= n:
            b -= n
        return b

    @wp.kernel(module="unique", enable_backward=False)
    def bin_count(xref: wp.array(dtype=V), g: Grid):
        # the spheres per bucket (counts zeroed before)
        i = wp.tid()
        wp.atomic_add(g.counts, bucket(g, xref[i], 13), 1)

    @wp.kernel(module="unique", enable_backward=False)
    def bin_starts(g: Grid):
        # each run of BIN_CHUNK buckets takes its share of the bins from the running total (the counts'
        # last word), its buckets their starts in it in order; their counts restart from 0 for bin_scatter
        t = wp.tid()
        nb = g.counts.shape[0] - 1
        b0 = t * wp.static(BIN_CHUNK)
        b1 = wp.min(b0 + wp.static(BIN_CHUNK), nb)
        total = int(0)
        for b in range(b0, b1):
            total += g.counts[b]
        if total == 0:
            return  # (empty buckets' starts are never read)
        base = wp.atomic_add(g.counts, nb, total)
        for b in range(b0, b1):
            c = g.counts[b]
            g.start[b] = base
            g.counts[b] = 0
            base += c

    @wp.kernel(module="unique", enable_backward=False)
    def bin_scatter(xref: wp.array(dtype=V), g: Grid):
        # each sphere into its bucket's share of the bins (the counts count up to their values again)
        i = wp.tid()
        b = bucket(g, xref[i], 13)
        g.bins[g.start[b] + wp.atomic_add(g.counts, b, 1)] = i

    out = SimpleNamespace()
    out.Grid = Grid
    out.bucket = bucket
    out.home = home
    out.shift = shift
    out.bin_count = bin_count
    out.bin_starts = bin_starts
    out.bin_scatter = bin_scatter
    return out


@lru_cache(maxsize=None)
def make_neighbor_kernels(types: ParticleTypes, history: bool, half: bool = False, hist_type=None,
                          bonded: bool = False, pool: bool = False, n_planes: int = 0, keep: int = 0,
                          fast: bool = False, partial: bool = False, contacts_first: bool = False,
                          unroll: int = 16, row_stride: int = 1, slice_window: int = 0):
    """Kernels that build the candidate-pair lists for one specialisation.

    ``half``: each pair only in the row of its lower index (both fixed: in none);
    otherwise in both rows (rows of fixed spheres empty). ``bonded``: intact bonded pairs
    (the trailing :class:`BondRows` argument of ``count_pairs`` and ``fill_pairs``) are no
    candidates. ``pool``: slots of a particle pool (:mod:`wdem.emitters`) that are free
    or frozen (:class:`wdem.particles.ParticleFlags`) are no candidates. ``n_planes``: plane walls whose
    entries (``N + q``) join the rows of the free spheres near them (the ``plane_p``,
    ``plane_n`` arguments). ``keep``: the count kernel also keeps up to that many sphere
    candidates per sphere (``kept[i * keep :]``, in scan order), and the fill kernel copies a
    row that fitted instead of scanning the 27 cells again (the CPU always: half a build's scan);
    0 scans twice, the ``kept`` argument then an unused placeholder. ``keep=KEEP_AT_LAUNCH``: how
    many is the kernels' ``keep_n`` argument, 0 or more (CUDA: 0 until the builds come often,
    ``ListsMixin.KEEP_BUILDS``; one compiled kernel serves both, so switching compiles nothing).
    With a fixed ``keep`` the ``keep_n`` argument is unused. ``fast``: fast lists (the module notes;
    the ``margin``, ``fgrid`` and ``e_fast`` arguments of the count and the fill, the ``classify``
    and ``bin_fast`` kernels); otherwise those arguments are unused placeholders. ``partial``: partial
    builds (the module notes; the ``moved``, ``near`` and ``part`` arguments of the count and the fill,
    the ``refresh`` kernel; full lists only); otherwise placeholders and PART_ALL. ``contacts_first``: full
    lists order each row's sphere entries in contact at the build before those apart (the module notes;
    not with half lists or partial builds). ``unroll``: Warp's ``max_unroll`` for the count and the fill (their
    bucket loops; unrolled, the CUDA kernels take 255 registers per thread with fast lists, 120 without).
    ``row_stride``: sliced rows (the module notes), entry ``e`` of sphere i's row at ``off[i] + e * row_stride``
    (full lists without partial builds); 1: each row in consecutive slots. ``slice_window``: with sliced rows,
    the slices are formed in windows of this many consecutive spheres (a multiple of ``row_stride``), each
    window's spheres taken by decreasing row count (the ``order_slices`` kernel, its ``order`` the
    ``assign_rows`` argument); 0: slices of consecutive spheres."""
    F = types.F
    V = types.V
    State = types.State
    Props = types.Props
    zero = F(0.0)
    HistV = V if hist_type is None else hist_type
    cells = make_cell_functions(F)
    Grid = cells.Grid
    bucket = cells.bucket
    home = cells.home
    shift = cells.shift
    pfn = particle_functions(types)
    at_launch = keep == KEEP_AT_LAUNCH
    if keep < 0 and not at_launch:
        raise ValueError(f"make_neighbor_kernels: keep must be >= 0 or KEEP_AT_LAUNCH, got {keep}")
    if partial and half:
        raise ValueError("make_neighbor_kernels: partial builds need full lists (half=False)")
    if contacts_first and (half or partial):
        raise ValueError("make_neighbor_kernels: contacts_first needs full lists without partial builds")
    S = int(row_stride)
    if S < 1 or (S > 1 and (half or partial)):
        raise ValueError(f"make_neighbor_kernels: row_stride must be 1, or > 1 with full lists without partial builds, "
                         f"got {row_stride}")
    W = int(slice_window)
    if W < 0 or (W > 1 and (S == 1 or W % S != 0)):
        raise ValueError(f"make_neighbor_kernels: slice_window must be 0, or a multiple of row_stride > 1, got "
                         f"{slice_window} (row_stride {row_stride})")
    W = W if W > S else 0  # (a window of one slice sorts nothing)

    @wp.func
    def kept_slots(keep_n: int):
        """Candidates the count keeps per sphere: the launch's ``keep_n``, or the fixed ``keep``."""
        if wp.static(at_launch):
            return keep_n
        return wp.static(max(keep, 0))

    @wp.func
    def candidate(i: int, j: int, free_i: bool, ri: F, xi: V, props: wp.array(dtype=Props),
                  xref: wp.array(dtype=V), r_max: F, skin: F, rows: BondRows, e_i: F, margin: wp.array(dtype=F),
                  e_max: F):
        """Does the pair (i, j) belong in sphere i's row (within reach + skin, list kind; fast lists:
        plus the extra margins e_i + e_j)? The distance is tested against the largest radius (and
        margin) first: most of the 27 cells' spheres are out of reach, and their properties are then
        never loaded. ``e_max``: the largest margin j may have (0: j is not fast, its margin is not read)."""
        wanted = j != i
        if wp.static(half):
            wanted = j > i
        result = False
        if wanted:
            d = xi - xref[j]
            dd = wp.dot(d, d)
            bound = ri + r_max + skin
            outer = bound
            if wp.static(fast):
                outer = bound + (e_i + e_max)
            if dd < outer * outer:
                ok = True
                e_ij = zero
                if wp.static(fast):
                    e_ij = e_i
                    if e_max > zero:  # (j may be fast: a fast sphere in its bucket)
                        # the pair's own margins next (a float, beside the properties' struct): most of
                        # the spheres within the widest reach are beyond this pair's
                        e_ij = e_i + margin[j]
                        reach_ij = bound + e_ij
                        ok = dd < reach_ij * reach_ij
                if ok:
                    pj = props[j]
                    if wp.static(half):
                        ok = free_i or pfn.moves(pj)
                    if wp.static(pool):
                        # free slots and frozen spheres are no candidates (ParticleFlags)
                        ok = ok and pfn.takes_part(props[i]) and pfn.takes_part(pj)
                    if ok:
                        reach = ri + pj.radius + skin
                        if wp.static(fast):
                            if e_ij > zero:
                                reach = reach + e_ij
                        result = dd < reach * reach
        if wp.static(bonded):
            if result:
                result = not bond_intact(i, j, rows)
        return result

    @wp.func
    def near_plane(q: int, free_i: bool, ri: F, xi: V, plane_p: wp.array(dtype=V), plane_n: wp.array(dtype=V),
                   skin: F, e_i: F):
        """Does plane q belong in sphere i's row (within r_i + skin + e_i, or behind it)?"""
        result = False
        if free_i and ri > zero:
            result = wp.dot(xi - plane_p[q], plane_n[q]) < ri + skin + e_i
        return result

    @wp.func
    def wrap(c: int, n: int):
        """Bucket coordinate c (within two of [0, n), n >= 5) wrapped into [0, n)."""
        b = c
        if b < 0:
            b += n
        elif b >= n:
            b -= n
        return b

    @wp.func
    def in_home_block(hc: wp.vec3i, hj: wp.vec3i, dims: wp.vec3i):
        """Is the bucket hj one of the 27 around hc (wrapped coordinates)?"""
        ok = bool(True)
        for k in range(3):
            d = hj[k] - hc[k]
            if d < 0:
                d += dims[k]
            if d > 1 and d != dims[k] - 1:
                ok = False
        return ok

    @wp.func
    def take(j: int, out: wp.array(dtype=wp.int32), o: int, c: int, cap: int, near: wp.array(dtype=wp.int32),
             mark: bool, stride: int):
        """Candidate j found: written to ``out[o + c stride]`` while the first ``cap`` fit (``mark``: its
        ``near`` flag set, partial builds); returns the new count."""
        if c < cap:
            out[o + c * stride] = j
        if wp.static(partial):
            if mark:
                near[j] = 1
        return c + 1

    @wp.func
    def axis_gap(q: int, f: F, tol: F):
        """Distance [cells] from a point at fraction f of its cell (one axis) to the cell q cells away, less
        ``tol`` (rounding), at least 0."""
        gap = zero
        if q > 0:
            gap = F(q) - f
        elif q < 0:
            gap = f - F(q) - F(1.0)
        return wp.max(gap - tol, zero)

    @wp.func
    def scan_block(i: int, free_i: bool, ri: F, xi: V, g: Grid, h: wp.vec3i, span: int, grid: Grid, hc: wp.vec3i,
                   dedupe: bool, props: wp.array(dtype=Props), xref: wp.array(dtype=V), r_max: F, skin: F,
                   rows: BondRows, e_i: F, margin: wp.array(dtype=F), e_max: F, out: wp.array(dtype=wp.int32),
                   o: int, cap: int, c: int, near: wp.array(dtype=wp.int32), mark: bool,
                   fcells: wp.array(dtype=wp.int32), stride: int):
        """Fast lists: the candidates in the span^3 buckets of grid ``g`` around its bucket ``h``
        (``dedupe``: only spheres outside the pair grid's 27 buckets around ``hc``, which the row's
        first scan has seen), appended after the ``c`` found so far; returns the new count. ``mark``: each
        candidate's ``near`` flag set (partial builds). A fast sphere's scan of the pair grid (no
        ``dedupe``) skips the buckets whose cell lies beyond its reach to a slow sphere (r_i + r_max + skin
        + e_i), unless the bucket holds a fast sphere (``fcells``) within reach of the widest margin: most of
        the outer 98 buckets."""
        lo = span / 2
        prune = not dedupe
        t = xi * g.inv_cell
        f = t - V(wp.floor(t[0]), wp.floor(t[1]), wp.floor(t[2]))
        tol = F(0.01) + F(5e-7) * (wp.abs(t[0]) + wp.abs(t[1]) + wp.abs(t[2]))
        r_slow = (ri + r_max + skin + e_i) * g.inv_cell
        r_fast = r_slow + e_max * g.inv_cell
        widest = ri + r_max + skin + e_i + e_max  # [length]
        for qz in range(span):
            bz = wrap(h[2] + qz - lo, g.dims[2])
            gz = axis_gap(qz - lo, f[2], tol)
            for qy in range(span):
                row = g.dims[0] * (wrap(h[1] + qy - lo, g.dims[1]) + g.dims[1] * bz)
                gy = axis_gap(qy - lo, f[1], tol)
                for qx in range(span):
                    b = wrap(h[0] + qx - lo, g.dims[0]) + row
                    if prune:
                        gx = axis_gap(qx - lo, f[0], tol)
                        gap2 = gx * gx + gy * gy + gz * gz
                        if gap2 >= r_slow * r_slow:
                            if fcells[b] == 0 or gap2 >= r_fast * r_fast:
                                continue
                    m = g.counts[b]
                    b0 = g.start[b]
                    e_b = e_max
                    if prune:
                        if fcells[b] == 0:
                            e_b = zero  # (no fast sphere in this bucket: no margin loads)
                    for e in range(m):
                        j = g.bins[b0 + e]
                        seen = False
                        if dedupe:
                            # the largest reach first (most of the fast grid's 27 buckets lie beyond it), then
                            # whether the pair grid's scan has seen j
                            dj = xi - xref[j]
                            seen = wp.dot(dj, dj) >= widest * widest
                            if not seen:
                                seen = in_home_block(hc, home(grid, xref[j]), grid.dims)
                        if not seen:
                            if candidate(i, j, free_i, ri, xi, props, xref, r_max, skin, rows, e_i, margin, e_b):
                                c = take(j, out, o, c, cap, near, mark, stride)
        return c

    @wp.func
    def scan_row(i: int, free_i: bool, ri: F, xi: V, grid: Grid, props: wp.array(dtype=Props),
                 xref: wp.array(dtype=V), r_max: F, skin: F, rows: BondRows, out: wp.array(dtype=wp.int32),
                 o: int, cap: int, margin: wp.array(dtype=F), fgrid: Grid, fnear: wp.array(dtype=wp.int32), e_fast: F,
                 n_fast: int, near: wp.array(dtype=wp.int32), mark: bool, fcells: wp.array(dtype=wp.int32),
                 stride: int):
        """Sphere i's sphere candidates in the 27 buckets around xi (in the order of
        bucket(grid, xi, q), q = qx + 3 qy + 9 qz): the first ``cap`` of them written to
        ``out[o + c stride]`` (c = 0, 1, ...); returns how many there are. Fast lists: a fast sphere scans
        the 125 buckets within two cells instead, the others then the fast grid's 27 buckets for fast spheres
        outside their own 27 (see the module notes). ``mark``: each candidate's ``near`` flag set (partial
        builds: the spheres near a moved one)."""
        c = int(0)
        hc = home(grid, xi)
        e_i = zero
        e_max = zero
        span = int(3)
        if wp.static(fast):
            if n_fast > 0:
                e_i = margin[i]
                e_max = e_fast
                if e_i > zero:
                    span = 5
        if span == 3:
            for qz in range(3):
                bz = shift(hc[2], qz, grid.dims[2])
                for qy in range(3):
                    row = grid.dims[0] * (shift(hc[1], qy, grid.dims[1]) + grid.dims[1] * bz)
                    for qx in range(3):
                        b = shift(hc[0], qx, grid.dims[0]) + row
                        m = grid.counts[b]
                        b0 = grid.start[b]
                        e_b = e_max
                        if wp.static(fast):
                            if e_max > zero:
                                if fcells[b] == 0:
                                    e_b = zero  # (no fast sphere in this bucket: the plain reach, no margin loads)
                        for e in range(m):
                            j = grid.bins[b0 + e]
                            if candidate(i, j, free_i, ri, xi, props, xref, r_max, skin, rows, e_i, margin, e_b):
                                c = take(j, out, o, c, cap, near, mark, stride)
        if wp.static(fast):
            if span == 5:
                # a fast sphere: every bucket within two cells (the grid has at least 5 per axis)
                c = scan_block(i, free_i, ri, xi, grid, hc, 5, grid, hc, False, props, xref, r_max, skin, rows,
                               e_i, margin, e_max, out, o, cap, c, near, mark, fcells, stride)
            elif n_fast > 0:
                # the fast spheres beyond the 27 buckets just scanned, from the fast grid, where its 27 buckets
                # around this sphere's hold any (fnear, marked by mark_fast_near)
                fc = home(fgrid, xi)
                if fnear[fc[0] + fgrid.dims[0] * (fc[1] + fgrid.dims[1] * fc[2])] != 0:
                    c = scan_block(i, free_i, ri, xi, fgrid, fc, 3, grid, hc, True, props, xref, r_max, skin, rows,
                                   e_i, margin, e_max, out, o, cap, c, near, mark, fcells, stride)
        return c

    @wp.kernel(module="unique", enable_backward=False)
    def gather_positions(state: wp.array(dtype=State), xref: wp.array(dtype=V)):
        i = wp.tid()
        xref[i] = state[i].x

    @wp.func
    def fast_margin(v: V, p: Props, v_fast_sq: F, horizon: F, half_skin: F, e_fast: F):
        """Fast lists: a free sphere faster than v_fast = half_skin / horizon at the build gets the margin
        it needs to travel ``horizon`` [time] at that speed, |v| horizon - half_skin, at most e_fast; the
        others none."""
        e = zero
        if pfn.moves(p):
            v2 = wp.dot(v, v)
            if v2 > v_fast_sq:
                e = wp.max(wp.min(e_fast, wp.sqrt(v2) * horizon - half_skin), zero)
        return e

    @wp.kernel(module="unique", enable_backward=False)
    def classify(state: wp.array(dtype=State), props: wp.array(dtype=Props), v_fast_sq: F, horizon: F,
                 half_skin: F, e_fast: F, margin: wp.array(dtype=F)):
        # fast lists: each sphere's extra margin from its speed now (fast_margin)
        i = wp.tid()
        margin[i] = fast_margin(state[i].v, props[i], v_fast_sq, horizon, half_skin, e_fast)

    @wp.kernel(module="unique", enable_backward=False)
    def refresh(state: wp.array(dtype=State), props: wp.array(dtype=Props), xref: wp.array(dtype=V),
                share: F, half_skin: F, off: wp.array(dtype=wp.int32), cnt: wp.array(dtype=wp.int32),
                nbr: wp.array(dtype=wp.int32), status: wp.array(dtype=wp.int32), moved: wp.array(dtype=wp.int32),
                near: wp.array(dtype=wp.int32), margin: wp.array(dtype=F), v_fast_sq: F, horizon: F, e_fast: F,
                moved_ids: wp.array(dtype=wp.int32)):
        # partial builds (the module notes; near and MOVED_COUNT zeroed before): a sphere at least ``share``
        # of its margin from its reference (every sphere at a full build) is moved (listed in moved_ids):
        # its position becomes its reference (fast lists: its margin is renewed), and the spheres of its row
        # (the lists before this build) are near it
        i = wp.tid()
        x = state[i].x
        d = x - xref[i]
        e = zero
        if wp.static(fast):
            e = margin[i]
        reach = share * (half_skin + e)
        if status[Status.FULL_BUILD] != 0 or wp.dot(d, d) >= reach * reach:
            moved[i] = 1
            moved_ids[wp.atomic_add(status, Status.MOVED_COUNT, 1)] = i
            xref[i] = x
            if wp.static(fast):
                margin[i] = fast_margin(state[i].v, props[i], v_fast_sq, horizon, half_skin, e_fast)
            n = xref.shape[0]
            start = off[i]
            for k in range(start, start + cnt[i]):
                j = nbr[k]
                if j < n:
                    near[j] = 1
        else:
            moved[i] = 0

    @wp.kernel(module="unique", enable_backward=False)
    def fixed_moved(state: wp.array(dtype=State), props: wp.array(dtype=Props), xref: wp.array(dtype=V), share: F,
                    half_skin: F, status: wp.array(dtype=wp.int32)):
        # partial builds: a sphere that does not move by itself (fixed) but was moved from outside makes the
        # build a full one: its row is empty (full lists), so the rows that hold it cannot be found from it
        i = wp.tid()
        if not pfn.moves(props[i]):
            d = state[i].x - xref[i]
            reach = share * half_skin
            if wp.dot(d, d) >= reach * reach:
                status[Status.FULL_BUILD] = 1

    @wp.kernel(module="unique", enable_backward=False)
    def collect_near(moved: wp.array(dtype=wp.int32), near: wp.array(dtype=wp.int32),
                     status: wp.array(dtype=wp.int32), near_ids: wp.array(dtype=wp.int32)):
        # partial builds: the spheres near a moved one, not moved themselves, into near_ids (NEAR_COUNT
        # zeroed before)
        i = wp.tid()
        if near[i] != 0 and moved[i] == 0:
            near_ids[wp.atomic_add(status, Status.NEAR_COUNT, 1)] = i

    @wp.kernel(module="unique", enable_backward=False)
    def mark_fast_near(xref: wp.array(dtype=V), margin: wp.array(dtype=F), g: Grid, fnear: wp.array(dtype=wp.int32)):
        # fast lists: mark the 27 fast-grid buckets around each fast sphere's (fnear zeroed before), so
        # that the other spheres scan the fast grid only where a fast one may be near
        i = wp.tid()
        if margin[i] > zero:
            h = home(g, xref[i])
            for qz in range(3):
                bz = shift(h[2], qz, g.dims[2])
                for qy in range(3):
                    row = g.dims[0] * (shift(h[1], qy, g.dims[1]) + g.dims[1] * bz)
                    for qx in range(3):
                        fnear[shift(h[0], qx, g.dims[0]) + row] = 1

    @wp.kernel(module="unique", enable_backward=False)
    def bin_fast(xref: wp.array(dtype=V), margin: wp.array(dtype=F), g: Grid, status: wp.array(dtype=wp.int32),
                 grid: Grid, fcells: wp.array(dtype=wp.int32)):
        # fast lists: the fast spheres counted in FAST_COUNT and per fast-grid bucket, their pair-grid
        # buckets flagged in fcells (all zeroed before); bin_starts and scatter_fast bin them
        i = wp.tid()
        if margin[i] > zero:
            wp.atomic_add(status, Status.FAST_COUNT, 1)
            fcells[bucket(grid, xref[i], 13)] = 1
            wp.atomic_add(g.counts, bucket(g, xref[i], 13), 1)

    @wp.kernel(module="unique", enable_backward=False)
    def scatter_fast(xref: wp.array(dtype=V), margin: wp.array(dtype=F), g: Grid):
        # fast lists: each fast sphere into its fast-grid bucket's share of the bins
        i = wp.tid()
        if margin[i] > zero:
            b = bucket(g, xref[i], 13)
            g.bins[g.start[b] + wp.atomic_add(g.counts, b, 1)] = i

    @wp.kernel(module="unique", enable_backward=False, module_options={"max_unroll": unroll})
    def count_pairs(
        grid: Grid,
        xref: wp.array(dtype=V),
        props: wp.array(dtype=Props),
        r_max: F,
        skin: F,
        cnt: wp.array(dtype=wp.int32),
        plane_p: wp.array(dtype=V),
        plane_n: wp.array(dtype=V),
        status: wp.array(dtype=wp.int32),
        kept: wp.array(dtype=wp.int32),
        keep_n: int,
        rows: BondRows,
        margin: wp.array(dtype=F),
        fgrid: Grid,
        fnear: wp.array(dtype=wp.int32),
        e_fast: F,
        fcells: wp.array(dtype=wp.int32),
        moved: wp.array(dtype=wp.int32),
        near: wp.array(dtype=wp.int32),
        ids: wp.array(dtype=wp.int32),
        part: int,
        base: int,
    ):
        # (margin, fgrid, fnear, e_fast: fast lists; moved, near, ids, part: partial builds, see the module
        # notes; placeholders and PART_ALL otherwise)
        i = wp.tid() + base  # (base: the first sphere of a range, CPU threads)
        mark = False
        if wp.static(partial):
            # PART_MOVED: the moved spheres' rows (ids: moved_ids), their candidates marked near; PART_NEAR:
            # the other spheres near one (ids: near_ids); a copied row keeps its count
            if part == PART_MOVED:
                if i >= status[Status.MOVED_COUNT]:
                    return
                i = ids[i]
                mark = True
            elif part == PART_NEAR:
                if i >= status[Status.NEAR_COUNT]:
                    return
                i = ids[i]
        if status[Status.OVERFLOW] != 0:
            return  # the history backup overflowed: keep the current lists
        pi = props[i]
        c = int(0)
        free_i = pfn.moves(pi)
        if free_i or wp.static(half):
            xi = xref[i]
            n_fast = int(0)
            e_i = zero
            if wp.static(fast):
                n_fast = status[Status.FAST_COUNT]
                e_i = margin[i]
            for q in range(wp.static(n_planes)):
                if near_plane(q, free_i, pi.radius, xi, plane_p, plane_n, skin, e_i):
                    c += 1
            # the sphere candidates, the first ``keep`` of them kept for the fill
            kk = kept_slots(keep_n)
            c += scan_row(i, free_i, pi.radius, xi, grid, props, xref, r_max, skin, rows, kept, i * kk, kk, margin,
                          fgrid, fnear, e_fast, n_fast, near, mark, fcells, 1)
        cnt[i] = c

    @wp.kernel(module="unique", enable_backward=False)
    def reset_word(status: wp.array(dtype=wp.int32), word: int):
        # one thread: zero a counter word (NEEDED, BACKUP_NEED) before the atomic placement
        status[word] = 0

    @wp.kernel(module="unique", enable_backward=False)
    def order_slices(cnt: wp.array(dtype=wp.int32), status: wp.array(dtype=wp.int32), order: wp.array(dtype=wp.int32)):
        # sliced rows in windows (slice_window W): sphere i's place in the slice order, its rank in its window
        # of W consecutive spheres by decreasing row count (ties by index), so that the S spheres of a slice
        # have rows of about one length (little padding)
        i = wp.tid()
        if status[Status.OVERFLOW] != 0:
            return
        n = cnt.shape[0]
        b = (i // wp.static(max(W, 1))) * wp.static(max(W, 1))
        e = wp.min(b + wp.static(max(W, 1)), n)
        c = cnt[i]
        rank = int(0)
        for u in range(b, e):
            cu = cnt[u]
            if cu > c or (cu == c and u < i):
                rank += 1
        order[b + rank] = i

    @wp.kernel(module="unique", enable_backward=False)
    def assign_rows(cnt: wp.array(dtype=wp.int32), status: wp.array(dtype=wp.int32), off: wp.array(dtype=wp.int32),
                    order: wp.array(dtype=wp.int32)):
        # rows are placed by an atomic counter (no temporary memory, so it runs inside a CUDA graph's
        # conditional node); where a row lies does not change the physics: each row's order is fixed
        # (by neighbour id; full lists: contacts first) and its sphere sums its contacts in that order,
        # so results stay bitwise deterministic
        if wp.static(S == 1):
            i = wp.tid()
            if status[Status.OVERFLOW] != 0:
                return
            off[i] = wp.atomic_add(status, Status.NEEDED, cnt[i])
        else:
            # sliced rows (launched over the slices): S spheres take S times their longest row's count,
            # the a-th of them the slots base + a + e S. The slice's spheres: consecutive ones, or with
            # windows the next S of the slice order (order_slices)
            i0 = wp.tid() * wp.static(S)
            if status[Status.OVERFLOW] != 0:
                return
            n = cnt.shape[0]
            i1 = wp.min(i0 + wp.static(S), n)
            w = int(0)
            for a in range(i0, i1):
                i = a
                if wp.static(W > 0):
                    i = order[a]
                w = wp.max(w, cnt[i])
            base = wp.atomic_add(status, Status.NEEDED, w * wp.static(S))
            for a in range(i0, i1):
                i = a
                if wp.static(W > 0):
                    i = order[a]
                off[i] = base + (a - i0)

    @wp.kernel(module="unique", enable_backward=False)
    def relay_rows(src_off: wp.array(dtype=wp.int32), cnt: wp.array(dtype=wp.int32),
                   src_nbr: wp.array(dtype=wp.int32), src_hist: wp.array(dtype=HistV),
                   off: wp.array(dtype=wp.int32), nbr: wp.array(dtype=wp.int32), hist: wp.array(dtype=HistV)):
        # rows in consecutive slots at src_off (the compact history backup) copied into the rows laid out at
        # off with this stride (sliced rows: restoring the last valid lists after an overflow, on the device)
        i = wp.tid()
        a = src_off[i]
        b = off[i]
        cap = nbr.shape[0]
        for e in range(cnt[i]):
            k = b + e * wp.static(S)
            if k < cap:
                nbr[k] = src_nbr[a + e]
                if wp.static(history):
                    hist[k] = src_hist[a + e]

    @wp.kernel(module="unique", enable_backward=False)
    def finalize_count(
        off: wp.array(dtype=wp.int32), cnt: wp.array(dtype=wp.int32), n: int, capacity: int,
        status: wp.array(dtype=wp.int32),
    ):
        total = status[Status.NEEDED]
        if total > capacity:
            flag_overflow(status)
        elif status[Status.OVERFLOW] == 0:
            # a build that fitted (one that overflowed is redone after the host grows the buffer: the count
            # does not depend on when the lists grew, e.g. ahead of an overflow at a host look)
            status[Status.BUILDS] = status[Status.BUILDS] + 1
            status[Status.FULL_BUILD] = 0
        # built (or, on overflow, no further rebuild until the host has grown the buffers)
        status[Status.REBUILD] = 0

    @wp.kernel(module="unique", enable_backward=False, module_options={"max_unroll": unroll})
    def fill_pairs(
        grid: Grid,
        xref: wp.array(dtype=V),
        props: wp.array(dtype=Props),
        r_max: F,
        skin: F,
        off: wp.array(dtype=wp.int32),
        cnt: wp.array(dtype=wp.int32),
        status: wp.array(dtype=wp.int32),
        nbr: wp.array(dtype=wp.int32),
        hist: wp.array(dtype=HistV),
        old_off: wp.array(dtype=wp.int32),
        old_cnt: wp.array(dtype=wp.int32),
        old_nbr: wp.array(dtype=wp.int32),
        old_hist: wp.array(dtype=HistV),
        plane_p: wp.array(dtype=V),
        plane_n: wp.array(dtype=V),
        deg: wp.array(dtype=wp.int32),
        kept: wp.array(dtype=wp.int32),
        keep_n: int,
        rows: BondRows,
        margin: wp.array(dtype=F),
        fgrid: Grid,
        fnear: wp.array(dtype=wp.int32),
        e_fast: F,
        fcells: wp.array(dtype=wp.int32),
        moved: wp.array(dtype=wp.int32),
        near: wp.array(dtype=wp.int32),
        ids: wp.array(dtype=wp.int32),
        part: int,
        base: int,
    ):
        # (ids, part: unused, the count's arguments.) Without history and partial builds the four old_* arrays
        # and hist are unused placeholders. Full lists write deg (the row's sphere entries), half lists leave it
        # to the degree kernel
        i = wp.tid() + base
        if status[Status.OVERFLOW] != 0:
            return
        pi = props[i]
        free_i = pfn.moves(pi)
        if not (free_i or wp.static(half)):
            deg[i] = 0
            return
        start = off[i]
        if wp.static(partial):
            if moved[i] == 0 and near[i] == 0:
                # a copied row: its entries (sorted) and their history from the previous lists (old_*: a
                # copy of them, not the compact backup)
                o = old_off[i]
                m = old_cnt[i]
                n_all = xref.shape[0]
                ds = int(0)
                for a in range(m):
                    j = old_nbr[o + a]
                    nbr[start + a] = j
                    if j < n_all:
                        ds += 1
                    if wp.static(history):
                        hist[start + a] = old_hist[o + a]
                deg[i] = ds
                return
        xi = xref[i]
        k = start
        scan = True
        n_fast = int(0)
        e_i = zero
        if wp.static(fast):
            n_fast = status[Status.FAST_COUNT]
            e_i = margin[i]
        if wp.static(keep != 0):
            # the count kept the row's sphere candidates, in this kernel's scan order, if they fitted
            kk = kept_slots(keep_n)
            ks = cnt[i]
            for q in range(wp.static(n_planes)):
                if near_plane(q, free_i, pi.radius, xi, plane_p, plane_n, skin, e_i):
                    ks -= 1
            if ks <= kk:
                scan = False
                for a in range(ks):
                    nbr[k] = kept[i * kk + a]
                    k += wp.static(S)
        if scan:
            # the row has room for exactly the candidates the count found
            k += wp.static(S) * scan_row(i, free_i, pi.radius, xi, grid, props, xref, r_max, skin, rows, nbr, k,
                                         cnt[i], margin, fgrid, fnear, e_fast, n_fast, near, False, fcells,
                                         wp.static(S))
        if wp.static(not half):
            deg[i] = (k - start) // wp.static(S)
        n = xref.shape[0]
        for q in range(wp.static(n_planes)):
            # plane entries N + q: after every sphere, in plane order
            if near_plane(q, free_i, pi.radius, xi, plane_p, plane_n, skin, e_i):
                nbr[k] = n + q
                k += wp.static(S)
        end = k  # (sliced rows: one stride past the last entry)
        if wp.static(contacts_first):
            # sort keys: a sphere j in contact at the build keeps j, one apart becomes N + j, a plane entry
            # N + q becomes 2 N + q (decoded after the sort)
            for a in range(start, end, wp.static(S)):
                j = nbr[a]
                if j >= n:
                    nbr[a] = j + n
                else:
                    dx = xi - xref[j]
                    reach = pi.radius + props[j].radius
                    if wp.dot(dx, dx) >= reach * reach:
                        nbr[a] = j + n
        # insertion sort of the row by neighbour id (rows are short)
        for a in range(start + wp.static(S), end, wp.static(S)):
            key = nbr[a]
            c = a - wp.static(S)
            while c >= start and nbr[c] > key:
                nbr[c + wp.static(S)] = nbr[c]
                c -= wp.static(S)
            nbr[c + wp.static(S)] = key
        if wp.static(contacts_first):
            for a in range(start, end, wp.static(S)):
                key = nbr[a]
                if key >= n:
                    nbr[a] = key - n
        if wp.static(history):
            # carry the springs over from the previous row: a row holds at most two ascending runs (contacts
            # first: the contacts, then the rest; the backup keeps that order; sorted rows, half lists among
            # them, are one run), and so does the new row, so each run of the new row is merged with both
            # runs of the old one (rows of either order carry over, e.g. from a snapshot of the other setting).
            # The old rows are the compact backup (one slot after another, also with sliced rows)
            o0 = old_off[i]
            o_end = o0 + old_cnt[i]
            ob = o_end  # where the old row's second run begins (its first descent)
            c = o0 + 1
            while c < o_end:
                if old_nbr[c] < old_nbr[c - 1]:
                    ob = c
                    c = o_end
                c += 1
            p1 = o0
            p2 = ob
            prev = int(-1)
            for a in range(start, end, wp.static(S)):
                key = nbr[a]
                if key < prev:  # the new row's second run
                    p1 = o0
                    p2 = ob
                prev = key
                while p1 < ob and old_nbr[p1] < key:
                    p1 += 1
                while p2 < o_end and old_nbr[p2] < key:
                    p2 += 1
                h = HistV()
                if p1 < ob and old_nbr[p1] == key:
                    h = old_hist[p1]
                elif p2 < o_end and old_nbr[p2] == key:
                    h = old_hist[p2]
                hist[a] = h

    fields = set(HistV.vars) if hasattr(HistV, "vars") else set()

    if not fields:

        @wp.func
        def has_history(h: HistV):
            """Does the entry carry contact history (a non-zero spring)?"""
            return wp.length_sq(h) > zero

    else:

        @wp.func
        def has_history(h: HistV):
            """Does the entry carry contact history (a non-zero spring or a live bridge)?"""
            found = False
            if wp.static("xi" in fields):
                found = found or wp.length_sq(h.xi) > zero
            if wp.static("mr" in fields):
                found = found or wp.length_sq(h.mr) > zero
            if wp.static("wet" in fields):
                found = found or h.wet != 0
            if wp.static("wn" in fields):
                found = found or h.wn != zero  # the resolved contact scheme's rate memory
            return found

    @wp.kernel(module="unique", enable_backward=False)
    def backup_rows(
        off: wp.array(dtype=wp.int32), cnt: wp.array(dtype=wp.int32), nbr: wp.array(dtype=wp.int32),
        hist: wp.array(dtype=HistV), status: wp.array(dtype=wp.int32), capacity: int,
        old_off: wp.array(dtype=wp.int32), old_cnt: wp.array(dtype=wp.int32), old_nbr: wp.array(dtype=wp.int32),
        old_hist: wp.array(dtype=HistV),
    ):
        # the entries of row i that carry history, in row order, at an atomically placed offset (compact: one
        # slot after another, also from sliced rows)
        i = wp.tid()
        start = off[i]
        end = start + cnt[i] * wp.static(S)
        c = int(0)
        for k in range(start, end, wp.static(S)):
            if has_history(hist[k]):
                c += 1
        o = wp.atomic_add(status, Status.BACKUP_NEED, c)
        old_off[i] = o
        old_cnt[i] = c
        if o + c <= capacity:
            for k in range(start, end, wp.static(S)):
                h = hist[k]
                if has_history(h):
                    old_nbr[o] = nbr[k]
                    old_hist[o] = h
                    o += 1

    @wp.kernel(module="unique", enable_backward=False)
    def finalize_backup(status: wp.array(dtype=wp.int32), capacity: int):
        if status[Status.BACKUP_NEED] > capacity:
            flag_overflow(status)

    @wp.kernel(module="unique", enable_backward=False)
    def degree(off: wp.array(dtype=wp.int32), cnt: wp.array(dtype=wp.int32), nbr: wp.array(dtype=wp.int32),
               status: wp.array(dtype=wp.int32), deg: wp.array(dtype=wp.int32)):
        # sphere candidates per sphere counting both directions, planes not included (half lists:
        # deg zeroed before)
        i = wp.tid()
        if status[Status.OVERFLOW] != 0:
            return
        start = off[i]
        n = deg.shape[0]
        c = int(0)
        for k in range(start, start + cnt[i]):
            j = nbr[k]
            if j < n:  # planes (j >= n) not counted
                wp.atomic_add(deg, j, 1)
                c += 1
        wp.atomic_add(deg, i, c)

    @wp.kernel(module="unique", enable_backward=False)
    def pair_shares(off: wp.array(dtype=wp.int32), cnt: wp.array(dtype=wp.int32), nbr: wp.array(dtype=wp.int32),
                    deg: wp.array(dtype=wp.int32), status: wp.array(dtype=wp.int32), share: wp.array(dtype=wp.uint8),
                    hist: wp.array(dtype=HistV), base: int):
        # per sphere entry: max(deg_i, deg_j, 1), the count the rolling-torque limiter is shared by,
        # saturated at SHARE_SATURATED (the step kernel then reads deg[j] itself); stored next to the
        # row so the step needs no scattered load of the neighbour's degree
        i = wp.tid() + base
        if status[Status.OVERFLOW] != 0:
            return
        start = off[i]
        n = deg.shape[0]
        deg_i = deg[i]
        for k in range(start, start + cnt[i] * wp.static(S), wp.static(S)):
            j = nbr[k]
            live = int(0)  # LIVE_MARK on the entries whose history was carried over (exactly those)
            if wp.static(history):
                if has_history(hist[k]):
                    live = LIVE_MARK
            if j < n:
                share[k] = wp.uint8(wp.min(wp.max(wp.max(deg_i, deg[j]), 1), SHARE_SATURATED) + live)
            else:
                share[k] = wp.uint8(live)

    @wp.kernel(module="unique", enable_backward=False)
    def transpose_rows(off: wp.array(dtype=wp.int32), cnt: wp.array(dtype=wp.int32), nbr: wp.array(dtype=wp.int32),
                       status: wp.array(dtype=wp.int32), toff: wp.array(dtype=wp.int32),
                       tcnt: wp.array(dtype=wp.int32), tpos: wp.array(dtype=wp.int32)):
        # one thread (half lists, the split step of wdem.step): the entries k of the lower-index rows
        # that name sphere j get the slots toff[j] .. toff[j] + tcnt[j] of the transposed layout, in
        # ascending owner order (tpos[k]; plane entries get none)
        if status[Status.OVERFLOW] != 0:
            return
        n = toff.shape[0]
        for j in range(n):
            tcnt[j] = 0
        for i in range(n):
            start = off[i]
            for k in range(start, start + cnt[i]):
                j = nbr[k]
                if j < n:
                    tcnt[j] = tcnt[j] + 1
        acc = int(0)
        for j in range(n):
            toff[j] = acc
            acc += tcnt[j]
            tcnt[j] = 0
        for i in range(n):
            start = off[i]
            for k in range(start, start + cnt[i]):
                j = nbr[k]
                if j < n:
                    tpos[k] = toff[j] + tcnt[j]
                    tcnt[j] = tcnt[j] + 1

    ks = SimpleNamespace()
    ks.transpose_rows = transpose_rows
    ks.pair_shares = pair_shares
    ks.gather_positions = gather_positions
    ks.classify = classify
    ks.refresh = refresh
    ks.collect_near = collect_near
    ks.fixed_moved = fixed_moved
    ks.bin_fast = bin_fast
    ks.mark_fast_near = mark_fast_near
    ks.scatter_fast = scatter_fast
    ks.bin_count = cells.bin_count
    ks.bin_starts = cells.bin_starts
    ks.bin_scatter = cells.bin_scatter
    ks.count_pairs = count_pairs
    ks.finalize_count = finalize_count
    ks.reset_word = reset_word
    ks.degree = degree
    ks.assign_rows = assign_rows
    ks.order_slices = order_slices
    ks.relay_rows = relay_rows
    ks.fill_pairs = fill_pairs
    ks.backup_rows = backup_rows
    ks.finalize_backup = finalize_backup
    return ks


@lru_cache(maxsize=None)
def fast_share_kernel(types: ParticleTypes):
    """``count_fast(src, props, v_sq, counts, v_max_sq)``: counts[0] += the spheres that move, counts[1] +=
    those of them faster than sqrt(v_sq) [length/time], v_max_sq[0] = the largest squared speed among them
    (the decision to switch fast lists on by themselves)."""
    State, Props, F = types.State, types.Props, types.F
    pfn = particle_functions(types)

    @wp.kernel(module="unique", enable_backward=False)
    def count_fast(src: wp.array(dtype=State), props: wp.array(dtype=Props), v_sq: F,
                   counts: wp.array(dtype=wp.int32), v_max_sq: wp.array(dtype=F)):
        i = wp.tid()
        if pfn.moves(props[i]):
            wp.atomic_add(counts, 0, 1)
            v = src[i].v
            s = wp.dot(v, v)
            if s > v_sq:
                wp.atomic_add(counts, 1, 1)
            wp.atomic_max(v_max_sq, 0, s)

    return count_fast
