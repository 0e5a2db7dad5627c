r"""Batched scenes: K independent variants of a study stepped as one simulation.

``wdem.Batch(scenes).build(device=...)`` compiles K scenes and returns a :class:`BatchSimulation`
whose :meth:`~BatchSimulation.step` and :meth:`~BatchSimulation.run` advance every variant by the
same steps (the same time), with per-variant outputs (``positions(k)``, ``count(k)``,
``wall_load(k, wall)``, ``sim(k)`` for everything else). The variants never interact; each keeps
its own contact laws, materials, walls, sources and active region (its own per-part parameter
tables).

Design. A variant built in a batch gives *bitwise* the result of the same scene built alone
(``scene.build(device, dt=batch.dt, **options)``) on the CPU. That rules out merging the variants
into one particle array: shifting each variant's origin changes the float rounding of every
position, and a shared cell grid, shared list-rebuild decisions and a shared sum over a larger
neighbour set change the order of the force sums. So a :class:`BatchSimulation` holds K
:class:`wdem.Simulation` objects, each built from its own scene by the normal
:meth:`wdem.Scene.build` path with the batch's build options. Variants with the same
specialisation (the same contact-law family and options, precision, number of planes, walls,
features: :class:`wdem.step.StepConfig`) share the same compiled Warp kernels, since the kernel
factories are cached on their configuration: a batch of K variants of one scene compiles once.

Time step. All variants advance in lockstep with one ``dt`` (``dt=None``: the smallest of the
variants' automatic steps, :func:`wdem.simulation.core.default_time_step`, so that every variant
stays within its own stability limit; a number: that step). A single run compared bit for bit
with a variant must use the same ``dt`` (``batch.dt``). ``dt="own"`` keeps each variant's own
automatic step instead: :meth:`BatchSimulation.run` then advances every variant by the same
*time* (each by ``round(duration / dt_k)`` of its own steps) and :meth:`BatchSimulation.step` is
refused unless all steps are equal.

Stepping. Each variant steps through its own step loop (:meth:`wdem.Simulation.step`'s chunks of
``check_interval`` steps, its own captured step graph replayed, its own overflow recovery and
health checks): one host read of the status words per chunk per variant, as a single run. On a
CUDA device each variant's launches (its captured graph) go on a stream of its own, forked from
the device's current stream at the start of each chunk and joined back at its end, so small
variants run concurrently on the GPU. (One CUDA graph over all variants is not possible with
Warp 1.19: the list rebuild of each step is a conditional graph node, which
``wp.capture_if`` can only insert on the stream that began the capture, since it pauses the
capture with ``cudaStreamEndCapture``; a variant's own graph launched on its own stream costs
one graph launch per variant per ``graph_steps`` steps, a few microseconds of host time.) On the
CPU the variants replay their (CPU) graphs one after the other.

Memory. Before anything is allocated, :meth:`Batch.build` estimates each variant's device
memory from its sphere slots (:data:`BYTES_PER_SPHERE` per slot on the device kind, measured
286-499 B on settled beds with friction and history, plus margin) and its wall triangles, and
raises a ``ValueError`` naming the variant when one alone, or the batch so far, exceeds the
device's free memory (CUDA: ``wp.get_device(device).free_memory``; CPU: ``MemAvailable`` of
``/proc/meminfo``, else the free pages of ``os.sysconf``).
"""

from __future__ import annotations

import logging
import math
import os
from typing import Any, Mapping, Sequence

import numpy as np
import warp as wp

from .scene import Scene
from .simulation import Simulation
from .simulation.core import _get_device, default_time_step, sphere_slots
from .simulation.lockstep import advance

__all__ = ["Batch", "BatchSimulation", "BYTES_PER_SPHERE"]

log = logging.getLogger("wdem")

#: Estimated device bytes per sphere slot before allocation, by device kind (measured on settled
#: beds with friction, history and rolling resistance: 286 B on the CPU with half lists, 499 B on
#: CUDA with full lists; ``benchmarks/RESULTS.md``), with margin for denser packings.
BYTES_PER_SPHERE = {"cpu": 450, "cuda": 700}
#: Estimated device bytes per wall triangle (vertices, faces, the BVH, candidate rows).
BYTES_PER_TRIANGLE = 400

_OPTIONS = ("dt", "bsort", "precision", "skin", "safe", "dt_safety", "use_graph", "half_list",
            "record_wall_forces", "capacity", "orientations", "fast_math", "checks", "threads", "sort_every")


