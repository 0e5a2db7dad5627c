"""Re-sorting a running simulation's spheres into Z-order (``Scene.build(sort_every=...)``).

Why: the step gathers every neighbour's state, and spheres close in space and close in index
share cache lines. A scene built in a spatial order (:func:`wdem.spatial_order`) keeps it while
it is settled, but in a discharging hopper or a rotating drum neighbours drift apart in memory
and the gathers scatter. LIGGGHTS re-sorts its atoms for the same reason (``atom_modify sort
Nfreq binsize``, every 1000 steps by default).

What: every ``sort_every`` steps, between two chunks of steps, the simulation

1. computes a key per sphere on the device: the Z-order (Morton) code of its cell of the
   neighbour grid (cell width ``2 r_max + skin``; 10 bits per axis, wrapped, so the key is a
   non-negative int32), and sorts the slot numbers by it (``wp.utils.radix_sort_pairs``, stable:
   spheres of one cell keep their relative order);
2. backs up the contact history of the current lists (as a list rebuild does, see
   :mod:`wdem.neighbors`), then moves every per-sphere device array to its new slot: both state
   buffers, the properties, the external forces, the slot-to-id table and the features' own
   per-sphere arrays (:meth:`wdem.feature.Feature.reorder`: mesh-wall contact history and
   selections, tied spheres, orientations);
3. renames the spheres in the backed-up history rows and sorts each row again (half lists: a
   pair whose lower index changed side moves to the other sphere's row with its spring and
   rolling spring negated, the history of a pair being that of its first sphere);
4. rebuilds the pair lists, which take their springs from the renamed backup.

So nothing is lost: positions, velocities, spins, springs, bridges and wall histories follow
their spheres exactly (the re-sort itself changes no value). Later steps differ from an unsorted
run only in float rounding: each sphere still sums its contacts in neighbour-index order, and
the neighbours' indices are new.

Host outputs do not see the re-sort: :meth:`wdem.Simulation.positions` and friends return the
scene's order, :meth:`~wdem.Simulation.contacts` and the health reports name scene indices. The
device arrays (``sim.state``, ``sim.props``, ``sim.external_forces``) are in slot order;
``sim.slot_ids`` maps each slot to its scene index.

Cost: a handful of launches over the spheres and the backed-up history plus one host read of the
backup's size (the backup may have to grow): about 19 ms for 1M spheres on an H200, four to five
list builds' worth, 1.7% of 1000 steps of a discharging 1M hopper. What it gains
(``benchmarks/flowing.py``, ``benchmarks/RESULTS.md``): in that hopper and a turning 1M drum it
kept the lists' locality (median ``|i - j|`` of the candidate pairs 12 instead of 46 after 1.25 s
of flow) but the rate moved by -1.6% to +3.8%, so it is off by default. Scenes with sources or
an active region (slots are recycled), with bonds, or coupled to Newton keep their order:
``sort_every`` must be 0 there.
"""

import logging
from functools import lru_cache

import numpy as np
import warp as wp

from ..neighbors import Status

log = logging.getLogger("wdem")

_KEY_BITS = 10  # bits per axis of the device-side Morton key (a 30-bit non-negative int32)


@lru_cache(maxsize=None)
def _key_kernels(types):
    State, V, F = types.State, types.V, types.F

    @wp.func
    def spread(v: int):
        # the low 10 bits of v, bit b moved to bit 3 b
        x = v & 0x3FF
        x = (x | (x << 16)) & 0x030000FF
        x = (x | (x << 8)) & 0x0300F00F
        x = (x | (x << 4)) & 0x030C30C3
        x = (x | (x << 2)) & 0x09249249
        return x

    @wp.kernel(module="unique", enable_backward=False)
    def morton_keys(state: wp.array(dtype=State), origin: V, inv_cell: F, keys: wp.array(dtype=wp.int32),
                    slots: wp.array(dtype=wp.int32)):
        i = wp.tid()
        c = (state[i].x - origin) * inv_cell
        cx = int(wp.floor(c[0]))
        cy = int(wp.floor(c[1]))
        cz = int(wp.floor(c[2]))
        keys[i] = spread(cx) | (spread(cy) << 1) | (spread(cz) << 2)
        slots[i] = i

    return morton_keys


@wp.kernel(enable_backward=False)
def _invert(perm: wp.array(dtype=wp.int32), inv: wp.array(dtype=wp.int32)):
    k = wp.tid()
    inv[perm[k]] = k


