"""The step pipeline of :class:`wdem.Simulation`: compiling the step kernels, launching a step
(features' hooks in order), CUDA graphs, the status words and overflow recovery; the
integration API features use (:mod:`wdem.feature`).
"""

from __future__ import annotations

import functools
import logging
import time

import numpy as np
import warp as wp

from dataclasses import dataclass

from ..feature import Feature
from ..neighbors import Status
from ..step import StepConfig, make_step_kernels
from . import threads as _threads
from .lists import _count_setting
from .threads import ThreadPlan

log = logging.getLogger("wdem")


@dataclass(frozen=True)
class SimStats:
    """Counters of a simulation (:meth:`Simulation.stats`).

    Attributes:
        steps: steps taken.
        list_builds: pair-list builds so far.
        pair_list_entries: entries (directed candidate pairs and plane entries) of the last build.
        pair_list_capacity: entries the pair list holds before it grows.
        history_backup_capacity: entries of the compact contact-history backup.
        cell_capacity: spheres one hash-grid bucket can hold: every sphere (the bins are compact,
            bucket by bucket, :mod:`wdem.neighbors`).
        graph_launches: captured CUDA step graphs replayed.
        pool_full: a source found no free slot (the pool capacity is too small).
        steps_redone: steps launched again because a buffer (pair list, history backup, cell grid,
            wall candidates) filled at a list build: the device halted there and skipped the rest of
            its chunk of steps; each growth also re-captures the CUDA step graph.
    """

    steps: int
    list_builds: int
    pair_list_entries: int
    pair_list_capacity: int
    history_backup_capacity: int
    cell_capacity: int
    graph_launches: int
    pool_full: bool
    steps_redone: int = 0



