"""Neighbour search of :class:`wdem.Simulation`: the hash grid, the candidate-pair rows with
their contact history, and growing them when they fill (:mod:`wdem.neighbors` holds the kernels).
"""

from __future__ import annotations

import functools
import logging
import math

import numpy as np
import warp as wp

from ..neighbors import (BIN_CHUNK, KEEP_AT_LAUNCH, PART_ALL, PART_MOVED, PART_NEAR, Status, cell_grid_type, fast_share_kernel,
                         make_neighbor_kernels)
from ..step import reaction_type

log = logging.getLogger("wdem")


def row_entries(off: np.ndarray, cnt: np.ndarray, stride: int = 1) -> tuple[np.ndarray, np.ndarray]:
    """(owner sphere, list position) of every entry of pair rows: entry ``e < cnt[i]`` of sphere i's row
    at ``off[i] + e * stride`` (host arrays, one row per sphere; ``stride`` > 1: sliced rows,
    :mod:`wdem.neighbors`), in row order."""
    cnt = np.maximum(cnt, 0)
    total = int(cnt.sum())
    owner = np.repeat(np.arange(len(cnt)), cnt)
    first = np.repeat(np.cumsum(cnt) - cnt, cnt)
    return owner, np.repeat(off, cnt) + (np.arange(total) - first) * int(stride)