class Batch:
    """K scenes to be compiled into one :class:`BatchSimulation` (see :mod:`wdem.batch`).

    Args:
        scenes: the variants: :class:`wdem.Scene` objects, or ``(scene, options)`` pairs whose
            ``options`` are per-variant :meth:`wdem.Scene.build` keywords (e.g. a ``dt_safety``
            returned by an example's ``make_scene``); they override the options given to
            :meth:`build`. A per-variant ``device`` must be the batch's device (all variants
            live on one device). Lengths, times and forces are in each scene's own units
            ([length], [time], [force]).
        names: a label per variant (default ``"variant k"``).

    Raises:
        ValueError: an empty batch, or names of the wrong length.
        TypeError: an item that is neither a Scene nor a ``(Scene, dict)`` pair, an unknown option.
    """

    def __init__(self, scenes: Sequence[Scene | tuple[Scene, Mapping[str, Any]]], names: Sequence[str] | None = None):
        if isinstance(scenes, (Scene, str, bytes)) or not hasattr(scenes, "__iter__"):
            raise TypeError(f"wdem.Batch: expected a sequence of scenes, got {type(scenes).__name__}")
        items = list(scenes)
        if not items:
            raise ValueError("wdem.Batch: the batch is empty: give at least one scene")
        self.scenes: list[Scene] = []
        self.options: list[dict] = []
        for k, item in enumerate(items):
            if isinstance(item, Scene):
                scene, opts = item, {}
            elif (isinstance(item, (tuple, list)) and len(item) == 2 and isinstance(item[0], Scene)
                  and isinstance(item[1], Mapping)):
                scene, opts = item[0], dict(item[1])
            else:
                raise TypeError(f"wdem.Batch: variant {k} is a {type(item).__name__}; expected a wdem.Scene or a "
                                "(wdem.Scene, dict of Scene.build options) pair")
            unknown = sorted(set(opts) - set(_OPTIONS) - {"device"})
            if unknown:
                raise TypeError(f"wdem.Batch: variant {k}: unknown Scene.build options {unknown}; "
                                f"known: {list(_OPTIONS)}")
            self.scenes.append(scene)
            self.options.append(opts)
        if names is None:
            names = [f"variant {k}" for k in range(len(items))]
        names = [str(n) for n in names]
        if len(names) != len(items):
            raise ValueError(f"wdem.Batch: {len(names)} names for {len(items)} variants")
        self.names = names

    def __len__(self) -> int:
        return len(self.scenes)

    def estimate_bytes(self, device: str = "cpu") -> list[int]:
        """Estimated device memory [bytes] of each variant on ``device``'s kind (host only)."""
        dev = _get_device(device)
        per = BYTES_PER_SPHERE["cuda" if dev.is_cuda else "cpu"]
        out = []
        for scene, opts in zip(self.scenes, self.options):
            slots = sphere_slots(scene, opts.get("capacity"))
            tris = sum(int(np.asarray(m.faces).shape[0]) for m in scene.meshes if hasattr(m, "faces"))
            out.append(slots * per + tris * BYTES_PER_TRIANGLE)
        return out

    def build(self, device: str = "cpu", dt: float | str | None = None, **options) -> "BatchSimulation":
        """Compile every variant on ``device`` and return the :class:`BatchSimulation`.

        Args:
            device: the Warp device of all variants, ``"cpu"`` or ``"cuda:0"``.
            dt: the common time step [time]; None: the smallest of the variants' automatic steps;
                ``"own"``: each variant keeps its own automatic step (runs then advance by time).
            options: :meth:`wdem.Scene.build` keywords for every variant (a variant's own options
                override them).

        Raises:
            ValueError: a variant on another device; a variant (or the batch) estimated larger
                than the device's free memory (before anything is allocated); conflicting steps.
        """
        unknown = sorted(set(options) - set(_OPTIONS) - {"dt"})
        if unknown:
            raise TypeError(f"Batch.build: unknown Scene.build options {unknown}; known: {list(_OPTIONS)}")
        dev = _get_device(device)
        merged = []
        for k, own in enumerate(self.options):
            if "device" in own and _device_name(own["device"]) != str(dev):
                raise ValueError(f"Batch.build: variant {k} ({self.names[k]}) asks for device {own['device']!r} but "
                                 f"the batch builds on {str(dev)!r}: all variants of a batch live on one device "
                                 "(split them into one batch per device)")
            opts = {**options, **{n: v for n, v in own.items() if n != "device"}}
            merged.append(opts)
        self._check_memory(dev)
        # the time step of every variant
        if isinstance(dt, str):
            if dt != "own":
                raise ValueError(f"Batch.build: dt must be a time step, None or 'own', got {dt!r}")
            dts = [opts.get("dt") for opts in merged]
            common = None
        else:
            if dt is not None:
                dt = float(dt)
                if not math.isfinite(dt) or dt <= 0.0:
                    raise ValueError(f"Batch.build: dt must be finite and > 0, got {dt!r}")
                for k, opts in enumerate(merged):
                    if opts.get("dt") is not None and float(opts["dt"]) != dt:
                        raise ValueError(f"Batch.build: variant {k} ({self.names[k]}) has its own dt = {opts['dt']!r} "
                                         f"but the batch steps with dt = {dt!r}: drop one of them, or use dt='own'")
                common = dt
            else:
                steps = [float(opts["dt"]) if opts.get("dt") is not None else
                         default_time_step(s, opts.get("dt_safety", 0.2), opts.get("capacity"))
                         for s, opts in zip(self.scenes, merged)]
                common = min(steps)
                log.info("wdem.Batch: common dt = %.4g (the smallest of %d variants' steps, %.4g to %.4g)", common,
                         len(steps), min(steps), max(steps))
            dts = [common] * len(merged)
        sims = []
        for k, (scene, opts, step) in enumerate(zip(self.scenes, merged, dts)):
            opts = {n: v for n, v in opts.items() if n != "dt"}
            sims.append(scene.build(device=device, dt=step, **opts))
        return BatchSimulation(sims, names=self.names, lockstep=common is not None)

    def _check_memory(self, dev) -> None:
        need = self.estimate_bytes(str(dev))
        free = _free_bytes(dev)
        if free is None:
            return
        where = f"{str(dev)!r} has {free / 2**20:.1f} MiB free"
        total = 0
        for k, b in enumerate(need):
            if b > free:
                raise ValueError(f"Batch.build: variant {k} ({self.names[k]}) is too large for the device: about "
                                 f"{b / 2**20:.1f} MiB ({sphere_slots(self.scenes[k], self.options[k].get('capacity'))} "
                                 f"sphere slots) and {where}; use a smaller scene or a device with more memory")
            total += b
            if total > free:
                raise ValueError(f"Batch.build: variants 0 to {k} need about {total / 2**20:.1f} MiB together and "
                                 f"{where}; split the batch (at most {k} variants of this size)")


