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
split half list), separated by a hand-over between the threads:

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
rolling shares. It is recorded once as captured graphs (the serial launches between those
kernels as one graph each, the kernels as one graph per range) and replayed.
The mesh walls' contact kernel runs in the pair pass too, each thread over its share of the
spheres near a wall, beside its range of rows: each sphere writes its own wall force and history,
and the reactions on the wall's vertices go as items into the sphere's own region of a stream,
which one thread adds up after the passes in the order one thread would have added them
(:mod:`wdem.coupling.mesh`, :meth:`wdem.feature.Feature.accumulate_part`). This needs the walls to
be the last feature that adds forces (else they stay on one thread, as do beams, deformed
meshes and scenes with sources, whose contacts are searched per step).
Everything else stays on one thread, in order, as captured CPU graphs replayed by thread 0:
the book-keeping kernel, sources, the build's cell binning, row placement, history backup,
degrees and transposed layout (atomic counters, or serial by nature), bonds (their kernels
scatter bond forces with atomics), the wall reactions' sum and the orientation update.

**Cost.** A Python hand-over between the threads (:class:`ThreadTeam`) costs about 30 us with two
threads on a 2-core VM while they spin, 50-60 us when a woken thread must be scheduled, and so does
every wait on a barrier made from Python by two threads at once (each hands the GIL over). A
:class:`NativeBarrier` is a wait on an atomic counter inside a one-thread Warp kernel (about 1 us; it
spins a few microseconds, then yields the core at each look, then sleeps between looks, so that a
partner a busy host keeps off the cores gets one). So the steps run in batches
(``PipelineMixin.THREAD_BATCH``, 32; ``_run_batch``): each other thread replays its recorded shares of
32 steps in one native call, which needs no GIL, with the barriers inside (before its pair share,
between the passes, after its gather share), while thread 0 steps alongside: the book-keeping (it reads
the rebuild flag), walls and bonds, its own shares (one recorded graph with the same barriers), the
tail. A step that needs a list build ends the batch after its book-keeping (the build runs on the team
with hand-overs, as does that step), as do the last step asked for and the adaptive team's wish to run
alone; thread 0 then passes the remaining barriers with the halt word set, so that the other threads'
remaining recorded steps do nothing. On the 2,704-sphere column collapse of
``benchmarks/small_flows.py`` batches took 0.85 of the step time of a hand-over a step, on the silo
0.91 (``benchmarks/RESULTS.md``). The pair shares are timed inside the recorded graphs
(:class:`RangeClock`). A thread whose share ends early waits at the barrier,
so the pair pass's bounds are moved while stepping to even out the shares' times
(``PipelineMixin._balance_pair_pass``: a half list's lower-index rows hold more entries, a dense
region more contacts; the results do not depend on the bounds). On the small flows of
``benchmarks/small_flows.py`` the one hand-over with balanced shares took 0.88-0.96 of the step
time of two hand-overs with equal shares (``benchmarks/RESULTS.md``). Each step also replays three
captured graphs. Each range's launch is its own captured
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