@lru_cache(maxsize=None)
def gather_kernel(dtype):
    """``dst[k * m + s] = src[perm[k] * m + s]`` for ``s < m``: moves per-sphere blocks of ``m``
    entries (``m = 1``: one entry per sphere) to their new slots."""

    @wp.kernel(module="unique", enable_backward=False)
    def gather(dst: wp.array(dtype=dtype), src: wp.array(dtype=dtype), perm: wp.array(dtype=wp.int32), m: int):
        k = wp.tid()
        o = perm[k]
        for s in range(m):
            dst[k * m + s] = src[o * m + s]

    return gather


@wp.kernel(enable_backward=False)
def _rename(ids: wp.array(dtype=wp.int32), inv: wp.array(dtype=wp.int32)):
    t = wp.tid()
    ids[t] = inv[ids[t]]


def permute(arr: wp.array, perm: wp.array, inv: wp.array = None, block: int = 1) -> None:
    """Move the per-sphere entries (blocks of ``block`` entries) of ``arr`` in place to their new
    slots: new slot ``k`` takes old slot ``perm[k]``. Arrays of any other length are left alone
    (a one-entry placeholder of a switched-off feature)."""
    n = perm.shape[0]
    if arr is None or arr.shape[0] != n * block:
        return
    tmp = wp.clone(arr)
    wp.launch(gather_kernel(arr.dtype), n, [arr, tmp, perm, int(block)], device=arr.device)


def rename(ids: wp.array, inv: wp.array) -> None:
    """Replace every sphere index ``i`` in ``ids`` by its new slot ``inv[i]`` (in place)."""
    if ids is not None and ids.shape[0] > 0:
        wp.launch(_rename, ids.shape[0], [ids, inv], device=ids.device)


@lru_cache(maxsize=None)
def _backup_kernels(hist_type, half: bool):
    """The renaming of the history backup's rows (and, for half lists, the move of a pair to the
    row of its new lower index)."""
    H = hist_type
    fields = set(H.vars) if hasattr(H, "vars") else set()

    @wp.func
    def mirror(h: H):
        # the history of the pair seen from its other sphere: the springs change sign
        if wp.static(not fields):
            return -h
        g = h
        if wp.static("xi" in fields):
            g.xi = -h.xi
        if wp.static("mr" in fields):
            g.mr = -h.mr
        return g

    @wp.func
    def sort_row(nbr: wp.array(dtype=wp.int32), hist: wp.array(dtype=H), start: int, end: int):
        # insertion sort by neighbour id, the history alongside (rows are short)
        for a in range(start + 1, end):
            key = nbr[a]
            h = hist[a]
            c = a - 1
            while c >= start and nbr[c] > key:
                nbr[c + 1] = nbr[c]
                hist[c + 1] = hist[c]
                c -= 1
            nbr[c + 1] = key
            hist[c + 1] = h

    @wp.kernel(module="unique", enable_backward=False)
    def rename_rows(off: wp.array(dtype=wp.int32), cnt: wp.array(dtype=wp.int32), nbr: wp.array(dtype=wp.int32),
                    hist: wp.array(dtype=H), inv: wp.array(dtype=wp.int32)):
        # full lists: every pair is in both rows; the rows (already in their new slots) get the new names
        k = wp.tid()
        n = inv.shape[0]
        start = off[k]
        end = start + cnt[k]
        for e in range(start, end):
            j = nbr[e]
            if j < n:  # planes (n + q) keep their entries
                nbr[e] = inv[j]
        sort_row(nbr, hist, start, end)

    @wp.kernel(module="unique", enable_backward=False)
    def count_half(off: wp.array(dtype=wp.int32), cnt: wp.array(dtype=wp.int32), nbr: wp.array(dtype=wp.int32),
                   inv: wp.array(dtype=wp.int32), cnt2: wp.array(dtype=wp.int32)):
        # half lists: the entries each new row will hold (a pair belongs to its lower new index)
        k = wp.tid()
        n = inv.shape[0]
        for e in range(off[k], off[k] + cnt[k]):
            j = nbr[e]
            owner = k
            if j < n:
                if inv[j] < k:
                    owner = inv[j]
            wp.atomic_add(cnt2, owner, 1)

    @wp.kernel(module="unique", enable_backward=False)
    def place_half(cnt2: wp.array(dtype=wp.int32), total: wp.array(dtype=wp.int32), off2: wp.array(dtype=wp.int32)):
        k = wp.tid()
        off2[k] = wp.atomic_add(total, 0, cnt2[k])

    @wp.kernel(module="unique", enable_backward=False)
    def fill_half(off: wp.array(dtype=wp.int32), cnt: wp.array(dtype=wp.int32), nbr: wp.array(dtype=wp.int32),
                  hist: wp.array(dtype=H), inv: wp.array(dtype=wp.int32), off2: wp.array(dtype=wp.int32),
                  cursor: wp.array(dtype=wp.int32), nbr2: wp.array(dtype=wp.int32), hist2: wp.array(dtype=H)):
        k = wp.tid()
        n = inv.shape[0]
        for e in range(off[k], off[k] + cnt[k]):
            j = nbr[e]
            h = hist[e]
            owner = k
            other = j
            if j < n:
                other = inv[j]
                if other < k:
                    owner = other
                    other = k
                    h = mirror(h)
            slot = off2[owner] + wp.atomic_add(cursor, owner, 1)
            nbr2[slot] = other
            hist2[slot] = h

    @wp.kernel(module="unique", enable_backward=False)
    def sort_rows(off: wp.array(dtype=wp.int32), cnt: wp.array(dtype=wp.int32), nbr: wp.array(dtype=wp.int32),
                  hist: wp.array(dtype=H)):
        # rows whose entries came in atomic order: sorted (each partner appears once in a row, so
        # the result does not depend on that order)
        k = wp.tid()
        sort_row(nbr, hist, off[k], off[k] + cnt[k])

    return rename_rows, count_half, place_half, fill_half, sort_rows