def _device_name(device) -> str:
    """The canonical name of a device ("cuda" -> "cuda:0"), or the name as given when it is not
    available here (a variant may name a device this machine lacks)."""
    try:
        return str(wp.get_device(device))
    except (RuntimeError, ValueError):
        return str(device)


def _free_bytes(dev) -> int | None:
    """Free memory [bytes] of a device: CUDA's free memory, or the host's available RAM."""
    if dev.is_cuda:
        return int(dev.free_memory)
    try:
        with open("/proc/meminfo") as fh:
            for line in fh:
                if line.startswith("MemAvailable:"):
                    return int(line.split()[1]) * 1024
    except OSError:
        pass
    try:
        return int(os.sysconf("SC_AVPHYS_PAGES")) * int(os.sysconf("SC_PAGE_SIZE"))
    except (ValueError, OSError, AttributeError):
        return None


class BatchSimulation:
    """K compiled variants stepped together (create with :meth:`wdem.Batch.build`).

    ``len(batch)`` variants; ``batch.sim(k)`` (or ``batch[k]``, ``batch.simulations``) is variant
    k's :class:`wdem.Simulation`, for everything the per-variant shortcuts below do not cover.

    Attributes:
        dt: the common time step [time] (None with ``dt="own"``; then see :attr:`dts`).
        dts: each variant's time step [time].
        names: a label per variant.
        device: the Warp device of all variants.
    """

    def __init__(self, simulations: Sequence[Simulation], names: Sequence[str] | None = None,
                 lockstep: bool = True) -> None:
        sims = list(simulations)
        if not sims:
            raise ValueError("BatchSimulation: no simulations")
        for k, s in enumerate(sims):
            if not isinstance(s, Simulation):
                raise TypeError(f"BatchSimulation: item {k} is a {type(s).__name__}, not a wdem.Simulation")
        devices = {str(s.device) for s in sims}
        if len(devices) > 1:
            raise ValueError(f"BatchSimulation: the variants live on different devices {sorted(devices)}; "
                             "a batch steps on one device")
        self._sims = sims
        self.names = list(names) if names is not None else [f"variant {k}" for k in range(len(sims))]
        self.device = sims[0].device
        self.dts = [float(s.dt) for s in sims]
        self.dt = self.dts[0] if (lockstep or len(set(self.dts)) == 1) else None
        if self.dt is not None and len(set(self.dts)) > 1:
            raise ValueError(f"BatchSimulation: lockstep variants need one dt, got {sorted(set(self.dts))}")
        # CUDA: one stream per variant, forked from and joined back to the device's stream per chunk
        self._streams = [wp.Stream(self.device) for _ in sims] if self.device.is_cuda and len(sims) > 1 else None

    # ---------------------------------------------------------------- access
    def __len__(self) -> int:
        return len(self._sims)

    def __getitem__(self, k: int) -> Simulation:
        return self._sims[k]

    def sim(self, k: int) -> Simulation:
        """Variant ``k``'s :class:`wdem.Simulation` (every output and setter of a single run)."""
        return self._sims[k]

    @property
    def simulations(self) -> tuple[Simulation, ...]:
        """All variants' simulations, in the batch's order."""
        return tuple(self._sims)

    @property
    def n(self) -> int:
        """Sphere slots over all variants (the particles a step advances)."""
        return int(sum(s.n for s in self._sims))

    @property
    def time(self) -> float:
        """Simulated time of the batch [time] (every variant's; with ``dt="own"`` the largest)."""
        return max(s.time for s in self._sims)

    @property
    def times(self) -> list[float]:
        """Simulated time of each variant [time]."""
        return [s.time for s in self._sims]

    @property
    def steps(self) -> list[int]:
        """Steps taken by each variant."""
        return [s.steps for s in self._sims]

    def positions(self, k: int) -> np.ndarray:
        """Sphere centres of variant ``k``, (N_k, 3) numpy [length]."""
        return self._sims[k].positions()

    def velocities(self, k: int) -> np.ndarray:
        """Sphere velocities of variant ``k``, (N_k, 3) numpy [length/time]."""
        return self._sims[k].velocities()

    def radii(self, k: int) -> np.ndarray:
        """Sphere radii of variant ``k`` [length]."""
        return self._sims[k].radii()

    def masses(self, k: int) -> np.ndarray:
        """Sphere masses of variant ``k`` [mass]."""
        return self._sims[k].masses()

    def count(self, k: int) -> int:
        """Spheres free to move in variant ``k`` (:attr:`wdem.Simulation.count`)."""
        return self._sims[k].count

    def wall_load(self, k: int, wall: int, point=None):
        """Force [force] and torque [force length] of variant ``k``'s spheres on its mesh wall
        ``wall`` during the last step (:meth:`wdem.Simulation.wall_load`)."""
        return self._sims[k].wall_load(wall, point)

    def device_bytes(self) -> int:
        """Device memory held by all variants [bytes]."""
        return int(sum(s.device_bytes() for s in self._sims))

    # ---------------------------------------------------------------- stepping
    def step(self, n: int = 1) -> None:
        """Advance every variant by ``n`` time steps (of the common ``dt`` [time])."""
        n = int(n)
        if n < 0:
            raise ValueError(f"BatchSimulation.step: n must be >= 0, got {n}")
        if self.dt is None:
            raise ValueError("BatchSimulation.step: the variants have their own time steps (dt='own'); advance them "
                             "by time with run(duration), or build with one dt")
        self._advance([n] * len(self._sims))

    def run(self, duration: float) -> None:
        """Advance every variant by ``duration`` [time] (rounded to whole steps of its dt), as
        :meth:`wdem.Simulation.run` without callbacks: same steps, same health survey at the end."""
        duration = float(duration)
        if not math.isfinite(duration) or duration < 0.0:
            raise ValueError(f"BatchSimulation.run: duration must be finite and >= 0, got {duration!r}")
        self._advance([int(round(duration / s.dt)) for s in self._sims])
        for s in self._sims:
            if s.health is not None and s.health.due_at_run_end():
                s.health.check()

    def _advance(self, counts: list[int]) -> None:
        """Every variant by its count of steps, in lockstep chunks (:func:`wdem.simulation.lockstep.advance`)."""
        advance(self._sims, counts, self._streams, self.names)