**A busy host.** When other work takes the cores, a hand-over waits for the descheduled partner's
next time slice: with two busy processes on the 2-core VM, two threads ran the small column
collapse 10-30 times slower than one in half of the runs (``benchmarks/contention.py``). So
``threads=None`` makes the team adaptive (:meth:`ThreadTeam.run`): it times the step's passes and
runs them on the calling thread alone (each phase's shares in thread order, the same bits) while
the team is far slower, trying the team again now and then. A thread count the user names is kept.
"""

from __future__ import annotations

import _thread
import contextlib
import functools
import logging
import math
import os
import sys
import threading
import time
import weakref

import warp as wp

log = logging.getLogger("wdem")

__all__ = ["MIN_SPHERES_PER_THREAD", "NativeBarrier", "RangeClock", "THREADED_BUILD_MIN", "ThreadPlan", "ThreadTeam",
           "available_cores", "resolve_threads", "split_ranges"]

MIN_SPHERES_PER_THREAD = 1250  # threads=None: fewer spheres per thread gain too little to pay the hand-overs
# below this many spheres a list build replays as one captured serial graph (on the threads each of its three
# per-sphere kernels costs a hand-over). Measured on a 2-core AMD EPYC, 12,000 steps of the small flows
# (benchmarks/small_flows.py, 2,600-2,700 spheres, 224-250 builds), when the threads still launched the
# kernels from Python: built on the threads the collapse took 0.87 and 0.92 of the serial-build time, the silo
# 0.97 and 0.97 (20,000 steps, 520 builds: collapse 0.92 and 0.97, silo 1.03 and 0.93); so every threaded
# scene (from 2 x MIN_SPHERES_PER_THREAD spheres) builds on the threads, now from recorded graphs
THREADED_BUILD_MIN = 2 * MIN_SPHERES_PER_THREAD


# A barrier inside CPU kernels: each party adds one to a shared counter with a real atomic (Warp's own CPU
# atomics are plain read-modify-writes: CPU kernels of one launch run on one thread) and waits (x86's pause
# hint, then yields, then sleeps; Warp's CPU compiler takes no inline assembly) until every party of this
# epoch has arrived. About 1 us per phase with two
# threads on a 2-core AMD EPYC VM, against 30-50 us for the Python hand-over (benchmarks/RESULTS.md).
# A party that has looked BARRIER_SPINS times (about a minute) gives up and marks word 1: the caller raises.
# The kernels are for the CPU only; on CUDA the snippets compile to a stub (a graph capture with
# ``force_module_load`` builds every loaded module for the device, this one too).
_BARRIER_SNIPPET = """
#if defined(__CUDA_ARCH__)
    return 1;
#else
    int target = epoch * parties;
    __atomic_fetch_add(&counter.data[0], 1, __ATOMIC_ACQ_REL);
    long long spins = 0;
    while (__atomic_load_n(&counter.data[0], __ATOMIC_ACQUIRE) < target) {
        if (__atomic_load_n(&counter.data[1], __ATOMIC_RELAXED) != 0) return 1;
        if (++spins > limit) { __atomic_store_n(&counter.data[1], 1, __ATOMIC_RELAXED); return 1; }
#if defined(__x86_64__) || defined(__i386__)
        __builtin_ia32_pause();
#endif
        if (yield_fn != 0 && spins > pauses) {
            // then give the core away at every look (the C library's sched_yield, passed in by
            // address), and after that sleep between looks (usleep): a partner that another process
            // keeps off the cores (a busy host) runs sooner
            if (spins > pauses + yields && sleep_fn != 0) {
                typedef int sleep_call(unsigned int);
                ((sleep_call*)sleep_fn)(50u);
            } else {
                typedef int yield_call(void);
                ((yield_call*)yield_fn)();
            }
        }
    }
    return 0;
#endif
"""
BARRIER_SPINS = 1_200_000  # looks of a wait before it gives up: about a minute, nearly all of it asleep


@wp.func_native(_BARRIER_SNIPPET)
def _spin_barrier(counter: wp.array(dtype=wp.int32), epoch: int, parties: int, limit: wp.int64,
                  yield_fn: wp.uint64, pauses: wp.int64, sleep_fn: wp.uint64, yields: wp.int64) -> int:
    ...


@wp.kernel(enable_backward=False)
def _barrier_kernel(counter: wp.array(dtype=wp.int32), epochs: wp.array(dtype=wp.int32), parties: int, me: int,
                    limit: wp.int64, yield_fn: wp.uint64, pauses: wp.int64, sleep_fn: wp.uint64,
                    yields: wp.int64):
    # launched with dim 1 by party ``me``: its next epoch, then wait for every party of it
    e = epochs[me] + 1
    epochs[me] = e
    _spin_barrier(counter, e, parties, limit, yield_fn, pauses, sleep_fn, yields)


# (the layout of a 64-bit Linux struct timespec: seconds, nanoseconds; RangeClock passes the function only there)
_CLOCK_SNIPPET = """
    struct { long long s; long long ns; } ts = {0, 0};
#if !defined(__CUDA_ARCH__)
    if (clock_fn != 0) {
        typedef int clock_call(int, void*);
        ((clock_call*)clock_fn)(1, &ts);  // CLOCK_MONOTONIC
    }
#endif
    return ts.s * 1000000000LL + ts.ns;
"""


@wp.func_native(_CLOCK_SNIPPET)
def _clock_ns(clock_fn: wp.uint64) -> wp.int64:
    ...


@wp.kernel(enable_backward=False)
def _stamp_kernel(times: wp.array(dtype=wp.int64), slot: int, begin: int, clock_fn: wp.uint64):
    # launched with dim 1 around a range launch inside a captured graph: begin = 1 notes the time now in
    # times[2 slot], begin = 0 adds the time since then to times[2 slot + 1] [ns] (0 without a clock)
    now = _clock_ns(clock_fn)
    if begin != 0:
        times[2 * slot] = now
    else:
        times[2 * slot + 1] = times[2 * slot + 1] + now - times[2 * slot]


class RangeClock:
    """Wall time of range launches inside captured CPU graphs, per range (the threads' shares of a
    pass), read by the host between runs: :meth:`launch` brackets a launch inside a capture,
    :meth:`take` returns each range's total [s] since the last take and clears it. Linux's
    ``clock_gettime`` (CLOCK_MONOTONIC), passed in by address, on 64-bit Linux; elsewhere the totals
    stay 0 (and the shares keep their bounds)."""

    def __init__(self, ranges: int, device) -> None:
        self.device = device
        self.times = wp.zeros(2 * ranges, dtype=wp.int64, device=device)
        self._view = self.times.numpy()
        linux64 = sys.platform.startswith("linux") and sys.maxsize > 2**32
        self._fn = wp.uint64(_c_function("clock_gettime") if linux64 else 0)

    def launch(self, slot: int, begin: bool) -> None:
        wp.launch(_stamp_kernel, 1, [self.times, slot, int(begin), self._fn], device=self.device)

    def take(self) -> list:
        out = [float(self._view[2 * k + 1]) * 1e-9 for k in range(len(self._view) // 2)]
        self._view[1::2] = 0
        return out


def _c_function(name: str) -> int:
    """The address of the C library's function ``name`` (POSIX: ``sched_yield``, ``usleep``) for the
    barrier's wait; 0 where it is not found (Windows: the wait then only spins)."""
    import ctypes
    import ctypes.util

    if sys.platform == "win32":
        return 0
    try:
        fn = getattr(ctypes.CDLL(ctypes.util.find_library("c") or None), name)
        return int(ctypes.cast(fn, ctypes.c_void_p).value or 0)
    except (OSError, AttributeError):
        return 0


class NativeBarrier:
    """A barrier between ``parties`` CPU threads that runs inside Warp kernels: party ``k`` calls
    ``waits[k]()`` (the replay of a captured one-kernel graph, which releases the GIL), and no party
    returns before all have called it as often. A team phase can then hold several passes, the
    barrier between them in native code instead of a Python hand-over. :meth:`reset` only while no
    party waits; :meth:`check` raises if a wait gave up (a party never came within ``spins``
    looks: :data:`BARRIER_SPINS`, about a minute, by default)."""

    PAUSES = 256  # a wait first spins this many pauses of the processor (a few us),
    YIELDS = 2000  # then yields the core at this many looks (about 1 us each), then sleeps 50 us a look

    def __init__(self, parties: int, device, spins: int | None = None) -> None:
        spins = BARRIER_SPINS if spins is None else spins
        if isinstance(parties, bool) or not isinstance(parties, int) or parties < 1:
            raise ValueError(f"NativeBarrier: parties must be an integer >= 1, got {parties!r}")
        if isinstance(spins, bool) or not isinstance(spins, int) or spins < 1:
            raise ValueError(f"NativeBarrier: spins (looks before a wait gives up) must be an integer >= 1, "
                             f"got {spins!r}")
        self.parties = int(parties)
        self.device = device
        self.counter = wp.zeros(2, dtype=wp.int32, device=device)  # arrivals, give-up mark
        self.epochs = wp.zeros(self.parties, dtype=wp.int32, device=device)
        self.waits = []
        give_way = wp.uint64(_c_function("sched_yield"))
        sleep = wp.uint64(_c_function("usleep"))
        self._args = [wp.int64(spins), give_way, wp.int64(self.PAUSES), sleep, wp.int64(self.YIELDS)]
        for k in range(self.parties):
            with wp.ScopedCapture(device=device, force_module_load=None) as cap:
                self.launch(k)
            self.waits.append(functools.partial(wp.capture_launch, cap.graph))
        self._view = self.counter.numpy()  # (a view of the words on the CPU)

    def launch(self, k: int) -> None:
        """Party ``k``'s wait as a kernel launch (to be captured in a longer graph of that party's)."""
        wp.launch(_barrier_kernel, 1, [self.counter, self.epochs, self.parties, k] + self._args, device=self.device)

    def reset(self) -> None:
        self.counter.zero_()
        self.epochs.zero_()

    def gave_up(self) -> bool:
        """Whether a wait gave up or the barrier was aborted (every wait then returns at once)."""
        return bool(self._view[1] != 0)

    def abort(self) -> None:
        """Release every party now and for good (until :meth:`reset`): a thread that stops a run of
        the team midway (an exception) lets the others, waiting at the barrier, find it out."""
        self._view[1] = 1

    def check(self) -> None:
        if self.gave_up():
            raise RuntimeError("wdem: a CPU thread did not reach the step's barrier (a worker failed or stalled)")


def available_cores() -> int:
    """Cores this process may run on (its CPU affinity where the platform reports it), at most
    the environment variable ``WDEM_CPU_THREADS`` when it is set: ``threads=None`` uses this many.
    Set it to 1 in the workers of a multi-process study (one process per core), where every
    process using every core would oversubscribe them."""
    try:
        cores = max(1, len(os.sched_getaffinity(0)))
    except AttributeError:  # macOS, Windows
        cores = max(1, os.cpu_count() or 1)
    cap = os.environ.get("WDEM_CPU_THREADS", "").strip()
    if cap:
        try:
            limit = int(cap)
        except ValueError:
            limit = 0
        if limit < 1:
            raise ValueError(f"WDEM_CPU_THREADS must be an integer >= 1, got {cap!r}: unset it to use all cores")
        cores = min(cores, limit)
    return cores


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
        self.rebuild: list = []  # the list build, recorded (wdem.simulation.lists: _record_rebuild)
        self.passes: list = []
        self.fused: list = []  # per parity: the passes as one phase of the team, a native barrier between them
        # batched steps (PipelineMixin.THREAD_BATCH): per parity, thread 0's step as one graph (barrier, pair
        # share, barrier, gather share, barrier) and every other thread's THREAD_BATCH steps as one graph
        self.step0: list = []
        self.batch: list = []
        self.batch_steps = 0  # the steps in each recorded batch
        self.clock = None  # the pair shares' clock in batched steps (RangeClock)
        self.pair_time: list = []  # per thread: its pair-pass share's wall time since the last balance [s]
        self.timed_steps = 0  # steps since then
        self.split = None  # the feature whose accumulate runs in shares in the pair pass (wdem.feature)
        self.status = None  # the host's view of the status words (the list build is decided there)


class ThreadTeam:
    """``threads - 1`` worker threads and the caller, running phases of range launches.

    :meth:`run` takes a list of phases, each a list of ``threads`` callables (one per thread,
    typically the replay of a range's captured graph); thread ``t`` runs ``phase[t]``, and no thread
    starts phase ``p + 1`` before every thread has finished phase ``p``.

    **Hand-over.** A phase is published by bumping an epoch counter; each worker waits for it, runs
    its share and records the epoch as done, and the caller waits for every worker's record. A
    waiting thread first spins (``os.sched_yield``, which releases the GIL, in a loop; ``time.sleep(0)``
    where the platform has no ``sched_yield``) for up to
    :attr:`SPIN_S` seconds and only then parks on a lock, which the other side releases as a
    wake-up hint (the epoch, not the lock, says whether the phase came: a stale hint only costs one
    more look). While :meth:`stepping` (the step loop), the interpreter's switch interval is
    :attr:`SWITCH_S`, so that a spinning thread hands the GIL over within microseconds instead of
    the default 5 ms. This is the spin-then-sleep wait of OpenMP runtimes (``OMP_WAIT_POLICY``,
    ``GOMP_SPINCOUNT``). Measured on a 2-core AMD EPYC VM, a step's two phases of empty replays:
    105-125 us with the locks alone (a thread woken from a lock takes 25-40 us there), 58-105 us
    spinning with the shorter switch interval, in two modes that alternate from run to run
    (``benchmarks/RESULTS.md``). A spinning thread burns its core: the process's CPU time exceeds
    its wall time while it steps."""

    SPIN_S = 2e-3  # a waiting thread spins this long [s] before it parks on its lock
    SWITCH_S = 1e-4  # the interpreter's switch interval while stepping [s] (Python's default: 5e-3)
    # adaptive teams (see run): timed runs per window, the team's runs between two measurements of the
    # run alone, the first stretch alone after the team lost, and the margin of a switch
    WINDOW = 100
    RECHECK = 20000
    BACKOFF = 2000
    GIVE_WAY = 1.5  # the team gives way when its median run takes this many times the run alone
    SOLO_GAIN = 0.95  # and comes back when a trial of it takes less than this share of the run alone

    def __init__(self, threads: int, adaptive: bool = False) -> None:
        if threads < 2:
            raise ValueError(f"ThreadTeam needs at least 2 threads, got {threads}")
        self.threads = int(threads)
        self.adaptive = bool(adaptive)
        self.solo = False  # the caller runs every share alone (an adaptive team's choice)
        self.solo_runs = 0  # timed runs made alone so far (trials included)
        self.team_runs = 0  # and on the team
        self._solo_ref = None  # the median run alone [s], last measured
        # runs: timed runs so far; trial: the window being timed; until: the runs alone before the team's
        # next trial; recheck: the run at which the team's solo reference is measured again
        self._ctl = {"runs": 0, "trial": None, "times": [], "total": 0.0, "backoff": self.BACKOFF, "until": 0,
                     "recheck": self.RECHECK}
        self._start()

    def _start(self) -> None:
        self._pid = os.getpid()  # a forked child has none of these threads: run() starts its own
        w = self.threads - 1
        self._go = [_thread.allocate_lock() for _ in range(w)]  # wake-up hints to the parked workers
        self._wake = _thread.allocate_lock()  # the caller's wake-up hint (it waits for the workers)
        for lock in self._go + [self._wake]:
            lock.acquire()  # held: acquiring it parks a thread until the other side releases it
        self._state = {"phase": None, "epoch": 0, "done": [0] * w, "parked": [False] * w, "caller_parked": False,
                       "stop": False, "error": None}
        self._workers = [threading.Thread(target=ThreadTeam._work, name=f"wdem-cpu-{t}", daemon=True,
                                          args=(t, self._go[t - 1], self._wake, self._state, self.SPIN_S))
                         for t in range(1, self.threads)]
        for w in self._workers:
            w.start()
        weakref.finalize(self, ThreadTeam._stop, self._state, self._go, self._workers)

    @staticmethod
    def _hint(lock) -> None:
        try:
            lock.release()
        except RuntimeError:  # a hint is pending already
            pass

    @staticmethod
    def _stop(state: dict, go: list, workers: list) -> None:
        state["stop"] = True
        state["epoch"] += 1
        for lock in go:
            ThreadTeam._hint(lock)
        for w in workers:
            w.join(timeout=1.0)

    @staticmethod
    def _wait(ready, lock, park, spin_s: float) -> None:
        """Until ``ready()``: spin (yielding the core and the GIL) for up to ``spin_s`` seconds, then
        park on ``lock``, announced by ``park(True)`` (whoever makes ``ready()`` true releases a
        parked thread's lock; a stale release only costs one more look)."""
        until = time.perf_counter() + spin_s
        n = 0
        while not ready():
            n += 1
            if n & 63 or time.perf_counter() < until:
                _yield()
                continue
            park(True)
            if not ready():
                lock.acquire()
            park(False)

    @staticmethod
    def _work(t: int, go, wake, state: dict, spin_s: float) -> None:
        seen = 0
        k = t - 1
        parked = state["parked"]

        def park(flag: bool) -> None:
            parked[k] = flag

        while True:
            ThreadTeam._wait(lambda: state["epoch"] != seen, go, park, spin_s)  # the caller's next phase
            seen = state["epoch"]
            if state["stop"]:
                return
            try:
                state["phase"][t]()
            except BaseException as exc:  # noqa: BLE001 (re-raised by the caller)
                state["error"] = exc
            state["done"][k] = seen
            if state["caller_parked"]:
                ThreadTeam._hint(wake)

    def run(self, phases: list, timed: bool = False, fused: list | None = None) -> None:
        """Run the phases on all threads (this thread is thread 0); returns when all are done.
        ``fused``: what the team runs instead, the same shares with the hand-overs between the
        phases inside them (a :class:`NativeBarrier`); the phases themselves when running alone.

        An ``adaptive`` team may run them on this thread alone instead, each phase's shares one
        after another in thread order (the same results: a phase's shares are independent). It
        decides from the ``timed`` runs (the step's passes, one per step), in windows of
        :attr:`WINDOW` runs: the median run alone is measured once after a warm-up (and again
        every :attr:`RECHECK` runs); the team gives way when the median of a window of its runs
        exceeds :attr:`GIVE_WAY` times that, and is tried again after :attr:`BACKOFF` runs alone
        (doubling, up to 64 times, while a trial does not beat :attr:`SOLO_GAIN` times the run
        alone; a window of the team ends early once it has taken twice its allowance in all).
        On a host whose other work takes the cores, a thread that waits for a descheduled
        partner loses far more than the team gains (two busy processes on a 2-core VM slowed
        two threads' small flows 10-30-fold)."""
        team_phases = phases if fused is None else fused
        if not (self.adaptive and timed):
            if self.solo:
                self._run_solo(phases)
            else:
                self._run_team(team_phases)
            return
        alone = self._next_alone()
        t = time.perf_counter()
        if alone:
            self.solo_runs += 1
            self._run_solo(phases)
        else:
            self.team_runs += 1
            self._run_team(team_phases)
        self._record(time.perf_counter() - t, alone)

    def _next_alone(self) -> bool:
        """Whether an adaptive team's next timed run is made alone (a trial window started when due)."""
        self._schedule()
        c = self._ctl
        trial = c["trial"]  # None, "solo" or "team": the kind of window being timed
        return trial == "solo" or (trial is None and self.solo)

    def team_due(self) -> bool:
        """Whether the next timed run goes to the team (not alone): a caller that runs the team's shares
        itself (:meth:`run_each`) asks before each run and reports its time with :meth:`account`."""
        if not self.adaptive:
            return not self.solo
        return not self._next_alone()

    def account(self, took: float) -> None:
        """Report a timed run of the team [s] made outside :meth:`run` (see :meth:`team_due`)."""
        if not self.adaptive:
            return
        self.team_runs += 1
        self._record(took, False)

    def run_each(self, calls: list) -> None:
        """Run ``calls[t]`` on thread ``t`` (this thread is thread 0), all at once, and return when
        all are done: one hand-over for whatever the calls do, e.g. many steps that the threads keep
        in step among themselves with a :class:`NativeBarrier`."""
        if len(calls) != self.threads:
            raise ValueError(f"run_each needs {self.threads} calls, one per thread, got {len(calls)}")
        self._run_team([list(calls)])

    def _record(self, took: float, alone: bool) -> None:
        """The adaptive controller's bookkeeping of one timed run of ``took`` seconds (see :meth:`run`)."""
        c = self._ctl
        trial = c["trial"]
        c["times"].append(took)
        c["total"] += took
        c["runs"] += 1
        ref = self._solo_ref
        if not alone and ref is not None and c["total"] > 2.0 * self.GIVE_WAY * self.WINDOW * ref:
            # a window (or trial) of the team already took twice what it may in all: far slower than
            # running alone (a descheduled partner), so decide now rather than after the window
            self._decide(team=math.inf)
        elif len(c["times"]) >= self.WINDOW:
            m = sorted(c["times"])[len(c["times"]) // 2]
            if alone:
                self._solo_ref = m
                if trial == "solo":
                    self._decide(solo=m)
            else:
                self._decide(team=m)
            c["times"], c["total"] = [], 0.0

    def _decide(self, team: float | None = None, solo: float | None = None) -> None:
        """The adaptive controller's step after a window of the team's runs (median ``team`` [s]) or
        a trial alone (median ``solo``): see :meth:`run`."""
        c = self._ctl
        trial, c["trial"], c["times"], c["total"] = c["trial"], None, [], 0.0
        was = self.solo
        ref = self._solo_ref
        if solo is not None or ref is None:
            self.solo = False  # a measurement alone (or the warm-up) is followed by the team
        elif trial == "team":  # a trial of the team while running alone: back only if clearly faster
            self.solo = not team < self.SOLO_GAIN * ref
            if self.solo:
                c["backoff"] = min(64 * self.BACKOFF, 2 * c["backoff"])
                c["until"] = c["runs"] + c["backoff"]
        elif team > self.GIVE_WAY * ref:  # the team has become far slower than running alone
            self.solo = True
            c["backoff"] = self.BACKOFF
            c["until"] = c["runs"] + c["backoff"]
        if self.solo != was:
            log.debug("wdem: the CPU step now runs %s (%.3g ms a step on the team, %.3g ms alone)",
                      "on one thread" if self.solo else f"on {self.threads} threads", 1e3 * (team or math.nan),
                      1e3 * ref if ref is not None else math.nan)

    def _schedule(self) -> None:
        """Start the next trial window when one is due (called before every timed run)."""
        c = self._ctl
        if c["trial"] is not None:
            return
        if c["runs"] == self.WINDOW or (not self.solo and c["runs"] >= c["recheck"]):
            c["trial"] = "solo"  # (after the warm-up, and every RECHECK runs on the team)
            c["recheck"] = c["runs"] + self.RECHECK
            c["times"], c["total"] = [], 0.0
        elif self.solo and c["runs"] >= c["until"]:
            c["trial"] = "team"
            c["times"], c["total"] = [], 0.0

    def _run_solo(self, phases: list) -> None:
        for phase in phases:
            for task in phase:
                task()

    def _run_team(self, phases: list) -> None:
        if self._pid != os.getpid():
            self._start()  # this process was forked from the one that started the workers
        state = self._state
        if state["stop"]:
            raise RuntimeError("wdem: the CPU thread team was closed")
        done, parked = state["done"], state["parked"]

        def park(flag: bool) -> None:
            state["caller_parked"] = flag

        for phase in phases:
            state["phase"] = phase
            epoch = state["epoch"] + 1
            state["epoch"] = epoch
            for k, lock in enumerate(self._go):
                if parked[k]:
                    ThreadTeam._hint(lock)
            own = None
            try:
                phase[0]()
            except BaseException as exc:  # noqa: BLE001 (the workers finish this phase first)
                own = exc
            for k in range(len(done)):
                ThreadTeam._wait(lambda: done[k] == epoch, self._wake, park, self.SPIN_S)  # worker k's record
            state["phase"] = None
            if own is not None:
                raise own
            if state["error"] is not None:
                err, state["error"] = state["error"], None
                raise RuntimeError("wdem: a CPU worker thread failed") from err

    @contextlib.contextmanager
    def stepping(self):
        """The step loop's context: the interpreter switches threads every :attr:`SWITCH_S` seconds
        (restored after the outermost one ends)."""
        global _switch_depth, _switch_saved
        with _switch_lock:
            if _switch_depth == 0:
                _switch_saved = sys.getswitchinterval()
                sys.setswitchinterval(min(_switch_saved, self.SWITCH_S))
            _switch_depth += 1
        try:
            yield
        finally:
            with _switch_lock:
                _switch_depth -= 1
                if _switch_depth == 0:
                    sys.setswitchinterval(_switch_saved)

    def close(self) -> None:
        """Stop the worker threads (also done when the team is garbage-collected)."""
        if not self._state["stop"]:
            ThreadTeam._stop(self._state, self._go, self._workers)


def _sleep0() -> None:
    time.sleep(0)  # (releases the GIL too)


# a spinning thread's pause: gives up the core and the GIL (Windows has no sched_yield)
_yield = getattr(os, "sched_yield", None) or _sleep0

# the switch interval saved by the outermost ThreadTeam.stepping() of this process
_switch_lock = threading.Lock()
_switch_depth = 0
_switch_saved = 5e-3