class PipelineMixin:
    """Compile, launch, capture and check the steps of a simulation."""

    #: CPU threads: the team runs a step's two passes in one hand-over, a native barrier
    #: (wdem.simulation.threads.NativeBarrier) between them; False: a Python hand-over for each
    FUSED_PASSES = True
    #: CPU threads: the other threads run this many steps per hand-over, each one native call, kept in step
    #: with thread 0 by native barriers (``_run_batch``); 1: one Python hand-over per step; None: 32. Read
    #: when the steps are recorded (the first step, and after the arrays are re-allocated)
    THREAD_BATCH = 32
    #: CPU threads: steps between two moves of the pair pass's range bounds (_balance_pair_pass), and
    #: the ratio of the slowest to the fastest share below which they stay
    BALANCE_STEPS = 50
    BALANCE_SLACK = 1.05

    def _compile(self, speed_cap: bool = False) -> None:
        cfg = StepConfig(
            types=self.types,
            law=self.law_key,
            parts=self.n_parts,
            n_planes=self.n_planes,
            external_force=self._external,
            speed_cap=speed_cap,
            half_list=self.half_list,
            extra_forces=self.walls is not None or self.bonds is not None or self._user_forces,
            max_registers=self._max_registers,
            fast_math=self._fast_math and self.device.is_cuda,
            split=self.threads > 1,
            cpu_loop=self.device.is_cpu and self.half_list,
            fold_history=self.history_folded,
            live_marks=self._live_marks,
            margins=self._fast_lists,
            row_stride=self.row_stride,
        )
        # the gather schedule's step kernel reads the walls' and bonds' accumulated forces without
        # clearing them (wdem.step.StepConfig.extra_forces): they are cleared before the providers add
        self._clear_accumulators = cfg.extra_forces and not cfg.half_list
        # the CPU's serial half list walks every sphere in one task (wdem.step): launched with dim 1
        self._serial_dim = 1 if (self.device.is_cpu and self.half_list and self.threads == 1) else self.n
        self._pre_step, self._step_kernel, self._integrate_kernel = make_step_kernels(cfg)
        self._step_block = self._choose_block_dim()
        self._graph = None  # a captured graph (or thread plan) holds the old kernels

    # the step kernel's registers per thread above which 128 threads per block beat 256: there two
    # 256-thread blocks at most fit on an SM (65536 registers). Measured on the 1M bed
    # (benchmarks/RESULTS.md): 95 registers (the resolved linear law) 2.72e9 against 2.53e9
    # particle-steps/s on an H100, 101 registers 2.60e9 against 2.53e9; 64 (plain linear) 2.98e9
    # against 3.02e9 on an H100 and 72 (plain Hertz) 3.48e9 against 3.56e9 on an H200, both better
    # at 256; 117 (resolved Hertz) alike at both on an H200
    SMALL_BLOCK_REGISTERS = 80
    LIST_GROWTH = 1.5  # a pair list that filled grows to at least this many times its capacity

    def _choose_block_dim(self) -> int:
        """CUDA threads per block of the step kernel: the user's (``set_launch``), 128 with sliced
        rows, or by the compiled kernel's registers per thread (loads its module): 128 above
        :attr:`SMALL_BLOCK_REGISTERS`, else 256. 256 on the CPU (unused there)."""
        if self._block_dim is not None:
            return self._block_dim
        if self.device.is_cuda and self.row_stride > 1:
            return 128  # sliced rows (an H100, 64 registers: 4.18e9 particle-steps/s against 4.13e9 at 256)
        if not self.device.is_cuda or not hasattr(wp, "get_cuda_kernel_properties"):
            return 256
        try:
            regs = wp.get_cuda_kernel_properties(self._step_kernel, self.device, block_dim=256)["register_count"]
        except Exception as exc:  # (an older Warp or driver: keep the plain scheme's choice)
            log.debug("wdem: step kernel properties unavailable (%s)", exc)
            return 256
        return 128 if regs > self.SMALL_BLOCK_REGISTERS else 256

    def _launch_serial_head(self, src) -> None:
        """The part of a step before the contact pass: book-keeping, sources, the list build when
        due, walls and bonds (one thread, in this order)."""
        self._launch_book_keeping(src)
        # the condition is the REBUILD word alone (a one-element view of the status array)
        wp.capture_if(self._rebuild_flag, on_true=lambda: self._rebuild(src))
        self._launch_accumulate(src)

    def _launch_book_keeping(self, src) -> None:
        wp.launch(self._pre_step, 1, [self.status, self.n, self.bsort], device=self.device)
        for feat in self.features:
            feat.before_step(src)  # sources inject

    def _launch_accumulate(self, src, split=None) -> None:
        if self._clear_accumulators:  # the gather schedule reads the accumulators without clearing them
            self._f_acc.zero_()
            if self.rotational:
                self._t_acc.zero_()
        for feat in self.features:
            if feat is split:
                feat.accumulate_head(src)  # its shares run on the threads (wdem.feature)
            else:
                feat.accumulate(src)  # walls, bonds: forces into ctx.forces / ctx.torques

    def _split_feature(self):
        """The feature whose ``accumulate`` the threaded step runs in shares beside the pair pass
        (wdem.feature): the last feature that adds forces, if it ``splits``; its adds into the
        per-sphere accumulators then come last, as on one thread (else None)."""
        adders = [f for f in self.features if type(f).accumulate is not Feature.accumulate]
        return adders[-1] if adders and adders[-1].splits else None

    def _launch_tail(self, src, dst, split) -> None:
        if split is not None:
            split.accumulate_tail(src)
        for feat in self.features:
            feat.after_step(dst)

    def _launch_one(self, parity: int) -> None:
        src, dst = self._bufs[parity], self._bufs[1 - parity]
        if self._team is not None:  # the CPU on several threads (wdem.simulation.threads)
            self._launch_threaded(parity, self._thread_plan())
            return
        self._launch_serial_head(src)
        f_ext = self._f_ext if self._external else self._dummy_v
        wp.launch(
            self._step_kernel,
            self._serial_dim,
            [src, dst, self.props, self.off, self.cnt, self.deg, self.nbr, self.share, self.hist, self.plane_p,
             self.plane_n,
             f_ext, self.xref, self._margin, self._params, self._table, self._gravity, self._dt_w,
             self._half_skin_sq,
             self.status, self._v_cap, self._f_acc, self._t_acc],
            device=self.device,
            block_dim=self._step_block,
        )
        if self._integrate_kernel is not None:
            wp.launch(
                self._integrate_kernel,
                self._serial_dim,
                [src, dst, self.props, self._f_acc, self._t_acc, f_ext, self.xref, self._margin, self._gravity,
                 self._dt_w, self._half_skin_sq, self.status, self._v_cap],
                device=self.device,
            )
        for feat in self.features:
            feat.after_step(dst)  # tied spheres follow their walls, orientations advance

    def _thread_plan(self) -> "ThreadPlan":
        """The threaded step's launches (wdem.simulation.threads), recorded once per set of arrays:
        per parity the serial head and tail as captured CPU graphs (when graphs are on and no
        feature is driven from the host) and the two passes' range launches."""
        if self._graph is not None:
            return self._graph
        graphs = self.use_graph and not any(f.needs_host for f in self.features)
        f_ext = self._f_ext if self._external else self._dummy_v
        plan = ThreadPlan()
        plan.pair_time = [0.0] * len(self._ranges)
        plan.split = split = self._split_feature()
        plan.status = self.status.numpy()  # on the CPU a view of the status words (no copy)
        raw = []  # per parity: the pair and gather shares' launches, not captured
        for parity in (0, 1):
            src, dst = self._bufs[parity], self._bufs[1 - parity]
            if graphs:
                with wp.ScopedCapture(device=self.device, force_module_load=None) as cap:
                    self._launch_book_keeping(src)
                plan.head.append(cap.graph)
                with wp.ScopedCapture(device=self.device, force_module_load=None) as cap:
                    self._launch_accumulate(src, split)
                plan.forces.append(cap.graph)
                # the list build as captured graphs, its per-sphere kernels over the threads' ranges
                # (a small scene's in one serial graph: a phase's hand-over would cost more)
                plan.rebuild.append(self._record_rebuild(src, threaded=self.n >= _threads.THREADED_BUILD_MIN))
                with wp.ScopedCapture(device=self.device, force_module_load=None) as cap:
                    self._launch_tail(src, dst, split)
                plan.tail.append(cap.graph)
            pair, gather = [], []
            raw.append(([], []))
            for part, (base, count) in enumerate(self._ranges):
                pair_args = [src, self.props, self.off, self.cnt, self.deg, self.nbr, self.share, self.hist,
                             self.plane_p, self.plane_n, self._params, self._table, self._dt_w, self.status,
                             self._tpos, self._rbuf, self._f_own, self._t_own, self._pair_bounds, part]
                gather_args = [src, dst, self.props, self._f_acc, self._t_acc, self._toff, self._tcnt, self._rbuf,
                               self._f_own, self._t_own, f_ext, self.xref, self._margin, self._gravity, self._dt_w,
                               self._half_skin_sq, self.status, self._v_cap, base, count]
                for out, kernel, args in ((pair, self._step_kernel, pair_args),
                                          (gather, self._integrate_kernel, gather_args)):
                    # one task per range (the kernels walk it): dim 1
                    launch = functools.partial(wp.launch, kernel, 1, args, device=self.device)
                    if split is not None and out is pair:  # the split feature's share first
                        launch = functools.partial(_in_turn, functools.partial(split.accumulate_part, src, part,
                                                                               len(self._ranges)), launch)
                    raw[parity][0 if out is pair else 1].append(launch)
                    if self.use_graph:
                        # each range's launch as its own captured CPU graph: a replay is one native call
                        # that releases the GIL (wp.launch packs its ~20 arguments in Python each time)
                        with wp.ScopedCapture(device=self.device, force_module_load=None) as cap:
                            launch()
                        launch = functools.partial(wp.capture_launch, cap.graph)
                    if out is pair:
                        launch = functools.partial(_timed, plan.pair_time, part, launch)  # (balance_pair_pass)
                    out.append(launch)
            plan.passes.append([pair, gather])
            if self.use_graph and self.FUSED_PASSES:
                # the team runs both passes in one hand-over, with the native barrier between them
                bar = self._barrier.waits
                plan.fused.append([[functools.partial(_in_turn, pair[k], bar[k], gather[k])
                                    for k in range(len(self._ranges))]])
        batch = _count_setting("THREAD_BATCH", self.THREAD_BATCH, 32, "steps") if graphs else 1
        if self.FUSED_PASSES and batch > 1:
            self._record_batches(plan, raw, batch)
        self._graph = plan
        return plan

    def _record_batches(self, plan: "ThreadPlan", raw: list, steps: int) -> None:
        """The batched threaded step (:meth:`_run_batch`): per parity, thread 0's share of one step and
        every other thread's shares of ``steps`` (:attr:`THREAD_BATCH`) steps, each one captured CPU graph with the
        native barriers inside (before the pair pass, between the passes, after the gather pass) and the
        pair shares bracketed by a clock (their times balance the shares, ``_balance_pair_pass``)."""
        bar = self._barrier
        plan.batch_steps = steps  # (what _run_batch passes over: the recorded length)
        plan.clock = clock = _threads.RangeClock(len(self._ranges), self.device)

        def one_step(k: int, parity: int) -> None:
            bar.launch(k)
            clock.launch(k, True)
            raw[parity][0][k]()
            clock.launch(k, False)
            bar.launch(k)
            raw[parity][1][k]()
            bar.launch(k)

        for parity in (0, 1):
            with wp.ScopedCapture(device=self.device, force_module_load=None) as cap:
                one_step(0, parity)
            plan.step0.append(cap.graph)
            batch = [None]
            for k in range(1, len(self._ranges)):
                with wp.ScopedCapture(device=self.device, force_module_load=None) as cap:
                    for s in range(plan.batch_steps):
                        one_step(k, (parity + s) % 2)
                batch.append(functools.partial(wp.capture_launch, cap.graph))
            plan.batch.append(batch)

    def _launch_threaded(self, parity: int, plan: "ThreadPlan", head: bool = True) -> None:
        """One step on several CPU threads: book-keeping and sources, the list build when due (its
        per-sphere kernels over the threads), walls and bonds, the two range-parallel passes, the tail.
        ``head=False``: the step's book-keeping has run already (a batch ended before its build)."""
        src, dst = self._bufs[parity], self._bufs[1 - parity]
        if head:
            if plan.head:
                wp.capture_launch(plan.head[parity])
            else:
                self._launch_book_keeping(src)
        if plan.status[Status.REBUILD]:
            if plan.rebuild:
                self._replay_rebuild(plan.rebuild[parity])
            else:
                self._rebuild(src, team=self._team)
        if plan.forces:
            wp.capture_launch(plan.forces[parity])
        else:
            self._launch_accumulate(src, plan.split)
        self._team.run(plan.passes[parity], timed=True, fused=plan.fused[parity] if plan.fused else None)
        if plan.fused:
            self._barrier.check()
        plan.timed_steps += 1
        if plan.timed_steps >= self.BALANCE_STEPS:
            self._balance_pair_pass(plan)
        if plan.tail:
            wp.capture_launch(plan.tail[parity])
        else:
            self._launch_tail(src, dst, plan.split)

    def _launch_batched(self, nsteps: int, plan: "ThreadPlan") -> None:
        """``nsteps`` steps on the CPU threads in batches of :meth:`_run_batch`; a step with a list build
        and a step that the adaptive team gives to the calling thread alone (``ThreadTeam.run``) go
        through :meth:`_launch_threaded`."""
        k = 0
        while k < nsteps:
            if self._team.team_due():
                done, build = self._run_batch(self._steps + k, nsteps - k, plan)
                k += done
                if build:  # the step's book-keeping ran in the batch; its build and passes follow
                    self._launch_threaded((self._steps + k) % 2, plan, head=False)
                    k += 1
            else:
                self._launch_threaded((self._steps + k) % 2, plan)
                k += 1

    def _run_batch(self, step0: int, nsteps: int, plan: "ThreadPlan") -> tuple[int, bool]:
        """Up to ``min(nsteps, THREAD_BATCH)`` steps from step ``step0`` with one hand-over: every other
        thread replays its recorded batch of steps (one native call, which needs no GIL), and thread 0
        steps alongside, each step the book-keeping (its rebuild flag read), walls and bonds, its share of
        the passes (one graph, the three barriers inside) and the tail. The same kernels in the same
        order on the same ranges as :meth:`_launch_threaded`, so the same bits. A step that needs a list
        build ends the batch after its book-keeping (the build's kernels run in shares on the team,
        which the recorded batches do not hold), as does the adaptive team's wish to run alone and the
        last step asked for: thread 0 then passes the other threads' remaining barriers with the
        device's halt word set, so that their remaining steps do nothing, and restores the word.
        Returns the steps completed and whether the next one's build is due (its book-keeping done).

        Python hand-overs cost 30-60 us a step on a 2-core VM (one per phase of the team, and every
        barrier waited on from Python hands the GIL over); a native barrier about 1 us."""
        team, bar, st = self._team, self._barrier, plan.status
        waits0 = bar.waits[0]
        batch = plan.batch_steps  # (recorded: THREAD_BATCH when the plan was made)
        first = step0 % 2
        result = [0, False]
        halt = [None]  # the halt word saved while the remaining recorded steps are passed over

        def skip_rest() -> None:
            if halt[0] is None:
                halt[0] = int(st[Status.HALT])
                st[Status.HALT] = 1  # the remaining recorded steps do nothing (every step kernel checks it)

        def main() -> None:
            s = 0
            try:
                while s < batch and s < nsteps and (s == 0 or team.team_due()):
                    parity = (first + s) % 2
                    wp.capture_launch(plan.head[parity])
                    if st[Status.REBUILD]:
                        result[1] = True
                        break
                    wp.capture_launch(plan.forces[parity])
                    t = time.perf_counter()
                    wp.capture_launch(plan.step0[parity])
                    team.account(time.perf_counter() - t)
                    bar.check()
                    plan.timed_steps += 1
                    if plan.timed_steps >= self.BALANCE_STEPS:
                        # (the other threads wait before their next pair share: the bounds may move)
                        plan.pair_time[:] = plan.clock.take()
                        self._balance_pair_pass(plan)
                    wp.capture_launch(plan.tail[parity])
                    s += 1
                result[0] = s
                if s < batch:
                    skip_rest()
                    for _ in range(3 * (batch - s)):
                        waits0()
            except BaseException:
                skip_rest()
                bar.abort()  # (the other threads' remaining waits return at once)
                raise

        try:
            team.run_each([main] + plan.batch[first][1:])
        finally:
            if halt[0] is not None:
                st[Status.HALT] = halt[0]
        return result[0], result[1]

    def _balance_pair_pass(self, plan: "ThreadPlan") -> None:
        """Move the pair pass's range bounds so that the threads' shares take equal time: each
        range's measured time over the last :attr:`BALANCE_STEPS` steps, spread evenly over its
        spheres, gives the cost up to every index, and each bound goes half way to where that cost
        is an equal share. The pair pass writes only its own spheres' rows and reactions, so the
        results do not depend on the bounds (``tests/test_threads.py``); the kernels read them at
        each launch, so nothing is recorded again. Rows differ in cost (a half list's lower-index
        rows hold more entries, a dense region more contacts): on the 2,704-sphere column collapse
        the upper half's share took 78 us against 140 us for the lower before."""
        times = plan.pair_time
        bounds = self._pair_view
        parts = len(times)
        total = float(sum(times))
        plan.timed_steps = 0
        if total <= 0.0 or max(times) < self.BALANCE_SLACK * min(times):
            for k in range(parts):
                times[k] = 0.0
            return
        edges = [int(b) for b in bounds]
        cum = [0.0]
        for k in range(parts):
            cum.append(cum[-1] + times[k])
            times[k] = 0.0
        new = list(edges)
        for j in range(1, parts):
            goal = total * j / parts
            k = max(i for i in range(parts) if cum[i] <= goal)  # the range in which the share ends
            span = edges[k + 1] - edges[k]
            at = edges[k] + (goal - cum[k]) / (cum[k + 1] - cum[k]) * span if cum[k + 1] > cum[k] else edges[k]
            new[j] = int(round(edges[j] + 0.5 * (at - edges[j])))
        for j in range(1, parts):  # each share keeps at least one sphere
            new[j] = min(max(new[j], new[j - 1] + 1), edges[-1] - (parts - j))
        bounds[:] = new

    def _capture(self) -> None:
        # Kernels load during the capture itself (CPU, and CUDA drivers from 12.3 on; older
        # drivers load every module first, Warp's default there). Forcing that load everywhere
        # would compile every Warp module the process has imported, e.g. all of Newton's when
        # wdem is embedded in a Newton scene: minutes on a CPU.
        with wp.ScopedCapture(device=self.device, force_module_load=None) as cap:
            for k in range(self.graph_steps):
                self._launch_one(k % 2)
        self._graph = cap.graph

    def _launch(self, nsteps: int) -> None:
        """Launch ``nsteps`` steps starting from parity ``self._steps % 2`` (no host sync)."""
        parity = self._steps % 2
        k = 0
        host = [f for f in self.features if f.needs_host]
        if self._team is not None:
            # the CPU on several threads: a step at a time (host-driven walls updated before each)
            plan = self._thread_plan()
            if plan.fused:
                self._barrier.reset()  # (no thread waits at it between two runs of the team)
            with self._team.stepping():
                if plan.batch and not host:
                    self._launch_batched(nsteps, plan)
                    return
                for k in range(nsteps):
                    for p in host:
                        p.host_step(self._steps + k)
                    self._launch_threaded((self._steps + k) % 2, plan)
            return
        if host:
            # a Python callable drives a wall: the host updates it before every step (no graph)
            for k in range(nsteps):
                for p in host:
                    p.host_step(self._steps + k)
                self._launch_one((self._steps + k) % 2)
            return
        if self.use_graph and nsteps >= self.graph_steps:
            if parity == 1:
                self._launch_one(1)
                k += 1
            if self._graph is None:
                try:
                    self._capture()
                except RuntimeError as exc:  # e.g. a driver without conditional graph nodes
                    log.warning("wdem: CUDA graph capture failed (%s); stepping without graphs", exc)
                    self.use_graph = False
                    self._graph = None
                    while k < nsteps:
                        self._launch_one((self._steps + k) % 2)
                        k += 1
                    return
            while nsteps - k >= self.graph_steps:
                try:
                    wp.capture_launch(self._graph)
                    self.graph_launches += 1
                except RuntimeError as exc:  # the driver could not instantiate the graph
                    log.warning("wdem: CUDA graph launch failed (%s); stepping without graphs", exc)
                    self.use_graph = False
                    self._graph = None
                    break
                k += self.graph_steps
            parity = 0
        while k < nsteps:
            self._launch_one((self._steps + k) % 2)
            k += 1

    def _check_status(self) -> int:
        """Read the status words; handle overflow (returns steps to redo) and non-finite states."""
        st = self.status.numpy()
        grown = [feat.check_status(st) for feat in self.features]  # warnings; a feature's buffer that filled
        done = int(st[Status.STEPS])
        if st[Status.NAN_INDEX] < self.n:
            idx = int(st[Status.NAN_INDEX])
            if self.threads > 1:
                idx = self._first_non_finite(done, idx)
            self._steps = done
            ids = self.slot_sphere_ids()
            if ids is not None and not self.pooled:
                idx = int(ids[idx])  # a re-sorted scene: the scene's index of the slot's sphere
            raise FloatingPointError(
                f"wdem: non-finite state at step {done} (t = {done * self.dt:.6g}) for sphere {idx}; "
                f"dt = {self.dt:.4g} against a critical estimate of {self.dt_critical:.4g}: reduce dt, or check "
                "the input (initial overlaps, stiffness)"
            )
        if not st[Status.OVERFLOW]:
            if done != self._steps:
                raise RuntimeError(f"wdem: internal error: device ran {done} steps, host expected {self._steps}")
            if self.health is not None and self._v_cap == 0.0 and self.health.due():
                self.health.check()  # wdem.health: one survey kernel, then its small arrays are read
            self._watch_build_rate(int(st[Status.BUILDS]))
            self._watch_fast(int(st[Status.BUILDS]))
            self._grow_ahead(int(st[Status.NEEDED]))
            self._grow_backup_ahead(int(st[Status.BACKUP_NEED]))
            return 0
        # an overflow: the device halted at step ``done``; grow what filled and redo the steps since
        if self._history and st[Status.BACKUP_NEED] > self.backup_capacity:
            # the history backup filled: the rebuild stopped before touching the lists, which stay
            need = int(st[Status.BACKUP_NEED])
            if need > self.capacity:
                raise RuntimeError(f"wdem: internal error: {need} springs to back up in a list of {self.capacity}")
            grown = max(int(need * 1.25) + 64, int(self.backup_capacity * 1.5))
            log.info("wdem: history backup from %d to %d entries", self.backup_capacity, min(grown, self.capacity))
            self._allocate_backup(grown)
        elif any(grown):
            pass  # a feature's buffer (static-wall candidates) filled at the rebuild and grew; it is redone
        else:
            # the pair list filled: it grows to at least LIST_GROWTH times its capacity (a bed that compacts, a
            # drum's fill falling in, would otherwise halt and re-capture its graph at every few % more
            # entries), and the last valid rows are restored (the failed build placed its rows already)
            need = int(st[Status.NEEDED])
            capacity = self.capacity
            if need > self.capacity:
                capacity = max(int(self.capacity * self.LIST_GROWTH), int(need * 1.15) + 64)
                log.info("wdem: pair list from %d to %d entries", self.capacity, capacity)
            self._allocate_lists(capacity, keep=True)
        redo = self._steps - done
        self.steps_redone += redo
        self._steps = done
        st[Status.OVERFLOW] = 0
        st[Status.HALT] = 0
        st[Status.REBUILD] = 1
        # partial builds: the failed build gave its moved spheres new references; the restored lists are
        # from before it, so the redone build lists every sphere
        st[Status.FULL_BUILD] = 1
        self.status.assign(st)
        self._graph = None
        return redo

    def _first_non_finite(self, done: int, fallback: int) -> int:
        """The smallest index of a sphere whose state after step ``done`` is not finite (on several
        CPU threads the kernels' ``atomic_min`` of it is not thread-safe, so it is read here)."""
        st = self._bufs[done % 2].numpy()
        bad = np.zeros(self.n, dtype=bool)
        for name in st.dtype.names:
            col = st[name].reshape(self.n, -1)
            bad |= ~np.isfinite(col).all(axis=1)
        hits = np.flatnonzero(bad)
        return int(hits[0]) if hits.size else fallback

    def invalidate_graph(self) -> None:
        """Drop the captured CUDA step graph: call after re-allocating or swapping a device array
        or changing a launch argument that the graph holds (it is captured again when needed)."""
        self._graph = None

    def add_feature(self, feature: Feature, forces: bool = True) -> None:
        """Join ``feature`` (a :class:`wdem.feature.Feature`) to the step pipeline, after the
        built-in ones: its hooks are called every step from now on (e.g. a coupling to a
        structural solver). ``forces``: it adds forces in ``accumulate`` (the step kernel then
        reads the accumulators; one recompilation)."""
        if not isinstance(feature, Feature):
            raise TypeError(f"add_feature: expected a wdem.feature.Feature, got {type(feature).__name__}")
        if feature in self.features:
            raise ValueError("add_feature: this feature is already part of the simulation")
        if self.sort_every:
            self._check_reorderable(feature)
        if forces and not (self.half_list or self.walls is not None or self.bonds is not None or self._user_forces):
            V = self.types.V
            self._f_acc = wp.zeros(self.n, dtype=V, device=self.device)
            self._t_acc = wp.zeros(self.n if self.rotational else 1, dtype=V, device=self.device)
        if forces and self.health is not None:
            self.health.note_source(f"the force feature {feature.name!r}")
        if forces and not self._user_forces:
            self._user_forces = True
            self._compile()
        self.features.append(feature)
        self._graph = None

    def capture_graph(self) -> None:
        """Capture the CUDA step graph now (it launches nothing), e.g. outside a timed region."""
        if self.device.is_cuda and self.use_graph and self._graph is None:
            self._capture()

    def set_launch(self, block_dim: int | None = None, max_registers: int | None = None,
                   fast_math: bool | None = None) -> None:
        """Launch options of the step kernel, for tuning and benchmarks (the defaults are tuned):
        CUDA threads per block (default: 128 with sliced rows or when the compiled kernel needs more
        than 80 registers per thread, else 256),
        a register cap per thread (0: the compiler's choice; the default with sliced rows is
        ``SLICED_REGISTERS``, 64, else 0) and fast math (see
        :meth:`wdem.Scene.build`). Recompiles as needed and drops the CUDA graph."""
        if block_dim is not None:
            if int(block_dim) < 1:
                raise ValueError(f"set_launch: block_dim must be >= 1, got {block_dim!r}")
            self._block_dim = int(block_dim)
            self._step_block = self._block_dim
        recompile = False
        if max_registers is not None and int(max_registers) != self._max_registers:
            if int(max_registers) < 0:
                raise ValueError(f"set_launch: max_registers must be >= 0, got {max_registers!r}")
            self._max_registers, recompile = int(max_registers), True
        if fast_math is not None:
            if not isinstance(fast_math, (bool, np.bool_)):
                raise TypeError(f"set_launch: fast_math must be True or False, got {fast_math!r}")
            if bool(fast_math) != self._fast_math:
                self._fast_math, recompile = bool(fast_math), True
        if recompile:
            self._compile()
        self._graph = None

    @property
    def launch_options(self) -> dict:
        """The step kernel's launch options (``block_dim``, ``max_registers``, ``fast_math``)."""
        return {"block_dim": self._step_block, "max_registers": self._max_registers,
                "fast_math": self._fast_math and self.device.is_cuda}

    @property
    def step_kernel(self):
        """The compiled step kernel (for profiling, e.g. ``wp.get_cuda_kernel_properties``)."""
        return self._step_kernel

    def stats(self) -> "SimStats":
        """Named counters of the run so far (one host read of the status words)."""
        st = self.status.numpy()
        return SimStats(
            steps=self._steps,
            list_builds=int(st[Status.BUILDS]),
            pair_list_entries=int(st[Status.NEEDED]),
            pair_list_capacity=int(self.capacity),
            history_backup_capacity=int(getattr(self, "backup_capacity", 0)),
            cell_capacity=int(self._grid.bins.shape[0]),
            graph_launches=int(self.graph_launches),
            pool_full=bool(st[Status.POOL]),
            steps_redone=int(self.steps_redone),
        )

    def restore_steps(self, steps: int) -> None:
        """Set the step count after the checkpoint arrays were restored (snapshots)."""
        steps = int(steps)
        if steps < 0:
            raise ValueError(f"restore_steps: steps must be >= 0, got {steps}")
        self._steps = steps
        self._graph = None
        if self.threads > 1:
            self._transpose_rows()  # the restored rows' transposed index (the split half list)
        if self.health is not None:
            self.health.baseline()  # the energy reference of the restored state

    def step(self, n: int = 1) -> None:
        """Advance ``n`` time steps."""
        n = int(n)
        if n < 0:
            raise ValueError(f"step: n must be >= 0, got {n}")
        remaining = n
        while remaining > 0:
            # (a chunk ends at a re-sort, wdem.simulation.reorder)
            chunk = min(remaining, self.check_interval, self._steps_to_sort())
            self._launch(chunk)
            self._steps += chunk
            remaining -= chunk
            redo = self._check_status()
            remaining += redo
            self._resort_if_due(redo)

    def checkpoint_arrays(self) -> dict[str, wp.array]:
        """The device arrays that, with ``steps`` and ``capacity``, determine every later step.

        :mod:`wdem.io.snapshot` saves and restores exactly these (name -> array): a feature that
        adds device state registers its arrays here (a force provider through its ``arrays()``).
        Pair-list arrays have ``capacity`` entries: restore into them after
        ``resize_lists(capacity)``, and fetch this dict again after any re-allocation.
        Everything else (properties, planes, parameters, dt) follows from the scene and the
        build arguments.
        """
        arrays = {"state0": self._bufs[0], "state1": self._bufs[1], "status": self.status, "xref": self.xref,
                  "off": self.off, "cnt": self.cnt, "deg": self.deg, "nbr": self.nbr, "share": self.share,
                  "f_acc": self._f_acc,
                  "t_acc": self._t_acc}
        if self._history:
            arrays.update(hist=self.hist, old_off=self.old_off, old_cnt=self.old_cnt, old_nbr=self.old_nbr,
                          old_hist=self.old_hist)
        if self._f_ext is not None:
            arrays["f_ext"] = self._f_ext
        if self._fast_lists:
            arrays["margin"] = self._margin  # each sphere's extra list margin since the last build
        if self._order is not None:
            # a re-sorting simulation's slot-to-sphere table, and its properties in slot order
            arrays.update(slot_ids=self._order, props=self.props)
        if self.pooled:
            # sources write sphere properties and read the cell bins between rebuilds
            arrays.update(props=self.props, cell_counts=self._grid.counts, cell_bins=self._grid.bins,
                          cell_start=self._grid.start)
        for feat in self.features:  # walls, bonds: their own state, by unique names
            for name, arr in feat.checkpoint_arrays().items():
                if name in arrays:
                    raise RuntimeError(f"wdem: checkpoint array name {name!r} used twice")
                arrays[name] = arr
        return arrays

    @property
    def external_forces(self) -> wp.array:
        """Per-sphere external force, a (N,) device array of vec3 [force] (zero-copy, writable from
        Warp code between steps), in slot order: entry k acts on sphere ``sim.slot_ids[k]`` when
        the simulation re-sorts its spheres (``sort_every``), else on sphere k. First access
        switches the feature on (one recompilation)."""
        if self._f_ext is None:
            self._f_ext = wp.zeros(self.n, dtype=self.types.V, device=self.device)
        if not self._external:
            self._external = True
            if self.health is not None:
                self.health.note_source("external forces")
            self._compile()
            self._graph = None
        return self._f_ext

    def set_external_forces(self, forces) -> None:
        """Set the per-sphere external force [force]: a (N, 3) array in the scene's sphere order,
        kept until changed (it follows the spheres through re-sorts)."""
        arr = np.asarray(forces, dtype=self._np_float)
        if arr.shape != (self.n, 3):
            raise ValueError(f"set_external_forces: expected shape ({self.n}, 3), got {arr.shape}")
        if not np.all(np.isfinite(arr)):
            raise ValueError(f"set_external_forces: row {int(np.argwhere(~np.isfinite(arr))[0][0])} is not finite")
        self.external_forces.assign(self.to_slot_order(arr))


def _timed(acc: list, k: int, call) -> None:
    """Call ``call`` and add its wall time [s] to ``acc[k]``."""
    t = time.perf_counter()
    call()
    acc[k] += time.perf_counter() - t


def _in_turn(*calls) -> None:
    """Call each of ``calls`` in order (one thread's launches of a phase)."""
    for call in calls:
        call()