def check_sort_every(sort_every) -> int:
    """``sort_every`` validated: a non-negative int (None: 0)."""
    if sort_every is None:
        return 0
    if isinstance(sort_every, (bool, np.bool_)) or not isinstance(sort_every, (int, np.integer)):
        raise TypeError(f"sort_every must be an int (steps between re-sorts, 0: never), got {sort_every!r}")
    if int(sort_every) < 0:
        raise ValueError(f"sort_every must be >= 0 (0: never re-sort), got {sort_every}")
    return int(sort_every)


class ReorderMixin:
    """The Z-order re-sort of a running simulation's spheres (see the module notes)."""

    def _init_reorder(self, sort_every, lo) -> None:
        """``lo``: the corner [length] the Morton cells count from (the build-time extent's, so
        that a restored snapshot sorts as the run it came from)."""
        self._sort_lo = np.asarray(lo, dtype=np.float64)
        sort_every = check_sort_every(sort_every)
        self.sort_every = sort_every
        self.sorts = 0  # re-sorts done
        self._order = None
        if sort_every == 0:
            return
        if self.pooled:
            raise ValueError("sort_every: a scene with sources or an active region recycles sphere slots and cannot be "
                             "re-sorted; pass sort_every=0")
        for feat in self.features:
            self._check_reorderable(feat)
        with wp.ScopedDevice(self.device):
            self._order = wp.array(np.arange(self.n, dtype=np.int32), dtype=wp.int32)

    def _check_reorderable(self, feat) -> None:
        if not getattr(feat, "supports_reorder", False):
            raise ValueError(f"sort_every: the feature {feat.name!r} does not support re-sorting the spheres "
                             "(wdem.feature.Feature.reorder); pass sort_every=0")

    @property
    def slot_ids(self) -> wp.array | None:
        """Scene index of the sphere in each slot of the device arrays, an (N,) int32 device array,
        when the simulation re-sorts its spheres (``sort_every > 0``); None otherwise (slot k holds
        sphere k, or in scenes with sources the sphere named by ``ids()``)."""
        return self._order

    def slot_sphere_ids(self) -> np.ndarray | None:
        """The id of the sphere in each slot of the device arrays, an (N,) int64 numpy array (pool
        scenes: its injection id, :meth:`ids`; re-sorting scenes: its scene index), or None where
        slot k holds sphere k. For reading device arrays such as ``sim.state`` by sphere."""
        if self.pooled:
            return self.pool.ids.numpy().astype(np.int64)
        if self._order is not None:
            return self._order.numpy().astype(np.int64)
        return None

    def to_scene_order(self, a: np.ndarray) -> np.ndarray:
        """The rows of ``a``, a host copy of a per-slot device array (e.g. ``sim.state.numpy()``),
        in the scene's sphere order: row i for sphere i (a re-sorting simulation moves them;
        otherwise ``a`` itself; pool scenes: slot order, see :meth:`ids`)."""
        order = self.slot_sphere_ids() if not self.pooled else None
        if order is None:
            return a
        out = np.empty_like(a)
        out[order] = a
        return out

    def to_slot_order(self, a: np.ndarray) -> np.ndarray:
        """The inverse of :meth:`to_scene_order`: per-sphere rows in the scene's order, moved to
        the device slots (for writing a device array such as ``sim.external_forces``)."""
        order = self.slot_sphere_ids() if not self.pooled else None
        return a if order is None else a[order]

    def _steps_to_sort(self) -> int:
        """Steps until the next re-sort (a large number when the simulation does not re-sort):
        the step loops end their chunks there."""
        if not self.sort_every:
            return 1 << 62
        return self.sort_every - self._steps % self.sort_every

    def _resort_if_due(self, redo: int) -> None:
        """After a chunk of steps and its status read (``redo`` steps to take again): re-sort at
        every multiple of ``sort_every`` steps."""
        if self.sort_every and redo == 0 and self._steps % self.sort_every == 0:
            self.resort()

    def resort(self) -> None:
        """Re-sort the spheres into Z-order now (the simulation does it every ``sort_every``
        steps; see :mod:`wdem.simulation.reorder`). Nothing a step depends on changes but the
        slots; the pair lists are rebuilt. Needs ``sort_every > 0`` at build."""
        if self._order is None:
            raise ValueError("resort: build the simulation with sort_every > 0 (Scene.build(sort_every=1000))")
        n = self.n
        dev = self.device
        src = self.state
        with wp.ScopedDevice(dev):
            keys = wp.empty(2 * n, dtype=wp.int32)
            slots = wp.empty(2 * n, dtype=wp.int32)
            lo = self._sort_lo
            wp.launch(_key_kernels(self.types), n, [src, self.types.V(*lo), self.types.F(1.0 / self._cell),
                                                   keys, slots])
            wp.utils.radix_sort_pairs(keys, slots, n)
            perm = slots[:n]
            inv = wp.empty(n, dtype=wp.int32)
            wp.launch(_invert, n, [perm, inv])
            if self._history:
                self._backup_history()
            # every per-sphere device array to its new slot
            for arr in (self._bufs[0], self._bufs[1], self.props, self._order, self._f_ext, self._f_acc,
                        self._t_acc, self.xref):
                permute(arr, perm)
            if self.health is not None:
                self.health.reorder(perm, inv)
            for feat in self.features:
                feat.reorder(perm, inv)
            if self._history:
                self._rename_backup(perm, inv)
            if self._partial:
                # every row: the slots moved (partial builds, wdem.neighbors)
                st = self.status.numpy()
                st[Status.FULL_BUILD] = 1
                self.status.assign(st)
            self._rebuild(src, team=self._team, backup=False)
        self.sorts += 1
        log.debug("wdem: spheres re-sorted at step %d", self._steps)

    def _backup_history(self) -> None:
        """The contact history of the current lists into the backup (grown until it fits: the
        lists are left alone when it overflows, one host read)."""
        nk = self._nk
        while True:
            wp.launch(nk.reset_word, 1, [self.status, Status.BACKUP_NEED])
            wp.launch(nk.backup_rows, self.n, [self.off, self.cnt, self.nbr, self.hist, self.status,
                                               self.backup_capacity, self.old_off, self.old_cnt, self.old_nbr,
                                               self.old_hist])
            need = int(self.status.numpy()[Status.BACKUP_NEED])
            if need <= self.backup_capacity:
                return
            self._allocate_backup(int(need * 1.25) + 64)

    def _rename_backup(self, perm: wp.array, inv: wp.array) -> None:
        """The backed-up history rows in their new slots, with the new sphere names, sorted."""
        n = self.n
        rename_rows, count_half, place_half, fill_half, sort_rows = _backup_kernels(self._H, self.half_list)
        permute(self.old_off, perm)
        permute(self.old_cnt, perm)
        if not self.half_list:
            wp.launch(rename_rows, n, [self.old_off, self.old_cnt, self.old_nbr, self.old_hist, inv])
            return
        total = int(self.status.numpy()[Status.BACKUP_NEED])
        cnt2 = wp.zeros(n, dtype=wp.int32)
        off2 = wp.zeros(n, dtype=wp.int32)
        counter = wp.zeros(1, dtype=wp.int32)
        cursor = wp.zeros(n, dtype=wp.int32)
        nbr2 = wp.zeros(max(total, 1), dtype=wp.int32)
        hist2 = wp.zeros(max(total, 1), dtype=self._H)
        wp.launch(count_half, n, [self.old_off, self.old_cnt, self.old_nbr, inv, cnt2])
        wp.launch(place_half, n, [cnt2, counter, off2])
        wp.launch(fill_half, n, [self.old_off, self.old_cnt, self.old_nbr, self.old_hist, inv, off2, cursor, nbr2,
                                 hist2])
        wp.launch(sort_rows, n, [off2, cnt2, nbr2, hist2])
        if total:
            wp.copy(self.old_nbr, nbr2, count=total)
            wp.copy(self.old_hist, hist2, count=total)
        wp.copy(self.old_off, off2)
        wp.copy(self.old_cnt, cnt2)
