"""The CPU step on several cores: index ranges of one kernel on concurrent Python threads.

Warp runs a CPU kernel launch on the calling thread, and the launch releases the GIL while
the native kernel runs. So launches of the same kernel over disjoint index ranges, issued
from several Python threads, run on several cores at once. :class:`ThreadTeam` keeps
``T - 1`` worker threads; the caller is the team's thread 0.

**What runs in parallel, and why the results do not depend on the thread count.** The
contact pass of the CPU's half list (each contact computed once, in the row of its
lower-index sphere) scatters the reaction onto the other sphere, which is a write into
another thread's range (and Warp's CPU ``atomic_add`` is a plain read-modify-write, not
thread-safe). The threaded step therefore splits it in two passes (:mod:`wdem.step`, the
split half list), separated by a fork-join:

1. the pair pass, over ranges of spheres: each row's contacts and their history, each
   entry's reaction on the neighbour (force and torque, one 24 B record with rotation) in its
   slot of a transposed layout (the slots of the entries naming sphere ``j`` are contiguous,
   in ascending owner order; built serially at each list build), and the row's own sum;
2. the gather pass, over the same ranges: per sphere, the wall and bond forces, the
   reactions in its contiguous slots, its own row sum, then the leapfrog update.

Every thread writes only its own spheres and entries, with no atomics, and every sum is
taken in the serial half list's order, so the results are bitwise those of one thread for
any thread count (``tests/test_threads.py``). The list build, when due (the host reads the
rebuild flag between steps), runs its per-sphere kernels over the ranges too (from
:data:`THREADED_BUILD_MIN` spheres; smaller scenes replay it as one captured serial graph):
the count and fill kernels (each writes its own row, and merges its own springs) and the
rolling shares.
Everything else stays on one thread, in order, as captured CPU graphs replayed by thread 0:
the book-keeping kernel, sources, the build's cell binning, row placement, history backup,
degrees and transposed layout (atomic counters, or serial by nature), walls and bonds (their
kernels scatter wall loads and bond forces with atomics) and the orientation update.

**Cost.** Per step, two fork-join hand-overs (15-90 us each with two threads on a 2-core VM;
``threading.Barrier`` costs twice that, and a Python spin-wait far more, the GIL's switch
interval being 5 ms) and three captured-graph replays. Each range's launch is its own captured
CPU graph, one native call that releases the GIL (a recorded ``wp.Launch`` re-packs its ~20
arguments in Python under the GIL, about 70 us), and walks its range in one task (Warp copies a
CPU kernel's argument block for every task). Against the serial half list the two passes add
the reaction records' writes and their gather: on a settled bed of 27,000 spheres (one AMD EPYC
core) the serial contact and integration kernels took 6.7 + 1.3 ms (one pass since), the two passes 6.6 + 1.8 ms
on one thread and 3.4 + 0.9 ms on two; two threads run the bed 1.6-1.7x faster than one
(``benchmarks/RESULTS.md``). A step of a few thousand spheres (under a millisecond) gains less,
so ``threads=None`` uses all cores only from :data:`MIN_SPHERES_PER_THREAD` spheres per thread.
A list build costs about 50 ms on one thread and 30 ms on two at 27,000 spheres (every 100-250
steps in a settled bed, every 25-50 in a flow).
"""

from __future__ import annotations

import _thread
import logging
import os
import threading
import weakref

log = logging.getLogger("wdem")

__all__ = ["MIN_SPHERES_PER_THREAD", "THREADED_BUILD_MIN", "ThreadPlan", "ThreadTeam", "available_cores",
           "resolve_threads", "split_ranges"]

MIN_SPHERES_PER_THREAD = 1250  # threads=None: fewer spheres per thread gain too little to pay the hand-overs
# below this many spheres a list build replays as one captured serial graph (its per-sphere kernels on the
# threads cost Python launches, about 15 of 50-150 us each). Measured on a 2-core AMD EPYC, 12,000 steps of
# the small flows (benchmarks/small_flows.py, 2,600-2,700 spheres, 224-250 builds): built on the threads
# the collapse took 0.87 and 0.92 of the serial-build time, the silo 0.97 and 0.97 (20,000 steps, 520
# builds: collapse 0.92 and 0.97, silo 1.03 and 0.93); so every threaded scene (from
# 2 x MIN_SPHERES_PER_THREAD spheres) builds on the threads
THREADED_BUILD_MIN = 2 * MIN_SPHERES_PER_THREAD