def slice_order(cnt: np.ndarray, stride: int, window: int = 0) -> np.ndarray:
    """The spheres in the order their sliced rows are formed (:mod:`wdem.neighbors`, "Sliced rows"): the
    ``a``-th slice holds spheres ``order[a S : (a + 1) S]``. ``window`` > ``stride``: each window of that
    many consecutive spheres by decreasing row count, ties by index (the ``order_slices`` kernel);
    otherwise the identity (slices of consecutive spheres)."""
    n = len(cnt)
    order = np.arange(n, dtype=np.int64)
    W = int(window)
    if int(stride) > 1 and W > int(stride):
        # by window, then decreasing count, then index (lexsort's last key is its first)
        order = np.lexsort((order, -np.asarray(cnt, dtype=np.int64), order // W))
    return order.astype(np.int32)


def sliced_offsets(cnt: np.ndarray, stride: int, window: int = 0) -> tuple[np.ndarray, int]:
    """Row offsets of sliced rows (:mod:`wdem.neighbors`), slices placed in the order of
    :func:`slice_order`, and the slots they take: each slice of ``stride`` spheres takes ``stride``
    times its longest row's count."""
    S = int(stride)
    n = len(cnt)
    ns = -(-n // S)
    order = slice_order(cnt, S, window)
    padded = np.zeros(ns * S, dtype=np.int64)
    padded[:n] = np.maximum(np.asarray(cnt)[order], 0)
    width = padded.reshape(ns, S).max(axis=1) * S
    base = np.concatenate([[0], np.cumsum(width)])[:-1]
    a = np.arange(n)
    off = np.empty(n, dtype=np.int32)
    off[order] = base[a // S] + a % S
    return off, int(width.sum())


def fast_skin_kind_ok(fast_skin) -> bool:
    """Whether ``fast_skin`` is of a kind the fast lists take: None, a bool or a number (its value is
    checked where the lists are built, ``ListsMixin._fast_skin_option``)."""
    return fast_skin is None or isinstance(fast_skin, (bool, np.bool_, int, float, np.integer, np.floating))


def _count_setting(name: str, value, default: int, what: str) -> int:
    """A ``Simulation`` class setting that is None (``default``, chosen for the device) or an int >= 1;
    anything else is refused with a ValueError naming it."""
    if value is None:
        return int(default)
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < 1:
        raise ValueError(f"Simulation.{name} must be None or an int >= 1 ({what}), got {value!r}")
    return int(value)


class ListsMixin:
    """The pair lists of a simulation: grid, rows, history backup, their (re)allocation and rebuild."""

    def _choose_grid_dims(self, pos: np.ndarray, cell: float | None = None) -> tuple[int, int, int]:
        """Buckets per axis of a hash grid of ``cell``-wide cells (default: the pair lists' 2 r_max +
        skin) over the extent of ``pos``, wrapped to at most about 2 N buckets; at least 4 per axis,
        5 with fast lists (a fast sphere scans two cells each way: no bucket twice)."""
        cell = 2.0 * self._r_max + self._list_skin if cell is None else cell
        low = 5 if self._fast_lists else 4
        ext = np.maximum(pos.max(axis=0) - pos.min(axis=0), cell)
        dims = np.clip(np.ceil(ext / cell).astype(np.int64) + 2, low, 2048)
        limit = max(4096, 2 * self.n)
        while int(np.prod(dims)) > limit and dims.max() > low:
            k = int(np.argmax(dims))
            dims[k] = max(low, dims[k] // 2)
        return int(dims[0]), int(dims[1]), int(dims[2])

    #: fast lists (Scene.build(fast_skin=...), wdem.neighbors): a sphere is fast at a build when it would
    #: use its half skin in fewer than this many steps at its speed then; it gets the margin for this
    #: many steps at that speed (at most fast_skin more than the half skin). None: 150 on CUDA, where a
    #: build is dear next to a step (the 1M hopper on an H100 kept 0.80-0.83 of the settled bed's rate at
    #: 150, 0.797 at 200, 0.781 at 100; benchmarks/RESULTS.md), 50 on the CPU
    FAST_STEPS = None

    @property
    def fast_steps(self) -> int:
        """The fast lists' horizon in steps in use (:attr:`FAST_STEPS`, resolved for the device)."""
        return _count_setting("FAST_STEPS", self.FAST_STEPS, 150 if self.device.is_cuda else 50, "steps")

    @property
    def fast_speed(self) -> float:
        """The speed above which a sphere counts as fast [length/time]: it would use its half skin in
        fewer than :attr:`fast_steps` steps, ``skin / (2 fast_steps dt)``."""
        return 0.5 * self.skin / (self.fast_steps * self.dt)

    #: fast lists by themselves (``Scene.build(fast_skin=None)`` on CUDA): at a look at the status words,
    #: once the lists have been rebuilt at least this many times per 1000 steps (a window of at least 1000
    #: steps) while at most :attr:`FAST_AUTO_SHARE` of the moving spheres are fast (faster than
    #: ``skin / (2 fast_steps dt)``) and the fastest sphere explains the builds (it moves at least a
    #: quarter of the skin between two of them: builds that a moving wall brings, in a drum starting to
    #: turn, are not the spheres'), the simulation switches fast lists on (:meth:`enable_fast_lists`), and
    #: off again once :attr:`FAST_AUTO_OFF_SHARE` of the moving spheres are fast.
    #: Measured on an H100 (benchmarks/RESULTS.md): the discharging 1M hopper, whose builds come from the
    #: few spheres falling free below the orifice (18% fast), keeps 0.80-0.83 of the settled bed's rate with
    #: fast lists against 0.67 with one skin; the turning 1M drum, most of whose spheres are fast, 0.89
    #: against 1.13, and the settled bed rebuilds 3 times per 1000 steps
    FAST_AUTO_BUILDS = 10
    FAST_AUTO_SHARE = 0.3
    #: fast lists switched on by the rule above go off again at a look where at least this share of the
    #: moving spheres is fast: a drum whose fill was at rest when its wall's builds switched them on, and
    #: 91-99% of whose spheres are fast once it tumbles (benchmarks/RESULTS.md)
    FAST_AUTO_OFF_SHARE = 0.6

    @property
    def fast_lists(self) -> bool:
        """Whether the lists are fast lists (:mod:`wdem.neighbors`): from the build
        (``Scene.build(fast_skin=...)``), switched on by :meth:`enable_fast_lists`, or by the
        simulation itself (``fast_skin=None`` on CUDA, :attr:`FAST_AUTO_BUILDS`)."""
        return self._fast_lists

    def enable_fast_lists(self, fast_skin: float | bool = True) -> None:
        """Switch fast lists on now (:mod:`wdem.neighbors`, as ``Scene.build(fast_skin=...)``):
        ``fast_skin`` is the largest extra list margin [length], or True for the largest radius.
        The rows in place stay valid (each sphere's margin starts at 0, the plain half skin, until
        the next build gives the fast spheres theirs); the kernels that depend on the margins
        compile again and the step graph is captured again. Needs ``safe=True`` and no sources or
        active region. If fast lists are on already, this only ends the simulation's own rule
        (``fast_skin=None``), which would otherwise switch them off again once most spheres are fast."""
        if not fast_skin_kind_ok(fast_skin):
            raise TypeError(f"enable_fast_lists: fast_skin must be a length [length] or True, got {fast_skin!r}")
        if self._fast_lists:
            self._fast_auto = False  # (asked for by hand: the simulation's rule no longer switches them off)
            return
        e = self._fast_skin_option(True if fast_skin is None else fast_skin)
        if e <= 0.0:
            raise ValueError(f"enable_fast_lists: fast_skin must be a length > 0 or True, got {fast_skin!r}")
        self._fast_auto = False
        self._switch_fast_on(e)

    def disable_fast_lists(self) -> None:
        """Switch fast lists off now: every sphere's rebuild threshold is the plain half skin again (the
        rows in place stay valid: they hold each sphere's candidates within its margin, a superset of
        one skin's); the kernels that depend on the margins compile again and the step graph is captured
        again. Also ends the simulation's own rule (``fast_skin=None``). A no-op without fast lists."""
        self._fast_auto = False
        if self._fast_lists:
            self._switch_fast_off()

    def _switch_fast_off(self) -> None:
        wp.synchronize_device(self.device)
        self._fast_lists = False
        self.fast_skin = 0.0
        self._allocate_fast(None)  # (placeholders)
        self._lists_changed(self._keep)

    def _lists_changed(self, keep: int) -> None:
        """After fast lists were switched on or off: the list kernels (keeping ``keep`` candidates), the
        step kernels and the features' kernels compiled for the new kind; the step graph captured again."""
        self._make_list_kernels(keep, at_launch=self._keep_later)
        self._compile()
        for feat in self.features:
            feat.lists_changed()
        self._graph = None

    def _switch_fast_on(self, e: float) -> None:
        self.fast_skin = e
        self._fast_lists = True
        wp.synchronize_device(self.device)
        # a fast sphere scans two cells each way: at least 5 buckets per axis, none scanned twice
        self._grid_dims = tuple(max(5, int(d)) for d in self._grid_dims)
        self._allocate_cells()
        xref = self.xref.numpy()
        self._allocate_fast(np.vstack([xref.min(axis=0), xref.max(axis=0)]))
        keep = self._keep
        if keep and self.device.is_cuda:
            keep = max(keep, self.KEEP_CUDA_FAST)
        self._lists_changed(keep)

    def _watch_fast(self, builds: int) -> None:
        """After a look at the status words (``fast_skin=None`` on CUDA): switch fast lists on when the
        builds come often, few spheres are fast and the fastest of them explains the builds
        (:attr:`FAST_AUTO_BUILDS`), and off again once most spheres are fast (:attr:`FAST_AUTO_OFF_SHARE`).
        One small kernel and a read of three numbers, at most once per 1000 steps while the builds come
        often or the rule's fast lists are on."""
        if not self._fast_auto:
            return
        window = self._build_window("_fast_mark", builds)
        if window is None:
            return
        steps, built = window
        if not self._fast_lists and built * 1000 < self.FAST_AUTO_BUILDS * steps:
            return
        v_fast = self.fast_speed
        if self._fast_counts is None:
            self._fast_counts = (wp.zeros(2, dtype=wp.int32, device=self.device),
                                 wp.zeros(1, dtype=self.types.F, device=self.device))
        counts, v_max_sq = self._fast_counts
        counts.zero_()
        v_max_sq.zero_()
        wp.launch(fast_share_kernel(self.types), self.n, [self.state, self.props, self.types.F(v_fast * v_fast),
                                                            counts, v_max_sq], device=self.device)
        moving, fast = (int(c) for c in counts.numpy())
        share = fast / max(moving, 1)
        if self._fast_lists:
            # switched on by this rule: off again once most spheres are fast (then nearly every sphere has
            # the margin, which lengthens the rows of all, as a wider skin would)
            if share >= self.FAST_AUTO_OFF_SHARE:
                log.info("wdem: %.1f%% of the moving spheres fast: one skin from now on", 100.0 * share)
                self._switch_fast_off()
            return
        interval = steps / max(built, 1)  # steps between two builds
        reach = math.sqrt(float(v_max_sq.numpy()[0])) * interval * self.dt  # the fastest sphere's way in one
        if share > self.FAST_AUTO_SHARE or reach < 0.25 * self.skin:
            log.debug("wdem: %d list builds in %d steps, with %.0f%% of the spheres fast and the fastest moving "
                      "%.2f skins between builds: one skin stays", built, steps, 100.0 * share, reach / self.skin)
            return
        log.info("wdem: %d list builds in %d steps with %.1f%% of the moving spheres fast (faster than %.4g "
                 "[length/time]): fast lists from now on", built, steps, 100.0 * share, v_fast)
        self._switch_fast_on(self._fast_skin_option(True))

    def _fast_skin_option(self, fast_skin) -> float:
        """The extra list margin of fast spheres [length] from ``Scene.build(fast_skin=...)`` (0: off)."""
        if fast_skin is None or fast_skin is False:
            return 0.0
        limit = self._r_max + 0.5 * self._list_skin  # what a fast sphere's two-cell scan covers
        e = self._r_max if fast_skin is True else float(fast_skin)
        if not math.isfinite(e) or e <= 0.0 or e > limit * (1.0 + 1e-12):
            raise ValueError(f"fast_skin must be a length in (0, {limit:.6g}] (the largest radius plus half the "
                             f"skin) or True (the largest radius), got {fast_skin!r}")
        if not self.safe:
            raise ValueError("fast_skin needs safe=True (each sphere's own margin decides the rebuilds)")
        if self.pooled:
            raise ValueError("fast_skin is not available with sources or an active region (their placement "
                             "keeps one skin to every sphere); leave fast_skin=None")
        return min(e, limit)

    def _allocate_fast(self, extent: np.ndarray | None) -> None:
        """Fast lists' per-sphere extra margins and the grid of the fast spheres (cells of 2 r_max +
        skin + fast_skin); one-element placeholders (the main grid) without fast lists."""
        F = self.types.F
        if not self._fast_lists:
            self._margin = wp.zeros(1, dtype=F, device=self.device)
            self._fnear = wp.zeros(1, dtype=wp.int32, device=self.device)
            self._fcells = self._fnear
            self._fgrid = None
            return
        self._margin = wp.zeros(self.n, dtype=F, device=self.device)
        self._fcell = 2.0 * self._r_max + self._list_skin + self.fast_skin
        self._fgrid_dims = self._choose_grid_dims(extent, self._fcell)
        v_fast = self.fast_speed
        self._allocate_fast_cells()
        log.info("wdem: fast lists: spheres faster than %.4g [length/time] at a build get %.4g more list margin",
                 v_fast, self.fast_skin)

    def _allocate_fast_cells(self) -> None:
        """(Re)allocate the fast grid (compact bins: a slot per sphere)."""
        self._fgrid = self._new_grid(self._fgrid_dims, self._fcell)
        # per fast bucket: 1 where one of its 27 buckets holds a fast sphere (mark_fast_near)
        self._fnear = wp.zeros(int(np.prod(self._fgrid_dims)), dtype=wp.int32, device=self.device)
        self._graph = None

    def _list_extra(self) -> list:
        """The count's and the fill's trailing arguments before ``ids``, ``part`` and ``base``: bond rows, the
        fast lists' margins, grid, its near flags, extra margin and fast-bucket flags, then the partial
        builds' moved and near flags."""
        fgrid = self._fgrid if self._fast_lists else self._grid  # (a placeholder without fast lists)
        return self._nk_extra + [self._margin, fgrid, self._fnear, self.types.F(self.fast_skin), self._fcells,
                                 self._moved, self._near]

    #: partial builds (Scene.build(partial_builds=True), wdem.neighbors): a build rebuilds the row of a
    #: sphere that has moved at least this share of its margin (half the skin, plus its fast margin) since
    #: its reference position, and of the spheres near it; the other rows are copied. Smaller: more rows
    #: rebuilt at each build, builds as rare as full ones; larger: fewer rows, builds sooner
    PARTIAL_SHARE = 0.25

    def _partial_option(self, partial_builds) -> bool:
        """Whether this simulation builds its lists partially (``Scene.build(partial_builds=...)``)."""
        if partial_builds is None or partial_builds is False:
            return False
        if partial_builds is not True:
            raise TypeError(f"partial_builds must be True, False or None, got {partial_builds!r}")
        if self.half_list:
            raise ValueError("partial_builds needs full lists (half_list=False; the default on CUDA): a half "
                             "list's pair lies in one row only, which a copied row could not follow")
        if not self.safe:
            raise ValueError("partial_builds needs safe=True (each sphere's distance from its reference decides "
                             "the builds)")
        if self.pooled:
            raise ValueError("partial_builds is not available with sources or an active region; leave "
                             "partial_builds=None")
        return True

    def _allocate_partial(self) -> None:
        """Partial builds' per-sphere flags (moved, near) and lists of those spheres; one-element
        placeholders without them."""
        size = self.n if self._partial else 1
        self._moved = wp.zeros(size, dtype=wp.int32, device=self.device)
        self._near = wp.zeros(size, dtype=wp.int32, device=self.device)
        self._moved_ids = wp.zeros(size, dtype=wp.int32, device=self.device)
        self._near_ids = wp.zeros(size, dtype=wp.int32, device=self.device)
        # spheres that do not move by themselves (fixed): moved from outside, they make a build a full one
        self._partial_fixed = self._partial and bool(np.any(self.props.numpy()["inv_mass"] <= 0.0))

    # CUDA: list builds per 1000 steps from which the count keeps its candidates for the fill
    # (KEEP_CUDA of them per sphere, 4 B each) instead of the fill scanning the 27 cells again. On
    # an H100 a build of the 1M hopper took 2.68 instead of 3.96 ms with 16 kept (the fill 0.52
    # instead of 1.86 ms); the scratch costs 64 B per sphere, which a settled bed (a build every few
    # hundred steps) does not pay for (benchmarks/RESULTS.md)
    KEEP_BUILDS = 20
    KEEP_CUDA = 16
    # With fast lists: more candidates kept, as their rows are longer (a fast pair reaches r_i + r_j + skin
    # + e_i + e_j, up to about 4.2 r: some 40 spheres in a packing; on an H100 the 1M hopper's fill took
    # 0.70 ms with 64 kept against 1.05 ms with 32, at FAST_STEPS = 150), and kept from fewer builds per
    # 1000 steps, as fast lists build less often (at FAST_STEPS = 100 the hopper built every 85 steps, under
    # KEEP_BUILDS, and its fill scanned again: 3.7 ms against 0.5 ms kept; benchmarks/RESULTS.md)
    KEEP_CUDA_FAST = 64
    KEEP_BUILDS_FAST = 5

    def _make_list_kernels(self, keep: int, at_launch: bool = False) -> None:
        """The list-build kernels keeping up to ``keep`` candidates per sphere from the count for the
        fill (0: the fill scans again), and their scratch. ``at_launch``: the kernels take the
        number at launch (``wdem.neighbors.KEEP_AT_LAUNCH``), so :meth:`_keep_candidates` can
        change it without compiling anything."""
        self._nk = make_neighbor_kernels(self.types, self._history, self.half_list, self._H,
                                         bonded=self.bonds is not None, pool=self.pooled, n_planes=self.n_planes,
                                         keep=KEEP_AT_LAUNCH if at_launch else int(keep), fast=self._fast_lists,
                                         partial=self._partial, contacts_first=self._contacts_first(),
                                         unroll=self._list_unroll(), row_stride=self.row_stride,
                                         slice_window=self.slice_window)
        self._keep_candidates(keep)

    #: full lists without partial builds: each row lists the spheres in contact at the build before those
    #: apart (wdem.neighbors, "Row order"). A warp of the CUDA step then runs the contact branch for
    #: about as many entries as its threads' largest contact count, not for nearly every entry of its
    #: longest row (benchmarks/RESULTS.md). False: rows sorted by neighbour id alone. Read when a
    #: simulation is built; the history carries over between rows of either order
    CONTACTS_FIRST = True

    #: Warp's ``max_unroll`` for the list count and fill kernels (None: 1 on CUDA, Warp's default on the CPU).
    #: Unrolled, their 27-bucket loops take 255 registers per CUDA thread with fast lists (8 warps per
    #: multiprocessor) and 120 without; not unrolled 80 and 40, and the 1M hopper's build takes 3.3 ms
    #: instead of 5.6 with fast lists, 2.1 instead of 2.9 without (an H100, benchmarks/RESULTS.md). On the
    #: CPU the unrolled loops are faster (the small flows' steps took 1.6-1.7 times as long without)
    LIST_UNROLL = None

    def _list_unroll(self) -> int:
        default = 1 if self.device.is_cuda else int(wp.config.max_unroll)
        return _count_setting("LIST_UNROLL", self.LIST_UNROLL, default, "Warp's max_unroll")

    #: sliced rows (wdem.neighbors, "Sliced rows"): the rows of this many consecutive spheres share slots,
    #: entry e of each at ``off[i] + e * ROW_SLICE``, so that a warp of the CUDA step loads the e-th entries
    #: of its spheres from a few whole 32 B sectors, and (CUDA) the step kernel is capped at
    #: ``SLICED_REGISTERS``. 1 or None (the default): each row in consecutive slots; an int > 1 needs full
    #: lists without partial builds. Opt-in (e.g. 8 for a settled or slowly moving bed on CUDA): on an
    #: H100 the 1M discharging hopper with fast lists ran 3% slower with slices of 8 (2.62e9 against
    #: 2.70e9 particle-steps/s), its rows being longer and more uneven. On an H100 the 1M settled bed's step
    #: kernel ran 15% faster with slices of 8 and 64 registers, the whole step 12% (3.83e9 particle-steps/s),
    #: for 29 B per sphere of padding (425 B against 396; slices of 2: 3.50e9 at 397 B; benchmarks/RESULTS.md);
    #: slices formed by row length within warp windows (:attr:`SLICE_WINDOW`) pad less (an H200: 411 B
    #: against 426). Read when a simulation is built
    ROW_SLICE = None
    #: the CUDA step kernel's register cap with sliced rows (more resident warps, which the rows, no longer
    #: held in L1 between a thread's loads, leave room for); ``set_launch(max_registers=...)`` overrides it
    SLICED_REGISTERS = 64
    #: sliced rows: the slices are formed in windows of this many consecutive spheres (a multiple of
    #: ``ROW_SLICE`` that divides 32, a CUDA warp), each window's spheres taken by decreasing row count, so
    #: that a slice's rows are of about one length and pad little. A warp's threads step 32 consecutive
    #: spheres, whole windows, so its loads of an entry still touch the sectors of its own slices (wider
    #: windows, with the step's threads taking the spheres in slice order, ran 4-9% slower on an H200:
    #: benchmarks/RESULTS.md). None: 32; 1: slices of consecutive spheres. Read when a simulation is built
    SLICE_WINDOW = None
    _entry_share = 1.0  # pair entries per slot at the first build (sliced rows pad; set when built)

    def _row_stride_option(self) -> int:
        sliceable = not self.half_list and not self._partial
        stride = _count_setting("ROW_SLICE", self.ROW_SLICE, 1, "the slice width of the pair rows")
        if stride > 1 and not sliceable:
            raise ValueError(f"Simulation.ROW_SLICE = {stride} needs full lists without partial builds "
                             f"(half_list=False, partial_builds=False); set it to None or 1")
        return stride

    def _slice_window_option(self) -> int:
        """Spheres per window of the slice order (:attr:`SLICE_WINDOW`), 0 without windows."""
        window = _count_setting("SLICE_WINDOW", self.SLICE_WINDOW, 32, "spheres per window of the slice order")
        if self.SLICE_WINDOW is None and window % self.row_stride:
            return 0  # (the default with slices that do not tile a warp: consecutive spheres)
        if window > 1 and (32 % window or window % min(self.row_stride, 32)):
            raise ValueError(f"Simulation.SLICE_WINDOW = {window} must be 1, or divide 32 (a CUDA warp, whose threads "
                             f"step consecutive spheres) and be a multiple of ROW_SLICE = {self.row_stride}")
        return window if 1 < self.row_stride < window else 0

    def _contacts_first(self) -> bool:
        return bool(self.CONTACTS_FIRST) and not self.half_list and not self._partial

    def _keep_candidates(self, keep: int) -> None:
        """Keep up to ``keep`` candidates per sphere from now on (the kernels' launch argument, or
        their fixed number), with a scratch of that size; the step graph is captured again."""
        self._keep = int(keep)
        self._kept = wp.zeros(self.n * self._keep if self._keep else 1, dtype=wp.int32, device=self.device)
        self._graph = None

    def _watch_build_rate(self, builds: int) -> None:
        """After a look at the status words: on CUDA, once the lists are rebuilt at least
        :attr:`KEEP_BUILDS` (fast lists: :attr:`KEEP_BUILDS_FAST`) times per 1000 steps (a flowing scene),
        keep the count's candidates for the fill from now on (same rows, bit for bit; the kernels take the number at launch, so
        nothing compiles; the step graph is captured again)."""
        if self._keep or not self._keep_later:
            return
        window = self._build_window("_build_mark", builds)
        if window is None:
            return
        steps, built = window
        rate = self.KEEP_BUILDS_FAST if self._fast_lists else self.KEEP_BUILDS
        if built * 1000 >= rate * steps:
            keep = self.KEEP_CUDA_FAST if self._fast_lists else self.KEEP_CUDA
            log.info("wdem: %d list builds in %d steps: the count keeps %d candidates per sphere for the fill",
                     built, steps, keep)
            self._keep_candidates(keep)

    def _build_window(self, mark: str, builds: int) -> tuple[int, int] | None:
        """``(steps, list builds)`` since the mark named ``mark`` (``(steps, builds)`` at its last
        window), once that is at least 1000 steps, the mark then moved to now; else None (and after a
        restored snapshot, which moves the counts back, the mark restarts)."""
        steps0, builds0 = getattr(self, mark)
        if self._steps < steps0 or builds < builds0:  # (a restored snapshot)
            setattr(self, mark, (self._steps, builds))
            return None
        if self._steps - steps0 < 1000:
            return None
        setattr(self, mark, (self._steps, builds))
        return self._steps - steps0, builds - builds0

    def _allocate_lists(self, capacity: int, keep: bool = False, rows: bool = False) -> None:
        """(Re)allocate the pair lists with ``capacity`` entries: empty, or with ``keep`` (after a failed
        build) the last valid rows restored from the history backup, or with ``rows`` (growing ahead of
        an overflow) the current rows and their shares, history and transposed index copied."""
        prev = {name: getattr(self, name, None) for name in ("nbr", "share", "hist", "_tpos")}
        self.capacity = int(capacity)
        with wp.ScopedDevice(self.device):
            self.nbr = wp.zeros(self.capacity, dtype=wp.int32)
            self.share = wp.zeros(self.capacity, dtype=wp.uint8)  # rolling shares per entry (wdem.neighbors)
            self._place_slice_order()
            self.hist = wp.zeros(self.capacity, dtype=self._H) if self._history else self._dummy_v
            if self.threads > 1:
                # the split half list (wdem.step): transposed index and reactions, per entry
                self._tpos = wp.zeros(self.capacity, dtype=wp.int32)
                self._rbuf = wp.zeros(self.capacity, dtype=reaction_type(self.types))  # (scratch)
            if rows:
                for name in ("nbr", "share") + (("hist",) if self._history else ()) + (
                        ("_tpos",) if self.threads > 1 else ()):
                    wp.copy(getattr(self, name), prev[name], count=prev[name].shape[0])
            if self._history or self._partial:
                prev_nbr, prev_hist = getattr(self, "old_nbr", None), getattr(self, "old_hist", None)
                if keep and prev_nbr is not None:
                    # the backup taken at the start of the failed rebuild holds the last valid list's
                    # springs (its entries without history are rebuilt by the rebuild that follows;
                    # partial builds: a copy of the whole lists)
                    if self.row_stride > 1:
                        self._restore_sliced(prev_nbr, prev_hist)  # (the backup is compact)
                    else:
                        wp.copy(self.nbr, prev_nbr, count=prev_nbr.shape[0])
                        if self._history:
                            wp.copy(self.hist, prev_hist, count=prev_hist.shape[0])
                        wp.copy(self.off, self.old_off)
                        wp.copy(self.cnt, self.old_cnt)
                elif not rows:
                    self.old_off = wp.zeros(self.n, dtype=wp.int32)
                    self.old_cnt = wp.zeros(self.n, dtype=wp.int32)
                    self.cnt.zero_()  # a fresh list: no rows (and no springs) until the next build
                # the history backup at its share of the rows (its contents are dead between builds)
                # (sliced rows: of the entries, not of the slots, which pad each slice: the entries per slot
                # of the first build)
                share = self.BACKUP_FRACTION * self._entry_share
                self._allocate_backup(max(getattr(self, "backup_capacity", 0),
                                          int(math.ceil(share * self.capacity))))
        del prev
        self._graph = None  # a captured step graph holds the old arrays
        log.debug("wdem: pair-list capacity %d", self.capacity)

    def _place_slice_order(self) -> None:
        """Sliced rows in windows: the build's slice order (``order_slices``, read by ``assign_rows``) in the
        sharing bytes' memory, which a build rewrites only after the rows are filled (``pair_shares``), so
        that the order costs no memory of its own; its own array where the bytes are fewer than 4 per sphere.
        Without windows a one-element placeholder."""
        n = self.n
        if not self.slice_window:
            if getattr(self, "slice_order", None) is None:
                self.slice_order = wp.zeros(1, dtype=wp.int32, device=self.device)
            self._order_own = True
            return
        if self.share.capacity >= 4 * n:
            view = wp.array(ptr=self.share.ptr, dtype=wp.int32, shape=(n,), device=self.device)
            view._ref = self.share  # (keeps the bytes alive)
            self.slice_order, self._order_own = view, False
        else:
            self.slice_order, self._order_own = wp.zeros(n, dtype=wp.int32, device=self.device), True

    def _restore_sliced(self, old_nbr: wp.array, old_hist: wp.array) -> None:
        """Sliced rows after an overflow: the compact history backup's rows (the last valid lists' springs)
        laid out in slices again, on the device (placed as a build places them, its words in a scratch
        status array: the simulation's hold the overflow until the host clears it)."""
        nk, n = self._nk, self.n
        wp.copy(self.cnt, self.old_cnt)
        words = wp.zeros(Status.SIZE, dtype=wp.int32, device=self.device)
        if self.slice_window:
            wp.launch(nk.order_slices, n, [self.cnt, words, self.slice_order], device=self.device)
        wp.launch(nk.assign_rows, -(-n // self.row_stride), [self.cnt, words, self.off, self.slice_order],
                  device=self.device)
        wp.launch(nk.relay_rows, n, [self.old_off, self.cnt, old_nbr, old_hist, self.off, self.nbr, self.hist],
                  device=self.device)
        need = int(words.numpy()[Status.NEEDED])
        if need > self.capacity:  # (the springs are a subset of the rows that fitted before the build)
            raise RuntimeError(f"wdem: internal error: {need} slots to restore into a list of {self.capacity}")

    #: after a look at the status words: a pair list that the last build filled beyond this share grows
    #: then (``_grow_ahead``), before a build overflows it: an overflow halts the device and redoes every
    #: step since the last look (a compacting drum fill on the CPU redid about half its steps so). Above
    #: the 1/1.1 = 0.91 that a fresh list is filled to, so that a steady list (a settled bed) never grows
    GROW_AHEAD = 0.95

    def _grow_ahead(self, needed: int) -> None:
        """Grow the pair list now, its rows kept, if the next look's build may need more than
        :attr:`GROW_AHEAD` of it: the last build's need plus its growth since the previous look (as an
        overflow would grow it, without the steps redone)."""
        prev = getattr(self, "_need_prev", needed)
        self._need_prev = needed
        expected = needed + max(needed - prev, 0)
        if expected <= self.GROW_AHEAD * self.capacity:
            return
        grown = max(int(self.capacity * self.LIST_GROWTH), int(expected * 1.15) + 64)
        log.info("wdem: pair list from %d to %d entries (ahead of an overflow: %d needed, %d expected)",
                 self.capacity, grown, needed, expected)
        self._allocate_lists(grown, rows=True)

    def _grow_backup_ahead(self, need: int) -> None:
        """Grow the history backup now if the next look's build may back up more springs than
        :attr:`GROW_AHEAD` of it: the last build's ``need`` plus its growth since the previous look (a
        bed that compacts gains contacts). Its contents are dead between builds, so nothing is copied;
        without this a backup that fills halts the device and redoes the steps since the last look."""
        if not self._history or self._partial:
            return
        prev = getattr(self, "_backup_need_prev", 0)
        self._backup_need_prev = need
        # (the growth since a build that backed up springs: the first builds find none, the next all)
        expected = need + (max(need - prev, 0) if prev > 0 else 0)
        if expected <= self.GROW_AHEAD * self.backup_capacity or self.backup_capacity >= self.capacity:
            return
        grown = min(max(int(expected * 1.25) + 64, int(self.backup_capacity * 1.25)), self.capacity)
        log.info("wdem: history backup from %d to %d entries (ahead of an overflow: %d springs backed up, %d "
                 "expected)", self.backup_capacity, grown, need, expected)
        self._allocate_backup(grown)

    def _allocate_backup(self, capacity: int) -> None:
        """(Re)allocate the compact history backup (:mod:`wdem.neighbors`) with ``capacity`` entries
        (partial builds: the lists' capacity, a copy of the whole lists)."""
        self.backup_capacity = self.capacity if self._partial else int(min(max(capacity, 64), self.capacity))
        with wp.ScopedDevice(self.device):
            self.old_nbr = wp.zeros(self.backup_capacity, dtype=wp.int32)
            self.old_hist = wp.zeros(self.backup_capacity, dtype=self._H) if self._history else self._dummy_v
        self._graph = None
        log.debug("wdem: history backup capacity %d", self.backup_capacity)

    def _allocate_cells(self) -> None:
        """(Re)allocate the cell grid (compact bins: a slot per sphere, see :mod:`wdem.neighbors`), and
        with fast lists the per-bucket flags of those holding a fast sphere."""
        self._grid = self._new_grid(self._grid_dims, self._cell)
        if self._fast_lists:
            self._fcells = wp.zeros(int(np.prod(self._grid_dims)), dtype=wp.int32, device=self.device)
        self._graph = None
        log.debug("wdem: cell grid %s buckets", self._grid_dims)

    def _new_grid(self, dims: tuple, cell: float):
        """A cell grid (:func:`wdem.neighbors.cell_grid_type`) of ``dims`` buckets for cells ``cell`` wide
        [length], with a slot in its bins for each sphere, empty."""
        n_buckets = int(np.prod(dims))
        g = cell_grid_type(self.types.F)()
        with wp.ScopedDevice(self.device):
            g.counts = wp.zeros(n_buckets + 1, dtype=wp.int32)  # (the last word: bin_starts' running total)
            g.start = wp.zeros(n_buckets, dtype=wp.int32)
            g.bins = wp.zeros(max(self.n, 1), dtype=wp.int32)
        g.dims = wp.vec3i(*dims)
        g.inv_cell = self.types.F(1.0 / cell)
        return g

    def _bin(self) -> None:
        """Bin the spheres' reference positions into the cell grid (and the fast ones into the fast grid)."""
        nk, dev = self._nk, self.device

        def starts(g) -> None:  # (one thread per run of BIN_CHUNK buckets)
            wp.launch(nk.bin_starts, -(-(g.counts.shape[0] - 1) // BIN_CHUNK), [g], device=dev)

        self._grid.counts.zero_()
        wp.launch(nk.bin_count, self.n, [self.xref, self._grid], device=dev)
        starts(self._grid)
        wp.launch(nk.bin_scatter, self.n, [self.xref, self._grid], device=dev)
        if self._fast_lists:
            wp.launch(nk.reset_word, 1, [self.status, Status.FAST_COUNT], device=dev)
            self._fgrid.counts.zero_()
            self._fcells.zero_()
            wp.launch(nk.bin_fast, self.n, [self.xref, self._margin, self._fgrid, self.status, self._grid,
                                            self._fcells], device=dev)
            starts(self._fgrid)
            wp.launch(nk.scatter_fast, self.n, [self.xref, self._margin, self._fgrid], device=dev)
            self._fnear.zero_()
            wp.launch(nk.mark_fast_near, self.n, [self.xref, self._margin, self._fgrid, self._fnear], device=dev)

    def _rebuild(self, src, team=None, backup: bool = True) -> None:
        """Rebuild the pair lists from the state ``src`` (inside the step graph when due). ``team``
        (wdem.simulation.threads): launched directly, its per-sphere kernels over the team's ranges.
        ``backup=False``: the history backup is already taken (a re-sort, :mod:`.reorder`)."""
        n = self.n
        for op in self._rebuild_ops(src, backup):
            if op[0] == "serial":
                op[1]()
            elif team is None:
                wp.launch(op[1], n, op[2] + [0], device=self.device)
            else:
                team.run([[functools.partial(wp.launch, op[1], count, op[2] + [base], device=self.device)
                           for base, count in self._ranges]])

    def _record_rebuild(self, src, threaded: bool = True) -> list:
        """The list build from ``src`` recorded for the threaded step: a list of ``("serial", graph)``
        (captured CPU graphs of the launches between the per-sphere kernels) and ``("phase", replays)``
        (each per-sphere kernel over the team's ranges, one captured graph per range), replayed in
        order by :meth:`_replay_rebuild`. ``threaded=False``: the per-sphere kernels over all spheres
        inside the serial graphs (one segment)."""
        segments, serial = [], []

        def flush():
            if serial:
                with wp.ScopedCapture(device=self.device, force_module_load=None) as cap:
                    for call in serial:
                        call()
                segments.append(("serial", cap.graph))
                serial.clear()

        for op in self._rebuild_ops(src, True):
            if op[0] == "serial":
                serial.append(op[1])
            elif not threaded:
                serial.append(functools.partial(wp.launch, op[1], self.n, op[2] + [0], device=self.device))
            else:
                flush()
                replays = []
                for base, count in self._ranges:
                    with wp.ScopedCapture(device=self.device, force_module_load=None) as cap:
                        wp.launch(op[1], count, op[2] + [base], device=self.device)
                    replays.append(functools.partial(wp.capture_launch, cap.graph))
                segments.append(("phase", replays))
        flush()
        return segments

    def _replay_rebuild(self, segments: list) -> None:
        """Replay a list build recorded by :meth:`_record_rebuild` (the per-sphere phases on the team)."""
        for kind, seg in segments:
            if kind == "serial":
                wp.capture_launch(seg)
            else:
                self._team.run([seg])

    def _rebuild_ops(self, src, backup: bool) -> list:
        """The list build as a sequence of ``("serial", call)`` (launches on one thread, in order)
        and ``("spheres", kernel, args)`` (a kernel whose thread ``i - base`` writes only sphere
        ``i``'s data, launched as ``kernel(args + [base])`` over any split of the spheres into
        ranges: the same rows for every split)."""
        nk = self._nk
        F = self.types.F
        n = self.n
        dev = self.device
        ops = []

        def serial(kernel, dim, args):
            ops.append(("serial", functools.partial(wp.launch, kernel, dim, args, device=dev)))

        for feat in self.features:
            # freed slots are recycled, the active region retires (wdem.emitters)
            ops.append(("serial", functools.partial(feat.before_rebuild, src)))
        horizon = self.fast_steps * self.dt  # [time] (fast lists: v_fast = half skin / horizon)
        v_fast = self.fast_speed
        if self._partial:
            # partial builds (wdem.neighbors): the lists as they are (the copied rows' source, and the
            # backup: a re-sort took its own), then which spheres moved and which are near them
            if backup:
                for dst, a in ((self.old_off, self.off), (self.old_cnt, self.cnt), (self.old_nbr, self.nbr)) + (
                        ((self.old_hist, self.hist),) if self._history else ()):
                    ops.append(("serial", functools.partial(wp.copy, dst, a)))
            ops.append(("serial", self._near.zero_))
            if self._partial_fixed:
                serial(nk.fixed_moved, n, [src, self.props, self.xref, F(self.PARTIAL_SHARE), F(0.5 * self.skin),
                                           self.status])
            serial(nk.reset_word, 1, [self.status, Status.MOVED_COUNT])
            serial(nk.refresh, n, [src, self.props, self.xref, F(self.PARTIAL_SHARE), F(0.5 * self.skin), self.off,
                                   self.cnt, self.nbr, self.status, self._moved, self._near, self._margin,
                                   F(v_fast * v_fast), F(horizon), F(self.fast_skin), self._moved_ids])
        else:
            serial(nk.gather_positions, n, [src, self.xref])
            if self._fast_lists:
                # each sphere's margin from its speed now (wdem.neighbors: fast lists)
                serial(nk.classify, n, [src, self.props, F(v_fast * v_fast), F(horizon), F(0.5 * self.skin),
                                        F(self.fast_skin), self._margin])
        ops.append(("serial", self._bin))
        if self._history and backup and not self._partial:
            # the entries with contact history, compacted (wdem.neighbors: history backup)
            serial(nk.reset_word, 1, [self.status, Status.BACKUP_NEED])
            serial(nk.backup_rows, n, [self.off, self.cnt, self.nbr, self.hist, self.status, self.backup_capacity,
                                       self.old_off, self.old_cnt, self.old_nbr, self.old_hist])
            serial(nk.finalize_backup, 1, [self.status, self.backup_capacity])
        r_max, skin = F(self._r_max), F(self._list_skin)
        extra = self._list_extra()
        count = [self._grid, self.xref, self.props, r_max, skin, self.cnt, self.plane_p, self.plane_n, self.status,
                 self._kept, self._keep] + extra
        if self._partial:
            # the moved spheres' rows, then those of the spheres found near them (each over its list)
            ops.append(("spheres", nk.count_pairs, count + [self._moved_ids, PART_MOVED]))
            serial(nk.reset_word, 1, [self.status, Status.NEAR_COUNT])
            serial(nk.collect_near, n, [self._moved, self._near, self.status, self._near_ids])
            ops.append(("spheres", nk.count_pairs, count + [self._near_ids, PART_NEAR]))
        else:
            ops.append(("spheres", nk.count_pairs, count + [self._moved_ids, PART_ALL]))
        serial(nk.reset_word, 1, [self.status, Status.NEEDED])
        if self.slice_window:
            serial(nk.order_slices, n, [self.cnt, self.status, self.slice_order])
        serial(nk.assign_rows, -(-n // self.row_stride), [self.cnt, self.status, self.off, self.slice_order])
        # (sliced: per slice)
        serial(nk.finalize_count, 1, [self.off, self.cnt, n, self.capacity, self.status])
        args = [self._grid, self.xref, self.props, r_max, skin, self.off, self.cnt, self.status, self.nbr]
        if self._history or self._partial:
            args += [self.hist, self.old_off, self.old_cnt, self.old_nbr, self.old_hist]
        else:
            args += [self._dummy_v, self.off, self.cnt, self.nbr, self._dummy_v]  # unused placeholders
        ops.append(("spheres", nk.fill_pairs, args + [self.plane_p, self.plane_n, self.deg, self._kept, self._keep]
                    + extra + [self._moved_ids, PART_ALL]))
        if self.half_list:
            ops.append(("serial", self.deg.zero_))
            serial(nk.degree, n, [self.off, self.cnt, self.nbr, self.status, self.deg])
        ops.append(("spheres", nk.pair_shares, [self.off, self.cnt, self.nbr, self.deg, self.status, self.share,
                                                self.hist if self._history else self._dummy_v]))
        if self.threads > 1:
            ops.append(("serial", self._transpose_rows))
        for feat in self.features:
            ops.append(("serial", functools.partial(feat.after_rebuild, src)))
        return ops

    def rebuild_lists(self) -> None:
        """Rebuild the candidate-pair lists (and the walls' candidates) from the current state now,
        contact history carried over: after writing sphere positions into ``sim.state`` from
        outside, or to time a rebuild (``benchmarks/flowing.py --profile``). A list that no longer
        fits grows, as in a step."""
        self._rebuild(self.state, team=self._team)
        self._check_status()

    def _transpose_rows(self) -> None:
        """The split half list's transposed index of the rows (wdem.neighbors.transpose_rows)."""
        wp.launch(self._nk.transpose_rows, 1, [self.off, self.cnt, self.nbr, self.status, self._toff, self._tcnt,
                                               self._tpos], device=self.device)

    def adopt_rows(self, stride: int) -> None:
        """Re-lay the pair rows now in place, written with entry stride ``stride`` (a snapshot of a
        simulation with other sliced rows, :mod:`wdem.io.snapshot`), in this simulation's layout
        (``row_stride``), in sphere order; the lists grow if they must. Call between steps."""
        stride = int(stride)
        if stride < 1:
            raise ValueError(f"adopt_rows: stride must be >= 1, got {stride}")
        if stride == self.row_stride:
            return
        cnt = self.cnt.numpy()
        pos = row_entries(self.off.numpy(), cnt, stride)[1]
        names = ["nbr", "share"] + (["hist"] if self._history else [])
        data = {a: getattr(self, a).numpy()[pos] for a in names}
        new_off, need = sliced_offsets(cnt, self.row_stride, self.slice_window)
        new_pos = row_entries(new_off, cnt, self.row_stride)[1]  # (the same entries, in the same order)
        if need > self.capacity:
            self._allocate_lists(int(need * 1.1) + 64, rows=True)
        for a in names:
            arr = getattr(self, a)
            out = np.zeros((arr.shape[0],) + data[a].shape[1:], dtype=data[a].dtype)
            out[new_pos] = data[a]
            wp.copy(arr, wp.array(out, dtype=arr.dtype, device=arr.device))
        self.off.assign(new_off)
        st = self.status.numpy()
        st[Status.NEEDED] = need
        self.status.assign(st)
        self._graph = None

    def resize_lists(self, capacity: int, backup: int | None = None) -> None:
        """Re-allocate the pair lists with ``capacity`` entries (and the history backup with
        ``backup``), empty: for restoring a snapshot (:mod:`wdem.io.snapshot`)."""
        if int(capacity) != self.capacity:
            self._allocate_lists(int(capacity))
        if backup and self._history and not self._partial and int(backup) != self.backup_capacity:
            self._allocate_backup(int(backup))

    def rows_rebuilt(self) -> int:
        """Rows the last list build rebuilt (partial builds, ``Scene.build(partial_builds=True)``: those of
        the moved spheres and of the spheres near them; the others were copied), or every sphere's
        without partial builds (one host read of the status words)."""
        if not self._partial:
            return self.n
        st = self.status.numpy()
        return int(st[Status.MOVED_COUNT]) + int(st[Status.NEAR_COUNT])

    def pair_list_size(self) -> int:
        """Entries in use in the candidate-pair list (directed pairs)."""
        return int(self.status.numpy()[Status.NEEDED])

    def _row_entries(self) -> tuple[np.ndarray, np.ndarray]:
        """(owner sphere, list position) of every entry in the pair rows (host copies)."""
        return row_entries(self.off.numpy(), self.cnt.numpy(), self.row_stride)

    def plane_history(self) -> np.ndarray | None:
        """Contact history of every (sphere, plane) pair (rows in the scene's sphere order), an (N, n_planes) numpy structured array
        (fields of the contact-history struct, e.g. ``xi`` the tangential spring [length] and ``wn``
        the resolved scheme's rate memory [length/time]; read back from the rows' folded record
        where they store one), or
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
        if self.history_folded:
            # stored as xi + FOLD_STEPS dt wn n (wdem.interactions.mechanics.storage_type): read back
            # with each plane's normal, as the step does
            from ..interactions.mechanics import unfold_host

            normals = self.plane_n.numpy()[:self.n_planes].reshape(1, -1, 3).astype(out.dtype)
            struct = np.zeros(out.shape[:2], dtype=[("xi", out.dtype, (3,)), ("wn", out.dtype)])
            struct["xi"], struct["wn"] = unfold_host(out, normals, self.dt)
            out = struct
        return self.to_scene_order(out)