def available_cores() -> int:
    """Cores this process may run on (its CPU affinity where the platform reports it)."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:  # macOS, Windows
        return max(1, os.cpu_count() or 1)


def resolve_threads(threads, n_spheres: int, is_cpu: bool, half_list: bool) -> int:
    """The thread count of a build: ``threads`` validated (None: all cores, as far as the scene
    has :data:`MIN_SPHERES_PER_THREAD` spheres per thread)."""
    if threads is not None:
        if isinstance(threads, bool) or not isinstance(threads, int) or threads < 1:
            raise ValueError(f"threads must be an integer >= 1 or None (all cores), got {threads!r}")
        if not is_cpu and threads != 1:
            raise ValueError(f"threads={threads} applies to device='cpu' only: a CUDA device runs one GPU "
                             "thread per sphere; leave threads=None there")
        if threads > 1 and not half_list:
            raise ValueError(f"threads={threads} needs the half-list schedule (half_list=None or True): the "
                             "full-list gather schedule runs on one CPU thread")
        return threads
    if not is_cpu or not half_list:
        return 1
    return max(1, min(available_cores(), n_spheres // MIN_SPHERES_PER_THREAD))


def split_ranges(n: int, threads: int) -> list[tuple[int, int]]:
    """``threads`` contiguous (base, count) index ranges covering 0 .. n (the first get the remainder)."""
    q, r = divmod(n, threads)
    out, base = [], 0
    for t in range(threads):
        c = q + (1 if t < r else 0)
        out.append((base, c))
        base += c
    return out


class ThreadPlan:
    """The recorded launches of a threaded step, per parity (state buffer ``parity`` -> ``1 - parity``):
    ``head``, ``forces`` and ``tail`` captured CPU graphs of the serial parts (empty lists: launched
    directly) and ``passes`` the two phases (pair pass, gather pass) of per-thread range graphs."""

    def __init__(self) -> None:
        self.head: list = []  # book-keeping and sources
        self.forces: list = []  # walls and bonds (after the list build, when one is due)
        self.tail: list = []
        self.rebuild: list = []  # small scenes: the serial list build, captured (else built on the threads)
        self.passes: list = []
        self.status = None  # the host's view of the status words (the list build is decided there)


class ThreadTeam:
    """``threads - 1`` worker threads and the caller, running phases of range launches.

    :meth:`run` takes a list of phases, each a list of ``threads`` callables (one per thread,
    typically the replay of a range's captured graph); thread ``t`` runs ``phase[t]``, and no thread
    starts phase ``p + 1`` before every thread has finished phase ``p``. Each phase is a fork
    and a join over a pair of locks per worker (a hand-over costs 15-90 us on a 2-core VM, about
    half a ``threading.Barrier`` wait)."""

    def __init__(self, threads: int) -> None:
        if threads < 2:
            raise ValueError(f"ThreadTeam needs at least 2 threads, got {threads}")
        self.threads = int(threads)
        self._start()

    def _start(self) -> None:
        self._pid = os.getpid()  # a forked child has none of these threads: run() starts its own
        self._go = [_thread.allocate_lock() for _ in range(1, self.threads)]
        self._done = [_thread.allocate_lock() for _ in range(1, self.threads)]
        for lock in self._go + self._done:
            lock.acquire()  # held: a worker waits on its go lock, the caller on the done locks
        self._state = {"phase": None, "stop": False, "error": None}
        self._workers = [threading.Thread(target=ThreadTeam._work, name=f"wdem-cpu-{t}", daemon=True,
                                          args=(t, self._go[t - 1], self._done[t - 1], self._state))
                         for t in range(1, self.threads)]
        for w in self._workers:
            w.start()
        weakref.finalize(self, ThreadTeam._stop, self._state, self._go, self._workers)

    @staticmethod
    def _stop(state: dict, go: list, workers: list) -> None:
        state["stop"] = True
        for lock in go:
            lock.release()
        for w in workers:
            w.join(timeout=1.0)

    @staticmethod
    def _work(t: int, go, done, state: dict) -> None:
        while True:
            go.acquire()
            if state["stop"]:
                return
            try:
                state["phase"][t]()
            except BaseException as exc:  # noqa: BLE001 (re-raised by the caller)
                state["error"] = exc
            done.release()

    def run(self, phases: list) -> None:
        """Run the phases on all threads (this thread is thread 0); returns when all are done."""
        if self._pid != os.getpid():
            self._start()  # this process was forked from the one that started the workers
        state = self._state
        if state["stop"]:
            raise RuntimeError("wdem: the CPU thread team was closed")
        for phase in phases:
            state["phase"] = phase
            for lock in self._go:
                lock.release()
            own = None
            try:
                phase[0]()
            except BaseException as exc:  # noqa: BLE001 (the workers finish this phase first)
                own = exc
            for lock in self._done:
                lock.acquire()
            state["phase"] = None
            if own is not None:
                raise own
            if state["error"] is not None:
                err, state["error"] = state["error"], None
                raise RuntimeError("wdem: a CPU worker thread failed") from err

    def close(self) -> None:
        """Stop the worker threads (also done when the team is garbage-collected)."""
        if not self._state["stop"]:
            ThreadTeam._stop(self._state, self._go, self._workers)
